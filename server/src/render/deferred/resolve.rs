//! Resolve: lights (the accumulation buffer) + the base colour of the visibility pass
//! (ambient composite + background), clamped and encoded to 8-bit sRGB exactly as the
//! reference does. Shader: `shaders/deferred_resolve.wgsl`.

/// The resolve pass: its shader and dispatch.
pub struct ResolvePass;

impl ResolvePass {
    pub const SHADER: &'static str = "deferred_resolve.wgsl";
    pub const LABEL: &'static str = "ResolvePass::pipeline";

    /// Invocations per row and rows: one per pixel (dispatched in 8×8 workgroups).
    pub fn threads(width: u32, height: u32) -> (u32, u32) {
        (width, height)
    }
}

/// The pre-classification pass (runs after transfer-function changes).
pub struct PreclassifyPass;

impl PreclassifyPass {
    pub const SHADER: &'static str = "deferred_preclassify.wgsl";
    pub const LABEL: &'static str = "PreclassifyPass::pipeline";
}
