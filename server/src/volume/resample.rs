//! Resampling all modalities onto the reference grid, and normalization through windows.

use super::{MultiVolume, ReferenceGrid, ResampledVolume, Result};

/// Default voxel budget of the reference grid (64 Mi voxels).
pub const DEFAULT_MAX_VOXELS: u64 = 64 * 1024 * 1024;

/// The reference grid of DESIGN.md §2: the union of the modalities' world boxes, axis-aligned,
/// voxel size = the finest spacing, enlarged until it fits `max_voxels`.
pub fn reference_grid(volume: &MultiVolume, max_voxels: u64) -> Result<ReferenceGrid> {
    let _ = (volume, max_voxels);
    unimplemented!("reference_grid: owned by the reference-grid work")
}

/// Resamples every modality into `grid` (trilinear, nearest for labels) and normalizes it.
pub fn resample(volume: &MultiVolume, grid: &ReferenceGrid) -> Result<ResampledVolume> {
    let _ = (volume, grid);
    unimplemented!("resample: owned by the reference-grid work")
}

/// `reference_grid` then `resample`.
pub fn to_reference(volume: &MultiVolume, max_voxels: u64) -> Result<ResampledVolume> {
    let grid = reference_grid(volume, max_voxels)?;
    resample(volume, &grid)
}
