//! `mmvi render`: one image of a data set, written as PNG (atomically), with optional stats.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::Args;

use super::source::SourceArgs;
use crate::render::backend::{AnyRenderer, BackendChoice};
use crate::render::output::{write_atomic, write_png};
use crate::render::{Algorithm, GpuOptions, MAX_IMAGE_SIDE, Scene, VolumeHandle};
use crate::transform::{self, ClusteredVolume};
use crate::volume::ResampledVolume;

#[derive(Debug, Args)]
pub struct RenderArgs {
    #[command(flatten)]
    pub source: SourceArgs,
    /// A transformed volume (.mmvi, from `mmvi transform`); standard and reference render its
    /// decoded (clustered) intensities.
    #[arg(long, conflicts_with_all = ["demo", "manifest", "files"])]
    pub volume: Option<PathBuf>,
    /// Scene JSON (docs/scene.md); without it the default scene.
    #[arg(long)]
    pub scene: Option<PathBuf>,
    /// standard | reference | deferred (deferred renders the clustered volume: a `--volume`
    /// as it is, other data transformed on the fly with `--clusters` clusters).
    #[arg(long, default_value = "standard", value_parser = parse_algorithm)]
    pub algorithm: Algorithm,
    /// Clusters for the on-the-fly transform of `--algorithm deferred` (default: one per
    /// 128 voxels, in 256..=65536).
    #[arg(long, value_name = "K")]
    pub clusters: Option<usize>,
    /// Image size WxH (or N for N×N), each side 1..=8192.
    #[arg(long, default_value = "512x512", value_parser = parse_size)]
    pub size: (u32, u32),
    /// Output PNG.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Also write the frame's statistics as JSON.
    #[arg(long)]
    pub stats_json: Option<PathBuf>,
    /// Renderer: auto (a hardware GPU, else the native CPU backend), gpu, cpu.
    #[arg(long, env = "MMVI_BACKEND", default_value = "auto", value_parser = super::bench::parse_backend)]
    pub backend: BackendChoice,
}

pub fn parse_algorithm(s: &str) -> Result<Algorithm, String> {
    s.parse()
}

/// `WxH` or `N`, each side in 1..=MAX_IMAGE_SIDE.
pub fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let parse = |t: &str| -> Result<u32, String> {
        let v: u32 = t.trim().parse().map_err(|_| format!("`{t}` is not a whole number"))?;
        if v == 0 || v > MAX_IMAGE_SIDE {
            return Err(format!("{v} is out of range 1..={MAX_IMAGE_SIDE}"));
        }
        Ok(v)
    };
    match s.split_once(['x', 'X']) {
        Some((w, h)) => Ok((parse(w)?, parse(h)?)),
        None => {
            let n = parse(s)?;
            Ok((n, n))
        }
    }
}

/// Reads and validates a scene file.
pub fn read_scene(path: &Path) -> anyhow::Result<Scene> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading scene {}", path.display()))?;
    Scene::from_json_str(&text).with_context(|| path.display().to_string())
}

/// The data set of a command: a transformed `.mmvi` (`--volume`) or the usual sources,
/// resampled.
pub enum Data {
    Resampled(ResampledVolume),
    Clustered(ClusteredVolume),
}

impl Data {
    pub fn name(&self) -> &str {
        match self {
            Data::Resampled(v) => &v.name,
            Data::Clustered(v) => &v.name,
        }
    }

    pub fn modality_names(&self) -> Vec<String> {
        match self {
            Data::Resampled(v) => v.channels.iter().map(|c| c.name.clone()).collect(),
            Data::Clustered(v) => v.modalities.iter().map(|m| m.name.clone()).collect(),
        }
    }

    pub fn dims(&self) -> [usize; 3] {
        match self {
            Data::Resampled(v) => v.grid.dims,
            Data::Clustered(v) => v.grid.dims,
        }
    }

    /// Uploads to the renderer (a `.mmvi` as decoded intensities plus its ID volume and table).
    pub fn upload(&self, renderer: &mut AnyRenderer) -> anyhow::Result<VolumeHandle> {
        Ok(match self {
            Data::Resampled(v) => renderer.upload(&v.name, v)?,
            Data::Clustered(v) => renderer.upload_clustered(&v.name, v)?,
        })
    }
}

use transform::default_clusters;

/// Clusters a resampled volume for the deferred renderer
/// ([`transform::cluster_for_rendering`]), reporting the time on stderr.
pub fn cluster_on_the_fly(v: &ResampledVolume, clusters: Option<usize>) -> anyhow::Result<ClusteredVolume> {
    let k = clusters.unwrap_or_else(|| default_clusters(v.grid.voxel_count()));
    let start = std::time::Instant::now();
    let (cv, report) = transform::cluster_for_rendering(v, Some(k)).context("transforming on the fly")?;
    eprintln!(
        "mmvi: transformed `{}` on the fly: K = {} ({} requested), NAE {:.4}, {:.1} s",
        v.name,
        report.clusters,
        k,
        report.nae,
        start.elapsed().as_secs_f64()
    );
    Ok(cv)
}

impl Data {
    /// The data as a clustered volume (transformed on the fly unless it is one).
    pub fn into_clustered(self, clusters: Option<usize>) -> anyhow::Result<Data> {
        Ok(match self {
            Data::Resampled(v) => Data::Clustered(cluster_on_the_fly(&v, clusters)?),
            c => c,
        })
    }
}

pub fn load_volume(source: &SourceArgs, mmvi: Option<&Path>) -> anyhow::Result<Data> {
    match mmvi {
        Some(p) => {
            Ok(Data::Clustered(ClusteredVolume::load(p).with_context(|| format!("loading {}", p.display()))?))
        }
        None => Ok(Data::Resampled(source.load_resampled()?)),
    }
}

pub fn run(args: RenderArgs) -> anyhow::Result<()> {
    let scene = match &args.scene {
        Some(p) => read_scene(p)?,
        None => Scene::default(),
    };
    let mut volume = load_volume(&args.source, args.volume.as_deref())?;
    if args.algorithm == Algorithm::Deferred {
        volume = volume.into_clustered(args.clusters)?;
    } else if args.clusters.is_some() {
        bail!("--clusters applies to --algorithm deferred only");
    }
    scene.check_modalities(&volume.modality_names())?;
    let options = GpuOptions::from_env();
    let (kind, reason) = crate::render::backend::resolve(args.backend, options.adapter.as_deref());
    eprintln!("mmvi render: backend {kind} ({reason})");
    let mut renderer = AnyRenderer::new(kind, &options)?;
    let handle = volume.upload(&mut renderer)?;
    let (w, h) = args.size;
    let frame = renderer.render(&handle, &scene, args.algorithm, w, h)?;
    write_png(&args.output, &frame.rgba8, w, h)?;
    let s = &frame.stats;
    eprintln!(
        "mmvi render: {} {}x{} in {:.1} ms on {} ({} samples) -> {}",
        s.algorithm,
        w,
        h,
        s.render_ms,
        s.adapter,
        s.samples,
        args.output.display()
    );
    if let Some(d) = &s.deferred {
        let passes: Vec<String> = d.passes.iter().map(|p| format!("{} {:.1} ms", p.pass, p.ms)).collect();
        eprintln!(
            "  deferred: {} layers, {} entry points, light image {}², rays cast {} / skipped {} ({:.0}%), \
             splats {}, frame GPU bytes {}; {} ({})",
            d.layers,
            serde_json::to_value(d.entry_points)
                .ok()
                .and_then(|v| v.as_str().map(String::from))
                .unwrap_or_default(),
            d.light_image_side,
            d.light_rays_cast,
            d.light_rays_skipped,
            100.0 * d.skipped_share,
            d.splats,
            d.frame_gpu_bytes,
            passes.join(", "),
            d.timing
        );
    }
    if let Some(p) = &args.stats_json {
        let mut stats = serde_json::to_value(&frame.stats)?;
        stats["backend"] = serde_json::Value::from(kind.name());
        let text = serde_json::to_string_pretty(&stats)?;
        write_atomic(p, format!("{text}\n").as_bytes())?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_parse_and_are_bounded() {
        assert_eq!(parse_size("640x480"), Ok((640, 480)));
        assert_eq!(parse_size("256"), Ok((256, 256)));
        assert_eq!(parse_size("8192X1"), Ok((8192, 1)));
        assert!(parse_size("0x10").is_err());
        assert!(parse_size("9000x10").is_err());
        assert!(parse_size("axb").is_err());
        assert!(parse_size("-5").is_err());
    }
}
