//! DICOM series written by pydicom (`tests/fixtures/dicom/`, made by `make_fixtures.py` beside
//! them): a CT series whose file names and Instance Numbers are out of order along the normal,
//! with a rescale to HU, and the same volume as NIfTI (written by nibabel). Both give the same
//! geometry in `info --json` and the same voxels after resampling; `mmvi transform` runs on the
//! series; a folder of two series is refused unless one is picked.

use std::path::{Path, PathBuf};
use std::process::Command;

use mmvi::volume::model::mat4_rows;
use mmvi::volume::{MultiVolume, ReadOptions, read_file, resample};
use mmvi_tests::{mmvi_bin, repo_root};
use serde_json::Value;

fn fixtures() -> PathBuf {
    repo_root().join("tests/fixtures/dicom")
}

fn expected() -> Value {
    serde_json::from_str(&std::fs::read_to_string(fixtures().join("expected.json")).unwrap()).unwrap()
}

fn nums(v: &Value) -> Vec<f64> {
    v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()
}

#[test]
fn dicom_ct_series_reads_exactly() {
    let e = expected();
    let m = read_file(&fixtures().join("ct_series"), &ReadOptions::default()).unwrap();
    assert_eq!(m.dims.to_vec(), nums(&e["dims"]).iter().map(|&v| v as usize).collect::<Vec<_>>());
    assert_eq!(m.spacing().to_vec(), nums(&e["spacing"]));
    let rows: Vec<Vec<f64>> = e["ras_from_voxel"].as_array().unwrap().iter().map(nums).collect();
    let got = mat4_rows(&m.world_from_voxel);
    for (g, r) in got.iter().zip(&rows) {
        assert_eq!(g.to_vec(), *r, "ras_from_voxel");
    }
    assert_eq!(m.file_space, "LPS");
    assert_eq!(m.unit.as_deref(), Some("HU"));
    assert_eq!(m.value_range, [e["min"].as_f64().unwrap(), e["max"].as_f64().unwrap()]);
    for s in e["samples"].as_array().unwrap() {
        let s = nums(s);
        assert_eq!(m.value(s[0] as usize, s[1] as usize, s[2] as usize), s[3], "voxel {:?}", &s[..3]);
    }
}

fn info(path: &Path) -> Value {
    let o = Command::new(mmvi_bin()).args(["info", "--json"]).arg(path).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).unwrap()
}

#[test]
fn dicom_series_and_nifti_give_the_same_geometry_and_resampled_voxels() {
    let d = info(&fixtures().join("ct_series"));
    let n = info(&fixtures().join("ct.nii.gz"));
    let (dm, nm) = (&d["modalities"][0], &n["modalities"][0]);
    for key in ["dims", "spacing", "ras_from_voxel", "world_bounds", "min", "max"] {
        assert_eq!(dm[key], nm[key], "{key}");
    }
    assert_eq!(d["reference_grid"], n["reference_grid"]);

    let dicom = read_file(&fixtures().join("ct_series"), &ReadOptions::default()).unwrap();
    let nifti = read_file(&fixtures().join("ct.nii.gz"), &ReadOptions::default()).unwrap();
    let one = |m| MultiVolume { name: "x".into(), modalities: vec![m] };
    let a = resample::to_reference(&one(dicom), 1 << 20).unwrap();
    let b = resample::to_reference(&one(nifti), 1 << 20).unwrap();
    assert_eq!(a.grid, b.grid);
    assert_eq!(a.channels[0].data, b.channels[0].data, "resampled voxels");
}

#[test]
fn dicom_transform_runs_on_the_series() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ct.mmvi");
    let o = Command::new(mmvi_bin())
        .args(["transform", "-k", "8", "--json", "-o"])
        .arg(&out)
        .arg(fixtures().join("ct_series"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(out.exists());
}

#[test]
fn dicom_folder_with_two_series_lists_them_and_a_manifest_picks_one() {
    let e = expected();
    let folder = fixtures().join("two_series");
    let msg = read_file(&folder, &ReadOptions::default()).unwrap_err().to_string();
    for part in
        ["2 series", e["ct_series_uid"].as_str().unwrap(), "T1 fixture", "CT fixture", "3 slices", "4 slices"]
    {
        assert!(msg.contains(part), "`{msg}` lacks `{part}`");
    }
    let dir = tempfile::tempdir().unwrap();
    let m = dir.path().join("set.toml");
    std::fs::write(
        &m,
        format!(
            "[[modality]]\nname = \"CT\"\npath = {p:?}\nseries = \"CT fixture\"\n\
             [[modality]]\nname = \"MR\"\npath = {p:?}\nseries = {uid:?}\n",
            p = folder.display().to_string(),
            uid = e["mr_series_uid"].as_str().unwrap()
        ),
    )
    .unwrap();
    let v = mmvi::volume::manifest::load_manifest(&m, 1 << 20).unwrap();
    assert_eq!(v.modalities[0].dims, [16, 12, 4]);
    assert_eq!(v.modalities[1].dims, [16, 12, 3]);
    assert_eq!(v.modalities[0].unit.as_deref(), Some("HU"));
    assert_eq!(v.modalities[1].unit, None);
    let bad = ReadOptions { series: Some("nope".into()), ..Default::default() };
    let msg = read_file(&folder, &bad).unwrap_err().to_string();
    assert!(msg.contains("no series `nope`"), "{msg}");
}

#[test]
fn dicom_missing_slice_mixed_sizes_and_non_images_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let src = fixtures().join("ct_series");
    let copy = |to: &Path, skip: Option<&str>| {
        std::fs::create_dir_all(to).unwrap();
        for f in std::fs::read_dir(&src).unwrap() {
            let f = f.unwrap();
            if Some(f.file_name().to_str().unwrap()) != skip {
                std::fs::copy(f.path(), to.join(f.file_name())).unwrap();
            }
        }
    };
    // CT0003.dcm holds slice 9 (the last) and CT0004.dcm slice 5 (inner): see make_fixtures.py.
    let gap = dir.path().join("gap");
    copy(&gap, Some("CT0004.dcm"));
    let msg = read_file(&gap, &ReadOptions::default()).unwrap_err().to_string();
    assert!(msg.contains("a slice is missing") && msg.contains("ImagePositionPatient"), "{msg}");
    let end = dir.path().join("end");
    copy(&end, Some("CT0003.dcm"));
    assert_eq!(read_file(&end, &ReadOptions::default()).unwrap().dims, [16, 12, 9]);

    let mixed = dir.path().join("mixed");
    copy(&mixed, None);
    std::fs::copy(fixtures().join("two_series/MR0000.dcm"), mixed.join("MR.dcm")).unwrap();
    let msg = read_file(&mixed, &ReadOptions::default()).unwrap_err().to_string();
    assert!(msg.contains("2 series"), "{msg}");

    let junk = dir.path().join("junk");
    std::fs::create_dir_all(&junk).unwrap();
    std::fs::write(junk.join("notes.txt"), b"hello").unwrap();
    let msg = read_file(&junk, &ReadOptions::default()).unwrap_err().to_string();
    assert!(msg.contains("no DICOM image"), "{msg}");

    let mut b = std::fs::read(src.join("CT0000.dcm")).unwrap();
    b.truncate(b.len() - 100);
    let cut = dir.path().join("cut.dcm");
    std::fs::write(&cut, &b).unwrap();
    let msg = read_file(&cut, &ReadOptions::default()).unwrap_err().to_string();
    assert!(msg.contains("cut.dcm"), "{msg}");

    let budget = ReadOptions { max_voxels: Some(100), ..Default::default() };
    let msg = read_file(&src, &budget).unwrap_err().to_string();
    assert!(msg.contains("1920 voxels exceed the budget of 100"), "{msg}");
}
