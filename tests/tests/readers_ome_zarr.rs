//! OME-Zarr images written by ome-zarr-py on zarr-python 3 (`tests/fixtures/ome_zarr/`, made
//! by `make_fixtures.py` beside them): 0.4 on Zarr v2 with 3 channels and 3 levels, 0.5 on
//! Zarr v3 (sharded) with the datasets' and the multiscale's own scale and translation, and a
//! `t` axis (blosc). Dims, spacing, `ras_from_voxel` and value ranges are checked exactly
//! against what the writer reported; the level is picked by the voxel budget or forced; the
//! CLI's `info` and `transform` and a manifest read them; hostile images are refused naming
//! the field.

use std::path::{Path, PathBuf};
use std::process::Command;

use mmvi::volume::model::mat4_rows;
use mmvi::volume::{Modality, ReadOptions, VolumeError, read_file, read_modalities};
use mmvi_tests::{mmvi_bin, repo_root};
use serde_json::Value;

fn fixtures() -> PathBuf {
    repo_root().join("tests/fixtures/ome_zarr")
}

fn expected() -> Value {
    serde_json::from_str(&std::fs::read_to_string(fixtures().join("expected.json")).unwrap()).unwrap()
}

fn nums(v: &Value) -> Vec<f64> {
    v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()
}

/// Checks dims, spacing and `ras_from_voxel` of `m` against one level of expected.json.
fn check_geometry(m: &Modality, e: &Value) {
    let dims: Vec<usize> = nums(&e["dims"]).iter().map(|&v| v as usize).collect();
    assert_eq!(m.dims.to_vec(), dims, "{}: dims", m.name);
    assert_eq!(m.spacing().to_vec(), nums(&e["spacing"]), "{}: spacing", m.name);
    let rows: Vec<Vec<f64>> = e["ras_from_voxel"].as_array().unwrap().iter().map(nums).collect();
    for (g, r) in mat4_rows(&m.world_from_voxel).iter().zip(&rows) {
        assert_eq!(g.to_vec(), *r, "{}: ras_from_voxel", m.name);
    }
}

fn at_level(level: usize) -> ReadOptions {
    ReadOptions { level: Some(level), ..Default::default() }
}

#[test]
fn ome_zarr_v04_three_channels_three_levels_read_exactly() {
    let e = &expected()["three_channels_v04"];
    let path = fixtures().join("three_channels_v04.zarr");
    for (l, le) in e["levels"].as_array().unwrap().iter().enumerate() {
        let ms = read_modalities(&path, &at_level(l)).unwrap();
        let names: Vec<&str> = ms.iter().map(|m| m.name.as_str()).collect();
        assert_eq!(names, ["DAPI", "GFP", "mCherry"], "level {l}");
        for (c, m) in ms.iter().enumerate() {
            check_geometry(m, le);
            assert_eq!(m.voxel_type(), mmvi::volume::VoxelType::U16);
            assert_eq!(m.file_space, "OME-Zarr xyz");
            let r = nums(&le["ranges"][c]);
            assert_eq!(m.value_range, [r[0], r[1]], "level {l} channel {c}");
            let [nx, ny, nz] = m.dims;
            assert_eq!(m.value(0, 0, 0), le["first"][c].as_f64().unwrap());
            assert_eq!(m.value(nx - 1, ny - 1, nz - 1), le["last"][c].as_f64().unwrap());
            assert!(m.notes.iter().any(|n| n.contains(&format!("level {l} of 3"))), "{:?}", m.notes);
        }
    }
    // Voxel by voxel at level 0: the writer's formula, x fastest.
    let ms = read_modalities(&path, &at_level(0)).unwrap();
    for (c, m) in ms.iter().enumerate() {
        for (x, y, z) in [(0, 0, 0), (15, 0, 0), (0, 11, 0), (0, 0, 7), (5, 7, 3), (15, 11, 7)] {
            let want = 100 * c + 7 * x + 3 * y + 11 * z + (x * y) % 5;
            assert_eq!(m.value(x, y, z), want as f64, "channel {c} voxel ({x}, {y}, {z})");
        }
    }
}

#[test]
fn ome_zarr_level_is_the_finest_that_fits_the_budget_or_forced() {
    let path = fixtures().join("three_channels_v04.zarr");
    let dims_with = |max: u64| {
        let opts = ReadOptions { max_voxels: Some(max), ..Default::default() };
        read_modalities(&path, &opts).map(|ms| (ms.len(), ms[0].dims))
    };
    // 3 channels: level 0 is 3·16·12·8 = 4608 voxels, level 1 1152, level 2 288.
    assert_eq!(dims_with(4608).unwrap(), (3, [16, 12, 8]));
    assert_eq!(dims_with(4607).unwrap(), (3, [8, 6, 8]));
    assert_eq!(dims_with(1152).unwrap(), (3, [8, 6, 8]));
    assert_eq!(dims_with(1151).unwrap(), (3, [4, 3, 8]));
    let e = dims_with(287).unwrap_err();
    assert!(matches!(e, VolumeError::TooLarge { voxels: 288, limit: 287, .. }), "{e}");
    // A picked channel counts alone: level 0 (1536 voxels) fits 1536.
    let one = ReadOptions { max_voxels: Some(1536), channel: Some("GFP".into()), ..Default::default() };
    let m = read_file(&path, &one).unwrap();
    assert_eq!((m.name.as_str(), m.dims), ("GFP", [16, 12, 8]));
    let by_index = ReadOptions { channel: Some("2".into()), ..at_level(2) };
    assert_eq!(read_file(&path, &by_index).unwrap().name, "mCherry");
    // Forced: it must exist and fit.
    let forced = ReadOptions { max_voxels: Some(2000), ..at_level(0) };
    let e = read_modalities(&path, &forced).unwrap_err();
    assert!(matches!(e, VolumeError::TooLarge { voxels: 4608, .. }), "{e}");
    let e = read_modalities(&path, &at_level(3)).unwrap_err().to_string();
    assert!(e.contains("level") && e.contains("3 levels (0 to 2)"), "{e}");
    let e = read_file(&path, &ReadOptions { channel: Some("Cy5".into()), ..Default::default() })
        .unwrap_err()
        .to_string();
    assert!(e.contains("channel") && e.contains("no channel `Cy5`") && e.contains("1 `GFP`"), "{e}");
    // read_file wants one modality: a 3-channel image without `channel` is refused.
    let e = read_file(&path, &ReadOptions::default()).unwrap_err().to_string();
    assert!(e.contains("3 channels (DAPI, GFP, mCherry)"), "{e}");
}

#[test]
fn ome_zarr_v05_sharded_with_translations_reads_exactly() {
    let e = &expected()["translation_v05"]["levels"][0];
    let path = fixtures().join("translation_v05.zarr");
    let m = read_file(&path, &ReadOptions::default()).unwrap();
    assert_eq!(m.name, "translation_v05");
    check_geometry(&m, e);
    assert_eq!(m.voxel_type(), mmvi::volume::VoxelType::F32);
    let r = nums(&e["ranges"][0]);
    assert_eq!(m.value_range, [r[0], r[1]]);
    // 0.5 x - 1.25 y + 2 z - 3, x fastest.
    for (x, y, z) in [(0, 0, 0), (6, 0, 0), (0, 5, 0), (0, 0, 4), (3, 2, 1), (6, 5, 4)] {
        let want = 0.5 * x as f64 - 1.25 * y as f64 + 2.0 * z as f64 - 3.0;
        assert_eq!(m.value(x, y, z), want, "voxel ({x}, {y}, {z})");
    }
    assert!(m.notes.iter().any(|n| n.contains("OME-Zarr 0.5 (Zarr v3)")), "{:?}", m.notes);
}

#[test]
fn ome_zarr_time_axis_needs_a_time_point() {
    let e = &expected()["time_v04"]["levels"][0];
    let path = fixtures().join("time_v04.zarr");
    let msg = read_file(&path, &ReadOptions::default()).unwrap_err().to_string();
    assert!(msg.contains("time") && msg.contains("2 time points"), "{msg}");
    for t in 0..2u64 {
        let m = read_file(&path, &ReadOptions { time: Some(t), ..Default::default() }).unwrap();
        check_geometry(&m, e);
        let r = nums(&e["ranges_by_time"][t as usize][0]);
        assert_eq!(m.value_range, [r[0], r[1]], "time {t}");
        assert_eq!(m.voxel_type(), mmvi::volume::VoxelType::I16);
    }
    let msg = read_file(&path, &ReadOptions { time: Some(2), ..Default::default() }).unwrap_err().to_string();
    assert!(msg.contains("time") && msg.contains("out of range"), "{msg}");
    let no_t = fixtures().join("translation_v05.zarr");
    let msg = read_file(&no_t, &ReadOptions { time: Some(0), ..Default::default() }).unwrap_err().to_string();
    assert!(msg.contains("no `time` axis"), "{msg}");
    // The options are only for OME-Zarr.
    let dicom = repo_root().join("tests/fixtures/dicom/ct_series");
    let msg = read_file(&dicom, &at_level(0)).unwrap_err().to_string();
    assert!(msg.contains("only for an OME-Zarr image"), "{msg}");
}

fn mmvi(args: &[&str], path: &Path) -> std::process::Output {
    Command::new(mmvi_bin()).args(args).arg(path).output().unwrap()
}

#[test]
fn ome_zarr_cli_info_picks_the_level_and_transform_runs() {
    let path = fixtures().join("three_channels_v04.zarr");
    let o = mmvi(&["info", "--json", "--max-voxels", "2000"], &path);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: Value = serde_json::from_slice(&o.stdout).unwrap();
    let ms = v["modalities"].as_array().unwrap();
    assert_eq!(ms.len(), 3, "{v}");
    for (m, name) in ms.iter().zip(["DAPI", "GFP", "mCherry"]) {
        assert_eq!(m["name"], name);
        assert_eq!(m["dims"], serde_json::json!([8, 6, 8]), "{m}");
    }
    let o = mmvi(&["info", "--json", "--level", "2"], &path);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["modalities"][0]["dims"], serde_json::json!([4, 3, 8]), "{v}");
    let o = mmvi(&["info", "--time", "1"], &fixtures().join("time_v04.zarr"));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = mmvi(&["info"], &fixtures().join("time_v04.zarr"));
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--time"), "{}", String::from_utf8_lossy(&o.stderr));

    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("cells.mmvi");
    let o = Command::new(mmvi_bin())
        .args(["transform", "-k", "8", "--json", "--max-voxels", "2000", "-o"])
        .arg(&out)
        .arg(&path)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v = mmvi::transform::ClusteredVolume::load(&out).unwrap();
    let names: Vec<&str> = v.modalities.iter().map(|m| m.name.as_str()).collect();
    assert_eq!(names, ["DAPI", "GFP", "mCherry"]);
}

#[test]
fn ome_zarr_manifest_reads_every_channel_or_one() {
    let dir = tempfile::tempdir().unwrap();
    let m = dir.path().join("set.toml");
    let p = fixtures().join("three_channels_v04.zarr").display().to_string();
    std::fs::write(
        &m,
        format!(
            "[[modality]]\nname = \"cells\"\npath = {p:?}\nlevel = 1\n\
             [[modality]]\nname = \"green\"\npath = {p:?}\nchannel = \"GFP\"\nlevel = 2\n\
             [[modality]]\nname = \"red\"\npath = {p:?}\nchannel = 2\nlevel = 2\n"
        ),
    )
    .unwrap();
    let v = mmvi::volume::manifest::load_manifest(&m, 1 << 20).unwrap();
    let names: Vec<&str> = v.modalities.iter().map(|m| m.name.as_str()).collect();
    assert_eq!(names, ["cells-DAPI", "cells-GFP", "cells-mCherry", "green", "red"]);
    assert_eq!(v.modalities[0].dims, [8, 6, 8]);
    assert_eq!(v.modalities[3].dims, [4, 3, 8]);
    let e = expected();
    for (i, c) in [(3, 1), (4, 2)] {
        let r = nums(&e["three_channels_v04"]["levels"][2]["ranges"][c]);
        assert_eq!(v.modalities[i].value_range, [r[0], r[1]], "{}", v.modalities[i].name);
    }
}

/// A copy of the 3-channel fixture in a temporary folder, to break.
fn copy_fixture(to: &Path) -> PathBuf {
    fn copy(from: &Path, to: &Path) {
        std::fs::create_dir_all(to).unwrap();
        for e in std::fs::read_dir(from).unwrap() {
            let e = e.unwrap();
            if e.file_type().unwrap().is_dir() {
                copy(&e.path(), &to.join(e.file_name()));
            } else {
                std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
            }
        }
    }
    let dest = to.join("cells.zarr");
    copy(&fixtures().join("three_channels_v04.zarr"), &dest);
    dest
}

fn edit_json(p: &Path, f: impl FnOnce(&mut Value)) {
    let mut v: Value = serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap();
    f(&mut v);
    std::fs::write(p, serde_json::to_string(&v).unwrap()).unwrap();
}

fn read_err(path: &Path) -> String {
    read_modalities(path, &at_level(0)).unwrap_err().to_string()
}

#[test]
fn ome_zarr_hostile_images_are_refused_naming_the_field() {
    let tmp = tempfile::tempdir().unwrap();
    let fresh = |name: &str| copy_fixture(&tmp.path().join(name));

    // A truncated chunk.
    let z = fresh("cut");
    let chunk = z.join("s0/0/0/0/0");
    let b = std::fs::read(&chunk).unwrap();
    std::fs::write(&chunk, &b[..b.len() / 2]).unwrap();
    let e = read_err(&z);
    assert!(e.contains("reading chunks") && e.contains("s0"), "{e}");

    // An absurd shape: refused by the budget before a chunk is read.
    let z = fresh("absurd");
    edit_json(&z.join("s0/.zarray"), |v| {
        v["shape"] = serde_json::json!([3, 1u64 << 40, 1u64 << 40, 1u64 << 40])
    });
    let e = read_modalities(&z, &at_level(0)).unwrap_err();
    assert!(matches!(e, VolumeError::DimsOverflow { .. } | VolumeError::TooLarge { .. }), "{e}");
    edit_json(&z.join("s0/.zarray"), |v| v["chunks"] = serde_json::json!([1, 1 << 20, 1 << 20, 1 << 20]));
    edit_json(&z.join("s0/.zarray"), |v| v["shape"] = serde_json::json!([3, 8, 12, 16]));
    let e = read_err(&z);
    assert!(e.contains("chunks") && e.contains("voxel budget"), "{e}");

    // A type mmvi does not read, and one that is not a type.
    let z = fresh("dtype");
    edit_json(&z.join("s0/.zarray"), |v| v["dtype"] = "<i8".into());
    let e = read_err(&z);
    assert!(e.contains("dtype") && e.contains("`<i8` is not read"), "{e}");
    edit_json(&z.join("s0/.zarray"), |v| v["dtype"] = serde_json::json!([["a", "<u2"]]));
    assert!(read_err(&z).contains("dtype"));

    // A missing level folder, and one whose metadata is gone.
    let z = fresh("missing");
    std::fs::remove_dir_all(z.join("s2")).unwrap();
    let e = read_err(&z);
    assert!(e.contains("datasets[2].path") && e.contains("no such level folder"), "{e}");
    let z = fresh("nometa");
    std::fs::remove_file(z.join("s1/.zarray")).unwrap();
    assert!(read_err(&z).contains(".zarray"));

    // Dataset paths that leave the image.
    let z = fresh("escape");
    std::fs::create_dir_all(tmp.path().join("escape/outside")).unwrap();
    for bad in ["../outside", "/etc", "s0/../../outside", ""] {
        edit_json(&z.join(".zattrs"), |v| v["multiscales"][0]["datasets"][0]["path"] = bad.into());
        let e = read_err(&z);
        assert!(e.contains("datasets[0].path") && e.contains("refused"), "{bad}: {e}");
    }
    #[cfg(unix)]
    {
        std::os::unix::fs::symlink(tmp.path().join("escape/outside"), z.join("link")).unwrap();
        edit_json(&z.join(".zattrs"), |v| v["multiscales"][0]["datasets"][0]["path"] = "link".into());
        let e = read_err(&z);
        assert!(e.contains("resolves outside") && e.contains("refused"), "{e}");
    }

    // Bad axes and transforms.
    let z = fresh("axes");
    edit_json(&z.join(".zattrs"), |v| v["multiscales"][0]["axes"][1]["unit"] = "parsec-ish".into());
    assert!(read_err(&z).contains("axes[1].unit"));
    edit_json(&z.join(".zattrs"), |v| {
        v["multiscales"][0]["axes"][1] = serde_json::json!({"name": "q", "type": "channel"})
    });
    assert!(read_err(&z).contains("space axes"));
    let z = fresh("scale");
    edit_json(&z.join(".zattrs"), |v| {
        v["multiscales"][0]["datasets"][0]["coordinateTransformations"][0]["scale"] =
            serde_json::json!([1, 0, 1, 1])
    });
    assert!(read_err(&z).contains("datasets[0].coordinateTransformations[0].scale"));
    edit_json(&z.join(".zattrs"), |v| {
        v["multiscales"][0]["datasets"][0]["coordinateTransformations"][0]["scale"] =
            serde_json::json!([1, 1, 1])
    });
    assert!(read_err(&z).contains("4 finite numbers"));

    // Metadata too large to be metadata, and not JSON.
    let z = fresh("big");
    std::fs::write(z.join(".zattrs"), vec![b' '; (1 << 20) + 1]).unwrap();
    assert!(read_err(&z).contains("bytes of metadata"));
    std::fs::write(z.join(".zattrs"), b"{\"multiscales\": [").unwrap();
    assert!(read_err(&z).contains("not valid JSON"));
}
