//! The clustered volume on the GPU (paper §5.1, DESIGN.md §3–4): the ID volume (r16uint or
//! r32uint 3D), the cluster table (rgba16uint 2D, four modalities per texel, rows wrapped over
//! the texture), the optional per-voxel error (r8uint 3D), and the pre-classified table (one
//! fused RGBA per cluster) that a compute pass (`shaders/deferred_preclassify.wgsl`) rebuilds
//! after every transfer-function change. Bind group 0 of every deferred pass
//! (`shaders/lib/clustered.wgsl`) also holds the grid uniform, transfer functions and
//! occupancy grid of the [`GpuVolume`] the clustered volume was uploaded beside.

use super::super::gpu::GpuContext;
use super::super::scene::TransferFunction;
use super::super::uniforms::{MAX_MODALITIES, VolumeUniform};
use super::super::volume_gpu::{ClusteredTextures, GpuVolume};
use super::super::{RenderError, Result};
use super::uniforms::{ClusterUniform, MAX_TEXELS_PER_ROW};
use crate::transform::{ClusterIds, ClusteredVolume};
use crate::volume::ReferenceGrid;

/// The grid uniform of a volume with `modalities` channels (what `GpuVolume` binds).
pub fn volume_uniform(grid: &ReferenceGrid, modalities: usize) -> VolumeUniform {
    VolumeUniform::new(grid, modalities)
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
        ty: wgpu::BufferBindingType::Uniform,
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
            entry(5, tex(S::Uint, D::D3)),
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

fn texture(
    device: &wgpu::Device,
    label: &str,
    size: [u32; 3],
    dimension: wgpu::TextureDimension,
    format: wgpu::TextureFormat,
) -> wgpu::Texture {
    device.create_texture(&wgpu::TextureDescriptor {
        label: Some(label),
        size: wgpu::Extent3d { width: size[0], height: size[1], depth_or_array_layers: size[2] },
        mip_level_count: 1,
        sample_count: 1,
        dimension,
        format,
        usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
        view_formats: &[],
    })
}

/// Writes `data` (x fastest) into a texture in z slabs of at most ~32 MiB.
fn write_texture(queue: &wgpu::Queue, t: &wgpu::Texture, size: [u32; 3], bytes_per_texel: u32, data: &[u8]) {
    let slice = (size[0] * size[1] * bytes_per_texel) as usize;
    let slab = ((32usize << 20) / slice.max(1)).clamp(1, size[2] as usize);
    let mut z = 0usize;
    while z < size[2] as usize {
        let nz = slab.min(size[2] as usize - z);
        queue.write_texture(
            wgpu::TexelCopyTextureInfo {
                texture: t,
                mip_level: 0,
                origin: wgpu::Origin3d { x: 0, y: 0, z: z as u32 },
                aspect: wgpu::TextureAspect::All,
            },
            &data[z * slice..(z + nz) * slice],
            wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some(size[0] * bytes_per_texel),
                rows_per_image: Some(size[1]),
            },
            wgpu::Extent3d { width: size[0], height: size[1], depth_or_array_layers: nz as u32 },
        );
        z += nz;
    }
}

/// The deferred renderer's part of a clustered volume: the fused table, the cluster uniform
/// and bind group 0. The ID, table and error textures live in the [`GpuVolume`]'s
/// `clustered` slot (so its `gpu_bytes` counts them).
pub struct ClusteredGpu {
    pub clusters: u32,
    pub uniform: ClusterUniform,
    pub uniform_buffer: wgpu::Buffer,
    pub fused: wgpu::Buffer,
    pub bind_group: wgpu::BindGroup,
    /// The transfer functions and error strength the fused table and uniform were made for.
    pub state: Option<(Vec<Option<TransferFunction>>, f32)>,
    /// Bytes of the fused table and the uniform.
    pub bytes: u64,
}

impl ClusteredGpu {
    /// Uploads the ID volume, table and error of `cv` beside `volume` (the decoded
    /// intensities on the same grid), and builds bind group 0.
    pub fn upload(
        ctx: &GpuContext,
        layout: &wgpu::BindGroupLayout,
        volume: &mut GpuVolume,
        cv: &ClusteredVolume,
    ) -> Result<ClusteredGpu> {
        check_clustered(cv)?;
        let limits = ctx.limits();
        let dims = cv.grid.dims;
        let max3 = limits.max_texture_dimension_3d as usize;
        if dims.iter().any(|&d| d > max3) {
            return Err(RenderError::DimsTooLarge { dims, limit: limits.max_texture_dimension_3d });
        }
        let max2 = limits.max_texture_dimension_2d;
        let tex =
            cv.table_texture(max2).map_err(|e| RenderError::InvalidVolume { message: e.to_string() })?;
        if tex.height > max2 || tex.texels_per_row > MAX_TEXELS_PER_ROW {
            return Err(RenderError::InvalidVolume {
                message: format!(
                    "a cluster table of {} x {} texels ({} per cluster) does not fit the adapter's 2D limit of {max2}",
                    tex.width, tex.height, tex.texels_per_row
                ),
            });
        }
        let k = cv.clusters() as u64;
        let fused_bytes = k * 16;
        ctx.check_buffer("the pre-classified cluster table", fused_bytes)?;
        let d = [dims[0] as u32, dims[1] as u32, dims[2] as u32];
        let labels =
            cv.modalities.iter().enumerate().fold(0u32, |a, (i, m)| if m.labels { a | (1 << i) } else { a });
        let device = ctx.device();
        let queue = ctx.queue();
        let (textures, gpu) = ctx.scoped("uploading the clustered volume", || {
            let (format, bpt) = match &cv.ids {
                ClusterIds::U16(_) => (wgpu::TextureFormat::R16Uint, 2),
                ClusterIds::U32(_) => (wgpu::TextureFormat::R32Uint, 4),
            };
            let ids = texture(device, "ClusteredGpu::ids", d, wgpu::TextureDimension::D3, format);
            write_texture(queue, &ids, d, bpt, cv.ids.as_bytes());
            let tsize = [tex.width, tex.height, 1];
            let table = texture(
                device,
                "ClusteredGpu::table",
                tsize,
                wgpu::TextureDimension::D2,
                wgpu::TextureFormat::Rgba16Uint,
            );
            write_texture(queue, &table, tsize, 8, tex.as_bytes());
            let (error, error_size) = match &cv.error {
                Some(e) => (e, d),
                None => (&crate::transform::ErrorVolume { scale: 0.0, data: vec![0u8] }, [1, 1, 1]),
            };
            let error_tex = texture(
                device,
                "ClusteredGpu::error",
                error_size,
                wgpu::TextureDimension::D3,
                wgpu::TextureFormat::R8Uint,
            );
            write_texture(queue, &error_tex, error_size, 1, &error.data);
            let fused = device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("ClusteredGpu::fused"),
                size: fused_bytes.max(16),
                usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
                mapped_at_creation: false,
            });
            let uniform = ClusterUniform {
                shape: [k as u32, tex.clusters_per_line, tex.texels_per_row, labels],
                error: [error.scale / 255.0, 0.0, if cv.error.is_some() { 1.0 } else { 0.0 }, 0.0],
                state: [0; 4],
            };
            let uniform_buffer = device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("ClusteredGpu::uniform"),
                size: std::mem::size_of::<ClusterUniform>() as u64,
                usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            queue.write_buffer(&uniform_buffer, 0, bytemuck::bytes_of(&uniform));
            let view = |t: &wgpu::Texture| t.create_view(&Default::default());
            let (tf, occ, idv, tabv, errv) = (
                view(&volume.tf_texture),
                view(&volume.occupancy_texture),
                view(&ids),
                view(&table),
                view(&error_tex),
            );
            use wgpu::BindingResource::TextureView as T;
            let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("ClusteredGpu::bind_group"),
                layout,
                entries: &[
                    wgpu::BindGroupEntry { binding: 0, resource: volume.uniform_buffer.as_entire_binding() },
                    wgpu::BindGroupEntry { binding: 1, resource: T(&tf) },
                    wgpu::BindGroupEntry { binding: 2, resource: T(&occ) },
                    wgpu::BindGroupEntry { binding: 3, resource: T(&idv) },
                    wgpu::BindGroupEntry { binding: 4, resource: T(&tabv) },
                    wgpu::BindGroupEntry { binding: 5, resource: T(&errv) },
                    wgpu::BindGroupEntry { binding: 6, resource: fused.as_entire_binding() },
                    wgpu::BindGroupEntry { binding: 7, resource: uniform_buffer.as_entire_binding() },
                ],
            });
            let voxels = cv.ids.len() as u64;
            let texture_bytes = voxels * bpt as u64
                + tex.texels.len() as u64 * 8
                + error_size.iter().map(|&s| s as u64).product::<u64>();
            let textures = ClusteredTextures {
                ids,
                table,
                error: Some(error_tex),
                clusters: k as u32,
                table_width: tex.width,
                bytes: texture_bytes,
            };
            let gpu = ClusteredGpu {
                clusters: k as u32,
                uniform,
                uniform_buffer,
                fused,
                bind_group,
                state: None,
                bytes: fused_bytes + std::mem::size_of::<ClusterUniform>() as u64,
            };
            (textures, gpu)
        })?;
        volume.clustered = Some(textures);
        Ok(gpu)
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
