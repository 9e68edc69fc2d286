//! The WebSocket protocol over real sockets: frames, camera changes, bursts, stills against
//! REST renders, concurrent sessions, a client that never reads, bad input, limits, shutdown.
//!
//! `gpu_*` tests run the real renderer on the demo phantom (32³) on the test adapter
//! (lavapipe); the others use the CPU test backend where only the protocol matters.

use std::time::{Duration, Instant};

use futures_util::SinkExt;
use mmvi::service::backend::merge_patch;
use mmvi_tests::service::*;
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;

fn camera(azimuth_deg: f64) -> Value {
    json!({ "camera": { "azimuth_deg": azimuth_deg } })
}

async fn rest_png(
    addr: std::net::SocketAddr,
    scene: &Value,
    algorithm: &str,
    w: u32,
    h: u32,
) -> image::RgbaImage {
    let r = post_json(
        addr,
        "/api/render",
        None,
        &json!({ "volume": "demo", "scene": scene, "algorithm": algorithm, "width": w, "height": h, "format": "png" }),
    )
    .await;
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(r.header("content-type"), Some("image/png"));
    image::load_from_memory(&r.body).expect("PNG").to_rgba8()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn gpu_service_ws_hello_frame_then_camera_change_gives_a_different_frame() {
    let srv = TestServer::start_gpu(test_config()).await;
    let mut c = WsClient::connect(&srv.ws_url()).await;
    let ready = c.hello(json!({ "type": "hello", "volume": "demo", "width": 64, "height": 48 })).await;
    assert_eq!(ready["protocol"], 1);
    assert_eq!(ready["volume"]["id"], "demo");
    assert_eq!(
        ready["volume"]["modalities"].as_array().unwrap().len(),
        4,
        "the phantom's CT, MRI, vessels, labels"
    );
    assert_eq!(ready["volume"]["modalities"][0]["histogram"]["counts"].as_array().unwrap().len(), 256);
    assert!(ready["scene"]["camera"]["azimuth_deg"].is_number());
    assert!(ready["scene"]["transfer_functions"]["CT"].is_object(), "every modality has a transfer function");
    assert!(ready["renderer"].as_str().unwrap().contains("mmvi renderer"));
    // After hello: a preview within the budget, finer frames, then the full still.
    let mut refinement = c.frames_until_still(1).await;
    let first = refinement.pop().unwrap();
    for f in &refinement {
        assert_eq!(f.header["refining"], true, "frames before the still are refinements: {}", f.header);
        let q = &f.header["quality"];
        assert!(q["scale"].as_f64().unwrap() < 1.0 && q["level"].as_u64() < q["levels"].as_u64(), "{q}");
        let img = f.decode();
        assert_eq!(u64::from(img.width()), f.header["width"].as_u64().unwrap());
    }
    assert!(
        refinement
            .windows(2)
            .all(|w| w[0].header["quality"]["level"].as_u64() < w[1].header["quality"]["level"].as_u64())
    );
    assert_eq!(first.header["format"], "png");
    assert_eq!(first.header["refining"], false);
    assert_eq!(first.header["quality"]["scale"], 1.0);
    let img1 = first.decode();
    assert_eq!((img1.width(), img1.height()), (64, 48));
    for k in ["frame", "format", "width", "height", "render_ms", "encode_ms", "still", "quality", "refining"]
    {
        assert!(first.header.get(k).is_some(), "header has {k}: {}", first.header);
    }

    c.send(&json!({ "type": "scene", "scene": camera(120.0) })).await;
    let frames = c.frames_until_still(2).await;
    let interactive = &frames[0];
    assert!(!interactive.still(), "an update first yields an interactive frame");
    assert_eq!(interactive.header["format"], "jpeg");
    let small = interactive.decode();
    let scale = interactive.header["quality"]["scale"].as_f64().unwrap();
    assert!(scale <= 0.5, "interactive frames at most at interactive_scale: {}", interactive.header);
    assert_eq!(
        (small.width(), small.height()),
        ((64.0 * scale).round() as u32, (48.0 * scale).round() as u32),
        "interactive frames at the level's scale"
    );
    let last = frames.last().unwrap();
    let img2 = last.decode();
    assert_eq!((img2.width(), img2.height()), (64, 48));
    assert_ne!(img1, img2, "a camera change changes the picture");
    assert!(last.header["frame"].as_u64() > first.header["frame"].as_u64());
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn gpu_service_ws_burst_of_50_updates_yields_few_frames_and_the_last_matches_the_last_scene() {
    let srv = TestServer::start_gpu(test_config()).await;
    let mut c = WsClient::connect(&srv.ws_url()).await;
    let ready = c.hello(json!({ "type": "hello", "volume": "demo", "width": 96, "height": 64 })).await;
    c.frames_until_still(1).await;
    let mut expected = ready["scene"].clone();
    for i in 0..50 {
        let patch = camera(10.0 + 3.0 * i as f64);
        merge_patch(&mut expected, &patch);
        c.send(&json!({ "type": "scene", "scene": patch })).await;
    }
    // hello was scene version 1; the 50 updates make it 51.
    let frames = c.frames_until_still(51).await;
    assert!(frames.len() < 15, "50 updates gave {} frames; they should coalesce", frames.len());
    let last = frames.last().unwrap();
    assert_eq!(last.scene_seq(), 51);
    let algorithm = ready["algorithm"].as_str().unwrap();
    let want = rest_png(srv.addr, &expected, algorithm, 96, 64).await;
    assert_same_image(&last.decode(), &want, "the last frame shows the last scene");
    let first_scene = rest_png(srv.addr, &ready["scene"], algorithm, 96, 64).await;
    assert_ne!(want, first_scene, "the burst moved the camera");
    // Nothing else is on its way: no further frames without new input.
    match c.next_within(Duration::from_millis(400)).await {
        None | Some(Event::Text(_)) => {}
        Some(e) => panic!("unexpected message after the still: {e:?}"),
    }
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn gpu_service_ws_still_is_lossless_and_equals_rest_render() {
    let mut cfg = test_config();
    cfg.still_delay_ms = 60_000; // only the explicit `still` makes a still
    let srv = TestServer::start_gpu(cfg).await;
    let mut c = WsClient::connect(&srv.ws_url()).await;
    let ready = c
        .hello(
            json!({ "type": "hello", "volume": "demo", "width": 80, "height": 60, "algorithm": "standard" }),
        )
        .await;
    c.frames_until_still(1).await;
    let patch =
        json!({ "camera": { "fov_y_deg": 20.0, "elevation_deg": -10.0 }, "background": [0.1, 0.2, 0.3] });
    c.send(&json!({ "type": "scene", "scene": patch })).await;
    let f = c.next_frame().await;
    assert!(!f.still() && f.scene_seq() == 2, "an interactive frame of the update: {}", f.header);
    c.send(&json!({ "type": "still" })).await;
    let still = c.frames_until_still(2).await.pop().unwrap();
    assert_eq!(still.header["format"], "png");
    let mut scene = ready["scene"].clone();
    merge_patch(&mut scene, &patch);
    let rest = rest_png(srv.addr, &scene, "standard", 80, 60).await;
    assert_same_image(&still.decode(), &rest, "still == POST /api/render of the same scene");
    let m = get(srv.addr, "/metrics", None).await.text();
    assert!(m.contains("mmvi_frames_total{kind=\"still\"} 2"), "{m}");
    assert!(m.contains("mmvi_frames_total{kind=\"rest\"} 1"), "{m}");
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn gpu_service_ws_eight_concurrent_sessions_all_receive_frames() {
    let srv = TestServer::start_gpu(test_config()).await;
    let url = srv.ws_url();
    let tasks: Vec<_> = (0..8)
        .map(|i| {
            let url = url.clone();
            tokio::spawn(async move {
                let mut c = WsClient::connect(&url).await;
                c.hello(json!({ "type": "hello", "volume": "demo", "width": 48, "height": 48 })).await;
                let first = c.frames_until_still(1).await.pop().unwrap().decode();
                c.send(&json!({ "type": "scene", "scene": camera(i as f64 * 40.0) })).await;
                let last = c.frames_until_still(2).await.pop().unwrap().decode();
                (first, last, i)
            })
        })
        .collect();
    for t in tasks {
        let (first, last, i) =
            tokio::time::timeout(WAIT, t).await.expect("session in time").expect("session task");
        assert_eq!(first.width(), 48);
        assert_eq!(last.width(), 48);
        if i != 0 {
            assert_ne!(first, last, "session {i}: its camera moved");
        }
    }
    let m = get(srv.addr, "/metrics", None).await.text();
    assert!(m.contains("mmvi_sessions_total 8"), "{m}");
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn gpu_service_ws_a_client_that_never_reads_does_not_stall_the_others() {
    let srv = TestServer::start_gpu(test_config()).await;
    // The slow client: hello, then a stream of updates, never reading. (Sizes are small:
    // lavapipe on a shared CPU renders a few thousand pixels per second.)
    let (mut slow, _) = tokio_tungstenite::connect_async(srv.ws_url()).await.unwrap();
    let hello = json!({ "type": "hello", "volume": "demo", "width": 96, "height": 96 });
    slow.send(Message::Text(hello.to_string().into())).await.unwrap();
    let spam = tokio::spawn(async move {
        for i in 0..400 {
            let m = json!({ "type": "scene", "scene": camera((i % 90) as f64 * 4.0) });
            if slow.send(Message::Text(m.to_string().into())).await.is_err() {
                break;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        slow // keep the socket open, unread
    });
    // Two well-behaved clients keep getting their frames, promptly, while it spams.
    let mut worst = Duration::ZERO;
    let mut clients = Vec::new();
    for _ in 0..2 {
        let mut c = WsClient::connect(&srv.ws_url()).await;
        c.hello(json!({ "type": "hello", "volume": "demo", "width": 32, "height": 32 })).await;
        c.next_frame().await;
        clients.push(c);
    }
    for round in 0..5u64 {
        for c in clients.iter_mut() {
            let t0 = Instant::now();
            c.send(&json!({ "type": "scene", "scene": camera(round as f64 * 20.0) })).await;
            c.send(&json!({ "type": "still" })).await;
            c.frames_until_still(round + 2).await;
            worst = worst.max(t0.elapsed());
        }
    }
    assert!(worst < Duration::from_secs(30), "a still took {worst:?} while another client did not read");
    // The render queue never piles up behind the slow client.
    assert!(srv.state().render.queue_depth() <= 3);
    let slow = tokio::time::timeout(WAIT, spam).await.unwrap().unwrap();
    drop(slow);
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn service_ws_a_client_that_never_reads_gets_no_more_renders() {
    // Large, noisy frames from the CPU backend fill the socket buffers quickly; the client's
    // receive buffer is kept small so that happens after a few frames.
    let srv = TestServer::start_test_backend(test_config(), Duration::from_millis(5)).await;
    let sock = tokio::net::TcpSocket::new_v4().unwrap();
    sock.set_recv_buffer_size(4096).unwrap();
    let stream = sock.connect(srv.addr).await.unwrap();
    let (mut slow, _) = tokio_tungstenite::client_async(srv.ws_url(), stream).await.unwrap();
    let hello = json!({ "type": "hello", "volume": "demo", "width": 1024, "height": 1024 });
    slow.send(Message::Text(hello.to_string().into())).await.unwrap();
    let spam = tokio::spawn(async move {
        // Each `still` asks for a full-size PNG (megabytes of noisy pixels).
        for _ in 0..150 {
            let m = json!({ "type": "still" });
            if slow.send(Message::Text(m.to_string().into())).await.is_err() {
                break;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        slow
    });
    let mut good = WsClient::connect(&srv.ws_url()).await;
    good.hello(json!({ "type": "hello", "volume": "demo", "width": 64, "height": 64 })).await;
    let mut received = good.frames_until_still(1).await.len() as u64;
    let m = srv.state().metrics.clone();
    let rendered = || {
        m.frames_interactive_total.load(std::sync::atomic::Ordering::Relaxed)
            + m.frames_still_total.load(std::sync::atomic::Ordering::Relaxed)
    };
    let mut mid = 0;
    for round in 0..10u64 {
        if round == 5 {
            mid = rendered() - received;
        }
        let t0 = Instant::now();
        good.send(&json!({ "type": "scene", "scene": { "camera": { "fov_y_deg": 30.0 + round as f64 } } }))
            .await;
        good.send(&json!({ "type": "still" })).await;
        received += good.frames_until_still(round + 2).await.len() as u64;
        assert!(t0.elapsed() < Duration::from_secs(10), "the reading client was held up: {:?}", t0.elapsed());
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    let end = rendered() - received;
    // Updates keep coming for 3 s, but once its socket is full (a few frames) the server
    // renders nothing more for the client that does not read.
    assert!(
        end <= mid + 1,
        "frames for the non-reading client kept coming: {mid} at mid-test, {end} at the end"
    );
    assert!(end < 60, "{end} frames were made for a client that reads nothing");
    let slow = tokio::time::timeout(WAIT, spam).await.unwrap().unwrap();
    drop(slow);
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn gpu_service_ws_bad_input_gets_error_messages_and_the_session_stays_alive() {
    let mut cfg = test_config();
    cfg.max_message_bytes = 4096;
    let srv = TestServer::start_gpu(cfg).await;
    let mut c = WsClient::connect(&srv.ws_url()).await;

    // Before hello.
    c.send(&json!({ "type": "scene", "scene": {} })).await;
    assert_eq!(c.expect_error().await["code"], "hello_required");
    // A missing volume: error, session alive, hello again works.
    c.send(&json!({ "type": "hello", "volume": "nope" })).await;
    assert_eq!(c.expect_error().await["code"], "volume_not_found");
    c.send(&json!({ "type": "hello", "volume": "../etc/passwd" })).await;
    assert_eq!(c.expect_error().await["code"], "volume_not_found");
    c.send(&json!({ "type": "hello", "volume": "demo", "width": 100000, "height": 100000 })).await;
    assert_eq!(c.expect_error().await["code"], "frame_too_large");
    c.hello(json!({ "type": "hello", "volume": "demo", "width": 32, "height": 32 })).await;
    c.next_frame().await;

    let cases: Vec<(&str, String)> = vec![
        ("bad_json", "{not json".into()),
        ("bad_json", r#"{"type":"scene","scene":{"camera":{"fov_y_deg":NaN}}}"#.into()),
        ("bad_json", r#"{"type":"scene","scene":{"camera":{"fov_y_deg":1e999}}}"#.into()),
        ("bad_request", r#"[1,2,3]"#.into()),
        ("bad_request", r#"{"kind":"scene"}"#.into()),
        ("unknown_type", r#"{"type":"teleport"}"#.into()),
        ("invalid", r#"{"type":"scene","scene":{"camera":{"fov_y_deg":500}}}"#.into()),
        ("invalid", r#"{"type":"scene","scene":{"camera":{"distance":0}}}"#.into()),
        ("invalid", r#"{"type":"scene","scene":{"camera":{"azimuth_deg":"here"}}}"#.into()),
        ("invalid", r#"{"type":"scene","scene":{"lights":[{"type":"laser"}]}}"#.into()),
        ("invalid", r#"{"type":"scene","scene":{"lights":[{"type":"point","intensity":-1}]}}"#.into()),
        ("invalid", r#"{"type":"scene","scene":{"background":[0,0,2]}}"#.into()),
        ("invalid", r#"{"type":"scene","scene":{"quality":{"layers":8}}}"#.into()),
        ("invalid", r#"{"type":"scene","scene":{"quality":{"step_voxels":0}}}"#.into()),
        ("invalid", r#"{"type":"scene","scene":{"transfer_functions":{"nope":{"points":[[0,1,1,1,1]]}}}}"#.into()),
        ("invalid", r#"{"type":"scene","scene":{"transfer_functions":{"CT":{"points":[[0.5,1,1,1,1],[0.2,1,1,1,1]]}}}}"#.into()),
        ("invalid", r#"{"type":"scene","scene":{"warp":9}}"#.into()),
        ("invalid", r#"{"type":"scene","scene":7}"#.into()),
        ("invalid", r#"{"type":"scene"}"#.into()),
        ("invalid", r#"{"type":"scene","scene":{},"algorithm":"magic"}"#.into()),
        ("frame_too_large", r#"{"type":"resize","width":100000,"height":100000}"#.into()),
        ("invalid", r#"{"type":"resize","width":0,"height":10}"#.into()),
        ("invalid", r#"{"type":"resize","width":-5,"height":10}"#.into()),
        ("invalid", r#"{"type":"resize","width":10.5,"height":10}"#.into()),
        ("invalid", r#"{"type":"resize","width":"wide","height":10}"#.into()),
        ("invalid", r#"{"type":"resize"}"#.into()),
        ("message_too_large", format!(r#"{{"type":"scene","scene":{{"pad":"{}"}}}}"#, "x".repeat(5000))),
    ];
    for (code, text) in &cases {
        c.send_text(text).await;
        let e = c.expect_error().await;
        assert_eq!(e["code"], *code, "for {}: {e}", &text[..text.len().min(80)]);
        assert!(e["message"].as_str().is_some_and(|m| !m.is_empty()));
    }
    c.ws.send(Message::Binary(vec![1, 2, 3].into())).await.unwrap();
    assert_eq!(c.expect_error().await["code"], "unexpected_binary");

    // Still alive, and the scene was not changed by any of the bad messages.
    c.send(&json!({ "type": "still" })).await;
    let f = c.frames_until_still(1).await.pop().unwrap();
    assert_eq!(f.scene_seq(), 1, "no bad message changed the scene");
    assert_eq!((f.decode().width(), f.decode().height()), (32, 32));
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn service_ws_rate_limit_drops_messages_with_an_error_and_keeps_the_session() {
    let mut cfg = test_config();
    cfg.max_messages_per_sec = 5.0;
    cfg.message_burst = 10;
    let srv = TestServer::start_test_backend(cfg, Duration::from_millis(1)).await;
    let mut c = WsClient::connect(&srv.ws_url()).await;
    c.hello(json!({ "type": "hello", "volume": "demo", "width": 16, "height": 16 })).await;
    for i in 0..30 {
        c.send(&json!({ "type": "scene", "scene": camera(i as f64) })).await;
    }
    assert_eq!(c.expect_error().await["code"], "rate_limited");
    tokio::time::sleep(Duration::from_millis(1200)).await;
    c.send(&json!({ "type": "still" })).await;
    let f = c.frames_until_still(2).await.pop().unwrap();
    assert!(f.scene_seq() < 31, "some updates were dropped: seq {}", f.scene_seq());
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn service_ws_session_limit_is_503_and_shutdown_closes_sessions() {
    let mut cfg = test_config();
    cfg.max_sessions = 2;
    let srv = TestServer::start_test_backend(cfg, Duration::from_millis(1)).await;
    let mut a = WsClient::connect(&srv.ws_url()).await;
    let mut b = WsClient::connect(&srv.ws_url()).await;
    a.hello(json!({ "type": "hello", "volume": "demo", "width": 16, "height": 16 })).await;
    b.hello(json!({ "type": "hello", "volume": "demo", "width": 16, "height": 16 })).await;
    match tokio_tungstenite::connect_async(srv.ws_url()).await {
        Err(tokio_tungstenite::tungstenite::Error::Http(resp)) => {
            assert_eq!(resp.status().as_u16(), 503);
            let body: Value = serde_json::from_slice(resp.body().as_deref().unwrap_or_default()).unwrap();
            assert_eq!(body["error"]["code"], "overloaded");
        }
        other => panic!("third session should be refused with 503, got {other:?}"),
    }
    // Closing one frees a place.
    a.ws.close(None).await.unwrap();
    drop(a);
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut c = loop {
        match tokio_tungstenite::connect_async(srv.ws_url()).await {
            Ok((ws, _)) => break WsClient { ws },
            Err(_) if Instant::now() < deadline => tokio::time::sleep(Duration::from_millis(50)).await,
            Err(e) => panic!("a place should have freed up: {e}"),
        }
    };
    c.hello(json!({ "type": "hello", "volume": "demo", "width": 16, "height": 16 })).await;
    // Shutdown tells open sessions with a close frame (1001 going away).
    let shutdown = tokio::spawn(srv.shutdown());
    let mut codes = Vec::new();
    for client in [&mut b, &mut c] {
        loop {
            if let Event::Closed(code) = client.next().await {
                codes.push(code);
                break;
            }
        }
    }
    assert!(codes.iter().all(|c| *c == Some(1001)), "{codes:?}");
    tokio::time::timeout(WAIT, shutdown).await.unwrap().unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn service_ws_unknown_protocol_version_is_refused() {
    let srv = TestServer::start_test_backend(test_config(), Duration::from_millis(1)).await;
    let mut c = WsClient::connect(&srv.ws_url()).await;
    c.send(&json!({ "type": "hello", "volume": "demo", "protocol": 99 })).await;
    assert_eq!(c.expect_error().await["code"], "unsupported_protocol");
    loop {
        if let Event::Closed(code) = c.next().await {
            assert_eq!(code, Some(1002));
            break;
        }
    }
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn service_ws_a_scene_message_may_change_only_the_algorithm() {
    let srv = TestServer::start_test_backend(test_config(), Duration::from_millis(1)).await;
    let mut c = WsClient::connect(&srv.ws_url()).await;
    let ready = c.hello(json!({ "type": "hello", "volume": "demo", "width": 32, "height": 32 })).await;
    assert_eq!(ready["algorithm"], "deferred");
    let a = c.frames_until_still(1).await.pop().unwrap().decode();
    c.send(&json!({ "type": "scene", "algorithm": "standard" })).await;
    let b = c.frames_until_still(2).await.pop().unwrap().decode();
    assert_ne!(a, b, "the test backend's picture depends on the algorithm");
    srv.shutdown().await;
}

/// Reads until the still showing scene version `seq` or later and the `stats` message of that
/// same frame have both arrived (the stats may come before or after the frame).
async fn still_and_stats(c: &mut WsClient, seq: u64) -> (Frame, Value) {
    let mut still: Option<Frame> = None;
    let mut stats: Vec<Value> = Vec::new();
    loop {
        if let Some(f) = &still
            && let Some(s) = stats.iter().find(|s| s["frame"] == f.header["frame"])
        {
            return (still.take().unwrap(), s.clone());
        }
        match c.next().await {
            Event::Frame(f) if f.still() && f.scene_seq() >= seq => still = Some(f),
            Event::Frame(_) => {}
            Event::Text(v) if v["type"] == "stats" => stats.push(v),
            Event::Text(v) if v["type"] == "error" => panic!("error while waiting for a still: {v}"),
            Event::Text(_) => {}
            Event::Closed(code) => panic!("closed ({code:?}) while waiting for a still"),
        }
    }
}

/// The deferred figures of a `stats` message, checked for a frame of `w`×`h` with `layers`
/// visibility nodes and one light on the clustered representation.
fn check_deferred_stats(stats: &Value, w: u64, h: u64, layers: u64, entry_points: &str) {
    assert_eq!(stats["algorithm"], "deferred", "{stats}");
    let r = &stats["renderer"];
    assert_eq!(r["algorithm"], "deferred", "the renderer's own stats name it: {r}");
    let d = &r["deferred"];
    assert!(d.is_object(), "the deferred renderer's figures ride along: {r}");
    assert_eq!(d["source"], "clustered", "the demo is drawn from its clusters, not the raw modalities: {d}");
    assert_eq!(d["layers"], layers);
    assert_eq!(d["entry_points"], entry_points);
    let n = |k: &str| d[k].as_u64().unwrap_or_else(|| panic!("`{k}` is a count: {d}"));
    let side = n("light_image_side");
    assert!(side >= w.max(h), "the light image (oversampling 2 by default) is at least the frame: {side}");
    assert!(n("light_rays_cast") > 0, "the phantom is lit: {d}");
    assert_eq!(
        n("light_rays_cast") + n("light_rays_skipped"),
        side * side,
        "every light texel is cast or skipped"
    );
    assert!(n("light_rays_skipped") > 0, "texels outside the visible band cast no ray (Observation 2): {d}");
    assert!(n("visibility_samples") > 0 && n("band_samples") > 0 && n("splats") > 0, "{d}");
    assert_eq!(n("visibility_bytes"), w * h * layers * 8, "W×H×L×8 bytes of visibility");
    assert!(n("frame_gpu_bytes") >= n("visibility_bytes"));
    let passes: Vec<&str> =
        d["passes"].as_array().unwrap().iter().map(|p| p["pass"].as_str().unwrap()).collect();
    for p in ["visibility", "entry[0]", "light[0]", "resolve"] {
        assert!(passes.contains(&p), "pass `{p}` is timed: {passes:?}");
    }
    assert!(d["passes"].as_array().unwrap().iter().all(|p| p["ms"].as_f64().is_some_and(|ms| ms >= 0.0)));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn gpu_service_ws_default_is_deferred_on_the_clustered_demo_and_stats_carry_its_counters() {
    let srv = TestServer::start_gpu(test_config()).await;
    let mut c = WsClient::connect(&srv.ws_url()).await;
    let ready = c.hello(json!({ "type": "hello", "volume": "demo", "width": 48, "height": 40 })).await;
    assert_eq!(ready["algorithm"], "deferred", "a hello without `algorithm` gets the paper's method");
    assert_eq!(ready["algorithms"], json!(["deferred", "standard", "reference"]));
    // 32³ voxels, one cluster per 128 voxels, at least 256.
    let k = ready["volume"]["clusters"].as_u64().expect("the demo is clustered on load");
    assert!((2..=256).contains(&k), "{k} clusters");
    let nae = ready["volume"]["cluster_nae"].as_f64().expect("the on-the-fly transform's error");
    assert!(nae > 0.0 && nae < 0.05, "NAE {nae}");

    let (still, stats) = still_and_stats(&mut c, 1).await;
    assert_eq!(still.header["algorithm"], "deferred", "the frame header names the algorithm");
    assert_eq!((still.decode().width(), still.decode().height()), (48, 40));
    check_deferred_stats(&stats, 48, 40, 31, "exact");

    // The quality fields reach the deferred renderer; a scene message without `algorithm`
    // keeps rendering with deferred.
    c.send(&json!({ "type": "scene", "scene": { "quality": { "layers": 7, "entry_points": "paper" } } }))
        .await;
    let (still, stats) = still_and_stats(&mut c, 2).await;
    assert_eq!(still.header["algorithm"], "deferred");
    check_deferred_stats(&stats, 48, 40, 7, "paper");

    // Standard has none of the deferred figures.
    c.send(&json!({ "type": "scene", "algorithm": "standard" })).await;
    let (still, stats) = still_and_stats(&mut c, 3).await;
    assert_eq!(still.header["algorithm"], "standard");
    assert_eq!(stats["renderer"]["algorithm"], "standard");
    assert!(stats["renderer"].get("deferred").is_none(), "{}", stats["renderer"]);
    srv.shutdown().await;
}
