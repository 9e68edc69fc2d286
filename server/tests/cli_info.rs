//! `mmvi info` and `mmvi demo` through the real binary.

use std::path::PathBuf;
use std::process::{Command, Output};

use serde_json::Value;

fn mmvi(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mmvi")).args(args).output().expect("run mmvi")
}

fn ok_json(args: &[&str]) -> Value {
    let out = mmvi(args);
    assert!(out.status.success(), "mmvi {args:?} failed: {}", String::from_utf8_lossy(&out.stderr));
    let s = String::from_utf8(out.stdout).expect("utf-8");
    assert_eq!(s.trim().lines().count(), 1, "--json prints one line: {s}");
    serde_json::from_str(&s).unwrap_or_else(|e| panic!("not JSON ({e}): {s}"))
}

/// Exit code 2 and a message on stderr that contains every one of `needles`.
fn fails_with(args: &[&str], needles: &[&str]) {
    let out = mmvi(args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "mmvi {args:?}: stderr {err}");
    for n in needles {
        assert!(err.contains(n), "mmvi {args:?}: stderr lacks {n:?}: {err}");
    }
    assert!(!err.contains("panicked"), "mmvi {args:?} panicked: {err}");
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

fn f3(v: &Value) -> [f64; 3] {
    let a = v.as_array().unwrap_or_else(|| panic!("not an array: {v}"));
    assert_eq!(a.len(), 3, "{v}");
    [f(&a[0]), f(&a[1]), f(&a[2])]
}

fn rows(v: &Value) -> [[f64; 4]; 4] {
    let r = v.as_array().unwrap_or_else(|| panic!("not rows: {v}"));
    assert_eq!(r.len(), 4, "4 rows: {v}");
    std::array::from_fn(|i| {
        let row = r[i].as_array().expect("row");
        assert_eq!(row.len(), 4, "4 columns: {v}");
        std::array::from_fn(|j| f(&row[j]))
    })
}

/// The shared data set (`../shared/data` beside the repository); fails clearly when missing.
#[allow(dead_code)]
fn shared_data(name: &str) -> PathBuf {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data").join(name);
    assert!(
        p.exists(),
        "shared test data {} is missing: expected the read-only data set at ../shared/data",
        p.display()
    );
    p
}

#[test]
fn info_demo_json_has_the_documented_shape() {
    let v = ok_json(&["info", "--demo", "--demo-size", "32", "--json"]);
    let mods = v["modalities"].as_array().expect("modalities");
    let names: Vec<&str> = mods.iter().map(|m| m["name"].as_str().expect("name")).collect();
    assert_eq!(names, ["CT", "MRI", "vessels", "labels"]);
    let types: Vec<&str> = mods.iter().map(|m| m["dtype"].as_str().expect("dtype")).collect();
    assert_eq!(types, ["i16", "u16", "u8", "u8"]);
    for m in mods {
        assert_eq!(m["dims"], serde_json::json!([32, 32, 32]), "{m}");
        assert_eq!(f3(&m["spacing"]), [1.0; 3]);
        assert!(f(&m["min"]) < f(&m["max"]), "{m}");
        let w = rows(&m["world_from_voxel"]);
        assert_eq!(
            w,
            [[1.0, 0.0, 0.0, -15.5], [0.0, 1.0, 0.0, -15.5], [0.0, 0.0, 1.0, -15.5], [0.0, 0.0, 0.0, 1.0]]
        );
        assert_eq!(rows(&m["ras_from_voxel"]), w);
        assert_eq!(m["space"], "RAS");
        assert_eq!(f3(&m["world_bounds"]["min"]), [-16.0; 3]);
        assert_eq!(f3(&m["world_bounds"]["max"]), [16.0; 3]);
        assert!(m["labels"].is_boolean());
    }
    assert_eq!(mods[3]["labels"], true);
    assert_eq!(mods[0]["unit"], "HU");
    let g = &v["reference_grid"];
    assert_eq!(g["dims"], serde_json::json!([32, 32, 32]));
    assert_eq!(f3(&g["spacing"]), [1.0; 3]);
    assert_eq!(f3(&g["origin"]), [-15.5; 3]);
    assert!(v.get("resampled").is_none(), "info resamples only with --resample");
}

#[test]
fn info_demo_prints_a_table_and_the_grid() {
    let out = mmvi(&["info", "--demo", "--demo-size", "16"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let s = String::from_utf8_lossy(&out.stdout);
    for want in
        ["name", "dims", "spacing", "CT", "MRI", "vessels", "labels", "16 × 16 × 16", "i16", "reference grid"]
    {
        assert!(s.contains(want), "table lacks {want:?}:\n{s}");
    }
}

#[test]
fn info_resample_reports_windows_and_seconds() {
    let v = ok_json(&["info", "--demo", "--demo-size", "24", "--json", "--resample", "--max-voxels", "4096"]);
    let g = &v["reference_grid"];
    let dims = f3(&g["dims"]);
    assert!(dims.iter().product::<f64>() <= 4096.0, "{g}");
    assert!(f3(&g["spacing"])[0] > 1.0, "the budget enlarges the voxels: {g}");
    let r = &v["resampled"];
    let ch = r["channels"].as_array().expect("channels");
    assert_eq!(ch.len(), 4);
    for c in ch {
        let w = c["window"].as_array().expect("window");
        assert!(f(&w[0]) < f(&w[1]), "{c}");
        assert!((0.0..=1.0).contains(&f(&c["mean"])), "{c}");
    }
    assert_eq!(ch[3]["window"], serde_json::json!([0.0, 7.0]), "labels window is [0, max label]");
    for phase in ["read", "grid", "windows", "resample"] {
        assert!(f(&r["seconds"][phase]) >= 0.0, "{r}");
    }
}

#[test]
fn demo_prints_a_summary() {
    let out = mmvi(&["demo", "--demo-size", "8"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let s = String::from_utf8_lossy(&out.stdout);
    assert!(s.contains("phantom 8³") && s.contains("vessels"), "{s}");
}

#[test]
fn bad_invocations_exit_with_2_and_say_why() {
    fails_with(&["info"], &["no data", "--demo"]);
    fails_with(&["info", "--demo", "--max-voxels", "0"], &["voxel budget of 0"]);
}
