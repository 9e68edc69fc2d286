//! `mmvi transform --device gpu` end to end (the real binary, on lavapipe): the clustering's
//! searches run on the GPU, the report says so, and the file is the CPU path's within the
//! tolerance of `server/tests/gpu_kmeans.rs`.

use std::process::{Command, Output};

use mmvi_tests::mmvi_bin;

fn transform(device: &str, out: &std::path::Path) -> Output {
    Command::new(mmvi_bin())
        .args(["transform", "--synthetic", "40x36x12", "--noise", "0.08", "-k", "24"])
        .args(["--weights", "occlusion,boundary", "--max-points", "6000", "--coreset-min-points", "0"])
        .args(["--seed", "3", "--device", device, "-o", out.to_str().unwrap(), "--json"])
        .env("MMVI_ADAPTER", std::env::var("MMVI_ADAPTER").unwrap_or_else(|_| "llvmpipe".into()))
        .output()
        .expect("run mmvi")
}

fn json(o: &Output) -> serde_json::Value {
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).expect("one JSON object")
}

#[test]
fn gpu_transform_cli_device_gpu_matches_cpu() {
    let dir = tempfile::tempdir().unwrap();
    let (g, c) = (dir.path().join("g.mmvi"), dir.path().join("c.mmvi"));
    let jg = json(&transform("gpu", &g));
    let jc = json(&transform("cpu", &c));
    let dev = jg["device"].as_str().unwrap_or_default();
    assert!(dev.starts_with("gpu: "), "device {dev}");
    assert_eq!(jc["device"], "cpu");
    // The voxel passes ran (adaptive quantization), so their searches were on the GPU too.
    assert!(jg["refine"]["searched"].as_u64().unwrap() > 0, "{}", jg["refine"]);
    assert_eq!(jg["clusters"], jc["clusters"]);
    let (ng, nc) = (jg["nae"].as_f64().unwrap(), jc["nae"].as_f64().unwrap());
    assert!((ng - nc).abs() <= 0.01 * nc, "NAE gpu {ng} vs cpu {nc}");
    // `auto` keeps the CPU on a software adapter.
    let a = dir.path().join("a.mmvi");
    let o = Command::new(mmvi_bin())
        .args(["transform", "--synthetic", "16x16x8", "-k", "8", "-o", a.to_str().unwrap(), "--json"])
        .env("MMVI_ADAPTER", "llvmpipe")
        .output()
        .expect("run mmvi");
    assert_eq!(json(&o)["device"], "cpu");
}

#[test]
fn gpu_transform_cli_device_gpu_without_the_adapter_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x.mmvi");
    let o = Command::new(mmvi_bin())
        .args(["transform", "--synthetic", "8x8x8", "--device", "gpu", "-o", out.to_str().unwrap()])
        .env("MMVI_ADAPTER", "no-such-adapter-anywhere")
        .output()
        .expect("run mmvi");
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("GPU clustering") && err.contains("no-such-adapter-anywhere"), "{err}");
    assert!(!out.exists(), "no half-written file");
}
