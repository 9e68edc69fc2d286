//! MetaImage reader (ITK's MetaIO format: `.mha` with the data attached, `.mhd` with the data
//! in other files) and writer.
//!
//! Reads `ObjectType`, `NDims` (3), `DimSize`, `ElementType` (`MET_UCHAR` … `MET_DOUBLE`),
//! `ElementNumberOfChannels` (1), `BinaryData` (binary only), `BinaryDataByteOrderMSB` (or
//! `ElementByteOrderMSB`), `CompressedData` (zlib) with `CompressedDataSize`, `HeaderSize`
//! (`-1`: the data ends the file), `TransformMatrix` (or `Rotation`/`Orientation`), `Offset`
//! (or `Position`/`Origin`), `ElementSpacing` (else `ElementSize`), `AnatomicalOrientation` and
//! `ElementDataFile`: `LOCAL` (after the header), one file, `LIST [2D|3D]` (the file names
//! follow, one a line, each holding an equal share of the slices) or a pattern
//! `name%03d.raw min max step`. Every file named inside a header must lie in the header's own
//! folder (a relative path without `..`).
//!
//! Frames: MetaImage's physical space is ITK's, LPS millimetres. Voxel axis `i` points along
//! row `i` of `TransformMatrix` (ITK writes the transpose of its direction matrix), scaled by
//! `ElementSpacing[i]`; `Offset` is the centre of voxel (0, 0, 0). `file_space` is `LPS`,
//! `file_space_from_voxel` that affine, and `world_from_voxel` it converted to RAS.
//! `AnatomicalOrientation` is ITK's three-letter code of where each axis comes *from* (`RAI`
//! for the identity: x runs from right to left, y from anterior to posterior, z from inferior
//! to superior). It gives the axes only when the file has no `TransformMatrix`; where both are
//! present and disagree, the matrix wins and a note says so.

use std::fs::File;
use std::io::{BufRead, BufReader, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use flate2::Compression;
use flate2::read::ZlibDecoder;
use flate2::write::ZlibEncoder;
use glam::{DMat3, DMat4, DVec3};

use super::read::{
    check_affine, check_dims, decode_voxels, read_data, resolve_inside, spacing_or_default, write_atomic,
};
use super::{Cancel, Modality, ReadOptions, Result, VolumeError, VoxelType};

/// Longest header we accept (a `LIST` of a few thousand slice names fits easily).
const MAX_HEADER_BYTES: usize = 1 << 20;

/// Most data files one header may name (`LIST` or a pattern).
const MAX_DATA_FILES: u64 = 1 << 16;

/// Where the voxels are.
#[derive(Clone, Debug, PartialEq)]
pub enum DataFile {
    /// After the header, in the same file (`.mha`).
    Local,
    /// Each file holds an equal share of the slices, in order (one file: all of them).
    Files(Vec<String>),
}

/// A parsed, validated MetaImage header.
#[derive(Clone, Debug, PartialEq)]
pub struct MetaHeader {
    pub dims: [u64; 3],
    pub voxel_type: VoxelType,
    pub little_endian: bool,
    pub compressed: bool,
    /// `CompressedDataSize`, when given (bytes of the zlib stream).
    pub compressed_size: Option<u64>,
    /// Bytes to skip before the data of each file; `-1` = the data ends the file.
    pub header_size: i64,
    /// LPS affine as the file states it; `None` when the file gives no spacing.
    pub lps_from_voxel: Option<DMat4>,
    /// The voxel axes (unit columns, LPS) without spacing, for when spacing comes from elsewhere.
    pub direction: DMat3,
    pub offset: DVec3,
    pub orientation: Option<String>,
    pub data_file: DataFile,
    /// What the reader had to assume or found inconsistent.
    pub notes: Vec<String>,
}

fn truncate(s: &str) -> String {
    if s.len() <= 80 {
        s.to_string()
    } else {
        let mut end = 80;
        while !s.is_char_boundary(end) {
            end -= 1;
        }
        format!("{}…", &s[..end])
    }
}

fn element_type(s: &str) -> std::result::Result<VoxelType, String> {
    Ok(match s.trim().to_ascii_uppercase().as_str() {
        "MET_UCHAR" => VoxelType::U8,
        "MET_CHAR" => VoxelType::I8,
        "MET_USHORT" => VoxelType::U16,
        "MET_SHORT" => VoxelType::I16,
        // MetaIO's LONG is 32 bits; LONG_LONG is 64.
        "MET_UINT" | "MET_ULONG" => VoxelType::U32,
        "MET_INT" | "MET_LONG" => VoxelType::I32,
        "MET_FLOAT" => VoxelType::F32,
        "MET_DOUBLE" => VoxelType::F64,
        other => return Err(other.to_string()),
    })
}

fn element_type_name(t: VoxelType) -> &'static str {
    match t {
        VoxelType::U8 => "MET_UCHAR",
        VoxelType::I8 => "MET_CHAR",
        VoxelType::U16 => "MET_USHORT",
        VoxelType::I16 => "MET_SHORT",
        VoxelType::U32 => "MET_UINT",
        VoxelType::I32 => "MET_INT",
        VoxelType::F32 => "MET_FLOAT",
        VoxelType::F64 => "MET_DOUBLE",
    }
}

fn parse_bool(path: &Path, key: &str, v: &str) -> Result<bool> {
    match v.trim().to_ascii_lowercase().as_str() {
        "true" | "1" | "yes" => Ok(true),
        "false" | "0" | "no" => Ok(false),
        _ => Err(VolumeError::field(path, key, format!("`{}`: expected True or False", truncate(v)))),
    }
}

fn parse_numbers<const N: usize>(path: &Path, key: &str, v: &str) -> Result<[f64; N]> {
    let bad = |m: &str| VolumeError::field(path, key, format!("`{}`: {m}", truncate(v)));
    let parts: Vec<&str> = v.split_whitespace().collect();
    if parts.len() != N {
        return Err(bad(&format!("{} numbers, expected {N}", parts.len())));
    }
    let mut out = [0.0; N];
    for (o, p) in out.iter_mut().zip(parts) {
        *o = p.parse::<f64>().ok().filter(|x| x.is_finite()).ok_or_else(|| bad("not a finite number"))?;
    }
    Ok(out)
}

/// The LPS direction of each voxel axis from ITK's "comes from" letters (`RAI` = identity).
fn orientation_axes(code: &str) -> Option<DMat3> {
    let letters: Vec<char> = code.trim().to_ascii_uppercase().chars().collect();
    if letters.len() != 3 {
        return None;
    }
    let mut cols = [DVec3::ZERO; 3];
    let mut used = [false; 3];
    for (c, l) in cols.iter_mut().zip(letters) {
        let (axis, sign) = match l {
            'R' => (0, 1.0),
            'L' => (0, -1.0),
            'A' => (1, 1.0),
            'P' => (1, -1.0),
            'I' => (2, 1.0),
            'S' => (2, -1.0),
            _ => return None,
        };
        if used[axis] {
            return None;
        }
        used[axis] = true;
        let mut v = DVec3::ZERO;
        v[axis] = sign;
        *c = v;
    }
    Some(DMat3::from_cols(cols[0], cols[1], cols[2]))
}

/// ITK's letters for the dominant direction of each axis (the inverse of [`orientation_axes`]).
fn orientation_code(d: &DMat3) -> String {
    [d.x_axis, d.y_axis, d.z_axis]
        .iter()
        .map(|c| {
            let a = c.abs();
            let axis = if a.x >= a.y && a.x >= a.z {
                0
            } else if a.y >= a.z {
                1
            } else {
                2
            };
            let pos = c[axis] >= 0.0;
            match (axis, pos) {
                (0, true) => 'R',
                (0, false) => 'L',
                (1, true) => 'A',
                (1, false) => 'P',
                (2, true) => 'I',
                _ => 'S',
            }
        })
        .collect()
}

/// Expands `ElementDataFile = name%03d.raw min max step` into the file names (at most `limit`).
fn expand_pattern(path: &Path, value: &str, limit: u64) -> Result<Vec<String>> {
    let bad = |m: String| VolumeError::field(path, "ElementDataFile", format!("`{}`: {m}", truncate(value)));
    let parts: Vec<&str> = value.split_whitespace().collect();
    let (pattern, nums) = match parts.len() {
        3 => (parts[0], [parts[1], parts[2], "1"]),
        4 => (parts[0], [parts[1], parts[2], parts[3]]),
        _ => return Err(bad("a pattern needs `name%d min max [step]`".into())),
    };
    let mut n = [0i64; 3];
    for (o, s) in n.iter_mut().zip(nums) {
        *o = s.parse::<i64>().map_err(|_| bad(format!("`{s}` is not an integer")))?;
    }
    let [min, max, step] = n;
    if step <= 0 || max < min {
        return Err(bad("needs min <= max and a step > 0".into()));
    }
    let count = ((max as i128 - min as i128) / step as i128 + 1) as u128;
    if count > limit as u128 {
        return Err(bad(format!("names {count} files, more than the {limit} slices")));
    }
    // One `%[0][width]d` conversion.
    let start = pattern.find('%').ok_or_else(|| bad("no %d in the pattern".into()))?;
    let rest = &pattern[start + 1..];
    let spec_len = rest.find('d').ok_or_else(|| bad("only %d conversions are supported".into()))?;
    let spec = &rest[..spec_len];
    if !spec.chars().all(|c| c.is_ascii_digit()) || spec.len() > 2 || rest[spec_len + 1..].contains('%') {
        return Err(bad("only one %d (optionally %0Nd) conversion is supported".into()));
    }
    let width: usize = if spec.is_empty() { 0 } else { spec.parse().unwrap_or(0) };
    let zero = spec.starts_with('0');
    let (before, after) = (&pattern[..start], &rest[spec_len + 1..]);
    let mut out = Vec::with_capacity(count as usize);
    let mut i = min;
    while i <= max {
        let num = if zero { format!("{i:0width$}") } else { format!("{i:width$}") };
        out.push(format!("{before}{num}{after}"));
        i = match i.checked_add(step) {
            Some(v) => v,
            None => break,
        };
    }
    Ok(out)
}

/// Parses the header text: `Key = Value` lines up to and including `ElementDataFile` and, for
/// `LIST`, the file names after it. `path` only names the file in errors.
pub fn parse_header(path: &Path, text: &str) -> Result<MetaHeader> {
    let mut object_type = None;
    let mut ndims = None;
    let mut dims = None;
    let mut ty = None;
    let mut channels = 1u64;
    let mut binary = true;
    let mut msb = false;
    let mut compressed = false;
    let mut compressed_size = None;
    let mut header_size = 0i64;
    let mut transform = None;
    let mut offset = None;
    let mut spacing = None;
    let mut element_size = None;
    let mut orientation = None;
    let mut data_file = None;

    let mut lines = text.lines();
    for line in lines.by_ref() {
        let line = line.trim_end_matches('\r');
        if line.trim().is_empty() {
            continue;
        }
        let Some((key, value)) = line.split_once('=') else {
            return Err(VolumeError::format(
                path,
                format!("header line `{}` is not `Key = Value` (not a MetaImage file?)", truncate(line)),
            ));
        };
        let key = key.trim();
        let value = value.trim();
        let field = |m: String| VolumeError::field(path, key, m);
        let int = |v: &str| v.parse::<u64>().map_err(|_| field(format!("`{}` is not a count", truncate(v))));
        match key.to_ascii_lowercase().as_str() {
            "objecttype" => object_type = Some(value.to_string()),
            "ndims" => ndims = Some(int(value)?),
            "dimsize" => {
                let v: std::result::Result<Vec<u64>, _> = value.split_whitespace().map(str::parse).collect();
                dims = Some(v.map_err(|_| field(format!("`{}` is not a list of sizes", truncate(value))))?);
            }
            "elementtype" => {
                ty = Some(element_type(value).map_err(|name| VolumeError::UnknownType {
                    path: path.to_path_buf(),
                    name: truncate(&name),
                })?)
            }
            "elementnumberofchannels" => channels = int(value)?,
            "binarydata" => binary = parse_bool(path, key, value)?,
            "binarydatabyteordermsb" | "elementbyteordermsb" => msb = parse_bool(path, key, value)?,
            "compresseddata" => compressed = parse_bool(path, key, value)?,
            "compresseddatasize" => compressed_size = Some(int(value)?),
            "headersize" => {
                header_size = value
                    .parse::<i64>()
                    .ok()
                    .filter(|&b| b >= -1)
                    .ok_or_else(|| field(format!("`{}`: expected a byte count or -1", truncate(value))))?
            }
            "transformmatrix" | "rotation" | "orientation" => {
                transform = Some((key.to_string(), parse_numbers::<9>(path, key, value)?))
            }
            "offset" | "position" | "origin" => offset = Some(parse_numbers::<3>(path, key, value)?),
            "elementspacing" => spacing = Some(parse_numbers::<3>(path, key, value)?),
            "elementsize" => element_size = Some(parse_numbers::<3>(path, key, value)?),
            "anatomicalorientation" => orientation = Some(value.to_string()),
            "elementdatafile" => {
                data_file = Some(value.to_string());
                break;
            }
            _ => {} // Comment, CenterOfRotation, ElementMin/Max, ...: nothing mmvi needs
        }
    }
    let missing = |f: &str| VolumeError::field(path, f, "missing (required)");

    if let Some(t) = &object_type {
        if !t.eq_ignore_ascii_case("image") {
            return Err(VolumeError::field(
                path,
                "ObjectType",
                format!("`{}`: only Image is supported", truncate(t)),
            ));
        }
    }
    let ndims = ndims.ok_or_else(|| missing("NDims"))?;
    if ndims != 3 {
        return Err(VolumeError::field(path, "NDims", format!("{ndims}: only 3-D volumes are supported")));
    }
    let dims = dims.ok_or_else(|| missing("DimSize"))?;
    let dims: [u64; 3] = dims
        .as_slice()
        .try_into()
        .map_err(|_| VolumeError::field(path, "DimSize", format!("{} sizes for NDims 3", dims.len())))?;
    let voxel_type = ty.ok_or_else(|| missing("ElementType"))?;
    if channels != 1 {
        return Err(VolumeError::field(
            path,
            "ElementNumberOfChannels",
            format!("{channels}: only one channel per voxel is supported (split the channels into files)"),
        ));
    }
    if !binary {
        return Err(VolumeError::UnknownEncoding {
            path: path.to_path_buf(),
            name: "ASCII (BinaryData = False)".into(),
        });
    }
    if compressed && header_size == -1 {
        return Err(VolumeError::field(path, "HeaderSize", "-1 is only allowed with uncompressed data"));
    }

    let mut notes = Vec::new();
    let from_code = orientation.as_deref().and_then(orientation_axes);
    if let Some(code) = &orientation {
        if from_code.is_none() && !code.contains('?') {
            return Err(VolumeError::field(
                path,
                "AnatomicalOrientation",
                format!("`{}`: expected three letters, one of R/L, A/P, I/S each (e.g. RAI)", truncate(code)),
            ));
        }
    }
    let direction = match transform {
        Some((_, t)) => {
            // Row i of the matrix is the direction of voxel axis i.
            let d = DMat3::from_cols(
                DVec3::new(t[0], t[1], t[2]),
                DVec3::new(t[3], t[4], t[5]),
                DVec3::new(t[6], t[7], t[8]),
            );
            if let (Some(code), Some(_)) = (&orientation, from_code) {
                let actual = orientation_code(&d);
                if !actual.eq_ignore_ascii_case(code.trim()) {
                    notes.push(format!(
                        "AnatomicalOrientation {code} disagrees with TransformMatrix ({actual}): the matrix is used"
                    ));
                }
            }
            d
        }
        None => match from_code {
            Some(d) => d,
            None => DMat3::IDENTITY,
        },
    };
    let field_of_transform = "TransformMatrix";
    let spacing = spacing.or(element_size);
    if let Some(s) = spacing {
        if s.iter().any(|v| *v <= 0.0) {
            return Err(VolumeError::field(path, "ElementSpacing", format!("{s:?}: need three numbers > 0")));
        }
    }
    let offset = DVec3::from(offset.unwrap_or([0.0; 3]));
    let lps_from_voxel = spacing.map(|s| {
        DMat4::from_cols(
            (direction.x_axis * s[0]).extend(0.0),
            (direction.y_axis * s[1]).extend(0.0),
            (direction.z_axis * s[2]).extend(0.0),
            offset.extend(1.0),
        )
    });
    check_affine(path, field_of_transform, &DMat4::from_mat3(direction))?;

    let data_value = data_file.ok_or_else(|| missing("ElementDataFile"))?;
    let lower = data_value.to_ascii_lowercase();
    let data_file = if lower == "local" {
        DataFile::Local
    } else if lower == "list" || lower.starts_with("list ") {
        let files: Vec<String> = lines.map(|l| l.trim().to_string()).filter(|l| !l.is_empty()).collect();
        if files.is_empty() {
            return Err(VolumeError::field(path, "ElementDataFile", "LIST names no files"));
        }
        DataFile::Files(files)
    } else if data_value.contains('%') && data_value.split_whitespace().count() >= 3 {
        DataFile::Files(expand_pattern(path, &data_value, dims[2].min(MAX_DATA_FILES))?)
    } else if data_value.is_empty() {
        return Err(VolumeError::field(path, "ElementDataFile", "empty"));
    } else {
        DataFile::Files(vec![data_value])
    };
    if let DataFile::Files(f) = &data_file {
        let n = f.len() as u64;
        if n > MAX_DATA_FILES || !dims[2].is_multiple_of(n) {
            return Err(VolumeError::field(
                path,
                "ElementDataFile",
                format!("{n} data files do not divide the {} slices of DimSize evenly", dims[2]),
            ));
        }
    }

    Ok(MetaHeader {
        dims,
        voxel_type,
        little_endian: !msb,
        compressed,
        compressed_size,
        header_size,
        lps_from_voxel,
        direction,
        offset,
        orientation,
        data_file,
        notes,
    })
}

/// Reads the header of `r`: lines up to `ElementDataFile` (and, when it is `LIST`, the rest of
/// the file), bounded in size. Returns the text and its length in bytes (where `LOCAL` data
/// starts).
fn read_header_text(path: &Path, r: &mut impl BufRead) -> Result<(String, u64)> {
    let mut text = Vec::new();
    let mut list = false;
    loop {
        let mut line = Vec::new();
        let n = r
            .by_ref()
            .take(MAX_HEADER_BYTES as u64 + 1)
            .read_until(b'\n', &mut line)
            .map_err(|e| VolumeError::io(path, e))?;
        if text.is_empty() && n > 0 && !line.contains(&b'=') {
            let shown = String::from_utf8_lossy(&line[..line.len().min(16)]).into_owned();
            return Err(VolumeError::format(
                path,
                format!("not a MetaImage file: it starts with `{}`", shown.escape_debug()),
            ));
        }
        text.extend_from_slice(&line);
        if text.len() > MAX_HEADER_BYTES {
            return Err(VolumeError::format(
                path,
                format!("header longer than {MAX_HEADER_BYTES} bytes (no ElementDataFile line?)"),
            ));
        }
        if n == 0 {
            break;
        }
        if !list {
            let s = String::from_utf8_lossy(&line);
            if let Some((k, v)) = s.split_once('=') {
                if k.trim().eq_ignore_ascii_case("ElementDataFile") {
                    let v = v.trim().to_ascii_lowercase();
                    if v == "list" || v.starts_with("list ") {
                        list = true; // the names follow, to the end of the file
                    } else {
                        break;
                    }
                }
            }
        }
    }
    let len = text.len() as u64;
    Ok((String::from_utf8_lossy(&text).into_owned(), len))
}

/// Reads a MetaImage volume (`.mha` or `.mhd`).
pub fn read_metaimage(path: &Path, opts: &ReadOptions) -> Result<Modality> {
    let file = File::open(path).map_err(|e| VolumeError::io(path, e))?;
    let mut r = BufReader::new(file);
    let (text, header_len) = read_header_text(path, &mut r)?;
    drop(r);
    let h = parse_header(path, &text)?;
    let (dims, _count, nbytes) = check_dims(path, "DimSize", h.dims, h.voxel_type, opts.voxel_budget())?;

    let bytes = match &h.data_file {
        DataFile::Local => read_part(path, header_len, &h, nbytes, &opts.cancel)?,
        DataFile::Files(files) => {
            let share = nbytes / files.len() as u64;
            let mut all = Vec::new();
            for f in files {
                let p = resolve_inside(path, "ElementDataFile", f)?;
                let part = read_part(&p, 0, &h, share, &opts.cancel)?;
                if all.is_empty() {
                    all = part;
                } else {
                    all.extend_from_slice(&part);
                }
            }
            all
        }
    };
    let voxels = decode_voxels(h.voxel_type, &bytes, h.little_endian);
    drop(bytes);

    let mut notes = h.notes.clone();
    let lps = match h.lps_from_voxel {
        Some(m) => m,
        None => {
            let s = spacing_or_default(opts, path, &mut notes);
            DMat4::from_cols(
                (h.direction.x_axis * s[0]).extend(0.0),
                (h.direction.y_axis * s[1]).extend(0.0),
                (h.direction.z_axis * s[2]).extend(0.0),
                h.offset.extend(1.0),
            )
        }
    };
    check_affine(path, "TransformMatrix", &lps)?;
    let world = ras_from_lps() * lps;
    let mut m = Modality::new(super::read::file_stem(path), dims, voxels, world);
    m.file_space = "LPS".into();
    m.file_space_from_voxel = lps;
    m.notes = notes;
    Ok(m)
}

/// RAS from LPS: x and y negated.
fn ras_from_lps() -> DMat4 {
    DMat4::from_scale(DVec3::new(-1.0, -1.0, 1.0))
}

/// Reads `nbytes` of voxel data from `data_path`, starting at `start` (+ `HeaderSize`),
/// decompressing when the header says so.
fn read_part(data_path: &Path, start: u64, h: &MetaHeader, nbytes: u64, cancel: &Cancel) -> Result<Vec<u8>> {
    let file = File::open(data_path).map_err(|e| VolumeError::io(data_path, e))?;
    let len = file.metadata().map_err(|e| VolumeError::io(data_path, e))?.len();
    let mut r = BufReader::new(file);
    if h.compressed {
        let begin = start.saturating_add(h.header_size.max(0) as u64);
        r.seek(SeekFrom::Start(begin)).map_err(|e| VolumeError::io(data_path, e))?;
        let limit = h.compressed_size.unwrap_or(u64::MAX);
        let mut z = ZlibDecoder::new(r.take(limit));
        return read_data(&mut z, nbytes, data_path, true, cancel).map_err(|e| match e {
            VolumeError::Gzip { path, message } => {
                VolumeError::field(path, "CompressedData", format!("zlib data is corrupt: {message}"))
            }
            other => other,
        });
    }
    let data_start = if h.header_size == -1 {
        if len < start.saturating_add(nbytes) {
            return Err(VolumeError::Truncated {
                path: data_path.to_path_buf(),
                expected: nbytes,
                found: len.saturating_sub(start),
            });
        }
        len - nbytes
    } else {
        start.saturating_add(h.header_size as u64)
    };
    let found = len.saturating_sub(data_start);
    if found < nbytes {
        return Err(VolumeError::Truncated { path: data_path.to_path_buf(), expected: nbytes, found });
    }
    r.seek(SeekFrom::Start(data_start)).map_err(|e| VolumeError::io(data_path, e))?;
    read_data(&mut r, nbytes, data_path, false, cancel)
}

fn fmt_numbers(v: &[f64]) -> String {
    v.iter().map(|x| format!("{x:?}")).collect::<Vec<_>>().join(" ")
}

/// Writes `m` as an `.mha` (data attached, zlib-compressed, little endian) in LPS: the
/// modality's `file_space_from_voxel` when its file space is LPS, else its world affine
/// converted. Written to a temporary name, synced and renamed. Slope/intercept are not part of
/// MetaImage: stored values are written as they are.
pub fn write_metaimage(path: &Path, m: &Modality) -> Result<()> {
    if m.voxels.len() != m.voxel_count() {
        return Err(VolumeError::Invalid {
            message: format!("modality `{}`: {} voxels for dims {:?}", m.name, m.voxels.len(), m.dims),
        });
    }
    let lps = if m.file_space.eq_ignore_ascii_case("lps") || m.file_space == "left-posterior-superior" {
        m.file_space_from_voxel
    } else {
        ras_from_lps() * m.world_from_voxel
    };
    check_affine(path, "world_from_voxel", &lps)?;
    let cols = [lps.x_axis.truncate(), lps.y_axis.truncate(), lps.z_axis.truncate()];
    let spacing: Vec<f64> = cols.iter().map(|c| c.length()).collect();
    let matrix: Vec<f64> = cols.iter().zip(&spacing).flat_map(|(c, s)| (*c / *s).to_array()).collect();
    let data = m.voxels.to_bytes(true);
    let mut z = ZlibEncoder::new(Vec::new(), Compression::fast());
    z.write_all(&data).map_err(|e| VolumeError::io(path, e))?;
    let packed = z.finish().map_err(|e| VolumeError::io(path, e))?;
    let header = format!(
        "ObjectType = Image\nNDims = 3\nBinaryData = True\nBinaryDataByteOrderMSB = False\n\
         CompressedData = True\nCompressedDataSize = {}\nTransformMatrix = {}\nOffset = {}\n\
         AnatomicalOrientation = {}\nElementSpacing = {}\nDimSize = {} {} {}\nElementType = {}\n\
         ElementDataFile = LOCAL\n",
        packed.len(),
        fmt_numbers(&matrix),
        fmt_numbers(&lps.w_axis.truncate().to_array()),
        orientation_code(&DMat3::from_cols(cols[0], cols[1], cols[2])),
        fmt_numbers(&spacing),
        m.dims[0],
        m.dims[1],
        m.dims[2],
        element_type_name(m.voxel_type()),
    );
    write_atomic(path, |w| {
        w.write_all(header.as_bytes())?;
        w.write_all(&packed)
    })
}

/// The data files a header names (for uploads, which must carry them), resolved inside its
/// folder; empty for `LOCAL`.
pub fn data_files(path: &Path) -> Result<Vec<PathBuf>> {
    let file = File::open(path).map_err(|e| VolumeError::io(path, e))?;
    let (text, _) = read_header_text(path, &mut BufReader::new(file))?;
    match parse_header(path, &text)?.data_file {
        DataFile::Local => Ok(Vec::new()),
        DataFile::Files(f) => f.iter().map(|n| resolve_inside(path, "ElementDataFile", n)).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const GOOD: &str = "ObjectType = Image\nNDims = 3\nBinaryData = True\nBinaryDataByteOrderMSB = True\n\
        CompressedData = False\nTransformMatrix = 0 1 0 -1 0 0 0 0 1\nOffset = -1 2 -3\n\
        AnatomicalOrientation = ALI\nElementSpacing = 0.5 0.25 2\nDimSize = 4 5 6\n\
        ElementType = MET_SHORT\nElementDataFile = LOCAL\n";

    #[test]
    fn metaimage_header_fields() {
        let h = parse_header(Path::new("a.mha"), GOOD).unwrap();
        assert_eq!(h.voxel_type, VoxelType::I16);
        assert_eq!(h.dims, [4, 5, 6]);
        assert!(!h.little_endian);
        assert!(!h.compressed);
        assert_eq!(h.data_file, DataFile::Local);
        assert!(h.notes.is_empty(), "{:?}", h.notes);
        let m = h.lps_from_voxel.unwrap();
        assert_eq!(m.x_axis.truncate(), DVec3::new(0.0, 0.5, 0.0));
        assert_eq!(m.y_axis.truncate(), DVec3::new(-0.25, 0.0, 0.0));
        assert_eq!(m.z_axis.truncate(), DVec3::new(0.0, 0.0, 2.0));
        assert_eq!(m.w_axis.truncate(), DVec3::new(-1.0, 2.0, -3.0));
    }

    #[test]
    fn metaimage_orientation_code_round_trips_and_fills_in_a_missing_matrix() {
        assert_eq!(orientation_axes("RAI"), Some(DMat3::IDENTITY));
        for code in ["RAI", "LPS", "ASL", "SAL", "IRA"] {
            assert_eq!(orientation_code(&orientation_axes(code).unwrap()), code);
        }
        assert_eq!(orientation_axes("RRI"), None);
        assert_eq!(orientation_axes("RA"), None);
        let t = GOOD.replace("TransformMatrix = 0 1 0 -1 0 0 0 0 1\n", "");
        let h = parse_header(Path::new("a.mha"), &t).unwrap();
        assert_eq!(h.direction, orientation_axes("ALI").unwrap());
        let t = GOOD.replace("ALI", "RAI");
        let h = parse_header(Path::new("a.mha"), &t).unwrap();
        assert!(h.notes[0].contains("disagrees"), "{:?}", h.notes);
    }

    #[test]
    fn metaimage_data_file_forms() {
        let p = Path::new("a.mhd");
        let h = parse_header(p, &GOOD.replace("LOCAL", "a.raw")).unwrap();
        assert_eq!(h.data_file, DataFile::Files(vec!["a.raw".into()]));
        let h =
            parse_header(p, &GOOD.replace("LOCAL", "LIST 2D\ns0.raw\ns1\n\ns2 x.raw\ns3\ns4\ns5\n")).unwrap();
        assert_eq!(
            h.data_file,
            DataFile::Files(["s0.raw", "s1", "s2 x.raw", "s3", "s4", "s5"].map(String::from).to_vec())
        );
        let h = parse_header(p, &GOOD.replace("LOCAL", "sl%03d.raw 1 6 1")).unwrap();
        assert_eq!(h.data_file, DataFile::Files((1..=6).map(|i| format!("sl{i:03}.raw")).collect()));
        let h = parse_header(p, &GOOD.replace("LOCAL", "sl%d.raw 0 4 2")).unwrap();
        assert_eq!(h.data_file, DataFile::Files(vec!["sl0.raw".into(), "sl2.raw".into(), "sl4.raw".into()]));
        let e = parse_header(p, &GOOD.replace("LOCAL", "sl%d.raw 0 4000000000 1")).unwrap_err();
        assert!(e.to_string().contains("ElementDataFile"), "{e}");
        let e = parse_header(p, &GOOD.replace("LOCAL", "LIST\na\nb\nc\nd\n")).unwrap_err();
        assert!(e.to_string().contains("4 data files do not divide the 6 slices"), "{e}");
    }

    #[test]
    fn metaimage_header_errors() {
        let p = Path::new("bad.mha");
        let msg = |t: &str| parse_header(p, t).unwrap_err().to_string();
        assert!(
            msg(&GOOD.replace("MET_SHORT", "MET_LONG_LONG")).contains("unknown voxel type `MET_LONG_LONG`")
        );
        assert!(msg(&GOOD.replace("NDims = 3", "NDims = 4")).contains("only 3-D"));
        assert!(msg(&GOOD.replace("DimSize = 4 5 6", "DimSize = 4 5")).contains("DimSize"));
        assert!(msg(&GOOD.replace("0.5 0.25 2", "0.5 nan 2")).contains("ElementSpacing"));
        assert!(msg(&GOOD.replace("0.5 0.25 2", "0.5 0 2")).contains("ElementSpacing"));
        assert!(msg(&GOOD.replace("0 0 1\n", "0 0 0\n")).contains("singular"));
        assert!(msg(&GOOD.replace("BinaryData = True", "BinaryData = False")).contains("ASCII"));
        assert!(msg(&GOOD.replace("ObjectType = Image", "ObjectType = Mesh")).contains("ObjectType"));
        assert!(msg(&GOOD.replace("ALI", "XYZ")).contains("AnatomicalOrientation"));
        assert!(msg(&GOOD.replace("ElementDataFile = LOCAL\n", "")).contains("ElementDataFile"));
        assert!(msg("P5 hello").contains("not `Key = Value`"));
        assert!(
            msg(&GOOD.replace("NDims = 3", "NDims = 3\nElementNumberOfChannels = 3")).contains("one channel")
        );
    }

    use crate::volume::header_fuzz::{mutate, mutate_bytes};

    proptest! {
        #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

        #[test]
        fn metaimage_header_parser_never_panics_on_random_text(s in "\\PC{0,300}") {
            let _ = parse_header(Path::new("r.mha"), &s);
            let _ = parse_header(Path::new("r.mha"), &format!("NDims = 3\n{s}"));
        }

        #[test]
        fn metaimage_header_parser_never_panics_on_mutations(ops in proptest::collection::vec((any::<usize>(), any::<u8>(), 32u8..127), 1..16)) {
            let t = mutate(GOOD, &ops);
            if let Ok(h) = parse_header(Path::new("m.mha"), &t) {
                if let Some(m) = h.lps_from_voxel {
                    prop_assert!(m.to_cols_array().iter().all(|v| v.is_finite()));
                }
            }
        }

        #[test]
        fn metaimage_reader_never_panics_on_mutated_files(
            ops in proptest::collection::vec((any::<usize>(), any::<u8>(), any::<u8>()), 1..10),
            raw in any::<bool>(),
        ) {
            let dir = tempfile::tempdir().unwrap();
            let p = dir.path().join("m.mha");
            let m = Modality::new("m", [4, 5, 6], crate::volume::Voxels::I16((0..120).collect()), DMat4::IDENTITY);
            write_metaimage(&p, &m).unwrap();
            let mut bytes = std::fs::read(&p).unwrap();
            if raw {
                bytes = GOOD.as_bytes().to_vec();
                bytes.extend(std::iter::repeat_n(7u8, 240));
            }
            mutate_bytes(&mut bytes, &ops);
            std::fs::write(&p, &bytes).unwrap();
            let opts = ReadOptions { max_voxels: Some(1 << 16), ..Default::default() };
            if let Ok(m) = read_metaimage(&p, &opts) {
                prop_assert_eq!(m.voxel_count(), m.voxels.len());
            }
        }
    }

    #[test]
    fn metaimage_write_read_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("r.mha");
        let world = DMat4::from_cols(
            glam::DVec4::new(0.0, 0.5, 0.0, 0.0),
            glam::DVec4::new(-0.25, 0.0, 0.0, 0.0),
            glam::DVec4::new(0.0, 0.0, 2.0, 0.0),
            glam::DVec4::new(3.0, -4.0, 5.0, 1.0),
        );
        let m = Modality::new(
            "m",
            [3, 4, 5],
            crate::volume::Voxels::F32((0..60).map(|v| v as f32 * 0.5).collect()),
            world,
        );
        write_metaimage(&p, &m).unwrap();
        let r = read_metaimage(&p, &ReadOptions::default()).unwrap();
        assert_eq!(r.voxels, m.voxels);
        assert_eq!(r.world_from_voxel, world);
        assert_eq!(r.file_space, "LPS");
        assert!(r.notes.is_empty(), "{:?}", r.notes);
    }

    #[test]
    fn metaimage_data_file_must_stay_in_the_folder() {
        let dir = tempfile::tempdir().unwrap();
        for name in ["../x.raw", "/etc/passwd", "a/../../x.raw"] {
            let p = dir.path().join("e.mhd");
            std::fs::write(&p, GOOD.replace("LOCAL", name)).unwrap();
            let e = read_metaimage(&p, &ReadOptions::default()).unwrap_err().to_string();
            assert!(e.contains("ElementDataFile") && e.contains("inside"), "{e}");
        }
    }
}
