//! OME-Zarr reader (`zarrs`): OME-Zarr 0.4 on Zarr v2 (`.zattrs` with `multiscales`) and 0.5
//! on Zarr v3 (`zarr.json` with `attributes.ome.multiscales`), a folder on the local disk.
//!
//! - **Axes** (`multiscales[0].axes`, objects with `name`, `type`, `unit`, or 0.3's bare
//!   names): exactly three `space` axes, at most one `channel` and one `time` axis; other axes
//!   must have size 1. Space axes named `x`, `y` and `z` (in any order) are mmvi's x, y and z;
//!   otherwise the last space axis is x, the one before y and the first z.
//! - **World**: voxel (i, j, k) (along the x, y and z axes) goes to world
//!   `(x, y, z) = scale · index + translation`, first the dataset's `coordinateTransformations`
//!   (one `scale`, then optionally one `translation`), then the multiscale's own, in the axes'
//!   unit converted to millimetres (`micrometer` → 0.001 mm, ...; a missing unit is taken as
//!   millimetres and noted). OME-Zarr states no anatomical orientation, so the world is the
//!   arrays' x, y, z as RAS's x, y, z: `file_space` is `OME-Zarr xyz` and both affines are the
//!   same.
//! - **Channels**: the `c` axis's channels become one modality each, named from
//!   `omero.channels[].label` where present (else `c0`, `c1`, ...); with a name given (a
//!   manifest entry) a channel is `NAME-LABEL`. [`ReadOptions::channel`] picks one channel
//!   (index or label).
//! - **Level**: the finest dataset whose voxels (all channels read) fit the voxel budget
//!   ([`ReadOptions::voxel_budget`]); [`ReadOptions::level`] forces one (it must fit too).
//! - **Time**: a `time` axis of more than one point needs [`ReadOptions::time`].
//!
//! Limits: metadata files are read only up to 1 MiB; the level's dims, bytes and chunk shapes
//! are checked against the budget before a chunk is read; dataset paths must be relative
//! names inside the Zarr folder (and, resolved, stay there); the chunks are read in slabs
//! between which [`ReadOptions::cancel`] is checked. Zarr's missing chunks read as the fill
//! value, as the Zarr specifications say.

use std::ops::Range;
use std::path::{Component, Path, PathBuf};
use std::sync::Arc;

use glam::{DMat4, DVec3};
use serde_json::Value;

use super::read::{check_affine, check_dims};
use super::{Modality, ReadOptions, Result, VolumeError, VoxelType, Voxels};

/// Largest metadata file read (`.zattrs`, `.zarray`, `zarr.json`, ...).
const MAX_METADATA_BYTES: u64 = 1 << 20;
/// Voxels read between two checks of the cancel flag (at least one chunk's slab).
const SLAB_VOXELS: u64 = 1 << 22;
/// Most datasets (levels) of a multiscale, most axes of an array.
const MAX_LEVELS: usize = 64;
const MAX_AXES: usize = 16;

/// Whether `path` is a folder holding OME-Zarr metadata: a `zarr.json` or `.zattrs` that
/// mentions `multiscales` (only the first 1 MiB is looked at).
pub fn is_ome_zarr(path: &Path) -> bool {
    if !path.is_dir() {
        return false;
    }
    ["zarr.json", ".zattrs"].iter().any(|f| {
        let p = path.join(f);
        p.is_file() && read_json_text(&p).is_ok_and(|t| t.contains("\"multiscales\""))
    })
}

/// The OME-Zarr folder `path` holds: itself, or its only folder (ignoring hidden entries and
/// files), as a zipped `NAME.zarr/` folder unpacks to `NAME/NAME.zarr/`.
pub fn find_ome_zarr(path: &Path) -> Option<PathBuf> {
    if is_ome_zarr(path) {
        return Some(path.to_path_buf());
    }
    if !path.is_dir() {
        return None;
    }
    let mut folders = Vec::new();
    for e in std::fs::read_dir(path).ok()?.take(1000) {
        let e = e.ok()?;
        if e.file_name().to_string_lossy().starts_with('.') {
            continue;
        }
        if e.file_type().ok()?.is_dir() {
            folders.push(e.path());
        }
    }
    match folders.as_slice() {
        [only] if is_ome_zarr(only) => Some(only.clone()),
        _ => None,
    }
}

/// The Zarr format of the root group.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum ZarrFormat {
    V2,
    V3,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum AxisKind {
    Space,
    Channel,
    Time,
    Other,
}

#[derive(Clone, Debug)]
struct Axis {
    name: String,
    kind: AxisKind,
    /// Millimetres per unit of a space axis, as `(num, den)` ([`unit_mm`]).
    mm: (f64, f64),
    unit: Option<String>,
}

/// One dataset (level) of the multiscale, its metadata read but not its chunks.
#[derive(Clone, Debug)]
struct Level {
    path: String,
    shape: Vec<u64>,
    chunks: Vec<u64>,
    voxel_type: VoxelType,
    scale: Vec<f64>,
    translation: Vec<f64>,
}

/// The parsed metadata of an OME-Zarr image.
#[derive(Clone, Debug)]
struct Image {
    format: ZarrFormat,
    version: String,
    axes: Vec<Axis>,
    levels: Vec<Level>,
    /// Per channel, the `omero` label.
    labels: Vec<Option<String>>,
    notes: Vec<String>,
}

/// Reads the modalities (one per channel) of the OME-Zarr folder `path`.
pub fn read_ome_zarr(path: &Path, opts: &ReadOptions) -> Result<Vec<Modality>> {
    let image = parse(path)?;
    let spatial = spatial_axes(path, &image.axes)?;
    let channel_axis = image.axes.iter().position(|a| a.kind == AxisKind::Channel);
    let time_axis = image.axes.iter().position(|a| a.kind == AxisKind::Time);
    let first = &image.levels[0];
    // Non-spatial axes: the index read along each.
    let n_channels = channel_axis.map(|a| first.shape[a]).unwrap_or(1);
    let channels: Vec<u64> = match &opts.channel {
        None => (0..n_channels).collect(),
        Some(want) => vec![pick_channel(path, want, n_channels, &image.labels)?],
    };
    let time = match (time_axis, opts.time) {
        (None, None) => None,
        (None, Some(t)) => {
            return Err(VolumeError::field(
                path,
                "time",
                format!("{t} given but the image has no `time` axis"),
            ));
        }
        (Some(a), t) => {
            let n = first.shape[a];
            match t {
                Some(t) if t < n => Some(t),
                Some(t) => {
                    return Err(VolumeError::field(
                        path,
                        "time",
                        format!(
                            "{t} is out of range: axis `{}` has {n} time points (0 to {})",
                            image.axes[a].name,
                            n - 1
                        ),
                    ));
                }
                None if n == 1 => Some(0),
                None => {
                    return Err(VolumeError::field(
                        path,
                        "time",
                        format!(
                            "axis `{}` has {n} time points; pick one with `time` (--time T, 0 to {})",
                            image.axes[a].name,
                            n - 1
                        ),
                    ));
                }
            }
        }
    };
    for (a, axis) in image.axes.iter().enumerate() {
        if axis.kind == AxisKind::Other && first.shape[a] != 1 {
            return Err(VolumeError::field(
                path,
                "axes",
                format!("axis `{}` of size {} is neither space, channel nor time", axis.name, first.shape[a]),
            ));
        }
    }
    // The level: forced, or the finest whose voxels (all channels read) fit the budget.
    let budget = opts.voxel_budget();
    let level_voxels = |l: &Level| -> Option<u64> {
        spatial.iter().try_fold(channels.len() as u64, |acc, &a| acc.checked_mul(l.shape[a]))
    };
    let index = match opts.level {
        Some(n) if n >= image.levels.len() => {
            return Err(VolumeError::field(
                path,
                "level",
                format!(
                    "{n} is out of range: the multiscale has {} levels (0 to {})",
                    image.levels.len(),
                    image.levels.len() - 1
                ),
            ));
        }
        Some(n) => n,
        None => {
            let mut order: Vec<usize> = (0..image.levels.len()).collect();
            order.sort_by_key(|&i| std::cmp::Reverse(level_voxels(&image.levels[i]).unwrap_or(u64::MAX)));
            match order.iter().copied().find(|&i| level_voxels(&image.levels[i]).is_some_and(|v| v <= budget))
            {
                Some(i) => i,
                None => {
                    let coarsest = order.last().copied().unwrap_or(0);
                    let voxels = level_voxels(&image.levels[coarsest]).unwrap_or(u64::MAX);
                    return Err(VolumeError::TooLarge { path: path.to_path_buf(), voxels, limit: budget });
                }
            }
        }
    };
    let level = &image.levels[index];
    let at = format!("multiscales[0].datasets[{index}]");
    for (a, axis) in image.axes.iter().enumerate() {
        if axis.kind != AxisKind::Space && level.shape[a] != first.shape[a] {
            return Err(VolumeError::field(
                path,
                format!("{at}.shape"),
                format!(
                    "axis `{}` has {} entries, level 0 has {}",
                    axis.name, level.shape[a], first.shape[a]
                ),
            ));
        }
    }
    let dims3 = [level.shape[spatial[0]], level.shape[spatial[1]], level.shape[spatial[2]]];
    let total = dims3
        .iter()
        .try_fold(channels.len() as u64, |acc, &d| acc.checked_mul(d))
        .ok_or_else(|| VolumeError::DimsOverflow { path: path.to_path_buf(), dims: level.shape.clone() })?;
    if total > budget {
        return Err(VolumeError::TooLarge { path: path.to_path_buf(), voxels: total, limit: budget });
    }
    let (dims, _, _) = check_dims(path, &format!("{at}.shape"), dims3, level.voxel_type, budget)?;
    check_chunks(path, &at, level, budget)?;

    // world = multiscale ∘ dataset, per space axis, in mm.
    let mut scale = [0.0; 3];
    let mut offset = [0.0; 3];
    for (o, &a) in spatial.iter().enumerate() {
        let (num, den) = image.axes[a].mm;
        scale[o] = level.scale[a] * num / den;
        offset[o] = level.translation[a] * num / den;
    }
    let affine = DMat4::from_translation(DVec3::from(offset)) * DMat4::from_scale(DVec3::from(scale));
    check_affine(path, &format!("{at}.coordinateTransformations"), &affine)?;

    let level_dir = path.join(&level.path);
    let store = zarrs::filesystem::FilesystemStore::new(path)
        .map_err(|e| VolumeError::format(path, format!("opening the Zarr store: {e}")))?;
    let array = zarrs::array::Array::open(Arc::new(store), &format!("/{}", level.path))
        .map_err(|e| VolumeError::format(&level_dir, format!("opening the array: {e}")))?;
    if array.shape() != level.shape.as_slice() {
        return Err(VolumeError::format(&level_dir, "the array's shape changed while it was read"));
    }

    let mut out = Vec::with_capacity(channels.len());
    for &c in &channels {
        opts.cancel.check()?;
        let mut fixed: Vec<Option<u64>> = vec![None; level.shape.len()];
        for (a, axis) in image.axes.iter().enumerate() {
            fixed[a] = match axis.kind {
                AxisKind::Space => None,
                AxisKind::Channel => Some(c),
                AxisKind::Time => Some(time.unwrap_or(0)),
                AxisKind::Other => Some(0),
            };
        }
        let voxels = read_channel(&array, &level_dir, level, &fixed, &spatial, dims, opts)?;
        let label = image.labels.get(c as usize).cloned().flatten().unwrap_or_else(|| format!("c{c}"));
        let name = match (&opts.name, channels.len() > 1 || channel_axis.is_some()) {
            (Some(n), true) if channels.len() > 1 => format!("{n}-{label}"),
            (Some(n), _) => n.clone(),
            (None, true) => label.clone(),
            (None, false) => super::read::file_stem(path),
        };
        let mut m = Modality::new(name, dims, voxels, affine);
        m.file_space = "OME-Zarr xyz".into();
        m.file_space_from_voxel = affine;
        m.notes = image.notes.clone();
        m.notes.push(format!(
            "OME-Zarr {} (Zarr {}), level {index} of {} (`{}`){}{}",
            image.version,
            if image.format == ZarrFormat::V2 { "v2" } else { "v3" },
            image.levels.len(),
            level.path,
            if channel_axis.is_some() { format!(", channel {c} `{label}`") } else { String::new() },
            match time {
                Some(t) if time_axis.is_some() => format!(", time {t}"),
                _ => String::new(),
            }
        ));
        out.push(m);
    }
    // Labels may repeat: make the names unique.
    let mut seen = std::collections::HashSet::new();
    for (i, m) in out.iter_mut().enumerate() {
        if !seen.insert(m.name.clone()) {
            m.name = format!("{}-{i}", m.name);
            seen.insert(m.name.clone());
        }
    }
    Ok(out)
}

/// The channel `want` names: an index or an `omero` label.
fn pick_channel(path: &Path, want: &str, n: u64, labels: &[Option<String>]) -> Result<u64> {
    let by_label = labels.iter().position(|l| l.as_deref() == Some(want)).map(|i| i as u64);
    if let Some(i) = by_label.or_else(|| want.trim().parse::<u64>().ok()).filter(|&i| i < n) {
        return Ok(i);
    }
    let names: Vec<String> = (0..n as usize)
        .map(|i| match labels.get(i).cloned().flatten() {
            Some(l) => format!("{i} `{l}`"),
            None => i.to_string(),
        })
        .collect();
    Err(VolumeError::field(
        path,
        "channel",
        format!("no channel `{want}`; the image has {n}: {}", names.join(", ")),
    ))
}

/// The array dims of the x, y and z axes.
fn spatial_axes(path: &Path, axes: &[Axis]) -> Result<[usize; 3]> {
    let space: Vec<usize> = (0..axes.len()).filter(|&a| axes[a].kind == AxisKind::Space).collect();
    if space.len() != 3 {
        return Err(VolumeError::field(
            path,
            "multiscales[0].axes",
            format!("{} space axes; mmvi reads volumes with exactly 3 (z, y, x)", space.len()),
        ));
    }
    for kind in [AxisKind::Channel, AxisKind::Time] {
        if axes.iter().filter(|a| a.kind == kind).count() > 1 {
            return Err(VolumeError::field(
                path,
                "multiscales[0].axes",
                format!("more than one {kind:?} axis"),
            ));
        }
    }
    let by_name = |n: &str| space.iter().copied().find(|&a| axes[a].name.eq_ignore_ascii_case(n));
    Ok(match (by_name("x"), by_name("y"), by_name("z")) {
        (Some(x), Some(y), Some(z)) => [x, y, z],
        _ => [space[2], space[1], space[0]],
    })
}

/// Refuses chunk shapes that would make one decoded chunk (or a shard's index) larger than the
/// voxel budget, before any chunk is read.
fn check_chunks(path: &Path, at: &str, level: &Level, budget: u64) -> Result<()> {
    if level.chunks.len() != level.shape.len() || level.chunks.contains(&0) {
        return Err(VolumeError::field(
            path,
            format!("{at} chunks"),
            format!("chunk shape {:?} does not fit the array shape {:?}", level.chunks, level.shape),
        ));
    }
    let elements = level.chunks.iter().try_fold(1u64, |a, &c| a.checked_mul(c));
    let limit = budget.max(1 << 20);
    match elements {
        Some(e) if e <= limit => Ok(()),
        _ => Err(VolumeError::field(
            path,
            format!("{at} chunks"),
            format!("chunk shape {:?} holds more than {limit} elements (the voxel budget)", level.chunks),
        )),
    }
}

/// Reads one channel (the space axes, the others fixed) in slabs along the slowest space axis,
/// checking the cancel flag between slabs, and orders it x fastest.
fn read_channel(
    array: &zarrs::array::Array<zarrs::filesystem::FilesystemStore>,
    level_dir: &Path,
    level: &Level,
    fixed: &[Option<u64>],
    spatial: &[usize; 3],
    dims: [usize; 3],
    opts: &ReadOptions,
) -> Result<Voxels> {
    // Space axes in array order: the first is the slowest.
    let mut order = *spatial;
    order.sort_unstable();
    let outer = order[0];
    let per_outer: u64 = order[1..].iter().map(|&a| level.shape[a]).product();
    let step_chunks = (SLAB_VOXELS / per_outer.max(1) / level.chunks[outer].max(1)).max(1);
    let step = level.chunks[outer].saturating_mul(step_chunks).max(1);
    let n_outer = level.shape[outer];

    macro_rules! read_as {
        ($t:ty, $variant:ident) => {{
            let mut data: Vec<$t> = Vec::new();
            let mut start = 0u64;
            while start < n_outer {
                opts.cancel.check()?;
                let end = (start + step).min(n_outer);
                let ranges: Vec<Range<u64>> = (0..level.shape.len())
                    .map(|a| match fixed[a] {
                        Some(i) => i..i + 1,
                        None if a == outer => start..end,
                        None => 0..level.shape[a],
                    })
                    .collect();
                let slab = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                    array.retrieve_array_subset::<Vec<$t>>(&ranges)
                }))
                .map_err(|_| VolumeError::format(level_dir, "the Zarr decoder failed (panicked) on a chunk"))?
                .map_err(|e| VolumeError::format(level_dir, format!("reading chunks: {e}")))?;
                let want = (end - start) * per_outer;
                if slab.len() as u64 != want {
                    return Err(VolumeError::format(
                        level_dir,
                        format!("a slab decoded to {} elements, {want} expected", slab.len()),
                    ));
                }
                data.extend_from_slice(&slab);
                start = end;
            }
            Voxels::$variant(to_xyz(data, level, spatial, dims))
        }};
    }
    Ok(match level.voxel_type {
        VoxelType::U8 => read_as!(u8, U8),
        VoxelType::I8 => read_as!(i8, I8),
        VoxelType::U16 => read_as!(u16, U16),
        VoxelType::I16 => read_as!(i16, I16),
        VoxelType::U32 => read_as!(u32, U32),
        VoxelType::I32 => read_as!(i32, I32),
        VoxelType::F32 => read_as!(f32, F32),
        VoxelType::F64 => read_as!(f64, F64),
    })
}

/// Reorders `data` (the space axes in array order, the last fastest) into x fastest, then y,
/// then z. The usual z, y, x order is already that and is returned as it is.
fn to_xyz<T: Copy + Send + Sync>(
    data: Vec<T>,
    level: &Level,
    spatial: &[usize; 3],
    dims: [usize; 3],
) -> Vec<T> {
    let mut order = *spatial;
    order.sort_unstable();
    if order == [spatial[2], spatial[1], spatial[0]] {
        return data;
    }
    // Stride in `data` of each space axis (array order, last fastest).
    let stride_of =
        |a: usize| -> usize { order.iter().filter(|&&b| b > a).map(|&b| level.shape[b] as usize).product() };
    let (sx, sy, sz) = (stride_of(spatial[0]), stride_of(spatial[1]), stride_of(spatial[2]));
    let mut out = Vec::with_capacity(data.len());
    for k in 0..dims[2] {
        for j in 0..dims[1] {
            for i in 0..dims[0] {
                out.push(data[i * sx + j * sy + k * sz]);
            }
        }
    }
    out
}

/// Reads a metadata file, at most [`MAX_METADATA_BYTES`].
fn read_json_text(p: &Path) -> Result<String> {
    super::confine::check_regular(p)?;
    let len = std::fs::metadata(p).map_err(|e| VolumeError::io(p, e))?.len();
    if len > MAX_METADATA_BYTES {
        return Err(VolumeError::format(
            p,
            format!("{len} bytes of metadata; at most {MAX_METADATA_BYTES} are read"),
        ));
    }
    let bytes = std::fs::read(p).map_err(|e| VolumeError::io(p, e))?;
    String::from_utf8(bytes).map_err(|_| VolumeError::format(p, "metadata is not UTF-8 text"))
}

fn read_json(p: &Path) -> Result<Value> {
    let text = read_json_text(p)?;
    serde_json::from_str(&text).map_err(|e| VolumeError::format(p, format!("not valid JSON: {e}")))
}

/// Parses the root's OME metadata and every level's array metadata (no chunks).
fn parse(path: &Path) -> Result<Image> {
    if !path.exists() {
        return Err(VolumeError::NotFound { path: path.to_path_buf() });
    }
    if !path.is_dir() {
        return Err(VolumeError::format(path, "an OME-Zarr image is a folder"));
    }
    let v3 = path.join("zarr.json");
    let v2 = path.join(".zattrs");
    let (format, attrs_file, ome) = if v3.is_file() {
        let root = read_json(&v3)?;
        let ome = root
            .pointer("/attributes/ome")
            .cloned()
            .ok_or_else(|| VolumeError::field(&v3, "attributes.ome", "missing: not an OME-Zarr 0.5 image"))?;
        (ZarrFormat::V3, v3, ome)
    } else if v2.is_file() {
        (ZarrFormat::V2, v2.clone(), read_json(&v2)?)
    } else {
        return Err(VolumeError::format(path, "neither `zarr.json` nor `.zattrs`: not an OME-Zarr folder"));
    };
    let f = &attrs_file;
    let ms = ome
        .get("multiscales")
        .and_then(Value::as_array)
        .and_then(|a| a.first())
        .ok_or_else(|| VolumeError::field(f, "multiscales", "missing or empty: not an OME-Zarr image"))?;
    let version = ms
        .get("version")
        .or_else(|| ome.get("version"))
        .and_then(Value::as_str)
        .unwrap_or(if format == ZarrFormat::V3 { "0.5" } else { "0.4" })
        .to_string();
    let mut notes = Vec::new();
    let axes = parse_axes(f, ms.get("axes"), &mut notes)?;
    let n = axes.len();
    let (ms_scale, ms_translation) = match ms.get("coordinateTransformations") {
        None | Some(Value::Null) => (vec![1.0; n], vec![0.0; n]),
        Some(t) => parse_transforms(f, "multiscales[0].coordinateTransformations", t, n)?,
    };
    let datasets = ms
        .get("datasets")
        .and_then(Value::as_array)
        .filter(|d| !d.is_empty())
        .ok_or_else(|| VolumeError::field(f, "multiscales[0].datasets", "missing or empty"))?;
    if datasets.len() > MAX_LEVELS {
        return Err(VolumeError::field(
            f,
            "multiscales[0].datasets",
            format!("{} levels; at most {MAX_LEVELS}", datasets.len()),
        ));
    }
    let root_real = path.canonicalize().map_err(|e| VolumeError::io(path, e))?;
    let mut levels = Vec::with_capacity(datasets.len());
    for (i, d) in datasets.iter().enumerate() {
        let at = format!("multiscales[0].datasets[{i}]");
        let rel = d
            .get("path")
            .and_then(Value::as_str)
            .ok_or_else(|| VolumeError::field(f, format!("{at}.path"), "missing or not a string"))?;
        let dir = confined_level(path, &root_real, f, &format!("{at}.path"), rel)?;
        let (scale, translation) = match d.get("coordinateTransformations") {
            Some(t) => parse_transforms(f, &format!("{at}.coordinateTransformations"), t, n)?,
            None if version.starts_with("0.1")
                || version.starts_with("0.2")
                || version.starts_with("0.3") =>
            {
                (vec![1.0; n], vec![0.0; n])
            }
            None => return Err(VolumeError::field(f, format!("{at}.coordinateTransformations"), "missing")),
        };
        // Compose: multiscale (s2, t2) after dataset (s1, t1): s2 * (s1 * i + t1) + t2.
        let scale: Vec<f64> = scale.iter().zip(&ms_scale).map(|(a, b)| a * b).collect();
        let translation: Vec<f64> = translation
            .iter()
            .zip(ms_scale.iter().zip(&ms_translation))
            .map(|(t1, (s2, t2))| s2 * t1 + t2)
            .collect();
        let (shape, chunks, voxel_type) = parse_array(&dir, format)?;
        if shape.len() != n {
            return Err(VolumeError::field(
                &dir,
                "shape",
                format!("{} dimensions, but `multiscales[0].axes` names {n} axes", shape.len()),
            ));
        }
        levels.push(Level {
            path: rel.trim_matches('/').to_string(),
            shape,
            chunks,
            voxel_type,
            scale,
            translation,
        });
    }
    let labels = ome
        .pointer("/omero/channels")
        .and_then(Value::as_array)
        .map(|cs| {
            cs.iter()
                .map(|c| {
                    c.get("label")
                        .and_then(Value::as_str)
                        .map(str::trim)
                        .filter(|l| !l.is_empty())
                        .map(String::from)
                })
                .collect()
        })
        .unwrap_or_default();
    Ok(Image { format, version, axes, levels, labels, notes })
}

/// The folder of a dataset: `rel` must be a relative path of plain names, and resolve (links
/// followed) to a folder inside the image's root.
fn confined_level(path: &Path, root_real: &Path, f: &Path, field: &str, rel: &str) -> Result<PathBuf> {
    let r = Path::new(rel.trim_end_matches('/'));
    let plain = !rel.trim().is_empty()
        && !rel.contains('\0')
        && !rel.contains('\\')
        && r.components().all(|c| matches!(c, Component::Normal(_) | Component::CurDir))
        && r.components().any(|c| matches!(c, Component::Normal(_)));
    if !plain {
        return Err(VolumeError::field(
            f,
            field,
            format!(
                "`{rel}` must name a folder inside the OME-Zarr folder (a relative path without `..`): refused"
            ),
        ));
    }
    let dir = path.join(r);
    let real = match dir.canonicalize() {
        Ok(p) => p,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(VolumeError::field(
                f,
                field,
                format!("`{rel}`: no such level folder ({})", dir.display()),
            ));
        }
        Err(e) => return Err(VolumeError::io(&dir, e)),
    };
    if !real.starts_with(root_real) || !real.is_dir() {
        return Err(VolumeError::field(
            f,
            field,
            format!("`{rel}` resolves outside the OME-Zarr folder or is not a folder: refused"),
        ));
    }
    Ok(dir)
}

fn parse_axes(f: &Path, axes: Option<&Value>, notes: &mut Vec<String>) -> Result<Vec<Axis>> {
    let field = "multiscales[0].axes";
    let list = match axes {
        Some(Value::Array(a)) if !a.is_empty() && a.len() <= MAX_AXES => a,
        Some(Value::Array(a)) => {
            return Err(VolumeError::field(f, field, format!("{} axes; 1 to {MAX_AXES} are read", a.len())));
        }
        // 0.1/0.2: always t, c, z, y, x.
        None => {
            return Ok(["t", "c", "z", "y", "x"].iter().map(|n| axis_from_name(n)).collect());
        }
        Some(_) => return Err(VolumeError::field(f, field, "not a list")),
    };
    let mut out = Vec::with_capacity(list.len());
    let mut missing_unit = false;
    for (i, a) in list.iter().enumerate() {
        let at = format!("{field}[{i}]");
        let mut axis = match a {
            Value::String(n) => axis_from_name(n),
            Value::Object(o) => {
                let name = o
                    .get("name")
                    .and_then(Value::as_str)
                    .ok_or_else(|| VolumeError::field(f, format!("{at}.name"), "missing or not a string"))?;
                let mut axis = axis_from_name(name);
                if let Some(t) = o.get("type") {
                    let t = t
                        .as_str()
                        .ok_or_else(|| VolumeError::field(f, format!("{at}.type"), "not a string"))?;
                    axis.kind = match t {
                        "space" => AxisKind::Space,
                        "channel" => AxisKind::Channel,
                        "time" => AxisKind::Time,
                        _ => AxisKind::Other,
                    };
                }
                match o.get("unit") {
                    None | Some(Value::Null) => {}
                    Some(Value::String(u)) => axis.unit = Some(u.clone()),
                    Some(_) => return Err(VolumeError::field(f, format!("{at}.unit"), "not a string")),
                }
                axis
            }
            _ => return Err(VolumeError::field(f, at, "an axis is an object with a `name` (or a name)")),
        };
        if axis.kind == AxisKind::Space {
            match &axis.unit {
                None => missing_unit = true,
                Some(u) => {
                    axis.mm = unit_mm(u).ok_or_else(|| {
                        VolumeError::field(
                            f,
                            format!("{at}.unit"),
                            format!("`{u}` is not a length unit mmvi knows"),
                        )
                    })?;
                }
            }
        }
        out.push(axis);
    }
    if missing_unit {
        notes.push("a space axis states no unit: taken as millimetres".into());
    }
    Ok(out)
}

fn axis_from_name(name: &str) -> Axis {
    let kind = match name.to_ascii_lowercase().as_str() {
        "x" | "y" | "z" => AxisKind::Space,
        "c" => AxisKind::Channel,
        "t" => AxisKind::Time,
        _ => AxisKind::Other,
    };
    Axis { name: name.to_string(), kind, mm: (1.0, 1.0), unit: None }
}

/// Millimetres per `unit` (the OME-NGFF space units, UDUNITS-2 names) as a ratio
/// `(num, den)`: a value is `v * num / den` mm, so that 0.25 micrometer is exactly 0.25 / 1000.
fn unit_mm(unit: &str) -> Option<(f64, f64)> {
    Some(match unit.trim().to_ascii_lowercase().as_str() {
        "yoctometer" => (1.0, 1e21),
        "zeptometer" => (1.0, 1e18),
        "attometer" => (1.0, 1e15),
        "femtometer" => (1.0, 1e12),
        "picometer" => (1.0, 1e9),
        "angstrom" => (1.0, 1e7),
        "nanometer" | "nm" => (1.0, 1e6),
        "micrometer" | "micron" | "um" | "µm" => (1.0, 1e3),
        "millimeter" | "mm" => (1.0, 1.0),
        "centimeter" | "cm" => (10.0, 1.0),
        "decimeter" => (100.0, 1.0),
        "meter" | "m" => (1e3, 1.0),
        "hectometer" => (1e5, 1.0),
        "kilometer" => (1e6, 1.0),
        "inch" => (25.4, 1.0),
        "foot" => (304.8, 1.0),
        "yard" => (914.4, 1.0),
        "mile" => (1_609_344.0, 1.0),
        _ => return None,
    })
}

/// A `coordinateTransformations` list: one `scale`, then at most one `translation` (the
/// `identity` transform is accepted and does nothing).
fn parse_transforms(f: &Path, field: &str, t: &Value, n: usize) -> Result<(Vec<f64>, Vec<f64>)> {
    let list = t.as_array().ok_or_else(|| VolumeError::field(f, field, "not a list"))?;
    let mut scale = None;
    let mut translation = None;
    for (i, tr) in list.iter().enumerate() {
        let at = format!("{field}[{i}]");
        let kind = tr.get("type").and_then(Value::as_str).unwrap_or("");
        let numbers = |key: &str| -> Result<Vec<f64>> {
            let v = tr.get(key).and_then(Value::as_array).ok_or_else(|| {
                VolumeError::field(
                    f,
                    format!("{at}.{key}"),
                    "missing or not a list (a `path` to a binary is not read)",
                )
            })?;
            let nums: Option<Vec<f64>> = v.iter().map(Value::as_f64).collect();
            match nums {
                Some(nums) if nums.len() == n && nums.iter().all(|x| x.is_finite()) => Ok(nums),
                _ => Err(VolumeError::field(
                    f,
                    format!("{at}.{key}"),
                    format!("must be {n} finite numbers, one per axis"),
                )),
            }
        };
        match kind {
            "scale" if scale.is_none() && translation.is_none() => {
                let s = numbers("scale")?;
                if s.contains(&0.0) {
                    return Err(VolumeError::field(f, format!("{at}.scale"), "a scale of 0"));
                }
                scale = Some(s);
            }
            "translation" if translation.is_none() && scale.is_some() => {
                translation = Some(numbers("translation")?)
            }
            "identity" => {}
            "scale" | "translation" => {
                return Err(VolumeError::field(
                    f,
                    at,
                    "one `scale`, then at most one `translation`, are allowed",
                ));
            }
            other => {
                return Err(VolumeError::field(
                    f,
                    format!("{at}.type"),
                    format!("`{other}`: only `scale` and `translation` are read"),
                ));
            }
        }
    }
    Ok((scale.unwrap_or_else(|| vec![1.0; n]), translation.unwrap_or_else(|| vec![0.0; n])))
}

/// A level's array metadata: shape, chunk shape (a v3 shard's inner chunks when sharded) and
/// the element type.
fn parse_array(dir: &Path, format: ZarrFormat) -> Result<(Vec<u64>, Vec<u64>, VoxelType)> {
    let (file, meta) = match format {
        ZarrFormat::V2 => {
            let p = dir.join(".zarray");
            let v = read_json(&p)?;
            (p, v)
        }
        ZarrFormat::V3 => {
            let p = dir.join("zarr.json");
            let v = read_json(&p)?;
            (p, v)
        }
    };
    let f = &file;
    let u64s = |v: Option<&Value>, field: &str| -> Result<Vec<u64>> {
        let a = v
            .and_then(Value::as_array)
            .ok_or_else(|| VolumeError::field(f, field, "missing or not a list"))?;
        if a.is_empty() || a.len() > MAX_AXES {
            return Err(VolumeError::field(
                f,
                field,
                format!("{} entries; 1 to {MAX_AXES} are read", a.len()),
            ));
        }
        a.iter()
            .map(|x| x.as_u64().ok_or_else(|| VolumeError::field(f, field, format!("{x} is not a size"))))
            .collect()
    };
    let shape = u64s(meta.get("shape"), "shape")?;
    let (chunks, type_name) = match format {
        ZarrFormat::V2 => {
            let dtype = meta.get("dtype").and_then(Value::as_str).ok_or_else(|| {
                VolumeError::field(f, "dtype", "missing or not a string (structured types are not read)")
            })?;
            if meta.get("order").and_then(Value::as_str) == Some("F") {
                return Err(VolumeError::field(f, "order", "`F` (Fortran order) is not read; only `C`"));
            }
            (u64s(meta.get("chunks"), "chunks")?, dtype.to_string())
        }
        ZarrFormat::V3 => {
            if meta.get("node_type").and_then(Value::as_str) != Some("array") {
                return Err(VolumeError::field(f, "node_type", "not an array"));
            }
            let grid = meta.pointer("/chunk_grid/configuration/chunk_shape");
            let mut chunks = u64s(grid, "chunk_grid.configuration.chunk_shape")?;
            // Sharded: the inner chunks are what is decoded; the shard's index is checked too.
            if let Some(codecs) = meta.get("codecs").and_then(Value::as_array) {
                for c in codecs {
                    if c.get("name").and_then(Value::as_str) == Some("sharding_indexed") {
                        let inner = u64s(
                            c.pointer("/configuration/chunk_shape"),
                            "codecs.sharding_indexed.chunk_shape",
                        )?;
                        if inner.len() != chunks.len() || inner.contains(&0) {
                            return Err(VolumeError::field(
                                f,
                                "codecs.sharding_indexed.chunk_shape",
                                "does not fit the shard",
                            ));
                        }
                        let per_shard = chunks
                            .iter()
                            .zip(&inner)
                            .try_fold(1u64, |a, (s, i)| a.checked_mul(s.div_ceil(*i)));
                        if per_shard.is_none_or(|p| p > 1 << 20) {
                            return Err(VolumeError::field(
                                f,
                                "codecs.sharding_indexed.chunk_shape",
                                "more than 2^20 inner chunks per shard",
                            ));
                        }
                        chunks = inner;
                    }
                }
            }
            let dt = meta.get("data_type").and_then(Value::as_str).ok_or_else(|| {
                VolumeError::field(f, "data_type", "missing or not a string (extension types are not read)")
            })?;
            (chunks, dt.to_string())
        }
    };
    let field = if format == ZarrFormat::V2 { "dtype" } else { "data_type" };
    let voxel_type = zarr_type(&type_name).ok_or_else(|| {
        VolumeError::field(
            f,
            field,
            format!("`{type_name}` is not read (mmvi reads uint8, int8, uint16, int16, uint32, int32, float32, float64)"),
        )
    })?;
    Ok((shape, chunks, voxel_type))
}

/// The voxel type of a Zarr v2 `dtype` (`<u2`, `|u1`, `>f4`, ...) or v3 `data_type`.
fn zarr_type(t: &str) -> Option<VoxelType> {
    let t = t.trim();
    let core = match t.as_bytes().first() {
        Some(b'<' | b'>' | b'|' | b'=') => &t[1..],
        _ => t,
    };
    Some(match core {
        "u1" | "uint8" => VoxelType::U8,
        "i1" | "int8" => VoxelType::I8,
        "u2" | "uint16" => VoxelType::U16,
        "i2" | "int16" => VoxelType::I16,
        "u4" | "uint32" => VoxelType::U32,
        "i4" | "int32" => VoxelType::I32,
        "f4" | "float32" => VoxelType::F32,
        "f8" | "float64" => VoxelType::F64,
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::volume::header_fuzz::mutate_bytes;
    use proptest::prelude::*;

    fn copy_dir(from: &Path, to: &Path) {
        std::fs::create_dir_all(to).unwrap();
        for e in std::fs::read_dir(from).unwrap() {
            let e = e.unwrap();
            if e.file_type().unwrap().is_dir() {
                copy_dir(&e.path(), &to.join(e.file_name()));
            } else {
                std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
            }
        }
    }

    fn fixture(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/ome_zarr").join(name)
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 128, ..ProptestConfig::default() })]

        /// Mutated and truncated metadata and chunks (bytes overwritten, removed, inserted, the
        /// file cut) of the v2 and the sharded v3 fixture: an error or modalities whose voxel
        /// counts match their dims, never a panic.
        #[test]
        fn ome_zarr_reader_never_panics_on_mutated_images(
            ops in proptest::collection::vec((any::<usize>(), any::<u8>(), any::<u8>()), 1..8),
            which in 0usize..8,
        ) {
            let (image, file) = [
                ("three_channels_v04.zarr", ".zattrs"),
                ("three_channels_v04.zarr", "s0/.zarray"),
                ("three_channels_v04.zarr", "s0/0/0/0/0"),
                ("three_channels_v04.zarr", "s1/1/1/0/0"),
                ("translation_v05.zarr", "zarr.json"),
                ("translation_v05.zarr", "s0/zarr.json"),
                ("translation_v05.zarr", "s0/c/0/0/0"),
                ("time_v04.zarr", "s0/0/0/0/0/0"),
            ][which];
            let dir = tempfile::tempdir().unwrap();
            let root = dir.path().join(image);
            copy_dir(&fixture(image), &root);
            let target = root.join(file);
            let mut bytes = std::fs::read(&target).unwrap();
            mutate_bytes(&mut bytes, &ops);
            std::fs::write(&target, &bytes).unwrap();
            let opts = ReadOptions { max_voxels: Some(1 << 16), level: Some(0), time: Some(1), ..Default::default() };
            let opts = if image == "time_v04.zarr" { opts } else { ReadOptions { time: None, ..opts } };
            if let Ok(ms) = read_ome_zarr(&root, &opts) {
                for m in ms {
                    prop_assert_eq!(m.voxel_count(), m.voxels.len());
                }
            }
        }
    }

    #[test]
    fn ome_zarr_units_and_types() {
        assert_eq!(unit_mm("micrometer"), Some((1.0, 1e3)));
        assert_eq!(unit_mm("millimeter"), Some((1.0, 1.0)));
        assert_eq!(unit_mm("second"), None);
        assert_eq!(zarr_type("<u2"), Some(VoxelType::U16));
        assert_eq!(zarr_type(">f4"), Some(VoxelType::F32));
        assert_eq!(zarr_type("|u1"), Some(VoxelType::U8));
        assert_eq!(zarr_type("int16"), Some(VoxelType::I16));
        assert_eq!(zarr_type("<i8"), None);
        assert_eq!(zarr_type("float16"), None);
    }

    #[test]
    fn ome_zarr_axis_order_is_mapped_to_x_fastest() {
        // Array order x, y, z (x slowest): shape [2, 3, 4].
        let level = Level {
            path: "0".into(),
            shape: vec![2, 3, 4],
            chunks: vec![2, 3, 4],
            voxel_type: VoxelType::U8,
            scale: vec![1.0; 3],
            translation: vec![0.0; 3],
        };
        let data: Vec<u32> = (0..24).collect(); // value = x*12 + y*4 + z
        let out = to_xyz(data, &level, &[0, 1, 2], [2, 3, 4]);
        for z in 0..4 {
            for y in 0..3 {
                for x in 0..2 {
                    assert_eq!(out[x + 2 * (y + 3 * z)], (x * 12 + y * 4 + z) as u32);
                }
            }
        }
    }
}
