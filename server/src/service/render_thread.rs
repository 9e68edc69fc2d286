//! The render thread: the one owner of the renderer (and so of the GPU device), and its
//! scheduler.
//!
//! Every client of the thread has a **slot**: each WebSocket session has one for its life,
//! each REST render gets a fresh one. A slot holds at most one pending job; submitting to a
//! slot that already holds one replaces it (newest scene wins, the stale one is answered
//! [`BackendError::Cancelled`] and counted). The thread serves slots round-robin: after slot
//! `s` it takes the next pending slot above `s`, wrapping around, so a session that submits
//! constantly cannot starve the others, and it takes [`Priority::Interactive`] jobs (frames
//! while a user drags) before any other. Results go back through the job's `reply` callback,
//! exactly once per job, which must not block (the service's callbacks send on a channel);
//! encoding happens on the receiving side.
//!
//! **Preemption.** A frame is rendered in slices with a [`CancelToken`] checked between them
//! (`render/chunks.rs`), so a render in flight is stopped within about one slice when:
//! its slot gets a newer job while it is a refinement (the user moved again), its slot is
//! cancelled (the WebSocket closed, the REST request timed out or was dropped), its deadline
//! passes, its volume is deleted, or the server stops. A refinement of one session in flight
//! when another session's interactive job arrives is stopped too and put back in its slot
//! (unless a newer job took the slot), so a huge still never holds up others' interaction.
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
use crate::render::CancelToken;

/// The outcome of one job.
#[derive(Debug)]
pub struct RenderDone {
    pub result: Result<RenderOutput, BackendError>,
    /// Time spent rendering (upload included when the volume was not resident).
    pub render_time: Duration,
    /// The part of `render_time` spent uploading the volume (zero when it was resident).
    pub upload_time: Duration,
    /// Time from submission to the start of rendering.
    pub queue_time: Duration,
}

impl RenderDone {
    fn cancelled(why: &str, queued: Instant) -> RenderDone {
        RenderDone {
            result: Err(BackendError::Cancelled(why.into())),
            render_time: Duration::ZERO,
            upload_time: Duration::ZERO,
            queue_time: queued.elapsed(),
        }
    }
}

pub type Reply = Box<dyn FnOnce(RenderDone) + Send>;

/// How urgent a job is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Priority {
    /// A frame while the user interacts: served before anything else, never preempted.
    Interactive,
    /// A refinement step or still of a session: stopped when its session moves again, and
    /// put back when another session's interactive frame needs the thread.
    Refine,
    /// A one-off render (REST): not preempted, only cut at its deadline.
    Request,
}

/// One frame to render.
pub struct RenderJob {
    pub volume: Arc<VolumeData>,
    pub scene: Arc<Value>,
    pub algorithm: String,
    pub width: u32,
    pub height: u32,
    pub submitted: Instant,
    pub priority: Priority,
    /// After this the frame is no longer wanted and its render is cut.
    pub deadline: Option<Instant>,
    pub reply: Reply,
}

enum Control {
    Evict(VolumeKey),
}

/// The job being rendered.
struct InFlight {
    slot: u64,
    key: VolumeKey,
    priority: Priority,
    cancel: CancelToken,
    /// Stopped for another session's interactive frame: to be put back, not answered...
    preempted: bool,
    /// ...unless it was also stopped for good (outdated, client gone, deleted, shutdown).
    abandoned: bool,
}

#[derive(Default)]
struct State {
    pending: BTreeMap<u64, RenderJob>,
    last_served: u64,
    control: VecDeque<Control>,
    shutdown: bool,
    in_flight: Option<InFlight>,
}

impl State {
    /// Stops the job in flight when `stop` says so; `preempt` marks it to be put back.
    fn stop_in_flight(&mut self, stop: impl Fn(&InFlight) -> bool, preempt: bool) {
        if let Some(f) = self.in_flight.as_mut()
            && stop(f)
        {
            if preempt {
                f.preempted = true;
            } else {
                f.abandoned = true;
            }
            f.cancel.cancel();
        }
    }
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

/// Answers jobs that will not be rendered (outside the lock).
fn answer_cancelled(jobs: Vec<RenderJob>, why: &str, metrics: &Metrics) {
    for j in jobs {
        metrics::inc(&metrics.renders_cancelled_total);
        (j.reply)(RenderDone::cancelled(why, j.submitted));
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

    /// Puts `job` into `slot`, replacing a pending one (answered cancelled). A refinement of
    /// this slot in flight is stopped (it is outdated); another session's refinement in
    /// flight is preempted when `job` is interactive. Returns true when a pending job was
    /// replaced. After shutdown the job is answered cancelled at once.
    pub fn submit(&self, slot: u64, job: RenderJob) -> bool {
        let m = &self.shared.metrics;
        let mut st = self.shared.lock();
        if st.shutdown {
            drop(st);
            answer_cancelled(vec![job], "the server is shutting down", m);
            return false;
        }
        let interactive = job.priority == Priority::Interactive;
        let replaced = st.pending.insert(slot, job);
        st.stop_in_flight(|f| f.slot == slot && f.priority == Priority::Refine, false);
        if interactive {
            st.stop_in_flight(|f| f.slot != slot && f.priority == Priority::Refine, true);
        }
        metrics::set(&m.render_queue_depth, st.pending.len() as u64);
        drop(st);
        self.shared.cv.notify_one();
        match replaced {
            Some(old) => {
                metrics::inc(&m.frames_superseded_total);
                (old.reply)(RenderDone::cancelled("superseded by a newer frame", old.submitted));
                true
            }
            None => false,
        }
    }

    /// Drops a slot's pending job and stops its render in flight (a session closed, a
    /// request was given up); both are answered cancelled.
    pub fn cancel(&self, slot: u64) {
        let mut st = self.shared.lock();
        let dropped: Vec<RenderJob> = st.pending.remove(&slot).into_iter().collect();
        st.stop_in_flight(|f| f.slot == slot, false);
        metrics::set(&self.shared.metrics.render_queue_depth, st.pending.len() as u64);
        drop(st);
        answer_cancelled(dropped, "cancelled", &self.shared.metrics);
    }

    /// Frees a volume's GPU copy (it was deleted); its renders in flight and waiting stop.
    pub fn evict(&self, key: VolumeKey) {
        let mut st = self.shared.lock();
        st.control.push_back(Control::Evict(key));
        st.stop_in_flight(|f| f.key == key, false);
        let slots: Vec<u64> =
            st.pending.iter().filter(|(_, j)| j.volume.key == key).map(|(s, _)| *s).collect();
        let dropped: Vec<RenderJob> = slots.iter().filter_map(|s| st.pending.remove(s)).collect();
        metrics::set(&self.shared.metrics.render_queue_depth, st.pending.len() as u64);
        drop(st);
        self.shared.cv.notify_one();
        answer_cancelled(dropped, "the volume was deleted", &self.shared.metrics);
    }

    pub fn queue_depth(&self) -> usize {
        self.shared.lock().pending.len()
    }

    /// Whether a frame is being rendered now.
    pub fn busy(&self) -> bool {
        self.shared.lock().in_flight.is_some()
    }

    /// A one-off render (REST): its own slot, refused with 503 when `max_queue` jobs wait.
    /// The render is cut at `deadline`, and when the returned future is dropped (the request
    /// timed out or its client left).
    pub async fn render_once(
        &self,
        volume: Arc<VolumeData>,
        scene: Arc<Value>,
        algorithm: String,
        (width, height): (u32, u32),
        max_queue: usize,
        deadline: Option<Instant>,
    ) -> Result<RenderDone, ApiError> {
        let (tx, rx) = tokio::sync::oneshot::channel();
        let job = RenderJob {
            volume,
            scene,
            algorithm,
            width,
            height,
            submitted: Instant::now(),
            priority: Priority::Request,
            deadline,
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
        // A request that is given up (timeout, client gone) takes its job out of the queue and
        // stops its render.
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

    /// Stops the thread: the render in flight is cut at its next slice, pending jobs are
    /// answered cancelled. Idempotent.
    pub fn shutdown(&self) {
        self.begin_shutdown();
        let handle = self.thread.lock().unwrap_or_else(|p| p.into_inner()).take();
        if let Some(h) = handle {
            let _ = h.join();
        }
    }

    /// Stops rendering without waiting: the render in flight is cut at its next slice, pending
    /// jobs are answered cancelled, new ones refused; the thread then ends. Idempotent.
    pub fn begin_shutdown(&self) {
        let dropped: Vec<RenderJob> = {
            let mut st = self.shared.lock();
            st.shutdown = true;
            st.stop_in_flight(|_| true, false);
            std::mem::take(&mut st.pending).into_values().collect()
        };
        answer_cancelled(dropped, "the server is shutting down", &self.shared.metrics);
        self.shared.cv.notify_all();
    }

    /// Whether the render thread is still running (false after a shutdown, or if it died).
    pub fn is_alive(&self) -> bool {
        self.thread.lock().unwrap_or_else(|p| p.into_inner()).as_ref().is_some_and(|h| !h.is_finished())
    }
}

fn panic_text(p: &Box<dyn std::any::Any + Send>) -> String {
    p.downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown panic".into())
}

/// The next slot to serve: interactive jobs first; within a class, the first pending slot
/// after `last`, wrapping around.
fn pick(st: &State) -> Option<u64> {
    let next = |want: &dyn Fn(&RenderJob) -> bool| {
        st.pending
            .range(st.last_served + 1..)
            .find(|(_, j)| want(j))
            .or_else(|| st.pending.iter().find(|(_, j)| want(j)))
            .map(|(s, _)| *s)
    };
    next(&|j| j.priority == Priority::Interactive).or_else(|| next(&|_| true))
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
        let (slot, job, cancel) = {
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
                    let token = CancelToken::new();
                    let cancel = match job.deadline {
                        Some(d) => token.with_deadline(d),
                        None => token.clone(),
                    };
                    st.in_flight = Some(InFlight {
                        slot,
                        key: job.volume.key,
                        priority: job.priority,
                        cancel: token,
                        preempted: false,
                        abandoned: false,
                    });
                    break (slot, job, cancel);
                }
                st = sh.cv.wait(st).unwrap_or_else(|p| p.into_inner());
            }
        };
        let queue_time = job.submitted.elapsed();
        let t0 = Instant::now();
        let span = tracing::debug_span!("render", volume = %job.volume.meta.id, algorithm = %job.algorithm, w = job.width, h = job.height);
        let _e = span.enter();
        let mut upload_time = Duration::ZERO;
        let result = std::panic::catch_unwind(AssertUnwindSafe(|| {
            cancel.check("waiting for the renderer").map_err(|e| BackendError::Cancelled(e.to_string()))?;
            let t = Instant::now();
            gpu.ensure_resident(&job.volume, m)?;
            upload_time = t.elapsed();
            gpu.backend.render(job.volume.key, &job.scene, &job.algorithm, job.width, job.height, &cancel)
        }))
        .unwrap_or_else(|p| Err(BackendError::Panicked(panic_text(&p))));
        let render_time = t0.elapsed();
        let flight = sh.lock().in_flight.take();
        let preempted = flight.is_some_and(|f| f.preempted && !f.abandoned);
        match &result {
            Err(BackendError::Cancelled(why)) => {
                tracing::debug!(slot, preempted, "render stopped: {why}");
                if preempted {
                    // Put it back unless a newer job took its slot meanwhile.
                    metrics::inc(&m.renders_preempted_total);
                    let mut st = sh.lock();
                    if !st.shutdown && !st.pending.contains_key(&slot) {
                        st.pending.insert(slot, job);
                        metrics::set(&m.render_queue_depth, st.pending.len() as u64);
                        continue;
                    }
                } else {
                    metrics::inc(&m.renders_cancelled_total);
                }
            }
            Err(e) => {
                m.render_seconds.observe(render_time);
                metrics::inc(&m.render_errors_total);
                tracing::warn!("render failed: {e}");
                if matches!(e, BackendError::DeviceLost(_)) {
                    // The backend recreated its device: nothing is resident any more.
                    gpu.resident.clear();
                }
            }
            Ok(_) => m.render_seconds.observe(render_time),
        }
        gpu.publish(m);
        (job.reply)(RenderDone { result, render_time, upload_time, queue_time });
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
            priority: Priority::Interactive,
            deadline: None,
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
        // Every job is answered once: the two replaced ones as cancelled, the rest rendered.
        let mut got = Vec::new();
        let mut cancelled = Vec::new();
        while got.len() < 4 {
            let (tag, ok) = rx.recv_timeout(Duration::from_secs(10)).unwrap();
            if ok { got.push(tag) } else { cancelled.push(tag) }
        }
        assert_eq!(
            got,
            vec![0, 12, 20, 30],
            "after the blocker: slots in order a, b, c; a's newest job only"
        );
        cancelled.sort();
        assert_eq!(cancelled, vec![10, 11], "the replaced jobs were answered cancelled");
        assert_eq!(m.frames_superseded_total.load(Ordering::Relaxed), 2);
        assert!(rx.recv_timeout(Duration::from_millis(100)).is_err(), "stale jobs were not rendered");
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
                backend: "test".into(),
                adapter: "none".into(),
                reason: "tests".into(),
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
            _: &CancelToken,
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
