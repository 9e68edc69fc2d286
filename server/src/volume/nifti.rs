//! NIfTI-1 reader (`.nii`, `.nii.gz`, `.hdr`/`.img` pairs), our own parser.
//!
//! - Endianness from `sizeof_hdr` (348 in one byte order or the other).
//! - Placement: `sform` when `sform_code > 0`, else the `qform` quaternion when
//!   `qform_code > 0`, else `pixdim` alone (NIfTI "method 1"). NIfTI's world is RAS+ already,
//!   so `file_space` is `RAS` and both affines are the same. Spatial units in `xyzt_units`
//!   (metre, micron) are converted to millimetres; unknown units are taken as millimetres.
//! - Values: `scl_slope`/`scl_inter` (slope 0 = no scaling), applied through
//!   [`Modality::with_scaling`]; the voxels keep their stored type.

use std::fs::File;
use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};

use flate2::read::MultiGzDecoder;
use glam::{DMat4, DVec4};

use super::read::{
    check_affine, check_dims, decode_voxels, is_gzip_magic, read_data, read_prefix, skip_bytes,
};
use super::{Modality, ReadOptions, Result, VolumeError, VoxelType};

/// Size of a NIfTI-1 header.
pub const HEADER_SIZE: usize = 348;

/// Where the voxel-to-world transform came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AffineSource {
    Sform,
    Qform,
    Pixdim,
}

impl AffineSource {
    pub fn field(self) -> &'static str {
        match self {
            AffineSource::Sform => "sform",
            AffineSource::Qform => "qform",
            AffineSource::Pixdim => "pixdim",
        }
    }
}

/// The fields of a NIfTI-1 header that mmvi uses, already validated.
#[derive(Clone, Debug, PartialEq)]
pub struct NiftiHeader {
    pub little_endian: bool,
    /// `n+1` (single file) or `ni1` (header + image pair); `false` for neither (Analyze 7.5).
    pub single_file: bool,
    pub has_magic: bool,
    pub dims: [u64; 3],
    pub voxel_type: VoxelType,
    /// Byte offset of the voxel data (in the `.nii`, or in the `.img` of a pair).
    pub vox_offset: u64,
    /// `(slope, inter)`; `(1, 0)` when the file has no scaling.
    pub scaling: (f64, f64),
    pub affine: DMat4,
    pub affine_source: AffineSource,
}

struct Fields<'a> {
    b: &'a [u8],
    le: bool,
}

impl Fields<'_> {
    fn arr<const N: usize>(&self, off: usize) -> [u8; N] {
        let mut a = [0u8; N];
        a.copy_from_slice(&self.b[off..off + N]);
        a
    }
    fn i16(&self, off: usize) -> i16 {
        let a = self.arr::<2>(off);
        if self.le { i16::from_le_bytes(a) } else { i16::from_be_bytes(a) }
    }
    fn f32(&self, off: usize) -> f64 {
        let a = self.arr::<4>(off);
        (if self.le { f32::from_le_bytes(a) } else { f32::from_be_bytes(a) }) as f64
    }
}

fn datatype(code: i16) -> std::result::Result<VoxelType, String> {
    Ok(match code {
        2 => VoxelType::U8,
        4 => VoxelType::I16,
        8 => VoxelType::I32,
        16 => VoxelType::F32,
        64 => VoxelType::F64,
        256 => VoxelType::I8,
        512 => VoxelType::U16,
        768 => VoxelType::U32,
        other => {
            let what = match other {
                0 => "unknown",
                1 => "binary",
                32 => "complex64",
                128 => "rgb24",
                1024 => "int64",
                1280 => "uint64",
                1536 => "float128",
                1792 => "complex128",
                2048 => "complex256",
                2304 => "rgba32",
                _ => "not a NIfTI-1 code",
            };
            return Err(format!("datatype {other} ({what})"));
        }
    })
}

/// Parses and validates a NIfTI-1 header (at least [`HEADER_SIZE`] bytes). `path` only names
/// the file in errors.
pub fn parse_header(path: &Path, b: &[u8]) -> Result<NiftiHeader> {
    if b.len() < HEADER_SIZE {
        return Err(VolumeError::format(
            path,
            format!("truncated NIfTI-1 header: {} of {HEADER_SIZE} bytes", b.len()),
        ));
    }
    let le = if i32::from_le_bytes([b[0], b[1], b[2], b[3]]) == HEADER_SIZE as i32 {
        true
    } else if i32::from_be_bytes([b[0], b[1], b[2], b[3]]) == HEADER_SIZE as i32 {
        false
    } else {
        let v = i32::from_le_bytes([b[0], b[1], b[2], b[3]]);
        let hint = if v == 540 || i32::from_be_bytes([b[0], b[1], b[2], b[3]]) == 540 {
            " (this is NIfTI-2, not supported)"
        } else {
            ""
        };
        return Err(VolumeError::field(
            path,
            "sizeof_hdr",
            format!("{v} in either byte order, expected 348: not a NIfTI-1 file{hint}"),
        ));
    };
    let f = Fields { b, le };
    let magic = &b[344..348];
    let (has_magic, single_file) = match magic {
        b"n+1\0" => (true, true),
        b"ni1\0" => (true, false),
        _ => (false, false),
    };

    // dim[0] = number of dimensions, dim[1..=7] = sizes.
    let ndim = f.i16(40);
    if !(1..=7).contains(&ndim) {
        return Err(VolumeError::field(path, "dim", format!("dim[0] = {ndim}, expected 1..7")));
    }
    let mut dims = [1u64; 3];
    for i in 1..=ndim as usize {
        let d = f.i16(40 + 2 * i);
        if d < 0 {
            return Err(VolumeError::field(path, "dim", format!("dim[{i}] = {d} is negative")));
        }
        if i <= 3 {
            dims[i - 1] = d as u64;
        } else if d > 1 {
            return Err(VolumeError::field(
                path,
                "dim",
                format!("dim[{i}] = {d}: only 3-D volumes are supported (one time point, one component)"),
            ));
        }
    }

    let code = f.i16(70);
    let voxel_type =
        datatype(code).map_err(|name| VolumeError::UnknownType { path: path.to_path_buf(), name })?;

    let vox_offset = f.f32(108);
    if !vox_offset.is_finite() || vox_offset < 0.0 || vox_offset > u32::MAX as f64 {
        return Err(VolumeError::field(
            path,
            "vox_offset",
            format!("{vox_offset} is not a valid byte offset"),
        ));
    }
    let vox_offset = vox_offset as u64;
    if single_file && vox_offset < HEADER_SIZE as u64 {
        return Err(VolumeError::field(
            path,
            "vox_offset",
            format!("{vox_offset} lies inside the header (a .nii needs at least 348)"),
        ));
    }

    let scaling = if has_magic {
        let slope = f.f32(112);
        let inter = f.f32(116);
        if !slope.is_finite() {
            return Err(VolumeError::field(path, "scl_slope", format!("{slope} is not a finite number")));
        }
        if slope == 0.0 {
            (1.0, 0.0)
        } else {
            if !inter.is_finite() {
                return Err(VolumeError::field(path, "scl_inter", format!("{inter} is not a finite number")));
            }
            (slope, inter)
        }
    } else {
        (1.0, 0.0)
    };

    // Spatial unit: bits 0-2 of xyzt_units. 1 = metre, 2 = mm, 3 = micron; 0 = unknown (mm).
    let unit_mm = match b[123] & 0x07 {
        1 => 1000.0,
        3 => 0.001,
        _ => 1.0,
    };
    let pixdim: [f64; 8] = std::array::from_fn(|i| f.f32(76 + 4 * i));
    let (qform_code, sform_code) = if has_magic { (f.i16(252), f.i16(254)) } else { (0, 0) };

    let (mut affine, source) = if sform_code > 0 {
        let row = |off: usize| DVec4::new(f.f32(off), f.f32(off + 4), f.f32(off + 8), f.f32(off + 12));
        let (rx, ry, rz) = (row(280), row(296), row(312));
        let m = DMat4::from_cols(
            DVec4::new(rx.x, ry.x, rz.x, 0.0),
            DVec4::new(rx.y, ry.y, rz.y, 0.0),
            DVec4::new(rx.z, ry.z, rz.z, 0.0),
            DVec4::new(rx.w, ry.w, rz.w, 1.0),
        );
        (m, AffineSource::Sform)
    } else if qform_code > 0 {
        (qform_affine(&f, &pixdim), AffineSource::Qform)
    } else {
        let m = DMat4::from_cols(
            DVec4::new(pixdim[1], 0.0, 0.0, 0.0),
            DVec4::new(0.0, pixdim[2], 0.0, 0.0),
            DVec4::new(0.0, 0.0, pixdim[3], 0.0),
            DVec4::W,
        );
        (m, AffineSource::Pixdim)
    };
    if unit_mm != 1.0 {
        let mut cols = affine.to_cols_array();
        for v in &mut cols[..15] {
            *v *= unit_mm;
        }
        affine = DMat4::from_cols_array(&cols);
    }
    check_affine(path, source.field(), &affine)?;

    Ok(NiftiHeader {
        little_endian: le,
        single_file,
        has_magic,
        dims,
        voxel_type,
        vox_offset,
        scaling,
        affine,
        affine_source: source,
    })
}

/// NIfTI "method 2": rotation from the quaternion (b, c, d), a = sqrt(1 − b² − c² − d²),
/// voxel sizes from pixdim, qfac = pixdim[0] (±1) flips the third axis, offsets qoffset.
fn qform_affine(f: &Fields<'_>, pixdim: &[f64; 8]) -> DMat4 {
    let (mut b, mut c, mut d) = (f.f32(256), f.f32(260), f.f32(264));
    let (qx, qy, qz) = (f.f32(268), f.f32(272), f.f32(276));
    let s = b * b + c * c + d * d;
    let a = if s > 1.0 {
        // Not a unit quaternion: normalize (b, c, d) and take a = 0, as nifti1_io does.
        let n = s.sqrt();
        b /= n;
        c /= n;
        d /= n;
        0.0
    } else {
        (1.0 - s).sqrt()
    };
    let qfac = if pixdim[0] < 0.0 { -1.0 } else { 1.0 };
    let (dx, dy, dz) = (pixdim[1], pixdim[2], qfac * pixdim[3]);
    let r = [
        [a * a + b * b - c * c - d * d, 2.0 * (b * c - a * d), 2.0 * (b * d + a * c)],
        [2.0 * (b * c + a * d), a * a + c * c - b * b - d * d, 2.0 * (c * d - a * b)],
        [2.0 * (b * d - a * c), 2.0 * (c * d + a * b), a * a + d * d - b * b - c * c],
    ];
    DMat4::from_cols(
        DVec4::new(r[0][0] * dx, r[1][0] * dx, r[2][0] * dx, 0.0),
        DVec4::new(r[0][1] * dy, r[1][1] * dy, r[2][1] * dy, 0.0),
        DVec4::new(r[0][2] * dz, r[1][2] * dz, r[2][2] * dz, 0.0),
        DVec4::new(qx, qy, qz, 1.0),
    )
}

/// Opens `path`, transparently decompressing gzip (detected by its magic bytes, so a `.nii.gz`
/// that is not gzip is a clear error). Returns the reader and whether it is compressed.
fn open_maybe_gz(path: &Path) -> Result<(Box<dyn Read>, bool, Option<u64>)> {
    let file = File::open(path).map_err(|e| VolumeError::io(path, e))?;
    let len = file.metadata().map_err(|e| VolumeError::io(path, e))?.len();
    let mut r = BufReader::new(file);
    let head = {
        use std::io::BufRead;
        r.fill_buf().map_err(|e| VolumeError::io(path, e))?.to_vec()
    };
    let named_gz = path.to_string_lossy().to_ascii_lowercase().ends_with(".gz");
    if is_gzip_magic(&head) {
        Ok((Box::new(MultiGzDecoder::new(r)), true, None))
    } else if named_gz {
        Err(VolumeError::Gzip {
            path: path.to_path_buf(),
            message: "not gzip data (no gzip magic bytes)".into(),
        })
    } else {
        Ok((Box::new(r), false, Some(len)))
    }
}

fn sibling(path: &Path, from: &str, to: &str) -> Option<PathBuf> {
    let name = path.file_name()?.to_string_lossy().into_owned();
    let lower = name.to_ascii_lowercase();
    if !lower.ends_with(from) {
        return None;
    }
    let stem = &name[..name.len() - from.len()];
    // Keep the case of the original extension's first letter (scan.HDR -> scan.IMG).
    let ext = if name[name.len() - from.len()..].chars().nth(1).is_some_and(|c| c.is_ascii_uppercase()) {
        to.to_ascii_uppercase()
    } else {
        to.to_string()
    };
    Some(path.with_file_name(format!("{stem}{ext}")))
}

/// Reads a NIfTI-1 volume: `.nii`, `.nii.gz`, or a `.hdr`/`.img` pair (either name).
pub fn read_nifti(path: &Path, opts: &ReadOptions) -> Result<Modality> {
    let lower = path.to_string_lossy().to_ascii_lowercase();
    let (hdr_path, img_path) = if lower.ends_with(".img") {
        (sibling(path, ".img", ".hdr").unwrap_or_else(|| path.to_path_buf()), Some(path.to_path_buf()))
    } else if lower.ends_with(".hdr") {
        (path.to_path_buf(), sibling(path, ".hdr", ".img"))
    } else {
        (path.to_path_buf(), None)
    };

    let (mut r, gz, file_len) = open_maybe_gz(&hdr_path)?;
    let head = read_prefix(&mut r, HEADER_SIZE, &hdr_path, gz)?;
    let h = parse_header(&hdr_path, &head)?;
    let (dims, count, nbytes) = check_dims(&hdr_path, "dim", h.dims, h.voxel_type, opts.voxel_budget())?;

    let bytes = match img_path {
        None => {
            if !h.single_file {
                return Err(VolumeError::field(
                    &hdr_path,
                    "magic",
                    "expected `n+1` for a single-file .nii (`ni1` headers need their .img)",
                ));
            }
            if let Some(len) = file_len {
                let need = h.vox_offset + nbytes;
                if len < need {
                    return Err(VolumeError::Truncated {
                        path: hdr_path.clone(),
                        expected: nbytes,
                        found: len.saturating_sub(h.vox_offset),
                    });
                }
            }
            skip_bytes(&mut r, h.vox_offset - HEADER_SIZE as u64, &hdr_path, gz, "vox_offset", &opts.cancel)?;
            read_data(&mut r, nbytes, &hdr_path, gz, &opts.cancel)?
        }
        Some(img) => {
            drop(r);
            let (mut ir, igz, ilen) = open_maybe_gz(&img)?;
            if let Some(len) = ilen {
                if len < h.vox_offset + nbytes {
                    return Err(VolumeError::Truncated {
                        path: img.clone(),
                        expected: nbytes,
                        found: len.saturating_sub(h.vox_offset),
                    });
                }
            }
            skip_bytes(&mut ir, h.vox_offset, &img, igz, "vox_offset", &opts.cancel)?;
            read_data(&mut ir, nbytes, &img, igz, &opts.cancel)?
        }
    };
    debug_assert_eq!(bytes.len(), count * h.voxel_type.size_bytes());
    let voxels = decode_voxels(h.voxel_type, &bytes, h.little_endian);
    drop(bytes);
    let mut m = Modality::new(super::read::file_stem(path), dims, voxels, h.affine);
    m.file_space = "RAS".into();
    m.file_space_from_voxel = h.affine;
    if h.scaling != (1.0, 0.0) {
        m = m.with_scaling(h.scaling.0, h.scaling.1);
    }
    if !h.has_magic {
        m.notes.push("Analyze 7.5 header (no NIfTI magic): placement from pixdim only".into());
    }
    Ok(m)
}

/// Builds a NIfTI-1 header for tests and tools (single file, `vox_offset` 352, sform code 1).
pub fn encode_header(
    dims: [u16; 3],
    datatype: i16,
    bitpix: i16,
    sform_rows: [[f32; 4]; 3],
    scaling: (f32, f32),
    little_endian: bool,
) -> Vec<u8> {
    let mut b = vec![0u8; 352];
    let put16 = |b: &mut [u8], off: usize, v: i16| {
        let a = if little_endian { v.to_le_bytes() } else { v.to_be_bytes() };
        b[off..off + 2].copy_from_slice(&a);
    };
    let put32 = |b: &mut [u8], off: usize, v: i32| {
        let a = if little_endian { v.to_le_bytes() } else { v.to_be_bytes() };
        b[off..off + 4].copy_from_slice(&a);
    };
    let putf = |b: &mut [u8], off: usize, v: f32| {
        let a = if little_endian { v.to_le_bytes() } else { v.to_be_bytes() };
        b[off..off + 4].copy_from_slice(&a);
    };
    put32(&mut b, 0, 348);
    put16(&mut b, 40, 3);
    for (i, d) in dims.iter().enumerate() {
        put16(&mut b, 42 + 2 * i, *d as i16);
    }
    for i in 4..8 {
        put16(&mut b, 40 + 2 * i, 1);
    }
    put16(&mut b, 70, datatype);
    put16(&mut b, 72, bitpix);
    putf(&mut b, 76, 1.0);
    let column_length = |c: usize| sform_rows.iter().map(|r| r[c] * r[c]).sum::<f32>().sqrt();
    for c in 0..3 {
        putf(&mut b, 80 + 4 * c, column_length(c));
    }
    putf(&mut b, 108, 352.0);
    putf(&mut b, 112, scaling.0);
    putf(&mut b, 116, scaling.1);
    b[123] = 2; // mm
    put16(&mut b, 254, 1);
    for (r, row) in sform_rows.iter().enumerate() {
        for (c, v) in row.iter().enumerate() {
            putf(&mut b, 280 + 16 * r + 4 * c, *v);
        }
    }
    b[344..348].copy_from_slice(b"n+1\0");
    b
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const ROWS: [[f32; 4]; 3] = [[2.0, 0.0, 0.0, -10.0], [0.0, 3.0, 0.0, 5.0], [0.0, 0.0, 4.0, 1.5]];

    #[test]
    fn nifti_header_both_endiannesses() {
        for le in [true, false] {
            let b = encode_header([4, 5, 6], 512, 16, ROWS, (2.0, -1.0), le);
            let h = parse_header(Path::new("t.nii"), &b).unwrap();
            assert_eq!(h.little_endian, le);
            assert_eq!(h.dims, [4, 5, 6]);
            assert_eq!(h.voxel_type, VoxelType::U16);
            assert_eq!(h.scaling, (2.0, -1.0));
            assert_eq!(h.affine_source, AffineSource::Sform);
            assert_eq!(h.affine.w_axis, DVec4::new(-10.0, 5.0, 1.5, 1.0));
            assert_eq!(h.affine.y_axis, DVec4::new(0.0, 3.0, 0.0, 0.0));
        }
    }

    #[test]
    fn nifti_qform_identity_quaternion_and_qfac() {
        let mut b = encode_header([4, 5, 6], 2, 8, ROWS, (0.0, 0.0), true);
        b[254..256].copy_from_slice(&0i16.to_le_bytes()); // no sform
        b[252..254].copy_from_slice(&1i16.to_le_bytes()); // qform
        b[76..80].copy_from_slice(&(-1.0f32).to_le_bytes()); // qfac = -1
        for (i, v) in [2.0f32, 3.0, 4.0].iter().enumerate() {
            b[80 + 4 * i..84 + 4 * i].copy_from_slice(&v.to_le_bytes());
        }
        for (i, v) in [7.0f32, 8.0, 9.0].iter().enumerate() {
            b[268 + 4 * i..272 + 4 * i].copy_from_slice(&v.to_le_bytes());
        }
        let h = parse_header(Path::new("q.nii"), &b).unwrap();
        assert_eq!(h.affine_source, AffineSource::Qform);
        assert_eq!(h.scaling, (1.0, 0.0), "slope 0 means no scaling");
        let expect = DMat4::from_cols(
            DVec4::new(2.0, 0.0, 0.0, 0.0),
            DVec4::new(0.0, 3.0, 0.0, 0.0),
            DVec4::new(0.0, 0.0, -4.0, 0.0),
            DVec4::new(7.0, 8.0, 9.0, 1.0),
        );
        assert_eq!(h.affine, expect);

        // A 180° rotation about z: quaternion (b, c, d) = (0, 0, 1).
        b[264..268].copy_from_slice(&1.0f32.to_le_bytes());
        let h = parse_header(Path::new("q.nii"), &b).unwrap();
        assert_eq!(h.affine.x_axis.truncate(), glam::DVec3::new(-2.0, 0.0, 0.0));
        assert_eq!(h.affine.y_axis.truncate(), glam::DVec3::new(0.0, -3.0, 0.0));
    }

    #[test]
    fn nifti_pixdim_fallback_and_units() {
        let mut b = encode_header([4, 5, 6], 16, 32, ROWS, (1.0, 0.0), true);
        b[254..256].copy_from_slice(&0i16.to_le_bytes());
        b[123] = 3; // micron
        let h = parse_header(Path::new("p.nii"), &b).unwrap();
        assert_eq!(h.affine_source, AffineSource::Pixdim);
        assert!((h.affine.x_axis.x - 0.002).abs() < 1e-12);
        assert!((h.affine.z_axis.z - 0.004).abs() < 1e-12);
    }

    #[test]
    fn nifti_header_errors_name_the_field() {
        let p = Path::new("bad.nii");
        let good = encode_header([4, 5, 6], 2, 8, ROWS, (1.0, 0.0), true);
        let msg = |b: &[u8]| parse_header(p, b).unwrap_err().to_string();
        assert!(msg(&good[..100]).contains("truncated"));
        let mut b = good.clone();
        b[0..4].copy_from_slice(&540i32.to_le_bytes());
        assert!(msg(&b).contains("NIfTI-2"));
        let mut b = good.clone();
        b[70..72].copy_from_slice(&128i16.to_le_bytes());
        assert!(msg(&b).contains("rgb24"));
        let mut b = good.clone();
        b[112..116].copy_from_slice(&f32::NAN.to_le_bytes());
        assert!(msg(&b).contains("scl_slope"));
        let mut b = good.clone();
        b[280..328].fill(0);
        assert!(msg(&b).contains("sform"));
        let mut b = good.clone();
        b[48..50].copy_from_slice(&3i16.to_le_bytes());
        b[40..42].copy_from_slice(&4i16.to_le_bytes());
        assert!(msg(&b).contains("dim[4] = 3"));
        let mut b = good.clone();
        b[108..112].copy_from_slice(&100.0f32.to_le_bytes());
        assert!(msg(&b).contains("vox_offset"));
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

        #[test]
        fn nifti_header_parser_never_panics_on_random_bytes(b in proptest::collection::vec(any::<u8>(), 0..400)) {
            let _ = parse_header(Path::new("r.nii"), &b);
        }

        #[test]
        fn nifti_header_parser_never_panics_on_mutations(
            le in any::<bool>(),
            muts in proptest::collection::vec((0usize..352, any::<u8>()), 1..12),
        ) {
            let mut b = encode_header([4, 5, 6], 512, 16, ROWS, (1.0, 0.0), le);
            for (i, v) in muts {
                b[i] = v;
            }
            if let Ok(h) = parse_header(Path::new("m.nii"), &b) {
                prop_assert!(h.dims.iter().all(|&d| d <= i16::MAX as u64));
                prop_assert!(h.affine.to_cols_array().iter().all(|v| v.is_finite()));
            }
        }

        #[test]
        fn nifti_reader_never_panics_on_mutated_files(
            muts in proptest::collection::vec((0usize..400, any::<u8>()), 1..8),
            cut in 0usize..500,
        ) {
            let mut b = encode_header([4, 5, 6], 512, 16, ROWS, (1.0, 0.0), true);
            b.extend((0..240u32).map(|i| i as u8));
            for (i, v) in muts {
                if i < b.len() { b[i] = v; }
            }
            b.truncate(cut.max(1));
            let dir = tempfile::tempdir().unwrap();
            let p = dir.path().join("m.nii");
            std::fs::write(&p, &b).unwrap();
            let opts = ReadOptions { max_voxels: Some(1 << 16), ..Default::default() };
            if let Ok(m) = read_nifti(&p, &opts) {
                prop_assert_eq!(m.voxel_count(), m.voxels.len());
            }
        }
    }
}
