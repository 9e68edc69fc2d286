//! NRRD reader (`.nrrd` attached, `.nhdr` detached) and writer.
//!
//! Reads the encodings `raw` and `gzip` (others, e.g. `bzip2` or `ascii`, are a clear
//! [`VolumeError::UnknownEncoding`]), `endian`, `space`, `space directions`, `space origin`,
//! `spacings` (when there are no space directions), `sizes`, the usual type aliases, and
//! `line skip` / `byte skip` (`byte skip: -1` for raw data at the end of the file).
//!
//! Frames: `file_space` is the space the file names and `file_space_from_voxel` the affine
//! exactly as the file states it (space directions as columns, space origin as translation).
//! `world_from_voxel` is that affine converted to mmvi's RAS+ world.

use std::fs::File;
use std::io::{BufRead, BufReader, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use flate2::Compression;
use flate2::read::MultiGzDecoder;
use flate2::write::GzEncoder;
use glam::{DMat4, DVec3, DVec4};

use super::read::{
    check_affine, check_dims, decode_voxels, read_data, skip_bytes, spacing_or_default, write_atomic,
};
use super::{Cancel, Modality, ReadOptions, Result, VolumeError, VoxelType};

/// Longest header we accept (a guard against reading a huge file as text).
const MAX_HEADER_BYTES: usize = 1 << 20;

/// Key/value pairs (`key:=value`) mmvi writes so that stored values round-trip; NRRD itself has
/// no slope/intercept. Other readers ignore them and see the stored values.
const KEY_SCALE_SLOPE: &str = "mmvi_scale_slope";
const KEY_SCALE_INTER: &str = "mmvi_scale_inter";

/// The data encodings of NRRD that mmvi reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Encoding {
    Raw,
    Gzip,
}

/// The NRRD spaces mmvi knows, and how each maps to RAS.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NrrdSpace {
    RightAnteriorSuperior,
    LeftAnteriorSuperior,
    LeftPosteriorSuperior,
    /// `scanner-xyz`: a scanner's own frame. There is no way to know its orientation, so mmvi
    /// treats it as RAS (the same as `3D-right-handed`).
    ScannerXyz,
    /// `3D-right-handed` (and `space dimension: 3` without a named space): a right-handed frame
    /// of unknown anatomy, treated as RAS.
    RightHanded3d,
}

impl NrrdSpace {
    pub fn parse(s: &str) -> Option<NrrdSpace> {
        Some(match s.trim().to_ascii_lowercase().as_str() {
            "right-anterior-superior" | "ras" => NrrdSpace::RightAnteriorSuperior,
            "left-anterior-superior" | "las" => NrrdSpace::LeftAnteriorSuperior,
            "left-posterior-superior" | "lps" => NrrdSpace::LeftPosteriorSuperior,
            "scanner-xyz" => NrrdSpace::ScannerXyz,
            "3d-right-handed" => NrrdSpace::RightHanded3d,
            _ => return None,
        })
    }

    /// The name NRRD uses.
    pub fn name(self) -> &'static str {
        match self {
            NrrdSpace::RightAnteriorSuperior => "right-anterior-superior",
            NrrdSpace::LeftAnteriorSuperior => "left-anterior-superior",
            NrrdSpace::LeftPosteriorSuperior => "left-posterior-superior",
            NrrdSpace::ScannerXyz => "scanner-xyz",
            NrrdSpace::RightHanded3d => "3D-right-handed",
        }
    }

    /// RAS from this space: LPS negates x and y, LAS negates x, the rest stay as they are.
    pub fn ras_from_space(self) -> DMat4 {
        let s = match self {
            NrrdSpace::LeftPosteriorSuperior => DVec3::new(-1.0, -1.0, 1.0),
            NrrdSpace::LeftAnteriorSuperior => DVec3::new(-1.0, 1.0, 1.0),
            NrrdSpace::RightAnteriorSuperior | NrrdSpace::ScannerXyz | NrrdSpace::RightHanded3d => DVec3::ONE,
        };
        DMat4::from_scale(s)
    }
}

/// A parsed, validated NRRD header.
#[derive(Clone, Debug, PartialEq)]
pub struct NrrdHeader {
    pub voxel_type: VoxelType,
    pub sizes: [u64; 3],
    pub encoding: Encoding,
    pub little_endian: bool,
    /// The named space, if any.
    pub space: Option<NrrdSpace>,
    /// Affine as the file states it: from space directions + origin, or from `spacings`.
    /// `None` when the file gives no spacing at all.
    pub space_from_voxel: Option<DMat4>,
    /// `data file:` (detached header), as written in the file.
    pub data_file: Option<String>,
    pub line_skip: u64,
    /// `-1` = raw data ends the file.
    pub byte_skip: i64,
    pub scaling: (f64, f64),
}

fn parse_vector(path: &Path, field: &str, s: &str) -> Result<DVec3> {
    let bad = |m: &str| VolumeError::field(path, field, format!("`{s}`: {m}"));
    let inner = s
        .trim()
        .strip_prefix('(')
        .and_then(|t| t.strip_suffix(')'))
        .ok_or_else(|| bad("expected (x,y,z)"))?;
    let parts: Vec<&str> = inner.split(',').map(str::trim).collect();
    if parts.len() != 3 {
        return Err(bad("expected three components"));
    }
    let mut v = [0.0; 3];
    for (o, p) in v.iter_mut().zip(parts) {
        *o = p.parse::<f64>().map_err(|_| bad("not a number"))?;
    }
    Ok(DVec3::from(v))
}

/// Splits `space directions` into its vectors: `(a,b,c) (d,e,f) none ...`.
fn split_vectors(s: &str) -> Vec<&str> {
    let mut out = Vec::new();
    let mut rest = s.trim();
    while !rest.is_empty() {
        if rest.starts_with('(') {
            let end = rest.find(')').map(|i| i + 1).unwrap_or(rest.len());
            out.push(&rest[..end]);
            rest = rest[end..].trim_start();
        } else {
            let end = rest.find(char::is_whitespace).unwrap_or(rest.len());
            out.push(&rest[..end]);
            rest = rest[end..].trim_start();
        }
    }
    out
}

fn nrrd_type(s: &str) -> Option<VoxelType> {
    let norm = s.split_whitespace().collect::<Vec<_>>().join(" ").to_ascii_lowercase();
    Some(match norm.as_str() {
        "short int" | "signed short int" => VoxelType::I16,
        "unsigned short int" => VoxelType::U16,
        "unsigned char" => VoxelType::U8,
        "signed char" => VoxelType::I8,
        other => return VoxelType::parse(other),
    })
}

fn nrrd_type_name(t: VoxelType) -> &'static str {
    match t {
        VoxelType::U8 => "uint8",
        VoxelType::I8 => "int8",
        VoxelType::U16 => "uint16",
        VoxelType::I16 => "int16",
        VoxelType::U32 => "uint32",
        VoxelType::I32 => "int32",
        VoxelType::F32 => "float",
        VoxelType::F64 => "double",
    }
}

/// Parses the header text (everything up to the blank line, or all of a `.nhdr`). `path`
/// only names the file in errors.
pub fn parse_header(path: &Path, text: &str) -> Result<NrrdHeader> {
    let mut lines = text.lines();
    let magic = lines.next().unwrap_or("").trim_end();
    if !magic.starts_with("NRRD") || magic.len() < 5 || !magic[4..].chars().all(|c| c.is_ascii_digit()) {
        return Err(VolumeError::format(path, format!("not a NRRD file: first line `{}`", truncate(magic))));
    }

    let mut ty = None;
    let mut dimension = None;
    let mut sizes = None;
    let mut encoding = None;
    let mut endian = None;
    let mut space = None;
    let mut space_dimension = None;
    let mut directions = None;
    let mut origin = None;
    let mut spacings = None;
    let mut data_file = None;
    let mut line_skip = 0u64;
    let mut byte_skip = 0i64;
    let (mut slope, mut inter) = (1.0, 0.0);

    for line in lines {
        let line = line.trim_end_matches('\r');
        if line.is_empty() {
            break;
        }
        if line.starts_with('#') {
            continue;
        }
        if let Some((k, v)) = line.split_once(":=") {
            let parse = |what: &str| {
                v.trim().parse::<f64>().ok().filter(|x| x.is_finite()).ok_or_else(|| {
                    VolumeError::field(path, what, format!("`{}` is not a finite number", truncate(v)))
                })
            };
            match k.trim() {
                KEY_SCALE_SLOPE => slope = parse(KEY_SCALE_SLOPE)?,
                KEY_SCALE_INTER => inter = parse(KEY_SCALE_INTER)?,
                _ => {}
            }
            continue;
        }
        // The spec wants ": "; accept a bare ":" too (some writers omit the space).
        let Some((key, value)) = line.split_once(": ").or_else(|| line.split_once(':')) else {
            return Err(VolumeError::format(
                path,
                format!("header line `{}` is not `field: value`", truncate(line)),
            ));
        };
        let value = value.trim();
        let key = key.trim().to_ascii_lowercase();
        let field = |m: String| VolumeError::field(path, &key, m);
        match key.as_str() {
            "type" => {
                ty = Some(nrrd_type(value).ok_or_else(|| VolumeError::UnknownType {
                    path: path.to_path_buf(),
                    name: truncate(value),
                })?)
            }
            "dimension" => {
                dimension = Some(value.parse::<u32>().map_err(|_| field(format!("`{}`", truncate(value))))?)
            }
            "sizes" => {
                let v: std::result::Result<Vec<u64>, _> =
                    value.split_whitespace().map(str::parse::<u64>).collect();
                sizes = Some(v.map_err(|_| field(format!("`{}` is not a list of sizes", truncate(value))))?);
            }
            "encoding" => {
                encoding = Some(match value.to_ascii_lowercase().as_str() {
                    "raw" => Encoding::Raw,
                    "gzip" | "gz" => Encoding::Gzip,
                    other => {
                        return Err(VolumeError::UnknownEncoding {
                            path: path.to_path_buf(),
                            name: truncate(other),
                        });
                    }
                })
            }
            "endian" => {
                endian = Some(match value.to_ascii_lowercase().as_str() {
                    "little" => true,
                    "big" => false,
                    _ => return Err(field(format!("`{}`: expected little or big", truncate(value)))),
                })
            }
            "space" => space = Some(NrrdSpace::parse(value).ok_or_else(|| {
                field(format!(
                    "`{}` is not a 3-D space mmvi knows (right-anterior-superior, left-anterior-superior, \
                         left-posterior-superior, scanner-xyz, 3D-right-handed)",
                    truncate(value)
                ))
            })?),
            "space dimension" => {
                space_dimension =
                    Some(value.parse::<u32>().map_err(|_| field(format!("`{}`", truncate(value))))?)
            }
            "space directions" => directions = Some(value.to_string()),
            "space origin" => origin = Some(parse_vector(path, "space origin", value)?),
            "spacings" => {
                let v: std::result::Result<Vec<f64>, _> =
                    value.split_whitespace().map(str::parse::<f64>).collect();
                spacings =
                    Some(v.map_err(|_| field(format!("`{}` is not a list of numbers", truncate(value))))?);
            }
            "data file" | "datafile" => data_file = Some(value.to_string()),
            "line skip" | "lineskip" => {
                line_skip = value.parse::<u64>().map_err(|_| field(format!("`{}`", truncate(value))))?
            }
            "byte skip" | "byteskip" => {
                byte_skip = value
                    .parse::<i64>()
                    .ok()
                    .filter(|&b| b >= -1)
                    .ok_or_else(|| field(format!("`{}`", truncate(value))))?
            }
            _ => {} // kinds, centerings, content, units, ...: nothing mmvi needs
        }
    }

    let missing = |f: &str| VolumeError::field(path, f, "missing (required)");
    let voxel_type = ty.ok_or_else(|| missing("type"))?;
    let dimension = dimension.ok_or_else(|| missing("dimension"))?;
    if dimension != 3 {
        return Err(VolumeError::field(
            path,
            "dimension",
            format!("{dimension}: only 3-D volumes are supported"),
        ));
    }
    let sizes = sizes.ok_or_else(|| missing("sizes"))?;
    let sizes: [u64; 3] = sizes
        .as_slice()
        .try_into()
        .map_err(|_| VolumeError::field(path, "sizes", format!("{} sizes for dimension 3", sizes.len())))?;
    let encoding = encoding.ok_or_else(|| missing("encoding"))?;
    let little_endian = match endian {
        Some(e) => e,
        None if voxel_type.size_bytes() == 1 => true,
        None => return Err(VolumeError::field(path, "endian", "missing (required for multi-byte types)")),
    };
    if let Some(d) = space_dimension {
        if d != 3 {
            return Err(VolumeError::field(path, "space dimension", format!("{d}: only 3 is supported")));
        }
    }
    if space.is_none() && space_dimension == Some(3) {
        space = Some(NrrdSpace::RightHanded3d);
    }

    let space_from_voxel = if let Some(dirs) = directions {
        let parts = split_vectors(&dirs);
        if parts.len() != 3 {
            return Err(VolumeError::field(
                path,
                "space directions",
                format!("{} vectors, expected 3", parts.len()),
            ));
        }
        let mut cols = [DVec3::ZERO; 3];
        for (c, p) in cols.iter_mut().zip(parts) {
            if p.eq_ignore_ascii_case("none") {
                return Err(VolumeError::field(
                    path,
                    "space directions",
                    "`none` axis: only spatial 3-D volumes are supported",
                ));
            }
            *c = parse_vector(path, "space directions", p)?;
        }
        if space.is_none() {
            return Err(VolumeError::field(path, "space", "missing (required with space directions)"));
        }
        let o = origin.unwrap_or(DVec3::ZERO);
        Some(DMat4::from_cols(cols[0].extend(0.0), cols[1].extend(0.0), cols[2].extend(0.0), o.extend(1.0)))
    } else if let Some(s) = spacings {
        let s: [f64; 3] = s.as_slice().try_into().map_err(|_| {
            VolumeError::field(path, "spacings", format!("{} values for dimension 3", s.len()))
        })?;
        if s.iter().any(|v| !v.is_finite() || *v == 0.0) {
            return Err(VolumeError::field(
                path,
                "spacings",
                format!("{s:?}: need three finite, non-zero numbers"),
            ));
        }
        let o = origin.unwrap_or(DVec3::ZERO);
        Some(DMat4::from_cols(
            DVec4::new(s[0], 0.0, 0.0, 0.0),
            DVec4::new(0.0, s[1], 0.0, 0.0),
            DVec4::new(0.0, 0.0, s[2], 0.0),
            o.extend(1.0),
        ))
    } else {
        None
    };
    if let Some(m) = &space_from_voxel {
        check_affine(
            path,
            if origin.is_some_and(|o| !o.is_finite()) { "space origin" } else { "space directions" },
            m,
        )?;
    }
    // Bounded skips: a reader must never spend unbounded time before the voxels (a gzip
    // stream is decompressed to skip, a line is read to its end).
    if line_skip > MAX_LINE_SKIP {
        return Err(VolumeError::field(
            path,
            "line skip",
            format!("{line_skip} lines; at most {MAX_LINE_SKIP}"),
        ));
    }
    if byte_skip > MAX_BYTE_SKIP {
        return Err(VolumeError::field(
            path,
            "byte skip",
            format!("{byte_skip} bytes; at most {MAX_BYTE_SKIP}"),
        ));
    }
    if encoding == Encoding::Gzip && byte_skip == -1 {
        return Err(VolumeError::field(path, "byte skip", "-1 is only allowed with raw encoding"));
    }
    if slope == 0.0 {
        return Err(VolumeError::field(path, KEY_SCALE_SLOPE, "0 would erase every value"));
    }

    Ok(NrrdHeader {
        voxel_type,
        sizes,
        encoding,
        little_endian,
        space,
        space_from_voxel,
        data_file,
        line_skip,
        byte_skip,
        scaling: (slope, inter),
    })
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

/// Reads the header lines of `r` up to the blank line (or the end), bounded in size. Returns
/// the text and how many bytes it took.
fn read_header_text(path: &Path, r: &mut impl BufRead) -> Result<(String, u64)> {
    let head = r.fill_buf().map_err(|e| VolumeError::io(path, e))?;
    if !head.starts_with(b"NRRD") {
        let shown = String::from_utf8_lossy(&head[..head.len().min(16)]).into_owned();
        return Err(VolumeError::format(
            path,
            format!("not a NRRD file: it starts with `{}`", shown.escape_debug()),
        ));
    }
    let mut text = Vec::new();
    loop {
        let mut line = Vec::new();
        let n = r
            .by_ref()
            .take(MAX_HEADER_BYTES as u64 + 1)
            .read_until(b'\n', &mut line)
            .map_err(|e| VolumeError::io(path, e))?;
        text.extend_from_slice(&line);
        if text.len() > MAX_HEADER_BYTES {
            return Err(VolumeError::format(
                path,
                format!("header longer than {MAX_HEADER_BYTES} bytes (no blank line?)"),
            ));
        }
        if n == 0 || line == b"\n" || line == b"\r\n" {
            break;
        }
    }
    let len = text.len() as u64;
    Ok((String::from_utf8_lossy(&text).into_owned(), len))
}

/// Most lines a header may skip before the voxels (`line skip`).
pub const MAX_LINE_SKIP: u64 = 1 << 16;
/// Most bytes a header may skip before the voxels (`byte skip`), 1 GiB.
pub const MAX_BYTE_SKIP: i64 = 1 << 30;

/// Reads a NRRD volume (`.nrrd` with attached data or `.nhdr` with `data file:`).
pub fn read_nrrd(path: &Path, opts: &ReadOptions) -> Result<Modality> {
    let file = File::open(path).map_err(|e| VolumeError::io(path, e))?;
    let mut r = BufReader::new(file);
    let (text, header_len) = read_header_text(path, &mut r)?;
    drop(r);
    let h = parse_header(path, &text)?;
    let (dims, _count, nbytes) = check_dims(path, "sizes", h.sizes, h.voxel_type, opts.voxel_budget())?;

    let (data_path, start) = match &h.data_file {
        Some(f) => {
            let lower = f.to_ascii_lowercase();
            // `LIST` and the `name%03d.raw 1 10 1` form name several files; a plain name
            // (spaces allowed) names one.
            if lower == "list" || lower.starts_with("list ") || f.contains('%') {
                return Err(VolumeError::field(path, "data file", "several data files are not supported"));
            }
            let p = match &opts.confine {
                Some(root) => super::confine::confined_path(root, path, "data file", f)?,
                None => {
                    let p = PathBuf::from(f);
                    if p.is_absolute() { p } else { path.parent().unwrap_or(Path::new(".")).join(p) }
                }
            };
            (p, 0)
        }
        None => (path.to_path_buf(), header_len),
    };
    let bytes = read_nrrd_data(&data_path, start, &h, nbytes, &opts.cancel)?;
    let voxels = decode_voxels(h.voxel_type, &bytes, h.little_endian);
    drop(bytes);

    let mut notes = Vec::new();
    let (space, file_from_voxel) = match h.space_from_voxel {
        Some(m) => (h.space, m),
        None => {
            let s = spacing_or_default(opts, path, &mut notes);
            (h.space, DMat4::from_scale(DVec3::from(s)))
        }
    };
    let ras = space.map(NrrdSpace::ras_from_space).unwrap_or(DMat4::IDENTITY);
    let world = ras * file_from_voxel;
    let mut m = Modality::new(super::read::file_stem(path), dims, voxels, world);
    m.file_space = space.map(|s| s.name().to_string()).unwrap_or_else(|| {
        notes.push("no space named in the file: treated as RAS".into());
        "RAS".into()
    });
    m.file_space_from_voxel = file_from_voxel;
    m.notes = notes;
    if h.scaling != (1.0, 0.0) {
        m = m.with_scaling(h.scaling.0, h.scaling.1);
    }
    Ok(m)
}

fn read_nrrd_data(
    data_path: &Path,
    start: u64,
    h: &NrrdHeader,
    nbytes: u64,
    cancel: &Cancel,
) -> Result<Vec<u8>> {
    super::confine::check_regular(data_path)?;
    let file = File::open(data_path).map_err(|e| VolumeError::io(data_path, e))?;
    let len = file.metadata().map_err(|e| VolumeError::io(data_path, e))?.len();
    let mut r = BufReader::new(file);
    r.seek(SeekFrom::Start(start)).map_err(|e| VolumeError::io(data_path, e))?;
    let mut pos = start;
    for _ in 0..h.line_skip {
        cancel.check()?;
        let mut sink = Vec::new();
        let n = r
            .by_ref()
            .take(MAX_HEADER_BYTES as u64)
            .read_until(b'\n', &mut sink)
            .map_err(|e| VolumeError::io(data_path, e))?;
        if n == 0 {
            return Err(VolumeError::format(
                data_path,
                format!("truncated: line skip {} passes the end of the file", h.line_skip),
            ));
        }
        pos += n as u64;
    }
    match h.encoding {
        Encoding::Raw => {
            let data_start = if h.byte_skip == -1 {
                if len < pos + nbytes {
                    return Err(VolumeError::Truncated {
                        path: data_path.to_path_buf(),
                        expected: nbytes,
                        found: len.saturating_sub(pos),
                    });
                }
                len - nbytes
            } else {
                pos + h.byte_skip as u64
            };
            let found = len.saturating_sub(data_start);
            if found < nbytes {
                return Err(VolumeError::Truncated {
                    path: data_path.to_path_buf(),
                    expected: nbytes,
                    found,
                });
            }
            r.seek(SeekFrom::Start(data_start)).map_err(|e| VolumeError::io(data_path, e))?;
            read_data(&mut r, nbytes, data_path, false, cancel)
        }
        Encoding::Gzip => {
            let mut gz = MultiGzDecoder::new(r);
            skip_bytes(&mut gz, h.byte_skip as u64, data_path, true, "byte skip", cancel)?;
            read_data(&mut gz, nbytes, data_path, true, cancel)
        }
    }
}

fn fmt_vec(v: DVec3) -> String {
    format!("({:?},{:?},{:?})", v.x, v.y, v.z)
}

/// Writes `m` as an attached NRRD with gzip encoding, little endian, in the modality's file
/// space (its `file_space_from_voxel`) when that is a NRRD space, else in RAS (its world
/// affine). Slope/intercept other than (1, 0) go into `mmvi_scale_*` key/value pairs. The file is
/// written to a temporary name in the same folder, synced and renamed.
pub fn write_nrrd(path: &Path, m: &Modality) -> Result<()> {
    if m.voxels.len() != m.voxel_count() {
        return Err(VolumeError::Invalid {
            message: format!("modality `{}`: {} voxels for dims {:?}", m.name, m.voxels.len(), m.dims),
        });
    }
    let (space, affine) = match NrrdSpace::parse(&m.file_space) {
        Some(s) => (s, m.file_space_from_voxel),
        None => (NrrdSpace::RightAnteriorSuperior, m.world_from_voxel),
    };
    check_affine(path, "world_from_voxel", &affine)?;
    let mut header = String::new();
    header.push_str("NRRD0004\n# Written by mmvi\n");
    header.push_str(&format!("type: {}\n", nrrd_type_name(m.voxel_type())));
    header.push_str("dimension: 3\n");
    header.push_str(&format!("space: {}\n", space.name()));
    header.push_str(&format!("sizes: {} {} {}\n", m.dims[0], m.dims[1], m.dims[2]));
    header.push_str(&format!(
        "space directions: {} {} {}\n",
        fmt_vec(affine.x_axis.truncate()),
        fmt_vec(affine.y_axis.truncate()),
        fmt_vec(affine.z_axis.truncate())
    ));
    header.push_str("kinds: domain domain domain\n");
    header.push_str("endian: little\n");
    header.push_str("encoding: gzip\n");
    header.push_str(&format!("space origin: {}\n", fmt_vec(affine.w_axis.truncate())));
    if !m.name.is_empty() && !m.name.contains(['\n', '\r']) {
        header.push_str(&format!("content: {}\n", m.name));
    }
    if (m.scale_slope, m.scale_inter) != (1.0, 0.0) {
        header.push_str(&format!(
            "{KEY_SCALE_SLOPE}:={:?}\n{KEY_SCALE_INTER}:={:?}\n",
            m.scale_slope, m.scale_inter
        ));
    }
    header.push('\n');
    let data = m.voxels.to_bytes(true);
    write_atomic(path, |w| {
        w.write_all(header.as_bytes())?;
        let mut gz = GzEncoder::new(w, Compression::fast());
        gz.write_all(&data)?;
        gz.finish()?;
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const GOOD: &str = "NRRD0004\n# comment\ntype: short\ndimension: 3\nspace: left-posterior-superior\n\
        sizes: 4 5 6\nspace directions: (0.5,0,0) (0,-0.5,0) (0,0,2)\nkinds: domain domain domain\n\
        endian: big\nencoding: gzip\nspace origin: (-1,2,-3)\n\n";

    #[test]
    fn nrrd_header_fields() {
        let h = parse_header(Path::new("a.nrrd"), GOOD).unwrap();
        assert_eq!(h.voxel_type, VoxelType::I16);
        assert_eq!(h.sizes, [4, 5, 6]);
        assert_eq!(h.encoding, Encoding::Gzip);
        assert!(!h.little_endian);
        assert_eq!(h.space, Some(NrrdSpace::LeftPosteriorSuperior));
        let m = h.space_from_voxel.unwrap();
        assert_eq!(m.y_axis, DVec4::new(0.0, -0.5, 0.0, 0.0));
        assert_eq!(m.w_axis, DVec4::new(-1.0, 2.0, -3.0, 1.0));
    }

    #[test]
    fn nrrd_type_aliases() {
        for (s, t) in [
            ("unsigned short int", VoxelType::U16),
            ("signed  short", VoxelType::I16),
            ("uchar", VoxelType::U8),
            ("signed char", VoxelType::I8),
            ("uint", VoxelType::U32),
            ("int32_t", VoxelType::I32),
            ("float", VoxelType::F32),
            ("double", VoxelType::F64),
        ] {
            assert_eq!(nrrd_type(s), Some(t), "{s}");
        }
        assert_eq!(nrrd_type("block"), None);
        assert_eq!(nrrd_type("longlong"), None);
    }

    #[test]
    fn nrrd_spacings_fallback_and_space_conversion() {
        let t = "NRRD0004\ntype: uint8\ndimension: 3\nsizes: 2 2 2\nspacings: 1 2 3\nencoding: raw\n\n";
        let h = parse_header(Path::new("s.nrrd"), t).unwrap();
        assert_eq!(h.space, None);
        assert_eq!(h.space_from_voxel.unwrap(), DMat4::from_scale(DVec3::new(1.0, 2.0, 3.0)));
        let lps = NrrdSpace::LeftPosteriorSuperior.ras_from_space();
        assert_eq!(lps.transform_point3(DVec3::new(1.0, 2.0, 3.0)), DVec3::new(-1.0, -2.0, 3.0));
    }

    #[test]
    fn nrrd_header_errors() {
        let p = Path::new("bad.nrrd");
        let msg = |t: &str| parse_header(p, t).unwrap_err().to_string();
        assert!(msg(&GOOD.replace("gzip", "bzip2")).contains("unknown encoding `bzip2"));
        assert!(msg(&GOOD.replace("short", "block")).contains("unknown voxel type `block`"));
        assert!(msg(&GOOD.replace("(0,0,2)", "(0,0,0)")).contains("space directions"));
        assert!(msg(&GOOD.replace("(-1,2,-3)", "(nan,2,-3)")).contains("space origin"));
        assert!(msg(&GOOD.replace("endian: big\n", "")).contains("endian"));
        assert!(msg(&GOOD.replace("dimension: 3", "dimension: 4")).contains("only 3-D"));
        assert!(msg(&GOOD.replace("sizes: 4 5 6", "sizes: 4 x 6")).contains("sizes"));
        assert!(msg("P5 hello").contains("not a NRRD file"));
        assert!(
            msg(&GOOD.replace("space: left-posterior-superior", "space: left-posterior-superior-time"))
                .contains("space")
        );
    }

    use crate::volume::header_fuzz::{mutate, mutate_bytes};

    proptest! {
        #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

        #[test]
        fn nrrd_header_parser_never_panics_on_random_text(s in "\\PC{0,300}") {
            let _ = parse_header(Path::new("r.nrrd"), &s);
            let _ = parse_header(Path::new("r.nrrd"), &format!("NRRD0004\n{s}"));
        }

        #[test]
        fn nrrd_header_parser_never_panics_on_mutations(ops in proptest::collection::vec((any::<usize>(), any::<u8>(), 32u8..127), 1..16)) {
            let t = mutate(GOOD, &ops);
            if let Ok(h) = parse_header(Path::new("m.nrrd"), &t) {
                if let Some(m) = h.space_from_voxel {
                    prop_assert!(m.to_cols_array().iter().all(|v| v.is_finite()));
                }
            }
        }

        #[test]
        fn nrrd_reader_never_panics_on_mutated_files(
            ops in proptest::collection::vec((any::<usize>(), any::<u8>(), any::<u8>()), 1..10),
            raw in any::<bool>(),
        ) {
            let dir = tempfile::tempdir().unwrap();
            let p = dir.path().join("m.nrrd");
            let m = Modality::new("m", [4, 5, 6], crate::volume::Voxels::I16((0..120).collect()), DMat4::IDENTITY);
            write_nrrd(&p, &m).unwrap();
            let mut bytes = std::fs::read(&p).unwrap();
            if raw {
                let text = GOOD.replace("gzip", "raw");
                bytes = text.into_bytes();
                bytes.extend(std::iter::repeat_n(7u8, 240));
            }
            mutate_bytes(&mut bytes, &ops);
            std::fs::write(&p, &bytes).unwrap();
            let opts = ReadOptions { max_voxels: Some(1 << 16), ..Default::default() };
            if let Ok(m) = read_nrrd(&p, &opts) {
                prop_assert_eq!(m.voxel_count(), m.voxels.len());
            }
        }
    }
}
