//! What the render thread needs from a renderer, as a small trait, and a deterministic CPU
//! backend for fast tests of scheduling, protocol, auth and limits.
//!
//! The render thread (`render_thread.rs`) owns one [`RenderBackend`]; everything else in the
//! service talks to it only through the thread. Scenes travel as JSON values: the
//! [`SceneModel`] of the backend (shared, `Sync`) says what the default scene of a volume is,
//! how a partial scene merges into the current one, and whether a scene is valid, so that
//! sessions can reject bad input before it reaches the render thread.

use std::sync::Arc;
use std::time::Duration;

use image::RgbaImage;
use serde_json::Value;

use super::hash::fnv1a;
use super::scene_model::RenderSceneModel;
use super::volumes::{VolumeData, VolumeKey, VolumeMeta};
use crate::render::CancelToken;

/// What a backend can do; reported by `/api/health` and in the WebSocket `ready` message.
#[derive(Clone, Debug, serde::Serialize)]
pub struct BackendInfo {
    /// Renderer and adapter, e.g. `wgpu: llvmpipe (LLVM 15.0.6, 256 bits) (Vulkan)`.
    pub name: String,
    /// `gpu` (wgpu), `cpu` (the native CPU backend) or `cpu-test`.
    pub backend: String,
    /// The adapter the frames are drawn on (a GPU adapter, or the CPU).
    pub adapter: String,
    /// Why this backend (`auto`'s choice, or asked for).
    pub reason: String,
    /// Algorithm names accepted by [`RenderBackend::render`].
    pub algorithms: Vec<String>,
    /// The best one available: used when a client names none.
    pub default_algorithm: String,
}

/// One rendered frame: RGBA8, sRGB, plus the renderer's counters (samples, rays, splats).
#[derive(Debug)]
pub struct RenderOutput {
    pub image: RgbaImage,
    pub stats: Value,
}

impl RenderOutput {
    /// A renderer's frame as the render thread sends it: the image, and the stats with the
    /// `backend` that drew it.
    pub fn from_frame(frame: crate::render::Frame, backend: &str) -> Result<RenderOutput, BackendError> {
        let mut stats = serde_json::to_value(&frame.stats).unwrap_or(Value::Null);
        stats["backend"] = Value::from(backend);
        let image = RgbaImage::from_raw(frame.width, frame.height, frame.rgba8)
            .ok_or_else(|| BackendError::Gpu("the renderer returned a buffer of the wrong size".into()))?;
        Ok(RenderOutput { image, stats })
    }
}

#[derive(Debug, thiserror::Error)]
pub enum BackendError {
    #[error("invalid scene: {0}")]
    InvalidScene(String),
    #[error("unknown algorithm `{0}`")]
    UnknownAlgorithm(String),
    #[error("volume {0:?} is not resident on the GPU")]
    NotResident(VolumeKey),
    #[error("GPU: {0}")]
    Gpu(String),
    #[error("the renderer panicked: {0}")]
    Panicked(String),
    /// The GPU device was lost; the backend has recreated it and holds no volumes now.
    #[error("GPU device lost: {0}")]
    DeviceLost(String),
    /// The frame was stopped by its cancellation token (outdated, past its deadline, its
    /// session closed, its volume deleted, the server stopping).
    #[error("render stopped: {0}")]
    Cancelled(String),
}

/// Invalid scene input, with the JSON path of the offending field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field}: {message}")]
pub struct SceneError {
    pub field: String,
    pub message: String,
}

impl SceneError {
    pub fn new(field: impl Into<String>, message: impl Into<String>) -> Self {
        SceneError { field: field.into(), message: message.into() }
    }
}

/// The scene vocabulary of a backend. Shared by all sessions (`Sync`), used off the render
/// thread.
pub trait SceneModel: Send + Sync {
    /// The scene a session starts with for `volume`: a camera that frames it, one light,
    /// a transfer function per modality.
    fn default_scene(&self, volume: &VolumeMeta) -> Value;

    /// Merges a partial scene into `base` (default: RFC 7396 JSON merge patch: objects merge
    /// key by key, anything else replaces, `null` removes).
    fn merge(&self, base: &Value, patch: &Value) -> Value {
        crate::render::scene::merge(base.clone(), patch.clone())
    }

    /// Checks a full scene: types, finite numbers, ranges. Returns it normalized (the form
    /// the renderer and `/api/render` see).
    fn validate(&self, scene: &Value, volume: &VolumeMeta) -> Result<Value, SceneError>;
}

/// A renderer the render thread can drive. Implementations own their GPU state; the thread
/// calls them one at a time.
pub trait RenderBackend: Send {
    fn info(&self) -> BackendInfo;

    fn scene_model(&self) -> Arc<dyn SceneModel>;

    /// GPU bytes that uploading `volume` would take (for eviction before the upload).
    fn estimate_upload_bytes(&self, volume: &VolumeData) -> u64;

    /// Makes `volume` resident under `volume.key`; returns the GPU bytes it takes.
    fn upload(&mut self, volume: &VolumeData) -> Result<u64, BackendError>;

    /// Frees a resident volume.
    fn evict(&mut self, key: VolumeKey);

    /// Renders a resident volume. `scene` has passed [`SceneModel::validate`]. The backend
    /// checks `cancel` between slices of its work (at least every few tens of milliseconds)
    /// and answers [`BackendError::Cancelled`] once it is cancelled.
    fn render(
        &mut self,
        key: VolumeKey,
        scene: &Value,
        algorithm: &str,
        width: u32,
        height: u32,
        cancel: &CancelToken,
    ) -> Result<RenderOutput, BackendError>;

    /// All GPU memory the backend holds (volumes, per-frame buffers), for `/metrics`.
    fn gpu_bytes(&self) -> u64;

    /// What the device itself reports alive (buffers, textures, their bytes), for `/metrics`;
    /// `None` where the backend has no device.
    fn live_gpu_objects(&self) -> Option<crate::render::LiveGpuObjects> {
        None
    }
}

/// Builds the backend on the render thread (GPU contexts like to be created where they live).
pub type BackendFactory = Box<dyn FnOnce() -> Result<Box<dyn RenderBackend>, BackendError> + Send>;

/// The renderer `mmvi serve` uses by default: `auto` ([`factory_for`]).
pub fn default_factory() -> BackendFactory {
    factory_for(crate::render::backend::BackendChoice::Auto)
}

/// The renderer for `choice` (config key `backend`, `MMVI_BACKEND`, `--backend`): `auto` is
/// the GPU renderer on a hardware adapter, else the native CPU backend; `gpu` the GPU
/// renderer on the adapter `MMVI_ADAPTER` names (or the best one, lavapipe included); `cpu`
/// the CPU backend. The choice and its reason are logged and reported in [`BackendInfo`].
pub fn factory_for(choice: crate::render::backend::BackendChoice) -> BackendFactory {
    use crate::render::backend::{BackendKind, resolve};
    let options = crate::render::GpuOptions::from_env();
    let (kind, reason) = resolve(choice, options.adapter.as_deref());
    tracing::info!(backend = kind.name(), requested = choice.name(), %reason, "renderer backend");
    match kind {
        BackendKind::Gpu => super::gpu_backend::GpuBackend::factory_with_reason(options, reason),
        BackendKind::Cpu => super::cpu_backend::CpuBackend::factory(reason),
    }
}

/// RFC 7396 JSON merge patch applied in place: [`crate::render::scene::merge`], the one
/// implementation.
pub fn merge_patch(target: &mut Value, patch: &Value) {
    *target = crate::render::scene::merge(std::mem::take(target), patch.clone());
}

// --- the CPU test backend -------------------------------------------------------------------

/// A deterministic CPU backend: the picture is a pattern whose colours are a hash of the
/// volume's content, the scene (canonical JSON) and the algorithm, so equal inputs give equal
/// pixels and any change gives different ones. It takes `delay` per frame plus `per_pixel`
/// for each pixel to stand in for render time, sleeping in slices of at most 5 ms and
/// checking the cancellation token between them, as the real renderer does. It exists so that
/// scheduling, protocol, auth, limits, budgets and cancellation can be tested without a GPU;
/// `mmvi serve` uses the real renderer.
pub struct TestBackend {
    delay: Duration,
    per_pixel: Duration,
    resident: std::collections::HashMap<VolumeKey, (u64, u64)>, // key -> (content hash, bytes)
}

impl TestBackend {
    pub fn new(delay: Duration) -> TestBackend {
        TestBackend { delay, per_pixel: Duration::ZERO, resident: Default::default() }
    }

    /// A backend whose frames cost `delay + pixels × per_pixel`: a slow renderer for budget
    /// tests.
    pub fn with_pixel_cost(delay: Duration, per_pixel: Duration) -> TestBackend {
        TestBackend { delay, per_pixel, resident: Default::default() }
    }

    pub fn factory(delay: Duration) -> BackendFactory {
        Box::new(move || Ok(Box::new(TestBackend::new(delay)) as Box<dyn RenderBackend>))
    }

    pub fn factory_with_pixel_cost(delay: Duration, per_pixel: Duration) -> BackendFactory {
        Box::new(move || {
            Ok(Box::new(TestBackend::with_pixel_cost(delay, per_pixel)) as Box<dyn RenderBackend>)
        })
    }
}

impl RenderBackend for TestBackend {
    fn info(&self) -> BackendInfo {
        BackendInfo {
            name: "cpu-test (deterministic pattern, no GPU)".into(),
            backend: "cpu-test".into(),
            adapter: "none".into(),
            reason: "tests".into(),
            algorithms: vec!["deferred".into(), "standard".into(), "reference".into()],
            default_algorithm: "deferred".into(),
        }
    }

    /// The real scene vocabulary: the test backend accepts exactly what production accepts.
    fn scene_model(&self) -> Arc<dyn SceneModel> {
        Arc::new(RenderSceneModel)
    }

    fn estimate_upload_bytes(&self, volume: &VolumeData) -> u64 {
        volume.meta.voxels * volume.meta.modalities.len().max(1) as u64 * 2
    }

    fn upload(&mut self, volume: &VolumeData) -> Result<u64, BackendError> {
        let bytes = self.estimate_upload_bytes(volume);
        self.resident.insert(volume.key, (volume.content_hash, bytes));
        Ok(bytes)
    }

    fn evict(&mut self, key: VolumeKey) {
        self.resident.remove(&key);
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
        let (content, _) = *self.resident.get(&key).ok_or(BackendError::NotResident(key))?;
        if !self.info().algorithms.iter().any(|a| a == algorithm) {
            return Err(BackendError::UnknownAlgorithm(algorithm.into()));
        }
        let pixels = width as u64 * height as u64;
        let cost = self.delay + self.per_pixel.saturating_mul(pixels.min(u32::MAX as u64) as u32);
        let until = std::time::Instant::now() + cost;
        loop {
            cancel.check("cpu-test frame").map_err(|e| BackendError::Cancelled(e.to_string()))?;
            let left = until.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() {
                break;
            }
            std::thread::sleep(left.min(Duration::from_millis(5)));
        }
        let text = serde_json::to_string(scene).map_err(|e| BackendError::InvalidScene(e.to_string()))?;
        let h =
            fnv1a(text.as_bytes()) ^ content.rotate_left(17) ^ fnv1a(algorithm.as_bytes()).rotate_left(33);
        let b = h.to_le_bytes();
        let image = RgbaImage::from_fn(width, height, |x, y| {
            // Smooth gradients offset by the hash, a coarse checker, and a little per-pixel
            // noise so that PNG frames are large, as real renders are (tests of slow clients
            // need frames that fill socket buffers).
            let u = (x as u64 * 255 / width.max(1) as u64) as u8;
            let v = (y as u64 * 255 / height.max(1) as u64) as u8;
            let check = if ((x / 32) + (y / 32)) % 2 == 0 { b[6] / 4 } else { 0 };
            let n = fnv1a(&[(x & 0xff) as u8, (x >> 8) as u8, (y & 0xff) as u8, (y >> 8) as u8, b[3]]);
            let noise = (n & 0x0f) as u8;
            image::Rgba([
                u.wrapping_add(b[0]) ^ noise,
                v.wrapping_add(b[1]),
                b[2].wrapping_add(check) ^ (noise >> 1),
                255,
            ])
        });
        let stats = serde_json::json!({ "backend": "cpu-test", "pixels": width as u64 * height as u64 });
        Ok(RenderOutput { image, stats })
    }

    fn gpu_bytes(&self) -> u64 {
        self.resident.values().map(|(_, b)| b).sum()
    }
}

#[cfg(test)]
mod tests {
    use serde_json::json;

    use super::*;

    #[test]
    fn merge_patch_follows_rfc7396() {
        let mut t = json!({"a": {"b": 1, "c": 2}, "l": [1, 2], "x": 1});
        merge_patch(&mut t, &json!({"a": {"b": 5, "c": null}, "l": [3], "n": {"m": 1}}));
        assert_eq!(t, json!({"a": {"b": 5}, "l": [3], "x": 1, "n": {"m": 1}}));
    }

    /// The test backend validates with the real `Scene`: what production refuses, it refuses.
    #[test]
    fn test_backend_speaks_the_real_scene() {
        use crate::service::volumes::{SourceKind, VolumeData};
        use crate::volume::{Channel, ReferenceGrid, ResampledVolume, VoxelType};
        let ch = Channel {
            name: "a".into(),
            data: vec![0.5; 64],
            window: [0.0, 1.0],
            value_range: [0.0, 1.0],
            unit: None,
            labels: false,
            source_type: VoxelType::U8,
        };
        let grid = ReferenceGrid { dims: [4, 4, 4], spacing: [1.0; 3], origin: [0.0; 3] };
        let rv = ResampledVolume { name: "t".into(), grid, channels: vec![ch] };
        let v = VolumeData::from_resampled(VolumeKey(1), "t", SourceKind::Memory, rv);
        let model = TestBackend::new(Duration::ZERO).scene_model();
        let base = model.default_scene(&v.meta);
        assert_eq!(base["camera"]["target"], json!([0.0, 0.0, 0.0]));
        let panned = model.merge(&base, &json!({"camera": {"target": [0.5, 0.0, -0.5]}}));
        let ok = model.validate(&panned, &v.meta).expect("a pan is valid");
        assert_eq!(ok["camera"]["target"], json!([0.5, 0.0, -0.5]));
        // The old test-only dialect is refused, naming the field.
        let old = json!({"camera": {"eye": [0, -2, 0], "target": [0, 0, 0], "up": [0, 0, 1], "fov_deg": 40}});
        let e = model.validate(&old, &v.meta).unwrap_err();
        assert!(e.to_string().contains("eye") || e.field.contains("camera"), "{e}");
        let far = model.merge(&base, &json!({"camera": {"target": [20, 0, 0]}}));
        assert_eq!(model.validate(&far, &v.meta).unwrap_err().field, "camera.target");
    }
}
