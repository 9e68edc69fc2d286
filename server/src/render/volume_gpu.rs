//! Volume data on the GPU: the raw modalities (16-bit, packed up to four to a texel of one 3D
//! texture: [`RAW_GROUPS`] textures), the baked
//! transfer functions (one rgba32float row of [`TF_SIZE`] entries per modality), and the
//! occupancy grid for empty-space skipping (one r8uint texel per brick of
//! [`BRICK_SIZE`]³ voxels), rebuilt whenever the transfer functions change.
//!
//! The clustered representation of the transform issue (ID volume + cluster table) gets its
//! own slot, [`ClusteredTextures`], beside the raw channels: a `GpuVolume` can hold either or
//! both, and the deferred passes bind what they need.
//!
//! Everything here that decides a sample's value (quantization to u16, TF baking, brick
//! value ranges) is plain Rust shared with the CPU reference, so both see the same numbers.

use rayon::prelude::*;

use super::gpu::GpuContext;
use super::scene::TransferFunction;
use super::uniforms::{BRICK_SIZE, MAX_MODALITIES, TF_SIZE, VolumeUniform};
use super::{RenderError, Result};
use crate::transform::{ClusterIds, ClusteredVolume};
use crate::volume::{ReferenceGrid, ResampledVolume};

/// Modalities per texel of a raw texture: the raw-volume passes fetch up to four modalities
/// with one sample (`sample_group` in `shaders/lib/raw_volume.wgsl`).
pub const MODALITIES_PER_TEXEL: usize = 4;

/// Raw textures per volume: texture g holds modalities `4g .. 4g + 3`.
pub const RAW_GROUPS: usize = MAX_MODALITIES.div_ceil(MODALITIES_PER_TEXEL);

/// Channels of the texel of raw texture `g` for `modalities` modalities: 0 (unused), 1, 2 or
/// 4 (there is no three-channel 16-bit format; a group of three pads a fourth channel).
pub fn group_channels(modalities: usize, g: usize) -> usize {
    match modalities.saturating_sub(MODALITIES_PER_TEXEL * g).min(MODALITIES_PER_TEXEL) {
        3 => 4,
        c => c,
    }
}

/// GPU bytes per voxel of `modalities` raw modalities (2 per channel, padding included).
pub fn raw_bytes_per_voxel(modalities: usize) -> u64 {
    (0..RAW_GROUPS).map(|g| 2 * group_channels(modalities, g) as u64).sum()
}

/// How the raw-volume passes sample the modalities (a pipeline variant). Both store the same
/// u16 values; they differ in who interpolates.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Sampling {
    /// 16-bit unorm textures, the hardware's trilinear filter: one fetch per sample for up to
    /// four modalities. Needs `TEXTURE_FORMAT_16BIT_NORM` with filterable r16unorm,
    /// rg16unorm and rgba16unorm.
    Filtered,
    /// 16-bit uint textures, trilinear from 8 `textureLoad`s of up to four modalities: exactly
    /// the CPU twin's arithmetic, on every adapter.
    Manual,
}

impl Sampling {
    /// The format of a raw texture of `channels` (1, 2 or 4) modalities.
    pub fn texture_format(self, channels: usize) -> wgpu::TextureFormat {
        use wgpu::TextureFormat as F;
        match (self, channels) {
            (Sampling::Filtered, 1) => F::R16Unorm,
            (Sampling::Filtered, 2) => F::Rg16Unorm,
            (Sampling::Filtered, _) => F::Rgba16Unorm,
            (Sampling::Manual, 1) => F::R16Uint,
            (Sampling::Manual, 2) => F::Rg16Uint,
            (Sampling::Manual, _) => F::Rgba16Uint,
        }
    }

    /// The file `lib/raw_sampling.wgsl` stands for in this variant.
    pub fn include(self) -> (&'static str, &'static str) {
        match self {
            Sampling::Filtered => ("lib/raw_sampling.wgsl", "lib/raw_sampling_filtered.wgsl"),
            Sampling::Manual => ("lib/raw_sampling.wgsl", "lib/raw_sampling_manual.wgsl"),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Sampling::Filtered => "filtered",
            Sampling::Manual => "manual",
        }
    }
}

impl std::str::FromStr for Sampling {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s.trim().to_ascii_lowercase().as_str() {
            "filtered" => Ok(Sampling::Filtered),
            "manual" => Ok(Sampling::Manual),
            other => Err(format!("unknown sampling `{other}` (filtered, manual)")),
        }
    }
}

/// Normalized intensity in [0, 1] → u16 (round to nearest; NaN and negatives → 0).
#[inline]
pub fn quantize(v: f32) -> u16 {
    if v.is_nan() || v <= 0.0 {
        0
    } else if v >= 1.0 {
        u16::MAX
    } else {
        (v * 65535.0 + 0.5) as u16
    }
}

/// Checks what the renderers need of a volume: at least one modality, at most
/// [`MAX_MODALITIES`], data lengths matching the grid, finite positive spacing.
pub fn check_volume(v: &ResampledVolume) -> Result<()> {
    let g = &v.grid;
    if v.channels.is_empty() {
        return Err(RenderError::InvalidVolume { message: format!("`{}` has no modalities", v.name) });
    }
    if v.channels.len() > MAX_MODALITIES {
        return Err(RenderError::TooManyModalities { count: v.channels.len(), max: MAX_MODALITIES });
    }
    if g.dims.contains(&0) {
        return Err(RenderError::InvalidVolume { message: format!("grid dims {:?} contain 0", g.dims) });
    }
    if g.spacing.iter().any(|s| !s.is_finite() || *s <= 0.0) || g.origin.iter().any(|o| !o.is_finite()) {
        return Err(RenderError::InvalidVolume {
            message: format!(
                "grid spacing {:?} / origin {:?} must be finite (spacing > 0)",
                g.spacing, g.origin
            ),
        });
    }
    let n = g.dims.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
    for c in &v.channels {
        if Some(c.data.len()) != n {
            return Err(RenderError::InvalidVolume {
                message: format!(
                    "modality `{}` holds {} values, the grid {:?} needs {:?}",
                    c.name,
                    c.data.len(),
                    g.dims,
                    n
                ),
            });
        }
    }
    Ok(())
}

/// Per brick and modality, the [min, max] of the u16 values its samples can interpolate
/// between (the brick's voxels plus the next voxel on each axis).
#[derive(Clone, Debug)]
pub struct BrickRanges {
    pub bricks: [u32; 3],
    pub modalities: usize,
    /// Index `(bx + nbx * (by + nby * bz)) * modalities + m`.
    pub ranges: Vec<[u16; 2]>,
}

impl BrickRanges {
    pub fn compute(grid: &ReferenceGrid, channels: &[Vec<u16>]) -> BrickRanges {
        let d = grid.dims;
        let b = BRICK_SIZE as usize;
        let nb = [d[0].div_ceil(b), d[1].div_ceil(b), d[2].div_ceil(b)];
        let nm = channels.len();
        let per_slab: Vec<Vec<[u16; 2]>> = (0..nb[2])
            .into_par_iter()
            .map(|bz| {
                let mut out = vec![[u16::MAX, 0u16]; nb[0] * nb[1] * nm];
                let z1 = ((bz + 1) * b).min(d[2] - 1);
                for (m, ch) in channels.iter().enumerate() {
                    for z in bz * b..=z1 {
                        for by in 0..nb[1] {
                            let y1 = ((by + 1) * b).min(d[1] - 1);
                            for y in by * b..=y1 {
                                let row = &ch[d[0] * (y + d[1] * z)..][..d[0]];
                                for bx in 0..nb[0] {
                                    let x1 = ((bx + 1) * b).min(d[0] - 1);
                                    let (lo, hi) = row[bx * b..=x1]
                                        .iter()
                                        .fold((u16::MAX, 0u16), |(lo, hi), &v| (lo.min(v), hi.max(v)));
                                    let r = &mut out[(bx + nb[0] * by) * nm + m];
                                    r[0] = r[0].min(lo);
                                    r[1] = r[1].max(hi);
                                }
                            }
                        }
                    }
                }
                out
            })
            .collect();
        BrickRanges {
            bricks: [nb[0] as u32, nb[1] as u32, nb[2] as u32],
            modalities: nm,
            ranges: per_slab.concat(),
        }
    }

    pub fn brick_count(&self) -> usize {
        self.bricks.iter().map(|&b| b as usize).product()
    }
}

/// Transfer functions baked to [`TF_SIZE`] entries per modality: entry k holds the function
/// at k / (TF_SIZE − 1); rows of invisible modalities are zero.
#[derive(Clone, Debug, PartialEq)]
pub struct BakedTransferFunctions {
    /// `MAX_MODALITIES × TF_SIZE` RGBA entries, row = modality.
    pub table: Vec<[f32; 4]>,
    /// Bit m set = modality m has some opacity somewhere.
    pub visible_mask: u32,
    /// Per visible modality, a sparse table of range maxima of alpha (level l holds the max of
    /// 2^l entries starting at each index).
    alpha_max: Vec<Vec<Vec<f32>>>,
}

impl BakedTransferFunctions {
    pub fn bake(tfs: &[Option<TransferFunction>]) -> BakedTransferFunctions {
        let n = TF_SIZE as usize;
        let mut table = vec![[0.0f32; 4]; MAX_MODALITIES * n];
        let mut visible_mask = 0u32;
        let mut alpha_max = vec![Vec::new(); MAX_MODALITIES];
        for (m, tf) in tfs.iter().enumerate().take(MAX_MODALITIES) {
            let Some(tf) = tf else { continue };
            let row = &mut table[m * n..(m + 1) * n];
            for (k, e) in row.iter_mut().enumerate() {
                *e = tf.eval(k as f32 / (n - 1) as f32);
            }
            if row.iter().any(|e| e[3] > 0.0) {
                visible_mask |= 1 << m;
                let mut levels = vec![row.iter().map(|e| e[3]).collect::<Vec<f32>>()];
                let mut span = 1;
                while span * 2 <= n {
                    let prev = levels.last().unwrap_or(&Vec::new()).clone();
                    let next: Vec<f32> = (0..=n - span * 2).map(|i| prev[i].max(prev[i + span])).collect();
                    levels.push(next);
                    span *= 2;
                }
                alpha_max[m] = levels;
            }
        }
        BakedTransferFunctions { table, visible_mask, alpha_max }
    }

    /// Largest alpha modality `m` can give to intensities between `lo` and `hi` (u16).
    pub fn max_alpha(&self, m: usize, lo: u16, hi: u16) -> f32 {
        let levels = &self.alpha_max[m];
        if levels.is_empty() || lo > hi {
            return 0.0;
        }
        let n = TF_SIZE as usize;
        let scale = (n - 1) as f64 / 65535.0;
        // The lookup at f = x (n - 1) blends entries floor(f) and floor(f) + 1 (the latter with
        // weight f - floor(f)), so entries floor(lo s) ..= ceil(hi s) matter, widened a little
        // for the float rounding of the interpolation. All-zero ranges interpolate to exactly 0.
        let a = (lo as f64 * scale - 1e-4).floor().max(0.0) as usize;
        let b = if hi == 0 { 0 } else { ((hi as f64 * scale + 1e-4).ceil() as usize).min(n - 1) };
        let len = b - a + 1;
        let l = (usize::BITS - 1 - len.leading_zeros()) as usize;
        levels[l][a].max(levels[l][b + 1 - (1 << l)])
    }

    /// The occupancy grid: 1 where some sample in the brick can have opacity.
    pub fn occupancy(&self, ranges: &BrickRanges) -> Vec<u8> {
        let nm = ranges.modalities;
        ranges
            .ranges
            .par_chunks(nm)
            .map(|r| {
                let occupied = (0..nm)
                    .any(|m| self.visible_mask & (1 << m) != 0 && self.max_alpha(m, r[m][0], r[m][1]) > 0.0);
                occupied as u8
            })
            .collect()
    }
}

/// The clustered representation of the transform (docs/architecture.md, stage 1) on the GPU, for the
/// deferred passes: the ID volume (r16uint when K ≤ 65 536, else r32uint, 3D, one ID per
/// reference voxel), the cluster table (rgba16uint 2D: cluster k's modality m is channel
/// m % 4 of texel `((k % clusters_per_line) · texels_per_row + m / 4, k / clusters_per_line)`,
/// intensity = value / 65535; see `transform::ClusterTable::texture`), and the optional
/// per-voxel clustering error (r8unorm 3D, error = value · `error_scale`). Read with
/// `textureLoad`.
pub struct ClusteredTextures {
    pub ids: wgpu::Texture,
    pub ids_format: wgpu::TextureFormat,
    pub table: wgpu::Texture,
    pub table_width: u32,
    pub table_height: u32,
    pub texels_per_row: u32,
    pub clusters_per_line: u32,
    pub clusters: u32,
    pub error: Option<wgpu::Texture>,
    pub error_scale: f32,
    pub bytes: u64,
}

impl ClusteredTextures {
    /// GPU bytes the clustered textures of `cv` take.
    pub fn bytes_of(cv: &ClusteredVolume) -> u64 {
        let voxels = cv.grid.voxel_count() as u64;
        let ids = voxels * cv.ids.bytes_per_id() as u64;
        let table = cv.clusters() as u64 * cv.table.texels_per_row() as u64 * 8;
        let error = if cv.error.is_some() { voxels } else { 0 };
        ids + table + error
    }

    /// Uploads the ID volume, the cluster table and the error volume of `cv`.
    pub fn upload(ctx: &GpuContext, cv: &ClusteredVolume) -> Result<ClusteredTextures> {
        let limits = ctx.limits();
        let table = cv
            .table_texture(limits.max_texture_dimension_2d)
            .map_err(|e| RenderError::InvalidVolume { message: e.to_string() })?;
        if table.height > limits.max_texture_dimension_2d {
            return Err(RenderError::InvalidVolume {
                message: format!(
                    "the cluster table needs {}x{} texels; the adapter's max_texture_dimension_2d is {}",
                    table.width, table.height, limits.max_texture_dimension_2d
                ),
            });
        }
        let g = &cv.grid;
        let dims = [g.dims[0] as u32, g.dims[1] as u32, g.dims[2] as u32];
        let (ids_format, bpi) = match &cv.ids {
            ClusterIds::U16(_) => (wgpu::TextureFormat::R16Uint, 2),
            ClusterIds::U32(_) => (wgpu::TextureFormat::R32Uint, 4),
        };
        let device = ctx.device();
        ctx.scoped("uploading the clustered volume", || {
            let ids = texture_3d(device, "ClusteredTextures::ids", dims, ids_format);
            write_3d(ctx.queue(), &ids, dims, bpi, cv.ids.as_bytes());
            let table_tex = device.create_texture(&wgpu::TextureDescriptor {
                label: Some("ClusteredTextures::table"),
                size: wgpu::Extent3d { width: table.width, height: table.height, depth_or_array_layers: 1 },
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format: wgpu::TextureFormat::Rgba16Uint,
                usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
                view_formats: &[],
            });
            ctx.queue().write_texture(
                wgpu::TexelCopyTextureInfo {
                    texture: &table_tex,
                    mip_level: 0,
                    origin: wgpu::Origin3d::ZERO,
                    aspect: wgpu::TextureAspect::All,
                },
                table.as_bytes(),
                wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(table.width * 8),
                    rows_per_image: Some(table.height),
                },
                wgpu::Extent3d { width: table.width, height: table.height, depth_or_array_layers: 1 },
            );
            let error = cv.error.as_ref().map(|e| {
                let t = texture_3d(device, "ClusteredTextures::error", dims, wgpu::TextureFormat::R8Unorm);
                write_3d(ctx.queue(), &t, dims, 1, &e.data);
                t
            });
            ClusteredTextures {
                ids,
                ids_format,
                table: table_tex,
                table_width: table.width,
                table_height: table.height,
                texels_per_row: table.texels_per_row,
                clusters_per_line: table.clusters_per_line,
                clusters: cv.clusters() as u32,
                error,
                error_scale: cv.error.as_ref().map_or(0.0, |e| e.scale / 255.0),
                bytes: ClusteredTextures::bytes_of(cv),
            }
        })
    }
}

/// The raw modalities, packed up to four to a texel (texture g holds modalities 4g .. 4g + 3).
pub struct RawChannels {
    pub textures: Vec<wgpu::Texture>,
    pub bytes: u64,
}

/// A volume on the GPU with its transfer-function state.
pub struct GpuVolume {
    pub id: String,
    pub name: String,
    pub grid: ReferenceGrid,
    pub modalities: Vec<String>,
    /// How the raw modalities are stored and sampled.
    pub sampling: Sampling,
    /// Per modality: a label volume (sampled nearest, invisible by default).
    pub labels: Vec<bool>,
    pub uniform: VolumeUniform,
    pub uniform_buffer: wgpu::Buffer,
    pub raw: Option<RawChannels>,
    pub clustered: Option<ClusteredTextures>,
    pub tf_texture: wgpu::Texture,
    pub occupancy_texture: wgpu::Texture,
    pub brick_ranges: BrickRanges,
    /// Bind group 0 of the raw-volume passes (`shaders/lib/raw_volume.wgsl`).
    pub raw_bind_group: Option<wgpu::BindGroup>,
    baked: Option<(Vec<Option<TransferFunction>>, u32)>,
    bytes: u64,
}

/// The layout of group 0 of the raw-volume passes (`shaders/lib/raw_volume.wgsl`).
pub fn raw_volume_layout(device: &wgpu::Device, sampling: Sampling) -> wgpu::BindGroupLayout {
    let tex = |binding: u32, sample_type: wgpu::TextureSampleType, dim: wgpu::TextureViewDimension| {
        wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Texture { sample_type, view_dimension: dim, multisampled: false },
            count: None,
        }
    };
    let mut entries = vec![
        wgpu::BindGroupLayoutEntry {
            binding: 0,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Storage { read_only: true },
                has_dynamic_offset: false,
                min_binding_size: wgpu::BufferSize::new(std::mem::size_of::<VolumeUniform>() as u64),
            },
            count: None,
        },
        tex(1, wgpu::TextureSampleType::Float { filterable: false }, wgpu::TextureViewDimension::D2),
        tex(2, wgpu::TextureSampleType::Uint, wgpu::TextureViewDimension::D3),
    ];
    let sample_type = match sampling {
        Sampling::Filtered => wgpu::TextureSampleType::Float { filterable: true },
        Sampling::Manual => wgpu::TextureSampleType::Uint,
    };
    for g in 0..RAW_GROUPS as u32 {
        entries.push(tex(3 + g, sample_type, wgpu::TextureViewDimension::D3));
    }
    if sampling == Sampling::Filtered {
        entries.push(wgpu::BindGroupLayoutEntry {
            binding: 3 + RAW_GROUPS as u32,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Sampler(wgpu::SamplerBindingType::Filtering),
            count: None,
        });
    }
    device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some("GpuVolume::raw_layout"),
        entries: &entries,
    })
}

/// A trilinear sampler that clamps to the edge (the volumes' hardware filter).
pub fn linear_clamp_sampler(device: &wgpu::Device, label: &str) -> wgpu::Sampler {
    device.create_sampler(&wgpu::SamplerDescriptor {
        label: Some(label),
        address_mode_u: wgpu::AddressMode::ClampToEdge,
        address_mode_v: wgpu::AddressMode::ClampToEdge,
        address_mode_w: wgpu::AddressMode::ClampToEdge,
        mag_filter: wgpu::FilterMode::Linear,
        min_filter: wgpu::FilterMode::Linear,
        mipmap_filter: wgpu::MipmapFilterMode::Nearest,
        ..Default::default()
    })
}

fn texture_3d(
    device: &wgpu::Device,
    label: &str,
    dims: [u32; 3],
    format: wgpu::TextureFormat,
) -> wgpu::Texture {
    device.create_texture(&wgpu::TextureDescriptor {
        label: Some(label),
        size: wgpu::Extent3d { width: dims[0], height: dims[1], depth_or_array_layers: dims[2] },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D3,
        format,
        usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
        view_formats: &[],
    })
}

/// The modalities quantized to u16, as the GPU textures hold them.
pub fn quantized_channels(volume: &ResampledVolume) -> Vec<Vec<u16>> {
    volume.channels.iter().map(|c| c.data.par_iter().map(|&v| quantize(v)).collect()).collect()
}

/// Per voxel (x fastest) `C` channels: `channels` in order, 0 past the last (a padding
/// channel). The texels of a raw texture of C channels, and the CPU backend's voxels.
pub fn interleave<const C: usize>(channels: &[Vec<u16>]) -> Vec<[u16; C]> {
    assert!(channels.len() <= C, "at most {C} modalities interleave");
    let n = channels.first().map_or(0, |c| c.len());
    (0..n).into_par_iter().map(|i| std::array::from_fn(|m| channels.get(m).map_or(0, |c| c[i]))).collect()
}

/// Writes `data` (x fastest, `bytes_per_texel` each) into a 3D texture in z slabs of at most
/// ~32 MiB, so the staging memory stays bounded.
fn write_3d(queue: &wgpu::Queue, texture: &wgpu::Texture, dims: [u32; 3], bytes_per_texel: u32, data: &[u8]) {
    let slice_bytes = (dims[0] * dims[1] * bytes_per_texel) as usize;
    let slab = ((32usize << 20) / slice_bytes.max(1)).clamp(1, dims[2] as usize);
    let mut z = 0usize;
    while z < dims[2] as usize {
        let nz = slab.min(dims[2] as usize - z);
        queue.write_texture(
            wgpu::TexelCopyTextureInfo {
                texture,
                mip_level: 0,
                origin: wgpu::Origin3d { x: 0, y: 0, z: z as u32 },
                aspect: wgpu::TextureAspect::All,
            },
            &data[z * slice_bytes..(z + nz) * slice_bytes],
            wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some(dims[0] * bytes_per_texel),
                rows_per_image: Some(dims[1]),
            },
            wgpu::Extent3d { width: dims[0], height: dims[1], depth_or_array_layers: nz as u32 },
        );
        z += nz;
    }
}

impl GpuVolume {
    /// Uploads the raw modalities of `volume`. Checks the 3D texture limit and the memory
    /// budget first.
    pub fn upload_raw(
        ctx: &GpuContext,
        layout: &wgpu::BindGroupLayout,
        sampling: Sampling,
        id: &str,
        volume: &ResampledVolume,
    ) -> Result<GpuVolume> {
        ctx.check_lost()?;
        check_volume(volume)?;
        let g = &volume.grid;
        let nm = volume.channels.len();
        ctx.check_volume_fits(g.dims, nm, raw_bytes_per_voxel(nm))?;
        let device = ctx.device();
        let dims = [g.dims[0] as u32, g.dims[1] as u32, g.dims[2] as u32];
        let channels = quantized_channels(volume);
        let brick_ranges = BrickRanges::compute(g, &channels);
        let labels: Vec<bool> = volume.channels.iter().map(|c| c.labels).collect();
        let uniform = VolumeUniform::new(g, &labels);
        let nb = brick_ranges.bricks;

        ctx.scoped("uploading the volume", || {
            let textures: Vec<wgpu::Texture> = (0..RAW_GROUPS)
                .filter(|&gi| group_channels(nm, gi) > 0)
                .map(|gi| {
                    let c = group_channels(nm, gi);
                    let t = texture_3d(
                        device,
                        &format!("GpuVolume::modalities{gi}"),
                        dims,
                        sampling.texture_format(c),
                    );
                    let first = MODALITIES_PER_TEXEL * gi;
                    let group = &channels[first..(first + c).min(nm)];
                    let bytes =
                        |t: &wgpu::Texture, data: &[u8]| write_3d(ctx.queue(), t, dims, 2 * c as u32, data);
                    match c {
                        1 => bytes(&t, bytemuck::cast_slice(&group[0])), // a single modality as it is
                        2 => bytes(&t, bytemuck::cast_slice(&interleave::<2>(group))),
                        _ => bytes(&t, bytemuck::cast_slice(&interleave::<4>(group))),
                    }
                    t
                })
                .collect();
            let dummy =
                texture_3d(device, "GpuVolume::unused_modalities", [1, 1, 1], sampling.texture_format(1));
            let sampler = linear_clamp_sampler(device, "GpuVolume::linear_clamp");
            let tf_texture = device.create_texture(&wgpu::TextureDescriptor {
                label: Some("GpuVolume::transfer_functions"),
                size: wgpu::Extent3d {
                    width: TF_SIZE,
                    height: MAX_MODALITIES as u32,
                    depth_or_array_layers: 1,
                },
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format: wgpu::TextureFormat::Rgba32Float,
                usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
                view_formats: &[],
            });
            let occupancy_texture =
                texture_3d(device, "GpuVolume::occupancy", nb, wgpu::TextureFormat::R8Uint);
            let uniform_buffer = device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("GpuVolume::uniform"),
                size: std::mem::size_of::<VolumeUniform>() as u64,
                usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            ctx.queue().write_buffer(&uniform_buffer, 0, bytemuck::bytes_of(&uniform));

            let views: Vec<wgpu::TextureView> = (0..RAW_GROUPS)
                .map(|gi| textures.get(gi).unwrap_or(&dummy).create_view(&Default::default()))
                .collect();
            let tf_view = tf_texture.create_view(&Default::default());
            let occ_view = occupancy_texture.create_view(&Default::default());
            let mut entries = vec![
                wgpu::BindGroupEntry { binding: 0, resource: uniform_buffer.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 1, resource: wgpu::BindingResource::TextureView(&tf_view) },
                wgpu::BindGroupEntry { binding: 2, resource: wgpu::BindingResource::TextureView(&occ_view) },
            ];
            for (gi, v) in views.iter().enumerate() {
                entries.push(wgpu::BindGroupEntry {
                    binding: 3 + gi as u32,
                    resource: wgpu::BindingResource::TextureView(v),
                });
            }
            if sampling == Sampling::Filtered {
                entries.push(wgpu::BindGroupEntry {
                    binding: 3 + RAW_GROUPS as u32,
                    resource: wgpu::BindingResource::Sampler(&sampler),
                });
            }
            let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("GpuVolume::raw_bind_group"),
                layout,
                entries: &entries,
            });
            let raw_bytes = g.voxel_count() as u64 * raw_bytes_per_voxel(nm);
            let bytes = raw_bytes
                + (TF_SIZE as u64 * MAX_MODALITIES as u64 * 16)
                + brick_ranges.brick_count() as u64
                + std::mem::size_of::<VolumeUniform>() as u64;
            GpuVolume {
                id: id.to_string(),
                name: volume.name.clone(),
                grid: g.clone(),
                modalities: volume.channels.iter().map(|c| c.name.clone()).collect(),
                labels,
                sampling,
                uniform,
                uniform_buffer,
                raw: Some(RawChannels { textures, bytes: raw_bytes }),
                clustered: None,
                tf_texture,
                occupancy_texture,
                brick_ranges,
                raw_bind_group: Some(bind_group),
                baked: None,
                bytes,
            }
        })
    }

    /// Uploads a clustered volume (a `.mmvi`): the decoded intensities as raw modalities (for
    /// `standard` and `reference`, which then render the clustered approximation) and the ID
    /// volume + cluster table in [`GpuVolume::clustered`] (for the deferred passes).
    pub fn upload_clustered(
        ctx: &GpuContext,
        layout: &wgpu::BindGroupLayout,
        sampling: Sampling,
        id: &str,
        cv: &ClusteredVolume,
    ) -> Result<GpuVolume> {
        ctx.check_lost()?;
        let g = &cv.grid;
        if cv.ids.len() != g.voxel_count() {
            return Err(RenderError::InvalidVolume {
                message: format!("`{}`: {} IDs for a grid of {:?}", cv.name, cv.ids.len(), g.dims),
            });
        }
        // Raw modalities and clustered textures together against the budget.
        let raw = g.voxel_count() as u64 * raw_bytes_per_voxel(cv.modalities.len());
        let needed = raw + ClusteredTextures::bytes_of(cv);
        if needed > ctx.memory_budget() {
            return Err(RenderError::OverMemoryBudget {
                needed_mib: needed as f64 / (1u64 << 20) as f64,
                budget_mib: ctx.memory_budget() as f64 / (1u64 << 20) as f64,
                dims: g.dims,
                modalities: cv.modalities.len(),
            });
        }
        let mut v = GpuVolume::upload_raw(ctx, layout, sampling, id, &cv.decode_intensities())?;
        v.clustered = Some(ClusteredTextures::upload(ctx, cv)?);
        Ok(v)
    }

    /// Uploads the raw modalities of `raw` (for `standard` and `reference`) and the ID volume +
    /// cluster table of `cv`, its clustered representation (for the deferred passes): data
    /// transformed on the fly, where the ray casters should keep sampling the originals.
    /// `cv` must be on `raw`'s grid with the same modalities.
    pub fn upload_with_clusters(
        ctx: &GpuContext,
        layout: &wgpu::BindGroupLayout,
        sampling: Sampling,
        id: &str,
        raw: &ResampledVolume,
        cv: &ClusteredVolume,
    ) -> Result<GpuVolume> {
        ctx.check_lost()?;
        let invalid = |message: String| RenderError::InvalidVolume { message };
        if cv.grid.dims != raw.grid.dims
            || cv.grid.spacing != raw.grid.spacing
            || cv.grid.origin != raw.grid.origin
        {
            return Err(invalid(format!(
                "`{id}`: the clustered grid {:?} is not the raw grid {:?}",
                cv.grid.dims, raw.grid.dims
            )));
        }
        let raw_names: Vec<&str> = raw.channels.iter().map(|c| c.name.as_str()).collect();
        let cv_names: Vec<&str> = cv.modalities.iter().map(|m| m.name.as_str()).collect();
        if raw_names != cv_names {
            return Err(invalid(format!(
                "`{id}`: the clustered modalities {cv_names:?} are not the raw ones {raw_names:?}"
            )));
        }
        if cv.ids.len() != cv.grid.voxel_count() {
            return Err(invalid(format!(
                "`{}`: {} IDs for a grid of {:?}",
                cv.name,
                cv.ids.len(),
                cv.grid.dims
            )));
        }
        let needed = raw.grid.voxel_count() as u64 * raw_bytes_per_voxel(raw.channels.len())
            + ClusteredTextures::bytes_of(cv);
        if needed > ctx.memory_budget() {
            return Err(RenderError::OverMemoryBudget {
                needed_mib: needed as f64 / (1u64 << 20) as f64,
                budget_mib: ctx.memory_budget() as f64 / (1u64 << 20) as f64,
                dims: raw.grid.dims,
                modalities: raw.channels.len(),
            });
        }
        let mut v = GpuVolume::upload_raw(ctx, layout, sampling, id, raw)?;
        v.clustered = Some(ClusteredTextures::upload(ctx, cv)?);
        Ok(v)
    }

    /// GPU bytes held by this volume (textures and uniforms).
    pub fn gpu_bytes(&self) -> u64 {
        self.bytes + self.clustered.as_ref().map_or(0, |c| c.bytes)
    }

    /// Bakes `tfs` into the TF texture and rebuilds the occupancy grid, unless they are the
    /// ones already baked. Returns the visible-modality mask.
    pub fn set_transfer_functions(&mut self, ctx: &GpuContext, tfs: &[Option<TransferFunction>]) -> u32 {
        if let Some((current, mask)) = &self.baked {
            if current.as_slice() == tfs {
                return *mask;
            }
        }
        let baked = BakedTransferFunctions::bake(tfs);
        let occupancy = baked.occupancy(&self.brick_ranges);
        let q = ctx.queue();
        q.write_texture(
            wgpu::TexelCopyTextureInfo {
                texture: &self.tf_texture,
                mip_level: 0,
                origin: wgpu::Origin3d::ZERO,
                aspect: wgpu::TextureAspect::All,
            },
            bytemuck::cast_slice(&baked.table),
            wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some(TF_SIZE * 16),
                rows_per_image: Some(MAX_MODALITIES as u32),
            },
            wgpu::Extent3d { width: TF_SIZE, height: MAX_MODALITIES as u32, depth_or_array_layers: 1 },
        );
        write_3d(q, &self.occupancy_texture, self.brick_ranges.bricks, 1, &occupancy);
        self.baked = Some((tfs.to_vec(), baked.visible_mask));
        baked.visible_mask
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantize_rounds_and_clamps() {
        assert_eq!(quantize(0.0), 0);
        assert_eq!(quantize(-1.0), 0);
        assert_eq!(quantize(f32::NAN), 0);
        assert_eq!(quantize(1.0), 65535);
        assert_eq!(quantize(2.0), 65535);
        assert_eq!(quantize(0.5), 32768);
    }

    #[test]
    fn max_alpha_covers_the_range() {
        let tf = TransferFunction {
            points: vec![[0.0, 1.0, 1.0, 1.0, 0.0], [0.5, 1.0, 1.0, 1.0, 0.0], [0.6, 1.0, 1.0, 1.0, 0.8]],
        };
        let b = BakedTransferFunctions::bake(&[Some(tf), None]);
        assert_eq!(b.visible_mask, 1);
        assert_eq!(b.max_alpha(0, 0, quantize(0.45)), 0.0);
        assert!(b.max_alpha(0, 0, quantize(0.55)) > 0.0);
        assert!((b.max_alpha(0, quantize(0.7), 65535) - 0.8).abs() < 1e-6);
        assert_eq!(b.max_alpha(1, 0, 65535), 0.0);
        // Every intensity in a range gets at most the range's max alpha (as the shader looks it up).
        for (lo, hi) in [
            (0u16, 0u16),
            (0, 100),
            (30000, 32000),
            (32000, 32080),
            (39000, 39500),
            (39300, 39400),
            (65000, 65535),
        ] {
            let m = b.max_alpha(0, lo, hi);
            for q in lo..=hi {
                let a = crate::render::cpu_reference::tf_lookup(&b.table, 0, q as f32 * (1.0 / 65535.0))[3];
                assert!(
                    a <= m + 1e-6 && (m > 0.0 || a == 0.0),
                    "alpha {a} at {q} over max {m} of [{lo}, {hi}]"
                );
            }
        }
    }

    #[test]
    fn brick_ranges_include_the_next_voxel() {
        let grid = ReferenceGrid { dims: [9, 1, 1], spacing: [1.0; 3], origin: [0.0; 3] };
        let ch = vec![vec![0u16, 0, 0, 0, 0, 0, 0, 0, 7]];
        let r = BrickRanges::compute(&grid, &ch);
        assert_eq!(r.bricks, [2, 1, 1]);
        assert_eq!(r.ranges[0], [0, 7]);
        assert_eq!(r.ranges[1], [7, 7]);
    }

    #[test]
    fn modalities_pack_four_to_a_texel_with_three_padded() {
        let channels: Vec<usize> =
            (1..=8).map(|n| (0..RAW_GROUPS).map(|g| group_channels(n, g)).sum()).collect();
        assert_eq!(channels, [1, 2, 4, 4, 5, 6, 8, 8]);
        assert_eq!(raw_bytes_per_voxel(3), 8);
        assert_eq!(raw_bytes_per_voxel(6), 12);
        // Texture 1 of six modalities: modalities 4 and 5, voxel by voxel.
        let ch: Vec<Vec<u16>> = (0..6u16).map(|m| vec![10 * m, 10 * m + 1]).collect();
        assert_eq!(interleave::<2>(&ch[4..6]), [[40, 50], [41, 51]]);
        // A group of three gets a zero fourth channel.
        assert_eq!(interleave::<4>(&ch[..3]), [[0, 10, 20, 0], [1, 11, 21, 0]]);
    }
}
