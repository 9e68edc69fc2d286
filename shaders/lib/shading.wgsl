// Shading (paper §3.1): a Henyey-Greenstein phase function blended with gradient-based
// shading, the blend weight growing with the relative gradient magnitude of the fused
// opacity. Mirrored by cpu_reference (hg_normalized, gradient_weight, light_shading).

// 4 pi x HG: 1 for an isotropic medium. cos_theta = cos(angle between the light's direction of
// travel and the direction towards the eye) = dot(to_light, view_dir).
fn hg_normalized(g: f32, cos_theta: f32) -> f32 {
    let d = max(1.0 + g * g - 2.0 * g * cos_theta, 1e-6);
    return (1.0 - g * g) / (d * sqrt(d));
}

// Blend weight: gradient_shading x clamp(|grad alpha| x ds_ref / alpha, 0, 1).
fn gradient_weight(grad_len: f32, alpha: f32, ds_ref: f32, gradient_shading: f32) -> f32 {
    return gradient_shading * clamp(grad_len * ds_ref / max(alpha, 1e-6), 0.0, 1.0);
}

// Scattering towards the eye of light arriving from `to_light` (unit, towards the light).
// `normal` points out of opaque matter (-grad alpha, normalized); `view_dir` is the ray's.
fn light_shading(normal: vec3<f32>, w: f32, to_light: vec3<f32>, view_dir: vec3<f32>, g: f32) -> f32 {
    let phase = hg_normalized(g, dot(to_light, view_dir));
    let surface = max(dot(normal, to_light), 0.0);
    return phase * (1.0 - w) + surface * w;
}

// The standard renderer's headlight: 1 without gradient, two-sided Lambert with it.
fn headlight_shading(normal: vec3<f32>, w: f32, view_dir: vec3<f32>) -> f32 {
    return (1.0 - w) + abs(dot(normal, view_dir)) * w;
}

// Normal from a gradient (zero when the gradient vanishes).
fn normal_from_gradient(grad: vec3<f32>) -> vec3<f32> {
    let l = length(grad);
    if l <= 0.0 {
        return vec3<f32>(0.0);
    }
    return -grad / l;
}
