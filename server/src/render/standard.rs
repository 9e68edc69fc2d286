//! The standard renderer (docs/architecture.md; the paper's Table 1 baseline): multimodal ray casting
//! of the raw modalities with fusion, opacity correction, early ray termination, empty-space
//! skipping and optional headlight gradient shading; no shadows. Shader: `shaders/standard.wgsl`.

/// The standard pass: its shader and how it is dispatched.
pub struct StandardPass;

impl StandardPass {
    pub const SHADER: &'static str = "standard.wgsl";
    pub const LABEL: &'static str = "StandardPass::pipeline";

    /// Rows per dispatch: the whole image at once (a frame is cheap).
    pub fn rows_per_dispatch(_width: u32, height: u32) -> u32 {
        height
    }
}
