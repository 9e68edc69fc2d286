//! Stage 1: the illumination-aware transform (paper §4 and §5.1; docs/architecture.md).
//!
//! [`transform`] turns a [`ResampledVolume`] (n normalized modalities on the reference grid)
//! into a [`ClusteredVolume`]: one cluster ID per voxel plus a table of K intensity vectors,
//! chosen by weighted k-means so that what illumination makes visible keeps its precision.
//!
//! - [`weights`]: occlusion, boundary and user weights per voxel and modality;
//! - [`quantize`]: quantize vectors and merge equal ones into weighted points;
//! - [`kmeans`]: weighted k-means (split seeding, k-d tree, Hamerly bounds) and the plain
//!   Lloyd baseline;
//! - [`refine`]: voxel passes after clustering coarsely merged points (noisy float data);
//! - [`gpu_kmeans`]: the assignment searches of [`kmeans`] and [`refine`] on the GPU (wgpu
//!   compute, `--device gpu`), the centre update staying on the CPU;
//! - [`clustered`]: the output type, table packing for the GPU, decoding;
//! - [`file`]: the `.mmvi` file (layout in `docs/mmvi-format.md`);
//! - [`synthetic`]: procedural volumes for benchmarks and tests;
//! - [`stopwatch`]: wall and CPU seconds per phase.

use rayon::prelude::*;
use serde::Serialize;

use crate::volume::ResampledVolume;
use stopwatch::Stopwatch;

pub mod clustered;
pub mod file;
pub mod gpu_kmeans;
pub mod kdtree;
pub mod kmeans;
pub mod quantize;
pub mod refine;
pub mod stopwatch;
pub mod synthetic;
pub mod weights;

pub use clustered::{ClusterIds, ClusterTable, ClusteredVolume, ErrorVolume, ModalityInfo, TableTexture};
pub use file::{FileError, MmviInfo, MmviLimits, describe};
pub use gpu_kmeans::{ClusterDevice, GpuAssigner};
pub use kmeans::{ClusterTarget, KMeansOptions};
pub use weights::{WeightOptions, WeightScheme, Weights};

/// Most modalities a transform accepts: the one cap of the volume ([`crate::volume::MAX_MODALITIES`],
/// the renderers' limit), so that everything transformed can be drawn. (The k-d tree keeps
/// per-axis state on the stack and a quantized vector must fit 64 bits: 16 would still fit.)
pub const MAX_MODALITIES: usize = crate::volume::MAX_MODALITIES;

/// Errors of the transform (file errors are [`FileError`]).
#[derive(Debug, thiserror::Error)]
pub enum TransformError {
    #[error("the volume has no modalities")]
    NoModalities,
    #[error("the volume has {count} modalities; at most {limit} are supported")]
    TooManyModalities { count: usize, limit: usize },
    #[error("the reference grid has no voxels (dims {dims:?})")]
    EmptyGrid { dims: [usize; 3] },
    #[error("{voxels} voxels exceed the limit of {limit}")]
    TooManyVoxels { voxels: u64, limit: u64 },
    #[error("modality `{name}` has {len} values but the grid has {expected} voxels")]
    ChannelLength { name: String, len: usize, expected: usize },
    #[error("modality `{name}` has a non-finite intensity at voxel {voxel}")]
    NonFinite { name: String, voxel: usize },
    #[error("no modality named `{name}` (the modalities are: {available})")]
    UnknownModality { name: String, available: String },
    #[error("invalid {name} `{value}`: {reason}")]
    InvalidParameter { name: &'static str, value: String, reason: String },
    #[error("cancelled")]
    Cancelled,
    /// The GPU path failed (no adapter, device lost, a buffer over the limits).
    #[error("GPU clustering: {0}")]
    Gpu(String),
    #[error("a cluster row needs {texels_per_row} texels but the texture may be only {max_width} wide")]
    TableTooWide { texels_per_row: usize, max_width: u32 },
}

/// Progress of a long computation, phase by phase (the CLI draws bars, the service reports
/// job progress). All methods have empty defaults.
pub trait Progress: Sync {
    /// A phase starts; `total` steps (0 = unknown).
    fn begin(&self, _phase: &str, _total: u64) {}
    fn advance(&self, _steps: u64) {}
    /// A status line within the phase.
    fn message(&self, _message: &str) {}
    fn end(&self) {}
    /// Whether the caller wants the computation stopped; polled between iterations and
    /// inside long passes (well within a second), which then return [`Cancelled`].
    fn cancelled(&self) -> bool {
        false
    }
}

/// A computation stopped because its [`Progress`] asked to cancel.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Cancelled;

impl From<Cancelled> for TransformError {
    fn from(_: Cancelled) -> TransformError {
        TransformError::Cancelled
    }
}

/// Reports nothing.
pub struct NoProgress;

impl Progress for NoProgress {}

/// Which clustering algorithm.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Algorithm {
    /// Merged points, split seeding, k-d tree + Hamerly bounds (the default).
    #[default]
    Fast,
    /// The benchmark baseline: Lloyd on every voxel, brute force, Forgy seeding.
    PlainLloyd,
}

/// Default budget of merged points (2 Mi: 1.5 GB peak RSS on 25 M voxels of three modalities).
pub const DEFAULT_MAX_POINTS: usize = 1 << 21;
/// Default voxel passes that move centres after an adaptive merge (the last voxel assignment
/// always runs). 0: on the noisy benchmark set two passes lowered the NAE by 0.4 % (0.00699 →
/// 0.00696) for a third more CPU time (`BENCHMARKS.md`).
pub const DEFAULT_REFINE_PASSES: usize = 0;
/// Default Lloyd iterations on the merged points after their coreset.
pub const DEFAULT_FINE_ITERATIONS: usize = 8;
/// A coreset is clustered first when the merged points are more than twice as many as this
/// many per cluster (at K = 4096: 262 144 coreset cells).
pub const CORESET_POINTS_PER_CLUSTER: usize = 64;
/// ... and at least this many cells.
pub const CORESET_MIN_POINTS: usize = 1 << 17;

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TransformOptions {
    pub target: ClusterTarget,
    pub weights: WeightOptions,
    pub seed: u64,
    /// Lloyd iterations after seeding, at most.
    pub max_iterations: usize,
    /// Relative objective improvement below which Lloyd stops.
    pub tolerance: f64,
    /// Bits per modality of the merge grid (fewer with many modalities, see
    /// [`quantize::effective_bits`]).
    pub quant_bits: u32,
    /// Store the per-voxel error volume.
    pub error_volume: bool,
    pub algorithm: Algorithm,
    /// Most merged points: where `quant_bits` gives more distinct vectors, a coarser grid is
    /// used (adaptive quantization) and the clustering ends with voxel passes.
    pub max_points: usize,
    /// Voxel passes that move centres after an adaptive (coarser) merge; a last pass assigns
    /// (also with 0).
    pub refine_passes: usize,
    /// Lloyd iterations on all merged points after clustering their coreset, at most.
    pub fine_iterations: usize,
    /// A coreset is clustered first only with at least this many cells
    /// ([`CORESET_MIN_POINTS`]; tests lower it).
    pub coreset_min_points: usize,
    /// Where the assignment searches run ([`gpu_kmeans`]): the CPU by default; `--device` of
    /// the CLI defaults to `auto`.
    pub device: ClusterDevice,
}

impl Default for TransformOptions {
    fn default() -> Self {
        TransformOptions {
            target: ClusterTarget::Clusters(4096),
            weights: WeightOptions::default(),
            seed: 0,
            max_iterations: 50,
            tolerance: 1e-4,
            quant_bits: quantize::DEFAULT_QUANT_BITS,
            error_volume: true,
            algorithm: Algorithm::Fast,
            max_points: DEFAULT_MAX_POINTS,
            refine_passes: DEFAULT_REFINE_PASSES,
            fine_iterations: DEFAULT_FINE_ITERATIONS,
            coreset_min_points: CORESET_MIN_POINTS,
            device: ClusterDevice::Cpu,
        }
    }
}

impl TransformOptions {
    pub fn validate(&self) -> Result<(), TransformError> {
        self.weights.validate()?;
        match self.target {
            ClusterTarget::Clusters(0) => {
                return Err(TransformError::InvalidParameter {
                    name: "k",
                    value: "0".into(),
                    reason: "at least one cluster".into(),
                });
            }
            ClusterTarget::Error(e) if !(e.is_finite() && e > 0.0) => {
                return Err(TransformError::InvalidParameter {
                    name: "target-error",
                    value: e.to_string(),
                    reason: "must be a positive number".into(),
                });
            }
            _ => {}
        }
        if !(1..=16).contains(&self.quant_bits) {
            return Err(TransformError::InvalidParameter {
                name: "quant-bits",
                value: self.quant_bits.to_string(),
                reason: "must be 1..=16".into(),
            });
        }
        if self.max_points == 0 {
            return Err(TransformError::InvalidParameter {
                name: "max-points",
                value: "0".into(),
                reason: "at least one point".into(),
            });
        }
        if !(self.tolerance.is_finite() && self.tolerance >= 0.0) {
            return Err(TransformError::InvalidParameter {
                name: "tolerance",
                value: self.tolerance.to_string(),
                reason: "must be a non-negative number".into(),
            });
        }
        Ok(())
    }
}

/// Error figures of one modality.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ModalityError {
    pub name: String,
    /// Mean `|original − clustered|` over voxels.
    pub nae: f64,
    /// `Σ w |original − clustered| / Σ w` over voxels.
    pub weighted_nae: f64,
}

/// Normalized absolute errors of a clustering against its original.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ErrorReport {
    /// Mean `|original − clustered|` over voxels and modalities.
    pub nae: f64,
    /// `Σ w |original − clustered| / Σ w` over voxels and modalities.
    pub weighted_nae: f64,
    pub modalities: Vec<ModalityError>,
    /// Largest per-voxel RMS error over modalities.
    pub max_voxel_rms: f64,
}

/// Seconds per phase.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct PhaseSeconds {
    pub weights: f64,
    pub merge: f64,
    /// All of the clustering: `coreset` and `refine` are parts of it.
    pub cluster: f64,
    /// Clustering the coreset (seeding and most iterations).
    pub coreset: f64,
    /// The voxel passes.
    pub refine: f64,
    pub finalize: f64,
}

/// What a transform did.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TransformReport {
    pub clusters: usize,
    pub target: ClusterTarget,
    pub algorithm: Algorithm,
    /// Where it clustered: `cpu`, or `gpu: <adapter>`.
    pub device: String,
    pub voxels: usize,
    pub modalities: usize,
    /// Distinct quantized vectors at the requested bits; equal to `voxels` for plain Lloyd.
    pub distinct_vectors: usize,
    /// Bits per modality of the merge actually used (fewer than requested where the distinct
    /// vectors exceeded `max_points`), and the merged points there.
    pub quant_bits: u32,
    pub merged_points: usize,
    /// Points of the coreset clustered first (0: none).
    pub coreset_points: usize,
    /// The voxel refinement, where it ran.
    pub refine: Option<refine::RefineReport>,
    pub iterations: usize,
    pub split_rounds: usize,
    pub voxels_per_cluster: f64,
    pub nae: f64,
    pub weighted_nae: f64,
    pub per_modality: Vec<ModalityError>,
    /// Tree searches, and point visits that the bounds made unnecessary.
    pub searches: u64,
    pub skipped: u64,
    /// Wall seconds per phase (on a loaded machine they say little).
    pub seconds: PhaseSeconds,
    /// CPU seconds (user + system, all threads) per phase ([`stopwatch`]).
    pub cpu_seconds: PhaseSeconds,
}

fn validate_volume(volume: &ResampledVolume) -> Result<(), TransformError> {
    let n = volume.channels.len();
    if n == 0 {
        return Err(TransformError::NoModalities);
    }
    if n > MAX_MODALITIES {
        return Err(TransformError::TooManyModalities { count: n, limit: MAX_MODALITIES });
    }
    let dims = volume.grid.dims;
    let voxels = dims.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
    let voxels = match voxels {
        Some(0) => return Err(TransformError::EmptyGrid { dims }),
        Some(v) if v <= u32::MAX as usize => v,
        _ => {
            let v = dims.iter().map(|&d| d as u64).fold(1u64, u64::saturating_mul);
            return Err(TransformError::TooManyVoxels { voxels: v, limit: u32::MAX as u64 });
        }
    };
    for c in &volume.channels {
        if c.data.len() != voxels {
            return Err(TransformError::ChannelLength {
                name: c.name.clone(),
                len: c.data.len(),
                expected: voxels,
            });
        }
        if let Some(v) = c.data.par_iter().position_first(|x| !x.is_finite()) {
            return Err(TransformError::NonFinite { name: c.name.clone(), voxel: v });
        }
    }
    Ok(())
}

/// The default K of an on-the-fly transform (the deferred renderer on data that has no
/// `.mmvi`): one cluster per 128 voxels (the paper's error figure of 0.0032 is at 134 voxels
/// per cluster), in 256..=65536 (16-bit IDs).
pub fn default_clusters(voxels: usize) -> usize {
    (voxels / 128).clamp(256, 65536)
}

/// Transforms `volume` for the deferred renderer with the default options and `clusters`
/// clusters ([`default_clusters`] when `None`): what `mmvi render --algorithm deferred` and
/// the service do with data that comes without a `.mmvi`.
pub fn cluster_for_rendering(
    volume: &ResampledVolume,
    clusters: Option<usize>,
) -> Result<(ClusteredVolume, TransformReport), TransformError> {
    let k = clusters.unwrap_or_else(|| default_clusters(volume.grid.voxel_count()));
    let options = TransformOptions { target: ClusterTarget::Clusters(k), ..Default::default() };
    transform(volume, &options, &NoProgress)
}

/// Stage 1: weights, merge, cluster, and the clustered volume with its error report. The
/// clustering runs where `options.device` says ([`GpuAssigner::open`]: `gpu` without an
/// adapter is an error, `auto` then falls back to the CPU).
pub fn transform(
    volume: &ResampledVolume,
    options: &TransformOptions,
    progress: &dyn Progress,
) -> Result<(ClusteredVolume, TransformReport), TransformError> {
    options.validate()?;
    let gpu = match options.algorithm {
        Algorithm::Fast => GpuAssigner::open(options.device)?,
        Algorithm::PlainLloyd => None,
    };
    transform_on(volume, options, progress, gpu.as_ref())
}

/// [`transform`] with the assignment searches on `gpu` where given (`options.device` is then
/// not looked at), else on the CPU. The plain Lloyd baseline always runs on the CPU.
pub fn transform_on(
    volume: &ResampledVolume,
    options: &TransformOptions,
    progress: &dyn Progress,
    gpu: Option<&GpuAssigner>,
) -> Result<(ClusteredVolume, TransformReport), TransformError> {
    options.validate()?;
    validate_volume(volume)?;
    let gpu = gpu.filter(|_| options.algorithm == Algorithm::Fast);
    let device = gpu.map_or_else(|| "cpu".to_string(), GpuAssigner::describe);
    let n = volume.channels.len();
    let voxels = volume.grid.voxel_count();
    let mut seconds = PhaseSeconds::default();
    let mut cpu = PhaseSeconds::default();

    let t = Stopwatch::start();
    let steps = n as u64 * (options.weights.scheme.occlusion as u64 + options.weights.scheme.boundary as u64);
    progress.begin("weights", steps);
    let weights = weights::compute_weights(volume, &options.weights, &|| progress.advance(1))?;
    progress.end();
    (seconds.weights, cpu.weights) = (t.wall(), t.cpu());

    let mut scale = ScaleReport::default();
    let (centres, ids, distinct, bits, iterations, rounds, searches, skipped) = match options.algorithm {
        Algorithm::Fast => {
            let t = Stopwatch::start();
            progress.begin("merge", 0);
            let merged = quantize::merge_bounded(volume, &weights, options.quant_bits, options.max_points)?;
            progress.end();
            (seconds.merge, cpu.merge) = (t.wall(), t.cpu());
            progress.message(&format!(
                "{} distinct vectors at {} bits, {} points at {} bits",
                merged.distinct_at_requested,
                merged.requested_bits,
                merged.points.len(),
                merged.bits
            ));
            if progress.cancelled() {
                return Err(TransformError::Cancelled);
            }
            let t = Stopwatch::start();
            let c =
                cluster_merged(volume, &weights, &merged, options, progress, gpu, &mut seconds, &mut cpu)?;
            (seconds.cluster, cpu.cluster) = (t.wall(), t.cpu());
            scale = c.scale;
            (
                c.centres,
                c.ids,
                merged.distinct_at_requested,
                merged.bits,
                c.iterations,
                c.split_rounds,
                c.searches,
                c.skipped,
            )
        }
        Algorithm::PlainLloyd => {
            let t = Stopwatch::start();
            let k = match options.target {
                ClusterTarget::Clusters(k) => k,
                ClusterTarget::Error(_) => {
                    return Err(TransformError::InvalidParameter {
                        name: "target-error",
                        value: "with --plain-lloyd".into(),
                        reason: "the plain Lloyd baseline needs -k".into(),
                    });
                }
            };
            let r = kmeans::plain_lloyd(
                volume,
                &weights,
                k,
                options.seed,
                options.max_iterations,
                options.tolerance,
                progress,
            );
            (seconds.cluster, cpu.cluster) = (t.wall(), t.cpu());
            let (centres, ids) = compact(r.centres, r.ids, n);
            (centres, ids, voxels, 0, r.iterations, 0, 0, 0)
        }
    };

    if progress.cancelled() {
        return Err(TransformError::Cancelled);
    }
    let t = Stopwatch::start();
    progress.begin("finalize", 0);
    let k = centres.len() / n;
    let table =
        ClusterTable { modalities: n, rows: centres.iter().map(|&c| clustered::to_unorm16(c)).collect() };
    let errors = error_report(volume, &table, &ids, &weights);
    let error = options.error_volume.then(|| error_volume(volume, &table, &ids, errors.max_voxel_rms as f32));
    let report = TransformReport {
        clusters: k,
        target: options.target,
        algorithm: options.algorithm,
        device: device.clone(),
        voxels,
        modalities: n,
        distinct_vectors: distinct,
        quant_bits: bits,
        merged_points: scale.merged_points,
        coreset_points: scale.coreset_points,
        refine: scale.refine.clone(),
        iterations,
        split_rounds: rounds,
        voxels_per_cluster: voxels as f64 / k.max(1) as f64,
        nae: errors.nae,
        weighted_nae: errors.weighted_nae,
        per_modality: errors.modalities.clone(),
        searches,
        skipped,
        seconds: PhaseSeconds::default(),
        cpu_seconds: PhaseSeconds::default(),
    };
    let provenance = serde_json::json!({
        "generator": format!("mmvi {}", env!("CARGO_PKG_VERSION")),
        "algorithm": options.algorithm,
        "device": device,
        "target": options.target,
        "weights": options.weights.scheme.to_string(),
        "occlusion_radius": options.weights.occlusion_radius,
        "occlusion_delta": options.weights.occlusion_delta,
        "boundary_percentile": options.weights.boundary_percentile,
        "min_weight": options.weights.min_weight,
        "user_weights": options.weights.user.iter().map(|(n, w)| (n.clone(), serde_json::json!(w))).collect::<serde_json::Map<_, _>>(),
        "seed": options.seed,
        "quant_bits": bits,
        "distinct_vectors": distinct,
        "merged_points": scale.merged_points,
        "coreset_points": scale.coreset_points,
        "refine_passes": scale.refine.as_ref().map(|r| r.passes),
        "iterations": iterations,
        "nae": errors.nae,
        "weighted_nae": errors.weighted_nae,
    });
    let clustered = ClusteredVolume {
        name: volume.name.clone(),
        grid: volume.grid.clone(),
        modalities: volume.channels.iter().map(ModalityInfo::of_channel).collect(),
        ids: ClusterIds::from_u32(ids, k as u64),
        table,
        error,
        provenance,
    };
    progress.end();
    (seconds.finalize, cpu.finalize) = (t.wall(), t.cpu());
    Ok((clustered, TransformReport { seconds, cpu_seconds: cpu, ..report }))
}

#[derive(Default)]
struct ScaleReport {
    merged_points: usize,
    coreset_points: usize,
    refine: Option<refine::RefineReport>,
}

struct Clustering {
    centres: Vec<f32>,
    ids: Vec<u32>,
    iterations: usize,
    split_rounds: usize,
    searches: u64,
    skipped: u64,
    scale: ScaleReport,
}

/// Clusters the merged points, at scale:
/// 1. where there are many more points than K needs (more than twice
///    [`CORESET_POINTS_PER_CLUSTER`] × K), a weighted coreset (the points merged again on the
///    finest grid with at most that many cells) gets the seeding and most iterations;
/// 2. Lloyd on all points from the coreset's centres (at most `fine_iterations`), else the
///    whole clustering on the points as before;
/// 3. where the merge was coarser than asked (adaptive quantization), `refine_passes` voxel
///    passes and a last voxel assignment ([`refine`]), else each voxel takes its point's cluster.
///
/// With `gpu`, every assignment search of steps 1–3 runs there ([`gpu_kmeans`]).
#[allow(clippy::too_many_arguments)] // the phase timers, passed on
fn cluster_merged(
    volume: &ResampledVolume,
    weights: &Weights,
    merged: &quantize::Merged,
    options: &TransformOptions,
    progress: &dyn Progress,
    gpu: Option<&GpuAssigner>,
    seconds: &mut PhaseSeconds,
    cpu: &mut PhaseSeconds,
) -> Result<Clustering, TransformError> {
    let n = volume.channels.len();
    let labels: Vec<bool> = volume.channels.iter().map(|c| c.labels).collect();
    let points = &merged.points;
    let mut scale = ScaleReport { merged_points: points.len(), ..Default::default() };
    let mut kopts = KMeansOptions {
        target: options.target,
        max_iterations: options.max_iterations,
        tolerance: options.tolerance,
        seed: options.seed,
        labels: labels.clone(),
        ..KMeansOptions::default()
    };
    let (mut iterations, mut split_rounds, mut searches, mut skipped) = (0, 0, 0, 0);
    if let ClusterTarget::Clusters(k) = options.target {
        let cells = k.saturating_mul(CORESET_POINTS_PER_CLUSTER).max(options.coreset_min_points);
        if points.len() > cells.saturating_mul(2)
            && let Some(b) = quantize::bits_for_cells(points, merged.bits, cells)
        {
            let t = Stopwatch::start();
            let (core, _) = quantize::coarsen(points, b);
            scale.coreset_points = core.len();
            progress.message(&format!("coreset: {} points at {b} bits", core.len()));
            let r = kmeans::weighted_kmeans_on(&core, &kopts, progress, gpu)?;
            iterations += r.iterations;
            split_rounds = r.split_rounds;
            searches += r.searches;
            skipped += r.skipped;
            (seconds.coreset, cpu.coreset) = (t.wall(), t.cpu());
            kopts.initial_centres = Some(r.centres);
            kopts.max_iterations = options.fine_iterations;
        }
    }
    let r = kmeans::weighted_kmeans_on(points, &kopts, progress, gpu)?;
    iterations += r.iterations;
    split_rounds = split_rounds.max(r.split_rounds);
    searches += r.searches;
    skipped += r.skipped;
    let (centres, ids) = if merged.bits < merged.requested_bits && r.clusters(n) > 0 {
        let t = Stopwatch::start();
        let (centres, ids, report) = refine::refine(
            volume,
            weights,
            merged,
            r.centres,
            &labels,
            options.refine_passes,
            progress,
            gpu,
        )?;
        searches += report.searched;
        skipped += report.skipped;
        iterations += report.passes;
        scale.refine = Some(report);
        let out = compact(centres, ids, n);
        (seconds.refine, cpu.refine) = (t.wall(), t.cpu());
        out
    } else {
        let ids = merged.point_of_voxel.par_iter().map(|&p| r.assignment[p as usize]).collect();
        (r.centres, ids)
    };
    Ok(Clustering { centres, ids, iterations, split_rounds, searches, skipped, scale })
}

/// Drops clusters without voxels and renumbers in order.
fn compact(centres: Vec<f32>, ids: Vec<u32>, n: usize) -> (Vec<f32>, Vec<u32>) {
    let k = centres.len() / n;
    let mut used = vec![false; k];
    for &i in &ids {
        used[i as usize] = true;
    }
    let mut remap = vec![0u32; k];
    let mut out = Vec::new();
    for c in 0..k {
        if used[c] {
            remap[c] = (out.len() / n) as u32;
            out.extend_from_slice(&centres[c * n..(c + 1) * n]);
        }
    }
    let ids = ids.into_par_iter().map(|i| remap[i as usize]).collect();
    (out, ids)
}

const VOXEL_CHUNK: usize = 1 << 16;

/// NAE (unweighted and weighted, overall and per modality) of the table values `table[ids]`
/// against `volume`. Sums are taken per fixed chunk and added in order (deterministic).
pub fn error_report(
    volume: &ResampledVolume,
    table: &ClusterTable,
    ids: &[u32],
    weights: &Weights,
) -> ErrorReport {
    let n = volume.channels.len();
    let voxels = ids.len();
    struct Partial {
        abs: Vec<f64>,
        wabs: Vec<f64>,
        w: Vec<f64>,
        max_rms: f32,
    }
    let parts: Vec<Partial> = ids
        .par_chunks(VOXEL_CHUNK)
        .enumerate()
        .map(|(ci, chunk)| {
            let (mut abs, mut wabs, mut w) = (vec![0f64; n], vec![0f64; n], vec![0f64; n]);
            let mut max_rms = 0f32;
            for (j, &id) in chunk.iter().enumerate() {
                let v = ci * VOXEL_CHUNK + j;
                let row = table.row(id as usize);
                let mut sq = 0f32;
                for i in 0..n {
                    let e = (volume.channels[i].data[v] - clustered::unorm16(row[i])).abs();
                    let wi = weights.get(i, v);
                    abs[i] += e as f64;
                    wabs[i] += (wi * e) as f64;
                    w[i] += wi as f64;
                    sq += e * e;
                }
                max_rms = max_rms.max((sq / n as f32).sqrt());
            }
            Partial { abs, wabs, w, max_rms }
        })
        .collect();
    let (mut abs, mut wabs, mut w) = (vec![0f64; n], vec![0f64; n], vec![0f64; n]);
    let mut max_rms = 0f32;
    for part in parts {
        for i in 0..n {
            abs[i] += part.abs[i];
            wabs[i] += part.wabs[i];
            w[i] += part.w[i];
        }
        max_rms = max_rms.max(part.max_rms);
    }
    let div = |a: f64, b: f64| if b > 0.0 { a / b } else { 0.0 };
    ErrorReport {
        nae: div(abs.iter().sum(), (voxels * n) as f64),
        weighted_nae: div(wabs.iter().sum(), w.iter().sum()),
        modalities: (0..n)
            .map(|i| ModalityError {
                name: volume.channels[i].name.clone(),
                nae: div(abs[i], voxels as f64),
                weighted_nae: div(wabs[i], w[i]),
            })
            .collect(),
        max_voxel_rms: max_rms as f64,
    }
}

/// The per-voxel RMS error, quantized to u8 over `[0, scale]`.
fn error_volume(volume: &ResampledVolume, table: &ClusterTable, ids: &[u32], scale: f32) -> ErrorVolume {
    let n = volume.channels.len();
    let data = (0..ids.len())
        .into_par_iter()
        .map(|v| {
            if scale <= 0.0 {
                return 0;
            }
            let row = table.row(ids[v] as usize);
            let sq: f32 = (0..n)
                .map(|i| {
                    let e = volume.channels[i].data[v] - clustered::unorm16(row[i]);
                    e * e
                })
                .sum();
            ((sq / n as f32).sqrt() / scale * 255.0).round().clamp(0.0, 255.0) as u8
        })
        .collect();
    ErrorVolume { scale, data }
}

#[cfg(test)]
mod tests;
