//! `standard` and `reference` on the CPU: the ray loop of the CPU twin
//! ([`crate::render::cpu_reference::march`], the arithmetic of `shaders/standard.wgsl` and
//! `shaders/reference.wgsl`) over the volume's u16 modalities kept since upload, tiles in
//! parallel, cancellable between tiles.

use std::time::Instant;

use super::super::cpu_reference::{
    Field, Pixel, interleave, march, quantized_channels, raycast_frame, raycast_inputs,
};
use super::super::uniforms::{FrameUniform, VolumeUniform};
use super::super::volume_gpu::BrickRanges;
use super::super::{Algorithm, CancelToken, Frame, Result, Scene};
use super::tiles;
use crate::volume::{ReferenceGrid, ResampledVolume};

/// The modalities as the ray casters sample them: u16 per voxel, as the GPU textures.
pub struct RawVolume {
    pub grid: ReferenceGrid,
    pub names: Vec<String>,
    pub labels: Vec<bool>,
    vol: VolumeUniform,
    /// One u16 plane per modality; empty where the modalities are interleaved.
    channels: Vec<Vec<u16>>,
    /// Up to 4 modalities interleaved per voxel (a sample reads 8 voxels for all of them).
    voxels: Vec<[u16; 4]>,
    /// Per brick and modality the range of values its samples read (for the occupancy grid).
    ranges: BrickRanges,
}

impl RawVolume {
    pub fn new(volume: &ResampledVolume) -> RawVolume {
        let labels: Vec<bool> = volume.channels.iter().map(|c| c.labels).collect();
        let mut channels = quantized_channels(volume);
        let ranges = BrickRanges::compute(&volume.grid, &channels);
        let voxels =
            if channels.len() <= 4 { interleave(&std::mem::take(&mut channels)) } else { Vec::new() };
        RawVolume {
            grid: volume.grid.clone(),
            names: volume.channels.iter().map(|c| c.name.clone()).collect(),
            vol: VolumeUniform::new(&volume.grid, &labels),
            labels,
            ranges,
            channels,
            voxels,
        }
    }

    /// Bytes held (2 per voxel and modality, 8 per voxel where interleaved, plus the brick
    /// ranges).
    pub fn bytes(&self) -> u64 {
        self.channels.iter().map(|c| c.len() as u64 * 2).sum::<u64>()
            + self.voxels.len() as u64 * 8
            + self.ranges.ranges.len() as u64 * 4
    }

    /// Renders `standard` or `reference`.
    pub fn render(
        &self,
        scene: &Scene,
        algorithm: Algorithm,
        width: u32,
        height: u32,
        cancel: &CancelToken,
        adapter: &str,
    ) -> Result<Frame> {
        let start = Instant::now();
        let (reference, baked) = raycast_inputs(&self.names, &self.labels, scene, algorithm, width, height)?;
        let mut frame = FrameUniform::new(scene, &self.grid, width, height);
        frame.visible_mask = baked.visible_mask;
        // The occupancy grid of this frame's transfer functions (one byte per brick).
        let occupancy = baked.occupancy(&self.ranges);
        let field = if self.channels.is_empty() {
            Field::interleaved(&self.vol, &self.voxels, &baked)
        } else {
            Field::new(&self.vol, &self.channels, &baked)
        }
        .with_occupancy(&occupancy, self.ranges.bricks);
        let what = format!("rendering {algorithm} {width}x{height} on the CPU");
        let pixels: Vec<Pixel> =
            tiles::map_pixels(width, height, cancel, &what, |x, y| march(&field, &frame, reference, x, y))?;
        let mut f = raycast_frame(&pixels, &frame, algorithm, scene.lights.len() as u32, adapter, start);
        f.stats.frame_gpu_bytes = std::mem::size_of_val(pixels.as_slice()) as u64;
        Ok(f)
    }
}
