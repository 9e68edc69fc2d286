//! What one load may take, checked before anything is read: the number of modalities (one cap
//! for the reader, the transform and the renderers) and an estimate of the host memory a load
//! needs against a budget.

use std::path::PathBuf;

use super::{Result, VolumeError};

/// Most modalities of one volume, everywhere: manifests, uploads, the transform and the
/// `.mmvi` file. The renderers' volume uniform holds this many channels, so a volume with more
/// could be read and transformed but never drawn.
pub const MAX_MODALITIES: usize = 8;

// One cap: the renderers' limit is the volume's limit.
const _: () = assert!(MAX_MODALITIES == crate::render::uniforms::MAX_MODALITIES);

/// Host bytes a load holds per voxel of a file while it is read (decoded up to f32, the largest
/// common case; f64 files are counted at 4 too, their scaling makes them f32 on the grid).
pub const HOST_BYTES_PER_FILE_VOXEL: u64 = 4;
/// Host bytes per voxel and modality of the resampled reference grid (f32).
pub const HOST_BYTES_PER_GRID_VOXEL: u64 = 4;
/// Default host-memory budget of one load: 8 GiB.
pub const DEFAULT_MAX_LOAD_BYTES: u64 = 8 << 30;

/// The limits of one load (a manifest, an upload, a data-directory volume).
#[derive(Clone, Debug)]
pub struct LoadLimits {
    /// Largest voxel count of one file.
    pub max_voxels_per_file: u64,
    /// Most modalities; at most [`MAX_MODALITIES`].
    pub max_modalities: usize,
    /// Host-memory budget of the whole load: the files' voxels as they are read plus the
    /// resampled grid, estimated from the headers before any voxels are read.
    pub max_load_bytes: u64,
    /// The folder every named path must stay in ([`super::confine`]); `None`: as written.
    pub confine: Option<PathBuf>,
    /// Checked while the files are read ([`super::Cancel`]).
    pub cancel: super::Cancel,
}

impl LoadLimits {
    /// The command line's limits: a per-file voxel budget, the modality cap, the default
    /// memory budget, paths as written.
    pub fn per_file(max_voxels_per_file: u64) -> LoadLimits {
        LoadLimits {
            max_voxels_per_file,
            max_modalities: MAX_MODALITIES,
            max_load_bytes: DEFAULT_MAX_LOAD_BYTES,
            confine: None,
            cancel: super::Cancel::never(),
        }
    }

    /// Refuses `count` modalities above the cap, before anything is read.
    pub fn check_modalities(&self, what: &str, count: usize) -> Result<()> {
        let cap = self.max_modalities.min(MAX_MODALITIES);
        if count == 0 || count > cap {
            return Err(VolumeError::Invalid {
                message: format!("{what}: {count} modalities; 1 to {cap} are allowed"),
            });
        }
        Ok(())
    }

    /// The voxel budget of the next file when `used_bytes` of the load budget are taken: the
    /// smaller of the per-file budget and what the memory budget has left.
    pub fn next_file_voxels(&self, used_bytes: u64) -> u64 {
        let left = self.max_load_bytes.saturating_sub(used_bytes) / HOST_BYTES_PER_FILE_VOXEL;
        self.max_voxels_per_file.min(left)
    }
}

/// The estimated host bytes of a load: the files' voxels plus `modalities` channels of a grid
/// of `grid_voxels`. A pure function, so that other budgets can share it.
pub fn load_estimate_bytes(file_voxels: &[u64], modalities: usize, grid_voxels: u64) -> u64 {
    let files =
        file_voxels.iter().fold(0u64, |a, &v| a.saturating_add(v.saturating_mul(HOST_BYTES_PER_FILE_VOXEL)));
    files.saturating_add(
        (modalities as u64).saturating_mul(grid_voxels).saturating_mul(HOST_BYTES_PER_GRID_VOXEL),
    )
}

/// Refuses a resampling whose estimate passes the budget, before the grid is allocated.
pub fn check_grid_budget(
    limits: &LoadLimits,
    file_voxels: &[u64],
    modalities: usize,
    grid_voxels: u64,
) -> Result<()> {
    let need = load_estimate_bytes(file_voxels, modalities, grid_voxels);
    if need > limits.max_load_bytes {
        return Err(VolumeError::Invalid {
            message: format!(
                "the load needs an estimated {need} bytes of host memory ({modalities} modalities on a grid of {grid_voxels} voxels), over the budget of {} bytes",
                limits.max_load_bytes
            ),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn modality_cap_and_budget() {
        let l = LoadLimits { max_load_bytes: 1000, ..LoadLimits::per_file(100) };
        assert!(l.check_modalities("m", 8).is_ok());
        assert!(l.check_modalities("m", 9).is_err());
        assert!(l.check_modalities("m", 0).is_err());
        assert_eq!(l.next_file_voxels(0), 100);
        assert_eq!(l.next_file_voxels(800), 50);
        assert_eq!(l.next_file_voxels(5000), 0);
        assert_eq!(load_estimate_bytes(&[10, 20], 2, 100), 120 + 800);
        assert!(check_grid_budget(&l, &[10], 2, 100).is_ok());
        assert!(check_grid_budget(&l, &[10], 3, 100).is_err());
        assert_eq!(load_estimate_bytes(&[u64::MAX], 8, u64::MAX), u64::MAX);
    }
}
