//! The GPU renderers: headless wgpu context, scene model, volume upload, the `standard` ray
//! caster and the exact `reference` (single scattering with shadow rays), plus a CPU twin of
//! both; the paper's `deferred` renderer lives in [`deferred`] and builds on them.
//!
//! # Public API
//!
//! ```no_run
//! use mmvi::render::{Algorithm, GpuContext, Renderer, Scene};
//! # fn volume() -> mmvi::volume::ResampledVolume { unimplemented!() }
//! let ctx = GpuContext::new()?; // MMVI_ADAPTER picks the adapter by name
//! let mut renderer = Renderer::new(&ctx)?;
//! let handle = renderer.upload("demo", &volume())?; // handle.gpu_bytes() = GPU memory held
//! let scene = Scene::from_json_str(r#"{"camera": {"azimuth_deg": 45}}"#)?;
//! let frame = renderer.render(&handle, &scene, Algorithm::Reference, 512, 512)?;
//! assert_eq!(frame.rgba8.len(), 512 * 512 * 4); // 8-bit sRGB, alpha 255
//! println!("{} ms on {}", frame.stats.render_ms, frame.stats.adapter);
//! renderer.release(&handle);
//! # Ok::<(), mmvi::render::RenderError>(())
//! ```
//!
//! - [`GpuContext`] (`gpu.rs`) owns the device and queue; cheap to clone. Errors wgpu reports
//!   are captured (never panics); a lost device gives [`RenderError::DeviceLost`]
//!   (`is_device_lost()`), after which the caller recreates the context, the renderer and
//!   its volumes.
//! - [`Renderer`] owns layouts, a pipeline cache keyed by [`PipelineKey`], the uploaded
//!   volumes ([`GpuVolume`], behind [`VolumeHandle`]s) and the per-frame buffers (reused while
//!   the image size stays the same). It is `Send` and meant to live on one render thread
//!   (the service's); calls block until the GPU is done (polls time out after
//!   `MMVI_GPU_TIMEOUT_SECS`, default 600 s).
//! - Signatures: `GpuContext::new() -> Result<GpuContext>`,
//!   `GpuContext::with_options(&GpuOptions)`, `Renderer::new(&GpuContext) -> Result<Renderer>`,
//!   `Renderer::upload(&mut self, id: &str, &ResampledVolume) -> Result<VolumeHandle>`,
//!   `Renderer::upload_clustered(&mut self, id: &str, &ClusteredVolume) -> Result<VolumeHandle>`,
//!   `Renderer::render(&mut self, &VolumeHandle, &Scene, Algorithm, width: u32, height: u32)
//!   -> Result<Frame>` (and `render_linear`, which also reads back linear RGB),
//!   `Renderer::release(&mut self, &VolumeHandle) -> bool`, `Renderer::gpu_bytes(&self)`.
//!   `Frame { width, height, rgba8, linear, stats: RenderStats { algorithm, width, height,
//!   adapter, render_ms, samples, view_samples, shadow_samples, lights, volume_gpu_bytes,
//!   frame_gpu_bytes } }`.
//! - Errors ([`RenderError`]): bad input (`is_bad_input()`: scene field, image size, unknown
//!   volume, too large for the adapter or the memory budget, an algorithm a renderer lacks) is
//!   the caller's to report; `is_device_lost()` means recreate; the rest are GPU failures.
//! - [`Scene`] (`scene.rs`) is the one JSON shape of CLI, REST and WebSocket;
//!   [`scene::merge`] applies partial updates (JSON merge patch). See `docs/scene.md`.
//! - [`render_cpu`] (`cpu_reference.rs`) renders the same integral on the CPU (tiny sizes).
//! - [`output`] has the sRGB encoding, NAE and atomic PNG writing.
//!
//! Shaders live in `shaders/` (one per pipeline) and `shaders/lib/` (included code), embedded
//! by [`shader_lib`].

use std::collections::HashMap;
use std::time::Instant;

use serde::{Deserialize, Serialize};

pub mod backend;
pub mod chunks;
pub mod clip;
pub mod cpu;
pub mod cpu_reference;
pub mod deferred;
pub mod error;
pub mod frame;
pub mod gpu;
pub mod output;
pub mod pipeline_cache;
pub mod reference;
pub mod scene;
pub mod shader_lib;
pub mod slice;
pub mod standard;
pub mod test_scenes;
pub mod uniforms;
pub mod volume_gpu;
pub mod wgsl_constants;
#[cfg(test)]
mod wgsl_layout;

pub use chunks::{CancelToken, ChunkPacer};
pub use cpu_reference::render_cpu;
pub use error::{RenderError, Result};
pub use gpu::{GpuContext, GpuOptions, LiveGpuObjects};
pub use scene::Scene;
pub use volume_gpu::{GpuVolume, Sampling};

use crate::volume::ResampledVolume;
use frame::FrameResources;
use pipeline_cache::{PipelineCache, PipelineId, PipelineSpec};
use reference::ReferencePass;
use standard::StandardPass;
use uniforms::{FLAG_KEEP_LINEAR, FrameUniform};

/// The largest image side the renderers accept.
pub const MAX_IMAGE_SIDE: u32 = 8192;

/// Which renderer.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Algorithm {
    /// Multimodal ray casting, no shadows (the paper's Table 1 baseline).
    Standard,
    /// Single scattering with a shadow ray per sample and light: the ground truth.
    Reference,
    /// The paper's deferred light-space method (`deferred/`, docs/deferred.md).
    Deferred,
}

impl Algorithm {
    pub fn name(self) -> &'static str {
        match self {
            Algorithm::Standard => "standard",
            Algorithm::Reference => "reference",
            Algorithm::Deferred => "deferred",
        }
    }
}

impl std::fmt::Display for Algorithm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Algorithm {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s.trim().to_ascii_lowercase().as_str() {
            "standard" => Ok(Algorithm::Standard),
            "reference" => Ok(Algorithm::Reference),
            "deferred" => Ok(Algorithm::Deferred),
            other => Err(format!("unknown algorithm `{other}` (standard, reference, deferred)")),
        }
    }
}

/// What a frame cost.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RenderStats {
    pub algorithm: Algorithm,
    pub width: u32,
    pub height: u32,
    /// Adapter name.
    pub adapter: String,
    /// Wall time of `render` (upload of uniforms, dispatches, readback).
    pub render_ms: f64,
    /// Samples classified: view samples + shadow samples (skipped empty space not counted).
    pub samples: u64,
    pub view_samples: u64,
    pub shadow_samples: u64,
    pub lights: u32,
    /// GPU bytes of the volume rendered (textures, TF, occupancy).
    pub volume_gpu_bytes: u64,
    /// GPU bytes of this frame's buffers.
    pub frame_gpu_bytes: u64,
    /// Per-pass figures of the deferred renderer.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub deferred: Option<deferred::DeferredStats>,
}

/// A rendered image: 8-bit sRGB RGBA (alpha 255), rows top to bottom.
#[derive(Clone, Debug)]
pub struct Frame {
    pub width: u32,
    pub height: u32,
    pub rgba8: Vec<u8>,
    /// Linear RGB + coverage (1 − transmittance) per pixel, before clamping and encoding;
    /// only from [`Renderer::render_linear`] and the CPU twin.
    pub linear: Option<Vec<f32>>,
    pub stats: RenderStats,
}

impl Frame {
    /// Linear RGBA of pixel (x, y), if the frame kept the linear image.
    pub fn linear_at(&self, x: u32, y: u32) -> Option<[f32; 4]> {
        let l = self.linear.as_ref()?;
        let i = 4 * (y as usize * self.width as usize + x as usize);
        l.get(i..i + 4).map(|s| [s[0], s[1], s[2], s[3]])
    }
}

/// Checks an image size against [`MAX_IMAGE_SIDE`].
pub fn check_size(width: u32, height: u32) -> Result<()> {
    if width == 0 || height == 0 || width > MAX_IMAGE_SIDE || height > MAX_IMAGE_SIDE {
        return Err(RenderError::ImageSize { width, height, max: MAX_IMAGE_SIDE });
    }
    Ok(())
}

/// An uploaded volume. Cheap to clone; valid until [`Renderer::release`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct VolumeHandle {
    key: u64,
    id: String,
    gpu_bytes: u64,
    modalities: Vec<String>,
    dims: [usize; 3],
}

impl VolumeHandle {
    /// The id given to `upload`.
    pub fn id(&self) -> &str {
        &self.id
    }
    /// GPU bytes the volume holds.
    pub fn gpu_bytes(&self) -> u64 {
        self.gpu_bytes
    }
    pub fn modalities(&self) -> &[String] {
        &self.modalities
    }
    pub fn dims(&self) -> [usize; 3] {
        self.dims
    }
}

/// Which compute pass.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Pass {
    Standard,
    Reference,
}

/// Pipeline variants (bevy-style specialization): one compiled pipeline per key.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct PipelineKey {
    pub pass: Pass,
    /// How the modalities are sampled (`lib/raw_sampling.wgsl` variant).
    pub sampling: Sampling,
    /// Gradient shading compiled in (WGSL override `GRADIENT_SHADING`).
    pub gradient_shading: bool,
}

// The service creates the renderer and moves it into its render thread.
const _: () = {
    const fn assert_send<T: Send>() {}
    assert_send::<Renderer>();
    assert_send::<GpuContext>();
    assert_send::<Frame>();
};

/// One uploaded volume and what the deferred renderer made for it (fused table, light
/// volumes, bind group; on its first deferred frame): one owner, freed together.
struct VolumeSlot {
    gpu: GpuVolume,
    deferred: Option<deferred::ClusteredGpu>,
}

/// The long-lived renderer: layouts, pipeline cache, volumes, per-frame buffers.
pub struct Renderer {
    ctx: GpuContext,
    raw_layout: wgpu::BindGroupLayout,
    frame_layout: wgpu::BindGroupLayout,
    raycast_layout: wgpu::PipelineLayout,
    /// The shader modules and pipelines of every renderer here.
    pipelines: PipelineCache,
    volumes: HashMap<u64, VolumeSlot>,
    next_key: u64,
    frame: Option<FrameResources>,
    /// The deferred renderer's layouts, pipelines and frame buffers.
    deferred: deferred::DeferredState,
    /// Slice sizes of every pass (`chunks.rs`).
    pacer: ChunkPacer,
}

impl Renderer {
    pub fn new(ctx: &GpuContext) -> Result<Renderer> {
        ctx.check_lost()?;
        let device = ctx.device();
        let (raw_layout, frame_layout, raycast_layout) =
            ctx.scoped("creating the renderer's layouts", || {
                let raw = volume_gpu::raw_volume_layout(device, ctx.sampling());
                let frame = frame::frame_layout(device);
                let pl = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                    label: Some("Renderer::raycast_layout"),
                    bind_group_layouts: &[Some(&raw), Some(&frame)],
                    immediate_size: 0,
                });
                (raw, frame, pl)
            })?;
        Ok(Renderer {
            ctx: ctx.clone(),
            raw_layout,
            frame_layout,
            raycast_layout,
            pipelines: PipelineCache::default(),
            volumes: HashMap::new(),
            next_key: 1,
            frame: None,
            deferred: deferred::DeferredState::default(),
            pacer: ChunkPacer::from_env(),
        })
    }

    /// How long one slice of a pass should take (default 40 ms): the longest a
    /// [`CancelToken`] waits to take effect. `Duration::MAX` renders whole passes.
    pub fn set_slice_target(&mut self, target: std::time::Duration) {
        self.pacer.set_target(target);
    }

    pub fn context(&self) -> &GpuContext {
        &self.ctx
    }

    /// Uploads a resampled volume (raw modalities). Errors: too many modalities, dims over
    /// `max_texture_dimension_3d`, over the memory budget, GPU out of memory.
    pub fn upload(&mut self, id: &str, volume: &ResampledVolume) -> Result<VolumeHandle> {
        let v = GpuVolume::upload_raw(&self.ctx, &self.raw_layout, self.ctx.sampling(), id, volume)?;
        Ok(self.insert(id, v))
    }

    /// Uploads a clustered volume (`.mmvi`): the decoded intensities for `standard` and
    /// `reference`, and the ID volume + cluster table ([`GpuVolume::clustered`]) for the
    /// deferred passes.
    pub fn upload_clustered(
        &mut self,
        id: &str,
        volume: &crate::transform::ClusteredVolume,
    ) -> Result<VolumeHandle> {
        deferred::check_clustered(volume)?;
        let v = GpuVolume::upload_clustered(&self.ctx, &self.raw_layout, self.ctx.sampling(), id, volume)?;
        Ok(self.insert(id, v))
    }

    /// Uploads a volume with its clustered representation: the raw modalities of `raw` for
    /// `standard` and `reference`, the ID volume + cluster table of `clustered` (on the same
    /// grid, with the same modalities) for the deferred passes. For data transformed on the
    /// fly ([`crate::transform::cluster_for_rendering`]); a `.mmvi` alone is
    /// [`Renderer::upload_clustered`].
    pub fn upload_with_clusters(
        &mut self,
        id: &str,
        raw: &ResampledVolume,
        clustered: &crate::transform::ClusteredVolume,
    ) -> Result<VolumeHandle> {
        deferred::check_clustered(clustered)?;
        let v = GpuVolume::upload_with_clusters(
            &self.ctx,
            &self.raw_layout,
            self.ctx.sampling(),
            id,
            raw,
            clustered,
        )?;
        Ok(self.insert(id, v))
    }

    fn insert(&mut self, id: &str, v: GpuVolume) -> VolumeHandle {
        let key = self.next_key;
        self.next_key += 1;
        let handle = VolumeHandle {
            key,
            id: id.to_string(),
            gpu_bytes: v.gpu_bytes(),
            modalities: v.modalities.clone(),
            dims: v.grid.dims,
        };
        self.volumes.insert(key, VolumeSlot { gpu: v, deferred: None });
        handle
    }

    /// Frees a volume's GPU memory. Returns whether it was loaded.
    pub fn release(&mut self, handle: &VolumeHandle) -> bool {
        self.volumes.remove(&handle.key).is_some()
    }

    /// The GPU volume behind a handle (for passes built on this renderer).
    pub fn gpu_volume(&self, handle: &VolumeHandle) -> Option<&GpuVolume> {
        self.volumes.get(&handle.key).map(|s| &s.gpu)
    }

    /// GPU bytes of every loaded volume plus the frame buffers.
    pub fn gpu_bytes(&self) -> u64 {
        self.volumes
            .values()
            .map(|s| s.gpu.gpu_bytes() + s.deferred.as_ref().map_or(0, |d| d.gpu_bytes()))
            .sum::<u64>()
            + self.frame.as_ref().map_or(0, |f| f.gpu_bytes())
            + self.deferred.gpu_bytes()
    }

    /// Renders one frame. Errors name what is wrong (scene field, size, volume, GPU).
    pub fn render(
        &mut self,
        volume: &VolumeHandle,
        scene: &Scene,
        algorithm: Algorithm,
        width: u32,
        height: u32,
    ) -> Result<Frame> {
        self.render_impl(volume, scene, algorithm, width, height, false, &CancelToken::new())
    }

    /// [`Renderer::render`] that stops between two slices of GPU work once `cancel` is
    /// cancelled (or past its deadline), with [`RenderError::Cancelled`]. The image of a frame
    /// that completes is the same as [`Renderer::render`]'s.
    pub fn render_cancellable(
        &mut self,
        volume: &VolumeHandle,
        scene: &Scene,
        algorithm: Algorithm,
        width: u32,
        height: u32,
        cancel: &CancelToken,
    ) -> Result<Frame> {
        self.render_impl(volume, scene, algorithm, width, height, false, cancel)
    }

    /// [`Renderer::render`], also reading back the linear image ([`Frame::linear`]).
    pub fn render_linear(
        &mut self,
        volume: &VolumeHandle,
        scene: &Scene,
        algorithm: Algorithm,
        width: u32,
        height: u32,
    ) -> Result<Frame> {
        self.render_impl(volume, scene, algorithm, width, height, true, &CancelToken::new())
    }

    fn pipeline(&mut self, key: PipelineKey) -> Result<&wgpu::ComputePipeline> {
        let (shader, label) = match key.pass {
            Pass::Standard => (StandardPass::SHADER, StandardPass::LABEL),
            Pass::Reference => (ReferencePass::SHADER, ReferencePass::LABEL),
        };
        let source =
            || shader_lib::resolve_variant(shader, &[key.sampling.include()]).map_err(|e| e.to_string());
        let constants = [("GRADIENT_SHADING", if key.gradient_shading { 1.0 } else { 0.0 })];
        let spec = PipelineSpec {
            shader,
            variant: key.sampling as u64,
            source: &source,
            label,
            layout: &self.raycast_layout,
            constants: &constants,
        };
        self.pipelines.ensure(&self.ctx, PipelineId::Raycast(key), &spec)
    }

    #[allow(clippy::too_many_arguments)] // the public entry points' arguments, passed on
    fn render_impl(
        &mut self,
        handle: &VolumeHandle,
        scene: &Scene,
        algorithm: Algorithm,
        width: u32,
        height: u32,
        keep_linear: bool,
        cancel: &CancelToken,
    ) -> Result<Frame> {
        let start = Instant::now();
        self.ctx.check_lost()?;
        check_size(width, height)?;
        scene.validate()?;
        self.pacer.begin_frame();
        let (pass, rows_per_dispatch) = match algorithm {
            Algorithm::Standard => (Pass::Standard, StandardPass::rows_per_dispatch(width, height)),
            Algorithm::Reference => (Pass::Reference, ReferencePass::rows_per_dispatch(width, height)),
            Algorithm::Deferred => {
                return self.render_deferred(handle, scene, width, height, keep_linear, cancel);
            }
        };
        let ctx = self.ctx.clone();
        let volume = self
            .volumes
            .get_mut(&handle.key)
            .map(|s| &mut s.gpu)
            .ok_or_else(|| RenderError::UnknownVolume { id: handle.id.clone() })?;
        let tfs = scene.resolve_transfer_functions(&volume.modalities, &volume.labels)?;
        let mask = volume.set_transfer_functions(&ctx, &tfs);
        let volume_bytes = volume.gpu_bytes();
        let grid = volume.grid.clone();

        if !self.frame.as_ref().is_some_and(|f| f.fits(width, height, keep_linear)) {
            self.frame = None; // free the old buffers first
            self.frame = Some(FrameResources::new(&ctx, &self.frame_layout, width, height, keep_linear)?);
        }
        let key = PipelineKey {
            pass,
            sampling: self.ctx.sampling(),
            gradient_shading: scene.shading.gradient_shading > 0.0,
        };
        self.pipeline(key)?;
        let pipeline = self.pipelines.get(PipelineId::Raycast(key)).ok_or_else(|| RenderError::Gpu {
            what: "ray-casting pipelines".into(),
            message: format!("{:?} missing", key.pass),
        })?;
        let frame = self
            .frame
            .as_ref()
            .ok_or_else(|| RenderError::Gpu { what: "frame buffers".into(), message: "missing".into() })?;
        let volume = &self.volumes[&handle.key].gpu;
        let raw_bind_group = volume.raw_bind_group.as_ref().ok_or_else(|| RenderError::InvalidVolume {
            message: format!("`{}` has no raw modalities on the GPU", handle.id),
        })?;

        let mut uniform = FrameUniform::new(scene, &grid, width, height);
        uniform.visible_mask = mask;
        if keep_linear {
            uniform.flags |= FLAG_KEEP_LINEAR;
        }
        let what = format!("rendering {algorithm} {width}x{height}");
        let sliced = match pass {
            Pass::Standard => chunks::SlicedPass::Standard,
            Pass::Reference => chunks::SlicedPass::Reference,
        };
        let mut first = true;
        let shape = chunks::PassShape { pass: sliced, width, height, max_rows: rows_per_dispatch };
        chunks::for_each_slice(&mut self.pacer, cancel, shape, &what, |row, rows| {
            uniform.first_row = row;
            uniform.rows = rows;
            ctx.queue().write_buffer(&frame.uniform, 0, bytemuck::bytes_of(&uniform));
            let mut encoder = ctx
                .device()
                .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("Renderer::render") });
            if first {
                encoder.clear_buffer(&frame.counters, 0, None);
                first = false;
            }
            {
                let mut cpass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                    label: Some(match pass {
                        Pass::Standard => "StandardPass::dispatch",
                        Pass::Reference => "ReferencePass::dispatch",
                    }),
                    timestamp_writes: None,
                });
                cpass.set_pipeline(pipeline);
                cpass.set_bind_group(0, raw_bind_group, &[]);
                cpass.set_bind_group(1, &frame.bind_group, &[]);
                cpass.dispatch_workgroups(width.div_ceil(8), rows.div_ceil(8), 1);
            }
            if row + rows >= height {
                frame.record_copies(&mut encoder);
            }
            let submission = ctx.queue().submit([encoder.finish()]);
            ctx.wait(submission, &what)
        })?;
        let read = frame.read(&ctx)?;
        ctx.take_errors(&what)?;
        Ok(Frame {
            width,
            height,
            rgba8: read.rgba8,
            linear: read.linear,
            stats: RenderStats {
                algorithm,
                width,
                height,
                adapter: ctx.adapter_name().to_string(),
                render_ms: start.elapsed().as_secs_f64() * 1e3,
                samples: read.view_samples + read.shadow_samples,
                view_samples: read.view_samples,
                shadow_samples: read.shadow_samples,
                lights: scene.lights.len() as u32,
                volume_gpu_bytes: volume_bytes,
                frame_gpu_bytes: frame.gpu_bytes(),
                deferred: None,
            },
        })
    }
}
