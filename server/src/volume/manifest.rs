//! The TOML manifest that makes one multimodal data set out of files.

use std::path::Path;

use super::{MultiVolume, Result};

/// Reads the manifest at `path` and every file it names (paths relative to the manifest).
pub fn load_manifest(path: &Path, max_voxels_per_file: u64) -> Result<MultiVolume> {
    let _ = (path, max_voxels_per_file);
    unimplemented!("load_manifest: owned by the readers work")
}
