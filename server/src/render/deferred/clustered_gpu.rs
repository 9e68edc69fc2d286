//! The clustered volume on the GPU (paper §5.1; docs/deferred.md): the ID volume (r16uint or
//! r32uint 3D), the cluster table (rgba16uint 2D, four modalities per texel, rows wrapped over
//! the texture), the optional per-voxel error (r8uint 3D), and the pre-classified table (one
//! fused RGBA per cluster) that a compute pass (`shaders/deferred_preclassify.wgsl`) rebuilds
//! after every transfer-function change. Bind group 0 of every deferred pass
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

/// Layout of bind group 0 of the deferred passes (`shaders/lib/clustered.wgsl`).
pub fn clustered_layout(device: &wgpu::Device) -> wgpu::BindGroupLayout {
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
    device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some("ClusteredGpu::layout"),
        entries: &[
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
        ],
    })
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
    /// The transfer functions and error strength the fused table and uniform were made for.
    pub state: Option<(Vec<Option<TransferFunction>>, f32)>,
    /// Bytes of the fused table, the uniform and the dummy error texture.
    pub bytes: u64,
    _dummy_error: Option<wgpu::Texture>,
}

impl ClusteredGpu {
    /// Builds the fused table, the cluster uniform and bind group 0 over `volume`'s
    /// clustered textures. Errors when the volume has none.
    pub fn new(ctx: &GpuContext, layout: &wgpu::BindGroupLayout, volume: &GpuVolume) -> Result<ClusteredGpu> {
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
                shape: [k as u32, ct.clusters_per_line, ct.texels_per_row, labels],
                error: [255.0 * ct.error_scale, 0.0, if ct.error.is_some() { 1.0 } else { 0.0 }, 0.0],
                state: [0; 4],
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
            let (tf, occ, idv, tabv) =
                (view(&volume.tf_texture), view(&volume.occupancy_texture), view(&ct.ids), view(&ct.table));
            let errv = error_tex.map(view);
            use wgpu::BindingResource::TextureView as T;
            let mut entries = vec![
                wgpu::BindGroupEntry { binding: 0, resource: volume.uniform_buffer.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 1, resource: T(&tf) },
                wgpu::BindGroupEntry { binding: 2, resource: T(&occ) },
                wgpu::BindGroupEntry { binding: 3, resource: T(&idv) },
                wgpu::BindGroupEntry { binding: 4, resource: T(&tabv) },
                wgpu::BindGroupEntry { binding: 6, resource: fused.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 7, resource: uniform_buffer.as_entire_binding() },
            ];
            if let Some(e) = &errv {
                entries.push(wgpu::BindGroupEntry { binding: 5, resource: T(e) });
            }
            let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("ClusteredGpu::bind_group"),
                layout,
                entries: &entries,
            });
            ClusteredGpu {
                clusters: k as u32,
                uniform,
                uniform_buffer,
                fused,
                bind_group,
                state: None,
                bytes: fused_bytes
                    + std::mem::size_of::<ClusterUniform>() as u64
                    + dummy.as_ref().map_or(0, |_| 1),
                _dummy_error: dummy,
            }
        })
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
        self.uniform.state[0] = mask;
        self.uniform.error[1] = error_strength;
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
        true
    }
}
