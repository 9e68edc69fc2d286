//! Clustering on the GPU (issue #19 part 2): the assignment steps of stage 1 as a wgpu compute
//! pass (`shaders/transform_assign.wgsl`), the centre update on the CPU.
//!
//! What runs where:
//! - **GPU**: for a batch of query vectors (a merged point's mean and axis weights, or a
//!   voxel's intensities and weights), the nearest and the second-nearest centre under the
//!   query's own diagonal metric, by brute force over all K centres (one invocation per
//!   query; all of them read the same centre at the same time). That is the Lloyd assignment of the merged points ([`super::kmeans`]), the
//!   per-point pass and the voxel pass of the refinement ([`super::refine`]): the searches
//!   the CPU path does in its k-d tree.
//! - **CPU**: which queries need a search at all (Hamerly's bounds for the points, the cell
//!   bound for the voxels, exactly as on the CPU path), the centre update (weighted sums per
//!   cluster in point order, or per fixed voxel group in voxel order: the same sums in the
//!   same order as the CPU path), seeding, splitting and the error report.
//!
//! The GPU's answer is exact nearest-centre search like the tree's, with the same tie rule
//! (the smaller index), so the two paths give the same clusters except where two centres are
//! within rounding of each other (the shader's distance may round differently, e.g. fused
//! multiply-adds), and a different choice there can move later iterations a little. The
//! second-nearest distance is exact, so the GPU path's Hamerly lower bounds are tighter than
//! the tree's and it searches fewer points after the first iteration.
//!
//! Determinism: the assignment of a query is a pure function of the centres and the query;
//! batches are sized from K and the adapter, not from timing; sums stay on the CPU in a fixed
//! order. The same adapter and driver give the same result run after run.
//!
//! Device choice ([`ClusterDevice`], `mmvi transform --device`): `cpu`, `gpu` (the adapter
//! `MMVI_ADAPTER` names, else the best one, software adapters included) or `auto`: the GPU
//! only where wgpu finds a hardware adapter (the renderer's rule,
//! [`crate::render::backend::resolve_auto`]); where the only adapter is a software one
//! (lavapipe/llvmpipe) `auto` keeps the CPU path, which is faster there.

use std::collections::HashMap;
use std::sync::Mutex;

use bytemuck::{Pod, Zeroable};
use serde::Serialize;

use super::{Progress, TransformError};
use crate::render::backend::{BackendKind, is_software, resolve_auto};
use crate::render::{GpuContext, GpuOptions, RenderError, shader_lib};

/// The WGSL file of the assignment pass.
pub const SHADER: &str = "transform_assign.wgsl";
/// Threads per workgroup (`WORKGROUP` in the shader).
const WORKGROUP: u32 = 64;
/// Distance evaluations per dispatch on a software adapter (a dispatch then takes well under a
/// second on 2 cores, so a cancel between dispatches acts within a second) and on a hardware one.
const WORK_PER_DISPATCH_SOFTWARE: u64 = 1 << 26;
const WORK_PER_DISPATCH_HARDWARE: u64 = 1 << 31;
/// Most queries per dispatch.
const MAX_QUERIES_PER_DISPATCH: u64 = 1 << 22;
/// Most workgroups along one dispatch axis (wgpu's default limit).
const MAX_GROUPS_X: u32 = 65_535;

/// Where stage 1 clusters.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ClusterDevice {
    /// The CPU path (k-d tree and bounds on rayon).
    #[default]
    Cpu,
    /// The GPU path on the adapter `MMVI_ADAPTER` names, else the best one (software adapters
    /// included: lavapipe runs it, slowly).
    Gpu,
    /// The GPU path where wgpu finds a hardware adapter, else the CPU path.
    Auto,
}

impl ClusterDevice {
    pub fn name(self) -> &'static str {
        match self {
            ClusterDevice::Cpu => "cpu",
            ClusterDevice::Gpu => "gpu",
            ClusterDevice::Auto => "auto",
        }
    }
}

impl std::fmt::Display for ClusterDevice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for ClusterDevice {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.trim().to_ascii_lowercase().as_str() {
            "cpu" => Ok(ClusterDevice::Cpu),
            "gpu" => Ok(ClusterDevice::Gpu),
            "auto" => Ok(ClusterDevice::Auto),
            other => Err(format!("unknown device `{other}`: expected cpu, gpu or auto")),
        }
    }
}

/// Mirrors WGSL `struct AssignInfo` (shaders/transform_assign.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct AssignUniform {
    pub queries: u32,
    pub centres: u32,
    pub groups_x: u32,
    pub pad0: u32,
}

/// The nearest centre of a query, its squared distance and the second-smallest squared
/// distance (∞ where there is only one centre).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Nearest {
    pub index: u32,
    pub d1: f32,
    pub d2: f32,
}

fn gpu_error(e: RenderError) -> TransformError {
    TransformError::Gpu(e.to_string())
}

/// The assignment pass on one device. Pipelines are built per modality count and kept.
pub struct GpuAssigner {
    ctx: GpuContext,
    layout: wgpu::BindGroupLayout,
    pipeline_layout: wgpu::PipelineLayout,
    module: wgpu::ShaderModule,
    pipelines: Mutex<HashMap<usize, wgpu::ComputePipeline>>,
    software: bool,
}

impl std::fmt::Debug for GpuAssigner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuAssigner").field("adapter", &self.ctx.adapter_summary()).finish_non_exhaustive()
    }
}

impl GpuAssigner {
    /// A device from `options` and the pass on it.
    pub fn new(options: &GpuOptions) -> Result<GpuAssigner, TransformError> {
        GpuAssigner::with_context(GpuContext::with_options(options).map_err(gpu_error)?)
    }

    /// The pass on an existing device.
    pub fn with_context(ctx: GpuContext) -> Result<GpuAssigner, TransformError> {
        let text = shader_lib::resolve(SHADER).map_err(|e| TransformError::Gpu(format!("{SHADER}: {e}")))?;
        let device = ctx.device();
        let entry = |binding: u32, ty: wgpu::BufferBindingType| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer { ty, has_dynamic_offset: false, min_binding_size: None },
            count: None,
        };
        let (module, layout, pipeline_layout) = ctx
            .scoped(&format!("compiling {SHADER}"), || {
                let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
                    label: Some(SHADER),
                    source: wgpu::ShaderSource::Wgsl(text.into()),
                });
                let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
                    label: Some("GpuAssigner::layout"),
                    entries: &[
                        // Parameters in a storage buffer, not a uniform one (lavapipe leaks a
                        // shader variant per uniform value; render/shader_lib.rs).
                        entry(0, wgpu::BufferBindingType::Storage { read_only: true }),
                        entry(1, wgpu::BufferBindingType::Storage { read_only: true }),
                        entry(2, wgpu::BufferBindingType::Storage { read_only: true }),
                        entry(3, wgpu::BufferBindingType::Storage { read_only: false }),
                    ],
                });
                let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                    label: Some("GpuAssigner::pipeline_layout"),
                    bind_group_layouts: &[Some(&layout)],
                    immediate_size: 0,
                });
                (module, layout, pipeline_layout)
            })
            .map_err(gpu_error)?;
        let software = is_software(&ctx.adapter_summary());
        Ok(GpuAssigner {
            ctx,
            layout,
            pipeline_layout,
            module,
            pipelines: Mutex::new(HashMap::new()),
            software,
        })
    }

    /// The device `device` asks for: `None` for the CPU path. `gpu` fails with a clear error
    /// where no adapter or device is to be had; `auto` falls back to the CPU (and says why in
    /// the log).
    pub fn open(device: ClusterDevice) -> Result<Option<GpuAssigner>, TransformError> {
        match device {
            ClusterDevice::Cpu => Ok(None),
            ClusterDevice::Gpu => {
                let g = GpuAssigner::new(&GpuOptions::from_env())?;
                tracing::info!(adapter = %g.ctx.adapter_summary(), "transform: clustering on the GPU (asked for)");
                Ok(Some(g))
            }
            ClusterDevice::Auto => {
                let options = GpuOptions::from_env();
                let (kind, reason) = resolve_auto(&GpuContext::list_adapters(), options.adapter.as_deref());
                if kind != BackendKind::Gpu {
                    tracing::info!(%reason, "transform: clustering on the CPU");
                    return Ok(None);
                }
                match GpuAssigner::new(&options) {
                    Ok(g) => {
                        tracing::info!(%reason, "transform: clustering on the GPU");
                        Ok(Some(g))
                    }
                    Err(e) => {
                        tracing::warn!(error = %e, "transform: no GPU device, clustering on the CPU");
                        Ok(None)
                    }
                }
            }
        }
    }

    pub fn context(&self) -> &GpuContext {
        &self.ctx
    }

    /// `gpu: <adapter>` for reports.
    pub fn describe(&self) -> String {
        format!("gpu: {}", self.ctx.adapter_summary())
    }

    fn pipeline(&self, vecs: usize) -> Result<wgpu::ComputePipeline, TransformError> {
        let mut cache =
            self.pipelines.lock().map_err(|_| TransformError::Gpu("pipeline cache poisoned".into()))?;
        if let Some(p) = cache.get(&vecs) {
            return Ok(p.clone());
        }
        let device = self.ctx.device();
        let constants = [("VECS", vecs as f64)];
        let pipeline = self
            .ctx
            .scoped("creating the transform assignment pipeline", || {
                device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                    label: Some("GpuAssigner::pipeline"),
                    layout: Some(&self.pipeline_layout),
                    module: &self.module,
                    entry_point: Some("main"),
                    compilation_options: wgpu::PipelineCompilationOptions {
                        constants: &constants,
                        ..Default::default()
                    },
                    cache: None,
                })
            })
            .map_err(gpu_error)?;
        cache.insert(vecs, pipeline.clone());
        Ok(pipeline)
    }

    /// Queries per dispatch for `k` centres of `dims` modalities: a fixed amount of work per
    /// dispatch (less on a software adapter), within the buffer limits; a multiple of the
    /// workgroup size.
    pub fn batch_queries(&self, k: usize, dims: usize) -> usize {
        let work = if self.software { WORK_PER_DISPATCH_SOFTWARE } else { WORK_PER_DISPATCH_HARDWARE };
        let limits = self.ctx.limits();
        let binding = limits.max_storage_buffer_binding_size.min(limits.max_buffer_size);
        let by_buffer = binding / (32 * vecs_of(dims) as u64).max(12);
        let q = (work / k.max(1) as u64).clamp(WORKGROUP as u64, MAX_QUERIES_PER_DISPATCH).min(by_buffer);
        (q / WORKGROUP as u64).max(1) as usize * WORKGROUP as usize
    }

    /// For each query (`dims` values then `dims` weights, `queries.len() / (2 dims)` of them),
    /// the nearest and second-nearest of `centres` (`K × dims`). Looks at
    /// `progress.cancelled()` between dispatches.
    pub fn nearest2(
        &self,
        centres: &[f32],
        dims: usize,
        queries: &[f32],
        progress: &dyn Progress,
    ) -> Result<Vec<Nearest>, TransformError> {
        let stride = 2 * dims;
        if dims == 0 || !queries.len().is_multiple_of(stride) || !centres.len().is_multiple_of(dims) {
            return Err(TransformError::Gpu(format!(
                "nearest2: {} query floats and {} centre floats do not fit {dims} modalities",
                queries.len(),
                centres.len()
            )));
        }
        let count = queries.len() / stride;
        let k = centres.len() / dims;
        if count == 0 {
            return Ok(Vec::new());
        }
        if k == 0 {
            return Ok(vec![Nearest { index: u32::MAX, d1: f32::INFINITY, d2: f32::INFINITY }; count]);
        }
        if k > u32::MAX as usize {
            return Err(TransformError::Gpu(format!("{k} centres exceed the u32 index")));
        }
        let vecs = vecs_of(dims);
        if vecs > 2 {
            return Err(TransformError::Gpu(format!("{dims} modalities: the GPU pass takes at most 8")));
        }
        let pipeline = self.pipeline(vecs)?;
        let ctx = &self.ctx;
        let device = ctx.device();
        let batch = self.batch_queries(k, dims).min(count);
        // Padded to whole vec4s with zeros (a zero weight and a zero difference add nothing).
        let width = 4 * vecs;
        let mut padded = vec![0f32; k * width];
        for (p, c) in padded.chunks_exact_mut(width).zip(centres.chunks_exact(dims)) {
            p[..dims].copy_from_slice(c);
        }
        let centre_bytes = (padded.len() * 4) as u64;
        let query_bytes = (batch * 2 * width * 4) as u64;
        let out_bytes = (batch * 3 * 4) as u64;
        ctx.check_buffer("the cluster centres", centre_bytes).map_err(gpu_error)?;
        ctx.check_buffer("the query batch", query_bytes).map_err(gpu_error)?;
        let (uniform, centre_buf, query_buf, out_buf, readback, bind_group) = ctx
            .scoped("allocating the transform assignment buffers", || {
                let buffer = |label: &str, size: u64, usage: wgpu::BufferUsages| {
                    device.create_buffer(&wgpu::BufferDescriptor {
                        label: Some(label),
                        size: size.max(16),
                        usage,
                        mapped_at_creation: false,
                    })
                };
                use wgpu::BufferUsages as U;
                let uniform = buffer("GpuAssigner::uniform", 16, U::STORAGE | U::COPY_DST);
                let centre_buf = buffer("GpuAssigner::centres", centre_bytes, U::STORAGE | U::COPY_DST);
                let query_buf = buffer("GpuAssigner::queries", query_bytes, U::STORAGE | U::COPY_DST);
                let out_buf = buffer("GpuAssigner::nearest", out_bytes, U::STORAGE | U::COPY_SRC);
                let readback = buffer("GpuAssigner::readback", out_bytes, U::MAP_READ | U::COPY_DST);
                let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
                    label: Some("GpuAssigner::bind_group"),
                    layout: &self.layout,
                    entries: &[
                        wgpu::BindGroupEntry { binding: 0, resource: uniform.as_entire_binding() },
                        wgpu::BindGroupEntry { binding: 1, resource: centre_buf.as_entire_binding() },
                        wgpu::BindGroupEntry { binding: 2, resource: query_buf.as_entire_binding() },
                        wgpu::BindGroupEntry { binding: 3, resource: out_buf.as_entire_binding() },
                    ],
                });
                (uniform, centre_buf, query_buf, out_buf, readback, bind_group)
            })
            .map_err(gpu_error)?;
        ctx.queue().write_buffer(&centre_buf, 0, bytemuck::cast_slice(&padded));
        let mut packed = vec![0f32; batch * 2 * width];
        let mut out = Vec::with_capacity(count);
        for chunk in queries.chunks(batch * stride) {
            if progress.cancelled() {
                return Err(TransformError::Cancelled);
            }
            let n = chunk.len() / stride;
            let groups = (n as u32).div_ceil(WORKGROUP);
            let groups_x = groups.min(MAX_GROUPS_X);
            let groups_y = groups.div_ceil(groups_x);
            let info = AssignUniform { queries: n as u32, centres: k as u32, groups_x, pad0: 0 };
            ctx.queue().write_buffer(&uniform, 0, bytemuck::bytes_of(&info));
            for (p, q) in packed.chunks_exact_mut(2 * width).zip(chunk.chunks_exact(stride)) {
                p[..dims].copy_from_slice(&q[..dims]);
                p[width..width + dims].copy_from_slice(&q[dims..]);
            }
            ctx.queue().write_buffer(&query_buf, 0, bytemuck::cast_slice(&packed[..n * 2 * width]));
            let mut encoder =
                device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("GpuAssigner") });
            {
                let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                    label: Some("GpuAssigner::dispatch"),
                    timestamp_writes: None,
                });
                pass.set_pipeline(&pipeline);
                pass.set_bind_group(0, &bind_group, &[]);
                pass.dispatch_workgroups(groups_x, groups_y, 1);
            }
            encoder.copy_buffer_to_buffer(&out_buf, 0, &readback, 0, (n * 12) as u64);
            ctx.queue().submit([encoder.finish()]);
            let bytes = ctx.read_buffers(&[&readback], "the cluster assignment").map_err(gpu_error)?;
            let bytes = bytes
                .first()
                .and_then(|b| b.get(..n * 12))
                .ok_or_else(|| TransformError::Gpu("reading the assignment back: short readback".into()))?;
            let word =
                |b: &[u8], i: usize| u32::from_le_bytes([b[4 * i], b[4 * i + 1], b[4 * i + 2], b[4 * i + 3]]);
            let dist = |bits: u32| {
                let d = f32::from_bits(bits);
                if d >= f32::MAX { f32::INFINITY } else { d }
            };
            out.extend(bytes.chunks_exact(12).map(|b| Nearest {
                index: word(b, 0),
                d1: dist(word(b, 1)),
                d2: dist(word(b, 2)),
            }));
        }
        ctx.take_errors("the cluster assignment").map_err(gpu_error)?;
        Ok(out)
    }
}

/// vec4s per vector of `dims` modalities in the shader.
fn vecs_of(dims: usize) -> usize {
    dims.div_ceil(4).max(1)
}

/// The same search on the CPU, brute force in the shader's order (tests compare the two).
pub fn nearest2_cpu(centres: &[f32], dims: usize, query: &[f32]) -> Nearest {
    let (x, w) = query.split_at(dims);
    let (mut d1, mut d2, mut i1) = (f32::INFINITY, f32::INFINITY, u32::MAX);
    for (c, cc) in centres.chunks_exact(dims).enumerate() {
        let mut s = 0f32;
        for t in 0..dims {
            let e = x[t] - cc[t];
            s += w[t] * e * e;
        }
        if s < d1 {
            d2 = d1;
            d1 = s;
            i1 = c as u32;
        } else if s < d2 {
            d2 = s;
        }
    }
    Nearest { index: i1, d1, d2 }
}
