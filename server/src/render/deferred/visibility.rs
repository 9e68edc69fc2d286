//! Stage 2, the visibility pass (paper §5.2, Algorithm 1): per camera pixel, the view ray
//! is marched front to back with the reference renderer's step and lattice, classified from
//! the clustered volume (post-classified by default: 8 IDs, trilinear intensities, the
//! transfer functions; `quality.vis_classification = pre`: one ID fetch + one fused-table
//! fetch), and its approximate visibility function is stored: L nodes (depth, transmittance) per
//! pixel, node 0 = first hit, the last node = last hit, W × H × L × 8 bytes whatever the number
//! of lights. The ambient composite (plus the background behind) goes to the frame's base
//! colour. Shader: `shaders/deferred_visibility.wgsl`; CPU twin: [`super::cpu_twin::visibility`]
//! (nodes) and [`super::cpu_twin::Avf`] (insertion, merging, query).

/// The visibility pass: its shader and dispatch.
pub struct VisibilityPass;

impl VisibilityPass {
    pub const SHADER: &'static str = "deferred_visibility.wgsl";
    pub const LABEL: &'static str = "VisibilityPass::pipeline";

    /// Invocations per row and rows: one per pixel (dispatched in 8×8 workgroups).
    pub fn threads(width: u32, height: u32) -> (u32, u32) {
        (width, height)
    }

    /// Bytes of the visibility functions of a frame.
    pub fn node_bytes(width: u32, height: u32, layers: u32) -> u64 {
        width as u64 * height as u64 * layers as u64 * 8
    }
}
