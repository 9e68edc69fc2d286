// Transfer-function lookup: one row of TF_SIZE RGBA entries per modality, linearly
// interpolated. Mirrored by cpu_reference::tf_lookup and tf_lookup_slope.

fn tf_lookup(tf: texture_2d<f32>, modality: u32, x: f32) -> vec4<f32> {
    let f = clamp(x, 0.0, 1.0) * f32(TF_SIZE - 1u);
    let i = min(u32(f), TF_SIZE - 2u);
    let w = f - f32(i);
    let a = textureLoad(tf, vec2<i32>(i32(i), i32(modality)), 0);
    let b = textureLoad(tf, vec2<i32>(i32(i + 1u), i32(modality)), 0);
    return a * (1.0 - w) + b * w;
}

// The lookup and the slope of its alpha, d alpha / d x (per unit of normalized intensity).
struct TfSample {
    rgba: vec4<f32>,
    slope: f32,
}

fn tf_lookup_slope(tf: texture_2d<f32>, modality: u32, x: f32) -> TfSample {
    let f = clamp(x, 0.0, 1.0) * f32(TF_SIZE - 1u);
    let i = min(u32(f), TF_SIZE - 2u);
    let w = f - f32(i);
    let a = textureLoad(tf, vec2<i32>(i32(i), i32(modality)), 0);
    let b = textureLoad(tf, vec2<i32>(i32(i + 1u), i32(modality)), 0);
    return TfSample(a * (1.0 - w) + b * w, (b.a - a.a) * f32(TF_SIZE - 1u));
}
