//! `mmvi transform` end to end: the real binary, real files.

use std::process::Command;

use mmvi_tests::mmvi_bin;

fn transform(args: &[&str]) -> std::process::Output {
    Command::new(mmvi_bin()).arg("transform").args(args).output().expect("run mmvi")
}

#[test]
fn json_report_has_the_promised_keys_and_the_seed_fixes_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a.mmvi");
    let b = dir.path().join("b.mmvi");
    let args = |out: &std::path::Path| {
        vec![
            "--synthetic".to_string(),
            "48x40x12".into(),
            "-k".into(),
            "64".into(),
            "--weights".into(),
            "occlusion,boundary".into(),
            "--seed".into(),
            "7".into(),
            "-o".into(),
            out.display().to_string(),
            "--json".into(),
        ]
    };
    let run = |out: &std::path::Path| {
        let a = args(out);
        let o = transform(&a.iter().map(String::as_str).collect::<Vec<_>>());
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        serde_json::from_slice::<serde_json::Value>(&o.stdout).expect("one JSON object")
    };
    let j = run(&a);
    assert_eq!(j["clusters"], 64);
    for key in ["nae", "weighted_nae", "compression_ratio"] {
        assert!(j[key].as_f64().is_some_and(|v| v.is_finite() && v > 0.0), "{key}: {}", j[key]);
    }
    for phase in ["load", "weights", "merge", "cluster", "finalize", "write", "total"] {
        assert!(j["seconds"][phase].as_f64().is_some(), "seconds.{phase}");
        assert!(j["cpu_seconds"][phase].as_f64().is_some_and(|v| v >= 0.0), "cpu_seconds.{phase}");
    }
    assert!(j["distinct_vectors"].as_u64().unwrap() >= 64);
    assert!(j["iterations"].as_u64().unwrap() > 0);
    run(&b);
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap(), "same seed, same bytes");
}

#[test]
fn text_report_and_progress_off_a_terminal() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("t.mmvi");
    // `--device cpu`: `auto` lists the wgpu adapters, and a Vulkan loader may print its own
    // complaints (XDG_RUNTIME_DIR) on stderr, which is not what this test is about.
    let o =
        transform(&["--synthetic", "30x30x8", "-k", "16", "--device", "cpu", "-o", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    for needle in
        ["on cpu", "clusters: 16", "distinct vectors:", "NAE:", "weighted NAE:", "compression:", "seconds:"]
    {
        assert!(text.contains(needle), "missing {needle:?} in\n{text}");
    }
    // stderr is a pipe here: no progress bars.
    assert!(o.stderr.is_empty(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn more_clusters_than_vectors_is_fine() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("k.mmvi");
    let o = transform(&["--synthetic", "12x12x4", "-k", "100000", "-o", out.to_str().unwrap(), "--json"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(j["clusters"], j["distinct_vectors"]);
}

#[test]
fn bad_options_fail_with_a_message() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x.mmvi");
    let o = out.to_str().unwrap();
    for (args, needle) in [
        (vec!["--synthetic", "8x8x8", "--weights", "shadows", "-o", o], "occlusion"),
        (vec!["--synthetic", "8x8x8", "--user-weights", "T9=2", "-o", o], "no modality named `T9`"),
        (
            vec!["--synthetic", "8x8x8", "--occlusion-delta", "0", "--weights", "occlusion", "-o", o],
            "occlusion-delta",
        ),
        (vec!["--synthetic", "8x8", "-o", o], "WxHxD"),
        (vec!["--synthetic", "8x8x8", "-k", "0", "-o", o], "at least one cluster"),
        (
            vec!["--synthetic", "8x8x8", "--device", "tpu", "-o", o],
            "unknown device `tpu`: expected cpu, gpu or auto",
        ),
    ] {
        let r = transform(&args);
        assert!(!r.status.success(), "{args:?} should fail");
        let err = String::from_utf8_lossy(&r.stderr);
        assert!(err.contains(needle), "{args:?}: {err}");
    }
    assert!(!out.exists());
}

#[test]
fn demo_transform_then_info_reads_the_header() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo.mmvi");
    let o = transform(&["--demo", "--demo-size", "24", "-k", "32", "-o", out.to_str().unwrap(), "--json"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let info = Command::new(mmvi_bin()).args(["info", out.to_str().unwrap(), "--json"]).output().unwrap();
    assert!(info.status.success(), "{}", String::from_utf8_lossy(&info.stderr));
    let j: serde_json::Value = serde_json::from_slice(&info.stdout).unwrap();
    assert_eq!(j["clusters"], 32);
    assert_eq!(j["format_version"], 1);
    assert_eq!(j["modalities"].as_array().unwrap().len(), 4);
    let text = Command::new(mmvi_bin()).args(["info", out.to_str().unwrap()]).output().unwrap();
    assert!(String::from_utf8_lossy(&text.stdout).contains("clusters: 32"));
    // A corrupt header is reported, not a panic.
    let mut bytes = std::fs::read(&out).unwrap();
    bytes[20] ^= 0xff;
    let bad = dir.path().join("bad.mmvi");
    std::fs::write(&bad, &bytes).unwrap();
    let r = Command::new(mmvi_bin()).args(["info", bad.to_str().unwrap()]).output().unwrap();
    assert_eq!(r.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&r.stderr).contains("header"), "{}", String::from_utf8_lossy(&r.stderr));
}
