//! Resolve: lights (the accumulation buffer) + the base colour of the visibility pass
//! (ambient composite + background), clamped and encoded to 8-bit sRGB exactly as the
//! reference does. Shader: `shaders/deferred_resolve.wgsl`.

/// The resolve pass: its shader and dispatch.
pub struct ResolvePass;

impl ResolvePass {
    pub const SHADER: &'static str = "deferred_resolve.wgsl";
    pub const LABEL: &'static str = "ResolvePass::pipeline";

    pub fn workgroups(width: u32, height: u32) -> (u32, u32) {
        (width.div_ceil(8), height.div_ceil(8))
    }
}

/// The pre-classification pass (runs after transfer-function changes).
pub struct PreclassifyPass;

impl PreclassifyPass {
    pub const SHADER: &'static str = "deferred_preclassify.wgsl";
    pub const LABEL: &'static str = "PreclassifyPass::pipeline";
}
