//! The volume registry: what volumes exist, their metadata, and the loaded copies in host
//! memory.
//!
//! Sources: the demo phantom (`demo`), volumes given in memory (tests, embedding), and the
//! data directory, which holds `ID.mmvi` files, `ID.toml` manifests and `ID/manifest.toml`
//! folders. The directory is rescanned when volumes are listed and when an unknown id is
//! asked for, so files placed there by an operator (or by another replica on shared storage)
//! appear without a restart. Names starting with `.` are ignored (the upload jobs' temporary
//! folders live there).
//!
//! Volumes load lazily, on first use, on a blocking thread; concurrent first uses of one
//! volume share one load. Loaded volumes are kept under a host-memory budget, least recently
//! used first out; a file that changed on disk is loaded again. Residency on the GPU is the
//! render thread's business (`render_thread.rs`); it is keyed by [`VolumeKey`], which is new
//! for every load, so a re-uploaded volume never renders stale GPU data.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::SystemTime;

use rayon::prelude::*;
use serde::Serialize;

use super::error::ApiError;
use super::hash::fnv1a;
use crate::transform::{ClusteredVolume, MmviLimits};
use crate::volume::label_names::LabelNames;
use crate::volume::{ResampledVolume, phantom, resample};

/// Identity of one loaded copy of a volume (GPU residency is keyed by it).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
pub struct VolumeKey(pub u64);

/// Number of histogram bins per modality.
pub const HISTOGRAM_BINS: usize = 256;

/// Where a volume comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum SourceKind {
    Demo,
    Mmvi,
    Manifest,
    Memory,
}

/// A histogram of a modality's normalized intensities over [0, 1] (bin `i` covers
/// `[i/bins, (i+1)/bins)`); `window` maps them back to real units.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Histogram {
    pub bins: usize,
    pub counts: Vec<u64>,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ModalityMeta {
    pub name: String,
    pub unit: Option<String>,
    pub labels: bool,
    /// Real values mapped to normalized 0 and 1.
    pub window: [f64; 2],
    /// Real min/max of the source data.
    pub value_range: [f64; 2],
    pub source_type: String,
    pub histogram: Histogram,
    /// A label modality's names, label value (as a string key) → name, when the data set
    /// has them (manifest `label_names`, a lookup table beside the file, a `.mmvi` header);
    /// left out otherwise.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub label_names: Option<LabelNames>,
}

/// What clients learn about a volume (`GET /api/volumes/{id}`, the WebSocket `ready`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct VolumeMeta {
    pub id: String,
    pub name: String,
    pub source: SourceKind,
    /// Reference grid.
    pub dims: [usize; 3],
    pub spacing: [f64; 3],
    pub origin: [f64; 3],
    /// World box of the grid (mm).
    pub bounds_min: [f64; 3],
    pub bounds_max: [f64; 3],
    pub voxels: u64,
    /// Clusters of the volume's clustered representation (what the deferred renderer
    /// draws): a `.mmvi`'s (whose intensities are then the clustered approximation), or those
    /// of the on-the-fly transform of the demo and manifest volumes at load (whose raw
    /// intensities stay what `standard` and `reference` draw). None: raw only.
    pub clusters: Option<u64>,
    /// NAE of the on-the-fly transform (mean |raw − clustered| over voxels and modalities);
    /// None for `.mmvi` volumes and volumes without clusters.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cluster_nae: Option<f64>,
    pub modalities: Vec<ModalityMeta>,
}

/// A loaded volume, shared by sessions and the render thread.
#[derive(Debug)]
pub struct VolumeData {
    pub key: VolumeKey,
    pub meta: Arc<VolumeMeta>,
    /// All modalities on the reference grid, normalized (for a `.mmvi` volume: decoded from
    /// its clusters).
    pub resampled: Arc<ResampledVolume>,
    /// A hash of the content (grid and a sample of the voxels).
    pub content_hash: u64,
    /// Host bytes held.
    pub host_bytes: u64,
    /// The ID volume and cluster table of a `.mmvi` volume (for renderers that use them).
    pub clustered: Option<Arc<ClusteredVolume>>,
}

impl VolumeData {
    /// Builds the metadata (histograms included) of a resampled volume.
    pub fn from_resampled(key: VolumeKey, id: &str, source: SourceKind, v: ResampledVolume) -> VolumeData {
        let (bounds_min, bounds_max) = v.grid.world_bounds();
        let modalities = v
            .channels
            .iter()
            .map(|c| ModalityMeta {
                name: c.name.clone(),
                unit: c.unit.clone(),
                labels: c.labels,
                window: c.window,
                value_range: c.value_range,
                source_type: c.source_type.name().to_string(),
                histogram: histogram(&c.data),
                label_names: None,
            })
            .collect();
        let meta = VolumeMeta {
            id: id.to_string(),
            name: v.name.clone(),
            source,
            dims: v.grid.dims,
            spacing: v.grid.spacing,
            origin: v.grid.origin,
            bounds_min,
            bounds_max,
            voxels: v.grid.voxel_count() as u64,
            clusters: None,
            cluster_nae: None,
            modalities,
        };
        let mut h = fnv1a(format!("{:?}{:?}{:?}", v.grid.dims, v.grid.spacing, v.grid.origin).as_bytes());
        for c in &v.channels {
            let step = (c.data.len() / 4096).max(1);
            let sample: Vec<u8> = c.data.iter().step_by(step).flat_map(|x| x.to_le_bytes()).collect();
            h = h.rotate_left(7) ^ fnv1a(&sample) ^ fnv1a(c.name.as_bytes());
        }
        let host_bytes = v.channels.iter().map(|c| c.data.len() as u64 * 4).sum::<u64>();
        VolumeData {
            key,
            meta: Arc::new(meta),
            resampled: Arc::new(v),
            content_hash: h,
            host_bytes,
            clustered: None,
        }
    }

    /// Adds the clustered representation of an on-the-fly transform (same grid, same
    /// modalities) to a resampled volume.
    pub fn with_clusters(mut self, c: ClusteredVolume, nae: f64) -> VolumeData {
        let mut meta = (*self.meta).clone();
        meta.clusters = Some(c.clusters() as u64);
        meta.cluster_nae = Some(nae);
        self.meta = Arc::new(meta);
        self.host_bytes += (c.ids.len() * c.ids.bytes_per_id() + c.table.rows.len() * 2) as u64;
        self.clustered = Some(Arc::new(c));
        self
    }

    /// Names the labels of the label modalities: `names` holds, per modality of the data set
    /// (by name), its label names. Intensity modalities never get any.
    pub fn with_label_names<'a>(
        mut self,
        names: impl IntoIterator<Item = (&'a str, Option<&'a LabelNames>)>,
    ) -> VolumeData {
        let mut meta = (*self.meta).clone();
        for (name, n) in names {
            if let Some(m) = meta.modalities.iter_mut().find(|m| m.name == name && m.labels) {
                m.label_names = n.cloned();
            }
        }
        self.meta = Arc::new(meta);
        self
    }

    /// A `.mmvi` volume: its clustered intensities decoded onto the grid, plus the clusters
    /// (and the label names its header carries).
    pub fn from_clustered(key: VolumeKey, id: &str, c: ClusteredVolume) -> VolumeData {
        let d = VolumeData::from_resampled(key, id, SourceKind::Mmvi, c.decode_intensities())
            .with_label_names(c.modalities.iter().map(|m| (m.name.as_str(), m.label_names.as_ref())));
        let mut d = d;
        let mut meta = (*d.meta).clone();
        meta.clusters = Some(c.clusters() as u64);
        d.meta = Arc::new(meta);
        d.host_bytes += (c.ids.len() * c.ids.bytes_per_id() + c.table.rows.len() * 2) as u64;
        d.clustered = Some(Arc::new(c));
        d
    }
}

/// A histogram of normalized values (clamped to [0, 1]; NaN counts as 0).
pub fn histogram(data: &[f32]) -> Histogram {
    let counts = data
        .par_chunks(1 << 16)
        .fold(
            || vec![0u64; HISTOGRAM_BINS],
            |mut acc, chunk| {
                for &x in chunk {
                    let t = if x.is_finite() { x.clamp(0.0, 1.0) } else { 0.0 };
                    let b = ((t * HISTOGRAM_BINS as f32) as usize).min(HISTOGRAM_BINS - 1);
                    acc[b] += 1;
                }
                acc
            },
        )
        .reduce(
            || vec![0u64; HISTOGRAM_BINS],
            |mut a, b| {
                a.iter_mut().zip(b).for_each(|(x, y)| *x += y);
                a
            },
        );
    Histogram { bins: HISTOGRAM_BINS, counts }
}

/// True for ids that are safe as file names and URL segments: 1–64 characters of
/// `A–Z a–z 0–9 _ - .`, starting with a letter or digit.
pub fn valid_id(id: &str) -> bool {
    (1..=64).contains(&id.len())
        && id.chars().next().is_some_and(|c| c.is_ascii_alphanumeric())
        && id.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
}

#[derive(Clone, Debug)]
enum Source {
    Demo { size: usize },
    Memory(Arc<ResampledVolume>),
    Mmvi(PathBuf),
    Manifest(PathBuf),
}

impl Source {
    fn kind(&self) -> SourceKind {
        match self {
            Source::Demo { .. } => SourceKind::Demo,
            Source::Memory(_) => SourceKind::Memory,
            Source::Mmvi(_) => SourceKind::Mmvi,
            Source::Manifest(_) => SourceKind::Manifest,
        }
    }

    fn path(&self) -> Option<&Path> {
        match self {
            Source::Mmvi(p) | Source::Manifest(p) => Some(p),
            _ => None,
        }
    }

    /// Modification time and size of the file, to notice changes.
    fn stamp(&self) -> Option<(SystemTime, u64)> {
        let m = std::fs::metadata(self.path()?).ok()?;
        Some((m.modified().ok()?, m.len()))
    }
}

/// One row of `GET /api/volumes`.
#[derive(Clone, Debug, Serialize)]
pub struct VolumeSummary {
    pub id: String,
    pub source: SourceKind,
    /// Loaded in host memory now.
    pub loaded: bool,
    /// Size of the file on disk (0 for built-in volumes).
    pub disk_bytes: u64,
    /// Known once loaded.
    pub modalities: Option<Vec<String>>,
}

#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error(transparent)]
    Volume(#[from] crate::volume::VolumeError),
    #[error(transparent)]
    Mmvi(#[from] crate::transform::FileError),
}

struct Cached {
    data: Arc<VolumeData>,
    stamp: Option<(SystemTime, u64)>,
    last_used: u64,
}

#[derive(Default)]
struct Inner {
    scanned: BTreeMap<String, Source>,
    cache: HashMap<String, Cached>,
    tick: u64,
}

pub struct Registry {
    data_dir: Option<PathBuf>,
    max_voxels: u64,
    max_load_bytes: u64,
    cpu_budget_bytes: u64,
    fixed: BTreeMap<String, Source>,
    inner: Mutex<Inner>,
    load_locks: Mutex<HashMap<String, Arc<tokio::sync::Mutex<()>>>>,
    next_key: AtomicU64,
}

impl Registry {
    /// `demo_size`: serve the phantom as `demo`. `memory`: volumes given in memory.
    pub fn new(
        data_dir: Option<PathBuf>,
        demo_size: Option<usize>,
        memory: Vec<(String, ResampledVolume)>,
        max_voxels: u64,
        cpu_budget_bytes: u64,
    ) -> Registry {
        let mut fixed = BTreeMap::new();
        if let Some(size) = demo_size {
            fixed.insert("demo".to_string(), Source::Demo { size });
        }
        for (id, v) in memory {
            fixed.insert(id, Source::Memory(Arc::new(v)));
        }
        let r = Registry {
            data_dir,
            max_voxels,
            max_load_bytes: crate::volume::limits::DEFAULT_MAX_LOAD_BYTES,
            cpu_budget_bytes,
            fixed,
            inner: Mutex::new(Inner::default()),
            load_locks: Mutex::new(HashMap::new()),
            next_key: AtomicU64::new(1),
        };
        r.rescan();
        r
    }

    /// The host-memory budget of one load (`max_load_mib`); `.mmvi` headers are checked
    /// against it, and against `max_voxels`, before their sections are read.
    pub fn with_max_load_bytes(mut self, bytes: u64) -> Registry {
        self.max_load_bytes = bytes;
        self
    }

    pub fn data_dir(&self) -> Option<&Path> {
        self.data_dir.as_deref()
    }

    pub fn max_voxels(&self) -> u64 {
        self.max_voxels
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Reads the data directory again.
    pub fn rescan(&self) {
        let scanned = match &self.data_dir {
            Some(d) => scan_dir(d),
            None => BTreeMap::new(),
        };
        let mut inner = self.lock();
        // Forget cached copies of volumes whose files are gone.
        inner.cache.retain(|id, _| self.fixed.contains_key(id) || scanned.contains_key(id));
        inner.scanned = scanned;
    }

    fn source(&self, id: &str) -> Option<Source> {
        if let Some(s) = self.fixed.get(id) {
            return Some(s.clone());
        }
        self.lock().scanned.get(id).cloned()
    }

    /// True when `id` names a volume (after a rescan).
    pub fn exists(&self, id: &str) -> bool {
        if self.source(id).is_some() {
            return true;
        }
        self.rescan();
        self.source(id).is_some()
    }

    /// All volumes, after a rescan.
    pub fn list(&self) -> Vec<VolumeSummary> {
        self.rescan();
        let inner = self.lock();
        let mut ids: Vec<(&String, &Source)> = self.fixed.iter().collect();
        ids.extend(inner.scanned.iter().filter(|(id, _)| !self.fixed.contains_key(*id)));
        ids.into_iter()
            .map(|(id, s)| {
                let cached = inner.cache.get(id);
                VolumeSummary {
                    id: id.clone(),
                    source: s.kind(),
                    loaded: cached.is_some(),
                    disk_bytes: s.stamp().map(|(_, n)| n).unwrap_or(0),
                    modalities: cached
                        .map(|c| c.data.meta.modalities.iter().map(|m| m.name.clone()).collect()),
                }
            })
            .collect()
    }

    /// The loaded volume `id`, loading it (once, on a blocking thread) when needed.
    pub async fn get(&self, id: &str) -> Result<Arc<VolumeData>, ApiError> {
        if !valid_id(id) {
            return Err(ApiError::not_found("volume", id));
        }
        let source = match self.source(id) {
            Some(s) => s,
            None => {
                self.rescan();
                self.source(id).ok_or_else(|| ApiError::not_found("volume", id))?
            }
        };
        if let Some(d) = self.cached(id, &source) {
            return Ok(d);
        }
        let lock = {
            let mut locks = self.load_locks.lock().unwrap_or_else(|p| p.into_inner());
            locks.entry(id.to_string()).or_default().clone()
        };
        let _guard = lock.lock().await;
        if let Some(d) = self.cached(id, &source) {
            return Ok(d);
        }
        let stamp = source.stamp();
        let key = VolumeKey(self.next_key.fetch_add(1, Ordering::Relaxed));
        let limits = MmviLimits { max_voxels: self.max_voxels, max_host_bytes: self.max_load_bytes };
        let id_owned = id.to_string();
        let src = source.clone();
        tracing::info!(volume = id, source = ?source.kind(), "loading volume");
        let t0 = std::time::Instant::now();
        let data = tokio::task::spawn_blocking(move || load(key, &id_owned, &src, &limits))
            .await
            .map_err(|e| ApiError::Internal(format!("loading volume `{id}` panicked: {}", panic_message(e))))?
            .map_err(|e| ApiError::Unavailable(format!("volume `{id}` could not be loaded: {e}")))?;
        tracing::info!(volume = id, ms = t0.elapsed().as_millis() as u64, dims = ?data.meta.dims, "volume loaded");
        let data = Arc::new(data);
        let mut inner = self.lock();
        inner.tick += 1;
        let tick = inner.tick;
        inner.cache.insert(id.to_string(), Cached { data: data.clone(), stamp, last_used: tick });
        // Keep host memory under the budget, least recently used first; never the new one.
        let budget = self.cpu_budget_bytes;
        loop {
            let total: u64 = inner.cache.values().map(|c| c.data.host_bytes).sum();
            if total <= budget {
                break;
            }
            let victim = inner
                .cache
                .iter()
                .filter(|(k, _)| k.as_str() != id)
                .min_by_key(|(_, c)| c.last_used)
                .map(|(k, _)| k.clone());
            match victim {
                Some(v) => {
                    tracing::info!(volume = v, "dropping host copy (over the host-memory budget)");
                    inner.cache.remove(&v);
                }
                None => break,
            }
        }
        Ok(data)
    }

    fn cached(&self, id: &str, source: &Source) -> Option<Arc<VolumeData>> {
        let mut inner = self.lock();
        inner.tick += 1;
        let tick = inner.tick;
        let c = inner.cache.get_mut(id)?;
        if source.path().is_some() && c.stamp != source.stamp() {
            return None; // changed on disk
        }
        c.last_used = tick;
        Some(c.data.clone())
    }

    /// The loaded copy's key, if any (for GPU eviction after a delete).
    pub fn loaded_key(&self, id: &str) -> Option<VolumeKey> {
        self.lock().cache.get(id).map(|c| c.data.key)
    }

    /// Deletes a data-directory volume: the `.mmvi` file, the manifest file, or the volume's
    /// own folder. Renamed away first, so the volume disappears in one step.
    pub fn delete(&self, id: &str) -> Result<Option<VolumeKey>, ApiError> {
        if self.fixed.contains_key(id) {
            return Err(ApiError::Forbidden(format!("volume `{id}` is built in and cannot be deleted")));
        }
        let source = self.source(id).ok_or_else(|| ApiError::not_found("volume", id))?;
        let dir = self.data_dir.as_deref().ok_or_else(|| ApiError::not_found("volume", id))?;
        let path = source.path().ok_or_else(|| ApiError::not_found("volume", id))?.to_path_buf();
        // A manifest inside ID/ means the folder is the volume's own.
        let target = match path.parent() {
            Some(p) if p != dir && p.file_name().and_then(|n| n.to_str()) == Some(id) => p.to_path_buf(),
            _ => path,
        };
        // Unique per instance and per delete: replicas sharing the directory (all pid 1 in
        // their containers) and two deletes of one id never pick the same name.
        static DELETES: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
        let n = DELETES.fetch_add(1, Ordering::Relaxed);
        let trash = dir.join(format!(".deleting-{id}-{}-{n}", super::jobs::instance_id()));
        std::fs::rename(&target, &trash).map_err(|e| match e.kind() {
            // Someone else (another request, another replica) deleted it first.
            std::io::ErrorKind::NotFound => ApiError::not_found("volume", id),
            _ => ApiError::Internal(format!("deleting `{id}`: {e}")),
        })?;
        let removed =
            if trash.is_dir() { std::fs::remove_dir_all(&trash) } else { std::fs::remove_file(&trash) };
        if let Err(e) = removed {
            tracing::warn!("deleting {}: {e}", trash.display());
        }
        let key = {
            let mut inner = self.lock();
            inner.scanned.remove(id);
            inner.cache.remove(id).map(|c| c.data.key)
        };
        Ok(key)
    }
}

fn panic_message(e: tokio::task::JoinError) -> String {
    match e.try_into_panic() {
        Ok(p) => p
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| p.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "unknown panic".into()),
        Err(e) => e.to_string(),
    }
}

/// The volumes of a data directory.
fn scan_dir(dir: &Path) -> BTreeMap<String, Source> {
    let mut out = BTreeMap::new();
    let Ok(rd) = std::fs::read_dir(dir) else {
        tracing::warn!("cannot read the data directory {}", dir.display());
        return out;
    };
    for e in rd.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if name.starts_with('.') {
            continue;
        }
        let path = e.path();
        let (id, source) = if path.is_dir() {
            let m = path.join("manifest.toml");
            if !m.is_file() {
                continue;
            }
            (name.clone(), Source::Manifest(m))
        } else if let Some(id) = name.strip_suffix(".mmvi") {
            (id.to_string(), Source::Mmvi(path))
        } else if let Some(id) = name.strip_suffix(".toml") {
            (id.to_string(), Source::Manifest(path))
        } else {
            continue;
        };
        if !valid_id(&id) {
            tracing::warn!("ignoring {}: `{id}` is not a valid volume id", e.path().display());
            continue;
        }
        if out.contains_key(&id) {
            tracing::warn!("ignoring {}: volume `{id}` already exists", e.path().display());
            continue;
        }
        out.insert(id, source);
    }
    out
}

/// Loads a volume from its source (blocking).
fn load(key: VolumeKey, id: &str, source: &Source, limits: &MmviLimits) -> Result<VolumeData, LoadError> {
    let max_voxels = limits.max_voxels;
    // Label names of the modalities read from files (by modality name).
    let mut label_names: Vec<(String, LabelNames)> = Vec::new();
    let resampled = match source {
        Source::Demo { size } => resample::to_reference(&phantom::phantom(*size), max_voxels)?,
        Source::Memory(v) => (**v).clone(),
        Source::Manifest(p) => {
            // Every path the manifest names stays in its volume's folder (the manifest's).
            let limits = crate::volume::LoadLimits {
                confine: p.parent().map(Path::to_path_buf),
                max_load_bytes: limits.max_host_bytes,
                ..crate::volume::LoadLimits::per_file(max_voxels)
            };
            let mv = crate::volume::manifest::load_manifest_with(p, &limits)?;
            label_names = mv.label_names();
            resample::to_reference(&mv, max_voxels)?
        }
        Source::Mmvi(p) => {
            return Ok(VolumeData::from_clustered(key, id, ClusteredVolume::load_with(p, limits)?));
        }
    };
    // The demo and manifest volumes have no clusters of their own: transform them here, so
    // that the deferred renderer draws the clustered representation (the paper's method)
    // rather than falling back to the raw modalities. Volumes given in memory stay raw.
    let clustered = match source {
        Source::Demo { .. } | Source::Manifest(_) => cluster_on_load(id, &resampled),
        _ => None,
    };
    let data = VolumeData::from_resampled(key, id, source.kind(), resampled)
        .with_label_names(label_names.iter().map(|(n, l)| (n.as_str(), Some(l))));
    Ok(match clustered {
        Some((c, nae)) => data.with_clusters(c, nae),
        None => data,
    })
}

/// The on-the-fly transform of a volume at load ([`crate::transform::cluster_for_rendering`],
/// the default K of `mmvi render --algorithm deferred`), logged. A failure is logged and
/// leaves the volume raw (the deferred renderer then samples the modalities themselves).
fn cluster_on_load(id: &str, v: &ResampledVolume) -> Option<(ClusteredVolume, f64)> {
    let t0 = std::time::Instant::now();
    match crate::transform::cluster_for_rendering(v, None) {
        Ok((c, report)) => {
            tracing::info!(
                volume = id,
                clusters = report.clusters,
                voxels_per_cluster = report.voxels_per_cluster,
                nae = report.nae,
                ms = t0.elapsed().as_millis() as u64,
                "clustered on load for the deferred renderer"
            );
            Some((c, report.nae))
        }
        Err(e) => {
            tracing::warn!(volume = id, "clustering on load failed, the volume stays raw: {e}");
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids() {
        for ok in ["demo", "ch2", "a.b-c_d", "0x"] {
            assert!(valid_id(ok), "{ok}");
        }
        for bad in ["", ".hidden", "-x", "a/b", "..", "a b", &"x".repeat(65), "é"] {
            assert!(!valid_id(bad), "{bad}");
        }
    }

    #[test]
    fn histogram_counts_every_voxel() {
        let h = histogram(&[0.0, 0.5, 1.0, 2.0, -1.0, f32::NAN]);
        assert_eq!(h.counts.iter().sum::<u64>(), 6);
        assert_eq!(h.counts[0], 3);
        assert_eq!(h.counts[128], 1);
        assert_eq!(h.counts[255], 2);
    }

    #[test]
    fn scan_finds_mmvi_manifests_and_folders_and_skips_hidden() {
        let d = tempfile::tempdir().unwrap();
        std::fs::write(d.path().join("a.mmvi"), b"x").unwrap();
        std::fs::write(d.path().join("b.toml"), b"x").unwrap();
        std::fs::create_dir(d.path().join("c")).unwrap();
        std::fs::write(d.path().join("c/manifest.toml"), b"x").unwrap();
        std::fs::create_dir(d.path().join(".tmp-job-1")).unwrap();
        std::fs::write(d.path().join(".tmp-job-1/manifest.toml"), b"x").unwrap();
        std::fs::write(d.path().join("notes.txt"), b"x").unwrap();
        std::fs::create_dir(d.path().join("empty")).unwrap();
        let s = scan_dir(d.path());
        assert_eq!(s.keys().cloned().collect::<Vec<_>>(), vec!["a", "b", "c"]);
    }
}
