//! The real renderer (`crate::render`) behind the render thread's [`RenderBackend`] trait. Its
//! scene vocabulary is [`RenderSceneModel`] (`scene_model.rs`, the `Scene` of `docs/scene.md`).
//!
//! Volumes are uploaded as their resampled modalities plus, where they have one, their
//! clustered representation (ID volume and cluster table), which the deferred renderer draws:
//! `.mmvi` volumes (the ray casters then sample the decoded intensities) and the demo and
//! manifest volumes, clustered on load (`volumes.rs`; the ray casters sample the originals).
//! The GPU renderer runs all three algorithms on every adapter (the deferred light pass picks
//! float or fixed-point accumulation itself), so all three are offered; the default is
//! deferred (the paper's method). A lost device is recreated, and every volume is uploaded
//! again on next use.

use std::collections::HashMap;
use std::sync::Arc;

use serde_json::Value;

use super::backend::{BackendError, BackendFactory, BackendInfo, RenderBackend, RenderOutput, SceneModel};
use super::scene_model::RenderSceneModel;
use super::volumes::{VolumeData, VolumeKey};
use crate::render::{
    Algorithm, CancelToken, GpuContext, GpuOptions, RenderError, Renderer, Scene, VolumeHandle,
};

/// The algorithms offered, the default (the paper's method) first.
const PREFERENCE: [Algorithm; 3] = [Algorithm::Deferred, Algorithm::Standard, Algorithm::Reference];

fn gpu_err(e: RenderError) -> BackendError {
    if e.is_cancelled() {
        BackendError::Cancelled(e.to_string())
    } else if e.is_device_lost() {
        BackendError::DeviceLost(e.to_string())
    } else if let RenderError::Scene { field, message } = &e {
        BackendError::InvalidScene(format!("{field}: {message}"))
    } else {
        BackendError::Gpu(e.to_string())
    }
}

pub struct GpuBackend {
    options: GpuOptions,
    ctx: GpuContext,
    renderer: Renderer,
    handles: HashMap<VolumeKey, VolumeHandle>,
    info: BackendInfo,
}

impl GpuBackend {
    /// Opens the adapter `options` choose (`MMVI_ADAPTER`; lavapipe without a GPU).
    pub fn new(options: GpuOptions) -> Result<GpuBackend, BackendError> {
        GpuBackend::with_reason(options, "asked for (backend = gpu)".into())
    }

    /// [`GpuBackend::new`], reporting `reason` as why the GPU backend was chosen.
    pub fn with_reason(options: GpuOptions, reason: String) -> Result<GpuBackend, BackendError> {
        let ctx = GpuContext::with_options(&options).map_err(|e| BackendError::Gpu(e.to_string()))?;
        let renderer = Renderer::new(&ctx).map_err(|e| BackendError::Gpu(e.to_string()))?;
        let info = BackendInfo {
            name: format!("mmvi renderer on {}", ctx.adapter_summary()),
            backend: "gpu".into(),
            adapter: ctx.adapter_summary().to_string(),
            reason,
            algorithms: PREFERENCE.iter().map(|a| a.name().to_string()).collect(),
            default_algorithm: PREFERENCE[0].name().to_string(),
        };
        Ok(GpuBackend { options, ctx, renderer, handles: HashMap::new(), info })
    }

    /// A factory for the render thread.
    pub fn factory(options: GpuOptions) -> BackendFactory {
        Box::new(move || Ok(Box::new(GpuBackend::new(options)?) as Box<dyn RenderBackend>))
    }

    /// A factory for the render thread, with the reason the GPU backend was chosen.
    pub fn factory_with_reason(options: GpuOptions, reason: String) -> BackendFactory {
        Box::new(move || Ok(Box::new(GpuBackend::with_reason(options, reason)?) as Box<dyn RenderBackend>))
    }

    fn recreate(&mut self) -> Result<(), BackendError> {
        tracing::warn!("GPU device lost: recreating the context; volumes will be uploaded again");
        self.handles.clear();
        self.ctx = GpuContext::with_options(&self.options).map_err(|e| BackendError::Gpu(e.to_string()))?;
        self.renderer = Renderer::new(&self.ctx).map_err(|e| BackendError::Gpu(e.to_string()))?;
        Ok(())
    }

    fn lost(&mut self, e: BackendError) -> BackendError {
        if matches!(e, BackendError::DeviceLost(_))
            && let Err(again) = self.recreate()
        {
            tracing::error!("recreating the GPU context failed: {again}");
        }
        e
    }
}

impl RenderBackend for GpuBackend {
    fn info(&self) -> BackendInfo {
        self.info.clone()
    }

    fn scene_model(&self) -> Arc<dyn SceneModel> {
        Arc::new(RenderSceneModel)
    }

    fn estimate_upload_bytes(&self, volume: &VolumeData) -> u64 {
        let raw =
            volume.meta.voxels * crate::render::volume_gpu::raw_bytes_per_voxel(volume.meta.modalities.len());
        let clustered = volume
            .clustered
            .as_ref()
            .map_or(0, |c| (c.ids.len() * c.ids.bytes_per_id() + c.table.rows.len() * 2) as u64);
        raw + clustered
    }

    fn upload(&mut self, volume: &VolumeData) -> Result<u64, BackendError> {
        let v = &volume.resampled;
        let uploaded = match &volume.clustered {
            // The intensities (a .mmvi's decoded ones; the originals of a volume clustered on
            // load) plus the ID volume and cluster table for the deferred renderer.
            Some(c) => self.renderer.upload_with_clusters(&volume.meta.id, v, c),
            None => self.renderer.upload(&volume.meta.id, v),
        };
        let handle = match uploaded {
            Ok(h) => h,
            Err(e) => return Err(self.lost(gpu_err(e))),
        };
        let bytes = handle.gpu_bytes();
        self.handles.insert(volume.key, handle);
        Ok(bytes)
    }

    fn evict(&mut self, key: VolumeKey) {
        if let Some(h) = self.handles.remove(&key) {
            self.renderer.release(&h);
        }
    }

    fn render(
        &mut self,
        key: VolumeKey,
        scene: &Value,
        algorithm: &str,
        width: u32,
        height: u32,
        cancel: &CancelToken,
    ) -> Result<RenderOutput, BackendError> {
        let algorithm: Algorithm = algorithm.parse().map_err(BackendError::UnknownAlgorithm)?;
        let scene = Scene::from_value(scene).map_err(gpu_err)?;
        let handle = self.handles.get(&key).ok_or(BackendError::NotResident(key))?.clone();
        let frame = match self.renderer.render_cancellable(&handle, &scene, algorithm, width, height, cancel)
        {
            Ok(f) => f,
            Err(e) => return Err(self.lost(gpu_err(e))),
        };
        RenderOutput::from_frame(frame, "gpu")
    }

    fn gpu_bytes(&self) -> u64 {
        self.renderer.gpu_bytes()
    }

    fn live_gpu_objects(&self) -> Option<crate::render::LiveGpuObjects> {
        Some(self.renderer.context().live_objects())
    }
}
