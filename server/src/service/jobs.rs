//! Upload jobs: uploaded files become a volume in the data directory, with progress, cancel
//! and a result, and nothing half-written left behind.
//!
//! Every job works in its own temporary folder inside the data directory
//! (`DATA/.tmp-job-ID/`: same file system, so the final step is an atomic rename, and hidden,
//! so the registry never lists it). The upload handler streams the files into
//! `.tmp-job-ID/input/`; the [`Pipeline`] turns them into an artifact in the folder (a `.mmvi`
//! file, or a volume folder); the artifact is then moved into the data directory in one step
//! that never replaces an existing volume (`link` for a file, `rename` for a folder), and the
//! directory is synced. The temporary folder is removed when the job ends, however it ends
//! (the [`WorkDir`] guard), and stale ones from a crash are removed at startup.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use serde::Serialize;

use super::auth::{Principal, Role};
use super::error::ApiError;
use super::metrics::{self, Metrics};
use super::volumes::Registry;

pub const WORK_DIR_PREFIX: &str = ".tmp-job-";

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum JobState {
    Queued,
    Running,
    Succeeded,
    Failed,
    Cancelled,
}

impl JobState {
    pub fn finished(self) -> bool {
        matches!(self, JobState::Succeeded | JobState::Failed | JobState::Cancelled)
    }
}

/// What `GET /api/jobs/{id}` returns.
#[derive(Clone, Debug, Serialize)]
pub struct JobStatus {
    pub id: String,
    /// The volume the job creates.
    pub volume: String,
    pub owner: String,
    pub state: JobState,
    /// What it is doing (`queued`, `reading`, `resampling`, `clustering`, `installing`, ...).
    pub stage: String,
    /// 0 to 1.
    pub progress: f64,
    pub error: Option<String>,
    pub created_unix_ms: u64,
    pub finished_unix_ms: Option<u64>,
}

pub struct Job {
    status: Mutex<JobStatus>,
    /// Shared with the readers and resampling of the pipeline ([`JobCtx::cancel_flag`]).
    cancel: Arc<AtomicBool>,
    cancel_notify: tokio::sync::Notify,
}

impl Job {
    pub fn status(&self) -> JobStatus {
        self.status.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }

    fn update(&self, f: impl FnOnce(&mut JobStatus)) {
        f(&mut self.status.lock().unwrap_or_else(|p| p.into_inner()))
    }

    pub fn cancel(&self) {
        self.cancel.store(true, Ordering::SeqCst);
        self.cancel_notify.notify_waiters();
    }

    pub fn is_cancelled(&self) -> bool {
        self.cancel.load(Ordering::SeqCst)
    }
}

/// What a pipeline sees of its job: progress reports and the cancel flag.
pub struct JobCtx {
    job: Arc<Job>,
}

impl JobCtx {
    /// Reports progress; returns `Err(Cancelled)` when the job was cancelled, which the
    /// pipeline should pass on with `?`.
    pub fn progress(&self, stage: &str, fraction: f64) -> Result<(), JobError> {
        self.job.update(|s| {
            s.stage = stage.to_string();
            s.progress = fraction.clamp(0.0, 1.0);
        });
        if self.job.is_cancelled() { Err(JobError::Cancelled) } else { Ok(()) }
    }

    pub fn is_cancelled(&self) -> bool {
        self.job.is_cancelled()
    }

    /// The job's cancel flag for the loops inside a stage (readers, resampling): set by a
    /// cancel and by the job's time limit.
    pub fn cancel_flag(&self) -> crate::volume::Cancel {
        crate::volume::Cancel::new(self.job.cancel.clone())
    }
}

/// The uploaded files of one job.
#[derive(Clone, Debug)]
pub struct UploadInput {
    /// The volume id to create.
    pub id: String,
    /// The folder that holds the uploaded files (and `manifest.toml`, if one was sent).
    pub dir: PathBuf,
    pub manifest: Option<PathBuf>,
    pub files: Vec<PathBuf>,
    /// Clusters of the transform (default: the transform's default).
    pub clusters: Option<usize>,
}

/// The pipeline's product: a file or folder inside the job's work folder, and the name it
/// takes in the data directory (`ID.mmvi`, or `ID` for a volume folder).
#[derive(Clone, Debug)]
pub struct Artifact {
    pub path: PathBuf,
    pub install_name: String,
}

#[derive(Debug, thiserror::Error)]
pub enum JobError {
    #[error("cancelled")]
    Cancelled,
    /// The upload is bad (corrupt, truncated, inconsistent).
    #[error("{0}")]
    Input(String),
    #[error("{0}")]
    Failed(String),
}

/// Turns uploaded files into a volume artifact. Runs on a blocking thread.
pub trait Pipeline: Send + Sync {
    fn run(&self, input: &UploadInput, work_dir: &Path, ctx: &JobCtx) -> Result<Artifact, JobError>;
}

/// This server instance's id: random per process, so that replicas sharing a data directory
/// (in containers all with pid 1) never pick the same temporary names.
pub fn instance_id() -> &'static str {
    static ID: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    ID.get_or_init(|| {
        use std::hash::{BuildHasher, Hasher};
        let mut h = std::collections::hash_map::RandomState::new().build_hasher();
        h.write_u32(std::process::id());
        h.write_u128(SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_nanos()).unwrap_or(0));
        format!("{:016x}", h.finish())
    })
}

/// The lock file inside a work folder: held (an advisory `flock`) by the job's process for as
/// long as the job lives, so another instance can tell a live job from an abandoned one.
pub const WORK_LOCK: &str = ".lock";

/// The temporary folder of one job; removed on drop.
pub struct WorkDir {
    path: PathBuf,
    /// The locked [`WORK_LOCK`] file (released when dropped).
    _lock: Option<std::fs::File>,
}

impl WorkDir {
    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn input_dir(&self) -> PathBuf {
        self.path.join("input")
    }
}

impl Drop for WorkDir {
    fn drop(&mut self) {
        if self.path.exists()
            && let Err(e) = std::fs::remove_dir_all(&self.path)
        {
            tracing::warn!("removing {}: {e}", self.path.display());
        }
    }
}

fn now_ms() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_millis() as u64).unwrap_or(0)
}

pub struct Jobs {
    data_dir: Option<PathBuf>,
    registry: Arc<Registry>,
    pipeline: Arc<dyn Pipeline>,
    metrics: Arc<Metrics>,
    jobs: Mutex<BTreeMap<String, Arc<Job>>>,
    next: AtomicU64,
    permits: Arc<tokio::sync::Semaphore>,
    tasks: Mutex<Vec<tokio::task::JoinHandle<()>>>,
    shutting_down: AtomicBool,
    /// Volume ids with an upload in progress (so two uploads cannot race for one id).
    reserved: Mutex<std::collections::BTreeSet<String>>,
    limits: JobLimits,
}

/// Bounds of the job queue.
#[derive(Clone, Copy, Debug)]
pub struct JobLimits {
    /// Jobs running at once.
    pub max_concurrent: usize,
    /// Jobs queued or running; more are refused (503).
    pub max_queued: usize,
    /// Time limit of one job, from its start (not its time in the queue).
    pub time_limit: Duration,
    /// Age after which an unlocked work folder or half-deleted volume left in the data
    /// directory is abandoned for certain (no job, upload or delete can last that long).
    pub stale_after: Duration,
}

/// Finished jobs kept for `GET /api/jobs/{id}`.
const KEEP_FINISHED: usize = 256;

impl Jobs {
    pub fn new(
        registry: Arc<Registry>,
        pipeline: Arc<dyn Pipeline>,
        metrics: Arc<Metrics>,
        limits: JobLimits,
    ) -> Jobs {
        let data_dir = registry.data_dir().map(Path::to_path_buf);
        if let Some(d) = &data_dir {
            clean_stale(d, limits.stale_after);
        }
        Jobs {
            data_dir,
            registry,
            pipeline,
            metrics,
            jobs: Mutex::new(BTreeMap::new()),
            next: AtomicU64::new(1),
            permits: Arc::new(tokio::sync::Semaphore::new(limits.max_concurrent.max(1))),
            tasks: Mutex::new(Vec::new()),
            shutting_down: AtomicBool::new(false),
            reserved: Mutex::new(Default::default()),
            limits,
        }
    }

    /// Makes the work folder of a new job. Errors: no data directory, shutting down.
    pub fn begin(&self) -> Result<(String, WorkDir), ApiError> {
        let dir = self.data_dir.as_deref().ok_or_else(|| {
            ApiError::Unavailable("uploads need a data directory (start the server with --data-dir)".into())
        })?;
        if self.shutting_down.load(Ordering::SeqCst) {
            return Err(ApiError::Unavailable("the server is shutting down".into()));
        }
        let open = self
            .jobs
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .values()
            .filter(|j| !j.status().state.finished())
            .count();
        if open >= self.limits.max_queued {
            return Err(ApiError::Overloaded(format!(
                "{open} upload jobs are queued or running (the limit is {}); retry later",
                self.limits.max_queued
            )));
        }
        let n = self.next.fetch_add(1, Ordering::Relaxed);
        let job_id = format!("job-{n}-{:x}", now_ms() & 0xff_ffff);
        let path = dir.join(format!("{WORK_DIR_PREFIX}{}-{job_id}", instance_id()));
        std::fs::create_dir_all(path.join("input"))
            .map_err(|e| ApiError::Internal(format!("creating {}: {e}", path.display())))?;
        let mut work = WorkDir { path, _lock: None }; // removes the folder on an error below
        let lock = std::fs::File::create(work.path.join(WORK_LOCK))
            .and_then(|f| try_lock(&f).map(|_| f))
            .map_err(|e| ApiError::Internal(format!("locking {}: {e}", work.path.display())))?;
        work._lock = Some(lock);
        Ok((job_id, work))
    }

    /// Reserves a volume id for a job: refused when the volume exists or another upload
    /// holds the id.
    pub fn reserve(&self, volume_id: &str) -> Result<Reservation<'_>, ApiError> {
        if self.registry.exists(volume_id) {
            return Err(ApiError::Conflict(format!("volume `{volume_id}` already exists")));
        }
        let mut r = self.reserved.lock().unwrap_or_else(|p| p.into_inner());
        if !r.insert(volume_id.to_string()) {
            return Err(ApiError::Conflict(format!("volume `{volume_id}` is being uploaded already")));
        }
        Ok(Reservation { jobs: self, id: volume_id.to_string() })
    }

    /// Starts the job on the uploaded input.
    pub fn start(
        self: &Arc<Self>,
        job_id: String,
        owner: &Principal,
        input: UploadInput,
        work: WorkDir,
        reservation: Reservation<'_>,
    ) -> JobStatus {
        reservation.keep();
        let status = JobStatus {
            id: job_id.clone(),
            volume: input.id.clone(),
            owner: owner.name.clone(),
            state: JobState::Queued,
            stage: "queued".into(),
            progress: 0.0,
            error: None,
            created_unix_ms: now_ms(),
            finished_unix_ms: None,
        };
        let job = Arc::new(Job {
            status: Mutex::new(status.clone()),
            cancel: Arc::new(AtomicBool::new(false)),
            cancel_notify: tokio::sync::Notify::new(),
        });
        {
            let mut jobs = self.jobs.lock().unwrap_or_else(|p| p.into_inner());
            jobs.insert(job_id.clone(), job.clone());
            // Forget the oldest finished jobs beyond the limit.
            let finished: Vec<String> =
                jobs.iter().filter(|(_, j)| j.status().state.finished()).map(|(k, _)| k.clone()).collect();
            for k in finished.iter().take(finished.len().saturating_sub(KEEP_FINISHED)) {
                jobs.remove(k);
            }
        }
        let this = self.clone();
        let task = tokio::spawn(async move { this.run(job, input, work).await });
        let mut tasks = self.tasks.lock().unwrap_or_else(|p| p.into_inner());
        tasks.retain(|t| !t.is_finished());
        tasks.push(task);
        status
    }

    async fn run(self: Arc<Self>, job: Arc<Job>, input: UploadInput, work: WorkDir) {
        let volume_id = input.id.clone();
        let outcome = async {
            let _permit = tokio::select! {
                p = self.permits.clone().acquire_owned() => p.map_err(|_| JobError::Cancelled)?,
                _ = job.cancel_notify.notified() => return Err(JobError::Cancelled),
            };
            if job.is_cancelled() {
                return Err(JobError::Cancelled);
            }
            job.update(|s| {
                s.state = JobState::Running;
                s.stage = "starting".into();
            });
            metrics::inc(&self.metrics.jobs_running);
            let pipeline = self.pipeline.clone();
            let ctx = JobCtx { job: job.clone() };
            let data_dir = self.data_dir.clone().expect("jobs exist only with a data directory");
            let work_path = work.path().to_path_buf();
            let blocking = tokio::task::spawn_blocking(move || {
                let artifact = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                    pipeline.run(&input, &work_path, &ctx)
                }))
                .unwrap_or_else(|p| {
                    let msg = p
                        .downcast_ref::<&str>()
                        .map(|s| s.to_string())
                        .or_else(|| p.downcast_ref::<String>().cloned())
                        .unwrap_or_else(|| "unknown panic".into());
                    Err(JobError::Failed(format!("the pipeline panicked: {msg}")))
                })?;
                ctx.progress("installing", 0.99)?;
                install(&artifact, &data_dir)
            });
            tokio::pin!(blocking);
            let limit = self.limits.time_limit;
            let joined = tokio::select! {
                r = &mut blocking => r,
                _ = tokio::time::sleep(limit) => {
                    // Past its time: cancel it and wait for the pipeline to notice (at its next
                    // progress report); a job that got as far as installing keeps its volume.
                    job.cancel();
                    match (&mut blocking).await {
                        Ok(Err(JobError::Cancelled)) => Ok(Err(JobError::Failed(format!(
                            "the job passed its time limit of {} s",
                            limit.as_secs()
                        )))),
                        other => other,
                    }
                }
            };
            let r = joined.unwrap_or_else(|e| Err(JobError::Failed(format!("job task failed: {e}"))));
            self.metrics.jobs_running.fetch_sub(1, Ordering::Relaxed);
            r
        }
        .await;
        drop(work); // remove the work folder before reporting the outcome
        self.reserved.lock().unwrap_or_else(|p| p.into_inner()).remove(&volume_id);
        let (state, error) = match outcome {
            Ok(()) => {
                self.registry.rescan();
                metrics::inc(&self.metrics.jobs_succeeded_total);
                tracing::info!(volume = volume_id, "upload job succeeded");
                (JobState::Succeeded, None)
            }
            Err(JobError::Cancelled) => {
                metrics::inc(&self.metrics.jobs_cancelled_total);
                tracing::info!(volume = volume_id, "upload job cancelled");
                (JobState::Cancelled, Some("cancelled".to_string()))
            }
            Err(e) => {
                metrics::inc(&self.metrics.jobs_failed_total);
                tracing::warn!(volume = volume_id, "upload job failed: {e}");
                (JobState::Failed, Some(e.to_string()))
            }
        };
        job.update(|s| {
            s.state = state;
            s.stage = match state {
                JobState::Succeeded => "done".into(),
                _ => s.stage.clone(),
            };
            if state == JobState::Succeeded {
                s.progress = 1.0;
            }
            s.error = error;
            s.finished_unix_ms = Some(now_ms());
        });
    }

    /// A job's status, for its owner or an admin.
    pub fn get(&self, id: &str, who: &Principal) -> Result<JobStatus, ApiError> {
        let job = self.jobs.lock().unwrap_or_else(|p| p.into_inner()).get(id).cloned();
        let st = job.ok_or_else(|| ApiError::not_found("job", id))?.status();
        if st.owner != who.name && who.role < Role::Admin {
            return Err(ApiError::not_found("job", id));
        }
        Ok(st)
    }

    /// Cancels a job (its owner or an admin). A finished job stays as it is.
    pub fn cancel(&self, id: &str, who: &Principal) -> Result<JobStatus, ApiError> {
        self.get(id, who)?;
        let job = self.jobs.lock().unwrap_or_else(|p| p.into_inner()).get(id).cloned();
        let job = job.ok_or_else(|| ApiError::not_found("job", id))?;
        if !job.status().state.finished() {
            job.cancel();
        }
        Ok(job.status())
    }

    /// Refuses new jobs, lets running ones finish for `grace`, cancels the rest and waits for
    /// them to clean up (at most `grace` again).
    pub async fn shutdown(&self, grace: Duration) {
        self.shutting_down.store(true, Ordering::SeqCst);
        let all: Vec<Arc<Job>> =
            self.jobs.lock().unwrap_or_else(|p| p.into_inner()).values().cloned().collect();
        for j in &all {
            if j.status().state == JobState::Queued {
                j.cancel();
            }
        }
        let tasks: Vec<_> = std::mem::take(&mut *self.tasks.lock().unwrap_or_else(|p| p.into_inner()));
        if tasks.is_empty() {
            return;
        }
        tracing::info!("waiting up to {} s for {} upload job(s)", grace.as_secs(), tasks.len());
        let mut wait = Box::pin(futures_util::future::join_all(tasks));
        if tokio::time::timeout(grace, &mut wait).await.is_err() {
            tracing::info!("cancelling the upload jobs still running");
            for j in &all {
                j.cancel();
            }
            if tokio::time::timeout(grace.max(Duration::from_secs(1)), &mut wait).await.is_err() {
                tracing::warn!("upload jobs did not stop; their work folders are removed at next start");
            }
        }
    }
}

/// Holds a volume id for an upload until the job starts (or the upload fails).
pub struct Reservation<'a> {
    jobs: &'a Jobs,
    id: String,
}

impl Reservation<'_> {
    /// The job owns the reservation now (released when it ends).
    fn keep(mut self) {
        self.id.clear();
    }
}

impl Drop for Reservation<'_> {
    fn drop(&mut self) {
        if !self.id.is_empty() {
            self.jobs.reserved.lock().unwrap_or_else(|p| p.into_inner()).remove(&self.id);
        }
    }
}

/// Moves the artifact into the data directory without ever replacing an existing volume.
fn install(artifact: &Artifact, data_dir: &Path) -> Result<(), JobError> {
    let target = data_dir.join(&artifact.install_name);
    let io = |what: &str, e: std::io::Error| JobError::Failed(format!("{what} {}: {e}", target.display()));
    if target.exists() {
        return Err(JobError::Failed(format!("{} exists already", target.display())));
    }
    if artifact.path.is_dir() {
        std::fs::rename(&artifact.path, &target).map_err(|e| io("installing", e))?;
    } else {
        // link() fails when the target exists: no window where an existing file is replaced.
        std::fs::hard_link(&artifact.path, &target).map_err(|e| io("installing", e))?;
        let _ = std::fs::remove_file(&artifact.path);
    }
    if let Ok(d) = std::fs::File::open(data_dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

/// Removes work folders and half-deleted volumes that are provably abandoned: older than
/// `stale_after` (by their newest modification) and, for work folders, not locked by a live
/// job. Replicas sharing the data directory start while others have uploads in flight, so
/// nothing younger or locked is touched.
fn clean_stale(dir: &Path, stale_after: Duration) {
    let Ok(rd) = std::fs::read_dir(dir) else { return };
    for e in rd.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if !(name.starts_with(WORK_DIR_PREFIX) || name.starts_with(".deleting-")) {
            continue;
        }
        let p = e.path();
        let age = newest_change(&p).and_then(|t| SystemTime::now().duration_since(t).ok());
        if age.is_none_or(|a| a < stale_after) {
            tracing::debug!("keeping {}: recent (another instance's?)", p.display());
            continue;
        }
        // A live job holds its lock; try_lock succeeds only when its process is gone.
        let lock = p.join(WORK_LOCK);
        let _held = match std::fs::OpenOptions::new().write(true).open(&lock) {
            Ok(f) => match try_lock(&f) {
                Ok(()) => Some(f),
                Err(_) => {
                    tracing::debug!("keeping {}: locked by a live job", p.display());
                    continue;
                }
            },
            Err(_) => None,
        };
        tracing::info!("removing abandoned {}", p.display());
        let _ = if p.is_dir() { std::fs::remove_dir_all(&p) } else { std::fs::remove_file(&p) };
    }
}

/// An exclusive advisory lock on `f` without waiting (`flock` on Unix), released when `f` is
/// closed, also by a crash.
// `File::try_lock` is stable since 1.89; the workspace's `rust-version` says 1.87, but the
// code already needs 1.88 (let chains) and the image builds with 1.95: the lead decides on
// the bump.
#[allow(clippy::incompatible_msrv)]
fn try_lock(f: &std::fs::File) -> std::io::Result<()> {
    f.try_lock().map_err(std::io::Error::other)
}

/// The newest modification time of `p`, its entries and its `input/` entries.
fn newest_change(p: &Path) -> Option<SystemTime> {
    let mut newest = std::fs::symlink_metadata(p).and_then(|m| m.modified()).ok()?;
    for sub in [p.to_path_buf(), p.join("input")] {
        if let Ok(rd) = std::fs::read_dir(&sub) {
            for e in rd.flatten() {
                if let Ok(t) = e.metadata().and_then(|m| m.modified()) {
                    newest = newest.max(t);
                }
            }
        }
    }
    Some(newest)
}

/// Checks that an uploaded file name is a plain, safe name: returned as is, or None.
pub fn safe_file_name(name: &str) -> Option<String> {
    let base = name.rsplit(['/', '\\']).next().unwrap_or("");
    let ok = (1..=128).contains(&base.len())
        && !base.starts_with('.')
        && base.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'));
    (ok && base == name).then(|| base.to_string())
}

/// Whether `named` (in a manifest) is the folder an uploaded zip `uploaded` unpacks into, or a
/// path inside it without `..` (`ct` or `ct/series2` for `ct.zip`).
fn names_inside_zip(uploaded: &str, named: &str) -> bool {
    if !super::unzip::is_zip(uploaded) {
        return false;
    }
    let folder = super::unzip::folder_name(uploaded);
    let inside =
        named.strip_prefix(folder.as_str()).is_some_and(|rest| rest.is_empty() || rest.starts_with('/'));
    inside && !named.split('/').any(|c| c == "..")
}

/// Checks that a manifest only names files that were uploaded beside it (no absolute paths,
/// no `..`): every string under a key `file`, `files`, `path` or `data_file`; a zip's folder
/// (`ct` for `ct.zip`) and paths inside it count as uploaded.
pub fn check_manifest_paths(text: &str, uploaded: &[String]) -> Result<(), String> {
    let value: toml::Value = toml::from_str(text).map_err(|e| format!("manifest is not valid TOML: {e}"))?;
    fn walk(v: &toml::Value, key: &str, uploaded: &[String], out: &mut Result<(), String>) {
        match v {
            toml::Value::Table(t) => t.iter().for_each(|(k, v)| walk(v, k, uploaded, out)),
            toml::Value::Array(a) => a.iter().for_each(|v| walk(v, key, uploaded, out)),
            toml::Value::String(s)
                if matches!(key, "file" | "files" | "path" | "data_file")
                    && out.is_ok()
                    && !uploaded.iter().any(|u| u == s || names_inside_zip(u, s)) =>
            {
                *out = Err(format!("manifest names `{s}`, which is not one of the uploaded files"));
            }
            _ => {}
        }
    }
    let mut out = Ok(());
    walk(&value, "", uploaded, &mut out);
    out
}

/// The upload pipeline: reads the uploaded files (through the manifest, or each file as one
/// modality with its format's defaults), resamples them onto the reference grid, runs the
/// illumination-aware transform (stage 1) and writes `ID.mmvi` into the job's work folder.
/// A cancel (or the job's time limit) takes effect between stages and inside them: the readers
/// check it per 4 MiB read or skipped, resampling per reference z-slice, the transform between
/// its iterations.
pub struct TransformPipeline {
    pub max_voxels: u64,
    /// Host-memory budget of one upload's load ([`crate::volume::LoadLimits::max_load_bytes`]).
    pub max_load_bytes: u64,
    /// Where the transform clusters: from the config key `backend` (`auto`: the GPU on a
    /// hardware adapter, else the CPU; `gpu`; `cpu`), see [`crate::transform::gpu_kmeans`].
    pub device: crate::transform::ClusterDevice,
}

/// Transform progress → job progress: the clustering stages fill 0.3–0.9 of the bar.
struct JobProgress<'a> {
    ctx: &'a JobCtx,
    state: Mutex<(usize, u64, u64)>, // phases begun, steps done, steps total
}

/// Phases `transform` reports (weights, merge, split, lloyd, finalize).
const TRANSFORM_PHASES: f64 = 5.0;

impl JobProgress<'_> {
    fn report(&self, phase: Option<&str>) {
        let (begun, done, total) = *self.state.lock().unwrap_or_else(|p| p.into_inner());
        let within = if total > 0 { (done as f64 / total as f64).min(1.0) } else { 0.0 };
        let f =
            0.3 + 0.6 * ((begun.saturating_sub(1)) as f64 + within).min(TRANSFORM_PHASES) / TRANSFORM_PHASES;
        let mut status = self.ctx.job.status.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(p) = phase {
            status.stage = format!("clustering: {p}");
        }
        status.progress = f.max(status.progress);
    }
}

impl crate::transform::Progress for JobProgress<'_> {
    fn begin(&self, phase: &str, total: u64) {
        {
            let mut st = self.state.lock().unwrap_or_else(|p| p.into_inner());
            *st = (st.0 + 1, 0, total);
        }
        self.report(Some(phase));
    }

    fn advance(&self, steps: u64) {
        self.state.lock().unwrap_or_else(|p| p.into_inner()).1 += steps;
        self.report(None);
    }

    /// Within a phase: the stage becomes `clustering: lloyd (iteration 3, … changed, …)`.
    fn message(&self, message: &str) {
        let mut status = self.ctx.job.status.lock().unwrap_or_else(|p| p.into_inner());
        let phase = status.stage.split(" (").next().unwrap_or("").to_string();
        status.stage = format!("{phase} ({message})");
    }

    fn cancelled(&self) -> bool {
        self.ctx.is_cancelled()
    }
}

impl Pipeline for TransformPipeline {
    fn run(&self, input: &UploadInput, work_dir: &Path, ctx: &JobCtx) -> Result<Artifact, JobError> {
        use crate::transform::{ClusterTarget, TransformOptions, transform};
        use crate::volume::{
            LoadLimits, MultiVolume, ReadOptions, limits, manifest, read_modalities, resample,
        };
        let bad = |e: &dyn std::fmt::Display| JobError::Input(e.to_string());
        // A cancel inside a reader or resampling ends the job cancelled, not failed.
        let vol = |e: crate::volume::VolumeError| {
            if e.is_cancelled() { JobError::Cancelled } else { JobError::Input(e.to_string()) }
        };
        let cancel = ctx.cancel_flag();
        // Every path named inside an uploaded file stays in the upload's input folder.
        let input_dir = work_dir.join("input");
        // Zipped folders (a DICOM series) are unpacked beside the other files first.
        let mut files = Vec::with_capacity(input.files.len());
        for f in &input.files {
            let name = f.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            if !super::unzip::is_zip(&name) {
                files.push(f.clone());
                continue;
            }
            ctx.progress("unpacking", 0.01)?;
            let dest = f.with_file_name(super::unzip::folder_name(&name));
            let limits = super::unzip::UnzipLimits {
                max_bytes: self.max_load_bytes,
                max_entries: super::unzip::MAX_ENTRIES,
            };
            super::unzip::extract(f, &dest, &limits, &cancel)
                .map_err(|m| if cancel.is_cancelled() { JobError::Cancelled } else { JobError::Input(m) })?;
            let _ = std::fs::remove_file(f);
            files.push(dest);
        }
        ctx.progress("reading", 0.02)?;
        let load = LoadLimits {
            max_voxels_per_file: self.max_voxels,
            max_modalities: limits::MAX_MODALITIES,
            max_load_bytes: self.max_load_bytes,
            confine: Some(input_dir.clone()),
            cancel: cancel.clone(),
        };
        let volume = match &input.manifest {
            Some(m) => manifest::load_manifest_with(m, &load).map_err(vol)?,
            None => {
                load.check_modalities("upload", files.len()).map_err(|e| bad(&e))?;
                let mut modalities = Vec::new();
                let mut used = 0u64;
                for f in &files {
                    ctx.progress("reading", 0.02)?;
                    let opts = ReadOptions {
                        max_voxels: Some(load.next_file_voxels(used)),
                        confine: Some(input_dir.clone()),
                        cancel: cancel.clone(),
                        ..Default::default()
                    };
                    // One modality per file, or one per channel of an OME-Zarr folder.
                    for m in read_modalities(f, &opts).map_err(vol)? {
                        used = used.saturating_add(m.voxels.len() as u64 * limits::HOST_BYTES_PER_FILE_VOXEL);
                        modalities.push(m);
                    }
                    load.check_modalities("upload", modalities.len()).map_err(|e| bad(&e))?;
                }
                MultiVolume { name: input.id.clone(), modalities }
            }
        };
        ctx.progress("resampling", 0.15)?;
        let grid = resample::reference_grid(&volume, self.max_voxels).map_err(|e| bad(&e))?;
        let file_voxels: Vec<u64> = volume.modalities.iter().map(|m| m.voxels.len() as u64).collect();
        limits::check_grid_budget(&load, &file_voxels, volume.modalities.len(), grid.voxel_count() as u64)
            .map_err(|e| bad(&e))?;
        let resampled = resample::resample_cancellable(&volume, &grid, &cancel).map_err(vol)?;
        let label_names = volume.label_names();
        drop(volume);
        ctx.progress("clustering", 0.3)?;
        let mut options = TransformOptions { device: self.device, ..TransformOptions::default() };
        if let Some(k) = input.clusters {
            options.target = ClusterTarget::Clusters(k);
        }
        let progress = JobProgress { ctx, state: Mutex::new((0, 0, 0)) };
        let (mut clustered, report) = transform(&resampled, &options, &progress).map_err(|e| match e {
            crate::transform::TransformError::Cancelled => JobError::Cancelled,
            e => bad(&e),
        })?;
        clustered.set_label_names(&label_names);
        drop(resampled);
        tracing::info!(
            volume = input.id,
            clusters = report.clusters,
            nae = report.nae,
            voxels_per_cluster = report.voxels_per_cluster,
            "transform done"
        );
        ctx.progress("writing", 0.92)?;
        let name = format!("{}.mmvi", input.id);
        let path = work_dir.join(&name);
        clustered.save(&path).map_err(|e| JobError::Failed(format!("writing {}: {e}", path.display())))?;
        Ok(Artifact { path, install_name: name })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn file_names() {
        assert_eq!(safe_file_name("ch2.nii.gz").as_deref(), Some("ch2.nii.gz"));
        for bad in ["", "../x", "/etc/passwd", "a/b", ".hidden", "a b", "x\\y", "é.nii"] {
            assert_eq!(safe_file_name(bad), None, "{bad}");
        }
    }

    #[test]
    fn manifest_paths_must_be_uploaded_files() {
        let up = vec!["a.nii".to_string()];
        assert!(check_manifest_paths("[[modality]]\nfile = \"a.nii\"\n", &up).is_ok());
        assert!(check_manifest_paths("[[modality]]\nfile = \"/etc/passwd\"\n", &up).is_err());
        assert!(check_manifest_paths("[[modality]]\nfile = \"../a.nii\"\n", &up).is_err());
        assert!(check_manifest_paths("not toml [", &up).is_err());
        let up = vec!["ct.zip".to_string()];
        assert!(check_manifest_paths("[[modality]]\nfile = \"ct\"\n", &up).is_ok());
        assert!(check_manifest_paths("[[modality]]\nfile = \"ct/series\"\n", &up).is_ok());
        for bad in ["ct/../../etc", "ctx", "ct.zip/../a", "/ct"] {
            assert!(
                check_manifest_paths(&format!("[[modality]]\nfile = \"{bad}\"\n"), &up).is_err(),
                "{bad}"
            );
        }
    }

    #[test]
    fn install_never_replaces() {
        let d = tempfile::tempdir().unwrap();
        let work = d.path().join(".tmp-job-x");
        std::fs::create_dir(&work).unwrap();
        std::fs::write(work.join("v.mmvi"), b"new").unwrap();
        std::fs::write(d.path().join("v.mmvi"), b"old").unwrap();
        let a = Artifact { path: work.join("v.mmvi"), install_name: "v.mmvi".into() };
        assert!(install(&a, d.path()).is_err());
        assert_eq!(std::fs::read(d.path().join("v.mmvi")).unwrap(), b"old");
        std::fs::remove_file(d.path().join("v.mmvi")).unwrap();
        install(&a, d.path()).unwrap();
        assert_eq!(std::fs::read(d.path().join("v.mmvi")).unwrap(), b"new");
        clean_stale(d.path(), Duration::from_secs(3600));
        assert!(work.exists(), "recent: kept");
        clean_stale(d.path(), Duration::ZERO);
        assert!(!work.exists(), "old and unlocked: removed");
    }
}
