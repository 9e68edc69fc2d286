//! The result of stage 1: an ID volume on the reference grid plus a cluster table, with the
//! modalities' metadata. This is what the `.mmvi` file stores and what the GPU renderer
//! uploads (one 3D texture of IDs, one 2D texture of cluster rows).

use glam::DMat4;
use serde::{Deserialize, Serialize};

use crate::volume::label_names::LabelNames;
use crate::volume::{Channel, ReferenceGrid, ResampledVolume, VoxelType};

use super::TransformError;

/// Modalities packed into one RGBA texel of the cluster table.
pub const MODALITIES_PER_TEXEL: usize = 4;

/// The largest K stored with 16-bit IDs.
pub const MAX_U16_CLUSTERS: u64 = 1 << 16;

/// What a modality was before clustering: enough for viewers to show real units and for
/// `decode_intensities` to rebuild a [`ResampledVolume`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModalityInfo {
    pub name: String,
    /// The window in raw units that maps to [0, 1].
    pub window: [f64; 2],
    /// Raw min/max of the source modality.
    pub value_range: [f64; 2],
    pub unit: Option<String>,
    /// A label volume: its table column holds the weighted mode of the cluster, not a mean.
    pub labels: bool,
    /// Voxel type of the source file.
    pub source_type: VoxelType,
    /// A label volume's names (label value → name), when its data set had them (a
    /// manifest's `label_names`); left out of the header otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub label_names: Option<LabelNames>,
}

impl ModalityInfo {
    /// The metadata of a resampled channel (without label names: channels carry none; see
    /// [`ClusteredVolume::set_label_names`]).
    pub fn of_channel(c: &Channel) -> ModalityInfo {
        ModalityInfo {
            name: c.name.clone(),
            window: c.window,
            value_range: c.value_range,
            unit: c.unit.clone(),
            labels: c.labels,
            source_type: c.source_type,
            label_names: None,
        }
    }
}

/// The ID volume: one cluster index per reference voxel, x fastest. 16-bit when K ≤ 65 536.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ClusterIds {
    U16(Vec<u16>),
    U32(Vec<u32>),
}

impl ClusterIds {
    /// Builds the narrowest representation for `clusters` clusters.
    pub fn from_u32(ids: Vec<u32>, clusters: u64) -> ClusterIds {
        if clusters <= MAX_U16_CLUSTERS {
            ClusterIds::U16(ids.into_iter().map(|i| i as u16).collect())
        } else {
            ClusterIds::U32(ids)
        }
    }

    pub fn len(&self) -> usize {
        match self {
            ClusterIds::U16(v) => v.len(),
            ClusterIds::U32(v) => v.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The cluster of voxel `i`.
    #[inline]
    pub fn get(&self, i: usize) -> u32 {
        match self {
            ClusterIds::U16(v) => v[i] as u32,
            ClusterIds::U32(v) => v[i],
        }
    }

    /// Bytes per ID: 2 or 4 (the texture format is `R16Uint` or `R32Uint`).
    pub fn bytes_per_id(&self) -> usize {
        match self {
            ClusterIds::U16(_) => 2,
            ClusterIds::U32(_) => 4,
        }
    }

    /// The IDs as bytes in native order (little-endian on every supported target), ready for
    /// a texture upload.
    pub fn as_bytes(&self) -> &[u8] {
        match self {
            ClusterIds::U16(v) => bytemuck::cast_slice(v),
            ClusterIds::U32(v) => bytemuck::cast_slice(v),
        }
    }

    /// The largest ID, `None` when empty.
    pub fn max_id(&self) -> Option<u32> {
        use rayon::prelude::*;
        match self {
            ClusterIds::U16(v) => v.par_iter().copied().max().map(u32::from),
            ClusterIds::U32(v) => v.par_iter().copied().max(),
        }
    }
}

/// K rows of n intensities as 16-bit unorm (`value / 65535`), row-major, unpadded.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ClusterTable {
    pub modalities: usize,
    pub rows: Vec<u16>,
}

impl ClusterTable {
    pub fn clusters(&self) -> usize {
        self.rows.len().checked_div(self.modalities).unwrap_or(0)
    }

    /// Row `k`: one u16 per modality.
    pub fn row(&self, k: usize) -> &[u16] {
        &self.rows[k * self.modalities..(k + 1) * self.modalities]
    }

    /// RGBA texels per cluster row: ⌈n / 4⌉.
    pub fn texels_per_row(&self) -> usize {
        self.modalities.div_ceil(MODALITIES_PER_TEXEL)
    }

    /// Packs the table into an RGBA16Unorm 2D texture no wider than `max_width` texels.
    ///
    /// Each cluster takes `texels_per_row` consecutive texels of one texture line (modality
    /// `m` is channel `m % 4` of texel `m / 4`; unused channels of the last texel are 0).
    /// `clusters_per_line = width / texels_per_row` clusters share a line, so cluster `k`
    /// starts at texel `((k % clusters_per_line) * texels_per_row, k / clusters_per_line)`.
    /// The width is a multiple of `texels_per_row` and at most `max_width`.
    pub fn texture(&self, max_width: u32) -> Result<TableTexture, TransformError> {
        let t = self.texels_per_row();
        let k = self.clusters();
        if t == 0 || (max_width as usize) < t {
            return Err(TransformError::TableTooWide { texels_per_row: t, max_width });
        }
        let per_line = (max_width as usize / t).min(k.max(1));
        let width = per_line * t;
        let height = k.div_ceil(per_line).max(1);
        let mut texels = vec![[0u16; 4]; width * height];
        for c in 0..k {
            let base = (c / per_line) * width + (c % per_line) * t;
            for (m, &v) in self.row(c).iter().enumerate() {
                texels[base + m / MODALITIES_PER_TEXEL][m % MODALITIES_PER_TEXEL] = v;
            }
        }
        Ok(TableTexture {
            width: width as u32,
            height: height as u32,
            texels_per_row: t as u32,
            clusters_per_line: per_line as u32,
            texels,
        })
    }
}

/// The cluster table as an RGBA16Unorm 2D texture (see [`ClusterTable::texture`]).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TableTexture {
    pub width: u32,
    pub height: u32,
    /// Texels per cluster: ⌈n / 4⌉.
    pub texels_per_row: u32,
    /// `width / texels_per_row`.
    pub clusters_per_line: u32,
    /// `width × height` texels, line by line; 8 bytes each.
    pub texels: Vec<[u16; 4]>,
}

impl TableTexture {
    /// Texel coordinate of texel `t` (< `texels_per_row`) of cluster `k`: what a shader computes
    /// as `vec2u((k % per_line) * tpr + t, k / per_line)`.
    pub fn texel_of(&self, k: u32, t: u32) -> (u32, u32) {
        let per_line = self.clusters_per_line;
        ((k % per_line) * self.texels_per_row + t, k / per_line)
    }

    /// The texels as bytes (native order), for `queue.write_texture`.
    pub fn as_bytes(&self) -> &[u8] {
        bytemuck::cast_slice(&self.texels)
    }

    /// Unpacks modality `m` of cluster `k`.
    pub fn get(&self, k: u32, m: usize) -> u16 {
        let (x, y) = self.texel_of(k, (m / MODALITIES_PER_TEXEL) as u32);
        self.texels[(y * self.width + x) as usize][m % MODALITIES_PER_TEXEL]
    }
}

/// Per-voxel clustering error: `error = data / 255 * scale`, the RMS over modalities of
/// `|original − clustered|` in normalized units. `scale` is the largest error in the volume.
#[derive(Clone, Debug, PartialEq)]
pub struct ErrorVolume {
    pub scale: f32,
    pub data: Vec<u8>,
}

/// An ID volume + cluster table on the reference grid: the output of stage 1.
#[derive(Clone, Debug, PartialEq)]
pub struct ClusteredVolume {
    pub name: String,
    pub grid: ReferenceGrid,
    pub modalities: Vec<ModalityInfo>,
    pub ids: ClusterIds,
    pub table: ClusterTable,
    pub error: Option<ErrorVolume>,
    /// How the volume was made (weights, seed, figures); informational, stored in the header.
    pub provenance: serde_json::Value,
}

impl ClusteredVolume {
    pub fn clusters(&self) -> usize {
        self.table.clusters()
    }

    /// Keeps the label names of the data set's label modalities (modality name → names, as
    /// [`crate::volume::MultiVolume::label_names`] lists them) in the modalities' metadata,
    /// so that a `.mmvi` file carries them.
    pub fn set_label_names(&mut self, names: &[(String, LabelNames)]) {
        for info in self.modalities.iter_mut().filter(|m| m.labels) {
            info.label_names = names.iter().find(|(n, _)| *n == info.name).map(|(_, l)| l.clone());
        }
    }

    pub fn world_from_voxel(&self) -> DMat4 {
        self.grid.world_from_voxel()
    }

    /// [`ClusterTable::texture`].
    pub fn table_texture(&self, max_width: u32) -> Result<TableTexture, TransformError> {
        self.table.texture(max_width)
    }

    /// The clustered approximation of every modality back on the reference grid (normalized
    /// intensities `table[id] / 65535`), with the original metadata.
    pub fn decode_intensities(&self) -> ResampledVolume {
        use rayon::prelude::*;
        let n = self.modalities.len();
        let voxels = self.ids.len();
        let channels = self
            .modalities
            .par_iter()
            .enumerate()
            .map(|(m, info)| {
                let column: Vec<f32> =
                    (0..self.clusters()).map(|k| unorm16(self.table.rows[k * n + m])).collect();
                let data: Vec<f32> =
                    (0..voxels).into_par_iter().map(|v| column[self.ids.get(v) as usize]).collect();
                Channel {
                    name: info.name.clone(),
                    data,
                    window: info.window,
                    value_range: info.value_range,
                    unit: info.unit.clone(),
                    labels: info.labels,
                    source_type: info.source_type,
                }
            })
            .collect();
        ResampledVolume { name: self.name.clone(), grid: self.grid.clone(), channels }
    }
}

/// u16 unorm → [0, 1].
#[inline]
pub fn unorm16(v: u16) -> f32 {
    v as f32 / 65535.0
}

/// [0, 1] → u16 unorm (clamped, rounded).
#[inline]
pub fn to_unorm16(x: f32) -> u16 {
    (x.clamp(0.0, 1.0) * 65535.0).round() as u16
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table(n: usize, k: usize) -> ClusterTable {
        let rows = (0..k * n).map(|i| (i * 37 % 65536) as u16).collect();
        ClusterTable { modalities: n, rows }
    }

    #[test]
    fn five_modalities_round_trip_through_the_texture() {
        let t = table(5, 1000);
        for max_width in [2, 3, 7, 64, 4096] {
            let tex = t.texture(max_width).unwrap();
            assert_eq!(tex.texels_per_row, 2);
            assert!(tex.width <= max_width && tex.width.is_multiple_of(2));
            assert_eq!(tex.texels.len() as u32, tex.width * tex.height);
            assert!(tex.clusters_per_line * tex.height >= 1000);
            for k in 0..1000u32 {
                for m in 0..5 {
                    assert_eq!(tex.get(k, m), t.row(k as usize)[m], "k {k} m {m} width {max_width}");
                }
                // The unused channels of the second texel are zero.
                let (x, y) = tex.texel_of(k, 1);
                assert_eq!(&tex.texels[(y * tex.width + x) as usize][1..], &[0, 0, 0]);
            }
        }
    }

    #[test]
    fn texture_narrower_than_a_row_is_an_error() {
        let t = table(9, 10);
        assert!(matches!(
            t.texture(2),
            Err(TransformError::TableTooWide { texels_per_row: 3, max_width: 2 })
        ));
        assert!(t.texture(3).is_ok());
    }

    #[test]
    fn few_clusters_make_one_line() {
        let tex = table(3, 5).texture(8192).unwrap();
        assert_eq!((tex.width, tex.height, tex.clusters_per_line), (5, 1, 5));
    }

    #[test]
    fn ids_pick_their_width() {
        assert_eq!(ClusterIds::from_u32(vec![0, 65535], 65536).bytes_per_id(), 2);
        let wide = ClusterIds::from_u32(vec![0, 65536], 65537);
        assert_eq!(wide.bytes_per_id(), 4);
        assert_eq!(wide.get(1), 65536);
        assert_eq!(wide.as_bytes().len(), 8);
    }
}
