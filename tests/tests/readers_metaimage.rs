//! MetaImage files written by SimpleITK (ITK's own MetaIO; `tests/fixtures/metaimage/`, made by
//! `make_fixtures.py` beside them): mmvi reads the dims, spacing, placement and values that
//! SimpleITK reads back from the same files (`expected.json`), exactly; the CLI uses them.

use std::path::{Path, PathBuf};
use std::process::Command;

use mmvi::volume::model::mat4_rows;
use mmvi::volume::{ReadOptions, read_file};
use mmvi_tests::{mmvi_bin, repo_root};
use serde_json::Value;

fn fixtures() -> PathBuf {
    repo_root().join("tests/fixtures/metaimage")
}

fn expected() -> Value {
    let text = std::fs::read_to_string(fixtures().join("expected.json")).expect("expected.json");
    serde_json::from_str(&text).expect("expected.json is JSON")
}

fn nums(v: &Value) -> Vec<f64> {
    v.as_array().expect("array").iter().map(|x| x.as_f64().expect("number")).collect()
}

/// ITK's placement (LPS: origin + direction · diag(spacing) · ijk) in mmvi's RAS world, as
/// 4 rows of 4.
fn ras_from_itk(e: &Value) -> [[f64; 4]; 4] {
    let s = nums(&e["spacing"]);
    let o = nums(&e["origin"]);
    let d = nums(&e["direction"]); // row-major; column j is voxel axis j
    let flip = [-1.0, -1.0, 1.0];
    let mut r = [[0.0, 0.0, 0.0, 1.0]; 4];
    for (i, row) in r.iter_mut().take(3).enumerate() {
        for (j, (v, sj)) in row.iter_mut().zip(&s).enumerate() {
            *v = flip[i] * (d[3 * i + j] * sj);
        }
        row[3] = flip[i] * o[i];
    }
    r[3] = [0.0, 0.0, 0.0, 1.0];
    r
}

#[test]
fn metaimage_files_written_by_simpleitk_read_exactly() {
    let exp = expected();
    let files = exp["files"].as_object().expect("files");
    assert_eq!(files.len(), 6);
    for (name, e) in files {
        let path = fixtures().join(name);
        let m = read_file(&path, &ReadOptions::default()).unwrap_or_else(|err| panic!("{name}: {err}"));
        let size: Vec<usize> = nums(&e["size"]).iter().map(|&v| v as usize).collect();
        assert_eq!(m.dims.to_vec(), size, "{name}: dims");
        let spacing = m.spacing();
        for (a, b) in spacing.iter().zip(nums(&e["spacing"])) {
            assert!((a - b).abs() <= 1e-12 * b, "{name}: spacing {spacing:?} vs {}", e["spacing"]);
        }
        assert_eq!(mat4_rows(&m.world_from_voxel), ras_from_itk(e), "{name}: ras_from_voxel");
        assert_eq!(m.file_space, "LPS", "{name}");
        assert_eq!(m.value_range, [e["min"].as_f64().unwrap(), e["max"].as_f64().unwrap()], "{name}: range");
        for s in e["samples"].as_array().unwrap() {
            let s = nums(s);
            let v = m.value(s[0] as usize, s[1] as usize, s[2] as usize);
            assert_eq!(v, s[3], "{name}: voxel {:?}", &s[..3]);
        }
        assert!(m.notes.is_empty(), "{name}: {:?}", m.notes);
    }
}

#[test]
fn metaimage_attached_detached_and_compressed_give_the_same_volume() {
    let a = read_file(&fixtures().join("ct_oblique.mha"), &ReadOptions::default()).unwrap();
    let b = read_file(&fixtures().join("ct_oblique_zlib.mhd"), &ReadOptions::default()).unwrap();
    assert_eq!(a.voxels, b.voxels);
    assert_eq!(a.world_from_voxel, b.world_from_voxel);
    assert_eq!(a.name, "ct_oblique");
    assert_eq!(b.name, "ct_oblique_zlib");
}

fn info_json(args: &[&Path]) -> Value {
    let o = Command::new(mmvi_bin()).arg("info").arg("--json").args(args).output().expect("run mmvi");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).expect("one JSON object")
}

#[test]
fn metaimage_info_json_and_transform_on_the_cli() {
    let ct = fixtures().join("ct_oblique.mha");
    let list = fixtures().join("list/stack.mhd");
    let j = info_json(&[&ct, &list]);
    let mods = j["modalities"].as_array().unwrap();
    assert_eq!(mods.len(), 2);
    assert_eq!(mods[0]["name"], "ct_oblique");
    assert_eq!(mods[0]["dims"], serde_json::json!([5, 4, 3]));
    assert_eq!(mods[0]["dtype"], "i16");
    assert_eq!(mods[1]["name"], "stack");
    // The LIST stack's axes are ITK's identity: x to the left, y posterior (in RAS, -x and -y).
    let rows = &mods[1]["ras_from_voxel"];
    assert_eq!(rows[0][0].as_f64(), Some(-1.0));
    assert_eq!(rows[1][1].as_f64(), Some(-1.0));
    assert_eq!(rows[2][2].as_f64(), Some(4.0));

    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ct.mmvi");
    let o = Command::new(mmvi_bin())
        .args(["transform", "-k", "8", "--json", "-o"])
        .arg(&out)
        .arg(&ct)
        .output()
        .expect("run mmvi");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(j["clusters"].as_u64().unwrap() >= 1);
    assert!(out.exists());
}

#[test]
fn metaimage_in_a_manifest() {
    let dir = tempfile::tempdir().unwrap();
    let m = dir.path().join("set.toml");
    let ct = fixtures().join("ct_oblique_zlib.mhd");
    let u16 = fixtures().join("u16.mhd");
    std::fs::write(
        &m,
        format!(
            "name = \"meta\"\n[[modality]]\nname = \"CT\"\npath = {:?}\n[[modality]]\nname = \"U\"\npath = {:?}\n",
            ct.display().to_string(),
            u16.display().to_string()
        ),
    )
    .unwrap();
    let v = mmvi::volume::manifest::load_manifest(&m, 1 << 20).unwrap();
    assert_eq!(v.modalities.iter().map(|m| m.name.as_str()).collect::<Vec<_>>(), ["CT", "U"]);
    assert_eq!(v.modalities[1].voxel_type(), mmvi::volume::VoxelType::U16);
}
