//! The `.mmvi` file: a clustered volume on disk. The layout is documented byte by byte in
//! `docs/mmvi-format.md`; in short:
//!
//! ```text
//! magic "MMVI\r\n\x1a\n" | version u32 | header length u32 | header JSON | pad to 8
//! section*: tag [u8; 4] | reserved u32 = 0 | length u64 | payload | pad to 8
//! trailer: CRC-32 (IEEE) u32 of every byte before the trailer | "IVMM"
//! ```
//!
//! All integers little-endian. Sections: `IDS ` (voxels × id_bytes), `TABL` (K × n u16),
//! optional `ERRV` (voxels × u8). Writing goes to a temporary file in the target folder that
//! is flushed, fsynced and renamed over the final name, so a failure never leaves a partial
//! file there. Loading checks magic, version, every length against the bytes present and the
//! header, the checksum, the header's fields and that every ID is below K; it allocates
//! nothing whose size was not checked against the file first. Loading reads the file as a
//! stream (`file/read.rs`), never whole, and checks the header against [`MmviLimits`] before
//! any section is read.

mod read;

use std::fs::File;
use std::io::{self, BufReader, BufWriter, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::volume::ReferenceGrid;
use crate::volume::model::mat4_rows;

use super::MAX_MODALITIES;
use super::clustered::{
    ClusterIds, ClusterTable, ClusteredVolume, ErrorVolume, MAX_U16_CLUSTERS, ModalityInfo,
};

/// The first eight bytes of every `.mmvi` file.
pub const MAGIC: [u8; 8] = *b"MMVI\r\n\x1a\n";
/// The last four bytes.
pub const END_MAGIC: [u8; 4] = *b"IVMM";
/// The format version this build writes and reads.
pub const FORMAT_VERSION: u32 = 1;
/// Largest header accepted.
pub const MAX_HEADER_BYTES: u32 = 16 << 20;
/// Largest file `load` reads.
pub const MAX_FILE_BYTES: u64 = 64 << 30;

pub const TAG_IDS: [u8; 4] = *b"IDS ";
pub const TAG_TABLE: [u8; 4] = *b"TABL";
pub const TAG_ERROR: [u8; 4] = *b"ERRV";

const PREAMBLE: usize = 16;
const SECTION_HEAD: usize = 16;
const TRAILER: usize = 8;

#[derive(Debug, thiserror::Error)]
pub enum FileError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("not a .mmvi file: the first bytes are {found:02x?}, expected {MAGIC:02x?}")]
    BadMagic { found: Vec<u8> },
    #[error("unsupported .mmvi format version {found} (this build reads version {FORMAT_VERSION})")]
    UnsupportedVersion { found: u32 },
    #[error("truncated .mmvi file: {what} needs {need} bytes at offset {offset} but the file has {len}")]
    Truncated { what: &'static str, offset: u64, need: u64, len: u64 },
    #[error("the header is {len} bytes; at most {MAX_HEADER_BYTES} are allowed")]
    HeaderTooLarge { len: u64 },
    #[error("the file is {len} bytes; at most {limit} are read")]
    FileTooLarge { len: u64, limit: u64 },
    #[error("bad trailer: the file does not end with \"IVMM\" (truncated or not a .mmvi file)")]
    BadTrailer,
    #[error("checksum mismatch: stored CRC-32 {stored:08x}, computed {computed:08x} (the file is corrupt)")]
    Checksum { stored: u32, computed: u32 },
    #[error("the header is not valid JSON for format version 1: {0}")]
    HeaderJson(#[from] serde_json::Error),
    #[error("header field `{field}`: {reason}")]
    HeaderField { field: &'static str, reason: String },
    #[error("section `{tag}` at offset {offset}: {reason}")]
    Section { tag: String, offset: u64, reason: String },
    #[error("section `{tag}` is missing")]
    MissingSection { tag: &'static str },
    #[error("voxel {voxel} has cluster ID {id}, but there are only {clusters} clusters")]
    IdOutOfRange { voxel: usize, id: u32, clusters: u64 },
    #[error("cannot save: {0}")]
    Invalid(String),
    #[error("the header declares {voxels} voxels; at most {limit} are allowed (max_voxels)")]
    TooManyVoxels { voxels: u64, limit: u64 },
    #[error(
        "loading needs an estimated {need} bytes of host memory ({voxels} voxels, {modalities} modalities), over the budget of {limit} bytes (max_load_mib)"
    )]
    OverMemoryBudget { need: u64, limit: u64, voxels: u64, modalities: usize },
}

/// What loading one `.mmvi` may take, checked against its header before any section is read.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MmviLimits {
    /// Most voxels of the grid (the service's `max_voxels`).
    pub max_voxels: u64,
    /// Host-memory budget of the load ([`MmviLimits::host_bytes`]; the service's
    /// `max_load_mib`).
    pub max_host_bytes: u64,
}

impl MmviLimits {
    /// No limit beyond the file's own consistency (the command line).
    pub const NONE: MmviLimits = MmviLimits { max_voxels: u64::MAX, max_host_bytes: u64::MAX };

    /// The host bytes a loaded volume holds: the IDs, the table and the error volume as
    /// stored, plus the intensities decoded to f32 per modality and voxel (what the service
    /// keeps; [`crate::volume::limits::HOST_BYTES_PER_GRID_VOXEL`]).
    pub fn host_bytes(header: &Header, voxels: u64) -> u64 {
        let m = header.modalities.len() as u64;
        let per_voxel = header.id_bytes as u64
            + header.error_scale.map_or(0, |_| 1)
            + m * crate::volume::limits::HOST_BYTES_PER_GRID_VOXEL;
        voxels.saturating_mul(per_voxel).saturating_add(header.clusters.saturating_mul(m).saturating_mul(2))
    }

    /// Refuses a header over the limits.
    pub fn check(&self, header: &Header, voxels: u64) -> Result<(), FileError> {
        if voxels > self.max_voxels {
            return Err(FileError::TooManyVoxels { voxels, limit: self.max_voxels });
        }
        let need = MmviLimits::host_bytes(header, voxels);
        if need > self.max_host_bytes {
            return Err(FileError::OverMemoryBudget {
                need,
                limit: self.max_host_bytes,
                voxels,
                modalities: header.modalities.len(),
            });
        }
        Ok(())
    }
}

fn io_err(path: &Path) -> impl FnOnce(io::Error) -> FileError + '_ {
    move |source| FileError::Io { path: path.to_path_buf(), source }
}

/// The JSON header (format version 1). Unknown fields are ignored on reading.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub name: String,
    pub grid: ReferenceGrid,
    /// The reference grid's affine, row-major (4 rows of 4); redundant with `grid`, which
    /// wins, and checked against it.
    pub world_from_voxel: [[f64; 4]; 4],
    pub clusters: u64,
    /// 2 when `clusters` ≤ 65 536, else 4.
    pub id_bytes: u32,
    /// Modalities in table-column order.
    pub modalities: Vec<ModalityInfo>,
    /// Present iff the `ERRV` section is: error = byte / 255 × scale.
    pub error_scale: Option<f32>,
    #[serde(default)]
    pub provenance: serde_json::Value,
}

impl Header {
    fn of(v: &ClusteredVolume) -> Header {
        let k = v.clusters() as u64;
        Header {
            name: v.name.clone(),
            grid: v.grid.clone(),
            world_from_voxel: mat4_rows(&v.world_from_voxel()),
            clusters: k,
            id_bytes: v.ids.bytes_per_id() as u32,
            modalities: v.modalities.clone(),
            error_scale: v.error.as_ref().map(|e| e.scale),
            provenance: v.provenance.clone(),
        }
    }

    /// Checks every field; returns the voxel count.
    pub fn validate(&self) -> Result<usize, FileError> {
        let bad = |field: &'static str, reason: String| Err(FileError::HeaderField { field, reason });
        let dims = self.grid.dims;
        let voxels = dims.iter().try_fold(1u64, |a, &d| a.checked_mul(d as u64));
        let voxels = match voxels {
            Some(v) if v >= 1 && v <= u32::MAX as u64 && dims.iter().all(|&d| d >= 1) => v as usize,
            _ => {
                return bad("grid.dims", format!("{dims:?}: every axis ≥ 1 and at most {} voxels", u32::MAX));
            }
        };
        if !self.grid.spacing.iter().all(|s| s.is_finite() && *s > 0.0) {
            return bad("grid.spacing", format!("{:?}: must be positive and finite", self.grid.spacing));
        }
        if !self.grid.origin.iter().all(|s| s.is_finite()) {
            return bad("grid.origin", format!("{:?}: must be finite", self.grid.origin));
        }
        let expect = mat4_rows(&self.grid.world_from_voxel());
        let stated = self.world_from_voxel.iter().flatten();
        if !stated
            .zip(expect.iter().flatten())
            .all(|(a, b)| a.is_finite() && (a - b).abs() <= 1e-9 * (1.0 + b.abs()))
        {
            return bad("world_from_voxel", "does not match grid.origin and grid.spacing".into());
        }
        let n = self.modalities.len();
        if n == 0 || n > MAX_MODALITIES {
            return bad("modalities", format!("{n} modalities; 1 to {MAX_MODALITIES} are allowed"));
        }
        for (i, m) in self.modalities.iter().enumerate() {
            if m.name.is_empty() {
                return bad("modalities.name", format!("modality {i} has an empty name"));
            }
            if self.modalities[..i].iter().any(|o| o.name == m.name) {
                return bad("modalities.name", format!("`{}` appears twice", m.name));
            }
            if !m.window.iter().chain(&m.value_range).all(|v| v.is_finite()) {
                return bad(
                    "modalities.window",
                    format!("`{}`: window and value_range must be finite", m.name),
                );
            }
            if let Some(names) = &m.label_names {
                use crate::volume::label_names::{MAX_LABELS, MAX_NAME_CHARS};
                let bad_name = |n: &String| n.trim().is_empty() || n.chars().count() > MAX_NAME_CHARS;
                if !m.labels || names.len() > MAX_LABELS || names.values().any(bad_name) {
                    return bad(
                        "modalities.label_names",
                        format!(
                            "`{}`: label names belong to a label modality, at most {MAX_LABELS}, each 1 to {MAX_NAME_CHARS} characters",
                            m.name
                        ),
                    );
                }
            }
        }
        if self.clusters == 0 || self.clusters > voxels as u64 {
            return bad("clusters", format!("{}: must be 1 to the voxel count {voxels}", self.clusters));
        }
        let want = if self.clusters <= MAX_U16_CLUSTERS { 2 } else { 4 };
        if self.id_bytes != want {
            return bad(
                "id_bytes",
                format!("{} for {} clusters; expected {want}", self.id_bytes, self.clusters),
            );
        }
        if let Some(s) = self.error_scale
            && !(s.is_finite() && s >= 0.0)
        {
            return bad("error_scale", format!("{s}: must be finite and ≥ 0"));
        }
        Ok(voxels)
    }
}

/// Computes the CRC of everything but the trailer and writes it there (for tools and tests
/// that patch a file on purpose). Does nothing to buffers shorter than a trailer.
pub fn reseal(bytes: &mut [u8]) {
    if bytes.len() < TRAILER {
        return;
    }
    let body = bytes.len() - TRAILER;
    let crc = crc32fast::hash(&bytes[..body]);
    bytes[body..body + 4].copy_from_slice(&crc.to_le_bytes());
}

struct CrcWriter<'a> {
    inner: &'a mut dyn Write,
    hasher: crc32fast::Hasher,
    written: u64,
}

impl Write for CrcWriter<'_> {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.hasher.update(&buf[..n]);
        self.written += n as u64;
        Ok(n)
    }

    fn flush(&mut self) -> io::Result<()> {
        self.inner.flush()
    }
}

fn pad(w: &mut CrcWriter<'_>) -> io::Result<()> {
    let p = (8 - (w.written % 8) as usize) % 8;
    w.write_all(&[0u8; 8][..p])
}

fn section(
    w: &mut CrcWriter<'_>,
    tag: [u8; 4],
    len: u64,
    body: &dyn Fn(&mut CrcWriter<'_>) -> io::Result<()>,
) -> io::Result<()> {
    w.write_all(&tag)?;
    w.write_all(&0u32.to_le_bytes())?;
    w.write_all(&len.to_le_bytes())?;
    let before = w.written;
    body(w)?;
    debug_assert_eq!(w.written - before, len);
    pad(w)
}

impl ClusteredVolume {
    /// Checks the invariants the file format needs (what [`ClusteredVolume::load`] checks).
    pub fn check(&self) -> Result<(), FileError> {
        let header = Header::of(self);
        let voxels = header.validate()?;
        if self.ids.len() != voxels {
            return Err(FileError::Invalid(format!("{} IDs for {voxels} voxels", self.ids.len())));
        }
        if self.table.modalities != self.modalities.len()
            || !self.table.rows.len().is_multiple_of(self.table.modalities.max(1))
        {
            return Err(FileError::Invalid("the table's columns do not match the modalities".into()));
        }
        if let Some(e) = &self.error
            && e.data.len() != voxels
        {
            return Err(FileError::Invalid(format!("{} error values for {voxels} voxels", e.data.len())));
        }
        check_ids(&self.ids, header.clusters)
    }

    /// Writes the file format to `w` (no temporary file; see [`ClusteredVolume::save`]).
    pub fn write_to(&self, w: &mut dyn Write) -> Result<(), FileError> {
        self.check()?;
        let header = serde_json::to_vec(&Header::of(self))?;
        if header.len() > MAX_HEADER_BYTES as usize {
            return Err(FileError::HeaderTooLarge { len: header.len() as u64 });
        }
        let e = |source| FileError::Io { path: PathBuf::from("<stream>"), source };
        self.encode(&header, w).map_err(e)
    }

    fn encode(&self, header: &[u8], out: &mut dyn Write) -> io::Result<()> {
        let mut w = CrcWriter { inner: out, hasher: crc32fast::Hasher::new(), written: 0 };
        w.write_all(&MAGIC)?;
        w.write_all(&FORMAT_VERSION.to_le_bytes())?;
        w.write_all(&(header.len() as u32).to_le_bytes())?;
        w.write_all(header)?;
        pad(&mut w)?;
        let ids_len = (self.ids.len() * self.ids.bytes_per_id()) as u64;
        section(&mut w, TAG_IDS, ids_len, &|w| match &self.ids {
            ClusterIds::U16(v) => write_le(w, v, |x| x.to_le_bytes()),
            ClusterIds::U32(v) => write_le(w, v, |x| x.to_le_bytes()),
        })?;
        section(&mut w, TAG_TABLE, self.table.rows.len() as u64 * 2, &|w| {
            write_le(w, &self.table.rows, |x| x.to_le_bytes())
        })?;
        if let Some(e) = &self.error {
            section(&mut w, TAG_ERROR, e.data.len() as u64, &|w| w.write_all(&e.data))?;
        }
        let crc = w.hasher.clone().finalize();
        w.inner.write_all(&crc.to_le_bytes())?;
        w.inner.write_all(&END_MAGIC)?;
        w.inner.flush()
    }

    /// The whole file in memory.
    pub fn to_bytes(&self) -> Result<Vec<u8>, FileError> {
        let mut v = Vec::new();
        self.write_to(&mut v)?;
        Ok(v)
    }

    /// Writes `path` atomically (temporary file in the same folder, fsync, rename).
    pub fn save(&self, path: &Path) -> Result<(), FileError> {
        self.check()?;
        let header = serde_json::to_vec(&Header::of(self))?;
        if header.len() > MAX_HEADER_BYTES as usize {
            return Err(FileError::HeaderTooLarge { len: header.len() as u64 });
        }
        write_atomic(path, |w| self.encode(&header, w))
    }

    /// Reads and validates `path`, streamed (see `file/read.rs`), with no limits but the
    /// file's own consistency.
    pub fn load(path: &Path) -> Result<ClusteredVolume, FileError> {
        ClusteredVolume::load_with(path, &MmviLimits::NONE)
    }

    /// Reads and validates `path`, streamed, refusing a header over `limits` before any
    /// section is read.
    pub fn load_with(path: &Path, limits: &MmviLimits) -> Result<ClusteredVolume, FileError> {
        let (f, len) = open(path)?;
        let r = read::read(BufReader::with_capacity(1 << 20, f), len, path, limits, true)?;
        Ok(r.volume.expect("kept"))
    }

    /// Parses and validates a whole file held in memory.
    pub fn from_bytes(bytes: &[u8]) -> Result<ClusteredVolume, FileError> {
        let r = read::read(bytes, bytes.len() as u64, Path::new("<memory>"), &MmviLimits::NONE, true)?;
        Ok(r.volume.expect("kept"))
    }
}

/// Checks everything [`ClusteredVolume::load`] checks (lengths, padding, IDs below K, the
/// checksum) while reading `path` as a stream, holding none of it; returns the CRC-32.
pub fn verify(path: &Path) -> Result<u32, FileError> {
    let (f, len) = open(path)?;
    Ok(read::read(BufReader::with_capacity(1 << 20, f), len, path, &MmviLimits::NONE, false)?.crc)
}

/// Opens a regular file for reading, with its length (at most [`MAX_FILE_BYTES`]).
fn open(path: &Path) -> Result<(File, u64), FileError> {
    let f = File::open(path).map_err(io_err(path))?;
    let meta = f.metadata().map_err(io_err(path))?;
    if !meta.is_file() {
        return Err(FileError::Io {
            path: path.to_path_buf(),
            source: io::Error::other("not a regular file"),
        });
    }
    let len = meta.len();
    if len > MAX_FILE_BYTES {
        return Err(FileError::FileTooLarge { len, limit: MAX_FILE_BYTES });
    }
    Ok((f, len))
}

fn check_ids(ids: &ClusterIds, k: u64) -> Result<(), FileError> {
    let bad = match ids {
        ClusterIds::U16(v) => v.par_iter().position_first(|&i| i as u64 >= k),
        ClusterIds::U32(v) => v.par_iter().position_first(|&i| i as u64 >= k),
    };
    match bad {
        Some(voxel) => Err(FileError::IdOutOfRange { voxel, id: ids.get(voxel), clusters: k }),
        None => Ok(()),
    }
}

fn write_le<T: Copy, const N: usize>(
    w: &mut CrcWriter<'_>,
    v: &[T],
    f: impl Fn(T) -> [u8; N],
) -> io::Result<()> {
    let mut buf = Vec::with_capacity(N * 8192);
    for chunk in v.chunks(8192) {
        buf.clear();
        for &x in chunk {
            buf.extend_from_slice(&f(x));
        }
        w.write_all(&buf)?;
    }
    Ok(())
}

/// Magic, version and header length; returns the header's byte range and where the sections
/// start. `file_len` is the length of the whole file (`bytes` may be only its beginning).
fn parse_preamble(bytes: &[u8], file_len: u64) -> Result<(std::ops::Range<usize>, usize), FileError> {
    if bytes.len() < 8 || bytes[..8] != MAGIC {
        return Err(FileError::BadMagic { found: bytes[..bytes.len().min(8)].to_vec() });
    }
    if bytes.len() < PREAMBLE {
        return Err(FileError::Truncated {
            what: "the preamble",
            offset: 0,
            need: PREAMBLE as u64,
            len: file_len,
        });
    }
    let version = u32::from_le_bytes(bytes[8..12].try_into().expect("4 bytes"));
    if version != FORMAT_VERSION {
        return Err(FileError::UnsupportedVersion { found: version });
    }
    let hlen = u32::from_le_bytes(bytes[12..16].try_into().expect("4 bytes"));
    if hlen > MAX_HEADER_BYTES {
        return Err(FileError::HeaderTooLarge { len: hlen as u64 });
    }
    let end = PREAMBLE + hlen as usize;
    if file_len < end as u64 {
        return Err(FileError::Truncated {
            what: "the header",
            offset: PREAMBLE as u64,
            need: hlen as u64,
            len: file_len,
        });
    }
    Ok((PREAMBLE..end, end.div_ceil(8) * 8))
}

/// One section as [`describe`] lists it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SectionInfo {
    pub tag: String,
    pub offset: u64,
    pub length: u64,
}

/// What `mmvi info FILE.mmvi` shows: the header and the section table, read without loading
/// the sections (the checksum is not verified; [`verify`] and [`ClusteredVolume::load`] do that).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MmviInfo {
    pub path: PathBuf,
    pub format_version: u32,
    pub file_bytes: u64,
    #[serde(flatten)]
    pub header: Header,
    pub voxels: u64,
    /// Resampled bytes at u16 per modality and voxel ÷ file bytes.
    pub compression_ratio: f64,
    pub sections: Vec<SectionInfo>,
}

/// Reads only the preamble, the header and the section heads of `path`.
pub fn describe(path: &Path) -> Result<MmviInfo, FileError> {
    let mut f = File::open(path).map_err(io_err(path))?;
    let len = f.metadata().map_err(io_err(path))?.len();
    let mut pre = [0u8; PREAMBLE];
    let got = read_up_to(&mut f, &mut pre).map_err(io_err(path))?;
    parse_preamble(&pre[..got], len)?;
    let hlen = u32::from_le_bytes(pre[12..16].try_into().expect("4 bytes")) as u64;
    if PREAMBLE as u64 + hlen > len {
        return Err(FileError::Truncated { what: "the header", offset: PREAMBLE as u64, need: hlen, len });
    }
    let mut hbytes = vec![0u8; hlen as usize];
    f.read_exact(&mut hbytes).map_err(io_err(path))?;
    let header: Header = serde_json::from_slice(&hbytes)?;
    let voxels = header.validate()? as u64;
    let mut sections = Vec::new();
    let mut at = (PREAMBLE as u64 + hlen).div_ceil(8) * 8;
    let body = len.saturating_sub(TRAILER as u64);
    while at + SECTION_HEAD as u64 <= body {
        let mut head = [0u8; SECTION_HEAD];
        f.seek(SeekFrom::Start(at)).map_err(io_err(path))?;
        f.read_exact(&mut head).map_err(io_err(path))?;
        let slen = u64::from_le_bytes(head[8..16].try_into().expect("8 bytes"));
        let tag = String::from_utf8_lossy(&head[..4]).into_owned();
        let next =
            slen.checked_add(7).map(|l| l / 8 * 8).and_then(|p| p.checked_add(at + SECTION_HEAD as u64));
        match next {
            Some(next) if next <= body => {
                sections.push(SectionInfo { tag, offset: at + SECTION_HEAD as u64, length: slen });
                at = next;
            }
            _ => {
                return Err(FileError::Section {
                    tag,
                    offset: at,
                    reason: format!("declares {slen} bytes, past the end of the file (truncated or corrupt)"),
                });
            }
        }
    }
    let original = voxels * header.modalities.len() as u64 * 2;
    Ok(MmviInfo {
        path: path.to_path_buf(),
        format_version: FORMAT_VERSION,
        file_bytes: len,
        compression_ratio: original as f64 / len.max(1) as f64,
        header,
        voxels,
        sections,
    })
}

fn read_up_to(f: &mut File, buf: &mut [u8]) -> io::Result<usize> {
    let mut got = 0;
    while got < buf.len() {
        match f.read(&mut buf[got..])? {
            0 => break,
            n => got += n,
        }
    }
    Ok(got)
}

/// Writes `path` through `write`, atomically: into a temporary file in the same folder,
/// flushed and fsynced, then renamed over `path` (and the folder fsynced). When `write` fails
/// the temporary file is removed and `path` is untouched.
pub fn write_atomic<F>(path: &Path, write: F) -> Result<(), FileError>
where
    F: FnOnce(&mut dyn Write) -> io::Result<()>,
{
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "out".into());
    let mut tmp = tempfile::Builder::new()
        .prefix(&format!(".{name}."))
        .suffix(".tmp")
        .tempfile_in(&dir)
        .map_err(io_err(&dir))?;
    {
        let mut w = BufWriter::with_capacity(1 << 20, tmp.as_file_mut());
        write(&mut w).map_err(io_err(path))?;
        w.flush().map_err(io_err(path))?;
    }
    tmp.as_file().sync_all().map_err(io_err(path))?;
    tmp.persist(path).map_err(|e| FileError::Io { path: path.to_path_buf(), source: e.error })?;
    if let Ok(d) = File::open(&dir) {
        // Makes the rename durable; not every platform can fsync a folder.
        let _ = d.sync_all();
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::volume::VoxelType;

    fn sample(k: usize, wide: bool) -> ClusteredVolume {
        let dims = [5, 4, 3];
        let voxels = 60;
        let ids: Vec<u32> = (0..voxels).map(|v| (v % k) as u32).collect();
        ClusteredVolume {
            name: "sample".into(),
            grid: ReferenceGrid { dims, spacing: [1.0, 2.0, 0.5], origin: [-3.0, 4.0, 1.0] },
            modalities: (0..2)
                .map(|i| ModalityInfo {
                    name: format!("m{i}"),
                    window: [0.0, 100.0],
                    value_range: [-5.0, 200.0],
                    unit: Some("HU".into()),
                    labels: i == 1,
                    source_type: VoxelType::I16,
                    label_names: (i == 1)
                        .then(|| [(1, "lesion".to_string()), (-2, "oedema".to_string())].into()),
                })
                .collect(),
            ids: if wide {
                ClusterIds::U32(ids)
            } else {
                ClusterIds::U16(ids.iter().map(|&i| i as u16).collect())
            },
            table: ClusterTable {
                modalities: 2,
                rows: (0..k * 2).map(|i| (i * 1000 % 65536) as u16).collect(),
            },
            error: Some(ErrorVolume { scale: 0.25, data: (0..voxels).map(|v| v as u8).collect() }),
            provenance: serde_json::json!({"seed": 1}),
        }
    }

    #[test]
    fn round_trips() {
        let v = sample(7, false);
        let bytes = v.to_bytes().unwrap();
        assert_eq!(bytes.len() % 8, 0);
        assert_eq!(ClusteredVolume::from_bytes(&bytes).unwrap(), v);
        let mut nerr = v.clone();
        nerr.error = None;
        assert_eq!(ClusteredVolume::from_bytes(&nerr.to_bytes().unwrap()).unwrap(), nerr);
    }

    /// Label names travel in the header's modality metadata (value → name, the value as a
    /// string key); a header without them (older files) reads as none; names on an intensity
    /// modality are refused.
    #[test]
    fn label_names_round_trip_in_the_header() {
        let v = sample(7, false);
        let h = Header::of(&v);
        let json = serde_json::to_value(&h).unwrap();
        assert_eq!(json["modalities"][1]["label_names"], serde_json::json!({"-2": "oedema", "1": "lesion"}));
        assert!(json["modalities"][0].get("label_names").is_none());
        let back = ClusteredVolume::from_bytes(&v.to_bytes().unwrap()).unwrap();
        assert_eq!(back.modalities[1].label_names.as_ref().unwrap()[&1], "lesion");
        let mut old = json.clone();
        old["modalities"][1].as_object_mut().unwrap().remove("label_names");
        let old: Header = serde_json::from_value(old).unwrap();
        assert_eq!(old.modalities[1].label_names, None);
        let mut wrong = h.clone();
        wrong.modalities[0].label_names = Some([(1, "x".to_string())].into());
        assert!(wrong.validate().unwrap_err().to_string().contains("label_names"));
    }

    #[test]
    fn an_id_out_of_range_is_refused_even_with_a_good_checksum() {
        let v = sample(7, false);
        let mut bytes = v.to_bytes().unwrap();
        // First ID: right after the padded header and the 16-byte section head.
        let hlen = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
        let ids_at = (16 + hlen).div_ceil(8) * 8 + 16;
        bytes[ids_at + 2 * 3..ids_at + 2 * 3 + 2].copy_from_slice(&7u16.to_le_bytes());
        reseal(&mut bytes);
        let e = ClusteredVolume::from_bytes(&bytes).unwrap_err();
        assert!(matches!(e, FileError::IdOutOfRange { voxel: 3, id: 7, clusters: 7 }), "{e}");
        assert!(e.to_string().contains("cluster ID 7"));
    }

    #[test]
    fn header_inconsistencies_are_refused() {
        let v = sample(7, false);
        let bytes = v.to_bytes().unwrap();
        let hlen = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
        let header = std::str::from_utf8(&bytes[16..16 + hlen]).unwrap().to_string();
        for (from, to, needle) in [
            ("\"clusters\":7", "\"clusters\":9", "TABL"),
            ("\"id_bytes\":2", "\"id_bytes\":4", "id_bytes"),
            ("\"dims\":[5,4,3]", "\"dims\":[5,4,0]", "grid.dims"),
            ("\"name\":\"m1\"", "\"name\":\"m0\"", "appears twice"),
        ] {
            assert!(header.contains(from), "{from} in {header}");
            let h2 = header.replace(from, to);
            // Rebuild with the new header (same length keeps offsets; pad otherwise).
            let mut out = Vec::new();
            out.extend_from_slice(&bytes[..12]);
            out.extend_from_slice(&(h2.len() as u32).to_le_bytes());
            out.extend_from_slice(h2.as_bytes());
            while out.len() % 8 != 0 {
                out.push(0);
            }
            out.extend_from_slice(&bytes[(16 + hlen).div_ceil(8) * 8..]);
            reseal(&mut out);
            let e = ClusteredVolume::from_bytes(&out).unwrap_err().to_string();
            assert!(e.contains(needle), "{from} → {to}: {e}");
        }
    }

    /// `bytes` with its header's `from` replaced by `to`, resealed.
    fn patched(bytes: &[u8], from: &str, to: &str) -> Vec<u8> {
        let hlen = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
        let header = std::str::from_utf8(&bytes[16..16 + hlen]).unwrap();
        assert!(header.contains(from), "{from} in {header}");
        let h2 = header.replace(from, to);
        let mut out = bytes[..12].to_vec();
        out.extend_from_slice(&(h2.len() as u32).to_le_bytes());
        out.extend_from_slice(h2.as_bytes());
        out.resize(out.len().div_ceil(8) * 8, 0);
        out.extend_from_slice(&bytes[(16 + hlen).div_ceil(8) * 8..]);
        reseal(&mut out);
        out
    }

    /// A reader that counts the bytes taken from it.
    struct Counting<'a>(&'a [u8], std::rc::Rc<std::cell::Cell<usize>>);

    impl Read for Counting<'_> {
        fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
            let n = self.0.read(buf)?;
            self.1.set(self.1.get() + n);
            Ok(n)
        }
    }

    fn read_counting(bytes: &[u8], limits: &MmviLimits) -> (Result<ClusteredVolume, FileError>, usize) {
        let taken = std::rc::Rc::new(std::cell::Cell::new(0));
        let r = read::read(Counting(bytes, taken.clone()), bytes.len() as u64, Path::new("t"), limits, true);
        (r.map(|r| r.volume.unwrap()), taken.get())
    }

    #[test]
    fn a_header_over_the_limits_is_refused_before_any_section_is_read() {
        let bytes = sample(7, false).to_bytes().unwrap();
        let hlen = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
        let body_start = (16 + hlen).div_ceil(8) * 8;
        // 60 voxels against a limit of 59: refused having read the preamble and header only.
        let (r, taken) = read_counting(&bytes, &MmviLimits { max_voxels: 59, ..MmviLimits::NONE });
        let e = r.unwrap_err();
        assert!(matches!(e, FileError::TooManyVoxels { voxels: 60, limit: 59 }), "{e}");
        assert!(e.to_string().contains("max_voxels"), "{e}");
        assert_eq!(taken, body_start, "nothing past the header was read");
        // 60 voxels × (2 ID + 1 error + 2 × 4 f32) + 7 × 2 × 2 table = 688 bytes.
        let need = MmviLimits::host_bytes(&serde_json::from_slice(&bytes[16..16 + hlen]).unwrap(), 60);
        assert_eq!(need, 688);
        let (r, taken) = read_counting(&bytes, &MmviLimits { max_host_bytes: 687, ..MmviLimits::NONE });
        let e = r.unwrap_err();
        assert!(matches!(e, FileError::OverMemoryBudget { need: 688, limit: 687, .. }), "{e}");
        assert_eq!(taken, body_start);
        let (r, taken) = read_counting(&bytes, &MmviLimits { max_voxels: 60, max_host_bytes: 688 });
        assert_eq!(r.unwrap(), sample(7, false));
        assert_eq!(taken, bytes.len());
    }

    #[test]
    fn a_small_file_declaring_a_huge_grid_is_refused_before_allocating() {
        // 4096 × 4096 × 255 voxels: 8.5 GB of IDs declared by a file of a few hundred bytes.
        let bytes = sample(7, false).to_bytes().unwrap();
        let huge = patched(&bytes, "\"dims\":[5,4,3]", "\"dims\":[4096,4096,255]");
        let hlen = u32::from_le_bytes(huge[12..16].try_into().unwrap()) as usize;
        let (r, taken) = read_counting(&huge, &MmviLimits::NONE);
        let e = r.unwrap_err();
        assert!(e.to_string().contains("sections the header declares"), "{e}");
        assert!(taken >= 16 + hlen && taken <= huge.len(), "read {taken} of {} bytes", huge.len());
        // With the service's default limit it is the voxel count that is refused.
        let limits = MmviLimits { max_voxels: 1 << 26, max_host_bytes: 8 << 30 };
        let e = read_counting(&huge, &limits).0.unwrap_err();
        assert!(matches!(e, FileError::TooManyVoxels { voxels: 4_278_190_080, .. }), "{e}");
    }

    #[test]
    fn loading_streamed_is_byte_identical() {
        let dir = tempfile::tempdir().unwrap();
        for v in [sample(7, false), ClusteredVolume { error: None, ..sample(3, false) }] {
            let path = dir.path().join("v.mmvi");
            v.save(&path).unwrap();
            let on_disk = std::fs::read(&path).unwrap();
            let back = ClusteredVolume::load(&path).unwrap();
            assert_eq!(back, v);
            assert_eq!(back.to_bytes().unwrap(), on_disk, "written again, byte for byte the same");
            assert_eq!(
                verify(&path).unwrap(),
                u32::from_le_bytes(on_disk[on_disk.len() - 8..][..4].try_into().unwrap())
            );
        }
    }

    #[test]
    fn u32_ids_round_trip() {
        // Wide IDs need more than 65 536 clusters; fake the header's consistency with a big grid.
        let k = 70_000;
        let voxels = 70_000;
        let v = ClusteredVolume {
            grid: ReferenceGrid { dims: [voxels, 1, 1], spacing: [1.0; 3], origin: [0.0; 3] },
            ids: ClusterIds::U32((0..voxels as u32).rev().collect()),
            table: ClusterTable { modalities: 2, rows: vec![3; k * 2] },
            error: None,
            ..sample(7, true)
        };
        let bytes = v.to_bytes().unwrap();
        assert_eq!(ClusteredVolume::from_bytes(&bytes).unwrap(), v);
    }
}
