//! Volumes: the model, one reader/writer per file format, the manifest, the reference grid,
//! resampling and normalization, and the procedural demo phantom.

pub mod cancel;
pub mod confine;
pub mod dicom;
pub mod error;
#[cfg(test)]
mod header_fuzz;
pub mod label_names;
pub mod limits;
pub mod manifest;
pub mod metaimage;
pub mod model;
pub mod nifti;
pub mod normalize;
pub mod nrrd;
pub mod ome_zarr;
pub mod phantom;
pub mod raw;
pub mod read;
pub mod reference;
pub mod resample;
pub mod tiff;

pub use cancel::Cancel;
pub use error::{Result, VolumeError};
pub use limits::{LoadLimits, MAX_MODALITIES};
pub use model::{Modality, MultiVolume, VoxelType, Voxels};
pub use read::{ReadOptions, read_file, read_modalities};
pub use reference::{Channel, ReferenceGrid, ResampledVolume};
