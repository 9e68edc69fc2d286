//! Stage 3, light entry points (paper §5.3), as a compute pass (wgpu has no geometry
//! shaders): per light, every camera pixel's visible segment [first hit, last hit] (padded
//! by one view step) is projected into the light image (orthographic for a directional
//! light, perspective for a point light, both framing the bounding sphere, of side
//! `light_oversampling × max(W, H)`) and walked in steps of at most one texel; each texel
//! crossed keeps the nearest and farthest light depth (padded by the largest pixel footprint
//! plus one light step) with `atomicMax` on ordered-float u32. The footprint of at least one
//! texel is applied where the light pass reads the image: a texel's band is the min/max over
//! its (2r+1)² neighbourhood, r = ⌈pixel footprint in texels + ½⌉. Texels whose neighbourhood
//! is untouched cast no ray (Observation 2). Shader: `shaders/deferred_entry.wgsl`; CPU twin:
//! [`super::cpu_twin::rasterize_entry`] and [`super::cpu_twin::entry_band`].

/// The entry-point pass: its shader and dispatch.
pub struct EntryPass;

impl EntryPass {
    pub const SHADER: &'static str = "deferred_entry.wgsl";
    pub const LABEL: &'static str = "EntryPass::pipeline";

    /// Invocations per row and rows: one per camera pixel (dispatched in 8×8 workgroups).
    pub fn threads(width: u32, height: u32) -> (u32, u32) {
        (width, height)
    }
}
