//! `mmvi info` and `mmvi demo` through the real binary.

use std::process::{Command, Output};

use mmvi_tests::{mmvi_bin, test_data};
use serde_json::Value;

fn mmvi(args: &[&str]) -> Output {
    Command::new(mmvi_bin()).args(args).output().expect("run mmvi")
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

/// Row-major affine from a diagonal and an origin.
fn diag(d: [f64; 3], o: [f64; 3]) -> [[f64; 4]; 4] {
    [[d[0], 0.0, 0.0, o[0]], [0.0, d[1], 0.0, o[1]], [0.0, 0.0, d[2], o[2]], [0.0, 0.0, 0.0, 1.0]]
}

#[track_caller]
fn close(what: &str, got: f64, want: f64) {
    assert!((got - want).abs() <= 1e-9 * want.abs().max(1.0), "{what}: {got}, README says {want}");
}

struct Expect {
    file: &'static str,
    dims: [u64; 3],
    spacing: [f64; 3],
    dtype: &'static str,
    range: [f64; 2],
    space: &'static str,
    file_affine: [[f64; 4]; 4],
    ras_affine: [[f64; 4]; 4],
}

/// `docs/test-data.md`, table by table.
fn readme() -> Vec<Expect> {
    let colin = diag([1.0; 3], [-90.0, -125.0, -71.0]);
    let lps = diag([0.78125, -0.78125, 6.5], [-99.609375, 99.609375, -78.0]);
    let ras = diag([-0.78125, 0.78125, 6.5], [99.609375, -99.609375, -78.0]);
    let tif = diag([1.0; 3], [0.0; 3]);
    let e = |file, dims, spacing, dtype, range, space, file_affine, ras_affine| Expect {
        file,
        dims,
        spacing,
        dtype,
        range,
        space,
        file_affine,
        ras_affine,
    };
    vec![
        e("ch2.nii.gz", [181, 217, 181], [1.0; 3], "u8", [0.0, 254.0], "RAS", colin, colin),
        e("ch2bet.nii.gz", [181, 217, 181], [1.0; 3], "u8", [0.0, 133.0], "RAS", colin, colin),
        e("aal.nii.gz", [181, 217, 181], [1.0; 3], "u8", [0.0, 116.0], "RAS", colin, colin),
        e(
            "brain1_image.nrrd",
            [256, 256, 25],
            [0.78125, 0.78125, 6.5],
            "i16",
            [0.0, 3057.0],
            "left-posterior-superior",
            lps,
            ras,
        ),
        e(
            "brain1_label.nrrd",
            [256, 256, 25],
            [0.78125, 0.78125, 6.5],
            "i32",
            [0.0, 1.0],
            "left-posterior-superior",
            lps,
            ras,
        ),
        e("nuclei.tif", [256, 256, 60], [1.0; 3], "u16", [0.0, 65535.0], "RAS", tif, tif),
        e("nuclei_label.tif", [256, 256, 60], [1.0; 3], "u32", [0.0, 20.0], "RAS", tif, tif),
    ]
}

#[test]
fn info_json_reports_each_shared_file_as_the_data_readme_says() {
    for x in readme() {
        let path = test_data(x.file);
        let v = ok_json(&["info", "--json", path.to_str().expect("utf-8 path")]);
        let mods = v["modalities"].as_array().expect("modalities");
        assert_eq!(mods.len(), 1, "{}", x.file);
        let m = &mods[0];
        assert_eq!(m["dims"], serde_json::json!(x.dims), "{}: dims (x, y, z)", x.file);
        assert_eq!(m["dtype"], x.dtype, "{}", x.file);
        close(&format!("{} min", x.file), f(&m["min"]), x.range[0]);
        close(&format!("{} max", x.file), f(&m["max"]), x.range[1]);
        let s = f3(&m["spacing"]);
        for (a, (got, want)) in s.iter().zip(x.spacing).enumerate() {
            close(&format!("{} spacing[{a}]", x.file), *got, want);
        }
        assert_eq!(m["space"], x.space, "{}", x.file);
        let (w, r) = (rows(&m["world_from_voxel"]), rows(&m["ras_from_voxel"]));
        for i in 0..4 {
            for j in 0..4 {
                close(&format!("{} world_from_voxel[{i}][{j}]", x.file), w[i][j], x.file_affine[i][j]);
                close(&format!("{} ras_from_voxel[{i}][{j}]", x.file), r[i][j], x.ras_affine[i][j]);
            }
        }
        // One file: the reference grid is its own grid at its finest spacing.
        let g = &v["reference_grid"];
        let gs = f3(&g["spacing"]);
        let finest = x.spacing.iter().copied().fold(f64::INFINITY, f64::min);
        for got in gs {
            close(&format!("{} grid spacing", x.file), got, finest);
        }
    }
}

#[test]
fn info_table_of_a_shared_file() {
    let p = test_data("brain1_image.nrrd");
    let out = mmvi(&["info", p.to_str().expect("utf-8")]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let s = String::from_utf8_lossy(&out.stdout);
    for want in [
        "brain1_image",
        "256 × 256 × 25",
        "0.78125 × 0.78125 × 6.5",
        "i16",
        "3057",
        "left-posterior-superior",
        "[-100, 100]",
    ] {
        assert!(s.contains(want), "table lacks {want:?}:\n{s}");
    }
}

#[test]
fn info_of_a_manifest_of_two_grids_covers_both() {
    let dir = tempfile::tempdir().expect("tempdir");
    let manifest = dir.path().join("two.toml");
    let text = format!(
        "name = \"two\"\n[[modality]]\nname = \"T1\"\npath = {:?}\n[[modality]]\nname = \"lesion\"\npath = {:?}\n",
        test_data("ch2.nii.gz"),
        test_data("brain1_image.nrrd")
    );
    std::fs::write(&manifest, text).expect("write manifest");
    let v = ok_json(&["info", "--json", "--manifest", manifest.to_str().expect("utf-8")]);
    let g = &v["reference_grid"];
    close("grid spacing", f3(&g["spacing"])[0], 0.78125);
    let (lo, hi) = (f3(&g["world_bounds"]["min"]), f3(&g["world_bounds"]["max"]));
    // Union of ch2 [-90.5, 90.5] × [-125.5, 91.5] × [-71.5, 109.5] and brain1
    // [-100, 100] × [-100, 100] × [-81.25, 81.25].
    let (ulo, uhi) = ([-100.0, -125.5, -81.25], [100.0, 91.5f64.max(100.0), 109.5]);
    for a in 0..3 {
        assert!(lo[a] <= ulo[a] + 1e-9 && hi[a] >= uhi[a] - 1e-9, "axis {a}: grid [{}, {}]", lo[a], hi[a]);
        assert!(
            ulo[a] - lo[a] < 0.78125 && hi[a] - uhi[a] < 0.78125,
            "axis {a}: grid [{}, {}]",
            lo[a],
            hi[a]
        );
    }
}

#[test]
fn bad_inputs_exit_with_2_and_name_the_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let missing = dir.path().join("nothing-here.nii.gz");
    fails_with(&["info", missing.to_str().expect("utf-8")], &["nothing-here.nii.gz", "not found"]);

    let empty = dir.path().join("empty.toml");
    std::fs::write(&empty, "name = \"empty\"\n").expect("write");
    fails_with(&["info", "--manifest", empty.to_str().expect("utf-8")], &["empty.toml", "no modalities"]);

    // ch2 without gzip, cut after the header and a few slices.
    let mut nii = Vec::new();
    std::io::Read::read_to_end(
        &mut flate2::read::GzDecoder::new(std::fs::File::open(test_data("ch2.nii.gz")).expect("open ch2")),
        &mut nii,
    )
    .expect("gunzip ch2");
    let cut = dir.path().join("cut.nii");
    std::fs::write(&cut, &nii[..352 + 100_000]).expect("write");
    fails_with(&["info", "--json", cut.to_str().expect("utf-8")], &["cut.nii", "truncated"]);

    let odd = dir.path().join("volume.xyz");
    std::fs::write(&odd, "hello").expect("write");
    fails_with(&["info", odd.to_str().expect("utf-8")], &["volume.xyz", "unsupported"]);
}

#[test]
fn demo_export_reads_back_through_the_manifest() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out_dir = dir.path().join("phantom");
    let out = mmvi(&["demo", "--demo-size", "20", "--export", out_dir.to_str().expect("utf-8")]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    for f in ["CT.nrrd", "MRI.nrrd", "vessels.nrrd", "labels.nrrd", "manifest.toml"] {
        assert!(out_dir.join(f).is_file(), "{f} not written");
    }
    let back =
        ok_json(&["info", "--json", "--manifest", out_dir.join("manifest.toml").to_str().expect("utf-8")]);
    let demo = ok_json(&["info", "--json", "--demo", "--demo-size", "20"]);
    let (a, b) = (back["modalities"].as_array().expect("mods"), demo["modalities"].as_array().expect("mods"));
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(b) {
        for key in
            ["name", "dims", "spacing", "dtype", "min", "max", "ras_from_voxel", "labels", "world_bounds"]
        {
            assert_eq!(x[key], y[key], "{key} of {} differs after export", y["name"]);
        }
    }
    assert_eq!(back["reference_grid"], demo["reference_grid"]);
    assert_eq!(back["name"], "phantom");
}

/// `mmvi transform` of a small demo into `dir`; the file's bytes.
fn small_mmvi(dir: &std::path::Path) -> (std::path::PathBuf, Vec<u8>) {
    let p = dir.join("demo.mmvi");
    let out =
        mmvi(&["transform", "--demo", "--demo-size", "16", "-k", "16", "-o", p.to_str().expect("utf-8")]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let bytes = std::fs::read(&p).expect("read the .mmvi");
    (p, bytes)
}

/// `mmvi info --json FILE.mmvi`: exit status and the one JSON object it prints (pretty).
fn mmvi_info_json(p: &std::path::Path) -> (Option<i32>, Value, String) {
    let out = mmvi(&["info", "--json", p.to_str().expect("utf-8")]);
    let v = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("not JSON ({e}): {}", String::from_utf8_lossy(&out.stdout)));
    (out.status.code(), v, String::from_utf8_lossy(&out.stderr).into_owned())
}

#[test]
fn info_verifies_a_mmvi_checksum_and_reports_corruption() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (good, bytes) = small_mmvi(dir.path());
    let (code, v, err) = mmvi_info_json(&good);
    assert_eq!(code, Some(0), "{err}");
    assert_eq!(v["verified"], true, "{v}");
    let crc = u32::from_le_bytes(bytes[bytes.len() - 8..bytes.len() - 4].try_into().unwrap());
    assert_eq!(v["crc32"], format!("{crc:08x}"), "{v}");
    let text = mmvi(&["info", good.to_str().unwrap()]);
    assert!(text.status.success());
    assert!(String::from_utf8_lossy(&text.stdout).contains(&format!("checksum CRC-32 {crc:08x} matches")));

    // One flipped byte in the IDs (the header still reads): exit 2, the checksum named, and
    // the JSON still describes the header and says `verified: false`.
    let hlen = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    let ids_at = (16 + hlen).div_ceil(8) * 8 + 16;
    let mut flipped = bytes.clone();
    flipped[ids_at + 5] ^= 0x01;
    let bad = dir.path().join("flipped.mmvi");
    std::fs::write(&bad, &flipped).unwrap();
    fails_with(&["info", bad.to_str().unwrap()], &["flipped.mmvi", "checksum mismatch"]);
    let (code, v, err) = mmvi_info_json(&bad);
    assert_eq!(code, Some(2), "{err}");
    assert_eq!(v["verified"], false, "{v}");
    assert!(v["error"].as_str().unwrap().contains("checksum mismatch"), "{v}");
    assert_eq!(v["clusters"], 16, "the header is still described: {v}");
    assert!(v.get("crc32").is_none(), "{v}");

    // Truncated files, cut in the payload, in the trailer and in the preamble.
    for (name, len) in
        [("cut-payload", bytes.len() - 100), ("cut-trailer", bytes.len() - 3), ("cut-head", 12)]
    {
        let p = dir.path().join(format!("{name}.mmvi"));
        std::fs::write(&p, &bytes[..len]).unwrap();
        fails_with(&["info", p.to_str().unwrap()], &[name, "truncated"]);
        let (code, v, err) = mmvi_info_json(&p);
        assert_eq!(code, Some(2), "{name}: {err}");
        assert_eq!(v["verified"], false, "{name}: {v}");
        assert!(v["error"].as_str().unwrap().contains("truncated"), "{name}: {v}");
    }
}
