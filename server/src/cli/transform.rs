//! `mmvi transform`: stage 1, from modalities to a `.mmvi` file.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Duration;

use anyhow::{Context, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use rayon::prelude::*;
use serde_json::json;

use super::source::SourceArgs;
use crate::transform::{
    self, Algorithm, ClusterTarget, Progress, TransformOptions, WeightOptions, WeightScheme,
    stopwatch::Stopwatch, synthetic, weights,
};

#[derive(Debug, Args)]
pub struct TransformArgs {
    #[command(flatten)]
    pub source: Box<SourceArgs>,
    /// Instead of reading data, generate a synthetic Hurricane-like set of WxHxD voxels and
    /// 3 modalities (cloud, precip, terrain); for benchmarks.
    #[arg(long, value_name = "WxHxD", conflicts_with_all = ["demo", "manifest", "files"])]
    pub synthetic: Option<String>,
    /// With --synthetic: white noise of ± this amplitude on every voxel and modality.
    #[arg(long, default_value_t = 0.0, requires = "synthetic")]
    pub synthetic_noise: f32,
    /// With --synthetic: Gaussian measurement noise of standard deviation σ (in units of the
    /// fields' [0, 1] range), not clamped, like float simulation or instrument output
    /// (clamped to [0, 1] when transformed directly; written as is by --export-synthetic).
    #[arg(long, value_name = "SIGMA", requires = "synthetic", conflicts_with = "synthetic_noise")]
    pub noise: Option<f32>,
    /// With --synthetic: voxel size in millimetres.
    #[arg(long, value_name = "MM", default_value_t = 1.0, requires = "synthetic")]
    pub synthetic_spacing: f32,
    /// With --synthetic: write the set as float32 NRRD files (one per field) plus
    /// `manifest.toml` into DIR and stop (no transform, no -o needed).
    #[arg(long, value_name = "DIR", requires = "synthetic")]
    pub export_synthetic: Option<PathBuf>,
    /// Number of clusters K (default 4096 unless --target-error is given).
    #[arg(short = 'k', long = "clusters", value_name = "K", conflicts_with = "target_error")]
    pub clusters: Option<usize>,
    /// Grow K until the mean weighted absolute error is below E (normalized units).
    #[arg(long, value_name = "E")]
    pub target_error: Option<f64>,
    /// Weight schemes: none, occlusion, boundary or occlusion,boundary (their product).
    #[arg(long, default_value = "none", value_parser = parse_scheme)]
    pub weights: WeightScheme,
    /// Per-modality factors, e.g. `T1=2,CT=0.5` (by modality name).
    #[arg(long, value_name = "NAME=F,...")]
    pub user_weights: Option<String>,
    /// Half-side of the occlusion neighbourhood cube, in voxels.
    #[arg(long, default_value_t = weights::DEFAULT_OCCLUSION_RADIUS)]
    pub occlusion_radius: usize,
    /// Half-width δ of the occlusion intensity window (normalized units).
    #[arg(long, default_value_t = weights::DEFAULT_OCCLUSION_DELTA)]
    pub occlusion_delta: f32,
    /// Floor of the occlusion × boundary weight.
    #[arg(long, default_value_t = weights::DEFAULT_MIN_WEIGHT)]
    pub min_weight: f32,
    /// Seed (split tie-breaking, plain-Lloyd seeding, synthetic data).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Lloyd iterations after seeding, at most.
    #[arg(long, default_value_t = 50)]
    pub max_iterations: usize,
    /// Stop Lloyd when the objective improves by less than this fraction in an iteration.
    #[arg(long, default_value_t = 1e-4)]
    pub tolerance: f64,
    /// Bits per modality of the merge grid.
    #[arg(long, default_value_t = transform::quantize::DEFAULT_QUANT_BITS)]
    pub quant_bits: u32,
    /// Most merged points (distinct vectors): beyond it the merge uses fewer bits per
    /// modality (adaptive quantization) and voxel passes end the clustering.
    #[arg(long, value_name = "N", default_value_t = transform::DEFAULT_MAX_POINTS)]
    pub max_points: usize,
    /// Voxel passes that move centres after an adaptive merge (every voxel is then assigned to
    /// its nearest centre, also with 0).
    #[arg(long, value_name = "N", default_value_t = transform::DEFAULT_REFINE_PASSES)]
    pub refine_passes: usize,
    /// Lloyd iterations on all merged points after clustering their coreset, at most.
    #[arg(long, value_name = "N", default_value_t = transform::DEFAULT_FINE_ITERATIONS)]
    pub fine_iterations: usize,
    /// Cluster a coreset first only where it has at least N cells (a huge N turns the coreset
    /// off: with a huge --max-points too, the clustering of every merged point as before).
    #[arg(long, value_name = "N", default_value_t = transform::CORESET_MIN_POINTS)]
    pub coreset_min_points: usize,
    /// Do not store the per-voxel error volume.
    #[arg(long)]
    pub no_error_volume: bool,
    /// Benchmark baseline: plain Lloyd on every voxel, brute-force assignment (slow).
    #[arg(long)]
    pub plain_lloyd: bool,
    /// Where the clustering's assignment searches run: cpu, gpu (the adapter MMVI_ADAPTER
    /// names, else the best one; software adapters such as lavapipe included) or auto (the GPU
    /// only on a hardware adapter, else the CPU).
    #[arg(long, value_name = "cpu|gpu|auto", default_value = "auto", value_parser = parse_device)]
    pub device: transform::ClusterDevice,
    /// Output file (.mmvi).
    #[arg(short = 'o', long, value_name = "OUT.mmvi", required_unless_present = "export_synthetic")]
    pub output: Option<PathBuf>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

fn parse_device(s: &str) -> Result<transform::ClusterDevice, String> {
    s.parse()
}

fn parse_scheme(s: &str) -> Result<WeightScheme, String> {
    s.parse().map_err(|e: transform::TransformError| e.to_string())
}

/// Progress bars on stderr, one per phase; hidden when stderr is not a terminal.
struct Bars {
    current: Mutex<Option<ProgressBar>>,
    visible: bool,
}

impl Bars {
    fn new() -> Bars {
        Bars { current: Mutex::new(None), visible: std::io::stderr().is_terminal() }
    }

    fn start(&self, phase: &str, total: u64) {
        let bar = if total > 0 { ProgressBar::new(total) } else { ProgressBar::new_spinner() };
        bar.set_draw_target(if self.visible {
            ProgressDrawTarget::stderr()
        } else {
            ProgressDrawTarget::hidden()
        });
        let style = if total > 0 {
            ProgressStyle::with_template("{prefix:>9.bold} [{bar:30}] {pos}/{len} {elapsed} {msg}")
        } else {
            ProgressStyle::with_template("{prefix:>9.bold} {spinner} {elapsed} {msg}")
        };
        if let Ok(style) = style {
            bar.set_style(style.progress_chars("=> "));
        }
        bar.set_prefix(phase.to_string());
        bar.enable_steady_tick(Duration::from_millis(120));
        if let Ok(mut c) = self.current.lock() {
            if let Some(old) = c.take() {
                old.abandon();
            }
            *c = Some(bar);
        }
    }

    fn with(&self, f: impl FnOnce(&ProgressBar)) {
        if let Ok(c) = self.current.lock()
            && let Some(b) = c.as_ref()
        {
            f(b);
        }
    }

    /// Leaves the bar where the phase stopped (`finish()` would jump to the end, and Lloyd
    /// usually converges before its iteration limit).
    fn finish(&self) {
        if let Ok(mut c) = self.current.lock()
            && let Some(b) = c.take()
        {
            b.abandon();
        }
    }
}

impl Progress for Bars {
    fn begin(&self, phase: &str, total: u64) {
        self.start(phase, total);
    }

    fn advance(&self, steps: u64) {
        self.with(|b| b.inc(steps));
    }

    fn message(&self, message: &str) {
        self.with(|b| b.set_message(message.to_string()));
    }

    fn end(&self) {
        self.finish();
    }
}

pub fn run(args: TransformArgs) -> anyhow::Result<()> {
    let t_total = Stopwatch::start();
    let bars = Bars::new();
    let target = match (args.clusters, args.target_error) {
        (Some(k), None) => ClusterTarget::Clusters(k),
        (None, Some(e)) => ClusterTarget::Error(e),
        (None, None) => ClusterTarget::Clusters(4096),
        (Some(_), Some(_)) => bail!("give either -k or --target-error, not both"),
    };
    let user = match &args.user_weights {
        Some(s) => transform::weights::parse_user_weights(s)?,
        None => Vec::new(),
    };
    let options = TransformOptions {
        target,
        weights: WeightOptions {
            scheme: args.weights,
            occlusion_radius: args.occlusion_radius,
            occlusion_delta: args.occlusion_delta,
            min_weight: args.min_weight,
            user,
            ..WeightOptions::default()
        },
        seed: args.seed,
        max_iterations: args.max_iterations,
        tolerance: args.tolerance,
        quant_bits: args.quant_bits,
        error_volume: !args.no_error_volume,
        algorithm: if args.plain_lloyd { Algorithm::PlainLloyd } else { Algorithm::Fast },
        max_points: args.max_points,
        refine_passes: args.refine_passes,
        fine_iterations: args.fine_iterations,
        coreset_min_points: args.coreset_min_points,
        device: args.device,
    };
    options.validate()?;

    let t = Stopwatch::start();
    bars.start("load", 0);
    let (volume, label_names) = match &args.synthetic {
        Some(d) => {
            let dims = synthetic::parse_dims(d)
                .with_context(|| format!("--synthetic {d}: expected WxHxD, e.g. 500x500x100"))?;
            let voxels = dims.iter().try_fold(1u64, |a, &d| a.checked_mul(d as u64));
            if voxels.is_none_or(|v| v > args.source.max_voxels) {
                bail!("--synthetic {d}: more voxels than --max-voxels {}", args.source.max_voxels);
            }
            if !(args.synthetic_noise.is_finite() && (0.0..=1.0).contains(&args.synthetic_noise)) {
                bail!("--synthetic-noise {}: must be in [0, 1]", args.synthetic_noise);
            }
            if !(args.synthetic_spacing.is_finite() && args.synthetic_spacing > 0.0) {
                bail!("--synthetic-spacing {}: must be a positive number of mm", args.synthetic_spacing);
            }
            let mut v = match args.noise {
                Some(sigma) => {
                    if !(sigma.is_finite() && (0.0..=1.0).contains(&sigma)) {
                        bail!("--noise {sigma}: must be in [0, 1]");
                    }
                    synthetic::measured_hurricane(dims, args.seed, sigma, args.synthetic_spacing)
                }
                None if args.synthetic_noise > 0.0 => {
                    synthetic::noisy_hurricane(dims, args.seed, args.synthetic_noise)
                }
                None => synthetic::hurricane(dims, args.seed),
            };
            v.grid.spacing = [args.synthetic_spacing as f64; 3];
            if let Some(dir) = &args.export_synthetic {
                return export_synthetic(&v, dir);
            }
            for c in &mut v.channels {
                c.data.par_iter_mut().for_each(|x| *x = x.clamp(0.0, 1.0));
                c.value_range = [0.0, 1.0];
            }
            (v, Vec::new())
        }
        None => args.source.load_resampled_with_label_names()?,
    };
    bars.finish();
    let (load_s, load_cpu) = (t.wall(), t.cpu());

    let Some(output) = args.output.as_ref() else {
        bail!("-o OUT.mmvi is required");
    };
    let (mut clustered, report) = transform::transform(&volume, &options, &bars).context("transform")?;
    clustered.set_label_names(&label_names);

    let t = Stopwatch::start();
    bars.start("write", 0);
    clustered.save(output).with_context(|| format!("writing {}", output.display()))?;
    bars.finish();
    let (write_s, write_cpu) = (t.wall(), t.cpu());
    let file_bytes = std::fs::metadata(output).with_context(|| format!("{}", output.display()))?.len();
    let original = volume.resampled_bytes_u16();
    let ratio = original as f64 / file_bytes.max(1) as f64;
    let s = &report.seconds;
    let total_s = t_total.wall();
    let c = &report.cpu_seconds;

    if args.json {
        let out = json!({
            "output": output,
            "clusters": report.clusters,
            "nae": report.nae,
            "weighted_nae": report.weighted_nae,
            "compression_ratio": ratio,
            "seconds": {
                "load": load_s, "weights": s.weights, "merge": s.merge, "cluster": s.cluster,
                "coreset": s.coreset, "refine": s.refine,
                "finalize": s.finalize, "write": write_s, "total": total_s,
            },
            "cpu_seconds": {
                "load": load_cpu, "weights": c.weights, "merge": c.merge, "cluster": c.cluster,
                "coreset": c.coreset, "refine": c.refine,
                "finalize": c.finalize, "write": write_cpu, "total": t_total.cpu(),
            },
            "target": report.target,
            "algorithm": report.algorithm,
            "device": report.device,
            "weights": options.weights.scheme.to_string(),
            "voxels": report.voxels,
            "dims": volume.grid.dims,
            "modalities": report.modalities,
            "distinct_vectors": report.distinct_vectors,
            "quant_bits": report.quant_bits,
            "merged_points": report.merged_points,
            "coreset_points": report.coreset_points,
            "refine": report.refine,
            "iterations": report.iterations,
            "split_rounds": report.split_rounds,
            "voxels_per_cluster": report.voxels_per_cluster,
            "per_modality": report.per_modality,
            "original_bytes": original,
            "file_bytes": file_bytes,
            "searches": report.searches,
            "skipped": report.skipped,
            "threads": rayon::current_num_threads(),
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    let names: Vec<&str> = volume.channels.iter().map(|c| c.name.as_str()).collect();
    let [x, y, z] = volume.grid.dims;
    println!(
        "{}: {} modalities ({}) on {x}×{y}×{z} = {} voxels",
        volume.name,
        names.len(),
        names.join(", "),
        report.voxels
    );
    println!("weights: {}", describe_weights(&options.weights));
    if report.algorithm == Algorithm::PlainLloyd {
        println!("algorithm: plain Lloyd (every voxel, brute force)");
    } else {
        println!(
            "distinct vectors: {} ({} bits per modality); merged points: {} at {} bits{}",
            report.distinct_vectors,
            options.quant_bits,
            report.merged_points,
            report.quant_bits,
            if report.coreset_points > 0 {
                format!(", coreset {}", report.coreset_points)
            } else {
                String::new()
            }
        );
    }
    println!(
        "clusters: {} ({:.1} voxels per cluster), {} iterations, {} split rounds, on {}",
        report.clusters, report.voxels_per_cluster, report.iterations, report.split_rounds, report.device
    );
    let per: Vec<String> = report.per_modality.iter().map(|m| format!("{} {:.5}", m.name, m.nae)).collect();
    println!("NAE: {:.5} ({}), weighted NAE: {:.5}", report.nae, per.join(", "), report.weighted_nae);
    println!("compression: {ratio:.2}× ({} → {})", human(original), human(file_bytes));
    println!(
        "seconds: load {load_s:.2}, weights {:.2}, merge {:.2}, cluster {:.2}, finalize {:.2}, write {write_s:.2}, total {total_s:.2}",
        s.weights, s.merge, s.cluster, s.finalize
    );
    println!("wrote {}", output.display());
    Ok(())
}

/// Writes the synthetic set as `DIR/<field>.nrrd` (float32, gzip) and `DIR/manifest.toml`.
fn export_synthetic(v: &crate::volume::ResampledVolume, dir: &Path) -> anyhow::Result<()> {
    use crate::volume::manifest::{ManifestEntry, write_manifest};
    use crate::volume::nrrd::write_nrrd;
    std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create the folder", dir.display()))?;
    let volume = synthetic::to_modalities(v);
    let mut entries = Vec::new();
    for m in &volume.modalities {
        let file = format!("{}.nrrd", m.name);
        let path = dir.join(&file);
        write_nrrd(&path, m).with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {}", path.display());
        entries.push(ManifestEntry {
            name: m.name.clone(),
            path: PathBuf::from(file),
            labels: false,
            ..Default::default()
        });
    }
    let manifest = dir.join("manifest.toml");
    write_manifest(&manifest, &volume.name, &entries).context("writing the manifest")?;
    println!("wrote {}", manifest.display());
    Ok(())
}

fn describe_weights(w: &WeightOptions) -> String {
    let mut s = w.scheme.to_string();
    if w.scheme.occlusion {
        s += &format!(" (occlusion r = {} voxels, δ = {})", w.occlusion_radius, w.occlusion_delta);
    }
    if !w.scheme.is_none() {
        s += &format!(", floor {}", w.min_weight);
    }
    if !w.user.is_empty() {
        let u: Vec<String> = w.user.iter().map(|(n, f)| format!("{n}={f}")).collect();
        s += &format!(", user {}", u.join(","));
    }
    s
}

fn human(bytes: u64) -> String {
    let b = bytes as f64;
    if b >= 1e9 {
        format!("{:.2} GB", b / 1e9)
    } else if b >= 1e6 {
        format!("{:.1} MB", b / 1e6)
    } else if b >= 1e3 {
        format!("{:.1} kB", b / 1e3)
    } else {
        format!("{bytes} B")
    }
}

/// `mmvi info FILE.mmvi [--json]`: the header of a transformed file (for the info command),
/// then the whole file verified as loading verifies it (checksum, section lengths, IDs), read
/// as a stream. A file that fails is an error (exit status 2); `--json` still prints one
/// object, with `"verified": false` and the `"error"`.
pub fn print_mmvi_info(path: &Path, as_json: bool) -> anyhow::Result<()> {
    let context = || format!("reading {}", path.display());
    let info = match transform::describe(path) {
        Ok(i) => i,
        Err(e) => {
            if as_json {
                let out = serde_json::json!({ "path": path, "verified": false, "error": e.to_string() });
                println!("{}", serde_json::to_string_pretty(&out)?);
            }
            return Err(e).with_context(context);
        }
    };
    let verified = transform::file::verify(path);
    if as_json {
        let mut out = serde_json::to_value(&info)?;
        out["verified"] = verified.is_ok().into();
        match &verified {
            Ok(crc) => out["crc32"] = format!("{crc:08x}").into(),
            Err(e) => out["error"] = e.to_string().into(),
        }
        println!("{}", serde_json::to_string_pretty(&out)?);
        return verified.map(|_| ()).with_context(context);
    }
    let h = &info.header;
    let [x, y, z] = h.grid.dims;
    println!("{}: .mmvi version {}, {} bytes", path.display(), info.format_version, info.file_bytes);
    println!("  name: {}", h.name);
    println!(
        "  grid: {x}×{y}×{z} ({} voxels), spacing {:?}, origin {:?}",
        info.voxels, h.grid.spacing, h.grid.origin
    );
    println!("  clusters: {} ({}-bit IDs)", h.clusters, h.id_bytes * 8);
    for m in &h.modalities {
        println!(
            "  modality {}: window [{}, {}], range [{}, {}]{}{}, source {}",
            m.name,
            m.window[0],
            m.window[1],
            m.value_range[0],
            m.value_range[1],
            m.unit.as_ref().map(|u| format!(" {u}")).unwrap_or_default(),
            if m.labels { ", labels" } else { "" },
            m.source_type.name()
        );
    }
    match h.error_scale {
        Some(s) => println!("  error volume: yes (scale {s})"),
        None => println!("  error volume: no"),
    }
    println!("  compression ratio: {:.2}×", info.compression_ratio);
    for s in &info.sections {
        println!("  section {:?}: {} bytes at {}", s.tag, s.length, s.offset);
    }
    if !h.provenance.is_null() {
        println!("  provenance: {}", h.provenance);
    }
    match verified {
        Ok(crc) => {
            println!("  verified: checksum CRC-32 {crc:08x} matches, every section and ID checked");
            Ok(())
        }
        Err(e) => {
            println!("  verified: NO, {e}");
            Err(e).with_context(context)
        }
    }
}
