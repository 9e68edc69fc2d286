//! The render thread: the one owner of the renderer (and so of the GPU device), and its
//! scheduler.
//!
//! Every client of the thread has a **slot**: each WebSocket session has one for its life,
//! each REST render gets a fresh one. A slot holds at most one pending job; submitting to a
//! slot that already holds one replaces it (newest scene wins, the stale one is dropped and
//! counted). The thread serves slots round-robin: after slot `s` it takes the next pending
//! slot above `s`, wrapping around, so a session that submits constantly cannot starve the
//! others. Results go back through the job's `reply` callback, which must not block (the
//! service's callbacks send on a channel); encoding happens on the receiving side.
//!
//! Volumes are made resident on first use and evicted least-recently-used when the GPU
//! budget would be exceeded. A newer load of a volume (same id, new key) evicts the older.

use std::collections::{BTreeMap, HashMap, VecDeque};
use std::panic::AssertUnwindSafe;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use serde_json::Value;

use super::backend::{BackendError, BackendFactory, BackendInfo, RenderBackend, RenderOutput, SceneModel};
use super::error::ApiError;
use super::metrics::{self, Metrics};
use super::volumes::{VolumeData, VolumeKey};

/// The outcome of one job.
#[derive(Debug)]
pub struct RenderDone {
    pub result: Result<RenderOutput, BackendError>,
    /// Time spent rendering (upload included when the volume was not resident).
    pub render_time: Duration,
    /// Time from submission to the start of rendering.
    pub queue_time: Duration,
}

pub type Reply = Box<dyn FnOnce(RenderDone) + Send>;

/// One frame to render.
pub struct RenderJob {
    pub volume: Arc<VolumeData>,
    pub scene: Arc<Value>,
    pub algorithm: String,
    pub width: u32,
    pub height: u32,
    pub submitted: Instant,
    pub reply: Reply,
}

enum Control {
    Evict(VolumeKey),
}

#[derive(Default)]
struct State {
    pending: BTreeMap<u64, RenderJob>,
    last_served: u64,
    control: VecDeque<Control>,
    shutdown: bool,
}

struct Shared {
    state: Mutex<State>,
    cv: Condvar,
    next_slot: AtomicU64,
    metrics: Arc<Metrics>,
}

impl Shared {
    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// The service's handle on the render thread. Cheap to clone.
#[derive(Clone)]
pub struct RenderHandle {
    shared: Arc<Shared>,
    info: Arc<BackendInfo>,
    scene_model: Arc<dyn SceneModel>,
    thread: Arc<Mutex<Option<std::thread::JoinHandle<()>>>>,
}

impl RenderHandle {
    /// Starts the thread; the backend is built on it. Fails when the backend cannot be built
    /// (no adapter, ...).
    pub fn start(
        factory: BackendFactory,
        metrics: Arc<Metrics>,
        gpu_budget_bytes: u64,
    ) -> Result<RenderHandle, BackendError> {
        let shared = Arc::new(Shared {
            state: Mutex::new(State::default()),
            cv: Condvar::new(),
            next_slot: AtomicU64::new(1),
            metrics,
        });
        let (tx, rx) = std::sync::mpsc::channel();
        let sh = shared.clone();
        let thread = std::thread::Builder::new()
            .name("mmvi-render".into())
            .spawn(move || {
                let backend = match std::panic::catch_unwind(AssertUnwindSafe(factory)) {
                    Ok(Ok(b)) => b,
                    Ok(Err(e)) => {
                        let _ = tx.send(Err(e));
                        return;
                    }
                    Err(p) => {
                        let _ = tx.send(Err(BackendError::Panicked(panic_text(&p))));
                        return;
                    }
                };
                let _ = tx.send(Ok((backend.info(), backend.scene_model())));
                run(backend, &sh, gpu_budget_bytes);
            })
            .map_err(|e| BackendError::Gpu(format!("cannot start the render thread: {e}")))?;
        let (info, scene_model) =
            rx.recv().map_err(|_| BackendError::Gpu("the render thread ended while starting".into()))??;
        tracing::info!(renderer = %info.name, algorithms = ?info.algorithms, "render thread started");
        Ok(RenderHandle {
            shared,
            info: Arc::new(info),
            scene_model,
            thread: Arc::new(Mutex::new(Some(thread))),
        })
    }

    pub fn info(&self) -> &BackendInfo {
        &self.info
    }

    pub fn scene_model(&self) -> &Arc<dyn SceneModel> {
        &self.scene_model
    }

    /// A new slot id (one per session, or per one-off render).
    pub fn slot(&self) -> u64 {
        self.shared.next_slot.fetch_add(1, Ordering::Relaxed)
    }

    /// Puts `job` into `slot`, replacing (and dropping) a pending one. Returns true when one
    /// was replaced. Refused (returns the job's reply unused) after shutdown.
    pub fn submit(&self, slot: u64, job: RenderJob) -> bool {
        let mut st = self.shared.lock();
        if st.shutdown {
            return false;
        }
        let replaced = st.pending.insert(slot, job).is_some();
        metrics::set(&self.shared.metrics.render_queue_depth, st.pending.len() as u64);
        drop(st);
        if replaced {
            metrics::inc(&self.shared.metrics.frames_superseded_total);
        }
        self.shared.cv.notify_one();
        replaced
    }

    /// Drops a slot's pending job (a session closed).
    pub fn cancel(&self, slot: u64) {
        let mut st = self.shared.lock();
        st.pending.remove(&slot);
        metrics::set(&self.shared.metrics.render_queue_depth, st.pending.len() as u64);
    }

    /// Frees a volume's GPU copy (it was deleted).
    pub fn evict(&self, key: VolumeKey) {
        self.shared.lock().control.push_back(Control::Evict(key));
        self.shared.cv.notify_one();
    }

    pub fn queue_depth(&self) -> usize {
        self.shared.lock().pending.len()
    }

    /// A one-off render (REST): its own slot, refused with 503 when `max_queue` jobs wait.
    pub async fn render_once(
        &self,
        volume: Arc<VolumeData>,
        scene: Arc<Value>,
        algorithm: String,
        width: u32,
        height: u32,
        max_queue: usize,
    ) -> Result<RenderDone, ApiError> {
        let (tx, rx) = tokio::sync::oneshot::channel();
        let job = RenderJob {
            volume,
            scene,
            algorithm,
            width,
            height,
            submitted: Instant::now(),
            reply: Box::new(move |d| {
                let _ = tx.send(d);
            }),
        };
        let slot = self.slot();
        {
            let mut st = self.shared.lock();
            if st.shutdown {
                return Err(ApiError::Unavailable("the server is shutting down".into()));
            }
            if st.pending.len() >= max_queue {
                return Err(ApiError::Overloaded(format!(
                    "{} frames are waiting for the renderer (limit {max_queue}); retry later",
                    st.pending.len()
                )));
            }
            st.pending.insert(slot, job);
            metrics::set(&self.shared.metrics.render_queue_depth, st.pending.len() as u64);
        }
        self.shared.cv.notify_one();
        // A request that is given up (timeout, client gone) takes its job out of the queue.
        struct Unqueue<'a>(&'a RenderHandle, u64);
        impl Drop for Unqueue<'_> {
            fn drop(&mut self) {
                self.0.cancel(self.1);
            }
        }
        let _unqueue = Unqueue(self, slot);
        rx.await
            .map_err(|_| ApiError::Unavailable("the renderer stopped before this frame was rendered".into()))
    }

    /// Stops the thread after the frame in progress; pending jobs are dropped. Idempotent.
    pub fn shutdown(&self) {
        {
            let mut st = self.shared.lock();
            st.shutdown = true;
            st.pending.clear();
        }
        self.shared.cv.notify_all();
        let handle = self.thread.lock().unwrap_or_else(|p| p.into_inner()).take();
        if let Some(h) = handle {
            let _ = h.join();
        }
    }
}

fn panic_text(p: &Box<dyn std::any::Any + Send>) -> String {
    p.downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown panic".into())
}

/// The next slot to serve: the first pending slot after `last`, wrapping around.
fn pick(st: &State) -> Option<u64> {
    st.pending.range(st.last_served + 1..).next().or_else(|| st.pending.iter().next()).map(|(s, _)| *s)
}

struct Resident {
    id: String,
    bytes: u64,
    last_used: u64,
}

struct Gpu {
    backend: Box<dyn RenderBackend>,
    resident: HashMap<VolumeKey, Resident>,
    tick: u64,
    budget: u64,
}

impl Gpu {
    fn resident_bytes(&self) -> u64 {
        self.resident.values().map(|r| r.bytes).sum()
    }

    fn evict(&mut self, key: VolumeKey, metrics: &Metrics, why: &str) {
        if let Some(r) = self.resident.remove(&key) {
            tracing::info!(volume = r.id, key = key.0, bytes = r.bytes, "evicting from the GPU ({why})");
            self.backend.evict(key);
            metrics::inc(&metrics.gpu_evictions_total);
        }
    }

    /// Evicts least-recently-used volumes (never `keep`) until `need` more bytes fit.
    fn make_room(&mut self, need: u64, keep: VolumeKey, metrics: &Metrics) {
        while self.resident_bytes() + need > self.budget {
            let victim = self.resident.iter().filter(|(k, _)| **k != keep).min_by_key(|(_, r)| r.last_used);
            match victim.map(|(k, _)| *k) {
                Some(k) => self.evict(k, metrics, "over the GPU budget"),
                None => break,
            }
        }
    }

    fn ensure_resident(&mut self, v: &VolumeData, metrics: &Metrics) -> Result<(), BackendError> {
        self.tick += 1;
        if let Some(r) = self.resident.get_mut(&v.key) {
            r.last_used = self.tick;
            return Ok(());
        }
        // An older load of the same volume is stale now.
        let stale: Vec<VolumeKey> =
            self.resident.iter().filter(|(_, r)| r.id == v.meta.id).map(|(k, _)| *k).collect();
        for k in stale {
            self.evict(k, metrics, "replaced by a newer load");
        }
        let need = self.backend.estimate_upload_bytes(v);
        self.make_room(need, v.key, metrics);
        if self.resident_bytes() + need > self.budget {
            tracing::warn!(
                volume = v.meta.id,
                need,
                budget = self.budget,
                "volume alone exceeds the GPU budget"
            );
        }
        let bytes = self.backend.upload(v)?;
        tracing::info!(volume = v.meta.id, key = v.key.0, bytes, "uploaded to the GPU");
        self.resident.insert(v.key, Resident { id: v.meta.id.clone(), bytes, last_used: self.tick });
        self.make_room(0, v.key, metrics);
        Ok(())
    }

    fn publish(&self, metrics: &Metrics) {
        metrics::set(&metrics.gpu_bytes, self.backend.gpu_bytes());
        metrics::set(&metrics.gpu_volume_bytes, self.resident_bytes());
        metrics::set(&metrics.gpu_volumes, self.resident.len() as u64);
        if let Some(live) = self.backend.live_gpu_objects() {
            metrics::set(&metrics.gpu_live_buffers, live.buffers);
            metrics::set(&metrics.gpu_live_textures, live.textures);
            metrics::set(&metrics.gpu_device_bytes, live.buffer_bytes + live.texture_bytes);
        }
    }
}

fn run(backend: Box<dyn RenderBackend>, sh: &Shared, budget: u64) {
    let mut gpu = Gpu { backend, resident: HashMap::new(), tick: 0, budget };
    let m = &*sh.metrics;
    loop {
        let job = {
            let mut st = sh.lock();
            loop {
                if let Some(Control::Evict(key)) = st.control.pop_front() {
                    drop(st);
                    gpu.evict(key, m, "deleted");
                    gpu.publish(m);
                    st = sh.lock();
                    continue;
                }
                if st.shutdown {
                    return;
                }
                if let Some(slot) = pick(&st) {
                    st.last_served = slot;
                    let job = st.pending.remove(&slot).expect("picked a pending slot");
                    metrics::set(&m.render_queue_depth, st.pending.len() as u64);
                    break job;
                }
                st = sh.cv.wait(st).unwrap_or_else(|p| p.into_inner());
            }
        };
        let queue_time = job.submitted.elapsed();
        let t0 = Instant::now();
        let span = tracing::debug_span!("render", volume = %job.volume.meta.id, algorithm = %job.algorithm, w = job.width, h = job.height);
        let _e = span.enter();
        let result = std::panic::catch_unwind(AssertUnwindSafe(|| {
            gpu.ensure_resident(&job.volume, m)?;
            gpu.backend.render(job.volume.key, &job.scene, &job.algorithm, job.width, job.height)
        }))
        .unwrap_or_else(|p| Err(BackendError::Panicked(panic_text(&p))));
        let render_time = t0.elapsed();
        m.render_seconds.observe(render_time);
        if let Err(e) = &result {
            metrics::inc(&m.render_errors_total);
            tracing::warn!("render failed: {e}");
            if matches!(e, BackendError::DeviceLost(_)) {
                // The backend recreated its device: nothing is resident any more.
                gpu.resident.clear();
            }
        }
        gpu.publish(m);
        (job.reply)(RenderDone { result, render_time, queue_time });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::service::backend::TestBackend;
    use crate::service::volumes::{SourceKind, VolumeData};
    use crate::volume::{Channel, ReferenceGrid, ResampledVolume, VoxelType};

    pub(crate) fn tiny_volume(key: u64, id: &str, n: usize) -> Arc<VolumeData> {
        let grid = ReferenceGrid { dims: [n, n, n], spacing: [1.0; 3], origin: [0.0; 3] };
        let data = (0..n * n * n).map(|i| (i % 7) as f32 / 7.0).collect();
        let ch = Channel {
            name: "a".into(),
            data,
            window: [0.0, 1.0],
            value_range: [0.0, 1.0],
            unit: None,
            labels: false,
            source_type: VoxelType::U8,
        };
        let v = ResampledVolume { name: id.into(), grid, channels: vec![ch] };
        Arc::new(VolumeData::from_resampled(VolumeKey(key), id, SourceKind::Memory, v))
    }

    fn job(v: &Arc<VolumeData>, tx: std::sync::mpsc::Sender<(u64, bool)>, tag: u64) -> RenderJob {
        RenderJob {
            volume: v.clone(),
            scene: Arc::new(serde_json::json!({ "tag": tag })),
            algorithm: "deferred".into(),
            width: 8,
            height: 8,
            submitted: Instant::now(),
            reply: Box::new(move |d| {
                let _ = tx.send((tag, d.result.is_ok()));
            }),
        }
    }

    #[test]
    fn newest_job_wins_and_slots_are_served_round_robin() {
        let m = Arc::new(Metrics::default());
        let h = RenderHandle::start(TestBackend::factory(Duration::from_millis(30)), m.clone(), u64::MAX)
            .unwrap();
        let v = tiny_volume(1, "v", 4);
        let (tx, rx) = std::sync::mpsc::channel();
        // Occupy the thread, then queue: slot A gets 3 jobs (only the last survives), B and C one.
        let blocker = h.slot();
        h.submit(blocker, job(&v, tx.clone(), 0));
        std::thread::sleep(Duration::from_millis(10));
        let (a, b, c) = (h.slot(), h.slot(), h.slot());
        h.submit(c, job(&v, tx.clone(), 30));
        assert!(!h.submit(a, job(&v, tx.clone(), 10)));
        assert!(h.submit(a, job(&v, tx.clone(), 11)));
        assert!(h.submit(a, job(&v, tx.clone(), 12)));
        h.submit(b, job(&v, tx.clone(), 20));
        let got: Vec<u64> = (0..4).map(|_| rx.recv_timeout(Duration::from_secs(10)).unwrap().0).collect();
        assert_eq!(
            got,
            vec![0, 12, 20, 30],
            "after the blocker: slots in order a, b, c; a's newest job only"
        );
        assert_eq!(m.frames_superseded_total.load(Ordering::Relaxed), 2);
        assert!(rx.recv_timeout(Duration::from_millis(100)).is_err(), "stale jobs were dropped");
        h.shutdown();
    }

    #[test]
    fn lru_eviction_under_the_gpu_budget() {
        let m = Arc::new(Metrics::default());
        // Each 8³ one-channel volume takes 1024 bytes in the test backend; budget: two of them.
        let h = RenderHandle::start(TestBackend::factory(Duration::ZERO), m.clone(), 2048).unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        let vols: Vec<_> = (0..3).map(|i| tiny_volume(i + 1, &format!("v{i}"), 8)).collect();
        let slot = h.slot();
        for (tag, i) in [(0, 0), (1, 1), (2, 0), (3, 2)] {
            h.submit(slot, job(&vols[i], tx.clone(), tag));
            assert!(rx.recv_timeout(Duration::from_secs(10)).unwrap().1);
        }
        // v1 was least recently used when v2 arrived.
        assert_eq!(m.gpu_evictions_total.load(Ordering::Relaxed), 1);
        assert_eq!(m.gpu_volumes.load(Ordering::Relaxed), 2);
        assert_eq!(m.gpu_volume_bytes.load(Ordering::Relaxed), 2048);
        // A newer load of v0 (new key) replaces the old one instead of adding to it.
        let v0b = tiny_volume(10, "v0", 8);
        h.submit(slot, job(&v0b, tx.clone(), 4));
        rx.recv_timeout(Duration::from_secs(10)).unwrap();
        assert_eq!(m.gpu_volumes.load(Ordering::Relaxed), 2);
        h.evict(VolumeKey(10));
        h.submit(slot, job(&vols[2], tx.clone(), 5));
        rx.recv_timeout(Duration::from_secs(10)).unwrap();
        assert_eq!(m.gpu_volumes.load(Ordering::Relaxed), 1);
        h.shutdown();
    }

    struct Panicky;
    impl RenderBackend for Panicky {
        fn info(&self) -> BackendInfo {
            BackendInfo {
                name: "panicky".into(),
                algorithms: vec!["x".into()],
                default_algorithm: "x".into(),
            }
        }
        fn scene_model(&self) -> Arc<dyn SceneModel> {
            Arc::new(crate::service::scene_model::RenderSceneModel)
        }
        fn estimate_upload_bytes(&self, _: &VolumeData) -> u64 {
            0
        }
        fn upload(&mut self, _: &VolumeData) -> Result<u64, BackendError> {
            Ok(0)
        }
        fn evict(&mut self, _: VolumeKey) {}
        fn render(
            &mut self,
            _: VolumeKey,
            _: &Value,
            _: &str,
            _: u32,
            _: u32,
        ) -> Result<RenderOutput, BackendError> {
            panic!("boom")
        }
        fn gpu_bytes(&self) -> u64 {
            0
        }
    }

    #[test]
    fn a_panicking_renderer_fails_the_frame_not_the_thread() {
        let m = Arc::new(Metrics::default());
        let h =
            RenderHandle::start(Box::new(|| Ok(Box::new(Panicky) as Box<dyn RenderBackend>)), m, 0).unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        let v = tiny_volume(1, "v", 2);
        let slot = h.slot();
        for tag in 0..2 {
            h.submit(slot, job(&v, tx.clone(), tag));
            assert_eq!(rx.recv_timeout(Duration::from_secs(10)).unwrap(), (tag, false));
        }
        h.shutdown();
    }
}
