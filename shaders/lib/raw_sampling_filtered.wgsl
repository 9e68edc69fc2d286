// Sampling variant "filtered" of lib/raw_volume.wgsl: r16unorm textures sampled with the
// hardware's trilinear filter (clamp to edge), nearest (textureLoad) for label modalities.

@group(0) @binding(3) var modality0: texture_3d<f32>;
@group(0) @binding(4) var modality1: texture_3d<f32>;
@group(0) @binding(5) var modality2: texture_3d<f32>;
@group(0) @binding(6) var modality3: texture_3d<f32>;
@group(0) @binding(7) var modality4: texture_3d<f32>;
@group(0) @binding(8) var modality5: texture_3d<f32>;
@group(0) @binding(9) var modality6: texture_3d<f32>;
@group(0) @binding(10) var modality7: texture_3d<f32>;
@group(0) @binding(11) var linear_clamp: sampler;

fn filtered(t: texture_3d<f32>, labels: bool, pv: vec3<f32>) -> f32 {
    let top = volume.dims - vec3<u32>(1u);
    if labels {
        let p = clamp(pv, vec3<f32>(0.0), vec3<f32>(top));
        let i = min(vec3<u32>(floor(p + vec3<f32>(0.5))), top);
        return textureLoad(t, vec3<i32>(i), 0).r;
    }
    let uvw = (pv + vec3<f32>(0.5)) / vec3<f32>(volume.dims);
    return textureSampleLevel(t, linear_clamp, uvw, 0.0).r;
}

fn sample_modality(m: u32, pv: vec3<f32>) -> f32 {
    let labels = ((volume.label_mask >> m) & 1u) != 0u;
    switch m {
        case 0u: { return filtered(modality0, labels, pv); }
        case 1u: { return filtered(modality1, labels, pv); }
        case 2u: { return filtered(modality2, labels, pv); }
        case 3u: { return filtered(modality3, labels, pv); }
        case 4u: { return filtered(modality4, labels, pv); }
        case 5u: { return filtered(modality5, labels, pv); }
        case 6u: { return filtered(modality6, labels, pv); }
        default: { return filtered(modality7, labels, pv); }
    }
}
