//! Slice views and the metadata they read, over real sockets with the CPU test backend (slices
//! are rendered on the CPU, so no GPU is needed): the label names of a manifest reach the
//! modality metadata (`GET /api/volumes/{id}`, the WebSocket `ready`, an uploaded `.mmvi`).

use std::time::Duration;

use mmvi::service::Options;
use mmvi::service::backend::TestBackend;
use mmvi_tests::service::*;
use serde_json::json;

/// Edge of the test volume in voxels.
const N: usize = 8;

/// `density`: u8, 10·i + 1 at voxel (i, j, k) (a ramp along x, the RAS right axis).
fn density_raw() -> Vec<u8> {
    let mut v = Vec::with_capacity(N * N * N);
    for _k in 0..N {
        for _j in 0..N {
            for i in 0..N {
                v.push((10 * i + 1) as u8);
            }
        }
    }
    v
}

/// `atlas`: label 1 in the lower half along z (inferior), 2 in the upper half.
fn atlas_raw() -> Vec<u8> {
    let mut v = Vec::with_capacity(N * N * N);
    for k in 0..N {
        for _j in 0..N {
            for _i in 0..N {
                v.push(if k < N / 2 { 1 } else { 2 });
            }
        }
    }
    v
}

const MANIFEST: &str = r#"name = "slab"
[[modality]]
name = "density"
path = "density.raw"
dims = [8, 8, 8]
type = "u8"
spacing = [1.0, 1.0, 1.0]
window = [0.0, 100.0]

[[modality]]
name = "atlas"
path = "atlas.raw"
dims = [8, 8, 8]
type = "u8"
spacing = [1.0, 1.0, 1.0]
labels = true
label_names = { 1 = "lesion", 2 = "oedema" }
"#;

/// A data directory holding `slab.toml` and its two files.
fn data_dir_with_slab(tmp: &tempfile::TempDir) -> std::path::PathBuf {
    let dir = data_dir_in(tmp);
    std::fs::write(dir.join("density.raw"), density_raw()).unwrap();
    std::fs::write(dir.join("atlas.raw"), atlas_raw()).unwrap();
    std::fs::write(dir.join("slab.toml"), MANIFEST).unwrap();
    dir
}

async fn slab_server(tmp: &tempfile::TempDir) -> TestServer {
    let mut cfg = test_config();
    cfg.data_dir = Some(data_dir_with_slab(tmp));
    let options =
        Options { backend: Some(TestBackend::factory(Duration::from_millis(1))), ..Default::default() };
    TestServer::start_with(cfg, options).await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn service_slice_label_names_reach_the_modality_metadata_rest_ws_and_uploads() {
    let tmp = tempfile::tempdir().unwrap();
    let srv = slab_server(&tmp).await;
    let names = json!({"1": "lesion", "2": "oedema"});

    let v = get(srv.addr, "/api/volumes/slab", None).await;
    assert_eq!(v.status, 200, "{}", v.text());
    let v = v.json();
    assert_eq!(v["modalities"][1]["name"], "atlas");
    assert_eq!(v["modalities"][1]["labels"], true);
    assert_eq!(v["modalities"][1]["label_names"], names);
    assert!(v["modalities"][0].get("label_names").is_none(), "an intensity modality has none");

    let mut ws = WsClient::connect(&srv.ws_url()).await;
    let ready = ws.hello(json!({"type": "hello", "volume": "slab", "width": 16, "height": 16})).await;
    assert_eq!(ready["volume"]["modalities"][1]["label_names"], names);
    drop(ws);

    // Uploaded through the same manifest, the names are kept in the `.mmvi` file's header.
    let (density, atlas) = (density_raw(), atlas_raw());
    let parts = [
        Part { name: "id", file_name: None, data: b"up" },
        Part { name: "manifest", file_name: Some("manifest.toml"), data: MANIFEST.as_bytes() },
        Part { name: "file", file_name: Some("density.raw"), data: &density },
        Part { name: "file", file_name: Some("atlas.raw"), data: &atlas },
    ];
    let r = upload(srv.addr, None, &parts).await;
    assert_eq!(r.status, 202, "{}", r.text());
    let job = wait_job(srv.addr, r.json()["url"].as_str().unwrap(), None).await;
    assert_eq!(job["state"], "succeeded", "{job}");
    let up = get(srv.addr, "/api/volumes/up", None).await.json();
    assert_eq!(up["source"], "mmvi");
    assert_eq!(up["modalities"][1]["label_names"], names);
    srv.shutdown().await;
}
