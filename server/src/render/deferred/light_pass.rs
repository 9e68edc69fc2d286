//! Stage 4, the light passes (paper §5.4, Algorithm 2): one compute pass per light, one
//! invocation per light ray, front to back from the light in steps of
//! `DeferredOptions::light_step_factor` view steps (at most a camera pixel), its samples
//! pre-classified (one filtered fetch of the light volumes; the default) or post-classified
//! (8 neighbouring IDs, trilinear weights on their intensities, optionally lowered by the
//! per-voxel error). `exact` entry points (default): the ray starts where it enters the volume
//! and only attenuates (opacity only, occupancy skipping) up to the nearest depth; `paper`:
//! it starts at the nearest depth. In the band, each sample is projected into the camera, its
//! visibility looked up in the four pixels of a bilinear splat (binary search, ends first),
//! negligible ones skipped, the rest add
//!
//! ```text
//! light_colour · intensity · T_l · shading · c · σΔs · v · (A_light / A_camera)
//! ```
//!
//! with float atomics (`SHADER_FLOAT32_ATOMIC`) or fixed-point u32 `atomicAdd`. Shader:
//! `shaders/deferred_light.wgsl` (+ `lib/accum_fixed.wgsl` or `lib/accum_float.wgsl`); CPU
//! twin: [`super::cpu_twin::render_deferred_cpu`].

/// The light pass: its shader, variants and dispatch.
pub struct LightPass;

impl LightPass {
    pub const SHADER: &'static str = "deferred_light.wgsl";
    pub const LABEL: &'static str = "LightPass::pipeline";
    /// The accumulation library the shader includes (fixed point, validates everywhere).
    pub const FIXED_ACCUM: &'static str = "lib/accum_fixed.wgsl";
    pub const FLOAT_ACCUM: &'static str = "lib/accum_float.wgsl";

    /// Invocations per row and rows: one light ray per light-image texel (8×8 workgroups).
    pub fn threads(side: u32) -> (u32, u32) {
        (side, side)
    }
}
