//! REST over real sockets: health, volumes (histograms), renders, metrics, OpenAPI, the web
//! route, and every kind of bad input answered with a 4xx JSON body (or 503 when overloaded).
//!
//! `gpu_*` tests run the real renderer on the demo phantom on the test adapter (lavapipe).

use std::time::Duration;

use mmvi_tests::service::*;
use serde_json::{Value, json};

async fn server() -> TestServer {
    TestServer::start_test_backend(test_config(), Duration::from_millis(1)).await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn service_rest_health_volumes_openapi_metrics_and_web() {
    let srv = server().await;
    let h = get(srv.addr, "/api/health", None).await;
    assert_eq!(h.status, 200);
    let h = h.json();
    assert_eq!(h["status"], "ok");
    assert_eq!(h["protocol"], 1);
    assert!(h["algorithms"].as_array().unwrap().iter().any(|a| a == "standard"));

    let l = get(srv.addr, "/api/volumes", None).await.json();
    let ids: Vec<&str> = l["volumes"].as_array().unwrap().iter().map(|v| v["id"].as_str().unwrap()).collect();
    assert_eq!(ids, vec!["demo"]);
    assert_eq!(l["volumes"][0]["loaded"], false, "volumes load lazily");

    let v = get(srv.addr, "/api/volumes/demo", None).await;
    assert_eq!(v.status, 200, "{}", v.text());
    let v = v.json();
    assert_eq!(v["dims"], json!([16, 16, 16]));
    let mods = v["modalities"].as_array().unwrap();
    assert_eq!(mods.len(), 2);
    for m in mods {
        let counts = m["histogram"]["counts"].as_array().unwrap();
        assert_eq!(counts.len(), 256);
        assert_eq!(counts.iter().map(|c| c.as_u64().unwrap()).sum::<u64>(), 16 * 16 * 16);
        assert_eq!(m["window"], json!([0.0, 255.0]));
    }
    assert!(v["default_scene"]["camera"].is_object());
    let l = get(srv.addr, "/api/volumes", None).await.json();
    assert_eq!(l["volumes"][0]["loaded"], true);
    assert_eq!(l["volumes"][0]["modalities"], json!(["sphere", "ramp"]));

    let o = get(srv.addr, "/api/openapi.json", None).await;
    assert_eq!(o.status, 200);
    assert!(o.json()["paths"]["/api/render"]["post"].is_object());

    // A render, so that the metrics have something to count.
    let r =
        post_json(srv.addr, "/api/render", None, &json!({"volume": "demo", "width": 40, "height": 30})).await;
    assert_eq!(r.status, 200);
    let m = get(srv.addr, "/metrics", None).await;
    assert_eq!(m.status, 200);
    assert!(m.header("content-type").unwrap().starts_with("text/plain"));
    let m = m.text();
    for name in [
        "mmvi_sessions ",
        "mmvi_frames_total{kind=\"rest\"} 1",
        "mmvi_render_seconds_count 1",
        "mmvi_encode_seconds_count{format=\"png\"} 1",
        "mmvi_render_queue_depth 0",
        "mmvi_gpu_bytes ",
        "mmvi_gpu_volumes 1",
    ] {
        assert!(m.contains(name), "metrics lack `{name}`:\n{m}");
    }

    let page = get(srv.addr, "/", None).await;
    assert_eq!(page.status, 200);
    assert!(page.header("content-type").unwrap().starts_with("text/html"));
    assert!(page.text().contains("<html") || page.text().contains("<!doctype html"));
    let missing = get(srv.addr, "/api/nothing-here", None).await;
    assert_eq!(missing.status, 404);
    assert_eq!(missing.error_code(), "not_found");
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn gpu_service_rest_render_png_and_jpeg_with_timing_headers() {
    let srv = TestServer::start_gpu(test_config()).await;
    let png = post_json(
        srv.addr,
        "/api/render",
        None,
        &json!({"volume": "demo", "width": 64, "height": 32, "format": "png", "algorithm": "reference",
                "scene": {"camera": {"fov_y_deg": 25.0}}}),
    )
    .await;
    assert_eq!(png.status, 200, "{}", png.text());
    assert_eq!(png.header("content-type"), Some("image/png"));
    assert_eq!(png.header("x-mmvi-algorithm"), Some("reference"));
    assert!(png.header("x-mmvi-render-ms").unwrap().parse::<f64>().is_ok());
    let img = image::load_from_memory(&png.body).unwrap();
    assert_eq!((img.width(), img.height()), (64, 32));
    let rgba = img.to_rgba8();
    assert!(
        rgba.pixels().any(|p| p.0[..3] != rgba.get_pixel(0, 0).0[..3]),
        "the phantom shows up, not a flat image"
    );
    let jpg = post_json(
        srv.addr,
        "/api/render",
        None,
        &json!({"volume": "demo", "width": 64, "height": 32, "format": "jpeg", "quality": 70}),
    )
    .await;
    assert_eq!(jpg.status, 200);
    assert_eq!(jpg.header("content-type"), Some("image/jpeg"));
    assert_eq!(image::load_from_memory(&jpg.body).unwrap().width(), 64);
    // Same request twice: the same pixels (deterministic renders).
    let again = post_json(
        srv.addr,
        "/api/render",
        None,
        &json!({"volume": "demo", "width": 64, "height": 32, "format": "png", "algorithm": "reference",
                "scene": {"camera": {"fov_y_deg": 25.0}}}),
    )
    .await;
    assert_eq!(image::load_from_memory(&again.body).unwrap().to_rgba8(), img.to_rgba8());
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn gpu_service_rest_bad_input_is_4xx_json() {
    let mut cfg = test_config();
    cfg.max_body_bytes = 8 << 10;
    let srv = TestServer::start_gpu(cfg).await;
    let ok = json!({"volume": "demo", "width": 16, "height": 16});
    let with = |k: &str, v: Value| {
        let mut o = ok.clone();
        o[k] = v;
        o
    };
    let cases: Vec<(u16, &str, Vec<u8>)> = vec![
        (400, "bad_request", b"{not json".to_vec()),
        (
            400,
            "bad_request",
            br#"{"volume":"demo","width":16,"height":16,"scene":{"camera":{"fov_y_deg":NaN}}}"#.to_vec(),
        ),
        (400, "bad_request", br#"{"volume":"demo","width":1e999,"height":16}"#.to_vec()),
        (400, "bad_request", b"[]".to_vec()),
        (400, "invalid", json!({"width": 16, "height": 16}).to_string().into_bytes()),
        (404, "volume_not_found", with("volume", json!("nope")).to_string().into_bytes()),
        (404, "volume_not_found", with("volume", json!("../../etc/passwd")).to_string().into_bytes()),
        (
            400,
            "frame_too_large",
            json!({"volume": "demo", "width": 100000, "height": 100000}).to_string().into_bytes(),
        ),
        (
            400,
            "frame_too_large",
            json!({"volume": "demo", "width": 4097, "height": 16}).to_string().into_bytes(),
        ),
        (400, "invalid", with("width", json!(0)).to_string().into_bytes()),
        (400, "invalid", with("width", json!(-3)).to_string().into_bytes()),
        (400, "invalid", with("width", json!(12.5)).to_string().into_bytes()),
        (400, "invalid", with("height", Value::Null).to_string().into_bytes()),
        (400, "invalid", with("format", json!("gif")).to_string().into_bytes()),
        (400, "invalid", with("quality", json!(0)).to_string().into_bytes()),
        (400, "invalid", with("quality", json!(101)).to_string().into_bytes()),
        (400, "invalid", with("algorithm", json!("magic")).to_string().into_bytes()),
        (400, "invalid", with("scene", json!({"camera": {"fov_y_deg": 500}})).to_string().into_bytes()),
        (
            400,
            "invalid",
            with("scene", json!({"camera": {"azimuth_deg": [0, 0, "x"]}})).to_string().into_bytes(),
        ),
        (
            400,
            "invalid",
            with("scene", json!({"lights": [{"type": "point", "intensity": 1e9}]})).to_string().into_bytes(),
        ),
        (
            400,
            "invalid",
            with("scene", json!({"transfer_functions": {"nope": {"points": [[0, 1, 1, 1, 1]]}}}))
                .to_string()
                .into_bytes(),
        ),
        (400, "invalid", with("scene", json!({"quality": {"layers": 8}})).to_string().into_bytes()),
        (400, "invalid", with("scene", json!("a string")).to_string().into_bytes()),
        (400, "invalid", with("colour", json!("red")).to_string().into_bytes()),
        (
            413,
            "payload_too_large",
            format!(r#"{{"volume":"demo","width":16,"height":16,"pad":"{}"}}"#, "x".repeat(20_000))
                .into_bytes(),
        ),
    ];
    for (status, code, body) in &cases {
        let r = post_raw(srv.addr, "/api/render", None, body).await;
        let shown = String::from_utf8_lossy(&body[..body.len().min(100)]).into_owned();
        assert_eq!(r.status, *status, "{shown}: {}", r.text());
        assert_eq!(r.error_code(), *code, "{shown}: {}", r.text());
        assert!(r.json()["error"]["message"].as_str().is_some_and(|m| !m.is_empty()));
    }
    let r = get(srv.addr, "/api/volumes/nope", None).await;
    assert_eq!((r.status, r.error_code().as_str()), (404, "volume_not_found"));
    let r = get(srv.addr, "/api/jobs/job-1-0", None).await;
    assert_eq!((r.status, r.error_code().as_str()), (404, "job_not_found"));
    let r = http(srv.addr, "PUT", "/api/render", &[], b"{}").await;
    assert_eq!(r.status, 400);
    assert_eq!(r.error_code(), "bad_request");
    // Nothing was broken by all that.
    assert_eq!(post_json(srv.addr, "/api/render", None, &ok).await.status, 200);
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn service_rest_overload_is_503_and_slow_requests_time_out() {
    let mut cfg = test_config();
    cfg.max_render_queue = 1;
    cfg.request_timeout_secs = 1;
    let srv = TestServer::start_test_backend(cfg, Duration::from_millis(700)).await;
    let addr = srv.addr;
    let req = json!({"volume": "demo", "width": 8, "height": 8});
    // Warm up (load the volume) so that queueing is all that is measured.
    assert_eq!(post_json(addr, "/api/render", None, &req).await.status, 200);
    // A renders (700 ms), B waits behind it and gives up after 1 s, C finds the queue full.
    let spawn = |req: serde_json::Value| {
        tokio::spawn(async move { post_json(addr, "/api/render", None, &req).await })
    };
    let a = spawn(req.clone());
    tokio::time::sleep(Duration::from_millis(150)).await;
    let b = spawn(req.clone());
    tokio::time::sleep(Duration::from_millis(150)).await;
    let c = post_json(addr, "/api/render", None, &req).await;
    assert_eq!((c.status, c.error_code().as_str()), (503, "overloaded"), "{}", c.text());
    assert!(c.header("retry-after").is_some());
    let b = b.await.unwrap();
    assert_eq!((b.status, b.error_code().as_str()), (503, "timeout"), "{}", b.text());
    assert_eq!(a.await.unwrap().status, 200);
    // B's job left the queue when B gave up.
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert_eq!(srv.state().render.queue_depth(), 0);
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn service_rest_demo_phantom_is_served_without_a_data_dir() {
    let mut cfg = test_config();
    cfg.demo_size = 24;
    let options = mmvi::service::Options {
        backend: Some(mmvi::service::backend::TestBackend::factory(Duration::ZERO)),
        ..Default::default()
    };
    let srv = TestServer::start_with(cfg, options).await;
    let v = get(srv.addr, "/api/volumes/demo", None).await;
    assert_eq!(v.status, 200, "{}", v.text());
    let v = v.json();
    assert_eq!(v["source"], "demo");
    assert!(!v["modalities"].as_array().unwrap().is_empty());
    let r =
        post_json(srv.addr, "/api/render", None, &json!({"volume": "demo", "width": 16, "height": 16})).await;
    assert_eq!(r.status, 200, "{}", r.text());
    // Without a data directory there is nowhere to upload to.
    let up = upload(srv.addr, None, &[Part { name: "id", file_name: None, data: b"x" }]).await;
    assert_eq!((up.status, up.error_code().as_str()), (503, "unavailable"));
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn service_rest_cors_is_off_by_default_and_on_for_listed_origins() {
    let origin = [("Origin", "https://viewer.example")];
    let srv = server().await;
    let r = http(srv.addr, "GET", "/api/health", &origin, b"").await;
    assert_eq!(r.status, 200);
    assert_eq!(r.header("access-control-allow-origin"), None, "CORS is off by default");
    srv.shutdown().await;

    let mut cfg = test_config();
    cfg.cors_origins = vec!["https://viewer.example".into()];
    let srv = TestServer::start_test_backend(cfg, Duration::from_millis(1)).await;
    let r = http(srv.addr, "GET", "/api/health", &origin, b"").await;
    assert_eq!(r.header("access-control-allow-origin"), Some("https://viewer.example"));
    let other = http(srv.addr, "GET", "/api/health", &[("Origin", "https://evil.example")], b"").await;
    assert_eq!(other.header("access-control-allow-origin"), None);
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn gpu_service_rest_deferred_is_the_default_and_renders_the_clustered_demo() {
    let srv = TestServer::start_gpu(test_config()).await;
    let h = get(srv.addr, "/api/health", None).await.json();
    assert_eq!(h["default_algorithm"], "deferred", "{h}");
    assert_eq!(h["algorithms"], json!(["deferred", "standard", "reference"]));

    let v = get(srv.addr, "/api/volumes/demo", None).await;
    assert_eq!(v.status, 200, "{}", v.text());
    let v = v.json();
    assert_eq!(v["default_algorithm"], "deferred");
    assert_eq!(v["algorithms"], json!(["deferred", "standard", "reference"]));
    assert!(
        v["clusters"].as_u64().is_some_and(|k| (2..=256).contains(&k)),
        "clustered on load: {}",
        v["clusters"]
    );

    // The demo starts from its curated scene (docs/demo-scene.json), not an opaque shell.
    let curated = mmvi::render::Scene::from_json_str(mmvi::service::scene_model::DEMO_SCENE_JSON).unwrap();
    assert_eq!(mmvi::render::Scene::from_value(&v["default_scene"]).unwrap(), curated);
    assert!(v["default_scene"]["transfer_functions"]["vessels"]["points"][3][4].as_f64().unwrap() > 0.5);

    let render = |body: Value| {
        let addr = srv.addr;
        async move { post_json(addr, "/api/render", None, &body).await }
    };
    // Named and left out: both deferred, on the clusters, with the counters in x-mmvi-stats.
    for body in [
        json!({ "volume": "demo", "width": 40, "height": 32, "format": "png", "algorithm": "deferred" }),
        json!({ "volume": "demo", "width": 40, "height": 32, "format": "png" }),
    ] {
        let r = render(body.clone()).await;
        assert_eq!(r.status, 200, "{body}: {}", r.text());
        assert_eq!(r.header("x-mmvi-algorithm"), Some("deferred"), "{body}");
        let img = image::load_from_memory(&r.body).unwrap().to_rgba8();
        assert_eq!(img.dimensions(), (40, 32));
        assert!(img.pixels().any(|p| p.0[..3] != img.get_pixel(0, 0).0[..3]), "the phantom shows up");
        let stats: Value = serde_json::from_str(r.header("x-mmvi-stats").expect("x-mmvi-stats")).unwrap();
        assert_eq!(stats["algorithm"], "deferred");
        let d = &stats["deferred"];
        assert_eq!(d["source"], "clustered", "{d}");
        assert!(d["light_rays_cast"].as_u64().unwrap() > 0, "{d}");
        assert!(d["light_rays_skipped"].as_u64().is_some(), "{d}");
        assert_eq!(d["visibility_bytes"], 40 * 32 * 31 * 8);
    }
    // The scene's quality fields reach it.
    let r = render(json!({ "volume": "demo", "width": 40, "height": 32, "format": "png",
                           "scene": { "quality": { "layers": 15, "entry_points": "paper" } } }))
    .await;
    assert_eq!(r.status, 200, "{}", r.text());
    let stats: Value = serde_json::from_str(r.header("x-mmvi-stats").unwrap()).unwrap();
    assert_eq!(stats["deferred"]["layers"], 15);
    assert_eq!(stats["deferred"]["entry_points"], "paper");
    assert_eq!(stats["deferred"]["visibility_bytes"], 40 * 32 * 15 * 8);
    // An out-of-range layer count is a clear 400, not a panic.
    let r = render(json!({ "volume": "demo", "width": 40, "height": 32,
                           "scene": { "quality": { "layers": 30 } } }))
    .await;
    assert_eq!(r.status, 400, "{}", r.text());
    assert_eq!(r.error_code(), "invalid");
    assert!(r.text().contains("layers"), "{}", r.text());
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn gpu_service_rest_a_manifest_in_the_data_dir_is_clustered_on_load_for_deferred() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = data_dir_in(&tmp);
    // A 16³ u8 volume: a soft ball (distinct values for the clusters to share).
    let n = 16usize;
    let c = (n as f32 - 1.0) / 2.0;
    let mut raw = Vec::with_capacity(n * n * n);
    for k in 0..n {
        for j in 0..n {
            for i in 0..n {
                let d = ((i as f32 - c).powi(2) + (j as f32 - c).powi(2) + (k as f32 - c).powi(2)).sqrt();
                raw.push((255.0 * (1.0 - d / (c + 1.0)).clamp(0.0, 1.0)) as u8);
            }
        }
    }
    std::fs::write(dir.join("ball.raw"), &raw).unwrap();
    std::fs::write(
        dir.join("ball.toml"),
        "name = \"ball\"\n[[modality]]\nname = \"density\"\npath = \"ball.raw\"\ndims = [16, 16, 16]\ntype = \"u8\"\nspacing = [1.0, 1.0, 1.0]\n",
    )
    .unwrap();
    let mut cfg = test_config();
    cfg.data_dir = Some(dir);
    let srv = TestServer::start_gpu(cfg).await;
    let v = get(srv.addr, "/api/volumes/ball", None).await;
    assert_eq!(v.status, 200, "{}", v.text());
    let v = v.json();
    assert_eq!(v["source"], "manifest");
    let k = v["clusters"].as_u64().expect("a manifest volume is clustered on load");
    assert!((2..=256).contains(&k), "{k} clusters for 4096 voxels");
    assert!(v["cluster_nae"].as_f64().is_some_and(|e| (0.0..0.05).contains(&e)), "{}", v["cluster_nae"]);
    let r = post_json(
        srv.addr,
        "/api/render",
        None,
        &json!({ "volume": "ball", "width": 32, "height": 32, "format": "png",
                 "scene": { "transfer_functions": { "density": { "points": [[0.0, 1.0, 1.0, 1.0, 0.0], [1.0, 1.0, 0.9, 0.8, 0.6]] } } } }),
    )
    .await;
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(r.header("x-mmvi-algorithm"), Some("deferred"));
    let stats: Value = serde_json::from_str(r.header("x-mmvi-stats").unwrap()).unwrap();
    assert_eq!(stats["deferred"]["source"], "clustered", "{stats}");
    assert!(stats["deferred"]["light_rays_cast"].as_u64().unwrap() > 0, "{stats}");
    srv.shutdown().await;
}

/// A server started with `backend = "cpu"` renders all three algorithms on the native CPU
/// backend and says so: `/api/health` (`backend`, `adapter`, `backend_reason`), the frame's
/// `x-mmvi-backend` header and its stats.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn service_rest_cpu_backend_renders_and_reports_itself() {
    let mut cfg = test_config();
    cfg.backend = mmvi::render::backend::BackendChoice::Cpu;
    let srv = TestServer::start_with(cfg, mmvi::service::Options::default()).await;
    let h = get(srv.addr, "/api/health", None).await.json();
    assert_eq!(h["backend"], "cpu", "{h}");
    assert!(h["adapter"].as_str().unwrap().starts_with("cpu"), "{h}");
    assert!(h["backend_reason"].as_str().unwrap().contains("asked for"), "{h}");
    assert_eq!(h["algorithms"], json!(["deferred", "standard", "reference"]));
    for algorithm in ["deferred", "standard", "reference"] {
        let r = post_json(
            srv.addr,
            "/api/render",
            None,
            &json!({"volume": "demo", "width": 40, "height": 32, "format": "png", "algorithm": algorithm}),
        )
        .await;
        assert_eq!(r.status, 200, "{algorithm}: {}", r.text());
        assert_eq!(r.header("x-mmvi-backend"), Some("cpu"));
        let img = image::load_from_memory(&r.body).unwrap().to_rgba8();
        assert_eq!(img.dimensions(), (40, 32));
        assert!(
            img.pixels().any(|p| p.0[..3] != img.get_pixel(0, 0).0[..3]),
            "{algorithm}: the phantom shows up"
        );
        let stats: Value = serde_json::from_str(r.header("x-mmvi-stats").expect("x-mmvi-stats")).unwrap();
        assert_eq!((stats["backend"].as_str(), stats["algorithm"].as_str()), (Some("cpu"), Some(algorithm)));
        if algorithm == "deferred" {
            assert!(stats["deferred"]["light_rays_cast"].as_u64().unwrap() > 0, "{stats}");
        }
    }
    srv.shutdown().await;
}
