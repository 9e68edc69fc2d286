//! `mmvi render --algorithm deferred` and `mmvi bench` with the deferred renderer, end to end
//! (the real binary, on lavapipe): the on-the-fly transform, the stats file with the per-pass
//! figures, the bench's Table 1 rows, ratios and NAE per layer count.

use std::process::{Command, Output};

use mmvi_tests::mmvi_bin;

fn mmvi(args: &[&str]) -> Output {
    // These tests mean the wgpu renderer (`auto` would pick the CPU backend on lavapipe).
    Command::new(mmvi_bin()).args(args).env("MMVI_BACKEND", "gpu").output().expect("run mmvi")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn gpu_deferred_cli_render_writes_png_and_pass_stats() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("d.png");
    let stats = dir.path().join("d.json");
    let o = mmvi(&[
        "render",
        "--demo",
        "--demo-size",
        "24",
        "--algorithm",
        "deferred",
        "--clusters",
        "300",
        "--size",
        "40x32",
        "-o",
        png.to_str().unwrap(),
        "--stats-json",
        stats.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("transformed `phantom` on the fly"), "{}", stderr(&o));
    let img = image::open(&png).unwrap().to_rgba8();
    assert_eq!(img.dimensions(), (40, 32));
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&stats).unwrap()).unwrap();
    assert_eq!(v["algorithm"], "deferred");
    let d = &v["deferred"];
    assert_eq!(d["layers"], 31);
    assert_eq!(d["source"], "clustered");
    let passes: Vec<&str> =
        d["passes"].as_array().unwrap().iter().map(|p| p["pass"].as_str().unwrap()).collect();
    for want in ["visibility", "entry[0]", "light[0]", "resolve"] {
        assert!(passes.contains(&want), "passes {passes:?} lack {want}");
    }
    let cast = d["light_rays_cast"].as_u64().unwrap();
    let skipped = d["light_rays_skipped"].as_u64().unwrap();
    let side = d["light_image_side"].as_u64().unwrap();
    assert_eq!(cast + skipped, side * side);
    assert!(d["frame_gpu_bytes"].as_u64().unwrap() > d["visibility_bytes"].as_u64().unwrap());
    assert_eq!(d["visibility_bytes"].as_u64().unwrap(), 40 * 32 * 31 * 8);
}

#[test]
fn gpu_deferred_cli_bench_table1_ratios_and_nae() {
    let o = mmvi(&[
        "bench",
        "--demo",
        "--demo-size",
        "16",
        "--clusters",
        "128",
        "--sizes",
        "16,24",
        "--lights",
        "0,1,2",
        "--standard-lights",
        "0",
        "--reference-lights",
        "1",
        "--frames",
        "2",
        "--warmup",
        "0",
        "--nae-layers",
        "7,31",
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(v["adapter"].as_str().is_some_and(|a| !a.is_empty()));
    let rows = v["rows"].as_array().unwrap();
    // Per size: standard 0, deferred 0/1/2, reference 1.
    assert_eq!(rows.len(), 2 * 5);
    for r in rows {
        for key in ["dataset", "image_size", "algorithm", "lights", "frame_ms", "fps"] {
            assert!(r.get(key).is_some(), "row lacks `{key}`: {r}");
        }
        if r["algorithm"] == "deferred" {
            assert!(r["passes"].as_array().is_some_and(|p| !p.is_empty()), "{r}");
            assert!(r["skipped_share"].as_f64().is_some(), "{r}");
        }
    }
    let ratios = v["ratios"].as_array().unwrap();
    assert_eq!(ratios.len(), 2);
    for r in ratios {
        for key in ["deferred1_over_standard", "deferred2_over_deferred1", "reference_over_deferred1"] {
            assert!(r[key].as_f64().is_some_and(|x| x > 0.0), "{key}: {r}");
        }
    }
    let nae = v["nae_layers"].as_array().unwrap();
    assert_eq!(nae.len(), 2);
    assert!(nae.iter().all(|n| n["nae_exact"].as_f64().is_some_and(|x| (0.0..0.1).contains(&x))));
    let ds = &v["dataset"];
    assert_eq!(ds["clusters"], 128);
    assert!(ds["compression"].as_f64().is_some_and(|c| c > 1.0), "{ds}");
    // The text table has the paper's Table 1 columns.
    let o = mmvi(&[
        "bench",
        "--demo",
        "--demo-size",
        "12",
        "--sizes",
        "16",
        "--lights",
        "1",
        "--frames",
        "1",
        "--warmup",
        "0",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    for col in ["ID volume", "clusters", "comp", "std 0L", "def 1L", "ref 1L", "deferred 1 light / standard"]
    {
        assert!(out.contains(col), "table lacks `{col}`:\n{out}");
    }
}
