//! One cache of shader modules and compute pipelines for every renderer of a [`Renderer`]
//! (`standard`, `reference`, the deferred passes): a module per shader and include variant,
//! compiled once, and a pipeline per renderer key (its overrides and layout), created once.
//!
//! [`Renderer`]: super::Renderer

use std::collections::HashMap;

use super::deferred::DeferredKey;
use super::gpu::GpuContext;
use super::{PipelineKey, RenderError, Result};

/// Which pipeline: a ray caster's key or a deferred pass's.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum PipelineId {
    Raycast(PipelineKey),
    Deferred(DeferredKey),
}

/// What it takes to make a pipeline that is not cached yet.
pub struct PipelineSpec<'a> {
    /// The shader file (`shaders/…`), also the module's label.
    pub shader: &'static str,
    /// The include variant of the module: two specs with the same shader and variant share
    /// one module.
    pub variant: u64,
    /// The WGSL of this variant (includes resolved); called only to compile the module.
    pub source: &'a dyn Fn() -> std::result::Result<String, String>,
    pub label: &'static str,
    pub layout: &'a wgpu::PipelineLayout,
    /// Values of the WGSL overrides.
    pub constants: &'a [(&'static str, f64)],
}

/// Shader modules by (shader, variant) and pipelines by [`PipelineId`].
#[derive(Default)]
pub struct PipelineCache {
    modules: HashMap<(&'static str, u64), wgpu::ShaderModule>,
    pipelines: HashMap<PipelineId, wgpu::ComputePipeline>,
}

impl PipelineCache {
    /// The cached pipeline of `id`, if made.
    pub fn get(&self, id: PipelineId) -> Option<&wgpu::ComputePipeline> {
        self.pipelines.get(&id)
    }

    /// Whether the pipeline of `id` is made.
    pub fn contains(&self, id: PipelineId) -> bool {
        self.pipelines.contains_key(&id)
    }

    /// The pipeline of `id`, made from `spec` (and its module compiled) on first use. Errors
    /// name the shader or the pipeline.
    pub fn ensure(
        &mut self,
        ctx: &GpuContext,
        id: PipelineId,
        spec: &PipelineSpec<'_>,
    ) -> Result<&wgpu::ComputePipeline> {
        if !self.pipelines.contains_key(&id) {
            let device = ctx.device();
            let mkey = (spec.shader, spec.variant);
            if let std::collections::hash_map::Entry::Vacant(slot) = self.modules.entry(mkey) {
                let text = (spec.source)()
                    .map_err(|e| RenderError::Gpu { what: format!("loading {}", spec.shader), message: e })?;
                let module = ctx.scoped(&format!("compiling {}", spec.shader), || {
                    device.create_shader_module(wgpu::ShaderModuleDescriptor {
                        label: Some(spec.shader),
                        source: wgpu::ShaderSource::Wgsl(text.into()),
                    })
                })?;
                slot.insert(module);
            }
            let module = &self.modules[&mkey];
            let pipeline = ctx.scoped(&format!("creating {}", spec.label), || {
                device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                    label: Some(spec.label),
                    layout: Some(spec.layout),
                    module,
                    entry_point: Some("main"),
                    compilation_options: wgpu::PipelineCompilationOptions {
                        constants: spec.constants,
                        ..Default::default()
                    },
                    cache: None,
                })
            })?;
            self.pipelines.insert(id, pipeline);
        }
        Ok(&self.pipelines[&id])
    }

    /// Modules and pipelines made so far (tests, diagnostics).
    pub fn counts(&self) -> (usize, usize) {
        (self.modules.len(), self.pipelines.len())
    }
}
