//! `mmvi bench`: renders a camera orbit of N frames per configuration (image size ×
//! algorithm × number of lights) and prints a table, or JSON with `--json`:
//! `{"adapter": "...", "rows": [{"dataset", "image_size", "algorithm", "lights", "frame_ms", "fps", ...}]}`.
//! Every speed figure in BENCHMARKS.md comes from here. (The deferred renderer's issue
//! extends it to the paper's Table 1 layout.)

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::Args;
use serde::Serialize;
use serde_json::json;

use super::render::{load_volume, parse_algorithm, read_scene};
use super::source::SourceArgs;
use crate::render::scene::{Light, LightKind};
use crate::render::{Algorithm, GpuContext, MAX_IMAGE_SIDE, Renderer, Scene};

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
    /// Algorithms, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "standard,reference", value_parser = parse_algorithm)]
    pub algorithms: Vec<Algorithm>,
    /// Frames of the orbit per configuration (timed).
    #[arg(long, default_value_t = 8)]
    pub frames: u32,
    /// Untimed frames before each configuration (pipeline compilation, first upload).
    #[arg(long, default_value_t = 1)]
    pub warmup: u32,
    /// Base scene (camera distance, TFs, quality); the bench sets azimuth and lights.
    #[arg(long)]
    pub scene: Option<PathBuf>,
    /// Override quality.step_voxels.
    #[arg(long)]
    pub step_voxels: Option<f32>,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Serialize)]
struct Row {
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

pub fn run(args: BenchArgs) -> anyhow::Result<()> {
    if args.frames == 0 {
        bail!("--frames must be at least 1");
    }
    if let Some(s) = args.sizes.iter().find(|&&s| s == 0 || s > MAX_IMAGE_SIDE) {
        bail!("--sizes: {s} is out of range 1..={MAX_IMAGE_SIDE}");
    }
    if args.algorithms.contains(&Algorithm::Deferred) {
        bail!("algorithm `deferred` is not available yet (issue #7)");
    }
    let mut base = match &args.scene {
        Some(p) => read_scene(p)?,
        None => Scene::default(),
    };
    if let Some(s) = args.step_voxels {
        base.quality.step_voxels = s;
    }
    base.validate().context("bench scene")?;
    let volume = load_volume(&args.source, args.volume.as_deref())?;
    let names = volume.modality_names();
    base.check_modalities(&names)?;
    let ctx = GpuContext::new()?;
    let mut renderer = Renderer::new(&ctx)?;
    let handle = volume.upload(&mut renderer)?;
    let mut rows = Vec::new();
    for &size in &args.sizes {
        for &algorithm in &args.algorithms {
            for &n in &args.lights {
                let mut scene = base.clone();
                scene.lights = bench_lights(n);
                scene.validate().context("bench lights")?;
                let orbit = |i: u32| {
                    let mut s = scene.clone();
                    s.camera.azimuth_deg = base.camera.azimuth_deg + 360.0 * i as f32 / args.frames as f32;
                    s
                };
                for i in 0..args.warmup {
                    renderer.render(&handle, &orbit(i), algorithm, size, size)?;
                }
                let mut times = Vec::new();
                let mut samples = 0u64;
                for i in 0..args.frames {
                    let f = renderer.render(&handle, &orbit(i), algorithm, size, size)?;
                    times.push(f.stats.render_ms);
                    samples += f.stats.samples;
                }
                let mean = times.iter().sum::<f64>() / times.len() as f64;
                let row = Row {
                    dataset: volume.name().to_string(),
                    modalities: names.len(),
                    dims: volume.dims(),
                    image_size: size,
                    algorithm,
                    lights: n,
                    frames: args.frames,
                    frame_ms: mean,
                    fps: 1000.0 / mean,
                    min_ms: times.iter().copied().fold(f64::INFINITY, f64::min),
                    max_ms: times.iter().copied().fold(0.0, f64::max),
                    samples_per_frame: samples / args.frames as u64,
                };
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
    if args.json {
        println!("{}", serde_json::to_string_pretty(&json!({"adapter": ctx.adapter_name(), "rows": rows}))?);
    } else {
        println!("adapter: {}", ctx.adapter_summary());
        println!(
            "{:<10} {:>4} {:>13} {:>6} {:>10} {:>6} {:>7} {:>11} {:>9} {:>14}",
            "dataset",
            "mods",
            "dims",
            "image",
            "algorithm",
            "lights",
            "frames",
            "frame_ms",
            "fps",
            "samples/frame"
        );
        for r in &rows {
            println!(
                "{:<10} {:>4} {:>13} {:>6} {:>10} {:>6} {:>7} {:>11.1} {:>9.2} {:>14}",
                r.dataset,
                r.modalities,
                format!("{}x{}x{}", r.dims[0], r.dims[1], r.dims[2]),
                format!("{}²", r.image_size),
                r.algorithm.name(),
                r.lights,
                r.frames,
                r.frame_ms,
                r.fps,
                r.samples_per_frame
            );
        }
    }
    Ok(())
}
