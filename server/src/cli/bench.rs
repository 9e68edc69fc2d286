//! `mmvi bench`: renders a camera orbit of N frames per configuration (image size ×
//! algorithm × number of lights) and prints a table in the layout of the paper's Table 1
//! (data set, modalities, sizes, cluster count, compression, image size, fps of standard and
//! deferred with 0/1/2 lights, plus reference), the ratios of docs/architecture.md ("Error and speed") and the share of
//! light rays skipped; `--nae-layers` adds the error against the reference for several
//! visibility layer counts (the paper's Fig. 9b). `--json` prints
//! `{"adapter": "...", "rows": [{"dataset", "image_size", "algorithm", "lights", "frame_ms", "fps", ...}], ...}`.
//! Every speed figure in BENCHMARKS.md comes from here.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::Args;
use serde::Serialize;
use serde_json::json;

use super::render::{cluster_on_the_fly, parse_algorithm, read_scene};
use super::source::SourceArgs;
use crate::render::backend::{AnyRenderer, BackendChoice, BackendKind};
use crate::render::deferred::{DeferredOptions, PassTime, VisClassification};
use crate::render::output::nae_rgba8;
use crate::render::scene::{Light, LightKind};
use crate::render::{Algorithm, GpuOptions, MAX_IMAGE_SIDE, Scene, VolumeHandle};
use crate::transform::ClusteredVolume;
use crate::volume::resample;

#[derive(Debug, Args)]
pub struct BenchArgs {
    #[command(flatten)]
    pub source: SourceArgs,
    /// A transformed volume (.mmvi).
    #[arg(long, conflicts_with_all = ["demo", "manifest", "files"])]
    pub volume: Option<PathBuf>,
    /// Image sizes (square), comma separated.
    #[arg(long, value_delimiter = ',', default_value = "256,512")]
    pub sizes: Vec<u32>,
    /// Numbers of lights, comma separated (0, 1 = a white directional light, 2 = plus a
    /// warm point light, more = further point lights around the volume).
    #[arg(long, value_delimiter = ',', default_value = "0,1,2")]
    pub lights: Vec<usize>,
    /// Light counts for `standard` (default: --lights; it ignores lights, Table 1 has 0).
    #[arg(long, value_delimiter = ',')]
    pub standard_lights: Option<Vec<usize>>,
    /// Light counts for `reference` (default: --lights; it is slow, 1 is what the ratio needs).
    #[arg(long, value_delimiter = ',')]
    pub reference_lights: Option<Vec<usize>>,
    /// Algorithms, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "standard,deferred,reference", value_parser = parse_algorithm)]
    pub algorithms: Vec<Algorithm>,
    /// Frames of the orbit per configuration (timed).
    #[arg(long, default_value_t = 8)]
    pub frames: u32,
    /// Frames for `reference` (default: --frames).
    #[arg(long)]
    pub reference_frames: Option<u32>,
    /// Untimed frames before each configuration (pipeline compilation, first upload).
    #[arg(long, default_value_t = 1)]
    pub warmup: u32,
    /// Base scene (camera distance, TFs, quality); the bench sets azimuth and lights.
    #[arg(long)]
    pub scene: Option<PathBuf>,
    /// Override quality.step_voxels.
    #[arg(long)]
    pub step_voxels: Option<f32>,
    /// Clusters of the on-the-fly transform for `deferred` (default: one per 128 voxels).
    #[arg(long, value_name = "K")]
    pub clusters: Option<usize>,
    /// Also measure the NAE of `deferred` (1 light, first orbit frame) against `reference`
    /// for these visibility layer counts, e.g. 7,15,31,63.
    #[arg(long, value_delimiter = ',')]
    pub nae_layers: Option<Vec<u32>>,
    /// Image size of the NAE measurement (default: the smallest of --sizes).
    #[arg(long)]
    pub nae_size: Option<u32>,
    /// Error-aware post-classification of `deferred` (DeferredOptions::error_aware_strength,
    /// 0 = off; needs a `.mmvi` with an error volume): its frames and its NAE rows.
    #[arg(long, value_name = "S", default_value_t = 0.0)]
    pub error_aware_strength: f32,
    /// How `deferred`'s visibility pass classifies its samples (`quality.vis_classification`
    /// of the bench scene): `pre` (the nearest voxel's fused row) or `post` (trilinear
    /// intensities, then the transfer functions; the default).
    #[arg(long, value_name = "pre|post", value_parser = parse_vis_classification)]
    pub vis_classification: Option<VisClassification>,
    /// `deferred`'s light step in view steps (DeferredOptions::light_step_factor, 0.25..=4).
    #[arg(long, value_name = "F")]
    pub light_step_factor: Option<f32>,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Renderer: auto (a hardware GPU, else the CPU backend), gpu, cpu.
    #[arg(long, env = "MMVI_BACKEND", default_value = "auto", value_parser = parse_backend)]
    pub backend: BackendChoice,
    /// Run every configuration on each of these backends in one run (e.g. `gpu,cpu`);
    /// overrides --backend. The rows carry `backend`.
    #[arg(long, value_delimiter = ',', value_parser = parse_backend)]
    pub backends: Option<Vec<BackendChoice>>,
}

pub fn parse_vis_classification(s: &str) -> Result<VisClassification, String> {
    match s {
        "pre" => Ok(VisClassification::Pre),
        "post" => Ok(VisClassification::Post),
        _ => Err(format!("`{s}` is not pre or post")),
    }
}

pub fn parse_backend(s: &str) -> Result<BackendChoice, String> {
    s.parse()
}

#[derive(Debug, Serialize)]
struct Row {
    /// `gpu` or `cpu`.
    backend: BackendKind,
    dataset: String,
    modalities: usize,
    dims: [usize; 3],
    image_size: u32,
    algorithm: Algorithm,
    lights: usize,
    frames: u32,
    frame_ms: f64,
    fps: f64,
    min_ms: f64,
    max_ms: f64,
    samples_per_frame: u64,
    /// Deferred only: per-pass times of one extra frame (timestamps or CPU clock).
    #[serde(skip_serializing_if = "Option::is_none")]
    passes: Option<Vec<PassTime>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    light_rays_cast: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    light_rays_skipped: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    skipped_share: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    frame_gpu_bytes: Option<u64>,
}

/// The data set's sizes for the Table 1 columns.
#[derive(Debug, Serialize)]
struct DatasetInfo {
    name: String,
    modalities: Vec<String>,
    /// Dimensions of each modality as read (or of the reference grid for a `.mmvi`).
    original_dims: Vec<[usize; 3]>,
    /// The reference grid (the ID volume).
    id_dims: [usize; 3],
    clusters: Option<usize>,
    /// Bytes of the original data (as stored: voxels × type size; a `.mmvi`: its decoded
    /// intensities at 16 bits).
    original_bytes: u64,
    /// Bytes of the ID volume + cluster table.
    clustered_bytes: Option<u64>,
    compression: Option<f64>,
}

#[derive(Debug, Serialize)]
struct NaeRow {
    backend: BackendKind,
    layers: u32,
    image_size: u32,
    nae_exact: f64,
    nae_paper: f64,
}

/// The bench's light setups: `n` lights.
pub fn bench_lights(n: usize) -> Vec<Light> {
    (0..n)
        .map(|i| match i {
            0 => Light::default(),
            1 => Light {
                kind: LightKind::Point,
                azimuth_deg: 120.0,
                elevation_deg: 10.0,
                distance: 3.0,
                color: [1.0, 0.8, 0.6],
                intensity: 1.5,
            },
            _ => Light {
                kind: LightKind::Point,
                azimuth_deg: 120.0 + 97.0 * i as f32,
                elevation_deg: -20.0 + 13.0 * i as f32 % 60.0,
                distance: 3.0,
                color: [0.6, 0.7, 1.0],
                intensity: 1.0,
            },
        })
        .collect()
}

fn clustered_bytes(cv: &ClusteredVolume) -> u64 {
    cv.ids.len() as u64 * cv.ids.bytes_per_id() as u64 + cv.table.rows.len() as u64 * 2
}

pub fn run(args: BenchArgs) -> anyhow::Result<()> {
    if args.frames == 0 || args.reference_frames == Some(0) {
        bail!("--frames and --reference-frames must be at least 1");
    }
    if let Some(s) = args.sizes.iter().chain(args.nae_size.iter()).find(|&&s| s == 0 || s > MAX_IMAGE_SIDE) {
        bail!("--sizes: {s} is out of range 1..={MAX_IMAGE_SIDE}");
    }
    if let Some(l) =
        args.nae_layers.iter().flatten().find(|l| !crate::render::scene::ALLOWED_LAYERS.contains(l))
    {
        bail!("--nae-layers: {l} is not one of {:?}", crate::render::scene::ALLOWED_LAYERS);
    }
    let mut base = match &args.scene {
        Some(p) => read_scene(p)?,
        None => Scene::default(),
    };
    if let Some(s) = args.step_voxels {
        base.quality.step_voxels = s;
    }
    if let Some(v) = args.vis_classification {
        base.quality.vis_classification = v;
    }
    base.validate().context("bench scene")?;

    // The data: as read (standard renders it), and clustered (deferred, reference).
    let needs_clustered = args.algorithms.contains(&Algorithm::Deferred) || args.nae_layers.is_some();
    let (raw, clustered, mut info) = match &args.volume {
        Some(p) => {
            let cv = ClusteredVolume::load(p).with_context(|| format!("loading {}", p.display()))?;
            let n = cv.modalities.len();
            let original_bytes = cv.grid.voxel_count() as u64 * n as u64 * 2;
            let info = DatasetInfo {
                name: cv.name.clone(),
                modalities: cv.modalities.iter().map(|m| m.name.clone()).collect(),
                original_dims: vec![cv.grid.dims; n],
                id_dims: cv.grid.dims,
                clusters: Some(cv.clusters()),
                original_bytes,
                clustered_bytes: Some(clustered_bytes(&cv)),
                compression: None,
            };
            (None, Some(cv), info)
        }
        None => {
            let mv = args.source.load()?;
            let original_bytes = mv
                .modalities
                .iter()
                .map(|m| m.voxel_count() as u64 * m.voxel_type().size_bytes() as u64)
                .sum();
            let original_dims = mv.modalities.iter().map(|m| m.dims).collect();
            let v = resample::to_reference(&mv, args.source.max_voxels)
                .context("resampling onto the reference grid")?;
            let cv = if needs_clustered { Some(cluster_on_the_fly(&v, args.clusters)?) } else { None };
            let info = DatasetInfo {
                name: v.name.clone(),
                modalities: v.channels.iter().map(|c| c.name.clone()).collect(),
                original_dims,
                id_dims: v.grid.dims,
                clusters: cv.as_ref().map(|c| c.clusters()),
                original_bytes,
                clustered_bytes: cv.as_ref().map(clustered_bytes),
                compression: None,
            };
            (Some(v), cv, info)
        }
    };
    info.compression = info.clustered_bytes.map(|c| info.original_bytes as f64 / c.max(1) as f64);
    base.check_modalities(&info.modalities)?;

    let choices = args.backends.clone().unwrap_or_else(|| vec![args.backend]);
    let gpu_options = GpuOptions::from_env();
    let mut rows = Vec::new();
    let mut nae_rows = Vec::new();
    let mut backends = Vec::new();
    for choice in choices {
        let (kind, reason) = crate::render::backend::resolve(choice, gpu_options.adapter.as_deref());
        if !args.json {
            eprintln!("bench: backend {kind} ({reason})");
        }
        let mut renderer = AnyRenderer::new(kind, &gpu_options)?;
        let adapter = renderer.adapter();
        bench_backend(
            &args,
            &mut renderer,
            &base,
            raw.as_ref(),
            clustered.as_ref(),
            &info,
            &mut rows,
            &mut nae_rows,
        )?;
        backends.push(json!({"backend": kind, "adapter": adapter, "reason": reason}));
    }

    let ratios = ratios(&rows);
    let speedups = speedups(&rows);
    let adapter = backends.first().and_then(|b| b["adapter"].as_str()).unwrap_or_default().to_string();
    if args.json {
        let out = json!({
            "adapter": adapter,
            "backends": backends,
            "dataset": info,
            "rows": rows,
            "ratios": ratios,
            "cpu_over_gpu": speedups,
            "nae_layers": nae_rows,
            "error_aware_strength": args.error_aware_strength,
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    for b in &backends {
        println!(
            "backend {}: {} ({})",
            b["backend"].as_str().unwrap_or_default(),
            b["adapter"].as_str().unwrap_or_default(),
            b["reason"].as_str().unwrap_or_default()
        );
    }
    for kind in [BackendKind::Gpu, BackendKind::Cpu] {
        let mine: Vec<&Row> = rows.iter().filter(|r| r.backend == kind).collect();
        if mine.is_empty() {
            continue;
        }
        println!();
        println!("[{kind}]");
        print_table1(&info, &mine, &args.sizes);
    }
    println!();
    print_rows(&rows);
    if !ratios.is_empty() {
        println!();
        for r in &ratios {
            println!("{}", r["text"].as_str().unwrap_or_default());
        }
    }
    for r in &speedups {
        println!("{}", r["text"].as_str().unwrap_or_default());
    }
    if !nae_rows.is_empty() {
        println!();
        println!("NAE against reference (1 light, {}², first orbit frame):", nae_rows[0].image_size);
        println!("{:>8} {:>7} {:>10} {:>10}", "backend", "layers", "exact", "paper");
        for r in &nae_rows {
            println!("{:>8} {:>7} {:>10.4} {:>10.4}", r.backend.name(), r.layers, r.nae_exact, r.nae_paper);
        }
    }
    Ok(())
}

/// Every configuration of `args` on one renderer.
#[allow(clippy::too_many_arguments)]
fn bench_backend(
    args: &BenchArgs,
    renderer: &mut AnyRenderer,
    base: &Scene,
    raw: Option<&crate::volume::ResampledVolume>,
    clustered: Option<&ClusteredVolume>,
    info: &DatasetInfo,
    rows: &mut Vec<Row>,
    nae_rows: &mut Vec<NaeRow>,
) -> anyhow::Result<()> {
    let backend = renderer.kind();
    let clustered_handle = match &clustered {
        Some(cv) => Some(renderer.upload_clustered(&cv.name, cv)?),
        None => None,
    };
    let raw_handle = match &raw {
        Some(v) => Some(renderer.upload(&v.name, v)?),
        None => None,
    };
    // standard renders the data as read; deferred and reference the clustered volume (so the
    // reference ratio is at equal data and step).
    let handle_for = |a: Algorithm| -> anyhow::Result<&VolumeHandle> {
        let h = match a {
            Algorithm::Standard => raw_handle.as_ref().or(clustered_handle.as_ref()),
            _ => clustered_handle.as_ref().or(raw_handle.as_ref()),
        };
        h.context("no volume uploaded")
    };
    let defaults = DeferredOptions::default();
    let with_passes = DeferredOptions {
        error_aware_strength: args.error_aware_strength,
        light_step_factor: args.light_step_factor.unwrap_or(defaults.light_step_factor),
        ..defaults
    };
    let timed = DeferredOptions { pass_timing: false, ..with_passes.clone() };
    for &size in &args.sizes {
        for &algorithm in &args.algorithms {
            let lights = match algorithm {
                Algorithm::Standard => args.standard_lights.as_ref().unwrap_or(&args.lights),
                Algorithm::Reference => args.reference_lights.as_ref().unwrap_or(&args.lights),
                Algorithm::Deferred => &args.lights,
            };
            let frames = match algorithm {
                Algorithm::Reference => args.reference_frames.unwrap_or(args.frames),
                _ => args.frames,
            };
            let handle = handle_for(algorithm)?.clone();
            for &n in lights {
                let mut scene = base.clone();
                scene.lights = bench_lights(n);
                scene.validate().context("bench lights")?;
                let orbit = |i: u32| {
                    let mut s = scene.clone();
                    s.camera.azimuth_deg = base.camera.azimuth_deg + 360.0 * i as f32 / frames as f32;
                    s
                };
                renderer.set_deferred_options(timed.clone())?;
                for i in 0..args.warmup {
                    renderer.render(&handle, &orbit(i), algorithm, size, size)?;
                }
                let mut times = Vec::new();
                let mut samples = 0u64;
                for i in 0..frames {
                    let f = renderer.render(&handle, &orbit(i), algorithm, size, size)?;
                    times.push(f.stats.render_ms);
                    samples += f.stats.samples;
                }
                let mut row = Row {
                    backend,
                    dataset: info.name.clone(),
                    modalities: info.modalities.len(),
                    dims: info.id_dims,
                    image_size: size,
                    algorithm,
                    lights: n,
                    frames,
                    frame_ms: times.iter().sum::<f64>() / times.len() as f64,
                    fps: 0.0,
                    min_ms: times.iter().copied().fold(f64::INFINITY, f64::min),
                    max_ms: times.iter().copied().fold(0.0, f64::max),
                    samples_per_frame: samples / frames as u64,
                    passes: None,
                    light_rays_cast: None,
                    light_rays_skipped: None,
                    skipped_share: None,
                    frame_gpu_bytes: None,
                };
                row.fps = 1000.0 / row.frame_ms;
                if algorithm == Algorithm::Deferred {
                    // One more frame, timed pass by pass.
                    renderer.set_deferred_options(with_passes.clone())?;
                    let f = renderer.render(&handle, &orbit(0), algorithm, size, size)?;
                    if let Some(d) = f.stats.deferred {
                        row.passes = Some(d.passes);
                        row.light_rays_cast = Some(d.light_rays_cast);
                        row.light_rays_skipped = Some(d.light_rays_skipped);
                        row.skipped_share = Some(d.skipped_share);
                        row.frame_gpu_bytes = Some(d.frame_gpu_bytes);
                    }
                }
                if !args.json {
                    eprintln!(
                        "bench: {} {size}² {algorithm} {n} lights: {:.1} ms/frame",
                        row.dataset, row.frame_ms
                    );
                }
                rows.push(row);
            }
        }
    }

    if let (Some(layers), Some(h)) = (&args.nae_layers, clustered_handle.as_ref()) {
        let size = args.nae_size.unwrap_or_else(|| args.sizes.iter().copied().min().unwrap_or(256));
        let mut scene = base.clone();
        scene.lights = bench_lights(1);
        renderer.set_deferred_options(timed.clone())?;
        let reference = renderer.render(h, &scene, Algorithm::Reference, size, size)?;
        for &l in layers {
            let mut s = scene.clone();
            s.quality.layers = l;
            let mut nae = [0.0; 2];
            for (i, mode) in
                [crate::render::scene::EntryPoints::Exact, crate::render::scene::EntryPoints::Paper]
                    .into_iter()
                    .enumerate()
            {
                s.quality.entry_points = mode;
                let f = renderer.render(h, &s, Algorithm::Deferred, size, size)?;
                nae[i] = nae_rgba8(&reference.rgba8, &f.rgba8).unwrap_or(f64::NAN);
            }
            if !args.json {
                eprintln!("bench: NAE {size}² {l} layers: exact {:.4}, paper {:.4}", nae[0], nae[1]);
            }
            nae_rows.push(NaeRow {
                backend,
                layers: l,
                image_size: size,
                nae_exact: nae[0],
                nae_paper: nae[1],
            });
        }
    }

    Ok(())
}

fn find<'a>(rows: &[&'a Row], size: u32, a: Algorithm, lights: usize) -> Option<&'a Row> {
    rows.iter().copied().find(|r| r.image_size == size && r.algorithm == a && r.lights == lights)
}

/// Per configuration run on both backends: the CPU backend's frame rate over the GPU's.
fn speedups(rows: &[Row]) -> Vec<serde_json::Value> {
    let gpu: Vec<&Row> = rows.iter().filter(|r| r.backend == BackendKind::Gpu).collect();
    let mut out = Vec::new();
    for c in rows.iter().filter(|r| r.backend == BackendKind::Cpu) {
        let Some(g) = find(&gpu, c.image_size, c.algorithm, c.lights) else { continue };
        let x = g.frame_ms / c.frame_ms;
        out.push(json!({
            "image_size": c.image_size,
            "algorithm": c.algorithm,
            "lights": c.lights,
            "gpu_ms": g.frame_ms,
            "cpu_ms": c.frame_ms,
            "cpu_over_gpu_fps": x,
            "text": format!(
                "{}² {} {} lights: cpu {:.1} ms, gpu {:.1} ms: cpu {:.1}x the gpu's frame rate",
                c.image_size, c.algorithm, c.lights, c.frame_ms, g.frame_ms, x
            ),
        }));
    }
    out
}

/// The ratios of docs/architecture.md per image size: deferred-1 ÷ standard, deferred-2 ÷ deferred-1,
/// reference ÷ deferred-1 (frame times), and the share of light rays skipped.
fn ratios(all: &[Row]) -> Vec<serde_json::Value> {
    let mut out = Vec::new();
    for backend in [BackendKind::Gpu, BackendKind::Cpu] {
        let rows: Vec<&Row> = all.iter().filter(|r| r.backend == backend).collect();
        let rows = rows.as_slice();
        let sizes: std::collections::BTreeSet<u32> = rows.iter().map(|r| r.image_size).collect();
        for size in sizes {
            let std0 = find(rows, size, Algorithm::Standard, 0);
            let d1 = find(rows, size, Algorithm::Deferred, 1);
            let d2 = find(rows, size, Algorithm::Deferred, 2);
            let ref1 = find(rows, size, Algorithm::Reference, 1);
            let r = |a: Option<&Row>, b: Option<&Row>| a.zip(b).map(|(a, b)| a.frame_ms / b.frame_ms);
            let d1_std = r(d1, std0);
            let d2_d1 = r(d2, d1);
            let ref_d1 = r(ref1, d1);
            let skipped = d1.and_then(|d| d.skipped_share);
            let f = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.2}"));
            let text = format!(
                "{backend} {size}²: deferred 1 light / standard = {} (target <= 1.0), deferred 2 lights / 1 light = {} (target <= 1.35), \
             reference / deferred 1 light = {} (target >= 20), light rays skipped (1 light) = {}",
                f(d1_std),
                f(d2_d1),
                f(ref_d1),
                skipped.map_or("-".to_string(), |s| format!("{:.0}%", 100.0 * s))
            );
            out.push(json!({
                "backend": backend,
                "image_size": size,
                "deferred1_over_standard": d1_std,
                "deferred2_over_deferred1": d2_d1,
                "reference_over_deferred1": ref_d1,
                "skipped_share_1_light": skipped,
                "text": text,
            }));
        }
    }
    out
}

/// The paper's Table 1: one line per image size.
fn print_table1(info: &DatasetInfo, rows: &[&Row], sizes: &[u32]) {
    let dims = |d: &[usize; 3]| format!("{}x{}x{}", d[0], d[1], d[2]);
    println!(
        "{:<10} {:<10} {:>13} {:>13} {:>8} {:>6} {:>6} {:>9} {:>9} {:>9} {:>9} {:>9}",
        "data set",
        "modality",
        "original",
        "ID volume",
        "clusters",
        "comp",
        "image",
        "std 0L",
        "def 0L",
        "def 1L",
        "def 2L",
        "ref 1L"
    );
    let fps = |size: u32, a: Algorithm, l: usize| {
        find(rows, size, a, l).map_or("-".into(), |r| format!("{:.2}", r.fps))
    };
    let lines = sizes.len().max(info.modalities.len());
    for i in 0..lines {
        let (name, modality, orig) = (
            if i == 0 { info.name.as_str() } else { "" },
            info.modalities.get(i).map_or("", |s| s.as_str()),
            info.original_dims.get(i).map_or(String::new(), dims),
        );
        let (id, clusters, comp) = if i == 0 {
            (
                dims(&info.id_dims),
                info.clusters.map_or("-".into(), |c| c.to_string()),
                info.compression.map_or("-".into(), |c| format!("{c:.2}x")),
            )
        } else {
            (String::new(), String::new(), String::new())
        };
        let mut cols: BTreeMap<&str, String> = BTreeMap::new();
        if let Some(&size) = sizes.get(i) {
            cols.insert("image", format!("{size}²"));
            cols.insert("std0", fps(size, Algorithm::Standard, 0));
            cols.insert("def0", fps(size, Algorithm::Deferred, 0));
            cols.insert("def1", fps(size, Algorithm::Deferred, 1));
            cols.insert("def2", fps(size, Algorithm::Deferred, 2));
            cols.insert("ref1", fps(size, Algorithm::Reference, 1));
        }
        let c = |k: &str| cols.get(k).cloned().unwrap_or_default();
        println!(
            "{:<10} {:<10} {:>13} {:>13} {:>8} {:>6} {:>6} {:>9} {:>9} {:>9} {:>9} {:>9}",
            name,
            modality,
            orig,
            id,
            clusters,
            comp,
            c("image"),
            c("std0"),
            c("def0"),
            c("def1"),
            c("def2"),
            c("ref1")
        );
    }
    println!("(fps; std = standard, def = deferred, ref = reference; L = lights)");
}

fn print_rows(rows: &[Row]) {
    println!(
        "{:<4} {:<10} {:>6} {:>10} {:>6} {:>7} {:>11} {:>9} {:>14} {:>8}",
        "",
        "dataset",
        "image",
        "algorithm",
        "lights",
        "frames",
        "frame_ms",
        "fps",
        "samples/frame",
        "skipped"
    );
    for r in rows {
        println!(
            "{:<4} {:<10} {:>6} {:>10} {:>6} {:>7} {:>11.1} {:>9.2} {:>14} {:>8}",
            r.backend.name(),
            r.dataset,
            format!("{}²", r.image_size),
            r.algorithm.name(),
            r.lights,
            r.frames,
            r.frame_ms,
            r.fps,
            r.samples_per_frame,
            r.skipped_share.map_or("-".into(), |s| format!("{:.0}%", 100.0 * s))
        );
        if let Some(p) = &r.passes {
            let text: Vec<String> = p.iter().map(|p| format!("{} {:.1}", p.pass, p.ms)).collect();
            println!("{:>12} passes (ms): {}", "", text.join(", "));
        }
    }
}
