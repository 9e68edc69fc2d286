// The raw-modality source of the deferred passes: a volume uploaded without a clustered
// representation (`Renderer::upload`) is classified from its modality textures with the
// raw passes' own code (lib/raw_volume.wgsl and its sampling variant). Stands in for
// lib/clustered.wgsl (pipeline variant, render::deferred::DeferredKey::raw); there is no
// pre-classified table, so "pre" classification is the post-classified sample.
// The includer declares `frame` (FrameInfo; misc.z = visible-modality mask).

#include "lib/raw_volume.wgsl"

fn visible_mask() -> u32 {
    return frame.visible_mask;
}

fn classify_post(pv: vec3<f32>, mask: u32) -> vec4<f32> {
    return classify(pv, mask);
}

fn classify_pre(pv: vec3<f32>, mask: u32) -> vec4<f32> {
    return classify(pv, mask);
}

struct PostGradient {
    rgba: vec4<f32>,
    grad: vec3<f32>,
}

fn classify_gradient_post(pv: vec3<f32>, mask: u32) -> PostGradient {
    let c = classify_gradient(pv, mask);
    return PostGradient(c.rgba, c.grad);
}

// No pre-classified volumes on the raw path: the light passes post-classify (the key's
// light_pre is off), these keep the shader compiling.
fn classify_pre_filtered(pv: vec3<f32>) -> vec4<f32> {
    return classify(pv, visible_mask());
}

fn gradient_pre_filtered(pv: vec3<f32>) -> vec3<f32> {
    return classify_gradient(pv, visible_mask()).grad;
}
