//! `mmvi render` and `mmvi bench` end to end (the real binary, on lavapipe): a PNG and a stats
//! file come out; bad input exits with code 2 and a message that names what is wrong.

use std::process::{Command, Output};

use mmvi_tests::mmvi_bin;

fn mmvi(args: &[&str]) -> Output {
    Command::new(mmvi_bin())
        .args(args)
        // These tests mean the wgpu renderer (`auto` would pick the CPU backend on lavapipe).
        .env("MMVI_BACKEND", "gpu")
        .env("MMVI_ADAPTER", std::env::var("MMVI_ADAPTER").unwrap_or_else(|_| "llvmpipe".into()))
        .output()
        .expect("run mmvi")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn gpu_cli_render_writes_png_and_stats() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("out.png");
    let stats = dir.path().join("stats.json");
    let scene = dir.path().join("scene.json");
    std::fs::write(
        &scene,
        r#"{"camera": {"azimuth_deg": 60}, "lights": [{"type": "point", "distance": 2.5}]}"#,
    )
    .unwrap();
    for algorithm in ["standard", "reference"] {
        let o = mmvi(&[
            "render",
            "--demo",
            "--demo-size",
            "24",
            "--scene",
            scene.to_str().unwrap(),
            "--algorithm",
            algorithm,
            "--size",
            "48x32",
            "-o",
            png.to_str().unwrap(),
            "--stats-json",
            stats.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{algorithm}: {}", stderr(&o));
        let img = image::open(&png).unwrap().to_rgba8();
        assert_eq!(img.dimensions(), (48, 32));
        assert!(img.pixels().any(|p| p.0[0] > 20), "{algorithm}: blank image");
        let s: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&stats).unwrap()).unwrap();
        for key in ["algorithm", "width", "height", "adapter", "render_ms", "samples"] {
            assert!(s.get(key).is_some(), "stats lack `{key}`: {s}");
        }
        assert_eq!(s["algorithm"], algorithm);
        assert_eq!((s["width"].as_u64(), s["height"].as_u64()), (Some(48), Some(32)));
        assert!(s["samples"].as_u64().unwrap() > 0);
    }
    // Nothing but the outputs in the folder (the PNG went through a temporary file).
    let mut names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, ["out.png", "scene.json", "stats.json"]);
}

#[test]
fn gpu_cli_render_refuses_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("out.png");
    let out = png.to_str().unwrap();
    let n = std::cell::Cell::new(0);
    let scene = |text: &str| {
        n.set(n.get() + 1);
        let p = dir.path().join(format!("bad{}.json", n.get()));
        std::fs::write(&p, text).unwrap();
        p.to_str().unwrap().to_string()
    };
    let cases: Vec<(Vec<String>, &str)> = vec![
        (vec!["--scene".into(), scene(r#"{"camera": {"zoom": 2}}"#)], "zoom"),
        (vec!["--scene".into(), scene(r#"{"quality": {"step_voxels": -1}}"#)], "quality.step_voxels"),
        (
            vec!["--scene".into(), scene(r#"{"transfer_functions": {"PET": {"points": [[0,1,1,1,1]]}}}"#)],
            "PET",
        ),
        (vec!["--scene".into(), scene("not json")], "scene"),
        (vec!["--scene".into(), dir.path().join("missing.json").to_str().unwrap().into()], "missing.json"),
        (vec!["--size".into(), "9000x10".into()], "8192"),
        (vec!["--size".into(), "0".into()], "out of range"),
        (vec!["--algorithm".into(), "fast".into()], "unknown algorithm"),
        (vec!["--clusters".into(), "64".into()], "--algorithm deferred only"),
    ];
    for (extra, want) in cases {
        let mut args = vec!["render", "--demo", "--demo-size", "8", "-o", out];
        args.extend(extra.iter().map(String::as_str));
        let o = mmvi(&args);
        assert_eq!(o.status.code(), Some(2), "{args:?} should fail with code 2: {}", stderr(&o));
        assert!(stderr(&o).contains(want), "{args:?}: `{}` lacks `{want}`", stderr(&o));
        assert!(!png.exists(), "{args:?} left an output behind");
    }
    let o = mmvi(&["render", "--volume", "x.mmvi", "-o", out]);
    assert_eq!(o.status.code(), Some(2));
    let o = mmvi(&["render", "-o", out]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--demo"), "{}", stderr(&o));
}

#[test]
fn gpu_cli_bench_prints_json_rows() {
    let o = mmvi(&[
        "bench",
        "--demo",
        "--demo-size",
        "16",
        "--sizes",
        "16,24",
        "--lights",
        "0,2",
        "--algorithms",
        "standard,reference",
        "--frames",
        "2",
        "--warmup",
        "0",
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(v["adapter"].as_str().is_some_and(|a| !a.is_empty()));
    let rows = v["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 2 * 2 * 2);
    for r in rows {
        for key in ["dataset", "image_size", "algorithm", "lights", "frame_ms", "fps"] {
            assert!(r.get(key).is_some(), "row lacks `{key}`: {r}");
        }
        assert!(r["frame_ms"].as_f64().unwrap() > 0.0);
    }
}

/// `--error-aware-strength` reaches the deferred renderer (its NAE rows are measured with it);
/// a value out of range is refused with the option's name.
#[test]
fn gpu_cli_bench_error_aware_strength() {
    let run = |strength: &str| {
        mmvi(&[
            "bench",
            "--demo",
            "--demo-size",
            "16",
            "--sizes",
            "16",
            "--lights",
            "1",
            "--algorithms",
            "deferred",
            "--frames",
            "1",
            "--warmup",
            "0",
            "--nae-layers",
            "7",
            "--error-aware-strength",
            strength,
            "--json",
        ])
    };
    let o = run("2");
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["error_aware_strength"], 2.0);
    let nae = v["nae_layers"][0]["nae_exact"].as_f64().unwrap();
    assert!(nae.is_finite() && nae >= 0.0, "{nae}");
    let o = run("1000");
    assert!(!o.status.success());
    assert!(stderr(&o).contains("error_aware_strength"), "{}", stderr(&o));
}

#[test]
fn gpu_cli_adapter_errors_are_clear() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x.png");
    let out = out.to_str().unwrap();
    // No Vulkan driver at all: the message names the package that provides lavapipe.
    let o = Command::new(mmvi_bin())
        .args(["render", "--backend", "gpu", "--demo", "--demo-size", "8", "-o", out])
        .env("WGPU_BACKEND", "vulkan")
        .env("VK_ICD_FILENAMES", dir.path().join("none.json"))
        .env("VK_DRIVER_FILES", dir.path().join("none.json"))
        .env_remove("MMVI_ADAPTER")
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("mesa-vulkan-drivers"), "{}", stderr(&o));
    // An adapter name that matches nothing: the message lists what there is.
    let o = Command::new(mmvi_bin())
        .args(["render", "--backend", "gpu", "--demo", "--demo-size", "8", "-o", out])
        .env("MMVI_ADAPTER", "no-such-gpu")
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("no-such-gpu") && stderr(&o).contains("llvmpipe"), "{}", stderr(&o));
}

/// `--backend auto` (the default) on a machine without any GPU driver renders on the CPU
/// backend and says why.
#[test]
fn cli_render_without_any_adapter_uses_the_cpu_backend() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x.png");
    let o = Command::new(mmvi_bin())
        .args(["render", "--demo", "--demo-size", "16", "--size", "32", "-o"])
        .arg(&out)
        .env("WGPU_BACKEND", "vulkan")
        .env("VK_ICD_FILENAMES", dir.path().join("none.json"))
        .env("VK_DRIVER_FILES", dir.path().join("none.json"))
        .env_remove("MMVI_ADAPTER")
        .env_remove("MMVI_BACKEND")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(err.contains("backend cpu") && err.contains("no adapter"), "{err}");
    let img = image::open(&out).expect("a PNG").to_rgba8();
    assert_eq!(img.dimensions(), (32, 32));
}
