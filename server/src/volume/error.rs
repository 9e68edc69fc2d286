//! Errors of reading, validating and resampling volumes. Each names the file and the field.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum VolumeError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: file not found", path.display())]
    NotFound { path: PathBuf },
    #[error("{}: field `{field}`: {message}", path.display())]
    Field { path: PathBuf, field: String, message: String },
    #[error("{}: {message}", path.display())]
    Format { path: PathBuf, message: String },
    #[error("{}: truncated: header declares {expected} bytes of voxel data, file holds {found}", path.display())]
    Truncated { path: PathBuf, expected: u64, found: u64 },
    #[error("{}: dims {dims:?} overflow the address space", path.display())]
    DimsOverflow { path: PathBuf, dims: Vec<u64> },
    #[error("{}: {voxels} voxels exceed the budget of {limit} voxels", path.display())]
    TooLarge { path: PathBuf, voxels: u64, limit: u64 },
    #[error("{}: unknown voxel type `{name}`", path.display())]
    UnknownType { path: PathBuf, name: String },
    #[error("{}: unknown encoding `{name}`", path.display())]
    UnknownEncoding { path: PathBuf, name: String },
    #[error("{}: the voxel-to-world transform is singular or not finite ({field})", path.display())]
    SingularAffine { path: PathBuf, field: String },
    #[error("{}: gzip data is corrupt: {message}", path.display())]
    Gzip { path: PathBuf, message: String },
    #[error("{}: unsupported file type (expected .nii, .nii.gz, .nrrd, .nhdr, .tif, .tiff, .mha, .mhd, .dcm or a DICOM folder, .raw + .json, .json, .mmvi)", path.display())]
    UnsupportedFile { path: PathBuf },
    #[error("{}: manifest: {message}", path.display())]
    Manifest { path: PathBuf, message: String },
    #[error("{message}")]
    Invalid { message: String },
    /// A modality that cannot be placed on or resampled into the reference grid (empty dims,
    /// voxel count not matching the dims, a non-finite affine, a bad window).
    #[error("modality `{name}`{}: {message}", .path.as_ref().map(|p| format!(" ({})", p.display())).unwrap_or_default())]
    Modality { name: String, path: Option<PathBuf>, message: String },
    /// A reference-grid voxel budget outside `1..=limit`.
    #[error("voxel budget of {max_voxels} voxels is out of range: it must be between 1 and {limit}")]
    Budget { max_voxels: u64, limit: u64 },
    /// The load was cancelled (an upload job's cancel or time limit, [`super::Cancel`]).
    #[error("cancelled")]
    Cancelled,
    /// An error of one modality of a manifest: names the manifest, the entry and its file.
    #[error("{}: modality[{index}] `{modality}`: {source}", path.display())]
    InManifest {
        path: PathBuf,
        index: usize,
        modality: String,
        #[source]
        source: Box<VolumeError>,
    },
}

impl VolumeError {
    pub fn field(path: impl Into<PathBuf>, field: impl Into<String>, message: impl Into<String>) -> Self {
        VolumeError::Field { path: path.into(), field: field.into(), message: message.into() }
    }

    pub fn format(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        VolumeError::Format { path: path.into(), message: message.into() }
    }

    /// An error about one modality, naming it and the file it came from.
    pub fn modality(m: &super::Modality, message: impl Into<String>) -> Self {
        VolumeError::Modality { name: m.name.clone(), path: m.source.clone(), message: message.into() }
    }

    /// Whether this is [`VolumeError::Cancelled`], also inside a manifest's error.
    pub fn is_cancelled(&self) -> bool {
        match self {
            VolumeError::Cancelled => true,
            VolumeError::InManifest { source, .. } => source.is_cancelled(),
            _ => false,
        }
    }

    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        let path = path.into();
        if source.kind() == std::io::ErrorKind::NotFound {
            VolumeError::NotFound { path }
        } else {
            VolumeError::Io { path, source }
        }
    }
}

pub type Result<T, E = VolumeError> = std::result::Result<T, E>;
