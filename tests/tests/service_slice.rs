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

/// The slab's grey ramp on `density` (opacity 0.1: shown opaque in a slice) and nothing else.
fn grey_scene() -> serde_json::Value {
    json!({ "transfer_functions": { "density": { "points": [[0.0, 0.0, 0.0, 0.0, 0.1], [1.0, 1.0, 1.0, 1.0, 0.1]] } } })
}

/// Only label 2 of the atlas (normalized 1.0; label 1 is 0.5), opaque red; `density` off
/// (removed from the default scene's functions by the merge patch's null).
fn label2_scene() -> serde_json::Value {
    json!({ "transfer_functions": { "density": null, "atlas": { "points": [[0.0, 1.0, 0.0, 0.0, 0.0], [0.75, 1.0, 0.0, 0.0, 0.0], [0.75, 1.0, 0.0, 0.0, 1.0], [1.0, 1.0, 0.0, 0.0, 1.0]] } } })
}

fn decode_png(body: &[u8]) -> image::RgbaImage {
    image::load_from_memory_with_format(body, image::ImageFormat::Png).expect("a PNG").to_rgba8()
}

async fn slice_rest(srv: &TestServer, body: serde_json::Value) -> HttpResponse {
    post_json(srv.addr, "/api/slice", None, &body).await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn service_slice_rest_slices_show_the_voxels_through_the_transfer_functions() {
    let tmp = tempfile::tempdir().unwrap();
    let srv = slab_server(&tmp).await;
    // Axial, one pixel per voxel: column c is voxel i = 7 − c (the subject's right on the
    // left), and the grey is the normalized density (10 i + 1) / 100.
    let r = slice_rest(
        &srv,
        json!({"volume": "slab", "axis": "axial", "position": 0.5, "width": 8, "height": 8, "scene": grey_scene()}),
    )
    .await;
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(r.header("content-type"), Some("image/png"));
    let info: serde_json::Value =
        serde_json::from_str(r.header("x-mmvi-slice").expect("x-mmvi-slice")).unwrap();
    assert_eq!(info["kind"], "slice");
    assert_eq!(info["axis"], "axial");
    assert_eq!((info["index"].as_u64(), info["count"].as_u64()), (Some(4), Some(8)));
    assert_eq!(info["size_mm"], json!([8.0, 8.0]));
    assert_eq!(info["edges"], json!({"left": "R", "right": "L", "top": "A", "bottom": "P"}));
    let img = decode_png(&r.body);
    assert_eq!(img.dimensions(), (8, 8));
    for (c, row, px) in img.enumerate_pixels() {
        let i = 7 - c as usize;
        let t = (10 * i + 1) as f32 / 100.0;
        assert_eq!(px.0, mmvi::render::output::srgb8([t, t, t]), "pixel ({c}, {row}) shows voxel x = {i}");
    }
    // Coronal, labels: superior at the top, so rows 0..4 are label 2 (red), 4..8 label 1 (hidden).
    let r = slice_rest(
        &srv,
        json!({"volume": "slab", "axis": "coronal", "position": 0.3, "width": 8, "height": 8, "scene": label2_scene()}),
    )
    .await;
    assert_eq!(r.status, 200, "{}", r.text());
    let img = decode_png(&r.body);
    for (c, row, px) in img.enumerate_pixels() {
        let want = if row < 4 { [255, 0, 0, 255] } else { [0, 0, 0, 255] };
        assert_eq!(px.0, want, "pixel ({c}, {row})");
    }
    // Larger than the grid: still the box, stretched (16 × 4 of an 8 × 8 plane).
    let r = slice_rest(
        &srv,
        json!({"volume": "slab", "axis": "sagittal", "position": 1.0, "width": 16, "height": 4}),
    )
    .await;
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(decode_png(&r.body).dimensions(), (16, 4));
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn service_slice_rest_probe_gives_every_modality_in_its_units_with_label_names() {
    let tmp = tempfile::tempdir().unwrap();
    let srv = slab_server(&tmp).await;
    // The centre of voxel (3, 2, 5): density 31, label 2 ("oedema").
    let (x, y, z) = (3.5 / 8.0, 2.5 / 8.0, 5.5 / 8.0);
    let r = get(srv.addr, &format!("/api/volumes/slab/probe?x={x}&y={y}&z={z}"), None).await;
    assert_eq!(r.status, 200, "{}", r.text());
    let p = r.json();
    assert_eq!(p["volume"], "slab");
    assert_eq!(p["voxel"], json!([3, 2, 5]));
    assert_eq!(p["world"], json!([3.0, 2.0, 5.0]), "RAS mm of the voxel centre (origin 0, 1 mm)");
    let d = &p["values"][0];
    assert_eq!(d["name"], "density");
    assert!((d["value"].as_f64().unwrap() - 31.0).abs() < 1e-4, "{d}");
    assert_eq!(
        (d["labels"].as_bool(), d["label"].is_null(), d["label_name"].is_null()),
        (Some(false), true, true)
    );
    let a = &p["values"][1];
    assert_eq!(
        (a["name"].as_str(), a["label"].as_i64(), a["label_name"].as_str()),
        (Some("atlas"), Some(2), Some("oedema"))
    );
    // Between voxel centres intensities interpolate: halfway from x = 3 to x = 4 is 36.
    let r = get(srv.addr, &format!("/api/volumes/slab/probe?x={}&y={y}&z={z}", 4.0 / 8.0), None).await;
    assert!((r.json()["values"][0]["value"].as_f64().unwrap() - 36.0).abs() < 1e-4);
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn service_slice_bad_input_gets_a_clear_400_and_never_a_panic() {
    let tmp = tempfile::tempdir().unwrap();
    let srv = slab_server(&tmp).await;
    let ok = json!({"volume": "slab", "axis": "axial", "position": 0.5, "width": 8, "height": 8});
    let with = |k: &str, v: serde_json::Value| {
        let mut b = ok.clone();
        b[k] = v;
        b
    };
    for (body, code, field) in [
        (with("axis", json!("oblique")), "invalid", "axis"),
        (with("axis", json!(2)), "invalid", "axis"),
        (with("axis", json!(null)), "invalid", "axis"),
        (with("position", json!(1.5)), "invalid", "position"),
        (with("position", json!(-0.0001)), "invalid", "position"),
        (with("position", json!("0.5")), "invalid", "position"),
        (with("width", json!(0)), "invalid", "width"),
        (with("height", json!(-3)), "invalid", "height"),
        (with("width", json!(2.5)), "invalid", "width"),
        (with("width", json!(100_000)), "frame_too_large", "100000"),
        (with("volume", json!(7)), "invalid", "volume"),
        (with("colour", json!("red")), "invalid", "colour"),
        (
            with("scene", json!({"transfer_functions": {"T1": {"points": [[0, 1, 1, 1, 1]]}}})),
            "invalid",
            "T1",
        ),
        (
            with("scene", json!({"transfer_functions": {"density": {"points": [[2, 1, 1, 1, 1]]}}})),
            "invalid",
            "density",
        ),
        (with("scene", json!([1])), "invalid", "scene"),
    ] {
        let r = slice_rest(&srv, body.clone()).await;
        assert_eq!((r.status, r.error_code().as_str()), (400, code), "{body}: {}", r.text());
        assert!(r.text().contains(field), "{body}: the message names `{field}`: {}", r.text());
    }
    let r = slice_rest(&srv, with("volume", json!("nope"))).await;
    assert_eq!((r.status, r.error_code().as_str()), (404, "volume_not_found"));
    for raw in [&b"{\"volume\": \"slab\", \"position\": NaN}"[..], b"[1, 2]", b"{", b"{\"position\": 1e999}"]
    {
        let r = post_raw(srv.addr, "/api/slice", None, raw).await;
        assert_eq!(r.status, 400, "{}: {}", String::from_utf8_lossy(raw), r.text());
        assert!(r.json()["error"]["code"].is_string());
    }
    for (q, field) in [
        ("x=NaN&y=0.5&z=0.5", "x"),
        ("x=inf&y=0.5&z=0.5", "x"),
        ("x=0.5&y=1.01&z=0.5", "y"),
        ("x=0.5&y=0.5", "z"),
        ("x=0.5&y=0.5&z=abc", "z"),
        ("x=0.5&y=0.5&z=0.5&w=1", "w"),
        ("x=%ff&y=0.5&z=0.5", ""), // undecodable: 400 either way
    ] {
        let r = get(srv.addr, &format!("/api/volumes/slab/probe?{q}"), None).await;
        assert_eq!(r.status, 400, "{q}: {}", r.text());
        assert!(r.json()["error"]["message"].as_str().unwrap().contains(field), "{q}: {}", r.text());
    }
    let r = get(srv.addr, "/api/volumes/nope/probe?x=0.5&y=0.5&z=0.5", None).await;
    assert_eq!((r.status, r.error_code().as_str()), (404, "volume_not_found"));
    // The server is fine afterwards.
    assert_eq!(slice_rest(&srv, ok).await.status, 200);
    srv.shutdown().await;
}

/// The next slice frame (3D frames and text messages in between are skipped).
async fn next_slice(ws: &mut WsClient) -> Frame {
    loop {
        let f = ws.next_frame().await;
        if f.header["kind"] == "slice" {
            return f;
        }
        assert_eq!(f.header["kind"], "view", "3D frames say so: {}", f.header);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn service_slice_ws_slices_and_probes_follow_the_session_scene() {
    let tmp = tempfile::tempdir().unwrap();
    let srv = slab_server(&tmp).await;
    let mut ws = WsClient::connect(&srv.ws_url()).await;
    // Before hello: refused, the connection stays.
    ws.send(&json!({"type": "slice", "axis": "axial", "position": 0.5, "width": 8, "height": 8})).await;
    assert_eq!(ws.expect_error().await["code"], "hello_required");
    ws.send(&json!({"type": "probe", "point": [0.5, 0.5, 0.5]})).await;
    assert_eq!(ws.expect_error().await["code"], "hello_required");
    ws.hello(json!({"type": "hello", "volume": "slab", "width": 16, "height": 16})).await;

    // The session's transfer functions colour the slice: the same pixels as REST with them.
    ws.send(&json!({"type": "scene", "scene": grey_scene()})).await;
    ws.send(&json!({"type": "slice", "axis": "axial", "position": 0.5, "width": 8, "height": 8, "id": "a1"}))
        .await;
    let f = next_slice(&mut ws).await;
    assert_eq!(f.header["id"], "a1");
    assert_eq!((f.header["axis"].as_str(), f.header["format"].as_str()), (Some("axial"), Some("png")));
    assert_eq!(f.header["scene_seq"], 2, "hello and one scene");
    let rest = slice_rest(
        &srv,
        json!({"volume": "slab", "axis": "axial", "position": 0.5, "width": 8, "height": 8, "scene": grey_scene()}),
    )
    .await;
    assert_same_image(&f.decode(), &decode_png(&rest.body), "a WebSocket slice equals the REST slice");
    // A new scene recolours the next slice.
    ws.send(&json!({"type": "scene", "scene": label2_scene()})).await;
    ws.send(&json!({"type": "slice", "axis": "coronal", "position": 0.5, "width": 8, "height": 8, "id": 2}))
        .await;
    let f = next_slice(&mut ws).await;
    assert_eq!(f.header["id"], 2);
    let img = f.decode();
    assert_eq!(img.get_pixel(3, 0).0, [255, 0, 0, 255], "label 2 at the top");
    assert_eq!(img.get_pixel(3, 7).0, [0, 0, 0, 255], "label 1 hidden at the bottom");

    // A burst of requests of one axis: the last one is always answered, in order.
    for id in 10..20 {
        ws.send(&json!({"type": "slice", "axis": "sagittal", "position": (id - 10) as f64 / 10.0, "width": 8, "height": 8, "id": id})).await;
    }
    let mut seen = Vec::new();
    while seen.last() != Some(&19) {
        let f = next_slice(&mut ws).await;
        seen.push(f.header["id"].as_i64().unwrap());
    }
    assert!(seen.windows(2).all(|w| w[0] < w[1]), "newest wins, never out of order: {seen:?}");

    // A probe answers at once with the values of GET .../probe.
    let point = [3.5 / 8.0, 2.5 / 8.0, 5.5 / 8.0];
    ws.send(&json!({"type": "probe", "point": point, "id": "p"})).await;
    let p = ws.expect_text("probe").await;
    assert_eq!(p["id"], "p");
    let rest =
        get(srv.addr, &format!("/api/volumes/slab/probe?x={}&y={}&z={}", point[0], point[1], point[2]), None)
            .await
            .json();
    assert_eq!(p["values"], rest["values"]);
    assert_eq!(p["values"][1]["label_name"], "oedema");

    // Bad requests: an error naming the field; the session goes on.
    for (msg, field) in [
        (json!({"type": "slice", "axis": "up", "position": 0.5, "width": 8, "height": 8}), "axis"),
        (json!({"type": "slice", "axis": "axial", "position": 7, "width": 8, "height": 8}), "position"),
        (json!({"type": "slice", "axis": "axial", "position": 0.5, "width": 8}), "height"),
        (
            json!({"type": "slice", "axis": "axial", "position": 0.5, "width": 8, "height": 8, "id": [1]}),
            "id",
        ),
        (json!({"type": "probe", "point": [0.5, 0.5]}), "point"),
        (json!({"type": "probe", "point": [0.5, 0.5, -1]}), "point.z"),
    ] {
        ws.send(&msg).await;
        let e = ws.expect_error().await;
        assert_eq!(e["code"], "invalid", "{msg}: {e}");
        assert!(e["message"].as_str().unwrap().contains(field), "{msg}: {e}");
    }
    ws.send(&json!({"type": "slice", "axis": "axial", "position": 0.5, "width": 9000, "height": 8})).await;
    assert_eq!(ws.expect_error().await["code"], "frame_too_large");
    ws.send(
        &json!({"type": "slice", "axis": "axial", "position": 0.5, "width": 4, "height": 4, "id": "after"}),
    )
    .await;
    assert_eq!(next_slice(&mut ws).await.header["id"], "after");
    srv.shutdown().await;
}
