//! The reference grid where all modalities meet, and the resampled, normalized volume on it.

use glam::{DMat4, DVec3};
use serde::{Deserialize, Serialize};

use super::VoxelType;

/// An axis-aligned grid in world space. Voxel (i, j, k) has its centre at
/// `origin + (i, j, k) * spacing`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReferenceGrid {
    pub dims: [usize; 3],
    pub spacing: [f64; 3],
    pub origin: [f64; 3],
}

impl ReferenceGrid {
    pub fn voxel_count(&self) -> usize {
        self.dims.iter().product()
    }

    pub fn world_from_voxel(&self) -> DMat4 {
        DMat4::from_translation(DVec3::from(self.origin)) * DMat4::from_scale(DVec3::from(self.spacing))
    }

    /// World position of the centre of voxel (i, j, k).
    pub fn world_of(&self, i: usize, j: usize, k: usize) -> [f64; 3] {
        [
            self.origin[0] + i as f64 * self.spacing[0],
            self.origin[1] + j as f64 * self.spacing[1],
            self.origin[2] + k as f64 * self.spacing[2],
        ]
    }

    /// The box the grid covers: voxel centres ± half a voxel.
    pub fn world_bounds(&self) -> ([f64; 3], [f64; 3]) {
        let lo = std::array::from_fn(|a| self.origin[a] - 0.5 * self.spacing[a]);
        let hi = std::array::from_fn(|a| self.origin[a] + (self.dims[a] as f64 - 0.5) * self.spacing[a]);
        (lo, hi)
    }

    /// The finest spacing: the length of one "reference voxel" step (transfer-function alpha
    /// is defined per step of this length).
    pub fn finest_spacing(&self) -> f64 {
        self.spacing.iter().copied().fold(f64::INFINITY, f64::min)
    }

    #[inline]
    pub fn index(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.dims[0] * (j + self.dims[1] * k)
    }
}

/// One modality on the reference grid, normalized to [0, 1] through its window.
#[derive(Clone, Debug)]
pub struct Channel {
    pub name: String,
    /// Normalized intensities, one per reference voxel (x fastest). 0 outside the modality.
    pub data: Vec<f32>,
    /// The window in real units that maps to [0, 1].
    pub window: [f64; 2],
    /// Real min/max of the source modality.
    pub value_range: [f64; 2],
    pub unit: Option<String>,
    pub labels: bool,
    /// Voxel type of the source file.
    pub source_type: VoxelType,
}

impl Channel {
    /// Real value (in the modality's units) of a normalized intensity.
    pub fn denormalize(&self, t: f32) -> f64 {
        self.window[0] + t as f64 * (self.window[1] - self.window[0])
    }
}

/// All modalities of a data set resampled onto one grid.
#[derive(Clone, Debug)]
pub struct ResampledVolume {
    pub name: String,
    pub grid: ReferenceGrid,
    pub channels: Vec<Channel>,
}

impl ResampledVolume {
    pub fn channel(&self, name: &str) -> Option<&Channel> {
        self.channels.iter().find(|c| c.name == name)
    }

    /// Bytes of the normalized data at 16 bits per modality and voxel (the figure that the
    /// compression ratio of a `.mmvi` file is measured against).
    pub fn resampled_bytes_u16(&self) -> u64 {
        self.grid.voxel_count() as u64 * self.channels.len() as u64 * 2
    }
}
