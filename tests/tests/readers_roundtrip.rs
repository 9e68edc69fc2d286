//! Writers and readers agree: NRRD and raw + JSON round trips for every voxel type, big-endian
//! NRRD and NIfTI built by hand, detached `.nhdr`, `.hdr`/`.img` pairs, raw via the raw file and
//! via its sidecar.

use std::path::Path;

use mmvi::volume::model::{mat4_from_rows, mat4_rows};
use mmvi::volume::nifti::encode_header;
use mmvi::volume::nrrd::write_nrrd;
use mmvi::volume::raw::write_raw;
use mmvi::volume::{Modality, ReadOptions, VoxelType, Voxels, read_file};

const DIMS: [usize; 3] = [5, 4, 3];
const N: usize = 60;

/// One volume of every voxel type, with values that use the type's range (negative, large,
/// fractional).
fn every_type() -> Vec<Voxels> {
    let i = 0..N as i64;
    vec![
        Voxels::U8(i.clone().map(|v| (v * 4) as u8).collect()),
        Voxels::I8(i.clone().map(|v| (v * 4 - 120) as i8).collect()),
        Voxels::U16(i.clone().map(|v| (v * 1000) as u16).collect()),
        Voxels::I16(i.clone().map(|v| (v * 1000 - 30000) as i16).collect()),
        Voxels::U32(i.clone().map(|v| (v * 70_000_000) as u32).collect()),
        Voxels::I32(i.clone().map(|v| (v * 70_000_000 - 2_000_000_000) as i32).collect()),
        Voxels::F32(i.clone().map(|v| v as f32 * 0.37 - 5.5).collect()),
        Voxels::F64(i.map(|v| v as f64 * 1e-3 - 1e300 * (v % 2) as f64).collect()),
    ]
}

/// A rotated, flipped, offset LPS placement as a NRRD file would state it.
fn lps_affine() -> [[f64; 4]; 4] {
    [[0.0, -0.5, 0.0, 12.25], [0.75, 0.0, 0.0, -3.5], [0.0, 0.0, -2.0, 40.0], [0.0, 0.0, 0.0, 1.0]]
}

#[test]
fn nrrd_roundtrip_every_voxel_type() {
    let dir = tempfile::tempdir().unwrap();
    for v in every_type() {
        let ty = v.voxel_type();
        let mut m = Modality::new("vol", DIMS, v.clone(), mat4_from_rows(&lps_affine()));
        // A file in LPS: world = LPS with x and y negated.
        m.file_space = "left-posterior-superior".into();
        m.file_space_from_voxel = mat4_from_rows(&lps_affine());
        let mut world = lps_affine();
        for v in world.iter_mut().take(2).flatten() {
            *v = -*v;
        }
        m.world_from_voxel = mat4_from_rows(&world);

        let p = dir.path().join(format!("v_{}.nrrd", ty.name()));
        write_nrrd(&p, &m).unwrap();
        let r = read_file(&p, &ReadOptions::default()).unwrap();
        assert_eq!(r.voxel_type(), ty);
        assert_eq!(r.dims, DIMS);
        assert_eq!(r.voxels, v, "{}", ty.name());
        assert_eq!(r.file_space, "left-posterior-superior");
        assert_eq!(mat4_rows(&r.file_space_from_voxel), lps_affine(), "{}", ty.name());
        assert_eq!(mat4_rows(&r.world_from_voxel), world, "{}", ty.name());
        assert_eq!(r.value_range, m.value_range);
    }
    let leftovers: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(leftovers.len(), 8, "only the eight files, no temporaries: {leftovers:?}");
}

#[test]
fn nrrd_roundtrip_ras_modality_and_scaling() {
    let dir = tempfile::tempdir().unwrap();
    let affine =
        [[2.0, 0.0, 0.0, -90.0], [0.0, 2.0, 0.0, -125.0], [0.0, 0.0, 2.0, -71.0], [0.0, 0.0, 0.0, 1.0]];
    let m = Modality::new("ct", DIMS, Voxels::I16((0..N as i16).collect()), mat4_from_rows(&affine))
        .with_scaling(2.5, -1024.0);
    let p = dir.path().join("ct.nrrd");
    write_nrrd(&p, &m).unwrap();
    let text = std::fs::read(&p).unwrap();
    assert!(text.starts_with(b"NRRD0004\n"));
    let r = read_file(&p, &ReadOptions::default()).unwrap();
    assert_eq!(r.file_space, "right-anterior-superior");
    assert_eq!(mat4_rows(&r.world_from_voxel), affine);
    assert_eq!((r.scale_slope, r.scale_inter), (2.5, -1024.0));
    assert_eq!(r.value_range, [-1024.0, -1024.0 + 2.5 * 59.0]);
}

#[test]
fn raw_roundtrip_every_voxel_type_via_raw_and_json() {
    let dir = tempfile::tempdir().unwrap();
    let spacing_origin =
        [[0.5, 0.0, 0.0, 1.0], [0.0, 0.25, 0.0, 2.0], [0.0, 0.0, 3.0, -4.0], [0.0, 0.0, 0.0, 1.0]];
    for (i, v) in every_type().into_iter().enumerate() {
        let ty = v.voxel_type();
        // Half the types with a plain spacing + origin, half with a rotation.
        let affine = if i % 2 == 0 { spacing_origin } else { lps_affine() };
        let m = Modality::new("scan", DIMS, v.clone(), mat4_from_rows(&affine));
        let p = dir.path().join(format!("scan_{}.raw", ty.name()));
        write_raw(&p, &m).unwrap();
        let sidecar = dir.path().join(format!("scan_{}.raw.json", ty.name()));
        assert!(sidecar.is_file());
        let json: serde_json::Value = serde_json::from_slice(&std::fs::read(&sidecar).unwrap()).unwrap();
        assert_eq!(json["type"], ty.name());
        assert_eq!(json.get("world_from_voxel").is_some(), i % 2 == 1, "{json}");
        for path in [&p, &sidecar] {
            let r = read_file(path, &ReadOptions::default()).unwrap();
            assert_eq!(r.voxels, v, "{}", path.display());
            assert_eq!(r.dims, DIMS);
            assert_eq!(mat4_rows(&r.world_from_voxel), affine);
            assert_eq!(r.name, format!("scan_{}", ty.name()));
            assert!(r.notes.is_empty());
        }
    }
}

#[test]
fn raw_roundtrip_scaling_and_scan_json_sidecar() {
    let dir = tempfile::tempdir().unwrap();
    let m = Modality::new("pet", DIMS, Voxels::U16((0..N as u16).collect()), mat4_from_rows(&lps_affine()))
        .with_scaling(0.5, 10.0);
    let p = dir.path().join("pet.raw");
    write_raw(&p, &m).unwrap();
    // `scan.json` beside `scan.raw` works too, from either name.
    std::fs::rename(dir.path().join("pet.raw.json"), dir.path().join("pet.json")).unwrap();
    for path in [p.clone(), dir.path().join("pet.json")] {
        let r = read_file(&path, &ReadOptions::default()).unwrap();
        assert_eq!(r.voxels, m.voxels);
        assert_eq!((r.scale_slope, r.scale_inter), (0.5, 10.0));
        assert_eq!(r.value_range, [10.0, 10.0 + 0.5 * 59.0]);
    }
}

#[test]
fn raw_sidecar_with_file_field_offset_big_endian_and_default_spacing() {
    let dir = tempfile::tempdir().unwrap();
    let vals: Vec<i16> = (0..N as i16).map(|v| v * 300 - 9000).collect();
    let mut bytes = b"HEADER".to_vec();
    for v in &vals {
        bytes.extend_from_slice(&v.to_be_bytes());
    }
    std::fs::write(dir.path().join("data.bin"), &bytes).unwrap();
    let side = dir.path().join("meta.json");
    std::fs::write(&side, r#"{"dims":[5,4,3],"type":"int16","endian":"big","file":"data.bin","offset":6}"#)
        .unwrap();
    let r = read_file(&side, &ReadOptions::default()).unwrap();
    assert_eq!(r.voxels, Voxels::I16(vals.clone()));
    assert_eq!(r.spacing(), [1.0; 3]);
    assert!(r.notes.iter().any(|n| n.contains("assumed 1 mm")), "{:?}", r.notes);
    let r = read_file(&side, &ReadOptions { spacing: Some([2.0, 2.0, 4.0]), ..Default::default() }).unwrap();
    assert_eq!(r.spacing(), [2.0, 2.0, 4.0]);
}

#[test]
fn raw_inline_spec_from_options() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("volume.dat");
    std::fs::write(&p, (0..N as u8).collect::<Vec<u8>>()).unwrap();
    let mut spec = mmvi::volume::raw::RawSpec::new([5, 4, 3], VoxelType::U8);
    spec.origin = Some([1.0, 2.0, 3.0]);
    let opts = ReadOptions { raw: Some(spec), spacing: Some([0.5, 0.5, 0.5]), ..Default::default() };
    let r = read_file(&p, &opts).unwrap();
    assert_eq!(r.voxels, Voxels::U8((0..N as u8).collect()));
    assert_eq!(mat4_rows(&r.world_from_voxel)[0], [0.5, 0.0, 0.0, 1.0]);
}

fn be_bytes_u16(v: &[u16]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_be_bytes()).collect()
}

#[test]
fn nrrd_big_endian_attached_raw() {
    let dir = tempfile::tempdir().unwrap();
    let vals: Vec<u16> = (0..N as u16).map(|v| v * 1001).collect();
    let mut file = b"NRRD0005\ntype: unsigned short\ndimension: 3\nspace: RAS\nsizes: 5 4 3\n\
        space directions: (1,0,0) (0,2,0) (0,0,3)\nendian: big\nencoding: raw\nspace origin: (1,2,3)\n\n"
        .to_vec();
    file.extend(be_bytes_u16(&vals));
    let p = dir.path().join("be.nrrd");
    std::fs::write(&p, &file).unwrap();
    let r = read_file(&p, &ReadOptions::default()).unwrap();
    assert_eq!(r.voxels, Voxels::U16(vals));
    assert_eq!(r.file_space, "right-anterior-superior");
    assert_eq!(mat4_rows(&r.world_from_voxel)[1], [0.0, 2.0, 0.0, 2.0]);
}

#[test]
fn nrrd_detached_nhdr_with_line_and_byte_skip() {
    let dir = tempfile::tempdir().unwrap();
    let vals: Vec<u16> = (0..N as u16).map(|v| v * 7).collect();
    let mut data = b"some text line\nanother\nXYZW".to_vec();
    data.extend(vals.iter().flat_map(|x| x.to_le_bytes()));
    std::fs::create_dir(dir.path().join("d")).unwrap();
    std::fs::write(dir.path().join("d/vol data.raw"), &data).unwrap();
    let hdr = "NRRD0004\ntype: ushort\ndimension: 3\nsizes: 5 4 3\nspacings: 0.5 0.5 2\nendian: little\n\
               encoding: raw\nline skip: 2\nbyte skip: 4\ndata file: d/vol data.raw\n";
    let p = dir.path().join("vol.nhdr");
    std::fs::write(&p, hdr).unwrap();
    let r = read_file(&p, &ReadOptions::default()).unwrap();
    assert_eq!(r.name, "vol");
    assert_eq!(r.voxels, Voxels::U16(vals.clone()));
    assert_eq!(r.spacing(), [0.5, 0.5, 2.0]);

    // byte skip -1: the data are the last bytes of the file.
    let hdr = hdr.replace("line skip: 2\nbyte skip: 4", "byte skip: -1");
    std::fs::write(&p, hdr).unwrap();
    assert_eq!(read_file(&p, &ReadOptions::default()).unwrap().voxels, Voxels::U16(vals));
}

#[test]
fn nrrd_detached_gzip_data_file() {
    // A detached header pointing at the gzip data of an attached file written by write_nrrd.
    let dir = tempfile::tempdir().unwrap();
    let m = Modality::new(
        "x",
        DIMS,
        Voxels::F32((0..N).map(|v| v as f32 / 3.0).collect()),
        mat4_from_rows(&lps_affine()),
    );
    let attached = dir.path().join("a.nrrd");
    write_nrrd(&attached, &m).unwrap();
    let bytes = std::fs::read(&attached).unwrap();
    let split = bytes.windows(2).position(|w| w == b"\n\n").unwrap() + 2;
    std::fs::write(dir.path().join("a.raw.gz"), &bytes[split..]).unwrap();
    let header = String::from_utf8(bytes[..split - 1].to_vec()).unwrap() + "data file: a.raw.gz\n";
    let p = dir.path().join("a.nhdr");
    std::fs::write(&p, header).unwrap();
    let r = read_file(&p, &ReadOptions::default()).unwrap();
    assert_eq!(r.voxels, m.voxels);
}

fn rows_f32(r: [[f64; 4]; 4]) -> [[f32; 4]; 3] {
    [0, 1, 2].map(|i| r[i].map(|v| v as f32))
}

#[test]
fn nifti_big_endian_single_file() {
    let dir = tempfile::tempdir().unwrap();
    let affine =
        [[-2.0, 0.0, 0.0, 90.0], [0.0, 2.0, 0.0, -126.0], [0.0, 0.0, 2.0, -72.0], [0.0, 0.0, 0.0, 1.0]];
    let vals: Vec<u16> = (0..N as u16).map(|v| v * 999).collect();
    let mut b = encode_header([5, 4, 3], 512, 16, rows_f32(affine), (0.5, 3.0), false);
    b.extend(be_bytes_u16(&vals));
    let p = dir.path().join("be.nii");
    std::fs::write(&p, &b).unwrap();
    let r = read_file(&p, &ReadOptions::default()).unwrap();
    assert_eq!(r.dims, DIMS);
    assert_eq!(r.voxels, Voxels::U16(vals));
    assert_eq!(mat4_rows(&r.world_from_voxel), affine);
    assert_eq!(r.file_space, "RAS");
    assert_eq!(r.file_space_from_voxel, r.world_from_voxel);
    assert_eq!((r.scale_slope, r.scale_inter), (0.5, 3.0));
    assert_eq!(r.value_range, [3.0, 3.0 + 0.5 * 999.0 * 59.0]);
}

#[test]
fn nifti_every_voxel_type_little_endian() {
    let dir = tempfile::tempdir().unwrap();
    let affine = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];
    for v in every_type() {
        let ty = v.voxel_type();
        let code = match ty {
            VoxelType::U8 => 2,
            VoxelType::I8 => 256,
            VoxelType::U16 => 512,
            VoxelType::I16 => 4,
            VoxelType::U32 => 768,
            VoxelType::I32 => 8,
            VoxelType::F32 => 16,
            VoxelType::F64 => 64,
        };
        let mut b =
            encode_header([5, 4, 3], code, (ty.size_bytes() * 8) as i16, rows_f32(affine), (1.0, 0.0), true);
        b.extend(v.to_bytes(true));
        let p = dir.path().join(format!("t_{}.nii", ty.name()));
        std::fs::write(&p, &b).unwrap();
        assert_eq!(read_file(&p, &ReadOptions::default()).unwrap().voxels, v);
    }
}

#[test]
fn nifti_hdr_img_pair() {
    let dir = tempfile::tempdir().unwrap();
    let affine = [[3.0, 0.0, 0.0, 1.0], [0.0, 3.0, 0.0, 2.0], [0.0, 0.0, 3.0, 3.0], [0.0, 0.0, 0.0, 1.0]];
    let mut h = encode_header([5, 4, 3], 2, 8, rows_f32(affine), (1.0, 0.0), true);
    h.truncate(348);
    h[344..348].copy_from_slice(b"ni1\0");
    h[108..112].copy_from_slice(&0f32.to_le_bytes()); // vox_offset 0 in the .img
    std::fs::write(dir.path().join("pair.hdr"), &h).unwrap();
    std::fs::write(dir.path().join("pair.img"), (0..N as u8).collect::<Vec<_>>()).unwrap();
    for name in ["pair.hdr", "pair.img"] {
        let r = read_file(&dir.path().join(name), &ReadOptions::default()).unwrap();
        assert_eq!(r.voxels, Voxels::U8((0..N as u8).collect()));
        assert_eq!(mat4_rows(&r.world_from_voxel), affine);
        assert_eq!(r.name, "pair");
    }
}

#[test]
fn nifti_gzip_written_by_hand_is_read() {
    // write_nrrd's gzip stream reused as a .nii.gz: build the .nii, gzip it with the NRRD writer's
    // encoder by writing the .nii bytes as a u8 "volume" and cutting the NRRD header off.
    let dir = tempfile::tempdir().unwrap();
    let affine = [[1.5, 0.0, 0.0, -1.0], [0.0, 1.5, 0.0, -2.0], [0.0, 0.0, 1.5, -3.0], [0.0, 0.0, 0.0, 1.0]];
    let mut nii = encode_header([5, 4, 3], 4, 16, rows_f32(affine), (0.0, 0.0), true);
    let vals: Vec<i16> = (0..N as i16).map(|v| v - 30).collect();
    nii.extend(vals.iter().flat_map(|v| v.to_le_bytes()));
    let carrier = Modality::new("c", [nii.len(), 1, 1], Voxels::U8(nii.clone()), mat4_from_rows(&affine));
    let np = dir.path().join("carrier.nrrd");
    write_nrrd(&np, &carrier).unwrap();
    let bytes = std::fs::read(&np).unwrap();
    let split = bytes.windows(2).position(|w| w == b"\n\n").unwrap() + 2;
    let p = dir.path().join("h.nii.gz");
    std::fs::write(&p, &bytes[split..]).unwrap();
    let r = read_file(&p, &ReadOptions::default()).unwrap();
    assert_eq!(r.voxels, Voxels::I16(vals));
    assert_eq!(r.name, "h");
    assert_eq!(mat4_rows(&r.world_from_voxel), affine);
}

#[test]
fn manifest_write_then_load() {
    use mmvi::volume::manifest::{ManifestEntry, load_manifest, write_manifest};
    let dir = tempfile::tempdir().unwrap();
    let a = Modality::new("a", DIMS, Voxels::U8((0..N as u8).collect()), mat4_from_rows(&lps_affine()));
    write_nrrd(&dir.path().join("a.nrrd"), &a).unwrap();
    write_raw(&dir.path().join("b.raw"), &a).unwrap();
    let entries = [
        ManifestEntry {
            name: "A".into(),
            path: "a.nrrd".into(),
            window: Some([1.0, 50.0]),
            ..Default::default()
        },
        ManifestEntry { name: "B".into(), path: "b.raw".into(), labels: true, ..Default::default() },
    ];
    let m = dir.path().join("set.toml");
    write_manifest(&m, "set", &entries).unwrap();
    let v = load_manifest(&m, 1 << 20).unwrap();
    assert_eq!(v.name, "set");
    assert_eq!(v.modalities.len(), 2);
    assert_eq!(v.modalities[0].window, Some([1.0, 50.0]));
    assert!(v.modalities[1].labels);
    assert_eq!(v.modalities[1].voxels, a.voxels);
    assert!(Path::new(&m).is_file());
}
