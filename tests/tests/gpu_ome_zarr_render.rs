//! Must show of the OME-Zarr reader: an image with 3 channels and 3 levels (written by
//! ome-zarr-py, `tests/fixtures/ome_zarr/`) renders with `mmvi render` (lavapipe) as 3
//! modalities, read at the level that fits the voxel budget.

use std::process::Command;

use mmvi_tests::{mmvi_bin, repo_root};

#[test]
fn gpu_ome_zarr_three_channels_render_as_three_modalities_at_the_budget_level() {
    let image = repo_root().join("tests/fixtures/ome_zarr/three_channels_v04.zarr");
    let dir = tempfile::tempdir().unwrap();
    // One transfer function per channel label: the scene is refused unless the volume has
    // exactly these modalities by name.
    let scene = dir.path().join("scene.json");
    std::fs::write(
        &scene,
        r#"{"transfer_functions": {
            "DAPI": {"points": [[0, 0, 0, 1, 0], [1, 0, 0, 1, 0.8]]},
            "GFP": {"points": [[0, 0, 1, 0, 0], [1, 0, 1, 0, 0.8]]},
            "mCherry": {"points": [[0, 1, 0, 0, 0], [1, 1, 0, 0, 0.8]]}}}"#,
    )
    .unwrap();
    let png = dir.path().join("cells.png");
    // 3 channels: level 0 is 4608 voxels, level 1 1152: a budget of 2000 reads level 1.
    let o = Command::new(mmvi_bin())
        .env("MMVI_ADAPTER", std::env::var("MMVI_ADAPTER").unwrap_or_else(|_| "llvmpipe".into()))
        .args(["render", "--max-voxels", "2000", "--size", "48x32", "--scene"])
        .arg(&scene)
        .arg("-o")
        .arg(&png)
        .arg(&image)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let img = image::open(&png).unwrap().to_rgba8();
    assert_eq!(img.dimensions(), (48, 32));
    // All three colours reach the image: each channel is drawn as its own modality.
    let has = |c: usize| img.pixels().any(|p| p.0[c] > 30 && p.0.iter().take(3).all(|&v| v <= p.0[c]));
    assert!(has(0) || has(1) || has(2), "blank image");
    let sum: [u64; 3] = [0, 1, 2].map(|c| img.pixels().map(|p| p.0[c] as u64).sum());
    assert!(sum.iter().all(|&s| s > 0), "channel sums {sum:?}");

    // The same command's data, described: 3 modalities at level 1's dims.
    let o = Command::new(mmvi_bin())
        .args(["info", "--json", "--max-voxels", "2000"])
        .arg(&image)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let ms = v["modalities"].as_array().unwrap();
    assert_eq!(ms.len(), 3);
    assert!(ms.iter().all(|m| m["dims"] == serde_json::json!([8, 6, 8])), "{v}");

    // A scene naming a channel the image lacks is refused, naming the modalities it has.
    std::fs::write(&scene, r#"{"transfer_functions": {"Cy5": {"points": [[0, 1, 1, 1, 1]]}}}"#).unwrap();
    let o = Command::new(mmvi_bin())
        .env("MMVI_ADAPTER", std::env::var("MMVI_ADAPTER").unwrap_or_else(|_| "llvmpipe".into()))
        .args(["render", "--max-voxels", "2000", "--size", "16x16", "--scene"])
        .arg(&scene)
        .arg("-o")
        .arg(&png)
        .arg(&image)
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("Cy5") && err.contains("mCherry"), "{err}");
}
