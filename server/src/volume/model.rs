//! The multimodal volume model: what every reader produces and every later stage consumes.

use std::path::PathBuf;

use glam::{DMat4, DVec3, DVec4};
use serde::{Deserialize, Serialize};

/// Element type of the voxels as stored in the file.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum VoxelType {
    U8,
    I8,
    U16,
    I16,
    U32,
    I32,
    F32,
    F64,
}

impl VoxelType {
    pub fn size_bytes(self) -> usize {
        match self {
            VoxelType::U8 | VoxelType::I8 => 1,
            VoxelType::U16 | VoxelType::I16 => 2,
            VoxelType::U32 | VoxelType::I32 | VoxelType::F32 => 4,
            VoxelType::F64 => 8,
        }
    }

    /// The short name used in JSON, manifests and `mmvi info` (`u8`, `i16`, `f32`, ...).
    pub fn name(self) -> &'static str {
        match self {
            VoxelType::U8 => "u8",
            VoxelType::I8 => "i8",
            VoxelType::U16 => "u16",
            VoxelType::I16 => "i16",
            VoxelType::U32 => "u32",
            VoxelType::I32 => "i32",
            VoxelType::F32 => "f32",
            VoxelType::F64 => "f64",
        }
    }

    /// Parses the short names and the usual aliases (`uint8`, `short`, `float`, ...).
    pub fn parse(s: &str) -> Option<VoxelType> {
        Some(match s.trim().to_ascii_lowercase().as_str() {
            "u8" | "uint8" | "uchar" | "unsigned char" | "uint8_t" => VoxelType::U8,
            "i8" | "int8" | "char" | "signed char" | "int8_t" => VoxelType::I8,
            "u16" | "uint16" | "ushort" | "unsigned short" | "uint16_t" => VoxelType::U16,
            "i16" | "int16" | "short" | "signed short" | "int16_t" => VoxelType::I16,
            "u32" | "uint32" | "uint" | "unsigned int" | "uint32_t" => VoxelType::U32,
            "i32" | "int32" | "int" | "signed int" | "int32_t" => VoxelType::I32,
            "f32" | "float" | "float32" => VoxelType::F32,
            "f64" | "double" | "float64" => VoxelType::F64,
            _ => return None,
        })
    }
}

/// Voxel storage, x fastest, then y, then z.
#[derive(Clone, Debug, PartialEq)]
pub enum Voxels {
    U8(Vec<u8>),
    I8(Vec<i8>),
    U16(Vec<u16>),
    I16(Vec<i16>),
    U32(Vec<u32>),
    I32(Vec<i32>),
    F32(Vec<f32>),
    F64(Vec<f64>),
}

macro_rules! each_voxels {
    ($v:expr, $d:ident => $body:expr) => {
        match $v {
            Voxels::U8($d) => $body,
            Voxels::I8($d) => $body,
            Voxels::U16($d) => $body,
            Voxels::I16($d) => $body,
            Voxels::U32($d) => $body,
            Voxels::I32($d) => $body,
            Voxels::F32($d) => $body,
            Voxels::F64($d) => $body,
        }
    };
}

impl Voxels {
    pub fn voxel_type(&self) -> VoxelType {
        match self {
            Voxels::U8(_) => VoxelType::U8,
            Voxels::I8(_) => VoxelType::I8,
            Voxels::U16(_) => VoxelType::U16,
            Voxels::I16(_) => VoxelType::I16,
            Voxels::U32(_) => VoxelType::U32,
            Voxels::I32(_) => VoxelType::I32,
            Voxels::F32(_) => VoxelType::F32,
            Voxels::F64(_) => VoxelType::F64,
        }
    }

    pub fn len(&self) -> usize {
        each_voxels!(self, d => d.len())
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The stored value at linear index `i`, as f64 (before any slope/intercept).
    #[inline]
    #[allow(clippy::unnecessary_cast)] // the macro casts every voxel type, f64 included
    pub fn get_f64(&self, i: usize) -> f64 {
        each_voxels!(self, d => d[i] as f64)
    }

    /// Decodes `bytes` (exactly `count * size` long) of the given type and endianness.
    pub fn from_bytes(ty: VoxelType, bytes: &[u8], little_endian: bool) -> Voxels {
        macro_rules! decode {
            ($t:ty, $variant:ident) => {{
                const N: usize = std::mem::size_of::<$t>();
                Voxels::$variant(
                    bytes
                        .chunks_exact(N)
                        .map(|c| {
                            let a: [u8; N] = c.try_into().expect("chunk size");
                            if little_endian { <$t>::from_le_bytes(a) } else { <$t>::from_be_bytes(a) }
                        })
                        .collect(),
                )
            }};
        }
        match ty {
            VoxelType::U8 => Voxels::U8(bytes.to_vec()),
            VoxelType::I8 => Voxels::I8(bytes.iter().map(|&b| b as i8).collect()),
            VoxelType::U16 => decode!(u16, U16),
            VoxelType::I16 => decode!(i16, I16),
            VoxelType::U32 => decode!(u32, U32),
            VoxelType::I32 => decode!(i32, I32),
            VoxelType::F32 => decode!(f32, F32),
            VoxelType::F64 => decode!(f64, F64),
        }
    }

    /// Encodes the voxels as bytes in the given endianness.
    pub fn to_bytes(&self, little_endian: bool) -> Vec<u8> {
        macro_rules! encode {
            ($d:expr) => {{
                let mut out = Vec::with_capacity($d.len() * std::mem::size_of_val(&$d[0]).max(1));
                for v in $d.iter() {
                    if little_endian {
                        out.extend_from_slice(&v.to_le_bytes());
                    } else {
                        out.extend_from_slice(&v.to_be_bytes());
                    }
                }
                out
            }};
        }
        match self {
            Voxels::U8(d) => d.clone(),
            Voxels::I8(d) => d.iter().map(|&v| v as u8).collect(),
            Voxels::U16(d) => encode!(d),
            Voxels::I16(d) => encode!(d),
            Voxels::U32(d) => encode!(d),
            Voxels::I32(d) => encode!(d),
            Voxels::F32(d) => encode!(d),
            Voxels::F64(d) => encode!(d),
        }
    }

    /// Minimum and maximum of the finite stored values (NaN and infinities are ignored);
    /// `None` when there is no finite value.
    #[allow(clippy::unnecessary_cast)] // the macro casts every voxel type, f64 included
    pub fn finite_range(&self) -> Option<(f64, f64)> {
        use rayon::prelude::*;
        let fold = |acc: Option<(f64, f64)>, v: f64| {
            if !v.is_finite() {
                return acc;
            }
            Some(match acc {
                None => (v, v),
                Some((lo, hi)) => (lo.min(v), hi.max(v)),
            })
        };
        let merge = |a: Option<(f64, f64)>, b: Option<(f64, f64)>| match (a, b) {
            (None, x) | (x, None) => x,
            (Some(a), Some(b)) => Some((a.0.min(b.0), a.1.max(b.1))),
        };
        each_voxels!(self, d => d
            .par_chunks(1 << 16)
            .map(|c| c.iter().fold(None, |acc, &v| fold(acc, v as f64)))
            .reduce(|| None, merge))
    }
}

/// One modality of a multimodal data set: its own grid, its own placement in world space.
#[derive(Clone, Debug)]
pub struct Modality {
    pub name: String,
    /// Voxel counts along x, y, z (x fastest in `voxels`).
    pub dims: [usize; 3],
    pub voxels: Voxels,
    /// Maps voxel indices (centre of voxel (i,j,k) at (i,j,k)) to mmvi's world: RAS+
    /// millimetres (x to the right, y anterior, z superior; the NIfTI convention). Files in
    /// another space (NRRD `left-posterior-superior`, ...) are converted on reading.
    pub world_from_voxel: DMat4,
    /// The space the file declares (`RAS`, `LPS`, `scanner-xyz`, ...) and the affine exactly as
    /// the file states it in that space; `mmvi info` reports these next to the world affine.
    pub file_space: String,
    pub file_space_from_voxel: DMat4,
    /// Real value = `scale_slope * stored + scale_inter` (NIfTI `scl_slope`/`scl_inter`).
    pub scale_slope: f64,
    pub scale_inter: f64,
    /// Min and max of the real (scaled) values.
    pub value_range: [f64; 2],
    /// Physical unit of the values, where the file says (e.g. "HU").
    pub unit: Option<String>,
    /// A label volume (atlas, mask): resampled with nearest neighbour, never interpolated.
    pub labels: bool,
    /// Names of a label volume's labels (label value → name), from the manifest's
    /// `label_names` or a lookup table beside the file; `None` when there are none.
    pub label_names: Option<super::label_names::LabelNames>,
    /// Explicit intensity window in real units; `None` = percentiles at normalization.
    pub window: Option<[f64; 2]>,
    /// The file it came from, for messages.
    pub source: Option<PathBuf>,
    /// What the reader had to assume because the file does not say (e.g. "spacing not
    /// stored in the file: assumed 1 mm"); `mmvi info` can show these next to the numbers.
    pub notes: Vec<String>,
}

impl Modality {
    /// Builds a modality and computes its value range. `world_from_voxel` must be invertible;
    /// readers check that and report the file and field.
    pub fn new(
        name: impl Into<String>,
        dims: [usize; 3],
        voxels: Voxels,
        world_from_voxel: DMat4,
    ) -> Modality {
        let mut m = Modality {
            name: name.into(),
            dims,
            voxels,
            world_from_voxel,
            file_space: "RAS".into(),
            file_space_from_voxel: world_from_voxel,
            scale_slope: 1.0,
            scale_inter: 0.0,
            value_range: [0.0, 0.0],
            unit: None,
            labels: false,
            label_names: None,
            window: None,
            source: None,
            notes: Vec::new(),
        };
        m.update_range();
        m
    }

    /// Sets slope and intercept and recomputes the value range.
    pub fn with_scaling(mut self, slope: f64, inter: f64) -> Modality {
        self.scale_slope = slope;
        self.scale_inter = inter;
        self.update_range();
        self
    }

    pub fn update_range(&mut self) {
        let (lo, hi) = self.voxels.finite_range().unwrap_or((0.0, 0.0));
        let (a, b) = (self.scale(lo), self.scale(hi));
        self.value_range = [a.min(b), a.max(b)];
    }

    #[inline]
    pub fn scale(&self, stored: f64) -> f64 {
        self.scale_slope * stored + self.scale_inter
    }

    /// Real value at voxel (i, j, k).
    #[inline]
    pub fn value(&self, i: usize, j: usize, k: usize) -> f64 {
        let idx = i + self.dims[0] * (j + self.dims[1] * k);
        self.scale(self.voxels.get_f64(idx))
    }

    pub fn voxel_count(&self) -> usize {
        self.dims.iter().product()
    }

    pub fn voxel_type(&self) -> VoxelType {
        self.voxels.voxel_type()
    }

    /// Length of each voxel axis in world units (the columns of the affine).
    pub fn spacing(&self) -> [f64; 3] {
        let m = self.world_from_voxel;
        [m.x_axis.truncate().length(), m.y_axis.truncate().length(), m.z_axis.truncate().length()]
    }

    /// Axis-aligned world bounding box of the voxel grid, from voxel centre −½ to centre +½
    /// along every axis (so a 1-voxel grid still has a size).
    pub fn world_bounds(&self) -> ([f64; 3], [f64; 3]) {
        let mut lo = DVec3::splat(f64::INFINITY);
        let mut hi = DVec3::splat(f64::NEG_INFINITY);
        for c in 0..8 {
            let p = DVec4::new(
                if c & 1 == 0 { -0.5 } else { self.dims[0] as f64 - 0.5 },
                if c & 2 == 0 { -0.5 } else { self.dims[1] as f64 - 0.5 },
                if c & 4 == 0 { -0.5 } else { self.dims[2] as f64 - 0.5 },
                1.0,
            );
            let w = (self.world_from_voxel * p).truncate();
            lo = lo.min(w);
            hi = hi.max(w);
        }
        (lo.to_array(), hi.to_array())
    }
}

/// A multimodal data set: co-registered modalities in one world space.
#[derive(Clone, Debug, Default)]
pub struct MultiVolume {
    pub name: String,
    pub modalities: Vec<Modality>,
}

impl MultiVolume {
    /// The label names of the modalities that have them: (modality name, names).
    pub fn label_names(&self) -> Vec<(String, super::label_names::LabelNames)> {
        self.modalities.iter().filter_map(|m| Some((m.name.clone(), m.label_names.clone()?))).collect()
    }
}

/// Row-major 4×4 (4 rows of 4), the layout of `mmvi info --json`.
pub fn mat4_rows(m: &DMat4) -> [[f64; 4]; 4] {
    let c = m.to_cols_array_2d();
    let mut r = [[0.0; 4]; 4];
    for (i, row) in r.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = c[j][i];
        }
    }
    r
}

/// The inverse of [`mat4_rows`].
pub fn mat4_from_rows(r: &[[f64; 4]; 4]) -> DMat4 {
    let mut c = [[0.0; 4]; 4];
    for (i, row) in r.iter().enumerate() {
        for (j, v) in row.iter().enumerate() {
            c[j][i] = *v;
        }
    }
    DMat4::from_cols_array_2d(&c)
}

/// True when the affine's linear part is invertible and finite.
pub fn affine_is_usable(m: &DMat4) -> bool {
    let d = m.determinant();
    m.to_cols_array().iter().all(|v| v.is_finite()) && d.is_finite() && d.abs() > 1e-12
}
