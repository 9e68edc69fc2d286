//! Picks the reader for a file by its name and applies the per-file options.

use std::path::{Path, PathBuf};

use super::{Modality, Result};

/// Options that a file format cannot always carry itself; they come from the manifest entry
/// or the command line.
#[derive(Clone, Debug, Default)]
pub struct ReadOptions {
    /// Modality name; default: the file stem.
    pub name: Option<String>,
    /// Voxel spacing in mm, for formats without one (TIFF, raw); overrides nothing else.
    pub spacing: Option<[f64; 3]>,
    /// Explicit window in real units.
    pub window: Option<[f64; 2]>,
    /// A label volume.
    pub labels: bool,
    /// Raw-file description given inline (manifest entry), instead of a JSON sidecar.
    pub raw: Option<super::raw::RawSpec>,
    /// Largest voxel count accepted from one file (protects against absurd headers).
    pub max_voxels: Option<u64>,
}

/// Reads one modality from `path` (NIfTI, NRRD, TIFF, raw + JSON sidecar).
pub fn read_file(path: &Path, opts: &ReadOptions) -> Result<Modality> {
    let _ = (path, opts);
    unimplemented!("read_file: owned by the readers work")
}

#[allow(dead_code)] // used by the readers
pub(crate) fn file_stem(path: &Path) -> String {
    let name = path.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    for ext in [".nii.gz", ".nii", ".nrrd", ".nhdr", ".tiff", ".tif", ".raw.json", ".raw", ".json"] {
        if let Some(stem) = name.strip_suffix(ext) {
            return stem.to_string();
        }
    }
    PathBuf::from(&name).file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or(name)
}
