//! The deferred light-space renderer (the paper's stages 2–4; docs/deferred.md) on the
//! clustered representation of stage 1.
//!
//! ```no_run
//! use mmvi::render::{Algorithm, GpuContext, Renderer, Scene};
//! # fn clustered() -> mmvi::transform::ClusteredVolume { unimplemented!() }
//! let ctx = GpuContext::new()?;
//! let mut renderer = Renderer::new(&ctx)?;
//! // IDs + cluster table (and the decoded intensities, so that `standard` and `reference`
//! // render the same data from the same handle).
//! let handle = renderer.upload_clustered("demo", &clustered())?;
//! // The fused table and bind group are made at the first deferred frame.
//! let frame = renderer.render(&handle, &Scene::default(), Algorithm::Deferred, 256, 256)?;
//! let stats = frame.stats.deferred.as_ref().unwrap();
//! println!("{} light rays cast, {} skipped", stats.light_rays_cast, stats.light_rays_skipped);
//! # Ok::<(), mmvi::render::RenderError>(())
//! ```
//!
//! Per frame: pre-classification of the cluster table when the transfer functions changed
//! ([`clustered_gpu`]), the visibility pass ([`visibility`]), per light the entry-point pass
//! ([`entry_points`]) and the light pass ([`light_pass`]) into one accumulation buffer, the
//! resolve ([`resolve`]). [`cpu_twin`] holds the CPU versions of all of them. `docs/deferred.md`
//! explains the method, where it differs from the paper, and the measured error.

use std::time::Instant;

use bytemuck::Zeroable;
use serde::{Deserialize, Serialize};

use super::chunks::{self, CancelToken, SlicedPass};
use super::gpu::GpuContext;
use super::pipeline_cache::{PipelineCache, PipelineId, PipelineSpec};
use super::scene::{EntryPoints, LightClassification, MAX_LIGHTS, Scene};
use super::shader_lib;
use super::uniforms::FrameUniform;
use super::volume_gpu::Sampling;
use super::{Algorithm, Frame, RenderError, RenderStats, Renderer, Result, VolumeHandle, check_size};

pub mod clustered_gpu;
pub mod cpu_twin;
pub mod entry_points;
pub mod frame;
pub mod light_pass;
pub mod light_volumes;
pub mod resolve;
pub mod uniforms;
pub mod visibility;

pub use clustered_gpu::{ClusteredGpu, check_clustered};
pub use cpu_twin::render_deferred_cpu;

use entry_points::EntryPass;
use frame::{DeferredFrame, FrameKey};
use light_pass::LightPass;
use light_volumes::LightVolumesPass;
use resolve::{PreclassifyPass, ResolvePass};
use uniforms::{
    DFLAG_FLOAT_ACCUM, DFLAG_KEEP_LINEAR, DFLAG_PAPER_ENTRY, DeferredUniform, FrameGeometry, LightCamera,
    LightSlot, SLOT_STRIDE, counter, fixed_point_scale, light_side, pixel_area,
};
use visibility::VisibilityPass;

/// How the visibility pass classifies its samples (`quality.vis_classification` of the scene).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum VisClassification {
    /// Pre-classified nearest voxel: one ID fetch plus one fused-table fetch (the paper's).
    Pre,
    /// Post-classified: 8 IDs, trilinear intensities, then the transfer functions (what the
    /// light pass and the reference do). The default: it halves the error of the six test
    /// placements against `pre` for about 1.8 × the visibility pass (docs/deferred.md).
    #[default]
    Post,
}

/// How light contributions are accumulated.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Accumulation {
    /// Float atomics where the adapter has `SHADER_FLOAT32_ATOMIC`, fixed point otherwise.
    #[default]
    Auto,
    /// `atomic<f32>` add (an error where the adapter lacks the feature).
    Float,
    /// Fixed-point u32 `atomicAdd`.
    FixedPoint,
}

/// Settings of the deferred renderer that are not part of the scene (the scene has
/// `quality.layers`, `entry_points`, `light_oversampling` and `step_voxels`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DeferredOptions {
    /// A visibility node is added when the accumulated opacity changed by more than this.
    pub node_threshold: f32,
    pub accumulation: Accumulation,
    /// Error-aware post-classification: trilinear weights × (1 − strength × voxel error);
    /// 0 = off (plain trilinear, what the reference integrates).
    pub error_aware_strength: f32,
    /// Light samples whose visibility (times splat weight) is below this are skipped.
    pub negligible_visibility: f32,
    /// A light ray stops when its transmittance falls below this.
    pub light_termination: f32,
    /// Before the nearest depth (where samples only attenuate the light), a light ray takes
    /// one sample per this many steps (1 = every step; at most 8).
    pub attenuation_stride: u32,
    /// The light rays' step in view steps (`quality.step_voxels`), at most a camera pixel at
    /// the volume centre and at least a quarter of the view step; in [0.25, 4].
    pub light_step_factor: f32,
    /// Time each pass (timestamp queries, or one submission per pass with a CPU clock).
    pub pass_timing: bool,
    /// Read the visibility nodes, the last entry image and the accumulation buffer back
    /// ([`Renderer::deferred_debug`]; tests).
    pub debug_readback: bool,
}

/// The attenuation stride of [`DeferredOptions`] by default (its error is in docs/deferred.md).
pub const DEFAULT_ATTENUATION_STRIDE: u32 = 2;

/// The light step factor of [`DeferredOptions`] by default: light samples two view steps
/// apart, or one camera pixel where that is shorter. A light sample is splatted into pixels,
/// so samples finer than a pixel along the ray add work but no resolution; the opacity
/// correction keeps the transmittance. Against 1: half the band samples at 64² (a third
/// fewer at 128², where the pixel is the shorter), NAE within 0.0001 on the six placements
/// (docs/deferred.md).
pub const DEFAULT_LIGHT_STEP_FACTOR: f32 = 2.0;

impl Default for DeferredOptions {
    fn default() -> Self {
        DeferredOptions {
            node_threshold: 0.01,
            accumulation: Accumulation::Auto,
            error_aware_strength: 0.0,
            negligible_visibility: 1e-3,
            light_termination: 0.01,
            attenuation_stride: DEFAULT_ATTENUATION_STRIDE,
            light_step_factor: DEFAULT_LIGHT_STEP_FACTOR,
            pass_timing: true,
            debug_readback: false,
        }
    }
}

fn option_err(field: &str, message: String) -> RenderError {
    RenderError::Scene { field: format!("deferred.{field}"), message }
}

impl DeferredOptions {
    pub fn validate(&self) -> Result<()> {
        let check = |field: &str, v: f32, lo: f32, hi: f32| {
            if !v.is_finite() || v < lo || v > hi {
                Err(option_err(field, format!("{v} is out of range [{lo}, {hi}]")))
            } else {
                Ok(())
            }
        };
        check("node_threshold", self.node_threshold, 0.0, 1.0)?;
        check("error_aware_strength", self.error_aware_strength, 0.0, 100.0)?;
        check("negligible_visibility", self.negligible_visibility, 0.0, 1.0)?;
        check("light_termination", self.light_termination, 0.0, 1.0)?;
        check("light_step_factor", self.light_step_factor, 0.25, 4.0)?;
        if !(1..=8).contains(&self.attenuation_stride) {
            return Err(option_err(
                "attenuation_stride",
                format!("{} is out of range [1, 8]", self.attenuation_stride),
            ));
        }
        Ok(())
    }
}

/// Time of one pass.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PassTime {
    /// `preclassify`, `light_volumes`, `visibility`, `entry[l]`, `light[l]`, `resolve`.
    pub pass: String,
    pub ms: f64,
}

/// What a deferred frame did, pass by pass.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DeferredStats {
    /// Visibility layers used: `quality.layers`, or fewer where the W × H × L × 8-byte
    /// visibility buffer would exceed the adapter's buffer limits (see [`fit_layers`]).
    pub layers: u32,
    /// `quality.layers` as the scene asked.
    pub layers_requested: u32,
    pub entry_points: EntryPoints,
    /// `clustered` (ID volume + cluster table) or `raw` (a volume uploaded without one: the
    /// modalities themselves, every sample post-classified).
    pub source: String,
    pub vis_classification: VisClassification,
    /// How the light passes classified their samples (`quality.light_classification`; always
    /// `post` on the raw path).
    pub light_classification: LightClassification,
    /// Whether this frame rebuilt the light volumes (the fused table changed, or first use).
    pub light_volumes_built: bool,
    /// GPU bytes of the light volumes (fused RGBA + gradient, 16 per voxel; 0 until a frame
    /// with pre-classified light samples made them).
    pub light_volume_bytes: u64,
    /// `float` or `fixed-point`.
    pub accumulation: String,
    /// Side of the light images (texels).
    pub light_image_side: u32,
    /// Footprint radius of the entry points (texels).
    pub entry_dilation: u32,
    /// `timestamps`, `cpu` (one submission per pass) or `none`.
    pub timing: String,
    pub passes: Vec<PassTime>,
    /// Whether the cluster table was pre-classified in this frame.
    pub preclassified: bool,
    pub visibility_samples: u64,
    pub hit_pixels: u64,
    pub node_merges: u64,
    pub entry_texel_writes: u64,
    pub light_rays_cast: u64,
    pub light_rays_skipped: u64,
    /// Light rays stopped by `T_l` below the termination threshold.
    pub light_rays_terminated: u64,
    /// Light samples before the nearest depth (opacity only).
    pub attenuation_samples: u64,
    /// Light samples between the nearest and farthest depth.
    pub band_samples: u64,
    /// Band samples splatted into the camera image.
    pub splats: u64,
    /// Additions of held splats to the accumulation buffer (consecutive splats of a ray into
    /// the same four pixels are summed first and added once: up to 12 atomics each).
    #[serde(default)]
    pub splat_flushes: u64,
    /// Band samples skipped for negligible visibility.
    pub negligible_samples: u64,
    /// light_rays_skipped / (cast + skipped).
    pub skipped_share: f64,
    /// GPU bytes of this frame's buffers (the same for any number of lights).
    pub frame_gpu_bytes: u64,
    /// Of which the visibility functions (W × H × L × 8).
    pub visibility_bytes: u64,
}

/// Debug readback of the last deferred frame ([`DeferredOptions::debug_readback`]).
#[derive(Clone, Debug)]
pub struct DeferredDebug {
    pub width: u32,
    pub height: u32,
    pub layers: u32,
    /// W × H × L nodes (depth, transmittance), pixel-major.
    pub nodes: Vec<[f32; 2]>,
    /// The last light's entry image (inverted ordered nearest, ordered farthest).
    pub entry: Vec<[u32; 2]>,
    pub light_side: u32,
    /// Linear light RGB per pixel (the accumulation buffer, decoded).
    pub lights: Vec<[f32; 3]>,
    pub light_cameras: Vec<LightCamera>,
}

/// One dispatch of a deferred frame: how it is sliced, its label, pipeline and size
/// (invocations per row, rows).
#[derive(Clone, Copy)]
struct Stage<'p> {
    sliced: SlicedPass,
    label: &'static str,
    pipeline: &'p wgpu::ComputePipeline,
    threads: (u32, u32),
}

/// Which deferred pipeline.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum DeferredPass {
    Preclassify,
    LightVolumes,
    Visibility,
    Entry,
    Light,
    Resolve,
}

/// Pipeline variants (bevy-style specialization).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct DeferredKey {
    pub pass: DeferredPass,
    pub gradient_shading: bool,
    pub vis_post: bool,
    /// Pre-classified light samples (the light volumes).
    pub light_pre: bool,
    pub error_aware: bool,
    pub float_accum: bool,
    /// `None`: the clustered volume (lib/clustered.wgsl); `Some(sampling)`: the raw
    /// modalities of a volume uploaded without one (lib/deferred_raw.wgsl), sampled so.
    pub raw: Option<Sampling>,
}

impl DeferredKey {
    /// The key with the flags that do not apply to `pass` cleared.
    fn normalized(self) -> DeferredKey {
        let p = self.pass;
        DeferredKey {
            pass: p,
            gradient_shading: self.gradient_shading && p == DeferredPass::Light,
            vis_post: self.vis_post && p == DeferredPass::Visibility && self.raw.is_none(),
            light_pre: self.light_pre && p == DeferredPass::Light && self.raw.is_none(),
            error_aware: self.error_aware
                && matches!(p, DeferredPass::Visibility | DeferredPass::Light)
                && self.raw.is_none(),
            float_accum: self.float_accum && p == DeferredPass::Light,
            raw: self.raw,
        }
    }

    fn shader(self) -> &'static str {
        match self.pass {
            DeferredPass::Preclassify => PreclassifyPass::SHADER,
            DeferredPass::LightVolumes => LightVolumesPass::SHADER,
            DeferredPass::Visibility => VisibilityPass::SHADER,
            DeferredPass::Entry => EntryPass::SHADER,
            DeferredPass::Light => LightPass::SHADER,
            DeferredPass::Resolve => ResolvePass::SHADER,
        }
    }

    fn label(self) -> &'static str {
        match self.pass {
            DeferredPass::Preclassify => PreclassifyPass::LABEL,
            DeferredPass::LightVolumes => LightVolumesPass::LABEL,
            DeferredPass::Visibility => VisibilityPass::LABEL,
            DeferredPass::Entry => EntryPass::LABEL,
            DeferredPass::Light => LightPass::LABEL,
            DeferredPass::Resolve => ResolvePass::LABEL,
        }
    }

    /// Values of the WGSL overrides the shader declares.
    fn constants(self) -> Vec<(&'static str, f64)> {
        let b = |v: bool| if v { 1.0 } else { 0.0 };
        let mut c = match self.pass {
            DeferredPass::Preclassify | DeferredPass::LightVolumes => vec![("ERROR_AWARE", 0.0)],
            DeferredPass::Visibility => {
                vec![("ERROR_AWARE", b(self.error_aware)), ("VIS_POST", b(self.vis_post))]
            }
            DeferredPass::Light => {
                vec![
                    ("ERROR_AWARE", b(self.error_aware)),
                    ("GRADIENT_SHADING", b(self.gradient_shading)),
                    ("LIGHT_PRE", b(self.light_pre)),
                ]
            }
            DeferredPass::Entry | DeferredPass::Resolve => vec![],
        };
        if self.raw.is_some() {
            c.retain(|(name, _)| *name != "ERROR_AWARE");
        }
        c
    }

    /// The shader's WGSL with this key's variant includes.
    pub fn source(self) -> Result<String, shader_lib::IncludeError> {
        let mut aliases = Vec::new();
        if let Some(sampling) = self.raw {
            aliases.push(("lib/clustered.wgsl", "lib/deferred_raw.wgsl"));
            aliases.push(sampling.include());
        }
        if self.float_accum {
            aliases.push((LightPass::FIXED_ACCUM, LightPass::FLOAT_ACCUM));
        }
        shader_lib::resolve_variant(self.shader(), &aliases)
    }
}

struct Layouts {
    clustered: wgpu::BindGroupLayout,
    /// Group 0 without the light volumes, and group 1 of the pass that writes them.
    clustered_core: wgpu::BindGroupLayout,
    light_volumes_out: wgpu::BindGroupLayout,
    frame: wgpu::BindGroupLayout,
    pre: wgpu::PipelineLayout,
    light_volumes: wgpu::PipelineLayout,
    main: wgpu::PipelineLayout,
    /// Group 0 = the raw passes' layout (volumes without a clustered representation).
    raw: wgpu::PipelineLayout,
}

/// The deferred renderer's long-lived state inside a [`Renderer`]: layouts, the pipeline
/// cache, the per-frame buffers, the options (what it makes per volume, a [`ClusteredGpu`],
/// lives beside the volume in the renderer's one map of volumes).
#[derive(Default)]
pub struct DeferredState {
    layouts: Option<Layouts>,
    frame: Option<DeferredFrame>,
    options: DeferredOptions,
    debug: Option<DeferredDebug>,
}

impl DeferredState {
    /// GPU bytes of the frame buffers (uniforms included).
    pub fn gpu_bytes(&self) -> u64 {
        self.frame.as_ref().map_or(0, |f| f.gpu_bytes())
    }

    fn layouts(&mut self, ctx: &GpuContext, raw_layout: &wgpu::BindGroupLayout) -> Result<&Layouts> {
        if self.layouts.is_none() {
            let device = ctx.device();
            let l = ctx.scoped("creating the deferred renderer's layouts", || {
                let clustered = clustered_gpu::clustered_layout(device, true);
                let clustered_core = clustered_gpu::clustered_layout(device, false);
                let light_volumes_out = clustered_gpu::light_volumes_out_layout(device);
                let frame = frame::frame_layout(device);
                let light_volumes = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                    label: Some("LightVolumesPass::layout"),
                    bind_group_layouts: &[Some(&clustered_core), Some(&light_volumes_out)],
                    immediate_size: 0,
                });
                let pre = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                    label: Some("PreclassifyPass::layout"),
                    bind_group_layouts: &[Some(&clustered)],
                    immediate_size: 0,
                });
                let main = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                    label: Some("DeferredState::layout"),
                    bind_group_layouts: &[Some(&clustered), Some(&frame)],
                    immediate_size: 0,
                });
                let raw = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                    label: Some("DeferredState::raw_layout"),
                    bind_group_layouts: &[Some(raw_layout), Some(&frame)],
                    immediate_size: 0,
                });
                Layouts { clustered, clustered_core, light_volumes_out, frame, pre, light_volumes, main, raw }
            })?;
            self.layouts = Some(l);
        }
        self.layouts
            .as_ref()
            .ok_or_else(|| RenderError::Gpu { what: "deferred layouts".into(), message: "missing".into() })
    }

    /// Makes the pipeline of `key` in `cache` (the renderer's one cache) unless it is there.
    fn pipeline(
        &mut self,
        cache: &mut PipelineCache,
        ctx: &GpuContext,
        raw_layout: &wgpu::BindGroupLayout,
        key: DeferredKey,
    ) -> Result<()> {
        let key = key.normalized();
        if cache.contains(PipelineId::Deferred(key)) {
            return Ok(());
        }
        let layouts = self.layouts(ctx, raw_layout)?;
        let layout = match (key.pass, key.raw) {
            (DeferredPass::Preclassify, _) => &layouts.pre,
            (DeferredPass::LightVolumes, _) => &layouts.light_volumes,
            (_, Some(_)) => &layouts.raw,
            (_, None) => &layouts.main,
        };
        let constants = key.constants();
        let source = || key.source().map_err(|e| e.to_string());
        // The module varies with the includes only: accumulation and raw sampling.
        let variant = u64::from(key.float_accum) | key.raw.map_or(0, |s| 2 + 2 * s as u64);
        let spec = PipelineSpec {
            shader: key.shader(),
            variant,
            source: &source,
            label: key.label(),
            layout,
            constants: &constants,
        };
        cache.ensure(ctx, PipelineId::Deferred(key), &spec)?;
        Ok(())
    }
}

/// The uniform of the deferred passes for one frame.
#[allow(clippy::too_many_arguments)]
pub fn deferred_uniform(
    frame: &FrameUniform,
    scene: &Scene,
    options: &DeferredOptions,
    geometry: &FrameGeometry,
    cams: &[LightCamera],
    layers: u32,
    float_accum: bool,
    keep_linear: bool,
    counter_rows: u32,
) -> DeferredUniform {
    let mut flags = 0;
    if scene.quality.entry_points == EntryPoints::Paper {
        flags |= DFLAG_PAPER_ENTRY;
    }
    if float_accum {
        flags |= DFLAG_FLOAT_ACCUM;
    }
    if keep_linear {
        flags |= DFLAG_KEEP_LINEAR;
    }
    DeferredUniform {
        layers,
        light_side: geometry.side,
        flags,
        counter_rows,
        node_threshold: options.node_threshold,
        fixed_scale: fixed_point_scale(frame, scene, geometry.centre, geometry.radius, geometry.ds_ref),
        negligible_visibility: options.negligible_visibility,
        light_termination: options.light_termination,
        pixel_area: pixel_area(frame),
        light_depth_pad: geometry.depth_pad,
        view_pad: geometry.view_pad,
        splat_gate: geometry.gate,
        light_step: geometry.light_step,
        attenuation_stride: options.attenuation_stride as f32,
        pad0: 0.0,
        pad1: 0.0,
        dilation: geometry.dilation,
        light_index: 0,
        pad2: 0,
        pad3: 0,
        cam: cams.first().copied().unwrap_or_else(LightCamera::zeroed),
        light: frame.lights[0],
    }
}

/// The tail of the deferred uniform that makes light `l` current.
pub fn light_slot(du: &DeferredUniform, l: usize, cam: &LightCamera, frame: &FrameUniform) -> LightSlot {
    LightSlot {
        dilation: du.dilation,
        light_index: l as u32,
        pad2: 0,
        pad3: 0,
        cam: *cam,
        light: frame.lights[l.min(MAX_LIGHTS - 1)],
    }
}

/// Where a pass's timestamps go (query indices 2i, 2i + 1).
fn timestamp_slot(pass: &str, light: usize) -> u32 {
    match pass {
        "preclassify" => 0,
        "visibility" => 1,
        "resolve" => 2,
        "light_volumes" => 3 + 2 * MAX_LIGHTS as u32,
        "entry" => 3 + 2 * light as u32,
        _ => 4 + 2 * light as u32,
    }
}

/// The visibility layer count a `width` × `height` frame gets: `requested`, or else the
/// largest of 63/31/15/7 below it whose W × H × L × 8-byte buffer fits the adapter's
/// `max_storage_buffer_binding_size` and `max_buffer_size` (lavapipe allows 128 MiB: 31
/// layers up to about 735², 7 layers at 1920×1080). When not even 7 fit, `requested`, so
/// that allocating the frame fails with the limit named.
pub fn fit_layers(requested: u32, width: u32, height: u32, limits: &wgpu::Limits) -> u32 {
    let cap = limits.max_storage_buffer_binding_size.min(limits.max_buffer_size);
    let fits = |l: u32| VisibilityPass::node_bytes(width, height, l) <= cap;
    if fits(requested) {
        return requested;
    }
    [63, 31, 15, 7].into_iter().filter(|&l| l < requested).find(|&l| fits(l)).unwrap_or(requested)
}

impl Renderer {
    /// Whether `handle` has a clustered representation (can be rendered `deferred`).
    pub fn has_clustered(&self, handle: &VolumeHandle) -> bool {
        self.volumes.get(&handle.key).is_some_and(|v| v.gpu.clustered.is_some())
    }

    pub fn deferred_options(&self) -> &DeferredOptions {
        &self.deferred.options
    }

    /// Replaces the deferred renderer's options (validated).
    pub fn set_deferred_options(&mut self, options: DeferredOptions) -> Result<()> {
        options.validate()?;
        self.deferred.options = options;
        Ok(())
    }

    /// The debug readback of the last deferred frame ([`DeferredOptions::debug_readback`]).
    pub fn deferred_debug(&self) -> Option<&DeferredDebug> {
        self.deferred.debug.as_ref()
    }

    /// Renders one deferred frame (called by [`Renderer::render`] for [`Algorithm::Deferred`]).
    pub(super) fn render_deferred(
        &mut self,
        handle: &VolumeHandle,
        scene: &Scene,
        width: u32,
        height: u32,
        keep_linear: bool,
        cancel: &CancelToken,
    ) -> Result<Frame> {
        let start = Instant::now();
        self.ctx.check_lost()?;
        check_size(width, height)?;
        scene.validate()?;
        let opts = self.deferred.options.clone();
        opts.validate()?;
        let ctx = self.ctx.clone();
        let slot = self
            .volumes
            .get(&handle.key)
            .ok_or_else(|| RenderError::UnknownVolume { id: handle.id.clone() })?;
        let volume = &slot.gpu;
        // A volume without a clustered representation is rendered from its raw modalities.
        let raw_source = match (&volume.clustered, &volume.raw_bind_group) {
            (Some(_), _) => None,
            (None, Some(_)) => Some(ctx.sampling()),
            (None, None) => {
                return Err(RenderError::InvalidVolume {
                    message: format!(
                        "`{}` has neither a clustered representation nor raw modalities",
                        handle.id
                    ),
                });
            }
        };
        if raw_source.is_none() && slot.deferred.is_none() {
            let layouts = self.deferred.layouts(&ctx, &self.raw_layout)?;
            let slot = self
                .volumes
                .get_mut(&handle.key)
                .ok_or_else(|| RenderError::UnknownVolume { id: handle.id.clone() })?;
            slot.deferred =
                Some(ClusteredGpu::new(&ctx, &layouts.clustered, &layouts.clustered_core, &slot.gpu)?);
        }
        let n_lights = scene.lights.len().min(MAX_LIGHTS);
        // Pre-classified light samples need the light volumes (made once per volume).
        let light_pre = raw_source.is_none()
            && n_lights > 0
            && scene.quality.light_classification == LightClassification::Pre;
        if light_pre {
            let l = self.deferred.layouts(&ctx, &self.raw_layout)?;
            if let Some(cg) = self.volumes.get_mut(&handle.key).and_then(|s| s.deferred.as_mut()) {
                cg.ensure_light_volumes(&ctx, &l.clustered, &l.clustered_core, &l.light_volumes_out)?;
            }
        }
        let volume = self
            .volumes
            .get_mut(&handle.key)
            .map(|s| &mut s.gpu)
            .ok_or_else(|| RenderError::UnknownVolume { id: handle.id.clone() })?;
        let tfs = scene.resolve_transfer_functions(&volume.modalities, &volume.labels)?;
        let mask = volume.set_transfer_functions(&ctx, &tfs);
        let volume_bytes = volume.gpu_bytes();
        let grid = volume.grid.clone();

        let float_accum = match opts.accumulation {
            Accumulation::Auto => ctx.has_float32_atomics(),
            Accumulation::Float if !ctx.has_float32_atomics() => {
                return Err(RenderError::Gpu {
                    what: "choosing the light accumulation".into(),
                    message: format!("adapter `{}` lacks SHADER_FLOAT32_ATOMIC", ctx.adapter_name()),
                });
            }
            Accumulation::Float => true,
            Accumulation::FixedPoint => false,
        };
        let layers = fit_layers(scene.quality.layers, width, height, ctx.limits());
        if layers != scene.quality.layers {
            tracing::info!(
                requested = scene.quality.layers,
                layers,
                width,
                height,
                "deferred: fewer visibility layers, so that the visibility buffer fits the adapter's buffer limits"
            );
        }
        // GPU timestamps time whole passes: only when slicing is off (`MMVI_SLICE_MS=0`);
        // sliced passes are timed on the CPU (each slice is waited for anyway).
        let timestamps =
            opts.pass_timing && ctx.has_timestamps() && self.pacer.target() == std::time::Duration::MAX;
        let cpu_timing = opts.pass_timing && !timestamps;

        let base_key = DeferredKey {
            pass: DeferredPass::Visibility,
            gradient_shading: scene.shading.gradient_shading > 0.0,
            vis_post: scene.quality.vis_classification == VisClassification::Post,
            light_pre,
            error_aware: opts.error_aware_strength > 0.0,
            float_accum,
            raw: raw_source,
        };
        let keys = [
            DeferredPass::Preclassify,
            DeferredPass::LightVolumes,
            DeferredPass::Visibility,
            DeferredPass::Entry,
            DeferredPass::Light,
            DeferredPass::Resolve,
        ]
        .map(|pass| DeferredKey { pass, ..base_key }.normalized());
        for k in keys {
            if (k.pass == DeferredPass::Preclassify && raw_source.is_some())
                || (k.pass == DeferredPass::LightVolumes && !light_pre)
            {
                continue;
            }
            self.deferred.pipeline(&mut self.pipelines, &ctx, &self.raw_layout, k)?;
        }
        let mut fu = FrameUniform::new(scene, &grid, width, height);
        fu.visible_mask = mask;
        let (_, _, centre, radius) = super::uniforms::bounds(&grid);
        let side = light_side(&fu, centre, radius, scene.quality.light_oversampling);
        let fkey =
            FrameKey { width, height, layers, side, keep_linear, debug: opts.debug_readback, timestamps };
        if self.deferred.frame.as_ref().is_none_or(|f| f.key != fkey) {
            self.deferred.frame = None; // free the old buffers first
            let layout = &self.deferred.layouts(&ctx, &self.raw_layout)?.frame;
            self.deferred.frame = Some(DeferredFrame::new(&ctx, layout, fkey)?);
        }

        let (geometry, cams) =
            FrameGeometry::new(&fu, &grid, side, scene.quality.step_voxels, opts.light_step_factor);
        let DeferredState { frame, .. } = &mut self.deferred;
        let pipelines = &self.pipelines;
        let Some(frame) = frame.as_ref() else {
            return Err(RenderError::Gpu {
                what: "deferred frame".into(),
                message: "missing buffers".into(),
            });
        };
        let (mut cg, raw_group) = match self.volumes.get_mut(&handle.key) {
            Some(super::VolumeSlot { gpu, deferred }) => (deferred.as_mut(), gpu.raw_bind_group.as_ref()),
            None => (None, None),
        };
        let du = deferred_uniform(
            &fu,
            scene,
            &opts,
            &geometry,
            &cams,
            layers,
            float_accum,
            keep_linear,
            frame.counter_rows,
        );
        let q = ctx.queue();
        q.write_buffer(&frame.frame_uniform, 0, bytemuck::bytes_of(&fu));
        q.write_buffer(&frame.deferred_uniform, 0, bytemuck::bytes_of(&du));
        let mut slots = vec![0u8; (SLOT_STRIDE as usize) * MAX_LIGHTS];
        for (l, cam) in cams.iter().enumerate().take(MAX_LIGHTS) {
            let slot = light_slot(&du, l, cam, &fu);
            let size = std::mem::size_of::<LightSlot>();
            slots[l * SLOT_STRIDE as usize..][..size].copy_from_slice(bytemuck::bytes_of(&slot));
        }
        q.write_buffer(&frame.light_slots, 0, &slots);

        let pipe = |pass: DeferredPass| {
            pipelines.get(PipelineId::Deferred(DeferredKey { pass, ..base_key }.normalized())).ok_or_else(
                || RenderError::Gpu {
                    what: "deferred pipelines".into(),
                    message: format!("{pass:?} missing"),
                },
            )
        };
        let p_pre = if raw_source.is_none() { Some(pipe(DeferredPass::Preclassify)?) } else { None };
        let p_volumes = if light_pre { Some(pipe(DeferredPass::LightVolumes)?) } else { None };
        let (p_vis, p_entry, p_light, p_resolve) = (
            pipe(DeferredPass::Visibility)?,
            pipe(DeferredPass::Entry)?,
            pipe(DeferredPass::Light)?,
            pipe(DeferredPass::Resolve)?,
        );
        let what = format!("rendering deferred {width}x{height}");
        let ts = |pass: &str, light: usize| {
            frame.queries.as_ref().map(|qs| {
                let s = timestamp_slot(pass, light);
                wgpu::ComputePassTimestampWrites {
                    query_set: qs,
                    beginning_of_pass_write_index: Some(2 * s),
                    end_of_pass_write_index: Some(2 * s + 1),
                }
            })
        };
        let new_encoder = || {
            ctx.device().create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("DeferredState::render"),
            })
        };
        // The passes, in order. Each is dispatched in row slices, every slice its own
        // submission, with the cancellation checked between them (`chunks.rs`); with GPU
        // timestamps the passes go whole into one submission instead.
        let sliced = !timestamps;
        let pacer = &mut self.pacer;
        let rows_offset = crate::render::uniforms::ROW_SLICE_OFFSET;
        let mut cpu_times: Vec<PassTime> = Vec::new();
        let mut encoder = new_encoder();
        let t0 = Instant::now();
        let preclassified = match (cg.as_deref_mut(), p_pre) {
            (Some(cg), Some(p_pre)) => cg.prepare(
                &ctx,
                &mut encoder,
                p_pre,
                &tfs,
                mask,
                opts.error_aware_strength,
                ts("preclassify", 0),
            ),
            _ => false,
        };
        if preclassified && cpu_timing {
            let done = std::mem::replace(&mut encoder, new_encoder());
            ctx.wait(ctx.queue().submit([done.finish()]), &what)?;
            cpu_times.push(PassTime { pass: "preclassify".into(), ms: t0.elapsed().as_secs_f64() * 1e3 });
        }
        let t0 = Instant::now();
        let light_volumes_built = match (cg.as_deref_mut(), p_volumes) {
            (Some(cg), Some(p)) => cg.record_light_volumes(&mut encoder, p, ts("light_volumes", 0)),
            _ => false,
        };
        if light_volumes_built && cpu_timing {
            let done = std::mem::replace(&mut encoder, new_encoder());
            ctx.wait(ctx.queue().submit([done.finish()]), &what)?;
            cpu_times.push(PassTime { pass: "light_volumes".into(), ms: t0.elapsed().as_secs_f64() * 1e3 });
        }
        let light_volume_bytes =
            cg.as_deref().and_then(|c| c.light_volumes.as_ref()).map_or(0, |lv| lv.bytes);
        let bg0 = match (raw_source, cg.as_deref(), raw_group) {
            (None, Some(cg), _) => &cg.bind_group,
            (Some(_), _, Some(g)) => g,
            _ => {
                return Err(RenderError::Gpu {
                    what: "deferred bind groups".into(),
                    message: "missing".into(),
                });
            }
        };
        if !sliced {
            // Whole passes: every dispatch covers all its rows.
            q.write_buffer(&frame.frame_uniform, rows_offset, bytemuck::bytes_of(&[0u32, u32::MAX]));
        }
        // One stage: a pass over `rows` rows `threads` invocations wide, timed on the CPU as
        // `name` when GPU timestamps are off; `last` records the readback copies after it.
        let mut pass = |encoder: &mut wgpu::CommandEncoder,
                        stage: Stage<'_>,
                        name: String,
                        tw: Option<wgpu::ComputePassTimestampWrites<'_>>,
                        last: bool|
         -> Result<()> {
            let t0 = Instant::now();
            let Stage { sliced: sp, label, pipeline, threads: (threads, rows) } = stage;
            let record = |encoder: &mut wgpu::CommandEncoder,
                          groups: (u32, u32),
                          tw: Option<wgpu::ComputePassTimestampWrites<'_>>| {
                let mut cpass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                    label: Some(label),
                    timestamp_writes: tw,
                });
                cpass.set_pipeline(pipeline);
                cpass.set_bind_group(0, bg0, &[]);
                cpass.set_bind_group(1, &frame.bind_group, &[]);
                cpass.dispatch_workgroups(groups.0, groups.1, 1);
            };
            if !sliced {
                record(encoder, (threads.div_ceil(8), rows.div_ceil(8)), tw);
                if last {
                    frame.record_copies(encoder);
                    let sub = ctx.queue().submit([std::mem::replace(encoder, new_encoder()).finish()]);
                    ctx.wait(sub, &what)?;
                }
            } else {
                let shape = chunks::PassShape { pass: sp, width: threads, height: rows, max_rows: u32::MAX };
                chunks::for_each_slice(pacer, cancel, shape, &what, |row, n| {
                    q.write_buffer(&frame.frame_uniform, rows_offset, bytemuck::bytes_of(&[row, n]));
                    record(encoder, (threads.div_ceil(8), n.div_ceil(8)), None);
                    if last && row + n >= rows {
                        frame.record_copies(encoder);
                    }
                    let done = std::mem::replace(encoder, new_encoder());
                    ctx.wait(ctx.queue().submit([done.finish()]), &what)
                })?;
            }
            if cpu_timing {
                cpu_times.push(PassTime { pass: name, ms: t0.elapsed().as_secs_f64() * 1e3 });
            }
            Ok(())
        };
        // The frame's stages: visibility, then entry points and light rays per light, then the
        // resolve into the image.
        let visibility = Stage {
            sliced: SlicedPass::Visibility,
            label: "VisibilityPass::dispatch",
            pipeline: p_vis,
            threads: VisibilityPass::threads(width, height),
        };
        let entry = Stage {
            sliced: SlicedPass::Entry,
            label: "EntryPass::dispatch",
            pipeline: p_entry,
            threads: EntryPass::threads(width, height),
        };
        let light = Stage {
            sliced: SlicedPass::Light,
            label: "LightPass::dispatch",
            pipeline: p_light,
            threads: LightPass::threads(side),
        };
        let resolve = Stage {
            sliced: SlicedPass::Resolve,
            label: "ResolvePass::dispatch",
            pipeline: p_resolve,
            threads: ResolvePass::threads(width, height),
        };
        encoder.clear_buffer(&frame.counters, 0, None);
        encoder.clear_buffer(&frame.accum, 0, None);
        pass(&mut encoder, visibility, "visibility".into(), ts("visibility", 0), false)?;
        for l in 0..n_lights {
            encoder.clear_buffer(&frame.entry, 0, None);
            frame.select_light(&mut encoder, l);
            pass(&mut encoder, entry, format!("entry[{l}]"), ts("entry", l), false)?;
            pass(&mut encoder, light, format!("light[{l}]"), ts("light", l), false)?;
        }
        pass(&mut encoder, resolve, "resolve".into(), ts("resolve", 0), true)?;
        drop(encoder);
        let read = frame.read(&ctx)?;
        ctx.take_errors(&what)?;

        let passes = match &read.timestamps {
            Some(t) => {
                let period = ctx.queue().get_timestamp_period() as f64;
                let dt = |s: u32| {
                    let (a, b) = (
                        t.get(2 * s as usize).copied().unwrap_or(0),
                        t.get(2 * s as usize + 1).copied().unwrap_or(0),
                    );
                    b.saturating_sub(a) as f64 * period * 1e-6
                };
                let mut v = Vec::new();
                if preclassified {
                    v.push(PassTime { pass: "preclassify".into(), ms: dt(0) });
                }
                if light_volumes_built {
                    v.push(PassTime {
                        pass: "light_volumes".into(),
                        ms: dt(timestamp_slot("light_volumes", 0)),
                    });
                }
                v.push(PassTime { pass: "visibility".into(), ms: dt(1) });
                for l in 0..n_lights {
                    v.push(PassTime { pass: format!("entry[{l}]"), ms: dt(timestamp_slot("entry", l)) });
                    v.push(PassTime { pass: format!("light[{l}]"), ms: dt(timestamp_slot("light", l)) });
                }
                v.push(PassTime { pass: "resolve".into(), ms: dt(2) });
                v
            }
            None => cpu_times,
        };
        let c = read.counters;
        let cast = c[counter::RAYS_CAST];
        let skipped = c[counter::RAYS_SKIPPED];
        let light_samples = c[counter::ATTEN_SAMPLES] + c[counter::BAND_SAMPLES];
        let stats = DeferredStats {
            layers,
            layers_requested: scene.quality.layers,
            entry_points: scene.quality.entry_points,
            source: if raw_source.is_some() { "raw" } else { "clustered" }.into(),
            vis_classification: if raw_source.is_some() {
                VisClassification::Post
            } else {
                scene.quality.vis_classification
            },
            light_classification: if light_pre || (raw_source.is_none() && n_lights == 0) {
                scene.quality.light_classification
            } else {
                LightClassification::Post
            },
            light_volumes_built,
            light_volume_bytes,
            accumulation: if float_accum { "float" } else { "fixed-point" }.into(),
            light_image_side: side,
            entry_dilation: geometry.dilation,
            timing: if timestamps {
                "timestamps"
            } else if cpu_timing {
                "cpu"
            } else {
                "none"
            }
            .into(),
            passes,
            preclassified,
            visibility_samples: c[counter::VIS_SAMPLES],
            hit_pixels: c[counter::VIS_HIT_PIXELS],
            node_merges: c[counter::VIS_MERGES],
            entry_texel_writes: c[counter::ENTRY_WRITES],
            light_rays_cast: cast,
            light_rays_skipped: skipped,
            light_rays_terminated: c[counter::RAYS_TERMINATED],
            attenuation_samples: c[counter::ATTEN_SAMPLES],
            band_samples: c[counter::BAND_SAMPLES],
            splats: c[counter::SPLATS],
            splat_flushes: c[counter::SPLAT_FLUSHES],
            negligible_samples: c[counter::NEGLIGIBLE],
            skipped_share: if cast + skipped > 0 { skipped as f64 / (cast + skipped) as f64 } else { 0.0 },
            frame_gpu_bytes: frame.gpu_bytes(),
            visibility_bytes: frame.visibility_bytes(),
        };
        self.deferred.debug = read.debug.map(|(nodes, entry, accum)| {
            let scale = du.fixed_scale;
            let lights = accum
                .chunks_exact(3)
                .map(|p| {
                    std::array::from_fn(
                        |i| if float_accum { f32::from_bits(p[i]) } else { p[i] as f32 / scale },
                    )
                })
                .collect();
            DeferredDebug {
                width,
                height,
                layers,
                nodes,
                entry,
                light_side: side,
                lights,
                light_cameras: cams.clone(),
            }
        });
        Ok(Frame {
            width,
            height,
            rgba8: read.rgba8,
            linear: read.linear,
            stats: RenderStats {
                algorithm: Algorithm::Deferred,
                width,
                height,
                adapter: ctx.adapter_name().to_string(),
                render_ms: start.elapsed().as_secs_f64() * 1e3,
                samples: stats.visibility_samples + light_samples,
                view_samples: stats.visibility_samples,
                shadow_samples: light_samples,
                lights: scene.lights.len() as u32,
                volume_gpu_bytes: volume_bytes,
                frame_gpu_bytes: stats.frame_gpu_bytes,
                deferred: Some(stats),
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fit_layers_keeps_the_request_when_it_fits_and_steps_down_otherwise() {
        let lavapipe = wgpu::Limits {
            max_storage_buffer_binding_size: 128 << 20,
            max_buffer_size: 1 << 30,
            ..wgpu::Limits::default()
        };
        assert_eq!(fit_layers(31, 512, 512, &lavapipe), 31);
        assert_eq!(fit_layers(63, 256, 256, &lavapipe), 63);
        // 1024² × 31 × 8 = 248 MiB > 128 MiB; 15 layers = 120 MiB fit.
        assert_eq!(fit_layers(31, 1024, 1024, &lavapipe), 15);
        assert_eq!(fit_layers(63, 1280, 800, &lavapipe), 15);
        assert_eq!(fit_layers(31, 1920, 1080, &lavapipe), 7);
        // Never more than asked, and nothing fits at 4096²: the request stands (and the
        // frame allocation names the limit).
        assert_eq!(fit_layers(7, 1024, 1024, &lavapipe), 7);
        assert_eq!(fit_layers(31, 4096, 4096, &lavapipe), 31);
        // max_buffer_size counts too.
        let small = wgpu::Limits { max_buffer_size: 64 << 20, ..lavapipe };
        assert_eq!(fit_layers(31, 1024, 1024, &small), 7);
    }

    fn validate(name: &str, text: &str, caps: naga::valid::Capabilities) {
        let module = naga::front::wgsl::parse_str(text)
            .unwrap_or_else(|e| panic!("{name}: {}", e.emit_to_string_with_path(text, name)));
        naga::valid::Validator::new(naga::valid::ValidationFlags::all(), caps)
            .validate(&module)
            .unwrap_or_else(|e| panic!("{name}: {}", e.emit_to_string_with_path(text, name)));
    }

    /// Every pipeline variant parses and validates: clustered or raw source (both sampling
    /// variants), fixed-point or float accumulation (the float one needs the float-atomics
    /// capability; shader_lib's own test covers the default sources).
    #[test]
    fn every_deferred_variant_validates() {
        let passes = [
            DeferredPass::Preclassify,
            DeferredPass::LightVolumes,
            DeferredPass::Visibility,
            DeferredPass::Entry,
            DeferredPass::Light,
            DeferredPass::Resolve,
        ];
        let mut count = 0;
        for raw in [None, Some(Sampling::Filtered), Some(Sampling::Manual)] {
            for float_accum in [false, true] {
                for pass in passes {
                    if matches!(pass, DeferredPass::Preclassify | DeferredPass::LightVolumes) && raw.is_some()
                    {
                        continue;
                    }
                    let key = DeferredKey {
                        pass,
                        gradient_shading: true,
                        vis_post: true,
                        light_pre: true,
                        error_aware: true,
                        float_accum,
                        raw,
                    }
                    .normalized();
                    let text = key.source().unwrap();
                    let caps = if key.float_accum {
                        assert!(text.contains("atomic<f32>"));
                        naga::valid::Capabilities::SHADER_FLOAT32_ATOMIC
                    } else {
                        if pass == DeferredPass::Light {
                            assert!(text.contains("atomic<u32>"), "fixed-point accumulation");
                        }
                        naga::valid::Capabilities::default()
                    };
                    validate(&format!("{key:?}"), &text, caps);
                    count += 1;
                }
            }
        }
        assert_eq!(count, 2 * 6 + 2 * 2 * 4);
    }

    #[test]
    fn keys_drop_flags_that_do_not_apply() {
        let k = DeferredKey {
            pass: DeferredPass::Entry,
            gradient_shading: true,
            vis_post: true,
            light_pre: true,
            error_aware: true,
            float_accum: true,
            raw: None,
        };
        let n = k.normalized();
        assert!(!n.gradient_shading && !n.vis_post && !n.light_pre && !n.error_aware && !n.float_accum);
        let l = DeferredKey { pass: DeferredPass::Light, ..k }.normalized();
        assert!(l.gradient_shading && !l.vis_post && l.light_pre && l.error_aware && l.float_accum);
        let raw = DeferredKey { raw: Some(Sampling::Manual), ..l }.normalized();
        assert!(!raw.light_pre, "the raw path post-classifies its light samples");
    }

    #[test]
    fn options_are_validated() {
        assert!(DeferredOptions::default().validate().is_ok());
        let bad = DeferredOptions { node_threshold: f32::NAN, ..Default::default() };
        assert!(bad.validate().unwrap_err().to_string().contains("deferred.node_threshold"));
        let bad = DeferredOptions { light_termination: 2.0, ..Default::default() };
        assert!(bad.validate().is_err());
    }
}
