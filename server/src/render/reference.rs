//! The reference renderer (docs/scene.md, "What the renderers compute"): single scattering with one shadow ray per view
//! sample and light, on the GPU, for directional and point lights, any number, coloured;
//! ambient and background as the resolve of the deferred renderer adds them. Slow on
//! purpose: the ground truth others are measured against. Shader: `shaders/reference.wgsl`;
//! CPU twin: [`super::cpu_reference`].

/// The reference pass: its shader and how it is dispatched.
pub struct ReferencePass;

impl ReferencePass {
    pub const SHADER: &'static str = "reference.wgsl";
    pub const LABEL: &'static str = "ReferencePass::pipeline";

    /// Rows per dispatch: bands of about 32 Ki pixels (at least 8 rows), each submitted and
    /// waited for on its own, so no single dispatch runs long enough to trip a GPU watchdog
    /// and every wait has its own timeout.
    pub fn rows_per_dispatch(width: u32, height: u32) -> u32 {
        let rows = (32 * 1024 / width.max(1)).max(8);
        rows.div_ceil(8).saturating_mul(8).min(height.max(1))
    }
}
