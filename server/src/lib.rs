//! mmvi: multimodal volume illumination.
//!
//! - [`volume`]: read, validate and resample co-registered modalities onto one grid;
//! - [`transform`]: stage 1, the illumination-aware clustering and the `.mmvi` file;
//! - [`render`]: the GPU renderers (standard, reference, deferred);
//! - [`service`]: the axum service that streams frames to browsers;
//! - [`cli`]: the `mmvi` command line.

pub mod cli;
pub mod render;
pub mod service;
pub mod transform;
pub mod volume;
