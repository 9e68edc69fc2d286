//! The light-volume pass (issue 13, parts 1 and 2; docs/deferred.md, stage 4): after every
//! pre-classification of the cluster table, per voxel the fused RGBA of its cluster and the
//! gradient of that fused alpha at the voxel centre (world units) into two rgba16float 3D
//! textures, so that a pre-classified light sample is one hardware-filtered fetch and shading
//! a splat another. Shader: `shaders/deferred_light_volumes.wgsl`; the textures and the
//! recording are [`super::ClusteredGpu`]'s; CPU twin: [`super::cpu_twin::LightVolumes`].

/// The light-volume pass: its shader.
pub struct LightVolumesPass;

impl LightVolumesPass {
    pub const SHADER: &'static str = "deferred_light_volumes.wgsl";
    pub const LABEL: &'static str = "LightVolumesPass::pipeline";
}
