//! The clustered volume on the GPU (paper §5.1; docs/deferred.md): the ID volume (r16uint or
//! r32uint 3D), the cluster table (rgba16uint 2D, four modalities per texel, rows wrapped over
//! the texture), the optional per-voxel error (r8uint 3D), and the pre-classified table (one
//! fused RGBA per cluster) that a compute pass (`shaders/deferred_preclassify.wgsl`) rebuilds
//! after every transfer-function change, and the light volumes (one rgba16float texel per
//! voxel: the fused RGBA of its cluster and the gradient of the fused alpha) that
//! `shaders/deferred_light_volumes.wgsl` rebuilds after the table, for pre-classified light
//! samples (`quality.light_classification = pre`). Bind group 0 of every deferred pass
//! (`shaders/lib/clustered.wgsl`) also holds the grid uniform, transfer functions and
//! occupancy grid of the [`GpuVolume`] the clustered volume was uploaded beside.

use super::super::gpu::GpuContext;
use super::super::scene::TransferFunction;
use super::super::uniforms::{MAX_MODALITIES, VolumeUniform};
use super::super::volume_gpu::GpuVolume;
use super::super::{RenderError, Result};
use super::uniforms::{ClusterUniform, MAX_TEXELS_PER_ROW};
use crate::transform::ClusteredVolume;
use crate::volume::ReferenceGrid;
use bytemuck::Zeroable;

/// The grid uniform of a volume with `modalities` channels (what `GpuVolume` binds).
pub fn volume_uniform(grid: &ReferenceGrid, labels: &[bool]) -> VolumeUniform {
    VolumeUniform::new(grid, labels)
}

/// Checks what the deferred passes need of a clustered volume: 1..=8 modalities, an ID per
/// voxel, every ID below K, at least one cluster, an error volume of the right length.
pub fn check_clustered(v: &ClusteredVolume) -> Result<()> {
    let n = v.modalities.len();
    if n == 0 || v.table.modalities != n {
        return Err(RenderError::InvalidVolume {
            message: format!(
                "clustered volume `{}` has {n} modalities but a table of {} columns",
                v.name, v.table.modalities
            ),
        });
    }
    if n > MAX_MODALITIES {
        return Err(RenderError::TooManyModalities { count: n, max: MAX_MODALITIES });
    }
    let voxels = v.grid.dims.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
    if voxels != Some(v.ids.len()) || v.ids.is_empty() {
        return Err(RenderError::InvalidVolume {
            message: format!("{} IDs for a grid of {:?} voxels", v.ids.len(), v.grid.dims),
        });
    }
    let k = v.clusters();
    if k == 0 {
        return Err(RenderError::InvalidVolume { message: "the cluster table is empty".into() });
    }
    if let Some(max) = v.ids.max_id()
        && max as usize >= k
    {
        return Err(RenderError::InvalidVolume {
            message: format!("ID {max} is out of range for {k} clusters"),
        });
    }
    if let Some(e) = &v.error
        && (e.data.len() != v.ids.len() || !e.scale.is_finite() || e.scale < 0.0)
    {
        return Err(RenderError::InvalidVolume {
            message: format!(
                "error volume of {} values (scale {}) for {} voxels",
                e.data.len(),
                e.scale,
                v.ids.len()
            ),
        });
    }
    Ok(())
}

/// Format of the light volumes (filterable, writable from a compute shader).
pub const LIGHT_VOLUME_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba16Float;
/// Bytes per voxel of the two light volumes together (2 × rgba16float).
pub const LIGHT_VOLUME_BYTES_PER_VOXEL: u64 = 16;

/// Layout of bind group 0 of the deferred passes (`shaders/lib/clustered.wgsl`); without the
/// light volumes (`light_volumes` false) for the pass that writes them.
pub fn clustered_layout(device: &wgpu::Device, light_volumes: bool) -> wgpu::BindGroupLayout {
    use wgpu::{BindingType as B, TextureSampleType as S, TextureViewDimension as D};
    let entry = |binding: u32, ty: wgpu::BindingType| wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty,
        count: None,
    };
    let tex =
        |sample_type: S, view_dimension: D| B::Texture { sample_type, view_dimension, multisampled: false };
    let uniform = |size: usize| B::Buffer {
        ty: wgpu::BufferBindingType::Storage { read_only: true },
        has_dynamic_offset: false,
        min_binding_size: wgpu::BufferSize::new(size as u64),
    };
    let mut entries = vec![
        entry(0, uniform(std::mem::size_of::<VolumeUniform>())),
        entry(1, tex(S::Float { filterable: false }, D::D2)),
        entry(2, tex(S::Uint, D::D3)),
        entry(3, tex(S::Uint, D::D3)),
        entry(4, tex(S::Uint, D::D2)),
        entry(5, tex(S::Float { filterable: false }, D::D3)),
        entry(
            6,
            B::Buffer {
                ty: wgpu::BufferBindingType::Storage { read_only: false },
                has_dynamic_offset: false,
                min_binding_size: None,
            },
        ),
        entry(7, uniform(std::mem::size_of::<ClusterUniform>())),
    ];
    if light_volumes {
        entries.push(entry(8, tex(S::Float { filterable: true }, D::D3)));
        entries.push(entry(9, tex(S::Float { filterable: true }, D::D3)));
        entries.push(entry(10, B::Sampler(wgpu::SamplerBindingType::Filtering)));
    }
    device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some(if light_volumes { "ClusteredGpu::layout" } else { "ClusteredGpu::core_layout" }),
        entries: &entries,
    })
}

/// Layout of group 1 of the light-volume pass: the two volumes as write-only storage textures.
pub fn light_volumes_out_layout(device: &wgpu::Device) -> wgpu::BindGroupLayout {
    let out = |binding: u32| wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::StorageTexture {
            access: wgpu::StorageTextureAccess::WriteOnly,
            format: LIGHT_VOLUME_FORMAT,
            view_dimension: wgpu::TextureViewDimension::D3,
        },
        count: None,
    };
    device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some("ClusteredGpu::light_volumes_out_layout"),
        entries: &[out(0), out(1)],
    })
}

/// The light volumes of a clustered volume: the fused RGBA per voxel and the gradient of the
/// fused alpha, and the bind group through which the light-volume pass writes them.
pub struct LightVolumes {
    pub fused: wgpu::Texture,
    pub gradient: wgpu::Texture,
    out_group: wgpu::BindGroup,
    /// Whether they hold the current fused table.
    pub valid: bool,
    pub bytes: u64,
}

/// The deferred renderer's part of a clustered volume: the fused table, the cluster uniform
/// and bind group 0. The ID, table and error textures are the [`GpuVolume`]'s `clustered`
/// slot (`Renderer::upload_clustered`); this is made from them at the first deferred frame.
pub struct ClusteredGpu {
    pub clusters: u32,
    pub uniform: ClusterUniform,
    pub uniform_buffer: wgpu::Buffer,
    pub fused: wgpu::Buffer,
    pub bind_group: wgpu::BindGroup,
    /// Group 0 without the light volumes (for the pass that writes them).
    pub core_group: wgpu::BindGroup,
    /// The resources of group 0 (to rebind when the light volumes are made).
    views: [wgpu::TextureView; 5],
    volume_uniform: wgpu::Buffer,
    sampler: wgpu::Sampler,
    dims: [u32; 3],
    /// Allocated at the first frame with pre-classified light samples.
    pub light_volumes: Option<LightVolumes>,
    _dummy_volume: wgpu::Texture,
    /// The transfer functions and error strength the fused table and uniform were made for.
    pub state: Option<(Vec<Option<TransferFunction>>, f32)>,
    /// Bytes of the fused table, the uniform and the dummy error and light-volume textures
    /// (the light volumes are counted apart: [`ClusteredGpu::gpu_bytes`]).
    pub bytes: u64,
    _dummy_error: Option<wgpu::Texture>,
}

impl ClusteredGpu {
    /// Builds the fused table, the cluster uniform and bind group 0 over `volume`'s
    /// clustered textures. Errors when the volume has none.
    pub fn new(
        ctx: &GpuContext,
        layout: &wgpu::BindGroupLayout,
        core_layout: &wgpu::BindGroupLayout,
        volume: &GpuVolume,
    ) -> Result<ClusteredGpu> {
        let Some(ct) = volume.clustered.as_ref() else {
            return Err(RenderError::InvalidVolume {
                message: format!(
                    "`{}` has no clustered representation; upload it with Renderer::upload_clustered \
                     (or `mmvi transform` it) to render it deferred",
                    volume.id
                ),
            });
        };
        if ct.texels_per_row > MAX_TEXELS_PER_ROW || ct.clusters == 0 {
            return Err(RenderError::InvalidVolume {
                message: format!(
                    "a cluster table of {} clusters × {} texels per row",
                    ct.clusters, ct.texels_per_row
                ),
            });
        }
        let k = ct.clusters as u64;
        let fused_bytes = k * 16;
        ctx.check_buffer("the pre-classified cluster table", fused_bytes)?;
        let labels =
            volume.labels.iter().enumerate().fold(0u32, |a, (i, &l)| if l { a | (1 << i) } else { a });
        let device = ctx.device();
        let queue = ctx.queue();
        ctx.scoped("preparing the clustered volume for the deferred passes", || {
            let dummy = ct.error.is_none().then(|| {
                let t = device.create_texture(&wgpu::TextureDescriptor {
                    label: Some("ClusteredGpu::no_error"),
                    size: wgpu::Extent3d { width: 1, height: 1, depth_or_array_layers: 1 },
                    mip_level_count: 1,
                    sample_count: 1,
                    dimension: wgpu::TextureDimension::D3,
                    format: wgpu::TextureFormat::R8Unorm,
                    usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
                    view_formats: &[],
                });
                queue.write_texture(
                    wgpu::TexelCopyTextureInfo {
                        texture: &t,
                        mip_level: 0,
                        origin: wgpu::Origin3d::ZERO,
                        aspect: wgpu::TextureAspect::All,
                    },
                    &[0u8],
                    wgpu::TexelCopyBufferLayout {
                        offset: 0,
                        bytes_per_row: Some(1),
                        rows_per_image: Some(1),
                    },
                    wgpu::Extent3d { width: 1, height: 1, depth_or_array_layers: 1 },
                );
                t
            });
            let fused = device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("ClusteredGpu::fused"),
                size: fused_bytes.max(16),
                usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
                mapped_at_creation: false,
            });
            // The error texture is r8unorm: a load gives value / 255; the error is value × error_scale.
            let uniform = ClusterUniform {
                count: k as u32,
                per_line: ct.clusters_per_line,
                texels_per_cluster: ct.texels_per_row,
                label_mask: labels,
                error_unit: 255.0 * ct.error_scale,
                error_strength: 0.0,
                has_error_volume: if ct.error.is_some() { 1.0 } else { 0.0 },
                visible_mask: 0,
                ..ClusterUniform::zeroed()
            };
            let uniform_buffer = device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("ClusteredGpu::uniform"),
                size: std::mem::size_of::<ClusterUniform>() as u64,
                usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            queue.write_buffer(&uniform_buffer, 0, bytemuck::bytes_of(&uniform));
            let view = |t: &wgpu::Texture| t.create_view(&Default::default());
            let error_tex = ct.error.as_ref().or(dummy.as_ref());
            let dummy_volume = device.create_texture(&wgpu::TextureDescriptor {
                label: Some("ClusteredGpu::no_light_volume"),
                size: wgpu::Extent3d { width: 1, height: 1, depth_or_array_layers: 1 },
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D3,
                format: LIGHT_VOLUME_FORMAT,
                usage: wgpu::TextureUsages::TEXTURE_BINDING,
                view_formats: &[],
            });
            let sampler =
                crate::render::volume_gpu::linear_clamp_sampler(device, "ClusteredGpu::light_sampler");
            let views = [
                view(&volume.tf_texture),
                view(&volume.occupancy_texture),
                view(&ct.ids),
                view(&ct.table),
                view(error_tex.unwrap_or(&dummy_volume)),
            ];
            let dv = view(&dummy_volume);
            let (bind_group, core_group) = bind_groups(
                device,
                (layout, core_layout),
                &views,
                &volume.uniform_buffer,
                &fused,
                &uniform_buffer,
                (&dv, &dv, &sampler),
            );
            let [dx, dy, dz] = volume.grid.dims;
            ClusteredGpu {
                clusters: k as u32,
                uniform,
                uniform_buffer,
                fused,
                bind_group,
                core_group,
                views,
                volume_uniform: volume.uniform_buffer.clone(),
                sampler,
                dims: [dx as u32, dy as u32, dz as u32],
                light_volumes: None,
                _dummy_volume: dummy_volume,
                state: None,
                bytes: fused_bytes
                    + std::mem::size_of::<ClusterUniform>() as u64
                    + dummy.as_ref().map_or(0, |_| 1)
                    + 8,
                _dummy_error: dummy,
            }
        })
    }

    /// GPU bytes of the deferred part of this volume, light volumes included.
    pub fn gpu_bytes(&self) -> u64 {
        self.bytes + self.light_volumes.as_ref().map_or(0, |lv| lv.bytes)
    }

    /// Allocates the light volumes (2 × rgba16float per voxel) and rebinds group 0 with
    /// them, once; they are filled by [`ClusteredGpu::record_light_volumes`].
    pub fn ensure_light_volumes(
        &mut self,
        ctx: &GpuContext,
        layout: &wgpu::BindGroupLayout,
        core_layout: &wgpu::BindGroupLayout,
        out_layout: &wgpu::BindGroupLayout,
    ) -> Result<()> {
        if self.light_volumes.is_some() {
            return Ok(());
        }
        let [w, h, d] = self.dims;
        let voxels = w as u64 * h as u64 * d as u64;
        let max = ctx.limits().max_texture_dimension_3d;
        if w > max || h > max || d > max {
            return Err(RenderError::Gpu {
                what: "allocating the light volumes".into(),
                message: format!("a {w}×{h}×{d} volume exceeds the adapter's 3D texture limit of {max}"),
            });
        }
        let bytes = voxels * LIGHT_VOLUME_BYTES_PER_VOXEL;
        let device = ctx.device();
        let lv = ctx.scoped("allocating the light volumes", || {
            let make = |label: &'static str| {
                device.create_texture(&wgpu::TextureDescriptor {
                    label: Some(label),
                    size: wgpu::Extent3d { width: w, height: h, depth_or_array_layers: d },
                    mip_level_count: 1,
                    sample_count: 1,
                    dimension: wgpu::TextureDimension::D3,
                    format: LIGHT_VOLUME_FORMAT,
                    usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::STORAGE_BINDING,
                    view_formats: &[],
                })
            };
            let fused = make("ClusteredGpu::fused_volume");
            let gradient = make("ClusteredGpu::gradient_volume");
            let (fv, gv) =
                (fused.create_view(&Default::default()), gradient.create_view(&Default::default()));
            let out_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("ClusteredGpu::light_volumes_out"),
                layout: out_layout,
                entries: &[
                    wgpu::BindGroupEntry { binding: 0, resource: wgpu::BindingResource::TextureView(&fv) },
                    wgpu::BindGroupEntry { binding: 1, resource: wgpu::BindingResource::TextureView(&gv) },
                ],
            });
            let (bind_group, core_group) = bind_groups(
                device,
                (layout, core_layout),
                &self.views,
                &self.volume_uniform,
                &self.fused,
                &self.uniform_buffer,
                (&fv, &gv, &self.sampler),
            );
            (LightVolumes { fused, gradient, out_group, valid: false, bytes }, bind_group, core_group)
        })?;
        self.light_volumes = Some(lv.0);
        self.bind_group = lv.1;
        self.core_group = lv.2;
        Ok(())
    }

    /// Records the light-volume pass when the volumes do not hold the current fused table
    /// (after [`ClusteredGpu::prepare`] re-fused it, or right after allocation). Returns
    /// whether it ran.
    pub fn record_light_volumes(
        &mut self,
        encoder: &mut wgpu::CommandEncoder,
        pipeline: &wgpu::ComputePipeline,
        timestamps: Option<wgpu::ComputePassTimestampWrites<'_>>,
    ) -> bool {
        let Some(lv) = self.light_volumes.as_mut() else { return false };
        if lv.valid {
            return false;
        }
        let [w, h, d] = self.dims;
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("LightVolumesPass::dispatch"),
            timestamp_writes: timestamps,
        });
        pass.set_pipeline(pipeline);
        pass.set_bind_group(0, &self.core_group, &[]);
        pass.set_bind_group(1, &lv.out_group, &[]);
        pass.dispatch_workgroups(w.div_ceil(4), h.div_ceil(4), d.div_ceil(4));
        lv.valid = true;
        true
    }

    /// Writes the uniform for `mask` and `error_strength` and, when the transfer functions or
    /// the strength changed, records the pre-classification pass into `encoder`. Returns
    /// whether it ran.
    #[allow(clippy::too_many_arguments)]
    pub fn prepare(
        &mut self,
        ctx: &GpuContext,
        encoder: &mut wgpu::CommandEncoder,
        pipeline: &wgpu::ComputePipeline,
        tfs: &[Option<TransferFunction>],
        mask: u32,
        error_strength: f32,
        timestamps: Option<wgpu::ComputePassTimestampWrites<'_>>,
    ) -> bool {
        if let Some((t, s)) = &self.state
            && t.as_slice() == tfs
            && *s == error_strength
        {
            return false;
        }
        self.uniform.visible_mask = mask;
        self.uniform.error_strength = error_strength;
        ctx.queue().write_buffer(&self.uniform_buffer, 0, bytemuck::bytes_of(&self.uniform));
        let groups = self.clusters.div_ceil(64).max(1);
        let gx = groups.min(65535);
        let gy = groups.div_ceil(gx);
        {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("PreclassifyPass::dispatch"),
                timestamp_writes: timestamps,
            });
            pass.set_pipeline(pipeline);
            pass.set_bind_group(0, &self.bind_group, &[]);
            pass.dispatch_workgroups(gx, gy, 1);
        }
        self.state = Some((tfs.to_vec(), error_strength));
        if let Some(lv) = self.light_volumes.as_mut() {
            lv.valid = false;
        }
        true
    }
}

/// Bind group 0 (with the light volumes `lv`: fused, gradient, sampler) and the same without
/// them.
fn bind_groups(
    device: &wgpu::Device,
    (layout, core_layout): (&wgpu::BindGroupLayout, &wgpu::BindGroupLayout),
    views: &[wgpu::TextureView; 5],
    volume_uniform: &wgpu::Buffer,
    fused: &wgpu::Buffer,
    uniform: &wgpu::Buffer,
    lv: (&wgpu::TextureView, &wgpu::TextureView, &wgpu::Sampler),
) -> (wgpu::BindGroup, wgpu::BindGroup) {
    use wgpu::BindingResource::TextureView as T;
    let core = vec![
        wgpu::BindGroupEntry { binding: 0, resource: volume_uniform.as_entire_binding() },
        wgpu::BindGroupEntry { binding: 1, resource: T(&views[0]) },
        wgpu::BindGroupEntry { binding: 2, resource: T(&views[1]) },
        wgpu::BindGroupEntry { binding: 3, resource: T(&views[2]) },
        wgpu::BindGroupEntry { binding: 4, resource: T(&views[3]) },
        wgpu::BindGroupEntry { binding: 5, resource: T(&views[4]) },
        wgpu::BindGroupEntry { binding: 6, resource: fused.as_entire_binding() },
        wgpu::BindGroupEntry { binding: 7, resource: uniform.as_entire_binding() },
    ];
    let mut full = core.clone();
    full.push(wgpu::BindGroupEntry { binding: 8, resource: T(lv.0) });
    full.push(wgpu::BindGroupEntry { binding: 9, resource: T(lv.1) });
    full.push(wgpu::BindGroupEntry { binding: 10, resource: wgpu::BindingResource::Sampler(lv.2) });
    let make = |label: &'static str, layout: &wgpu::BindGroupLayout, entries: &[wgpu::BindGroupEntry<'_>]| {
        device.create_bind_group(&wgpu::BindGroupDescriptor { label: Some(label), layout, entries })
    };
    (make("ClusteredGpu::bind_group", layout, &full), make("ClusteredGpu::core_group", core_layout, &core))
}
