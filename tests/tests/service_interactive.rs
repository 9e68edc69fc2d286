//! The interactive service (issue #12) over real sockets, with the CPU test backend made slow
//! on purpose (a cost per pixel, cancellable every 5 ms like the real renderer's slices):
//! budget adaptation, refinement, cancellation of outdated frames, priority of interactive
//! frames over others' refinements, shutdown and REST deadlines cutting renders in flight.
//!
//! Every wait is on an event (a frame, a message, a metric), bounded by the generous `WAIT`;
//! the only durations compared are orders of magnitude apart (a render that would take a
//! minute against one that is cut).

use std::time::{Duration, Instant};

use mmvi::service::Options;
use mmvi::service::backend::TestBackend;
use mmvi::service::config::ServiceConfig;
use mmvi_tests::service::*;
use serde_json::{Value, json};

/// A server whose frames cost `per_pixel` each pixel, on the 16³ volume `demo`.
async fn slow_server(config: ServiceConfig, per_pixel: Duration) -> TestServer {
    let options = Options {
        backend: Some(TestBackend::factory_with_pixel_cost(Duration::from_millis(1), per_pixel)),
        memory_volumes: vec![("demo".into(), tiny_volume("demo", 16))],
        ..Default::default()
    };
    TestServer::start_with(config, options).await
}

fn camera(azimuth_deg: f64) -> Value {
    json!({ "type": "scene", "scene": { "camera": { "azimuth_deg": azimuth_deg } } })
}

fn scale(f: &Frame) -> f64 {
    f.header["quality"]["scale"].as_f64().unwrap_or_else(|| panic!("quality.scale in {}", f.header))
}

async fn metric(srv: &TestServer, line_start: &str) -> u64 {
    let text = get(srv.addr, "/metrics", None).await.text();
    text.lines()
        .find(|l| l.starts_with(line_start))
        .and_then(|l| l.rsplit(' ').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("{line_start} in /metrics:\n{text}"))
}

/// Waits (bounded by `WAIT`) until a frame is being rendered.
async fn wait_busy(srv: &TestServer) {
    let t0 = Instant::now();
    while !srv.state().render.busy() {
        assert!(t0.elapsed() < WAIT, "nothing was rendered");
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

/// Waits (bounded by `WAIT`) until the metric line starting `line_start` reaches `at_least`.
async fn wait_metric(srv: &TestServer, line_start: &str, at_least: u64) {
    let t0 = Instant::now();
    loop {
        let v = metric(srv, line_start).await;
        if v >= at_least {
            return;
        }
        assert!(t0.elapsed() < WAIT, "{line_start} stayed at {v}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// A full 640×480 frame costs 3 s here; the budget (100 ms) makes interactive frames small,
/// and the same drag on a fast backend gets frames at `interactive_scale`.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn service_a_slow_renderer_gets_smaller_interactive_frames_than_a_fast_one() {
    let mut cfg = test_config();
    cfg.still_delay_ms = 60_000; // no refinement while this test drags
    let slow = slow_server(cfg.clone(), Duration::from_micros(10)).await;
    let fast = slow_server(cfg, Duration::ZERO).await;
    let mut scales = Vec::new();
    for srv in [&slow, &fast] {
        let mut c = WsClient::connect(&srv.ws_url()).await;
        c.hello(json!({ "type": "hello", "volume": "demo", "width": 640, "height": 480 })).await;
        let ready_preview = c.next_frame().await;
        assert_eq!(
            ready_preview.header["refining"], true,
            "the first frame is a preview: {}",
            ready_preview.header
        );
        // A drag: an update, wait for its frame, ten times; the model learns from each frame.
        let mut last = None;
        for i in 0..10 {
            c.send(&camera(10.0 * i as f64)).await;
            let seq = 2 + i as u64;
            loop {
                let f = c.next_frame().await;
                if f.scene_seq() >= seq && !f.still() && f.header["refining"] == false {
                    last = Some(f);
                    break;
                }
            }
        }
        let f = last.unwrap();
        let img = f.decode();
        let s = scale(&f);
        assert_eq!(img.width(), (640.0 * s).round() as u32, "{}", f.header);
        assert!(f.header["quality"]["budget_ms"].as_f64().unwrap() > 0.0);
        scales.push(s);
        drop(c);
    }
    let (slow_scale, fast_scale) = (scales[0], scales[1]);
    assert_eq!(fast_scale, 0.5, "a fast renderer draws interactive frames at interactive_scale");
    assert!(
        slow_scale <= 0.25,
        "3 s full frames and a 100 ms budget: interactive frames at 1/4 of the window or less, got {slow_scale}"
    );
    slow.shutdown().await;
    fast.shutdown().await;
}

/// A refinement in flight when the user moves again is stopped: no frame of the old scene
/// version is sent after the update, and the render thread is free for the new one at once.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn service_an_outdated_refinement_is_stopped_and_never_sent() {
    let mut cfg = test_config();
    cfg.still_delay_ms = 60_000;
    // 200 µs a pixel: the 800×600 still takes 96 s, the preview a few tens of ms.
    let srv = slow_server(cfg, Duration::from_micros(200)).await;
    let mut c = WsClient::connect(&srv.ws_url()).await;
    c.hello(json!({ "type": "hello", "volume": "demo", "width": 800, "height": 600 })).await;
    let preview = c.next_frame().await;
    assert_eq!(preview.header["refining"], true);
    // The refinement goes on: wait until its next step is being rendered (seconds long).
    wait_busy(&srv).await;
    c.send(&camera(90.0)).await;
    // It is stopped, and the next frame shows the update: nothing of version 1 comes.
    let f = c.next_frame().await;
    assert_eq!(f.scene_seq(), 2, "the frame after the update shows it: {}", f.header);
    assert!(!f.still());
    wait_metric(&srv, "mmvi_renders_stopped_total{reason=\"cancelled\"}", 1).await;
    srv.shutdown().await;
}

/// Session A's huge still does not hold up session B's interaction: B's interactive frames go
/// first (A's refinement is preempted and put back), and A still gets its still afterwards.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn service_interactive_frames_go_before_another_sessions_refinement() {
    let mut cfg = test_config();
    cfg.still_delay_ms = 60_000;
    // 20 µs a pixel: A's 700×700 still takes about 10 s; B's frames at 64×64 take < 100 ms.
    let srv = slow_server(cfg, Duration::from_micros(20)).await;
    let mut b = WsClient::connect(&srv.ws_url()).await;
    b.hello(json!({ "type": "hello", "volume": "demo", "width": 64, "height": 64 })).await;
    b.frames_until_still(1).await;
    let mut a = WsClient::connect(&srv.ws_url()).await;
    a.hello(json!({ "type": "hello", "volume": "demo", "width": 700, "height": 700 })).await;
    a.next_frame().await; // A's preview
    a.send(&json!({ "type": "still" })).await;
    // A's refinement (or still) is being rendered, nothing waits.
    loop {
        if srv.state().render.busy() && srv.state().render.queue_depth() == 0 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    // B drags while A's still is due: every B update gets its interactive frame promptly.
    let t0 = Instant::now();
    for i in 0..5u64 {
        b.send(&camera(20.0 * i as f64)).await;
        loop {
            let f = b.next_frame().await;
            if f.scene_seq() >= 2 + i {
                break;
            }
        }
    }
    let drag = t0.elapsed();
    assert!(drag < Duration::from_secs(8), "B's five frames took {drag:?}: they waited for A's still");
    wait_metric(&srv, "mmvi_renders_stopped_total{reason=\"preempted\"}", 1).await;
    // A still gets its full still once B is idle.
    let still = a.frames_until_still(1).await.pop().unwrap();
    assert_eq!(still.decode().width(), 700);
    srv.shutdown().await;
}

/// Shutdown with a one-minute still in flight stops it at its next slice.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn service_shutdown_cuts_a_render_in_flight() {
    let mut cfg = test_config();
    cfg.still_delay_ms = 60_000;
    let srv = slow_server(cfg, Duration::from_micros(100)).await;
    let mut c = WsClient::connect(&srv.ws_url()).await;
    c.hello(json!({ "type": "hello", "volume": "demo", "width": 1000, "height": 600 })).await;
    c.next_frame().await;
    c.send(&json!({ "type": "still" })).await; // 60 s of rendering
    // A REST render of the same cost is in flight or queued too.
    let addr = srv.addr;
    let rest = tokio::spawn(async move {
        post_json(addr, "/api/render", None, &json!({"volume": "demo", "width": 1000, "height": 600})).await
    });
    // Wait until a long render is in flight and the REST job waits behind it.
    loop {
        if srv.state().render.busy() && srv.state().render.queue_depth() >= 1 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let t0 = Instant::now();
    srv.shutdown().await;
    let took = t0.elapsed();
    assert!(took < Duration::from_secs(20), "shutdown took {took:?} with a 60 s render in flight");
    let r = tokio::time::timeout(WAIT, rest).await.expect("REST answered").expect("task");
    assert_eq!(r.status, 503, "{}", r.text());
}

/// A REST render past `request_timeout_secs` is answered `timeout` and its render is cut, so
/// the next request is served at once rather than after the long one.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn service_a_rest_render_past_its_timeout_is_cut_and_answered_timeout() {
    let mut cfg = test_config();
    cfg.request_timeout_secs = 1;
    // 1000×1000 at 60 µs a pixel: 60 s.
    let srv = slow_server(cfg, Duration::from_micros(60)).await;
    let r =
        post_json(srv.addr, "/api/render", None, &json!({"volume": "demo", "width": 1000, "height": 1000}))
            .await;
    assert_eq!(r.status, 503, "{}", r.text());
    assert_eq!(r.error_code(), "timeout");
    // The render thread is free again: a small render comes back.
    let t0 = Instant::now();
    let small =
        post_json(srv.addr, "/api/render", None, &json!({"volume": "demo", "width": 16, "height": 16})).await;
    assert_eq!(small.status, 200, "{}", small.text());
    assert!(t0.elapsed() < Duration::from_secs(30), "the timed-out render was not cut");
    wait_metric(&srv, "mmvi_renders_stopped_total{reason=\"cancelled\"}", 1).await;
    srv.shutdown().await;
}
