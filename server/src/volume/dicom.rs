//! DICOM series reader (dicom-rs's `dicom-object`): a folder of single-frame image files, or
//! one file.
//!
//! The files are grouped by Series Instance UID; with several series in the folder one is
//! picked by UID or Series Description (`series` in a manifest entry, [`ReadOptions::series`]),
//! otherwise the error lists them. Slices are ordered by Image Position (Patient) along the
//! slice normal (the cross product of the two Image Orientation (Patient) vectors), not by file
//! name or Instance Number. The slice step comes from the positions and must be even (a missing
//! slice, two slices at one position and uneven steps are refused with the positions). Pixel
//! Spacing gives the in-plane spacing (rows first, as DICOM orders it). Rescale Slope/Intercept
//! are applied; the unit is `HU` for CT. Every slice must have the same size, orientation,
//! spacing and pixel format.
//!
//! Frames: DICOM's patient space is LPS mm; `file_space` is `LPS`, `file_space_from_voxel` has
//! the row direction · column spacing, the column direction · row spacing and the step between
//! slice positions as columns and the first slice's position as origin; `world_from_voxel` is
//! that in RAS. Voxel (i, j, k) is column i, row j of the k-th slice along the normal.
//!
//! Pixel data must be native (uncompressed: implicit or explicit VR little endian); compressed
//! transfer syntaxes and multi-frame objects are refused with a message that says so.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use dicom_object::{DefaultDicomObject, OpenFileOptions, Tag};
use glam::{DMat4, DVec3};

use super::read::{check_affine, check_dims, decode_voxels};
use super::{Modality, ReadOptions, Result, VolumeError, VoxelType, Voxels};

/// Most files looked at in one folder.
const MAX_FILES: usize = 100_000;
/// Largest single DICOM file read (a 4096² 32-bit slice is 64 MiB).
const MAX_FILE_BYTES: u64 = 1 << 30;

const MODALITY: Tag = Tag(0x0008, 0x0060);
const SERIES_DESCRIPTION: Tag = Tag(0x0008, 0x103E);
const SLICE_THICKNESS: Tag = Tag(0x0018, 0x0050);
const SERIES_INSTANCE_UID: Tag = Tag(0x0020, 0x000E);
const IMAGE_POSITION_PATIENT: Tag = Tag(0x0020, 0x0032);
const IMAGE_ORIENTATION_PATIENT: Tag = Tag(0x0020, 0x0037);
const SAMPLES_PER_PIXEL: Tag = Tag(0x0028, 0x0002);
const NUMBER_OF_FRAMES: Tag = Tag(0x0028, 0x0008);
const ROWS: Tag = Tag(0x0028, 0x0010);
const COLUMNS: Tag = Tag(0x0028, 0x0011);
const PIXEL_SPACING: Tag = Tag(0x0028, 0x0030);
const BITS_ALLOCATED: Tag = Tag(0x0028, 0x0100);
const BITS_STORED: Tag = Tag(0x0028, 0x0101);
const PIXEL_REPRESENTATION: Tag = Tag(0x0028, 0x0103);
const RESCALE_INTERCEPT: Tag = Tag(0x0028, 0x1052);
const RESCALE_SLOPE: Tag = Tag(0x0028, 0x1053);
const PIXEL_DATA: Tag = Tag(0x7FE0, 0x0010);

/// One image slice, its pixels not yet decoded.
struct Slice {
    file: PathBuf,
    series: String,
    description: String,
    modality: String,
    position: DVec3,
    row_dir: DVec3,
    col_dir: DVec3,
    /// (between rows, between columns), as DICOM orders Pixel Spacing.
    pixel_spacing: [f64; 2],
    thickness: Option<f64>,
    rows: u64,
    cols: u64,
    voxel_type: VoxelType,
    bits_stored: u16,
    slope: f64,
    inter: f64,
    pixels: Vec<u8>,
}

fn str_of(obj: &DefaultDicomObject, tag: Tag) -> Option<String> {
    obj.element_opt(tag).ok().flatten().and_then(|e| e.to_str().ok()).map(|s| s.trim().to_string())
}

fn floats_of(obj: &DefaultDicomObject, tag: Tag) -> Option<Vec<f64>> {
    obj.element_opt(tag).ok().flatten().and_then(|e| e.to_multi_float64().ok())
}

fn int_of(obj: &DefaultDicomObject, tag: Tag) -> Option<i64> {
    obj.element_opt(tag).ok().flatten().and_then(|e| e.to_int::<i64>().ok())
}

/// Reads one file's header and pixel bytes. `Ok(None)`: a DICOM object without pixel data (a
/// report, a presentation state), skipped in folders.
fn read_slice(file: &Path) -> Result<Option<Slice>> {
    check_element_lengths(file)?;
    let obj = OpenFileOptions::new()
        .open_file(file)
        .map_err(|e| VolumeError::format(file, format!("not a readable DICOM file: {e}")))?;
    let field = |name: &str, m: String| VolumeError::field(file, name, m);
    let Some(pixel) = obj.element_opt(PIXEL_DATA).ok().flatten() else {
        return Ok(None);
    };
    if let Some(n) = int_of(&obj, NUMBER_OF_FRAMES) {
        if n > 1 {
            return Err(field("NumberOfFrames", format!("{n}: multi-frame objects are not supported yet")));
        }
    }
    let samples = int_of(&obj, SAMPLES_PER_PIXEL).unwrap_or(1);
    if samples != 1 {
        return Err(field("SamplesPerPixel", format!("{samples}: only grayscale images are supported")));
    }
    let need =
        |tag: Tag, name: &str| int_of(&obj, tag).ok_or_else(|| field(name, "missing (required)".into()));
    let rows = need(ROWS, "Rows")?;
    let cols = need(COLUMNS, "Columns")?;
    let bits = need(BITS_ALLOCATED, "BitsAllocated")?;
    let signed = int_of(&obj, PIXEL_REPRESENTATION).unwrap_or(0) == 1;
    let voxel_type = match (bits, signed) {
        (8, false) => VoxelType::U8,
        (8, true) => VoxelType::I8,
        (16, false) => VoxelType::U16,
        (16, true) => VoxelType::I16,
        (32, false) => VoxelType::U32,
        (32, true) => VoxelType::I32,
        _ => {
            return Err(VolumeError::UnknownType {
                path: file.to_path_buf(),
                name: format!("BitsAllocated {bits}"),
            });
        }
    };
    let bits_stored = int_of(&obj, BITS_STORED).unwrap_or(bits).clamp(1, bits) as u16;
    let vec3 = |tag: Tag, name: &str, n: usize| -> Result<Vec<f64>> {
        let v = floats_of(&obj, tag).ok_or_else(|| field(name, "missing (required)".into()))?;
        if v.len() != n || !v.iter().all(|x| x.is_finite()) {
            return Err(field(name, format!("{v:?}: expected {n} finite numbers")));
        }
        Ok(v)
    };
    let ipp = vec3(IMAGE_POSITION_PATIENT, "ImagePositionPatient", 3)?;
    let iop = vec3(IMAGE_ORIENTATION_PATIENT, "ImageOrientationPatient", 6)?;
    let ps = vec3(PIXEL_SPACING, "PixelSpacing", 2)?;
    if ps.iter().any(|v| *v <= 0.0) {
        return Err(field("PixelSpacing", format!("{ps:?}: need two numbers > 0")));
    }
    let row_dir = DVec3::new(iop[0], iop[1], iop[2]);
    let col_dir = DVec3::new(iop[3], iop[4], iop[5]);
    if (row_dir.length() - 1.0).abs() > 1e-3
        || (col_dir.length() - 1.0).abs() > 1e-3
        || row_dir.dot(col_dir).abs() > 1e-3
    {
        return Err(field("ImageOrientationPatient", format!("{iop:?}: not two orthogonal unit vectors")));
    }
    let slope = floats_of(&obj, RESCALE_SLOPE).and_then(|v| v.first().copied()).unwrap_or(1.0);
    let inter = floats_of(&obj, RESCALE_INTERCEPT).and_then(|v| v.first().copied()).unwrap_or(0.0);
    if !slope.is_finite() || slope == 0.0 || !inter.is_finite() {
        return Err(field(
            "RescaleSlope",
            format!("slope {slope}, intercept {inter}: need finite numbers, slope ≠ 0"),
        ));
    }
    let pixels = match pixel.to_bytes() {
        Ok(b) => b.into_owned(),
        Err(_) => {
            let ts = obj.meta().transfer_syntax().trim_end_matches('\0').to_string();
            return Err(field(
                "TransferSyntaxUID",
                format!(
                    "{ts}: compressed (encapsulated) pixel data is not supported; store the series uncompressed"
                ),
            ));
        }
    };
    let thickness = floats_of(&obj, SLICE_THICKNESS)
        .and_then(|v| v.first().copied())
        .filter(|t| t.is_finite() && *t > 0.0);
    Ok(Some(Slice {
        file: file.to_path_buf(),
        series: str_of(&obj, SERIES_INSTANCE_UID).unwrap_or_default(),
        description: str_of(&obj, SERIES_DESCRIPTION).unwrap_or_default(),
        modality: str_of(&obj, MODALITY).unwrap_or_default(),
        position: DVec3::new(ipp[0], ipp[1], ipp[2]),
        row_dir,
        col_dir,
        pixel_spacing: [ps[0], ps[1]],
        thickness,
        rows: rows.max(0) as u64,
        cols: cols.max(0) as u64,
        voxel_type,
        bits_stored,
        slope,
        inter,
        pixels,
    }))
}

/// True when the file starts with the DICOM preamble and magic (`DICM` at byte 128).
/// Value representations whose explicit-VR header has a 4-byte length (after 2 reserved bytes).
const LONG_VRS: [&[u8; 2]; 13] =
    [b"OB", b"OD", b"OF", b"OL", b"OV", b"OW", b"SQ", b"SV", b"UC", b"UN", b"UR", b"UT", b"UV"];
const UNDEFINED_LENGTH: u32 = 0xFFFF_FFFF;

/// Walks the element headers of a Part 10 file before the parser sees it, refusing an element
/// that declares more bytes than the file has left: the parser allocates (and zeroes) a value
/// of the declared length before it reads, so a 1 KiB file could otherwise cost 4 GiB and
/// seconds. Sequences (and items) are entered, not skipped, so nested elements are checked
/// too; encapsulated pixel data ends the walk (the reader refuses it anyway), and so does a
/// deflated data set (its bytes are not element headers).
fn check_element_lengths(file: &Path) -> Result<()> {
    let size = std::fs::metadata(file).map_err(|e| VolumeError::io(file, e))?.len();
    if size > MAX_FILE_BYTES {
        return Err(VolumeError::format(
            file,
            format!("{size} bytes: a DICOM file over {MAX_FILE_BYTES} bytes is refused"),
        ));
    }
    let b = std::fs::read(file).map_err(|e| VolumeError::io(file, e))?;
    let bad = |pos: usize, msg: String| VolumeError::format(file, format!("at byte {pos}: {msg}"));
    if b.len() < 132 || &b[128..132] != b"DICM" {
        return Ok(()); // not Part 10: the parser says so
    }
    let mut pos = 132;
    let mut explicit = true;
    let mut big = false;
    let mut in_meta = true;
    let mut syntax = String::new();
    while pos + 8 <= b.len() {
        let u16_at = |i: usize, big: bool| {
            let v = [b[i], b[i + 1]];
            if big { u16::from_be_bytes(v) } else { u16::from_le_bytes(v) }
        };
        let u32_at = |i: usize, big: bool| {
            let v = [b[i], b[i + 1], b[i + 2], b[i + 3]];
            if big { u32::from_be_bytes(v) } else { u32::from_le_bytes(v) }
        };
        // The meta group is always explicit VR little endian; the data set follows its syntax.
        let group_le = u16::from_le_bytes([b[pos], b[pos + 1]]);
        if in_meta && group_le != 0x0002 {
            in_meta = false;
            match syntax.trim_end_matches(['\0', ' ']) {
                "1.2.840.10008.1.2" => explicit = false,
                "1.2.840.10008.1.2.2" => big = true,
                "1.2.840.10008.1.2.1.99" => return Ok(()),
                _ => {}
            }
        }
        let (group, elem) = (u16_at(pos, big), u16_at(pos + 2, big));
        if group == 0xFFFE {
            // Item or delimiter: an 8-byte header; an item's contents are elements.
            pos += 8;
            continue;
        }
        let (header, len, vr) = if explicit {
            let vr = [b[pos + 4], b[pos + 5]];
            if LONG_VRS.contains(&&vr) {
                if pos + 12 > b.len() {
                    return Err(bad(pos, format!("element ({group:04X},{elem:04X}) is cut short")));
                }
                (12, u32_at(pos + 8, big), Some(vr))
            } else {
                (8, u16_at(pos + 6, big) as u32, Some(vr))
            }
        } else {
            (8, u32_at(pos + 4, big), None)
        };
        let start = pos + header;
        if len == UNDEFINED_LENGTH {
            if (group, elem) == (0x7FE0, 0x0010) {
                return Ok(()); // encapsulated (compressed) pixel data
            }
            pos = start; // a sequence or UN of undefined length: its items follow
            continue;
        }
        let left = b.len().saturating_sub(start);
        if len as usize > left {
            return Err(bad(
                pos,
                format!(
                    "element ({group:04X},{elem:04X}) declares {len} bytes, but only {left} are left in the file"
                ),
            ));
        }
        if vr == Some(*b"SQ") {
            pos = start; // enter the sequence: its items and their elements are checked too
            continue;
        }
        if in_meta && (group, elem) == (0x0002, 0x0010) {
            syntax = String::from_utf8_lossy(&b[start..start + len as usize]).into_owned();
        }
        pos = start + len as usize;
    }
    Ok(())
}

fn looks_like_dicom(path: &Path) -> bool {
    use std::io::Read;
    let mut b = [0u8; 132];
    std::fs::File::open(path).and_then(|mut f| f.read_exact(&mut b)).is_ok() && &b[128..132] == b"DICM"
}

/// The files of a folder (and its subfolders), sorted, skipping hidden ones and `DICOMDIR`.
fn list_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let entries = std::fs::read_dir(&d).map_err(|e| VolumeError::io(&d, e))?;
        for e in entries {
            let e = e.map_err(|e| VolumeError::io(&d, e))?;
            let name = e.file_name().to_string_lossy().into_owned();
            if name.starts_with('.') || name.eq_ignore_ascii_case("DICOMDIR") {
                continue;
            }
            let ft = e.file_type().map_err(|err| VolumeError::io(e.path(), err))?;
            if ft.is_dir() {
                stack.push(e.path());
            } else if ft.is_file() {
                out.push(e.path());
                if out.len() > MAX_FILES {
                    return Err(VolumeError::format(dir, format!("more than {MAX_FILES} files")));
                }
            }
        }
    }
    out.sort();
    Ok(out)
}

/// Reads a DICOM series from a folder, or the single image of one file.
pub fn read_dicom(path: &Path, opts: &ReadOptions) -> Result<Modality> {
    let files = if path.is_dir() { list_files(path)? } else { vec![path.to_path_buf()] };
    let mut series: BTreeMap<String, Vec<Slice>> = BTreeMap::new();
    let mut skipped = 0usize;
    for f in &files {
        opts.cancel.check()?;
        if path.is_dir() && !looks_like_dicom(f) {
            skipped += 1;
            continue;
        }
        match read_slice(f)? {
            Some(s) => series.entry(s.series.clone()).or_default().push(s),
            None if path.is_dir() => skipped += 1,
            None => return Err(VolumeError::format(f, "a DICOM object without pixel data (not an image)")),
        }
    }
    if series.is_empty() {
        return Err(VolumeError::format(
            path,
            format!("no DICOM image in {} files ({skipped} skipped: not DICOM or not an image)", files.len()),
        ));
    }
    let list = |series: &BTreeMap<String, Vec<Slice>>| {
        series
            .iter()
            .map(|(uid, s)| format!("{uid} ({} `{}`, {} slices)", s[0].modality, s[0].description, s.len()))
            .collect::<Vec<_>>()
            .join("; ")
    };
    let uid = match &opts.series {
        Some(want) => series
            .iter()
            .find(|(uid, s)| *uid == want || s[0].description == *want)
            .map(|(uid, _)| uid.clone())
            .ok_or_else(|| {
                VolumeError::field(
                    path,
                    "series",
                    format!("no series `{want}`; the folder holds: {}", list(&series)),
                )
            })?,
        None if series.len() == 1 => series.keys().next().cloned().unwrap_or_default(),
        None => {
            return Err(VolumeError::field(
                path,
                "series",
                format!(
                    "{} series in the folder; pick one by UID or description (`series` in a manifest): {}",
                    series.len(),
                    list(&series)
                ),
            ));
        }
    };
    let slices = series.remove(&uid).unwrap_or_default();
    let mut m = assemble(path, slices, opts)?;
    if skipped > 0 {
        m.notes.push(format!("{skipped} files skipped (not DICOM or not an image)"));
    }
    if !series.is_empty() {
        m.notes.push(format!("series {uid} of {}", series.len() + 1));
    }
    Ok(m)
}

/// Orders the slices of one series along the normal, checks them and builds the modality.
fn assemble(path: &Path, mut slices: Vec<Slice>, opts: &ReadOptions) -> Result<Modality> {
    let first = &slices[0];
    for s in &slices[1..] {
        let differs = |what: &str, a: String, b: String| {
            VolumeError::field(
                &s.file,
                what,
                format!(
                    "{b} differs from {a} in {} (one series needs one size and orientation)",
                    first.file.display()
                ),
            )
        };
        if (s.rows, s.cols) != (first.rows, first.cols) {
            return Err(differs(
                "Rows/Columns",
                format!("{}x{}", first.cols, first.rows),
                format!("{}x{}", s.cols, s.rows),
            ));
        }
        if s.voxel_type != first.voxel_type {
            return Err(differs("BitsAllocated", first.voxel_type.name().into(), s.voxel_type.name().into()));
        }
        if (s.row_dir - first.row_dir).abs().max_element() > 1e-4
            || (s.col_dir - first.col_dir).abs().max_element() > 1e-4
        {
            return Err(differs(
                "ImageOrientationPatient",
                format!("{:?} {:?}", first.row_dir, first.col_dir),
                format!("{:?} {:?}", s.row_dir, s.col_dir),
            ));
        }
        if (s.pixel_spacing[0] - first.pixel_spacing[0]).abs() > 1e-6
            || (s.pixel_spacing[1] - first.pixel_spacing[1]).abs() > 1e-6
        {
            return Err(differs(
                "PixelSpacing",
                format!("{:?}", first.pixel_spacing),
                format!("{:?}", s.pixel_spacing),
            ));
        }
    }
    let normal = first.row_dir.cross(first.col_dir);
    slices.sort_by(|a, b| a.position.dot(normal).total_cmp(&b.position.dot(normal)));
    let n = slices.len();
    let dist: Vec<f64> = slices.iter().map(|s| s.position.dot(normal)).collect();
    let step = if n > 1 {
        let steps: Vec<f64> = dist.windows(2).map(|w| w[1] - w[0]).collect();
        let min = steps.iter().cloned().fold(f64::INFINITY, f64::min);
        let max = steps.iter().cloned().fold(0.0, f64::max);
        if min < 1e-4 {
            let i = steps.iter().position(|&d| d < 1e-4).unwrap_or(0);
            return Err(VolumeError::field(
                &slices[i + 1].file,
                "ImagePositionPatient",
                format!(
                    "at the same position ({:.4} mm along the normal) as {}",
                    dist[i],
                    slices[i].file.display()
                ),
            ));
        }
        if max - min > 1e-3 * max.max(1.0) {
            let (i, &big) = steps.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).unwrap_or((0, &max));
            let what = if big > 1.5 * min { "a slice is missing" } else { "uneven slice spacing" };
            return Err(VolumeError::field(
                path,
                "ImagePositionPatient",
                format!(
                    "{what}: steps from {min:.4} to {max:.4} mm along the normal (between {:.4} and {:.4} mm, {} and {})",
                    dist[i],
                    dist[i + 1],
                    slices[i].file.display(),
                    slices[i + 1].file.display()
                ),
            ));
        }
        (slices[n - 1].position - slices[0].position) / (n - 1) as f64
    } else {
        normal * slices[0].thickness.unwrap_or(1.0)
    };
    let first = &slices[0];
    let (dims, count, nbytes) = check_dims(
        path,
        "Rows/Columns",
        [first.cols, first.rows, n as u64],
        first.voxel_type,
        opts.voxel_budget(),
    )?;
    let per_slice = (nbytes / n as u64) as usize;
    let mut bytes = Vec::with_capacity(nbytes as usize);
    for s in &slices {
        if s.pixels.len() < per_slice {
            return Err(VolumeError::Truncated {
                path: s.file.clone(),
                expected: per_slice as u64,
                found: s.pixels.len() as u64,
            });
        }
        bytes.extend_from_slice(&s.pixels[..per_slice]);
    }
    // dicom-rs holds native pixel data in the machine's byte order.
    let mut voxels = decode_voxels(first.voxel_type, &bytes, cfg!(target_endian = "little"));
    drop(bytes);
    sign_extend(&mut voxels, first.bits_stored);
    let lps = DMat4::from_cols(
        (first.row_dir * first.pixel_spacing[1]).extend(0.0),
        (first.col_dir * first.pixel_spacing[0]).extend(0.0),
        step.extend(0.0),
        first.position.extend(1.0),
    );
    check_affine(path, "ImagePositionPatient", &lps)?;
    let world = DMat4::from_scale(DVec3::new(-1.0, -1.0, 1.0)) * lps;
    let same_scaling = slices.iter().all(|s| (s.slope, s.inter) == (first.slope, first.inter));
    let modality = first.modality.clone();
    let description = first.description.clone();
    let (voxels, slope, inter) = if same_scaling {
        (voxels, first.slope, first.inter)
    } else {
        // Per-slice rescale: apply it, store real values.
        let per = count / n;
        let mut out = Vec::with_capacity(count);
        for (k, s) in slices.iter().enumerate() {
            for i in 0..per {
                out.push((s.slope * voxels.get_f64(k * per + i) + s.inter) as f32);
            }
        }
        (Voxels::F32(out), 1.0, 0.0)
    };
    let mut m = Modality::new(super::read::file_stem(path), dims, voxels, world);
    m.file_space = "LPS".into();
    m.file_space_from_voxel = lps;
    if (slope, inter) != (1.0, 0.0) {
        m = m.with_scaling(slope, inter);
    }
    if modality.eq_ignore_ascii_case("CT") {
        m.unit = Some("HU".into());
    }
    if !description.is_empty() {
        m.notes.push(format!("{modality} series `{description}`"));
    }
    if !same_scaling {
        m.notes
            .push("Rescale Slope/Intercept differ between slices: applied per slice (stored as f32)".into());
    }
    Ok(m)
}

/// Signed pixels stored in fewer bits than allocated (12 of 16): the sign bit is bit
/// `bits_stored - 1`; extend it through the unused high bits.
fn sign_extend(v: &mut Voxels, bits_stored: u16) {
    match v {
        Voxels::I16(d) if bits_stored < 16 => {
            let shift = 16 - bits_stored as u32;
            d.iter_mut().for_each(|x| *x = (*x << shift) >> shift);
        }
        Voxels::I32(d) if bits_stored < 32 => {
            let shift = 32 - bits_stored as u32;
            d.iter_mut().for_each(|x| *x = (*x << shift) >> shift);
        }
        Voxels::I8(d) if bits_stored < 8 => {
            let shift = 8 - bits_stored as u32;
            d.iter_mut().for_each(|x| *x = (*x << shift) >> shift);
        }
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::volume::header_fuzz::mutate_bytes;
    use proptest::prelude::*;

    fn fixture(name: &str) -> Vec<u8> {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/dicom/ct_series").join(name);
        std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
    }

    /// A 1.3 KB slice whose Pixel Data declares 4 GiB is refused before the parser allocates
    /// for it, naming the element.
    #[test]
    fn dicom_element_longer_than_the_file_is_refused_before_parsing() {
        let dir = tempfile::tempdir().unwrap();
        let mut b = fixture("CT0000.dcm");
        let at = b.windows(4).rposition(|w| w == [0xE0, 0x7F, 0x10, 0x00]).expect("pixel data tag");
        // Explicit VR little endian: tag, "OW", 2 reserved bytes, the 4-byte length.
        b[at + 8..at + 12].copy_from_slice(&0xFFFF_FFF0u32.to_le_bytes());
        let p = dir.path().join("big.dcm");
        std::fs::write(&p, &b).unwrap();
        // The message is the walk's, not the parser's: it refused before the parser ran.
        let e = read_dicom(&p, &ReadOptions::default()).unwrap_err().to_string();
        assert!(e.contains("(7FE0,0010) declares 4294967280 bytes"), "{e}");
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

        /// Mutated and truncated slices (bytes overwritten, removed, inserted, the file cut),
        /// read alone and inside a folder beside good slices: an error or a volume whose voxel
        /// count matches its dims, never a panic.
        #[test]
        fn dicom_reader_never_panics_on_mutated_files(
            ops in proptest::collection::vec((any::<usize>(), any::<u8>(), any::<u8>()), 1..10),
            which in 0usize..10,
        ) {
            let dir = tempfile::tempdir().unwrap();
            for k in 0..10 {
                std::fs::write(dir.path().join(format!("CT{k:04}.dcm")), fixture(&format!("CT{k:04}.dcm"))).unwrap();
            }
            let target = dir.path().join(format!("CT{which:04}.dcm"));
            let mut bytes = std::fs::read(&target).unwrap();
            mutate_bytes(&mut bytes, &ops);
            std::fs::write(&target, &bytes).unwrap();
            let opts = ReadOptions { max_voxels: Some(1 << 16), ..Default::default() };
            for path in [target.as_path(), dir.path()] {
                if let Ok(m) = read_dicom(path, &opts) {
                    prop_assert_eq!(m.voxel_count(), m.voxels.len());
                }
            }
        }
    }
}
