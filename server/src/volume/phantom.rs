//! The deterministic procedural demo phantom.

use super::MultiVolume;

/// Default edge length of the demo phantom.
pub const DEFAULT_DEMO_SIZE: usize = 128;

/// A multimodal phantom of `size`³ voxels.
pub fn phantom(size: usize) -> MultiVolume {
    let _ = size;
    unimplemented!("phantom: owned by the reference-grid work")
}
