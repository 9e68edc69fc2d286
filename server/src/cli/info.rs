//! `mmvi info`: what a data set holds and the reference grid it would resample to.
//!
//! Reading never resamples; `--resample` does, and prints the seconds each phase took (the
//! figure in BENCHMARKS.md).

use std::path::Path;
use std::time::Instant;

use anyhow::Context;
use clap::Args;
use serde_json::{Value, json};

use super::source::SourceArgs;
use crate::volume::model::mat4_rows;
use crate::volume::{Modality, MultiVolume, ReferenceGrid, normalize, resample};

#[derive(Debug, Args)]
pub struct InfoArgs {
    #[command(flatten)]
    pub source: SourceArgs,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Also resample onto the reference grid and report the windows and the seconds per phase.
    #[arg(long)]
    pub resample: bool,
}

pub fn run(args: InfoArgs) -> anyhow::Result<()> {
    if let [p] = args.source.files.as_slice()
        && is_mmvi(p)
    {
        return super::transform::print_mmvi_info(p, args.json);
    }
    let t0 = Instant::now();
    let volume = load(&args.source)?;
    let read_s = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let grid =
        resample::reference_grid(&volume, args.source.max_voxels).context("computing the reference grid")?;
    let grid_s = t1.elapsed().as_secs_f64();
    let resampled = if args.resample { Some(resample_timed(&volume, &grid)?) } else { None };

    if args.json {
        let mut out = json!({
            "name": volume.name,
            "modalities": volume.modalities.iter().map(modality_json).collect::<Vec<_>>(),
            "reference_grid": grid_json(&grid, args.source.max_voxels),
        });
        if let Some(r) = &resampled {
            out["resampled"] = json!({
                "seconds": { "read": read_s, "grid": grid_s, "windows": r.windows_s, "resample": r.resample_s },
                "channels": r.channels.iter().map(|c| json!({
                    "name": c.name, "window": c.window, "mean": c.mean, "window_seconds": c.window_s, "resample_seconds": c.resample_s,
                })).collect::<Vec<_>>(),
            });
        }
        println!("{}", serde_json::to_string(&out)?);
    } else {
        print_table(&volume, &grid, args.source.max_voxels);
        if let Some(r) = &resampled {
            println!();
            println!("resampled onto the reference grid:");
            for c in &r.channels {
                println!(
                    "  {:<12} window [{}, {}]  mean {:.4}  window {:.3} s  resample {:.3} s",
                    c.name,
                    fmt_num(c.window[0]),
                    fmt_num(c.window[1]),
                    c.mean,
                    c.window_s,
                    c.resample_s
                );
            }
            println!(
                "seconds: read {read_s:.3}, grid {grid_s:.4}, windows {:.3}, resample {:.3}, total {:.3}",
                r.windows_s,
                r.resample_s,
                t0.elapsed().as_secs_f64()
            );
        }
    }
    Ok(())
}

/// Loads the data set the source arguments name. One place that decides by file type:
/// `.mmvi` files (stage 1 output, issue #3) get their own branch here.
fn load(source: &SourceArgs) -> anyhow::Result<MultiVolume> {
    if let Some(p) = source.files.iter().find(|p| is_mmvi(p)) {
        return load_mmvi(p);
    }
    source.load()
}

fn is_mmvi(p: &Path) -> bool {
    p.extension().is_some_and(|e| e.eq_ignore_ascii_case("mmvi"))
}

/// `.mmvi` files: the transform work adds the reader; until then a clear error.
fn load_mmvi(p: &Path) -> anyhow::Result<MultiVolume> {
    anyhow::bail!("{}: reading .mmvi files is not implemented yet (see the transform work)", p.display())
}

struct ChannelTiming {
    name: String,
    window: [f64; 2],
    mean: f64,
    window_s: f64,
    resample_s: f64,
}

struct Timed {
    channels: Vec<ChannelTiming>,
    windows_s: f64,
    resample_s: f64,
}

/// Resamples like [`resample::resample`], timing the windows and the interpolation apart.
fn resample_timed(volume: &MultiVolume, grid: &ReferenceGrid) -> anyhow::Result<Timed> {
    let mut out = Timed { channels: Vec::new(), windows_s: 0.0, resample_s: 0.0 };
    for m in &volume.modalities {
        let t = Instant::now();
        let window = normalize::window(m)?;
        let window_s = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let c = resample::resample_modality(m, grid, window)?;
        let resample_s = t.elapsed().as_secs_f64();
        let mean = c.data.iter().map(|&v| v as f64).sum::<f64>() / c.data.len().max(1) as f64;
        out.windows_s += window_s;
        out.resample_s += resample_s;
        out.channels.push(ChannelTiming { name: c.name, window, mean, window_s, resample_s });
    }
    Ok(out)
}

/// One modality as `mmvi info --json` reports it. `world_from_voxel` is the affine as the file
/// states it (in `space`); `ras_from_voxel` is the RAS-mm world affine mmvi works in.
pub fn modality_json(m: &Modality) -> Value {
    let (lo, hi) = m.world_bounds();
    json!({
        "name": m.name,
        "dims": m.dims,
        "spacing": m.spacing(),
        "dtype": m.voxel_type().name(),
        "min": m.value_range[0],
        "max": m.value_range[1],
        "world_from_voxel": mat4_rows(&m.file_space_from_voxel),
        "space": m.file_space,
        "ras_from_voxel": mat4_rows(&m.world_from_voxel),
        "labels": m.labels,
        "unit": m.unit,
        "world_bounds": { "min": lo, "max": hi },
        "scl_slope": m.scale_slope,
        "scl_inter": m.scale_inter,
        "window": m.window,
        "path": m.source.as_ref().map(|p| p.display().to_string()),
        "notes": m.notes,
    })
}

/// The reference grid as `mmvi info --json` reports it.
pub fn grid_json(g: &ReferenceGrid, max_voxels: u64) -> Value {
    let (lo, hi) = g.world_bounds();
    json!({
        "dims": g.dims,
        "spacing": g.spacing,
        "origin": g.origin,
        "voxels": g.voxel_count(),
        "max_voxels": max_voxels,
        "world_bounds": { "min": lo, "max": hi },
    })
}

/// A number for people: rounded to 9 decimals, then in its shortest form, so a file's
/// `0.78124999999999989` reads `0.78125` (JSON keeps the exact value).
fn fmt_num(v: f64) -> String {
    if !v.is_finite() {
        return format!("{v}");
    }
    let r: f64 = format!("{v:.9}").parse().unwrap_or(v);
    if r == 0.0 { "0".into() } else { format!("{r}") }
}

fn fmt3(v: [f64; 3], sep: &str) -> String {
    v.map(fmt_num).join(sep)
}

fn print_table(volume: &MultiVolume, grid: &ReferenceGrid, max_voxels: u64) {
    let name = if volume.name.is_empty() { "(unnamed)" } else { volume.name.as_str() };
    let n = volume.modalities.len();
    println!("data set {name}: {n} modalit{}", if n == 1 { "y" } else { "ies" });
    let header = [
        "name",
        "dims (x × y × z)",
        "spacing (mm)",
        "type",
        "min",
        "max",
        "unit",
        "space",
        "world box (RAS mm)",
    ];
    let rows: Vec<[String; 9]> = volume
        .modalities
        .iter()
        .map(|m| {
            let (lo, hi) = m.world_bounds();
            let bx = (0..3).map(|a| format!("[{}, {}]", fmt_num(lo[a]), fmt_num(hi[a]))).collect::<Vec<_>>();
            [
                m.name.clone(),
                m.dims.map(|d| d.to_string()).join(" × "),
                fmt3(m.spacing(), " × "),
                m.voxel_type().name().to_string() + if m.labels { " labels" } else { "" },
                fmt_num(m.value_range[0]),
                fmt_num(m.value_range[1]),
                m.unit.clone().unwrap_or_else(|| "-".into()),
                m.file_space.clone(),
                bx.join(" × "),
            ]
        })
        .collect();
    let mut width = header.map(|h| h.chars().count());
    for r in &rows {
        for (w, c) in width.iter_mut().zip(r) {
            *w = (*w).max(c.chars().count());
        }
    }
    let line = |cells: Vec<String>| {
        let s: Vec<String> = cells
            .iter()
            .zip(width)
            .map(|(c, w)| format!("{c}{}", " ".repeat(w.saturating_sub(c.chars().count()))))
            .collect();
        println!("  {}", s.join("  ").trim_end());
    };
    line(header.map(String::from).to_vec());
    for r in rows {
        line(r.to_vec());
    }
    for m in &volume.modalities {
        for note in &m.notes {
            println!("  note: {}: {note}", m.name);
        }
    }
    let (lo, hi) = grid.world_bounds();
    println!(
        "reference grid: {} = {} voxels (budget {}), spacing {} mm, origin ({}), box {}",
        grid.dims.map(|d| d.to_string()).join(" × "),
        grid.voxel_count(),
        max_voxels,
        fmt3(grid.spacing, " × "),
        fmt3(grid.origin, ", "),
        (0..3).map(|a| format!("[{}, {}]", fmt_num(lo[a]), fmt_num(hi[a]))).collect::<Vec<_>>().join(" × "),
    );
}
