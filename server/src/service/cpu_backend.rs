//! The native CPU renderer ([`crate::render::cpu::CpuRenderer`]) behind the render thread's
//! [`RenderBackend`] trait: what `mmvi serve` uses on a machine without a hardware GPU
//! (`backend = "auto"`) or when asked (`backend = "cpu"`). It draws all three algorithms
//! from the same uploads as [`super::gpu_backend::GpuBackend`] (the modalities, plus the ID
//! volume and cluster table where the volume has them), with the same scene vocabulary and
//! stats, plus `"backend": "cpu"`. Its memory counts as the backend's "GPU" bytes
//! (`gpu_bytes`, `/metrics`), so that the same eviction budget bounds it.

use std::collections::HashMap;
use std::sync::Arc;

use serde_json::Value;

use super::backend::{BackendError, BackendFactory, BackendInfo, RenderBackend, RenderOutput, SceneModel};
use super::scene_model::RenderSceneModel;
use super::volumes::{VolumeData, VolumeKey};
use crate::render::cpu::{CpuRenderer, clustered_bytes};
use crate::render::{Algorithm, CancelToken, RenderError, Scene, VolumeHandle};

/// The algorithms offered, the default (the paper's method) first.
const PREFERENCE: [Algorithm; 3] = [Algorithm::Deferred, Algorithm::Standard, Algorithm::Reference];

fn cpu_err(e: RenderError) -> BackendError {
    if e.is_cancelled() {
        BackendError::Cancelled(e.to_string())
    } else if let RenderError::Scene { field, message } = &e {
        BackendError::InvalidScene(format!("{field}: {message}"))
    } else {
        BackendError::Gpu(e.to_string())
    }
}

pub struct CpuBackend {
    renderer: CpuRenderer,
    handles: HashMap<VolumeKey, VolumeHandle>,
    info: BackendInfo,
}

impl CpuBackend {
    /// The CPU backend; `reason` says why it was chosen (reported in [`BackendInfo`]).
    pub fn new(reason: String) -> CpuBackend {
        let renderer = CpuRenderer::new();
        let adapter = renderer.adapter().to_string();
        let info = BackendInfo {
            name: format!("mmvi CPU renderer on {adapter}"),
            backend: "cpu".into(),
            adapter,
            reason,
            algorithms: PREFERENCE.iter().map(|a| a.name().to_string()).collect(),
            default_algorithm: PREFERENCE[0].name().to_string(),
        };
        CpuBackend { renderer, handles: HashMap::new(), info }
    }

    /// A factory for the render thread.
    pub fn factory(reason: String) -> BackendFactory {
        Box::new(move || Ok(Box::new(CpuBackend::new(reason)) as Box<dyn RenderBackend>))
    }
}

impl RenderBackend for CpuBackend {
    fn info(&self) -> BackendInfo {
        self.info.clone()
    }

    fn scene_model(&self) -> Arc<dyn SceneModel> {
        Arc::new(RenderSceneModel)
    }

    fn estimate_upload_bytes(&self, volume: &VolumeData) -> u64 {
        let raw = volume.meta.voxels * volume.meta.modalities.len() as u64 * 2;
        raw + volume.clustered.as_ref().map_or(0, |c| clustered_bytes(c))
    }

    fn upload(&mut self, volume: &VolumeData) -> Result<u64, BackendError> {
        let v = &volume.resampled;
        let handle = match &volume.clustered {
            Some(c) => self.renderer.upload_with_clusters(&volume.meta.id, v, c),
            None => self.renderer.upload(&volume.meta.id, v),
        }
        .map_err(cpu_err)?;
        let bytes = handle.gpu_bytes();
        if let Some(old) = self.handles.insert(volume.key, handle) {
            self.renderer.release(&old);
        }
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
        let scene = Scene::from_value(scene).map_err(cpu_err)?;
        let handle = self.handles.get(&key).ok_or(BackendError::NotResident(key))?.clone();
        let frame = self
            .renderer
            .render_cancellable(&handle, &scene, algorithm, width, height, cancel)
            .map_err(cpu_err)?;
        RenderOutput::from_frame(frame, "cpu")
    }

    fn gpu_bytes(&self) -> u64 {
        self.renderer.gpu_bytes()
    }
}
