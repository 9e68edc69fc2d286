//! The real renderer (`crate::render`) behind the render thread's [`RenderBackend`] trait, and
//! its scene vocabulary ([`RenderSceneModel`], the `Scene` of `docs/scene.md`).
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

use image::RgbaImage;
use serde_json::Value;

use super::backend::{
    BackendError, BackendFactory, BackendInfo, RenderBackend, RenderOutput, SceneError, SceneModel,
};
use super::volumes::{SourceKind, VolumeData, VolumeKey, VolumeMeta};
use crate::render::scene::TransferFunction;
use crate::render::{Algorithm, GpuContext, GpuOptions, RenderError, Renderer, Scene, VolumeHandle, scene};

/// The algorithms offered, the default (the paper's method) first.
const PREFERENCE: [Algorithm; 3] = [Algorithm::Deferred, Algorithm::Standard, Algorithm::Reference];

fn gpu_err(e: RenderError) -> BackendError {
    if e.is_device_lost() {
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
        let ctx = GpuContext::with_options(&options).map_err(|e| BackendError::Gpu(e.to_string()))?;
        let renderer = Renderer::new(&ctx).map_err(|e| BackendError::Gpu(e.to_string()))?;
        let info = BackendInfo {
            name: format!("mmvi renderer on {}", ctx.adapter_summary()),
            algorithms: PREFERENCE.iter().map(|a| a.name().to_string()).collect(),
            default_algorithm: PREFERENCE[0].name().to_string(),
        };
        Ok(GpuBackend { options, ctx, renderer, handles: HashMap::new(), info })
    }

    /// A factory for the render thread.
    pub fn factory(options: GpuOptions) -> BackendFactory {
        Box::new(move || Ok(Box::new(GpuBackend::new(options)?) as Box<dyn RenderBackend>))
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
        let raw = volume.meta.voxels
            * volume.meta.modalities.len() as u64
            * crate::render::volume_gpu::BYTES_PER_VOXEL;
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
    ) -> Result<RenderOutput, BackendError> {
        let algorithm: Algorithm = algorithm.parse().map_err(BackendError::UnknownAlgorithm)?;
        let scene = Scene::from_value(scene).map_err(gpu_err)?;
        let handle = self.handles.get(&key).ok_or(BackendError::NotResident(key))?.clone();
        let frame = match self.renderer.render(&handle, &scene, algorithm, width, height) {
            Ok(f) => f,
            Err(e) => return Err(self.lost(gpu_err(e))),
        };
        let stats = serde_json::to_value(&frame.stats).unwrap_or(Value::Null);
        let image = RgbaImage::from_raw(frame.width, frame.height, frame.rgba8)
            .ok_or_else(|| BackendError::Gpu("the renderer returned a buffer of the wrong size".into()))?;
        Ok(RenderOutput { image, stats })
    }

    fn gpu_bytes(&self) -> u64 {
        self.renderer.gpu_bytes()
    }
}

/// The renderer's scene (`crate::render::Scene`, `docs/scene.md`) as the service's scene
/// vocabulary. The default scene names a transfer function for every modality, so that
/// viewers see (and edit) what is drawn.
pub struct RenderSceneModel;

/// The built-in demo's curated scene (`docs/demo-scene.json`): a translucent skull, the
/// vessel tree in red, the MRI-only lesion (from the label volume) in yellow, the ventricles
/// faintly blue, one warm-white key light (one light pass: lavapipe stays interactive), so that a first look at the
/// phantom shows its inner structures and their shadows rather than an opaque shell.
pub const DEMO_SCENE_JSON: &str = include_str!("../../../docs/demo-scene.json");

/// [`DEMO_SCENE_JSON`] for `volume` when it is the built-in phantom (its four modalities by
/// name), else None.
pub fn demo_scene(volume: &VolumeMeta) -> Option<Value> {
    let names: Vec<&str> = volume.modalities.iter().map(|m| m.name.as_str()).collect();
    if volume.source != SourceKind::Demo || names != ["CT", "MRI", "vessels", "labels"] {
        return None;
    }
    let scene = Scene::from_json_str(DEMO_SCENE_JSON).ok()?;
    Some(scene.to_value())
}

impl SceneModel for RenderSceneModel {
    fn default_scene(&self, volume: &VolumeMeta) -> Value {
        if let Some(scene) = demo_scene(volume) {
            return scene;
        }
        let names: Vec<String> = volume.modalities.iter().map(|m| m.name.clone()).collect();
        let labels: Vec<bool> = volume.modalities.iter().map(|m| m.labels).collect();
        let mut s = Scene::default();
        if let Ok(tfs) = s.resolve_transfer_functions(&names, &labels) {
            // Name every modality; the renderer's invisible defaults (label volumes) become
            // explicit zero-opacity functions, so an editor can turn them on.
            let tfs = names.iter().cloned().zip(tfs).enumerate().map(|(i, (n, tf))| {
                let tf = tf.unwrap_or_else(|| {
                    let mut t = TransferFunction::default_for(i);
                    t.points.iter_mut().for_each(|p| p[4] = 0.0);
                    t
                });
                (n, tf)
            });
            s.transfer_functions = Some(tfs.collect());
        }
        s.to_value()
    }

    fn merge(&self, base: &Value, patch: &Value) -> Value {
        scene::merge(base.clone(), patch.clone())
    }

    fn validate(&self, value: &Value, volume: &VolumeMeta) -> Result<Value, SceneError> {
        let to_scene_error = |e: RenderError| match e {
            RenderError::Scene { field, message } if field.is_empty() => SceneError::new("scene", message),
            RenderError::Scene { field, message } => SceneError::new(field, message),
            other => SceneError::new("scene", other.to_string()),
        };
        let s = Scene::from_value(value).map_err(to_scene_error)?;
        let names: Vec<String> = volume.modalities.iter().map(|m| m.name.clone()).collect();
        s.check_modalities(&names).map_err(to_scene_error)?;
        Ok(s.to_value())
    }
}
