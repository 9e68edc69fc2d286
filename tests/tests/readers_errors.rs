//! Every bad input of issue #2 part 8 gives a clear error that names the file and the field
//! (never a panic, never an allocation sized by an unchecked header).

use std::path::{Path, PathBuf};

use mmvi::volume::manifest::load_manifest;
use mmvi::volume::model::mat4_from_rows;
use mmvi::volume::nifti::encode_header;
use mmvi::volume::nrrd::write_nrrd;
use mmvi::volume::raw::write_raw;
use mmvi::volume::{Modality, ReadOptions, VolumeError, Voxels, read_file};

const ROWS: [[f32; 4]; 3] = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]];

fn err(path: &Path) -> String {
    err_with(path, &ReadOptions::default())
}

fn err_with(path: &Path, opts: &ReadOptions) -> String {
    match read_file(path, opts) {
        Ok(m) => panic!("{} read without error: {:?}", path.display(), m.dims),
        Err(e) => e.to_string(),
    }
}

#[track_caller]
fn assert_has(msg: &str, parts: &[&str]) {
    for p in parts {
        assert!(msg.contains(p), "message `{msg}` lacks `{p}`");
    }
}

fn write(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

fn nifti(dims: [u16; 3]) -> Vec<u8> {
    encode_header(dims, 2, 8, ROWS, (1.0, 0.0), true)
}

fn nrrd_header(fields: &str) -> String {
    format!("NRRD0004\n{fields}\n")
}

const NRRD_FIELDS: &str = "type: uint8\ndimension: 3\nspace: RAS\nsizes: 4 4 4\n\
    space directions: (1,0,0) (0,1,0) (0,0,1)\nencoding: raw\nspace origin: (0,0,0)\n";

#[test]
fn reader_error_truncated_nifti() {
    let dir = tempfile::tempdir().unwrap();
    let mut b = nifti([4, 4, 4]);
    b.extend([0u8; 30]);
    let p = write(dir.path(), "short.nii", &b);
    assert_has(&err(&p), &["short.nii", "truncated", "64 bytes", "holds 30"]);
}

#[test]
fn reader_error_truncated_nifti_header() {
    let dir = tempfile::tempdir().unwrap();
    let p = write(dir.path(), "tiny.nii", &nifti([4, 4, 4])[..200]);
    assert_has(&err(&p), &["tiny.nii", "truncated", "200 of 348"]);
}

#[test]
fn reader_error_truncated_nrrd_raw() {
    let dir = tempfile::tempdir().unwrap();
    let mut b = nrrd_header(NRRD_FIELDS).into_bytes();
    b.extend([1u8; 10]);
    let p = write(dir.path(), "short.nrrd", &b);
    assert_has(&err(&p), &["short.nrrd", "truncated", "64 bytes", "holds 10"]);
}

#[test]
fn reader_error_truncated_nrrd_gzip() {
    let dir = tempfile::tempdir().unwrap();
    let m = Modality::new(
        "x",
        [16, 16, 16],
        Voxels::U16((0..4096).map(|v| (v * 37 % 5000) as u16).collect()),
        mat4_from_rows(&IDENTITY),
    );
    let p = dir.path().join("cut.nrrd");
    write_nrrd(&p, &m).unwrap();
    let b = std::fs::read(&p).unwrap();
    std::fs::write(&p, &b[..b.len() * 2 / 3]).unwrap();
    assert_has(&err(&p), &["cut.nrrd", "truncated"]);
}

#[test]
fn reader_error_declared_sizes_larger_than_gzip_data() {
    // A complete gzip stream that holds fewer bytes than the sizes declare.
    let dir = tempfile::tempdir().unwrap();
    let small = Modality::new("s", [4, 4, 2], Voxels::U8(vec![5; 32]), mat4_from_rows(&IDENTITY));
    let p = dir.path().join("sizes.nrrd");
    write_nrrd(&p, &small).unwrap();
    let b = std::fs::read(&p).unwrap();
    let text = String::from_utf8_lossy(&b).replacen("sizes: 4 4 2", "sizes: 4 4 4", 1);
    let fixed: Vec<u8> = {
        let split = b.windows(2).position(|w| w == b"\n\n").unwrap() + 2;
        let mut h = text.as_bytes()[..split].to_vec();
        h.extend_from_slice(&b[split..]);
        h
    };
    std::fs::write(&p, fixed).unwrap();
    assert_has(&err(&p), &["sizes.nrrd", "truncated", "declares 64 bytes", "holds 32"]);
}

#[test]
fn reader_error_truncated_raw() {
    let dir = tempfile::tempdir().unwrap();
    let m = Modality::new("r", [4, 4, 4], Voxels::I16(vec![3; 64]), mat4_from_rows(&IDENTITY));
    let p = dir.path().join("scan.raw");
    write_raw(&p, &m).unwrap();
    std::fs::write(&p, [0u8; 100]).unwrap();
    assert_has(&err(&p), &["scan.raw", "truncated", "128 bytes", "holds 100"]);
    std::fs::write(&p, [0u8; 200]).unwrap();
    assert_has(&err(&p), &["scan.raw.json", "dims", "200 bytes", "need 128"]);
}

#[test]
fn reader_error_dims_overflow() {
    let dir = tempfile::tempdir().unwrap();
    let f = NRRD_FIELDS.replace("sizes: 4 4 4", "sizes: 4294967296 4294967296 4294967296");
    let p = write(dir.path(), "huge.nrrd", nrrd_header(&f).as_bytes());
    let opts = ReadOptions { max_voxels: Some(u64::MAX), ..Default::default() };
    assert_has(&err_with(&p, &opts), &["huge.nrrd", "overflow", "4294967296"]);
    let side = write(dir.path(), "huge.json", br#"{"dims":[18446744073709551615,2,1],"type":"u8"}"#);
    write(dir.path(), "huge", b"");
    assert_has(&err_with(&side, &opts), &["huge.json", "overflow"]);
}

#[test]
fn reader_error_dims_exceed_budget() {
    let dir = tempfile::tempdir().unwrap();
    // The header claims 2^30 voxels but the file holds none: refused before any allocation.
    let p = write(dir.path(), "big.nii", &nifti([1024, 1024, 1024]));
    let e = read_file(&p, &ReadOptions { max_voxels: Some(1 << 20), ..Default::default() }).unwrap_err();
    assert!(matches!(e, VolumeError::TooLarge { voxels: 1_073_741_824, limit: 1_048_576, .. }), "{e}");
    assert_has(&e.to_string(), &["big.nii", "exceed the budget"]);
    // Within the budget the real data length decides: truncated, not an allocation of 1 GiB.
    let e = read_file(&p, &ReadOptions { max_voxels: Some(1 << 31), ..Default::default() }).unwrap_err();
    assert!(matches!(e, VolumeError::Truncated { .. }), "{e}");
}

#[test]
fn reader_error_zero_dims() {
    let dir = tempfile::tempdir().unwrap();
    let mut b = nifti([4, 0, 4]);
    b.extend([0u8; 64]);
    let p = write(dir.path(), "zero.nii", &b);
    assert_has(&err(&p), &["zero.nii", "dim", "size 0 along axis 1"]);
    let f = NRRD_FIELDS.replace("sizes: 4 4 4", "sizes: 4 4 0");
    let p = write(dir.path(), "zero.nrrd", nrrd_header(&f).as_bytes());
    assert_has(&err(&p), &["zero.nrrd", "sizes", "size 0 along axis 2"]);
}

#[test]
fn reader_error_unknown_type() {
    let dir = tempfile::tempdir().unwrap();
    let mut b = encode_header([2, 2, 2], 128, 24, ROWS, (1.0, 0.0), true);
    b.extend([0u8; 24]);
    let p = write(dir.path(), "rgb.nii", &b);
    assert_has(&err(&p), &["rgb.nii", "unknown voxel type", "datatype 128", "rgb24"]);
    let p = write(dir.path(), "block.nrrd", nrrd_header(&NRRD_FIELDS.replace("uint8", "block")).as_bytes());
    assert_has(&err(&p), &["block.nrrd", "unknown voxel type `block`"]);
    let side = write(dir.path(), "s.json", br#"{"dims":[1,1,1],"type":"complex"}"#);
    write(dir.path(), "s.raw", &[0]);
    assert_has(&err(&side), &["s.json", "unknown voxel type `complex`"]);
}

#[test]
fn reader_error_unknown_encoding() {
    let dir = tempfile::tempdir().unwrap();
    for enc in ["bzip2", "ascii", "hex"] {
        let p = write(
            dir.path(),
            "enc.nrrd",
            nrrd_header(&NRRD_FIELDS.replace("encoding: raw", &format!("encoding: {enc}"))).as_bytes(),
        );
        assert_has(&err(&p), &["enc.nrrd", &format!("unknown encoding `{enc}`")]);
    }
}

#[test]
fn reader_error_singular_affine() {
    let dir = tempfile::tempdir().unwrap();
    let rows = [[1.0, 0.0, 0.0, 0.0], [2.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]];
    let mut b = encode_header([2, 2, 2], 2, 8, rows, (1.0, 0.0), true);
    b.extend([0u8; 8]);
    let p = write(dir.path(), "flat.nii", &b);
    assert_has(&err(&p), &["flat.nii", "singular", "sform"]);
    let f = NRRD_FIELDS.replace("(0,1,0) (0,0,1)", "(0,1,0) (0,2,0)");
    let p = write(dir.path(), "flat.nrrd", nrrd_header(&f).as_bytes());
    assert_has(&err(&p), &["flat.nrrd", "singular", "space directions"]);
    // qform with a zero voxel size.
    let mut b = encode_header([2, 2, 2], 2, 8, ROWS, (1.0, 0.0), true);
    b[254..256].copy_from_slice(&0i16.to_le_bytes());
    b[252..254].copy_from_slice(&1i16.to_le_bytes());
    b[84..88].copy_from_slice(&0f32.to_le_bytes());
    b.extend([0u8; 8]);
    let p = write(dir.path(), "q.nii", &b);
    assert_has(&err(&p), &["q.nii", "singular", "qform"]);
}

#[test]
fn reader_error_gzip_garbage() {
    let dir = tempfile::tempdir().unwrap();
    let p = write(dir.path(), "garbage.nii.gz", b"this is not gzip at all, just text");
    assert_has(&err(&p), &["garbage.nii.gz", "gzip"]);
    let mut junk = vec![0x1f, 0x8b, 8, 0, 0, 0, 0, 0, 0, 3];
    junk.extend((0..500u32).map(|i| (i * 97 % 251) as u8));
    let p = write(dir.path(), "junk.nii.gz", &junk);
    assert_has(&err(&p), &["junk.nii.gz", "gzip"]);
    let mut b = nrrd_header(&NRRD_FIELDS.replace("encoding: raw", "encoding: gzip")).into_bytes();
    b.extend(&junk);
    let p = write(dir.path(), "junk.nrrd", &b);
    assert_has(&err(&p), &["junk.nrrd", "gzip data is corrupt"]);
}

#[test]
fn reader_error_nan_in_headers() {
    let dir = tempfile::tempdir().unwrap();
    let mut b = nifti([2, 2, 2]);
    b[112..116].copy_from_slice(&f32::NAN.to_le_bytes());
    b.extend([0u8; 8]);
    let p = write(dir.path(), "nan.nii", &b);
    assert_has(&err(&p), &["nan.nii", "scl_slope", "NaN"]);
    let mut b = nifti([2, 2, 2]);
    b[108..112].copy_from_slice(&f32::NAN.to_le_bytes());
    let p = write(dir.path(), "nanoff.nii", &b);
    assert_has(&err(&p), &["nanoff.nii", "vox_offset"]);
    let f = NRRD_FIELDS.replace("space origin: (0,0,0)", "space origin: (nan,0,0)");
    let p = write(dir.path(), "nan.nrrd", nrrd_header(&f).as_bytes());
    assert_has(&err(&p), &["nan.nrrd", "space origin"]);
    let f = "type: uint8\ndimension: 3\nsizes: 4 4 4\nspacings: 1 nan 1\nencoding: raw\n";
    let p = write(dir.path(), "nansp.nrrd", nrrd_header(f).as_bytes());
    assert_has(&err(&p), &["nansp.nrrd", "spacings"]);
}

#[test]
fn reader_error_missing_file() {
    let dir = tempfile::tempdir().unwrap();
    for name in ["absent.nii.gz", "absent.nrrd", "absent.tif", "absent.raw", "absent.json", "absent.xyz"] {
        assert_has(&err(&dir.path().join(name)), &[name, "file not found"]);
    }
    // A detached header whose data file is missing names the data file.
    let f = nrrd_header(&format!("{NRRD_FIELDS}data file: gone.raw"));
    let p = write(dir.path(), "d.nhdr", f.as_bytes());
    assert_has(&err(&p), &["gone.raw", "file not found"]);
}

#[test]
fn reader_error_unsupported_file_type() {
    let dir = tempfile::tempdir().unwrap();
    let p = write(dir.path(), "picture.png", b"\x89PNG");
    assert_has(&err(&p), &["picture.png", "unsupported file type"]);
}

#[test]
fn reader_error_raw_without_sidecar() {
    let dir = tempfile::tempdir().unwrap();
    let p = write(dir.path(), "lonely.raw", &[0u8; 8]);
    assert_has(&err(&p), &["lonely.raw", "no JSON sidecar", "lonely.raw.json", "lonely.json"]);
}

fn manifest(dir: &Path, text: &str) -> PathBuf {
    write(dir, "set.toml", text.as_bytes())
}

fn manifest_err(p: &Path) -> String {
    match load_manifest(p, 1 << 24) {
        Ok(v) => panic!("manifest loaded: {} modalities", v.modalities.len()),
        Err(e) => e.to_string(),
    }
}

fn one_file(dir: &Path) {
    let m = Modality::new("x", [2, 2, 2], Voxels::U8(vec![1; 8]), mat4_from_rows(&IDENTITY));
    write_nrrd(&dir.join("x.nrrd"), &m).unwrap();
}

#[test]
fn manifest_error_empty() {
    let dir = tempfile::tempdir().unwrap();
    let p = manifest(dir.path(), "");
    assert_has(&manifest_err(&p), &["set.toml", "no modalities"]);
    let p = manifest(dir.path(), "name = \"nothing\"\n");
    assert_has(&manifest_err(&p), &["set.toml", "no modalities"]);
}

#[test]
fn manifest_error_missing_file() {
    let dir = tempfile::tempdir().unwrap();
    let p = manifest(dir.path(), "name = \"s\"\n[[modality]]\nname = \"T1\"\npath = \"nope.nii.gz\"\n");
    assert_has(&manifest_err(&p), &["set.toml", "modality[0] `T1`", "nope.nii.gz", "file not found"]);
    let e = manifest_err(&dir.path().join("absent.toml"));
    assert_has(&e, &["absent.toml", "file not found"]);
}

#[test]
fn manifest_error_bad_window() {
    let dir = tempfile::tempdir().unwrap();
    one_file(dir.path());
    for (w, why) in [
        ("[10.0, 10.0]", "min 10 must be less than max 10"),
        ("[nan, 1.0]", "finite"),
        ("[1.0, inf]", "finite"),
    ] {
        let p = manifest(dir.path(), &format!("[[modality]]\npath = \"x.nrrd\"\nwindow = {w}\n"));
        assert_has(&manifest_err(&p), &["set.toml", "modality[0].window", why]);
    }
}

#[test]
fn manifest_error_duplicate_names() {
    let dir = tempfile::tempdir().unwrap();
    one_file(dir.path());
    let p = manifest(
        dir.path(),
        "[[modality]]\nname = \"a\"\npath = \"x.nrrd\"\n[[modality]]\nname = \"a\"\npath = \"x.nrrd\"\n",
    );
    assert_has(&manifest_err(&p), &["set.toml", "modality[1].name", "duplicate modality name `a`"]);
    // Default names (the file stem) collide too.
    let p = manifest(dir.path(), "[[modality]]\npath = \"x.nrrd\"\n[[modality]]\npath = \"x.nrrd\"\n");
    assert_has(&manifest_err(&p), &["duplicate modality name `x`"]);
}

#[test]
fn manifest_error_unknown_field_and_bad_toml() {
    let dir = tempfile::tempdir().unwrap();
    one_file(dir.path());
    let p = manifest(dir.path(), "[[modality]]\npath = \"x.nrrd\"\nlabel = true\n");
    assert_has(&manifest_err(&p), &["set.toml", "unknown field `label`"]);
    let p = manifest(dir.path(), "[[modality]\npath = \"x.nrrd\"\n");
    assert_has(&manifest_err(&p), &["set.toml", "manifest"]);
    let p = manifest(dir.path(), "[[modality]]\nname = \"x\"\n");
    assert_has(&manifest_err(&p), &["set.toml", "missing field `path`"]);
}

#[test]
fn manifest_error_from_a_file_names_manifest_modality_and_file() {
    let dir = tempfile::tempdir().unwrap();
    let mut b = nifti([4, 4, 4]);
    b.extend([0u8; 3]);
    write(dir.path(), "short.nii", &b);
    let p = manifest(dir.path(), "[[modality]]\nname = \"T1\"\npath = \"short.nii\"\n");
    assert_has(&manifest_err(&p), &["set.toml", "modality[0] `T1`", "short.nii", "truncated"]);
    // The per-file budget of load_manifest applies.
    let mut b = nifti([64, 64, 64]);
    b.extend(vec![0u8; 64 * 64 * 64]);
    write(dir.path(), "big.nii", &b);
    let p = manifest(dir.path(), "[[modality]]\npath = \"big.nii\"\n");
    let e = load_manifest(&p, 1000).unwrap_err().to_string();
    assert_has(&e, &["set.toml", "big.nii", "262144 voxels exceed the budget of 1000"]);
}

const IDENTITY: [[f64; 4]; 4] =
    [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];

const MHA: &str = "ObjectType = Image\nNDims = 3\nBinaryData = True\nBinaryDataByteOrderMSB = False\n\
    CompressedData = False\nTransformMatrix = 1 0 0 0 1 0 0 0 1\nOffset = 0 0 0\n\
    ElementSpacing = 1 1 1\nDimSize = 4 4 4\nElementType = MET_USHORT\nElementDataFile = LOCAL\n";

#[test]
fn reader_error_metaimage_truncated_absurd_and_wrong_types() {
    let dir = tempfile::tempdir().unwrap();
    let mut b = MHA.as_bytes().to_vec();
    b.extend([0u8; 100]);
    let p = write(dir.path(), "short.mha", &b);
    assert_has(&err(&p), &["short.mha", "truncated", "128 bytes", "holds 100"]);
    let p =
        write(dir.path(), "huge.mha", MHA.replace("4 4 4", "4294967296 4294967296 4294967296").as_bytes());
    let opts = ReadOptions { max_voxels: Some(u64::MAX), ..Default::default() };
    assert_has(&err_with(&p, &opts), &["huge.mha", "overflow", "4294967296"]);
    let p = write(dir.path(), "big.mha", MHA.replace("4 4 4", "2048 1024 1024").as_bytes());
    assert_has(&err(&p), &["big.mha", "2147483648 voxels exceed the budget"]);
    let p = write(dir.path(), "ll.mha", MHA.replace("MET_USHORT", "MET_LONG_LONG").as_bytes());
    assert_has(&err(&p), &["ll.mha", "unknown voxel type `MET_LONG_LONG`"]);
    let p = write(
        dir.path(),
        "rgb.mha",
        MHA.replace("NDims = 3", "NDims = 3\nElementNumberOfChannels = 3").as_bytes(),
    );
    assert_has(&err(&p), &["rgb.mha", "ElementNumberOfChannels", "one channel"]);
    let p = write(dir.path(), "zero.mha", MHA.replace("4 4 4", "4 0 4").as_bytes());
    assert_has(&err(&p), &["zero.mha", "DimSize", "size 0 along axis 1"]);
    let p = write(dir.path(), "nan.mha", MHA.replace("Offset = 0 0 0", "Offset = 0 nan 0").as_bytes());
    assert_has(&err(&p), &["nan.mha", "Offset", "finite"]);
    let p = write(dir.path(), "picture.mha", b"\x89PNG\r\n\x1a\n");
    assert_has(&err(&p), &["picture.mha", "not a MetaImage file"]);
}

#[test]
fn reader_error_metaimage_zlib_garbage_and_detached_files() {
    let dir = tempfile::tempdir().unwrap();
    let mut b = MHA.replace("CompressedData = False", "CompressedData = True").into_bytes();
    b.extend((0..500u32).map(|i| (i * 97 % 251) as u8));
    let p = write(dir.path(), "junk.mha", &b);
    assert_has(&err(&p), &["junk.mha", "CompressedData", "zlib data is corrupt"]);
    let p = write(dir.path(), "gone.mhd", MHA.replace("LOCAL", "gone.raw").as_bytes());
    assert_has(&err(&p), &["gone.raw", "file not found"]);
    for bad in ["../outside.raw", "/etc/passwd", "sub/../../x.raw"] {
        let p = write(dir.path(), "escape.mhd", MHA.replace("LOCAL", bad).as_bytes());
        assert_has(&err(&p), &["escape.mhd", "ElementDataFile", bad, "inside the header's folder"]);
    }
    let p = write(dir.path(), "list.mhd", MHA.replace("LOCAL", "LIST\na.raw\n../b.raw\n").as_bytes());
    write(dir.path(), "a.raw", &[0u8; 64]);
    assert_has(&err(&p), &["list.mhd", "ElementDataFile", "../b.raw"]);
}
