//! The native CPU backend: all three algorithms (`standard`, `reference`, `deferred`) on the
//! CPU, without a wgpu device, for machines whose only adapter is a software one (lavapipe,
//! SwiftShader, WARP) or none. The arithmetic is the CPU twins' (`cpu_reference.rs`,
//! `deferred/cpu_twin.rs`: the same uniforms and formulas as the WGSL), so the images match
//! the GPU path's; the speed comes from keeping what does not change between frames (u16
//! modalities, ID volume + cluster table, the fused table and light volumes per transfer
//! function), rayon over tiles of pixels and groups of light rays, per-thread accumulation
//! buffers instead of atomics, and early ray termination.
//!
//! [`CpuRenderer`] has the surface of [`super::Renderer`]: `upload`, `upload_clustered`,
//! `upload_with_clusters`, `release`, `render`, `render_cancellable`, `render_linear`,
//! `set_deferred_options`, `gpu_bytes` (here: the bytes of CPU memory held), returning the same
//! [`Frame`] and [`RenderStats`] (`adapter` names the CPU). Volumes are held against a
//! memory budget (`MMVI_CPU_MEMORY_MB`, default half the available memory).
//!
//! Files: `raycast.rs` (`standard`, `reference`), `deferred.rs` (the deferred frame: its
//! passes in order and the per-volume cache), `visibility.rs` (the visibility pass, flat
//! nodes), `light_pass.rs` (the light rays over interleaved light volumes), `skip.rs`
//! (empty-space skipping by bricks), `tiles.rs` (the work split and cancellation).

use std::collections::HashMap;

pub mod deferred;
pub mod light_pass;
pub mod raycast;
pub mod skip;
pub mod tiles;
pub mod visibility;

use super::deferred::{DeferredOptions, check_clustered};
use super::volume_gpu::check_volume;
use super::{Algorithm, CancelToken, Frame, RenderError, Result, Scene, VolumeHandle};
use crate::transform::ClusteredVolume;
use crate::volume::ResampledVolume;
use deferred::DeferredCache;
use raycast::RawVolume;

/// A volume held by the CPU renderer.
struct CpuVolume {
    /// The modalities for `standard` and `reference` (the decoded intensities of a `.mmvi`).
    raw: RawVolume,
    /// The ID volume + cluster table for `deferred`.
    clustered: Option<ClusteredVolume>,
    cache: Option<DeferredCache>,
}

impl CpuVolume {
    fn bytes(&self) -> u64 {
        self.raw.bytes()
            + self.clustered.as_ref().map_or(0, clustered_bytes)
            + self.cache.as_ref().map_or(0, |c| c.bytes())
    }
}

/// Bytes of an ID volume + cluster table (+ error volume).
pub fn clustered_bytes(cv: &ClusteredVolume) -> u64 {
    (cv.ids.len() * cv.ids.bytes_per_id() + cv.table.rows.len() * 2) as u64
        + cv.error.as_ref().map_or(0, |e| e.data.len() as u64)
}

/// The CPU renderer. `Send`; meant to live on one render thread, using the rayon pool.
pub struct CpuRenderer {
    volumes: HashMap<u64, CpuVolume>,
    next_key: u64,
    options: DeferredOptions,
    budget: u64,
    adapter: String,
    last_frame_bytes: u64,
}

const _: () = {
    const fn assert_send<T: Send>() {}
    assert_send::<CpuRenderer>();
};

impl Default for CpuRenderer {
    fn default() -> Self {
        CpuRenderer::new()
    }
}

/// The CPU as the frames' `adapter` names it, e.g. `cpu: 2 threads (rayon)`.
pub fn adapter_name() -> String {
    format!("cpu: {} threads (rayon)", rayon::current_num_threads())
}

impl CpuRenderer {
    pub fn new() -> CpuRenderer {
        let budget = std::env::var("MMVI_CPU_MEMORY_MB")
            .ok()
            .and_then(|v| v.trim().parse::<u64>().ok())
            .map(|m| m << 20)
            .or_else(|| super::gpu::available_system_memory().map(|b| b / 2))
            .unwrap_or(4 << 30);
        CpuRenderer {
            volumes: HashMap::new(),
            next_key: 1,
            options: DeferredOptions::default(),
            budget,
            adapter: adapter_name(),
            last_frame_bytes: 0,
        }
    }

    /// The adapter name the frames report.
    pub fn adapter(&self) -> &str {
        &self.adapter
    }

    /// The memory budget for volumes, in bytes.
    pub fn memory_budget(&self) -> u64 {
        self.budget
    }

    /// Sets the memory budget for volumes (bytes).
    pub fn set_memory_budget(&mut self, bytes: u64) {
        self.budget = bytes;
    }

    pub fn deferred_options(&self) -> &DeferredOptions {
        &self.options
    }

    /// Replaces the deferred renderer's options (validated).
    pub fn set_deferred_options(&mut self, options: DeferredOptions) -> Result<()> {
        options.validate()?;
        self.options = options;
        Ok(())
    }

    fn check_budget(&self, needed: u64, dims: [usize; 3], modalities: usize) -> Result<()> {
        let held: u64 = self.volumes.values().map(|v| v.bytes()).sum();
        if held.saturating_add(needed) > self.budget {
            return Err(RenderError::OverMemoryBudget {
                needed_mib: needed as f64 / (1u64 << 20) as f64,
                budget_mib: self.budget.saturating_sub(held) as f64 / (1u64 << 20) as f64,
                dims,
                modalities,
            });
        }
        Ok(())
    }

    /// Takes a resampled volume (raw modalities; `deferred` is not available for it).
    pub fn upload(&mut self, id: &str, volume: &ResampledVolume) -> Result<VolumeHandle> {
        check_volume(volume)?;
        let n = volume.channels.len();
        self.check_budget(volume.grid.voxel_count() as u64 * n as u64 * 2, volume.grid.dims, n)?;
        Ok(self.insert(id, CpuVolume { raw: RawVolume::new(volume), clustered: None, cache: None }))
    }

    /// Takes a clustered volume (`.mmvi`): the decoded intensities for `standard` and
    /// `reference`, the ID volume + cluster table for `deferred`.
    pub fn upload_clustered(&mut self, id: &str, volume: &ClusteredVolume) -> Result<VolumeHandle> {
        check_clustered(volume)?;
        self.check_ids(volume)?;
        let n = volume.modalities.len();
        let raw = volume.grid.voxel_count() as u64 * n as u64 * 2;
        self.check_budget(raw + clustered_bytes(volume), volume.grid.dims, n)?;
        let decoded = volume.decode_intensities();
        check_volume(&decoded)?;
        let v = CpuVolume { raw: RawVolume::new(&decoded), clustered: Some(volume.clone()), cache: None };
        Ok(self.insert(id, v))
    }

    /// Takes a volume with its clustered representation (on the same grid, with the same
    /// modalities): `raw` for `standard` and `reference`, `clustered` for `deferred`.
    pub fn upload_with_clusters(
        &mut self,
        id: &str,
        raw: &ResampledVolume,
        clustered: &ClusteredVolume,
    ) -> Result<VolumeHandle> {
        check_volume(raw)?;
        check_clustered(clustered)?;
        self.check_ids(clustered)?;
        if raw.grid.dims != clustered.grid.dims || raw.channels.len() != clustered.modalities.len() {
            return Err(RenderError::InvalidVolume {
                message: format!(
                    "`{id}`: the clustered volume ({:?}, {} modalities) does not match the raw one ({:?}, {})",
                    clustered.grid.dims,
                    clustered.modalities.len(),
                    raw.grid.dims,
                    raw.channels.len()
                ),
            });
        }
        let n = raw.channels.len();
        let needed = raw.grid.voxel_count() as u64 * n as u64 * 2 + clustered_bytes(clustered);
        self.check_budget(needed, raw.grid.dims, n)?;
        let v = CpuVolume { raw: RawVolume::new(raw), clustered: Some(clustered.clone()), cache: None };
        Ok(self.insert(id, v))
    }

    fn check_ids(&self, cv: &ClusteredVolume) -> Result<()> {
        if cv.ids.len() != cv.grid.voxel_count() {
            return Err(RenderError::InvalidVolume {
                message: format!("`{}`: {} IDs for a grid of {:?}", cv.name, cv.ids.len(), cv.grid.dims),
            });
        }
        Ok(())
    }

    fn insert(&mut self, id: &str, v: CpuVolume) -> VolumeHandle {
        let key = self.next_key;
        self.next_key += 1;
        let handle = VolumeHandle {
            key,
            id: id.to_string(),
            gpu_bytes: v.bytes(),
            modalities: v.raw.names.clone(),
            dims: v.raw.grid.dims,
        };
        self.volumes.insert(key, v);
        handle
    }

    /// Frees a volume. Returns whether it was loaded.
    pub fn release(&mut self, handle: &VolumeHandle) -> bool {
        self.volumes.remove(&handle.key).is_some()
    }

    /// Whether `handle` can be rendered `deferred`.
    pub fn has_clustered(&self, handle: &VolumeHandle) -> bool {
        self.volumes.get(&handle.key).is_some_and(|v| v.clustered.is_some())
    }

    /// Bytes held: every volume (with its light volumes) plus the last frame's buffers.
    pub fn gpu_bytes(&self) -> u64 {
        self.volumes.values().map(|v| v.bytes()).sum::<u64>() + self.last_frame_bytes
    }

    /// Renders one frame.
    pub fn render(
        &mut self,
        handle: &VolumeHandle,
        scene: &Scene,
        algorithm: Algorithm,
        width: u32,
        height: u32,
    ) -> Result<Frame> {
        self.render_cancellable(handle, scene, algorithm, width, height, &CancelToken::new())
    }

    /// The frame always keeps its linear image on the CPU.
    pub fn render_linear(
        &mut self,
        handle: &VolumeHandle,
        scene: &Scene,
        algorithm: Algorithm,
        width: u32,
        height: u32,
    ) -> Result<Frame> {
        self.render(handle, scene, algorithm, width, height)
    }

    /// [`CpuRenderer::render`] that stops between two tiles once `cancel` is cancelled (or
    /// past its deadline), with [`RenderError::Cancelled`].
    pub fn render_cancellable(
        &mut self,
        handle: &VolumeHandle,
        scene: &Scene,
        algorithm: Algorithm,
        width: u32,
        height: u32,
        cancel: &CancelToken,
    ) -> Result<Frame> {
        cancel.check("starting a CPU frame")?;
        let v = self
            .volumes
            .get_mut(&handle.key)
            .ok_or_else(|| RenderError::UnknownVolume { id: handle.id.clone() })?;
        let mut frame = match algorithm {
            Algorithm::Deferred => {
                let cv = v.clustered.as_ref().ok_or_else(|| RenderError::InvalidVolume {
                    message: format!(
                        "`{}` has no clustered representation (ID volume + cluster table); the CPU backend \
                         renders `deferred` from one",
                        handle.id
                    ),
                })?;
                deferred::render(
                    cv,
                    &mut v.cache,
                    scene,
                    width,
                    height,
                    &self.options,
                    cancel,
                    &self.adapter,
                )?
            }
            _ => v.raw.render(scene, algorithm, width, height, cancel, &self.adapter)?,
        };
        frame.stats.volume_gpu_bytes = v.bytes();
        self.last_frame_bytes = frame.stats.frame_gpu_bytes;
        Ok(frame)
    }
}
