// Fusion (accumulation-level intermixing; docs/scene.md, "What the renderers compute") and opacity correction.
// Mirrored by cpu_reference::Fusion.

struct Fusion {
    // Product of (1 - alpha_i).
    transmit: f32,
    // Sum of alpha_i * c_i and of alpha_i.
    weighted: vec3<f32>,
    weight: f32,
}

fn fusion_begin() -> Fusion {
    return Fusion(1.0, vec3<f32>(0.0), 0.0);
}

fn fusion_add(f: Fusion, c: vec4<f32>) -> Fusion {
    return Fusion(f.transmit * (1.0 - c.a), f.weighted + c.a * c.rgb, f.weight + c.a);
}

// Fused (rgb, alpha): alpha = 1 - prod(1 - alpha_i), c = sum(alpha_i c_i) / sum(alpha_i).
fn fusion_end(f: Fusion) -> vec4<f32> {
    if f.weight <= 0.0 {
        return vec4<f32>(0.0);
    }
    return vec4<f32>(f.weighted / f.weight, 1.0 - f.transmit);
}

// Opacity of a step of `exponent` reference steps: 1 - (1 - alpha)^exponent.
fn correct_alpha(alpha: f32, exponent: f32) -> f32 {
    let t = 1.0 - alpha;
    if t <= 0.0 {
        return 1.0;
    }
    return 1.0 - pow(t, exponent);
}
