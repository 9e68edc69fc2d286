//! Helpers for the service tests: a server on 127.0.0.1 port 0, a tiny HTTP/1.1 client over a
//! tokio `TcpStream` (no HTTP client crate needed: requests are `Connection: close`, responses
//! are read to the end, chunked bodies decoded), multipart bodies, and a WebSocket client
//! (tokio-tungstenite) that splits frames into their JSON header and image bytes.
//!
//! Every wait has a timeout, so a broken server fails a test instead of hanging it.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use futures_util::{SinkExt, StreamExt};
use mmvi::service::config::ServiceConfig;
use mmvi::service::{AppState, Options, Server};
use mmvi::volume::{Channel, ReferenceGrid, ResampledVolume, VoxelType};
use serde_json::Value;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio_tungstenite::tungstenite::Message;

/// Generous bound for any single wait in these tests: a safety net for a hung server, never a
/// speed check. A 181 × 217 × 181 upload's first deferred render (pipelines, light volumes)
/// took over a minute on lavapipe with the 2 cores busy compiling, so this is 5 minutes.
pub const WAIT: Duration = Duration::from_secs(300);

/// A config for tests: loopback, port 0, short still delay, a 32³ demo phantom.
pub fn test_config() -> ServiceConfig {
    ServiceConfig {
        listen: "127.0.0.1:0".parse().expect("address"),
        still_delay_ms: 100,
        shutdown_grace_secs: 5,
        demo_size: 32,
        // The server's own cut of a REST render: as generous as the client's wait (tests of
        // the cut set a short one).
        request_timeout_secs: WAIT.as_secs(),
        ..ServiceConfig::default()
    }
}

/// Options with the GPU renderer on the test adapter.
pub fn gpu_options() -> Options {
    Options {
        backend: Some(mmvi::service::gpu_backend::GpuBackend::factory(mmvi::render::GpuOptions::for_tests())),
        ..Default::default()
    }
}

/// Asserts two images are equal, reporting the differing pixels when they are not.
pub fn assert_same_image(a: &image::RgbaImage, b: &image::RgbaImage, what: &str) {
    assert_eq!(a.dimensions(), b.dimensions(), "{what}: sizes differ");
    let diff: Vec<u8> = a.as_raw().iter().zip(b.as_raw()).map(|(x, y)| x.abs_diff(*y)).collect();
    let n = diff.iter().filter(|d| **d > 0).count();
    let max = diff.iter().copied().max().unwrap_or(0);
    assert!(n == 0, "{what}: {n} channel values differ, by up to {max}");
}

/// A small two-modality volume in memory: a soft sphere and a gradient, `n`³ voxels.
pub fn tiny_volume(name: &str, n: usize) -> ResampledVolume {
    let grid = ReferenceGrid { dims: [n, n, n], spacing: [1.0; 3], origin: [0.0; 3] };
    let c = (n as f32 - 1.0) / 2.0;
    let mut sphere = Vec::with_capacity(n * n * n);
    let mut ramp = Vec::with_capacity(n * n * n);
    for k in 0..n {
        for j in 0..n {
            for i in 0..n {
                let d = ((i as f32 - c).powi(2) + (j as f32 - c).powi(2) + (k as f32 - c).powi(2)).sqrt();
                sphere.push((1.0 - d / (c + 1.0)).clamp(0.0, 1.0));
                ramp.push(i as f32 / (n as f32 - 1.0).max(1.0));
            }
        }
    }
    let ch = |name: &str, data| Channel {
        name: name.into(),
        data,
        window: [0.0, 255.0],
        value_range: [0.0, 255.0],
        unit: None,
        labels: false,
        source_type: VoxelType::U8,
    };
    ResampledVolume { name: name.into(), grid, channels: vec![ch("sphere", sphere), ch("ramp", ramp)] }
}

/// A running test server.
pub struct TestServer {
    pub addr: SocketAddr,
    server: Option<Server>,
}

impl TestServer {
    /// Starts a server with `config` and `options`.
    pub async fn start_with(config: ServiceConfig, options: Options) -> TestServer {
        let state = AppState::new(config, options).unwrap_or_else(|e| panic!("service state: {e}"));
        let server = Server::start(state).await.expect("server starts");
        TestServer { addr: server.addr(), server: Some(server) }
    }

    /// A server with the GPU renderer on the test adapter (lavapipe unless `MMVI_ADAPTER` says
    /// otherwise; no adapter is a failure naming mesa-vulkan-drivers, never a skip). Without a
    /// data directory it serves the demo phantom, at `config.demo_size` (tests use 32).
    pub async fn start_gpu(config: ServiceConfig) -> TestServer {
        Self::start_with(config, gpu_options()).await
    }

    /// A server with the CPU test backend (`render_delay` per frame) and a 16³ volume `demo`.
    pub async fn start_test_backend(config: ServiceConfig, render_delay: Duration) -> TestServer {
        let options = Options {
            backend: Some(mmvi::service::backend::TestBackend::factory(render_delay)),
            memory_volumes: vec![("demo".into(), tiny_volume("demo", 16))],
            ..Default::default()
        };
        Self::start_with(config, options).await
    }

    pub fn state(&self) -> &AppState {
        self.server.as_ref().expect("running").state()
    }

    pub fn ws_url(&self) -> String {
        format!("ws://{}/ws", self.addr)
    }

    pub async fn shutdown(mut self) {
        if let Some(s) = self.server.take() {
            tokio::time::timeout(WAIT, s.shutdown()).await.expect("shutdown in time");
        }
    }
}

// --- HTTP ------------------------------------------------------------------------------------

#[derive(Debug)]
pub struct HttpResponse {
    pub status: u16,
    pub headers: Vec<(String, String)>,
    pub body: Vec<u8>,
}

impl HttpResponse {
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers.iter().find(|(k, _)| k.eq_ignore_ascii_case(name)).map(|(_, v)| v.as_str())
    }

    pub fn json(&self) -> Value {
        serde_json::from_slice(&self.body).unwrap_or_else(|e| {
            panic!("response body is not JSON ({e}): {}", String::from_utf8_lossy(&self.body))
        })
    }

    /// The `error.code` of a JSON error body.
    pub fn error_code(&self) -> String {
        self.json()["error"]["code"].as_str().unwrap_or_default().to_string()
    }

    pub fn text(&self) -> String {
        String::from_utf8_lossy(&self.body).into_owned()
    }
}

fn parse_response(raw: &[u8]) -> HttpResponse {
    let split = raw.windows(4).position(|w| w == b"\r\n\r\n").expect("HTTP header end");
    let head = std::str::from_utf8(&raw[..split]).expect("HTTP header is text");
    let mut lines = head.split("\r\n");
    let status_line = lines.next().expect("status line");
    let status: u16 = status_line.split(' ').nth(1).and_then(|s| s.parse().ok()).expect("status code");
    let headers: Vec<(String, String)> = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(k, v)| (k.trim().to_string(), v.trim().to_string()))
        .collect();
    let mut body = raw[split + 4..].to_vec();
    let chunked = headers
        .iter()
        .any(|(k, v)| k.eq_ignore_ascii_case("transfer-encoding") && v.eq_ignore_ascii_case("chunked"));
    if chunked {
        let mut out = Vec::new();
        let mut rest = &body[..];
        loop {
            let nl = rest.windows(2).position(|w| w == b"\r\n").expect("chunk size line");
            let size_text = std::str::from_utf8(&rest[..nl]).expect("chunk size");
            let size =
                usize::from_str_radix(size_text.split(';').next().unwrap_or("").trim(), 16).expect("hex");
            rest = &rest[nl + 2..];
            if size == 0 {
                break;
            }
            out.extend_from_slice(&rest[..size]);
            rest = &rest[size + 2..];
        }
        body = out;
    } else if let Some(n) = headers
        .iter()
        .find(|(k, _)| k.eq_ignore_ascii_case("content-length"))
        .and_then(|(_, v)| v.parse().ok())
    {
        body.truncate(n);
    }
    HttpResponse { status, headers, body }
}

/// One HTTP/1.1 request; the whole response.
pub async fn http(
    addr: SocketAddr,
    method: &str,
    path: &str,
    headers: &[(&str, &str)],
    body: &[u8],
) -> HttpResponse {
    let fut = async {
        let mut s = TcpStream::connect(addr).await.expect("connect");
        let mut req = format!("{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n");
        for (k, v) in headers {
            req.push_str(&format!("{k}: {v}\r\n"));
        }
        req.push_str(&format!("Content-Length: {}\r\n\r\n", body.len()));
        s.write_all(req.as_bytes()).await.expect("send head");
        s.write_all(body).await.expect("send body");
        let mut raw = Vec::new();
        s.read_to_end(&mut raw).await.expect("read response");
        parse_response(&raw)
    };
    tokio::time::timeout(WAIT, fut).await.expect("HTTP response in time")
}

/// Sends only the first `send` bytes of a request whose head announces `body.len()`, then
/// closes the writing half: an upload cut off mid-body.
pub async fn http_truncated(
    addr: SocketAddr,
    path: &str,
    headers: &[(&str, &str)],
    body: &[u8],
    send: usize,
) -> Option<HttpResponse> {
    let fut = async {
        let mut s = TcpStream::connect(addr).await.expect("connect");
        let mut req = format!("POST {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n");
        for (k, v) in headers {
            req.push_str(&format!("{k}: {v}\r\n"));
        }
        req.push_str(&format!("Content-Length: {}\r\n\r\n", body.len()));
        s.write_all(req.as_bytes()).await.expect("send head");
        s.write_all(&body[..send.min(body.len())]).await.expect("send body");
        s.shutdown().await.expect("half-close");
        let mut raw = Vec::new();
        let _ = s.read_to_end(&mut raw).await;
        (!raw.is_empty()).then(|| parse_response(&raw))
    };
    tokio::time::timeout(WAIT, fut).await.expect("truncated upload answered or closed in time")
}

pub async fn get(addr: SocketAddr, path: &str, token: Option<&str>) -> HttpResponse {
    let auth = token.map(|t| format!("Bearer {t}"));
    let headers: Vec<(&str, &str)> = auth.iter().map(|a| ("Authorization", a.as_str())).collect();
    http(addr, "GET", path, &headers, b"").await
}

pub async fn post_json(addr: SocketAddr, path: &str, token: Option<&str>, body: &Value) -> HttpResponse {
    post_raw(addr, path, token, body.to_string().as_bytes()).await
}

pub async fn post_raw(addr: SocketAddr, path: &str, token: Option<&str>, body: &[u8]) -> HttpResponse {
    let auth = token.map(|t| format!("Bearer {t}"));
    let mut headers: Vec<(&str, &str)> = vec![("Content-Type", "application/json")];
    headers.extend(auth.iter().map(|a| ("Authorization", a.as_str())));
    http(addr, "POST", path, &headers, body).await
}

/// A part of a multipart form: a text field (`file_name` None) or a file.
pub struct Part<'a> {
    pub name: &'a str,
    pub file_name: Option<&'a str>,
    pub data: &'a [u8],
}

/// A `multipart/form-data` body and its content type.
pub fn multipart(parts: &[Part<'_>]) -> (String, Vec<u8>) {
    let boundary = "mmvi-test-boundary-7d3f2a";
    let mut body = Vec::new();
    for p in parts {
        body.extend_from_slice(format!("--{boundary}\r\n").as_bytes());
        match p.file_name {
            Some(f) => body.extend_from_slice(
                format!(
                    "Content-Disposition: form-data; name=\"{}\"; filename=\"{f}\"\r\nContent-Type: application/octet-stream\r\n\r\n",
                    p.name
                )
                .as_bytes(),
            ),
            None => body.extend_from_slice(format!("Content-Disposition: form-data; name=\"{}\"\r\n\r\n", p.name).as_bytes()),
        }
        body.extend_from_slice(p.data);
        body.extend_from_slice(b"\r\n");
    }
    body.extend_from_slice(format!("--{boundary}--\r\n").as_bytes());
    (format!("multipart/form-data; boundary={boundary}"), body)
}

pub async fn upload(addr: SocketAddr, token: Option<&str>, parts: &[Part<'_>]) -> HttpResponse {
    let (ct, body) = multipart(parts);
    let auth = token.map(|t| format!("Bearer {t}"));
    let mut headers: Vec<(&str, &str)> = vec![("Content-Type", ct.as_str())];
    headers.extend(auth.iter().map(|a| ("Authorization", a.as_str())));
    http(addr, "POST", "/api/volumes", &headers, &body).await
}

/// Polls a job until it has finished; its final status.
pub async fn wait_job(addr: SocketAddr, job_url: &str, token: Option<&str>) -> Value {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(300);
    loop {
        let r = get(addr, job_url, token).await;
        assert_eq!(r.status, 200, "{}", r.text());
        let j = r.json();
        if ["succeeded", "failed", "cancelled"].contains(&j["state"].as_str().unwrap_or("")) {
            return j;
        }
        assert!(tokio::time::Instant::now() < deadline, "job did not finish: {j}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Names in a folder, sorted (to compare a data directory before and after).
pub fn listing(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .expect("read dir")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// Waits until `dir` lists exactly `expected` (cleanup may finish just after a response).
pub async fn wait_listing(dir: &Path, expected: &[String]) {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
    loop {
        let now = listing(dir);
        if now == expected {
            return;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "data dir {} is {now:?}, expected {expected:?}",
            dir.display()
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

// --- WebSocket -------------------------------------------------------------------------------

/// A decoded binary frame message.
#[derive(Debug, Clone)]
pub struct Frame {
    pub header: Value,
    pub image: Vec<u8>,
}

impl Frame {
    pub fn still(&self) -> bool {
        self.header["still"].as_bool().unwrap_or(false)
    }

    pub fn scene_seq(&self) -> u64 {
        self.header["scene_seq"].as_u64().unwrap_or(0)
    }

    /// Decodes the image; checks it matches the header's size.
    pub fn decode(&self) -> image::RgbaImage {
        let img = image::load_from_memory(&self.image).expect("frame image decodes").to_rgba8();
        assert_eq!(
            (img.width() as u64, img.height() as u64),
            (self.header["width"].as_u64().unwrap_or(0), self.header["height"].as_u64().unwrap_or(0)),
            "image size matches the header"
        );
        img
    }
}

/// Splits a binary message: u32 LE header length N, N bytes of JSON, then the image.
pub fn parse_frame(data: &[u8]) -> Frame {
    assert!(data.len() >= 4, "frame message too short");
    let n = u32::from_le_bytes([data[0], data[1], data[2], data[3]]) as usize;
    assert!(data.len() >= 4 + n, "frame header length {n} beyond the message");
    let header: Value = serde_json::from_slice(&data[4..4 + n]).expect("frame header is JSON");
    Frame { header, image: data[4 + n..].to_vec() }
}

#[derive(Debug)]
pub enum Event {
    Text(Value),
    Frame(Frame),
    Closed(Option<u16>),
}

type WsStream = tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<TcpStream>>;

pub struct WsClient {
    pub ws: WsStream,
}

impl WsClient {
    pub async fn connect(url: &str) -> WsClient {
        let (ws, _) = tokio::time::timeout(WAIT, tokio_tungstenite::connect_async(url))
            .await
            .expect("connect in time")
            .expect("WebSocket connects");
        WsClient { ws }
    }

    pub async fn send(&mut self, v: &Value) {
        self.send_text(&v.to_string()).await;
    }

    pub async fn send_text(&mut self, t: &str) {
        self.ws.send(Message::Text(t.to_string().into())).await.expect("send");
    }

    /// The next message, or None after `timeout`.
    pub async fn next_within(&mut self, timeout: Duration) -> Option<Event> {
        let msg = tokio::time::timeout(timeout, self.ws.next()).await.ok()?;
        Some(match msg {
            None => Event::Closed(None),
            Some(Err(_)) => Event::Closed(None),
            Some(Ok(Message::Text(t))) => {
                Event::Text(serde_json::from_str(t.as_str()).expect("server text is JSON"))
            }
            Some(Ok(Message::Binary(b))) => Event::Frame(parse_frame(&b)),
            Some(Ok(Message::Close(c))) => Event::Closed(c.map(|c| u16::from(c.code))),
            Some(Ok(_)) => return Box::pin(self.next_within(timeout)).await,
        })
    }

    pub async fn next(&mut self) -> Event {
        self.next_within(WAIT).await.expect("a message in time")
    }

    /// The next text message of `type` (frames and other texts in between are skipped).
    pub async fn expect_text(&mut self, kind: &str) -> Value {
        loop {
            match self.next().await {
                Event::Text(v) if v["type"] == kind => return v,
                Event::Closed(c) => panic!("closed ({c:?}) while waiting for `{kind}`"),
                _ => {}
            }
        }
    }

    /// The next error message (skipping frames and stats); panics on other text types.
    pub async fn expect_error(&mut self) -> Value {
        loop {
            match self.next().await {
                Event::Text(v) if v["type"] == "error" => return v,
                Event::Text(v) if v["type"] == "stats" || v["type"] == "ready" => {}
                Event::Text(v) => panic!("expected an error, got {v}"),
                Event::Closed(c) => panic!("closed ({c:?}) while waiting for an error"),
                Event::Frame(_) => {}
            }
        }
    }

    /// The next frame (text messages in between are skipped; an error message panics).
    pub async fn next_frame(&mut self) -> Frame {
        loop {
            match self.next().await {
                Event::Frame(f) => return f,
                Event::Text(v) if v["type"] == "error" => panic!("error while waiting for a frame: {v}"),
                Event::Closed(c) => panic!("closed ({c:?}) while waiting for a frame"),
                _ => {}
            }
        }
    }

    /// Frames up to and including the first still showing scene version `seq` or later.
    pub async fn frames_until_still(&mut self, seq: u64) -> Vec<Frame> {
        let mut out = Vec::new();
        loop {
            let f = self.next_frame().await;
            let done = f.still() && f.scene_seq() >= seq;
            out.push(f);
            if done {
                return out;
            }
        }
    }

    /// hello → ready (returned).
    pub async fn hello(&mut self, hello: Value) -> Value {
        self.send(&hello).await;
        loop {
            match self.next().await {
                Event::Text(v) if v["type"] == "ready" => return v,
                Event::Text(v) if v["type"] == "error" => panic!("hello refused: {v}"),
                Event::Closed(c) => panic!("closed ({c:?}) after hello"),
                _ => {}
            }
        }
    }
}

/// A path under the data folder for tests that need a data directory.
pub fn data_dir_in(tmp: &tempfile::TempDir) -> PathBuf {
    let d = tmp.path().join("data");
    std::fs::create_dir_all(&d).expect("data dir");
    d
}
