//! Picks the reader for a file by its name and applies the per-file options; the helpers every
//! reader shares (size checks before allocating, bounded reads, decoding, atomic writes).

use std::io::{self, Read, Write};
use std::path::{Path, PathBuf};

use glam::DMat4;
use rayon::prelude::*;

use super::{Cancel, Modality, Result, VolumeError, VoxelType, Voxels};

/// Largest voxel count accepted from one file when the caller gives no budget (1 Gi voxels):
/// a guard against absurd headers, not a limit anyone should reach with real data.
pub const DEFAULT_MAX_FILE_VOXELS: u64 = 1 << 30;

/// Options that a file format cannot always carry itself; they come from the manifest entry
/// or the command line.
#[derive(Clone, Debug, Default)]
pub struct ReadOptions {
    /// Modality name; default: the file stem.
    pub name: Option<String>,
    /// Voxel spacing in mm, for formats without one (TIFF, raw); overrides nothing else.
    pub spacing: Option<[f64; 3]>,
    /// Explicit window in real units.
    pub window: Option<[f64; 2]>,
    /// A label volume.
    pub labels: bool,
    /// Raw-file description given inline (manifest entry), instead of a JSON sidecar.
    pub raw: Option<super::raw::RawSpec>,
    /// Largest voxel count accepted from one file (protects against absurd headers).
    pub max_voxels: Option<u64>,
    /// The folder every path named inside the file (NRRD `data file`, a raw sidecar's `file`)
    /// must resolve into ([`super::confine`]); `None` takes such paths as written.
    pub confine: Option<PathBuf>,
    /// A DICOM folder's series, by Series Instance UID or Series Description.
    pub series: Option<String>,
    /// An OME-Zarr image's channel, by index or `omero` label; `None`: every channel.
    pub channel: Option<String>,
    /// An OME-Zarr multiscale level (0 = finest); `None`: the finest that fits the budget.
    pub level: Option<usize>,
    /// An OME-Zarr image's time point; needed when its `time` axis has more than one.
    pub time: Option<u64>,
    /// Checked while the voxels are read or skipped (per 4 MiB) and decoded; a cancelled read
    /// ends with [`VolumeError::Cancelled`].
    pub cancel: super::Cancel,
}

impl ReadOptions {
    /// The voxel budget of one file: `max_voxels`, else [`DEFAULT_MAX_FILE_VOXELS`].
    pub fn voxel_budget(&self) -> u64 {
        self.max_voxels.unwrap_or(DEFAULT_MAX_FILE_VOXELS)
    }
}

/// The formats [`read_file`] knows, by file name.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FileFormat {
    /// `.nii`, `.nii.gz`, `.hdr`/`.img` pairs.
    Nifti,
    /// `.nrrd` (attached) and `.nhdr` (detached).
    Nrrd,
    /// `.tif`, `.tiff` stacks.
    Tiff,
    /// `.raw` with a JSON sidecar, or the sidecar `.json` itself.
    Raw,
    /// MetaImage: `.mha` (attached) and `.mhd` (detached).
    MetaImage,
    /// DICOM: a folder holding a series, or one `.dcm`/`.dicom` file.
    Dicom,
    /// OME-Zarr: a folder with `zarr.json` or `.zattrs` naming `multiscales` (often `.zarr`).
    OmeZarr,
}

impl FileFormat {
    /// The format a file name says, or `None`.
    pub fn from_path(path: &Path) -> Option<FileFormat> {
        let name = path.file_name()?.to_string_lossy().to_ascii_lowercase();
        let ends = |s: &str| name.ends_with(s);
        if ends(".zarr") || ends(".ome.zarr") {
            Some(FileFormat::OmeZarr)
        } else if ends(".nii") || ends(".nii.gz") || ends(".hdr") || ends(".img") {
            Some(FileFormat::Nifti)
        } else if ends(".nrrd") || ends(".nhdr") {
            Some(FileFormat::Nrrd)
        } else if ends(".tif") || ends(".tiff") {
            Some(FileFormat::Tiff)
        } else if ends(".dcm") || ends(".dicom") {
            Some(FileFormat::Dicom)
        } else if ends(".mha") || ends(".mhd") {
            Some(FileFormat::MetaImage)
        } else if ends(".raw") || ends(".json") {
            Some(FileFormat::Raw)
        } else {
            None
        }
    }
}

/// Reads one modality from `path`: [`read_modalities`] for a file that holds one (every format
/// but a multi-channel OME-Zarr image without [`ReadOptions::channel`], which is refused with
/// its channels listed).
pub fn read_file(path: &Path, opts: &ReadOptions) -> Result<Modality> {
    let mut all = read_modalities(path, opts)?;
    if all.len() != 1 {
        let names: Vec<&str> = all.iter().map(|m| m.name.as_str()).collect();
        return Err(VolumeError::field(
            path,
            "channel",
            format!(
                "{} channels ({}); pick one (`channel`) or read them all as modalities",
                all.len(),
                names.join(", ")
            ),
        ));
    }
    Ok(all.remove(0))
}

/// Reads the modalities of `path` (NIfTI, NRRD, TIFF, MetaImage, a DICOM folder or file, raw +
/// JSON sidecar: one; an OME-Zarr folder: one per channel), chosen by the file name (a folder:
/// OME-Zarr when its metadata says so, else DICOM); with an inline raw description in
/// `opts.raw` any name is read as raw voxels. Applies the options (name, labels, window, spacing
/// where the file has none, the voxel budget, which is checked before anything is allocated)
/// and sets `source`.
pub fn read_modalities(path: &Path, opts: &ReadOptions) -> Result<Vec<Modality>> {
    if let Some(w) = opts.window {
        check_window(path, "window", w)?;
    }
    if let Some(s) = opts.spacing {
        check_spacing(path, "spacing", s)?;
    }
    // A DICOM series is a folder (its reader takes only the regular files inside); anything
    // else must be a regular file (not a device or FIFO).
    if path.exists() && !path.is_dir() {
        super::confine::check_regular(path)?;
    }
    opts.cancel.check()?;
    let format = if opts.raw.is_some() {
        Some(FileFormat::Raw)
    } else if path.is_dir()
        && (super::ome_zarr::find_ome_zarr(path).is_some()
            || FileFormat::from_path(path) == Some(FileFormat::OmeZarr))
    {
        Some(FileFormat::OmeZarr)
    } else if path.is_dir() {
        Some(FileFormat::Dicom)
    } else {
        FileFormat::from_path(path)
    };
    if format != Some(FileFormat::OmeZarr) {
        let what = |f: &str| format!("only for an OME-Zarr image ({f} given)");
        if opts.level.is_some() {
            return Err(VolumeError::field(path, "level", what("level")));
        }
        if opts.time.is_some() {
            return Err(VolumeError::field(path, "time", what("time")));
        }
        if opts.channel.is_some() {
            return Err(VolumeError::field(path, "channel", what("channel")));
        }
    }
    if format == Some(FileFormat::OmeZarr) {
        let root = super::ome_zarr::find_ome_zarr(path).unwrap_or_else(|| path.to_path_buf());
        let mut all = super::ome_zarr::read_ome_zarr(&root, opts)?;
        opts.cancel.check()?;
        for m in &mut all {
            m.labels |= opts.labels;
            if opts.window.is_some() {
                m.window = opts.window;
            }
            m.source = Some(path.to_path_buf());
        }
        return Ok(all);
    }
    let mut m = match format {
        Some(FileFormat::Nifti) => super::nifti::read_nifti(path, opts)?,
        Some(FileFormat::Nrrd) => super::nrrd::read_nrrd(path, opts)?,
        Some(FileFormat::Tiff) => super::tiff::read_tiff(path, opts)?,
        Some(FileFormat::Raw) => super::raw::read_raw(path, opts)?,
        Some(FileFormat::MetaImage) => super::metaimage::read_metaimage(path, opts)?,
        Some(FileFormat::Dicom) => super::dicom::read_dicom(path, opts)?,
        Some(FileFormat::OmeZarr) => return Err(VolumeError::format(path, "not an OME-Zarr folder")),
        None => {
            if !path.exists() {
                return Err(VolumeError::NotFound { path: path.to_path_buf() });
            }
            return Err(VolumeError::UnsupportedFile { path: path.to_path_buf() });
        }
    };
    opts.cancel.check()?;
    m.name = opts.name.clone().unwrap_or_else(|| file_stem(path));
    m.labels |= opts.labels;
    if opts.window.is_some() {
        m.window = opts.window;
    }
    m.source = Some(path.to_path_buf());
    Ok(vec![m])
}

pub(crate) fn file_stem(path: &Path) -> String {
    let name = path.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let lower = name.to_ascii_lowercase();
    for ext in [
        ".ome.zarr",
        ".zarr",
        ".nii.gz",
        ".nii",
        ".nrrd",
        ".nhdr",
        ".tiff",
        ".tif",
        ".mha",
        ".mhd",
        ".dcm",
        ".dicom",
        ".raw.json",
        ".raw",
        ".json",
    ] {
        if lower.ends_with(ext) {
            return name[..name.len() - ext.len()].to_string();
        }
    }
    PathBuf::from(&name).file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or(name)
}

/// Resolves `name`, a file named inside the file `path` (a detached header's data file, a zip
/// member), against `path`'s folder. It must stay inside that folder: a relative path without
/// `..`, no root or drive; otherwise an error names `field`.
pub(crate) fn resolve_inside(path: &Path, field: &str, name: &str) -> Result<PathBuf> {
    use std::path::Component;
    let rel = Path::new(name);
    let inside = !name.is_empty()
        && !name.contains('\0')
        && rel.components().all(|c| matches!(c, Component::Normal(_) | Component::CurDir))
        && rel.components().any(|c| matches!(c, Component::Normal(_)));
    if !inside {
        return Err(VolumeError::field(
            path,
            field,
            format!("`{name}` must name a file inside the header's folder (a relative path without `..`)"),
        ));
    }
    Ok(path.parent().unwrap_or(Path::new(".")).join(rel))
}

/// A window must be two finite numbers with min < max.
pub(crate) fn check_window(path: &Path, field: &str, w: [f64; 2]) -> Result<()> {
    if !w[0].is_finite() || !w[1].is_finite() {
        return Err(VolumeError::field(path, field, format!("{w:?} is not two finite numbers")));
    }
    if w[0] >= w[1] {
        return Err(VolumeError::field(path, field, format!("min {} must be less than max {}", w[0], w[1])));
    }
    Ok(())
}

/// A spacing must be three finite positive numbers.
pub(crate) fn check_spacing(path: &Path, field: &str, s: [f64; 3]) -> Result<()> {
    if s.iter().any(|v| !v.is_finite() || *v <= 0.0) {
        return Err(VolumeError::field(path, field, format!("{s:?} must be three finite numbers > 0")));
    }
    Ok(())
}

/// Spacing for a format that stores none: the caller's, else 1 mm, noted on the modality (and
/// logged) so that nobody mistakes the assumption for a measurement.
pub(crate) fn spacing_or_default(opts: &ReadOptions, path: &Path, notes: &mut Vec<String>) -> [f64; 3] {
    match opts.spacing {
        Some(s) => {
            notes.push(format!("spacing not stored in the file: {s:?} mm from the options"));
            s
        }
        None => {
            let note = "spacing not stored in the file: assumed 1 mm (give a spacing to set it)".to_string();
            tracing::warn!("{}: {note}", path.display());
            notes.push(note);
            [1.0; 3]
        }
    }
}

/// Checks the dims of a volume before anything is allocated: no zero axis, no overflow of
/// u64/usize (as voxels and as bytes), within the voxel budget. Returns the dims as usize, the
/// voxel count and the byte count.
pub(crate) fn check_dims(
    path: &Path,
    field: &str,
    dims: [u64; 3],
    ty: VoxelType,
    budget: u64,
) -> Result<([usize; 3], usize, u64)> {
    if let Some(axis) = dims.iter().position(|&d| d == 0) {
        return Err(VolumeError::field(
            path,
            field,
            format!("size 0 along axis {axis} (dims {dims:?}): a volume needs at least one voxel per axis"),
        ));
    }
    let overflow = || VolumeError::DimsOverflow { path: path.to_path_buf(), dims: dims.to_vec() };
    let count = dims.iter().try_fold(1u64, |acc, &d| acc.checked_mul(d)).ok_or_else(overflow)?;
    if count > budget {
        return Err(VolumeError::TooLarge { path: path.to_path_buf(), voxels: count, limit: budget });
    }
    let bytes = count.checked_mul(ty.size_bytes() as u64).ok_or_else(overflow)?;
    let count_usize = usize::try_from(count).map_err(|_| overflow())?;
    usize::try_from(bytes).map_err(|_| overflow())?;
    let mut d = [0usize; 3];
    for (o, &v) in d.iter_mut().zip(dims.iter()) {
        *o = usize::try_from(v).map_err(|_| overflow())?;
    }
    Ok((d, count_usize, bytes))
}

/// Refuses a voxel-to-space transform that is not finite or whose linear part is singular
/// (a zero or repeated axis). The test is relative to the axis lengths, so micrometre voxels
/// given in millimetres still pass.
pub(crate) fn check_affine(path: &Path, field: &str, m: &DMat4) -> Result<()> {
    let singular = || VolumeError::SingularAffine { path: path.to_path_buf(), field: field.to_string() };
    if !m.to_cols_array().iter().all(|v| v.is_finite()) {
        return Err(singular());
    }
    let cols = [m.x_axis.truncate(), m.y_axis.truncate(), m.z_axis.truncate()];
    let lengths: Vec<f64> = cols.iter().map(|c| c.length()).collect();
    let scale = lengths.iter().product::<f64>();
    if !(scale.is_finite() && scale > 0.0) {
        return Err(singular());
    }
    let det = cols[0].dot(cols[1].cross(cols[2]));
    if !det.is_finite() || (det / scale).abs() < 1e-9 {
        return Err(singular());
    }
    Ok(())
}

fn is_gzip_error(e: &io::Error) -> bool {
    matches!(e.kind(), io::ErrorKind::InvalidData | io::ErrorKind::InvalidInput)
}

/// Bytes read or skipped between two checks of the cancel flag (4 MiB: milliseconds of
/// inflating, so a cancel acts at once).
const STEP: usize = 1 << 22;

/// Reads exactly `n` bytes of voxel data from `r`. The buffer grows with the data that actually
/// arrives (never sized by the header alone); a short read is [`VolumeError::Truncated`], a
/// corrupt gzip stream (when `gzip`) is [`VolumeError::Gzip`], a cancel (checked per 4 MiB)
/// [`VolumeError::Cancelled`].
pub(crate) fn read_data(
    r: &mut impl Read,
    n: u64,
    path: &Path,
    gzip: bool,
    cancel: &Cancel,
) -> Result<Vec<u8>> {
    let mut out: Vec<u8> = Vec::new();
    let mut got: u64 = 0;
    while got < n {
        cancel.check()?;
        let want = usize::try_from((n - got).min(STEP as u64)).unwrap_or(STEP);
        let start = out.len();
        out.resize(start + want, 0);
        let mut filled = 0;
        while filled < want {
            match r.read(&mut out[start + filled..start + want]) {
                Ok(0) => break,
                Ok(k) => filled += k,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) if gzip && e.kind() == io::ErrorKind::UnexpectedEof => {
                    return Err(VolumeError::Gzip {
                        path: path.to_path_buf(),
                        message: format!(
                            "the compressed stream ends early (truncated file?) after {} of {n} bytes",
                            got + filled as u64
                        ),
                    });
                }
                Err(e) if gzip && is_gzip_error(&e) => {
                    return Err(VolumeError::Gzip { path: path.to_path_buf(), message: e.to_string() });
                }
                Err(e) => return Err(VolumeError::io(path, e)),
            }
        }
        got += filled as u64;
        if filled < want {
            return Err(VolumeError::Truncated { path: path.to_path_buf(), expected: n, found: got });
        }
    }
    Ok(out)
}

/// Reads up to `n` bytes (fewer at the end of the stream), for headers.
pub(crate) fn read_prefix(r: &mut impl Read, n: usize, path: &Path, gzip: bool) -> Result<Vec<u8>> {
    let mut out = vec![0u8; n];
    let mut filled = 0;
    while filled < n {
        match r.read(&mut out[filled..]) {
            Ok(0) => break,
            Ok(k) => filled += k,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) if gzip && (is_gzip_error(&e) || e.kind() == io::ErrorKind::UnexpectedEof) => {
                return Err(VolumeError::Gzip { path: path.to_path_buf(), message: e.to_string() });
            }
            Err(e) => return Err(VolumeError::io(path, e)),
        }
    }
    out.truncate(filled);
    Ok(out)
}

/// Skips `n` bytes of `r` (without allocating them), checking `cancel` per 4 MiB; `what` names
/// the field for messages.
pub(crate) fn skip_bytes(
    r: &mut impl Read,
    n: u64,
    path: &Path,
    gzip: bool,
    what: &str,
    cancel: &Cancel,
) -> Result<()> {
    let mut copied = 0u64;
    while copied < n {
        cancel.check()?;
        let want = (n - copied).min(STEP as u64);
        let k = match io::copy(&mut r.by_ref().take(want), &mut io::sink()) {
            Ok(k) => k,
            Err(e) if gzip && (is_gzip_error(&e) || e.kind() == io::ErrorKind::UnexpectedEof) => {
                return Err(VolumeError::Gzip { path: path.to_path_buf(), message: e.to_string() });
            }
            Err(e) => return Err(VolumeError::io(path, e)),
        };
        copied += k;
        if k < want {
            break;
        }
    }
    if copied < n {
        return Err(VolumeError::format(
            path,
            format!("truncated: {what} skips {n} bytes but the data holds only {copied}"),
        ));
    }
    Ok(())
}

/// True when the first bytes are the gzip magic.
pub(crate) fn is_gzip_magic(b: &[u8]) -> bool {
    b.len() >= 2 && b[0] == 0x1f && b[1] == 0x8b
}

/// Decodes voxel bytes (exactly a multiple of the type size), in parallel for big arrays.
pub(crate) fn decode_voxels(ty: VoxelType, bytes: &[u8], little_endian: bool) -> Voxels {
    const CHUNK: usize = 1 << 16;
    macro_rules! decode {
        ($t:ty, $variant:ident) => {{
            const N: usize = std::mem::size_of::<$t>();
            let mut out: Vec<$t> = vec![<$t>::default(); bytes.len() / N];
            out.par_chunks_mut(CHUNK).zip(bytes.par_chunks(CHUNK * N)).for_each(|(o, b)| {
                for (x, c) in o.iter_mut().zip(b.chunks_exact(N)) {
                    let mut a = [0u8; N];
                    a.copy_from_slice(c);
                    *x = if little_endian { <$t>::from_le_bytes(a) } else { <$t>::from_be_bytes(a) };
                }
            });
            Voxels::$variant(out)
        }};
    }
    match ty {
        VoxelType::U8 => Voxels::U8(bytes.to_vec()),
        VoxelType::I8 => Voxels::I8(bytes.iter().map(|&b| b as i8).collect()),
        VoxelType::U16 => decode!(u16, U16),
        VoxelType::I16 => decode!(i16, I16),
        VoxelType::U32 => decode!(u32, U32),
        VoxelType::I32 => decode!(i32, I32),
        VoxelType::F32 => decode!(f32, F32),
        VoxelType::F64 => decode!(f64, F64),
    }
}

/// Writes `path` atomically: the content goes to a temporary file in the same folder, which is
/// synced and then renamed over `path`, so a reader never sees half a file under the final name.
pub(crate) fn write_atomic(path: &Path, write: impl FnOnce(&mut dyn Write) -> io::Result<()>) -> Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let mut tmp = tempfile::Builder::new()
        .prefix(&format!(".{}.", path.file_name().map(|s| s.to_string_lossy()).unwrap_or_default()))
        .suffix(".tmp")
        .tempfile_in(&dir)
        .map_err(|e| VolumeError::io(&dir, e))?;
    {
        let mut w = io::BufWriter::new(tmp.as_file_mut());
        write(&mut w).map_err(|e| VolumeError::io(path, e))?;
        w.flush().map_err(|e| VolumeError::io(path, e))?;
    }
    tmp.as_file().sync_all().map_err(|e| VolumeError::io(path, e))?;
    tmp.persist(path).map_err(|e| VolumeError::io(path, e.error))?;
    // Make the rename itself durable where the platform allows opening a folder.
    if let Ok(d) = std::fs::File::open(&dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reader_check_dims_rejects_zero_overflow_and_budget() {
        let p = Path::new("x.nrrd");
        assert!(
            check_dims(p, "sizes", [0, 1, 1], VoxelType::U8, 10).unwrap_err().to_string().contains("size 0")
        );
        let e = check_dims(p, "sizes", [u64::MAX, 2, 1], VoxelType::U8, u64::MAX).unwrap_err();
        assert!(matches!(e, VolumeError::DimsOverflow { .. }), "{e}");
        let e = check_dims(p, "sizes", [1 << 40, 1 << 30, 1], VoxelType::U8, u64::MAX).unwrap_err();
        assert!(matches!(e, VolumeError::DimsOverflow { .. }), "{e}");
        let e = check_dims(p, "sizes", [100, 100, 100], VoxelType::U8, 1000).unwrap_err();
        assert!(matches!(e, VolumeError::TooLarge { voxels: 1_000_000, limit: 1000, .. }), "{e}");
        let (d, n, b) = check_dims(p, "sizes", [2, 3, 4], VoxelType::F64, 100).unwrap();
        assert_eq!((d, n, b), ([2, 3, 4], 24, 192));
    }

    #[test]
    fn reader_check_affine() {
        let p = Path::new("x");
        assert!(check_affine(p, "f", &DMat4::IDENTITY).is_ok());
        assert!(check_affine(p, "f", &DMat4::from_scale(glam::DVec3::splat(1e-4))).is_ok());
        assert!(check_affine(p, "f", &DMat4::from_scale(glam::DVec3::new(1.0, 0.0, 1.0))).is_err());
        let mut m = DMat4::IDENTITY;
        m.w_axis.x = f64::NAN;
        assert!(check_affine(p, "sform", &m).unwrap_err().to_string().contains("sform"));
    }

    #[test]
    fn reader_decode_matches_model_decoder() {
        let bytes: Vec<u8> = (0..(3 * (1 << 16) + 8) as u32).map(|i| (i * 7 + 3) as u8).collect();
        for ty in
            [VoxelType::U8, VoxelType::I8, VoxelType::U16, VoxelType::I16, VoxelType::U32, VoxelType::F64]
        {
            for le in [true, false] {
                let n = bytes.len() / ty.size_bytes() * ty.size_bytes();
                assert_eq!(decode_voxels(ty, &bytes[..n], le), Voxels::from_bytes(ty, &bytes[..n], le));
            }
        }
    }

    #[test]
    fn reader_file_stem_and_format() {
        assert_eq!(file_stem(Path::new("/a/ch2.nii.gz")), "ch2");
        assert_eq!(file_stem(Path::new("scan.RAW")), "scan");
        assert_eq!(file_stem(Path::new("scan.raw.json")), "scan");
        assert_eq!(FileFormat::from_path(Path::new("a.NII.GZ")), Some(FileFormat::Nifti));
        assert_eq!(FileFormat::from_path(Path::new("a.nhdr")), Some(FileFormat::Nrrd));
        assert_eq!(FileFormat::from_path(Path::new("a.tif")), Some(FileFormat::Tiff));
        assert_eq!(FileFormat::from_path(Path::new("a.json")), Some(FileFormat::Raw));
        assert_eq!(FileFormat::from_path(Path::new("a.png")), None);
        assert_eq!(FileFormat::from_path(Path::new("a.MHA")), Some(FileFormat::MetaImage));
        assert_eq!(FileFormat::from_path(Path::new("a.mhd")), Some(FileFormat::MetaImage));
        assert_eq!(file_stem(Path::new("/a/ct.mhd")), "ct");
    }

    #[test]
    fn reader_write_atomic_leaves_no_temp_files() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("out.bin");
        write_atomic(&p, |w| w.write_all(b"hello")).unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"hello");
        let e = write_atomic(&p, |_| Err(io::Error::other("boom"))).unwrap_err();
        assert!(e.to_string().contains("boom"));
        assert_eq!(std::fs::read(&p).unwrap(), b"hello", "a failed write keeps the old file");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1, "no temporary file left");
    }

    /// An endless stream of zeros that sets `flag` once `after` bytes were read from it.
    struct Endless {
        read: u64,
        after: u64,
        flag: std::sync::Arc<std::sync::atomic::AtomicBool>,
    }

    impl Read for Endless {
        fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
            buf.fill(0);
            self.read += buf.len() as u64;
            if self.read >= self.after {
                self.flag.store(true, std::sync::atomic::Ordering::SeqCst);
            }
            Ok(buf.len())
        }
    }

    #[test]
    fn reader_cancel_stops_reads_and_skips_within_a_chunk() {
        let flag = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let cancel = Cancel::new(flag.clone());
        let p = Path::new("x.nrrd");
        // 1 TiB declared: the read stops at the first 4 MiB step after the flag is set.
        let mut r = Endless { read: 0, after: 10 << 20, flag: flag.clone() };
        let e = read_data(&mut r, 1 << 40, p, true, &cancel).unwrap_err();
        assert!(matches!(e, VolumeError::Cancelled), "{e}");
        assert!(r.read <= (10 << 20) + STEP as u64, "read {} bytes", r.read);
        flag.store(false, std::sync::atomic::Ordering::SeqCst);
        let mut r = Endless { read: 0, after: 10 << 20, flag: flag.clone() };
        let e = skip_bytes(&mut r, 1 << 40, p, true, "byte skip", &cancel).unwrap_err();
        assert!(matches!(e, VolumeError::Cancelled), "{e}");
        assert!(r.read <= (10 << 20) + 2 * STEP as u64, "skipped {} bytes", r.read);
        // Never cancelled: the exact count, and a short stream is still a truncation.
        let mut r = Endless { read: 0, after: u64::MAX, flag };
        assert_eq!(read_data(&mut r, 9 << 20, p, false, &Cancel::never()).unwrap().len(), 9 << 20);
        let e = skip_bytes(&mut &[0u8; 10][..], 11, p, false, "byte skip", &Cancel::never()).unwrap_err();
        assert!(e.to_string().contains("skips 11 bytes but the data holds only 10"), "{e}");
    }
}
