//! Hostile clients against a real server (CPU test backend): cross-site pages and DNS
//! rebinding (#15 item 2), connections that hold session slots without a token or vanish
//! (item 4), slow and half-open connections (item 5), one token taking the render thread with
//! many frames (item 6, per-token frame quotas). Every wait is on an event (a close, an
//! answer, a counter reaching a value) with a generous bound, never a sleep.

use std::net::SocketAddr;
use std::time::Duration;

use futures_util::StreamExt;
use mmvi::service::config::ServiceConfig;
use mmvi_tests::service::*;
use serde_json::json;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;

const TOKEN: &str = "viewer-token-0123456789abcdef";

async fn server(edit: impl FnOnce(&mut ServiceConfig)) -> TestServer {
    let mut cfg = test_config();
    edit(&mut cfg);
    TestServer::start_test_backend(cfg, Duration::from_millis(1)).await
}

fn tokens_file(dir: &std::path::Path) -> std::path::PathBuf {
    let p = dir.join("tokens.toml");
    std::fs::write(&p, format!("[[tokens]]\nname = \"v\"\ntoken = \"{TOKEN}\"\nrole = \"viewer\"\n"))
        .unwrap();
    p
}

/// A raw HTTP/1.1 request with exactly these headers (the `Host` one included); the status.
async fn raw_status(addr: SocketAddr, head: &str) -> u16 {
    let fut = async {
        let mut s = TcpStream::connect(addr).await.expect("connect");
        s.write_all(head.as_bytes()).await.expect("send");
        let mut raw = Vec::new();
        s.read_to_end(&mut raw).await.expect("read");
        let text = String::from_utf8_lossy(&raw);
        text.split(' ').nth(1).and_then(|c| c.parse().ok()).unwrap_or(0)
    };
    tokio::time::timeout(WAIT, fut).await.expect("answer in time")
}

/// Opens a WebSocket with an `Origin` header: Ok on 101, the HTTP status otherwise.
async fn ws_with_origin(srv: &TestServer, origin: &str) -> Result<WsClient, u16> {
    let mut req = srv.ws_url().into_client_request().unwrap();
    req.headers_mut().insert("Origin", origin.parse().unwrap());
    match tokio::time::timeout(WAIT, tokio_tungstenite::connect_async(req)).await.expect("in time") {
        Ok((ws, _)) => Ok(WsClient { ws }),
        Err(tokio_tungstenite::tungstenite::Error::Http(r)) => Err(r.status().as_u16()),
        Err(e) => panic!("unexpected WebSocket error: {e}"),
    }
}

/// Waits until `/api/health` reports `n` sessions.
async fn wait_sessions(addr: SocketAddr, n: u64) {
    let deadline = tokio::time::Instant::now() + WAIT;
    loop {
        let h = get(addr, "/api/health", None).await.json();
        if h["sessions"].as_u64() == Some(n) {
            return;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "sessions stayed {} (waiting for {n})",
            h["sessions"]
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_websocket_from_a_foreign_origin_is_refused() {
    let srv = server(|c| c.allowed_origins = vec!["https://viewer.lab.example".into()]).await;
    assert_eq!(ws_with_origin(&srv, "http://evil.example").await.err(), Some(403), "a foreign page");
    assert_eq!(ws_with_origin(&srv, "null").await.err(), Some(403), "a sandboxed frame");
    // The server's own page and a listed origin are accepted, and get frames.
    for origin in [format!("http://{}", srv.addr), "https://viewer.lab.example".to_string()] {
        let mut c = ws_with_origin(&srv, &origin).await.unwrap_or_else(|s| panic!("{origin}: {s}"));
        c.hello(json!({"type": "hello", "volume": "demo", "width": 32, "height": 32})).await;
        c.next_frame().await;
    }
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_state_changing_requests_from_a_foreign_origin_and_rebound_hosts_are_refused() {
    let srv = server(|_| {}).await;
    let a = srv.addr;
    let body = r#"{"volume":"demo","width":16,"height":16}"#;
    let post = |host: &str, origin: Option<&str>| {
        let o = origin.map(|o| format!("Origin: {o}\r\n")).unwrap_or_default();
        format!(
            "POST /api/render HTTP/1.1\r\nHost: {host}\r\n{o}Content-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
            body.len()
        )
    };
    let own = a.to_string();
    assert_eq!(raw_status(a, &post(&own, Some("http://evil.example"))).await, 403, "cross-site POST");
    let del = format!(
        "DELETE /api/volumes/demo HTTP/1.1\r\nHost: {own}\r\nOrigin: http://evil.example\r\nConnection: close\r\n\r\n"
    );
    assert_eq!(raw_status(a, &del).await, 403, "cross-site DELETE");
    // DNS rebinding: the page's own name in Host, so same-origin to the browser.
    let rebound = format!("evil.example:{}", a.port());
    let o = format!("http://{rebound}");
    assert_eq!(raw_status(a, &post(&rebound, Some(&o))).await, 421, "rebound POST");
    let g = format!("GET /api/volumes HTTP/1.1\r\nHost: {rebound}\r\nConnection: close\r\n\r\n");
    assert_eq!(raw_status(a, &g).await, 421, "rebound GET reads nothing");
    // The server's own page, plain clients (no Origin) and localhost still work.
    assert_eq!(raw_status(a, &post(&own, Some(&format!("http://{own}")))).await, 200);
    assert_eq!(raw_status(a, &post(&own, None)).await, 200);
    assert_eq!(raw_status(a, &post(&format!("localhost:{}", a.port()), None)).await, 200);
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_connections_without_a_token_hold_no_session_slot() {
    let tmp = tempfile::tempdir().unwrap();
    let srv = server(|c| {
        c.tokens_file = Some(tokens_file(tmp.path()));
        c.max_sessions = 1;
        c.hello_timeout_secs = 1;
    })
    .await;
    // Three connections without a token that never say hello.
    let mut idle = Vec::new();
    for _ in 0..3 {
        idle.push(WsClient::connect(&srv.ws_url()).await);
    }
    // The one slot is still free for a client with a token.
    let mut c = WsClient::connect(&srv.ws_url()).await;
    c.hello(json!({"type": "hello", "token": TOKEN, "volume": "demo", "width": 16, "height": 16})).await;
    c.next_frame().await;
    // The idle ones are told and closed at the hello timeout.
    for mut i in idle {
        let e = i.expect_error().await;
        assert_eq!(e["code"], "hello_timeout", "{e}");
        loop {
            match i.next().await {
                Event::Closed(code) => {
                    assert_eq!(code, Some(1008));
                    break;
                }
                _ => continue,
            }
        }
    }
    // A second authenticated client finds the one slot taken: told so, and closed.
    let mut d = WsClient::connect(&srv.ws_url()).await;
    d.send(&json!({"type": "hello", "token": TOKEN, "volume": "demo"})).await;
    assert_eq!(d.expect_error().await["code"], "overloaded");
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_vanished_peer_is_dropped_after_unanswered_pings() {
    let srv = server(|c| c.ping_interval_secs = 1).await;
    let mut c = WsClient::connect(&srv.ws_url()).await;
    c.hello(json!({"type": "hello", "volume": "demo", "width": 16, "height": 16})).await;
    wait_sessions(srv.addr, 1).await;
    // From here the client reads nothing, so it answers no ping: a peer that has gone.
    wait_sessions(srv.addr, 0).await;
    let m = get(srv.addr, "/metrics", None).await.text();
    assert!(m.contains("mmvi_ws_dead_peers_total 1"), "{m}");
    // A live client that reads (and so answers pings) keeps its session past several pings.
    let mut live = WsClient::connect(&srv.ws_url()).await;
    live.hello(json!({"type": "hello", "volume": "demo", "width": 16, "height": 16})).await;
    let mut pings = 0;
    while pings < 3 {
        match live.ws.next().await {
            Some(Ok(tokio_tungstenite::tungstenite::Message::Ping(_))) => pings += 1,
            Some(Ok(_)) => {}
            other => panic!("live client closed: {other:?}"),
        }
    }
    wait_sessions(srv.addr, 1).await;
    drop(c);
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_half_open_connections_time_out_and_are_capped() {
    let srv = server(|c| {
        c.header_read_timeout_secs = 1;
        c.max_connections = 1;
    })
    .await;
    let a = srv.addr;
    // A: a request head that never ends.
    let mut slow = TcpStream::connect(a).await.unwrap();
    slow.write_all(b"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1\r\n").await.unwrap();
    // B: a complete request. With the cap of one connection it is only accepted once the
    // server has closed A at its header-read timeout.
    let b = tokio::spawn(async move { get(a, "/api/health", None).await });
    let mut sink = Vec::new();
    let n = tokio::time::timeout(WAIT, slow.read_to_end(&mut sink)).await.expect("A is closed by the server");
    n.expect("read A");
    let text = String::from_utf8_lossy(&sink);
    assert!(text.is_empty() || text.starts_with("HTTP/1.1 408"), "A gets 408 or nothing: {text}");
    let r = tokio::time::timeout(WAIT, b).await.expect("B answered").unwrap();
    assert_eq!(r.status, 200, "{}", r.text());
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_frames_over_the_cost_budget_are_refused() {
    let srv = server(|c| c.max_frame_cost = 1e9).await;
    let costly =
        json!({"volume": "demo", "width": 4096, "height": 4096, "scene": {"quality": {"step_voxels": 0.05}}});
    let r = post_json(srv.addr, "/api/render", None, &costly).await;
    assert_eq!(r.status, 400, "{}", r.text());
    assert!(r.text().contains("max_frame_cost"), "{}", r.text());
    let ok = json!({"volume": "demo", "width": 64, "height": 64});
    assert_eq!(post_json(srv.addr, "/api/render", None, &ok).await.status, 200);
    // Over the WebSocket: a costly hello, resize or scene is an error and changes nothing.
    let mut c = WsClient::connect(&srv.ws_url()).await;
    c.send(&json!({"type": "hello", "volume": "demo", "width": 4096, "height": 4096, "scene": {"quality": {"step_voxels": 0.05}}}))
        .await;
    let e = c.expect_error().await;
    assert!(e["message"].as_str().unwrap().contains("max_frame_cost"), "{e}");
    c.hello(json!({"type": "hello", "volume": "demo", "width": 64, "height": 64})).await;
    c.send(&json!({"type": "scene", "scene": {"quality": {"step_voxels": 0.05}}})).await;
    c.send(&json!({"type": "resize", "width": 4096, "height": 4096})).await;
    let e = c.expect_error().await;
    assert!(e["message"].as_str().unwrap().contains("max_frame_cost") || e["code"] == "invalid", "{e}");
    srv.shutdown().await;
}

/// The test backend, except that reading its GPU bytes after its first frame panics: the
/// render thread calls that outside the renderer's own panic guard, so the thread dies.
struct DiesAfterOneFrame {
    inner: Box<dyn mmvi::service::backend::RenderBackend>,
    rendered: bool,
}

impl mmvi::service::backend::RenderBackend for DiesAfterOneFrame {
    fn info(&self) -> mmvi::service::backend::BackendInfo {
        self.inner.info()
    }
    fn scene_model(&self) -> std::sync::Arc<dyn mmvi::service::backend::SceneModel> {
        self.inner.scene_model()
    }
    fn estimate_upload_bytes(&self, v: &mmvi::service::volumes::VolumeData) -> u64 {
        self.inner.estimate_upload_bytes(v)
    }
    fn upload(
        &mut self,
        v: &mmvi::service::volumes::VolumeData,
    ) -> Result<u64, mmvi::service::backend::BackendError> {
        self.inner.upload(v)
    }
    fn evict(&mut self, key: mmvi::service::volumes::VolumeKey) {
        self.inner.evict(key)
    }
    fn render(
        &mut self,
        key: mmvi::service::volumes::VolumeKey,
        scene: &serde_json::Value,
        algorithm: &str,
        width: u32,
        height: u32,
        cancel: &mmvi::render::CancelToken,
    ) -> Result<mmvi::service::backend::RenderOutput, mmvi::service::backend::BackendError> {
        self.rendered = true;
        self.inner.render(key, scene, algorithm, width, height, cancel)
    }
    fn gpu_bytes(&self) -> u64 {
        assert!(!self.rendered, "simulated: the render thread dies");
        self.inner.gpu_bytes()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_health_reports_a_dead_render_thread() {
    let mut cfg = test_config();
    cfg.request_timeout_secs = 5;
    let inner = mmvi::service::backend::TestBackend::factory(Duration::from_millis(1));
    let backend: mmvi::service::backend::BackendFactory = Box::new(move || {
        Ok(Box::new(DiesAfterOneFrame { inner: inner()?, rendered: false })
            as Box<dyn mmvi::service::backend::RenderBackend>)
    });
    let srv =
        TestServer::start_with(cfg, mmvi::service::Options { backend: Some(backend), ..Default::default() })
            .await;
    let h = get(srv.addr, "/api/health", None).await;
    assert_eq!((h.status, h.json()["status"].clone()), (200, json!("ok")), "{}", h.text());
    // The frame that kills the thread: answered with an error, not a hang.
    let body = json!({"volume": "demo", "width": 8, "height": 8});
    let r = post_json(srv.addr, "/api/render", None, &body).await;
    assert_ne!(r.status, 200, "{}", r.text());
    // The answer can come while the thread is still unwinding: wait for it to have ended.
    let deadline = std::time::Instant::now() + WAIT;
    let h = loop {
        let h = get(srv.addr, "/api/health", None).await;
        if h.status != 200 || std::time::Instant::now() > deadline {
            break h;
        }
        tokio::task::yield_now().await;
    };
    assert_eq!(h.status, 503, "{}", h.text());
    assert_eq!(h.json()["status"], "render_thread_stopped", "{}", h.text());
    // Later renders are refused too (nothing serves them), and the server still answers.
    let r = post_json(srv.addr, "/api/render", None, &body).await;
    assert!(r.status >= 500, "{}", r.text());
    assert_eq!(get(srv.addr, "/api/volumes", None).await.status, 200);
    srv.shutdown().await;
}

/// The estimated cost of a `width` × `height` REST render of the demo with its default scene.
async fn demo_frame_cost(srv: &TestServer, width: u32, height: u32) -> f64 {
    use mmvi::service::frame_cost::{frame_cost, input_from_scene};
    let st = srv.state();
    let v = st.registry.get("demo").await.expect("demo");
    let scene = st.render.scene_model().default_scene(&v.meta);
    let algorithm = st.render.info().default_algorithm.clone();
    frame_cost(&input_from_scene(&scene, v.meta.dims, width, height, &algorithm))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_a_token_over_its_frame_quota_is_refused_while_others_are_served() {
    const TINY: &str = "tiny-quota-token-0123456789";
    const FREE: &str = "no-quota-token-0123456789";
    let cost = {
        let probe = server(|_| {}).await;
        let c = demo_frame_cost(&probe, 64, 64).await;
        probe.shutdown().await;
        c
    };
    // The server's default quota fits three 64² renders a minute; `free` has no quota (0).
    let tmp = tempfile::tempdir().unwrap();
    let tokens = tmp.path().join("tokens.toml");
    std::fs::write(
        &tokens,
        format!(
            "[[tokens]]\nname = \"tiny\"\ntoken = \"{TINY}\"\nrole = \"viewer\"\n\n\
             [[tokens]]\nname = \"free\"\ntoken = \"{FREE}\"\nrole = \"viewer\"\nframe_quota_per_minute = 0\n"
        ),
    )
    .unwrap();
    let srv = server(|c| {
        c.tokens_file = Some(tokens);
        c.frame_quota_per_minute = 3.5 * cost;
    })
    .await;
    let frame = json!({"volume": "demo", "width": 64, "height": 64});
    for i in 0..3 {
        let r = post_json(srv.addr, "/api/render", Some(TINY), &frame).await;
        assert_eq!(r.status, 200, "render {i}: {}", r.text());
    }
    let r = post_json(srv.addr, "/api/render", Some(TINY), &frame).await;
    assert_eq!((r.status, r.error_code().as_str()), (429, "quota"), "{}", r.text());
    assert!(r.json()["error"]["message"].as_str().unwrap().contains("frame quota"), "{}", r.text());
    let retry: u64 = r.header("retry-after").expect("Retry-After").parse().unwrap();
    assert!((1..=60).contains(&retry), "Retry-After {retry}");
    // Another token is served meanwhile, as often as it likes.
    for _ in 0..5 {
        assert_eq!(post_json(srv.addr, "/api/render", Some(FREE), &frame).await.status, 200);
    }
    let m = get(srv.addr, "/metrics", Some(FREE)).await.text();
    assert!(m.contains("mmvi_frame_quota_refusals_total{token=\"tiny\"} 1"), "{m}");
    assert!(!m.contains("token=\"free\""), "{m}");

    // Over the WebSocket the same token's frames count too: half a frame is left, so the
    // session may get a coarse preview or two, then a `quota` error and no still.
    let mut tiny = WsClient::connect(&srv.ws_url()).await;
    tiny.hello(json!({"type": "hello", "token": TINY, "volume": "demo", "width": 64, "height": 64})).await;
    let e = loop {
        match tiny.next().await {
            Event::Text(v) if v["type"] == "error" => break v,
            Event::Frame(f) => assert!(!f.still(), "a still over the quota was sent"),
            Event::Closed(c) => panic!("closed ({c:?}) while waiting for the quota error"),
            Event::Text(_) => {}
        }
    };
    assert_eq!(e["code"], "quota", "{e}");
    // A session of the other token gets its frames up to the still.
    let mut free = WsClient::connect(&srv.ws_url()).await;
    free.hello(json!({"type": "hello", "token": FREE, "volume": "demo", "width": 64, "height": 64})).await;
    let frames = free.frames_until_still(1).await;
    assert!(frames.last().unwrap().still());
    // The WebSocket refusal is counted with the REST one.
    let m = get(srv.addr, "/metrics", Some(FREE)).await.text();
    let refused: u64 = m
        .lines()
        .find_map(|l| l.strip_prefix("mmvi_frame_quota_refusals_total{token=\"tiny\"} "))
        .and_then(|v| v.parse().ok())
        .unwrap_or(0);
    assert!(refused >= 2, "{m}");
    srv.shutdown().await;
}
