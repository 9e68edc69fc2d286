//! `bench-service`: a small load client for `mmvi serve` (BENCHMARKS.md, "Service").
//!
//! ```sh
//! cargo run --release -p mmvi-tests --bin bench-service -- \
//!     [--sessions 1,4,8] [--seconds 20] [--rate 30] [--size 128 | --width W --height H]
//!     [--demo-size 64] [--encode-size 512] [--encode-reps 20 (0: no encode benchmark)]
//!     [--url ws://HOST:PORT/ws] [--algorithm standard|deferred|reference] [--json]
//!     [--release-wait-secs 900 (how long to wait for the still after the drag; 0: not)]
//!     [--drag-after-first-frame (start dragging at the first frame, not the first still)]
//! ```
//!
//! `--scenario soak --minutes T` (issue #21) instead runs N sessions (the largest of
//! `--sessions`) for T minutes, each sending a seeded random mix of valid scene updates
//! (camera, lights that come, go and change colour, algorithm switches) and invalid messages
//! (bad JSON, NaN, unknown fields, out-of-range numbers, unknown types), plus one REST client
//! rendering valid and invalid requests, and samples the server's `mmvi_process_resident_bytes`
//! and `mmvi_gpu_device_bytes` from `/metrics` every 15 s. It prints frames per session, the
//! refusals (expected: the invalid inputs), the failures (a session closed, a 5xx), and the
//! resident memory at the start, after the first minute and at the end.
//!
//! Without `--url` it starts the service in-process on 127.0.0.1 (port 0) with the default
//! renderer (`MMVI_ADAPTER` picks the adapter; lavapipe without a GPU) and the demo phantom.
//!
//! For each session count N, N WebSocket clients run at once, each like a user who opens the
//! viewer and drags the camera (issue #12): `hello` with a `--width` × `--height` window (default
//! `--size` square); the time to the first frame and to the first full still; then `--rate`
//! camera updates per second for `--seconds`, not waiting for frames; then the user lets go and
//! the time from the last update to the full still of that scene is taken. Reported: time to
//! first frame, frames per second delivered per session during the drag, the latency from a
//! scene message to the frame that shows it (a frame with `scene_seq` k shows message k and all
//! before it; p50, p95), the release-to-still time, the mean frame scale (`quality.scale`), and
//! the render/encode times and sizes from the frame headers. `--algorithm` goes in `hello`. Then one full-size `--encode-size`² frame is rendered through `POST /api/render`
//! and encoded `--encode-reps` times as JPEG (interactive quality) and PNG (the still format).

use std::time::Instant;

use mmvi::service::config::ServiceConfig;
use mmvi::service::encode::{self, Format};
use mmvi::service::{AppState, Options, Server};
use mmvi_tests::service::{WsClient, post_json};
use serde_json::{Value, json};

struct Args {
    sessions: Vec<usize>,
    seconds: f64,
    rate: f64,
    size: u32,
    width: Option<u32>,
    height: Option<u32>,
    demo_size: usize,
    encode_size: u32,
    encode_reps: usize,
    url: Option<String>,
    algorithm: Option<String>,
    json: bool,
    scenario: String,
    minutes: f64,
    /// How long a session waits for the still after it lets go (0: not at all).
    release_wait: f64,
    /// Whether a session waits for the first still after hello before it drags.
    first_still: bool,
}

fn parse_args() -> Result<Args, String> {
    let mut a = Args {
        sessions: vec![1, 4, 8],
        seconds: 20.0,
        rate: 30.0,
        size: 128,
        width: None,
        height: None,
        demo_size: 64,
        encode_size: 512,
        encode_reps: 20,
        url: None,
        algorithm: None,
        json: false,
        scenario: "drag".into(),
        minutes: 10.0,
        release_wait: 900.0,
        first_still: true,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut val = || it.next().ok_or_else(|| format!("{flag} needs a value"));
        let num = |s: String| s.parse::<f64>().map_err(|e| format!("{flag}: {e}"));
        match flag.as_str() {
            "--sessions" => {
                a.sessions = val()?
                    .split(',')
                    .map(|s| s.trim().parse::<usize>().map_err(|e| format!("--sessions: {e}")))
                    .collect::<Result<_, _>>()?
            }
            "--seconds" => a.seconds = num(val()?)?,
            "--rate" => a.rate = num(val()?)?,
            "--size" => a.size = num(val()?)? as u32,
            "--width" => a.width = Some(num(val()?)? as u32),
            "--height" => a.height = Some(num(val()?)? as u32),
            "--demo-size" => a.demo_size = num(val()?)? as usize,
            "--encode-size" => a.encode_size = num(val()?)? as u32,
            "--encode-reps" => a.encode_reps = num(val()?)? as usize,
            "--url" => a.url = Some(val()?),
            "--algorithm" => a.algorithm = Some(val()?),
            "--json" => a.json = true,
            "--scenario" => a.scenario = val()?,
            "--minutes" => a.minutes = num(val()?)?,
            "--release-wait-secs" => a.release_wait = num(val()?)?,
            "--drag-after-first-frame" => a.first_still = false,
            "-h" | "--help" => {
                println!("see the comment at the top of tests/bench/service.rs");
                std::process::exit(0);
            }
            other => return Err(format!("unknown argument {other}")),
        }
    }
    if !matches!(a.scenario.as_str(), "drag" | "soak") {
        return Err(format!("--scenario {}: drag or soak", a.scenario));
    }
    if a.minutes.is_nan() || a.minutes <= 0.0 {
        return Err("--minutes must be positive".into());
    }
    if a.sessions.is_empty() || a.sessions.contains(&0) || a.size == 0 || a.seconds <= 0.0 || a.rate <= 0.0 {
        return Err("sessions, size and seconds must be positive".into());
    }
    Ok(a)
}

#[derive(Default)]
struct SessionStats {
    frames: u64,
    elapsed: f64,
    first_frame_ms: f64,
    first_still_ms: f64,
    release_to_still_ms: f64,
    scales: Vec<f64>,
    latencies_ms: Vec<f64>,
    render_ms: Vec<f64>,
    encode_ms: Vec<f64>,
    bytes: Vec<f64>,
}

/// One session: updates at `rate` per second for `seconds` (a user dragging the camera, open
/// loop: input does not wait for frames), every frame recorded with its latency from the
/// scene message it shows.
/// What one dragging session does.
#[derive(Clone)]
struct Drag {
    window: (u32, u32),
    seconds: f64,
    rate: f64,
    algorithm: Option<String>,
    release_wait: f64,
    first_still: bool,
}

async fn session(url: String, drag: Drag, index: usize) -> SessionStats {
    let Drag { window: (width, height), seconds, rate, algorithm, release_wait, first_still } = drag;
    use futures_util::{SinkExt, StreamExt};
    use tokio_tungstenite::tungstenite::Message;
    let mut st = SessionStats { release_to_still_ms: f64::NAN, ..Default::default() };
    let mut c = WsClient::connect(&url).await;
    let mut hello = json!({"type": "hello", "volume": "demo", "width": width, "height": height});
    if let Some(a) = &algorithm {
        hello["algorithm"] = json!(a);
    }
    let t_hello = Instant::now();
    c.hello(hello).await;
    c.next_frame().await;
    st.first_frame_ms = t_hello.elapsed().as_secs_f64() * 1e3;
    st.first_still_ms = f64::NAN;
    if first_still {
        c.frames_until_still(1).await;
        st.first_still_ms = t_hello.elapsed().as_secs_f64() * 1e3;
    }
    let versions = 2; // 0 and 1 (hello)
    let (mut tx, mut rx) = c.ws.split();
    let mut sent_at: Vec<Instant> = vec![Instant::now(); versions];
    let mut tick = tokio::time::interval(std::time::Duration::from_secs_f64(1.0 / rate));
    let t0 = Instant::now();
    let end = t0 + std::time::Duration::from_secs_f64(seconds);
    let give_up = end + std::time::Duration::from_secs_f64(release_wait.max(0.0));
    loop {
        tokio::select! {
            _ = tick.tick(), if Instant::now() < end => {
                let seq = sent_at.len() as f64;
                let azimuth = (index as f64 * 45.0 + seq * 2.0) % 360.0;
                let m = json!({"type": "scene", "scene": {"camera": {"azimuth_deg": azimuth}}});
                sent_at.push(Instant::now());
                tx.send(Message::Text(m.to_string().into())).await.expect("send");
            }
            msg = rx.next() => match msg {
                Some(Ok(Message::Binary(b))) => {
                    let f = mmvi_tests::service::parse_frame(&b);
                    let now = Instant::now();
                    let seq = f.scene_seq() as usize;
                    if now >= end {
                        // Released: wait for the still of the last scene.
                        if f.still() && seq + 1 >= sent_at.len() {
                            let last = *sent_at.last().expect("updates were sent");
                            st.release_to_still_ms = now.duration_since(last).as_secs_f64() * 1e3;
                            break;
                        }
                        continue;
                    }
                    st.frames += 1;
                    if seq >= versions && seq < sent_at.len() {
                        st.latencies_ms.push(now.duration_since(sent_at[seq]).as_secs_f64() * 1e3);
                    }
                    st.scales.push(f.header["quality"]["scale"].as_f64().unwrap_or_else(|| {
                        f.header["width"].as_f64().unwrap_or(0.0) / width as f64
                    }));
                    st.render_ms.push(f.header["render_ms"].as_f64().unwrap_or(0.0));
                    st.encode_ms.push(f.header["encode_ms"].as_f64().unwrap_or(0.0));
                    st.bytes.push(f.image.len() as f64);
                }
                Some(Ok(Message::Text(t))) => {
                    let v: Value = serde_json::from_str(t.as_str()).unwrap_or(Value::Null);
                    if v["type"] == "error" {
                        panic!("server error: {v}");
                    }
                }
                Some(Ok(_)) => {}
                Some(Err(e)) => panic!("session {index}: {e}"),
                None => panic!("session {index} closed"),
            },
            _ = tokio::time::sleep_until(give_up.into()) => break,
        }
    }
    st.elapsed = seconds;
    st
}

fn percentile(v: &[f64], p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    let i = ((p / 100.0) * (s.len() - 1) as f64).round() as usize;
    s[i.min(s.len() - 1)]
}

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() { f64::NAN } else { v.iter().sum::<f64>() / v.len() as f64 }
}

/// A small deterministic generator (the soak's inputs are the same for a seed).
struct Lcg(u64);

impl Lcg {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        self.0 >> 33
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n.max(1)
    }
    fn unit(&mut self) -> f64 {
        self.below(1 << 20) as f64 / (1u64 << 20) as f64
    }
}

/// One random message of the soak: mostly valid scene updates, about one in six invalid.
fn soak_message(r: &mut Lcg) -> (String, bool) {
    let invalid = [
        r#"{"type": "scene", "scene": {"camera": {"azimuth_deg": "NaN"}}}"#.to_string(),
        r#"{"type": "scene", "scene": {"camera": {"distance": -5}}}"#.to_string(),
        r#"{"type": "scene", "scene": {"no_such_field": 1}}"#.to_string(),
        r#"{"type": "scene", "scene": {"lights": [{"type": "directional", "intensity": 1e30}]}}"#.to_string(),
        r#"{"type": "warp", "speed": 9}"#.to_string(),
        "{not json".to_string(),
        r#"{"type": "resize", "width": 100000, "height": 3}"#.to_string(),
        r#"{"type": "scene", "scene": {}, "algorithm": "raytrace"}"#.to_string(),
    ];
    if r.below(6) == 0 {
        return (invalid[r.below(invalid.len() as u64) as usize].clone(), false);
    }
    let m = match r.below(10) {
        0..=5 => json!({"type": "scene", "scene": {"camera": {
            "azimuth_deg": r.unit() * 360.0, "elevation_deg": r.unit() * 80.0 - 40.0,
            "distance": 3.0 + r.unit() * 2.0}}}),
        6 | 7 => {
            let n = r.below(4);
            let lights: Vec<Value> = (0..n)
                .map(|_| {
                    json!({"type": "directional", "azimuth_deg": r.unit() * 360.0,
                    "elevation_deg": r.unit() * 90.0 - 45.0,
                    "color": [r.unit(), r.unit(), r.unit()], "intensity": 0.5 + r.unit()})
                })
                .collect();
            json!({"type": "scene", "scene": {"lights": lights}})
        }
        8 => json!({"type": "scene", "scene": {},
            "algorithm": if r.below(4) == 0 { "standard" } else { "deferred" }}),
        _ => json!({"type": "still"}),
    };
    (m.to_string(), true)
}

#[derive(Default)]
struct SoakStats {
    frames: u64,
    refused: u64,
    failures: Vec<String>,
}

async fn soak_session(url: String, size: u32, seconds: f64, rate: f64, index: usize) -> SoakStats {
    use futures_util::{SinkExt, StreamExt};
    use tokio_tungstenite::tungstenite::Message;
    let mut st = SoakStats::default();
    let mut c = WsClient::connect(&url).await;
    c.hello(json!({"type": "hello", "volume": "demo", "width": size, "height": size})).await;
    let (mut tx, mut rx) = c.ws.split();
    let mut r = Lcg(0x5eed + index as u64);
    let mut tick = tokio::time::interval(std::time::Duration::from_secs_f64(1.0 / rate));
    let end = Instant::now() + std::time::Duration::from_secs_f64(seconds);
    loop {
        tokio::select! {
            _ = tick.tick() => {
                if Instant::now() >= end {
                    break;
                }
                let (m, _valid) = soak_message(&mut r);
                if let Err(e) = tx.send(Message::Text(m.into())).await {
                    st.failures.push(format!("session {index}: send: {e}"));
                    break;
                }
            }
            msg = rx.next() => match msg {
                Some(Ok(Message::Binary(_))) => st.frames += 1,
                Some(Ok(Message::Text(t))) => {
                    let v: Value = serde_json::from_str(t.as_str()).unwrap_or(Value::Null);
                    if v["type"] == "error" {
                        if v["code"] == "internal" {
                            st.failures.push(format!("session {index}: {v}"));
                        } else {
                            st.refused += 1;
                        }
                    }
                }
                Some(Ok(Message::Close(f))) => {
                    st.failures.push(format!("session {index} closed by the server: {f:?}"));
                    break;
                }
                Some(Ok(_)) => {}
                Some(Err(e)) => {
                    st.failures.push(format!("session {index}: {e}"));
                    break;
                }
                None => {
                    st.failures.push(format!("session {index}: connection ended"));
                    break;
                }
            },
        }
    }
    st
}

/// REST renders during the soak: valid ones and bad ones (each must be a 4xx, never a 5xx
/// other than 503 overload).
async fn soak_rest(addr: std::net::SocketAddr, seconds: f64) -> SoakStats {
    let mut st = SoakStats::default();
    let mut r = Lcg(0xbeef);
    let end = Instant::now() + std::time::Duration::from_secs_f64(seconds);
    while Instant::now() < end {
        let body = match r.below(4) {
            0 => {
                json!({"volume": "demo", "width": 64, "height": 64, "scene": {"camera": {"azimuth_deg": "x"}}})
            }
            1 => json!({"volume": "no-such-volume", "width": 64, "height": 64}),
            _ => json!({"volume": "demo", "width": 64, "height": 64, "format": "png",
                "scene": {"camera": {"azimuth_deg": r.unit() * 360.0}}}),
        };
        let resp = post_json(addr, "/api/render", None, &body).await;
        match resp.status {
            200 => st.frames += 1,
            503 => st.refused += 1,
            s if (400..500).contains(&s) => st.refused += 1,
            s => st.failures.push(format!("REST render answered {s}: {}", resp.text())),
        }
        tokio::time::sleep(std::time::Duration::from_millis(500)).await;
    }
    st
}

fn metric(text: &str, name: &str) -> Option<f64> {
    text.lines()
        .find(|l| l.starts_with(name) && l[name.len()..].starts_with(' '))
        .and_then(|l| l.split_whitespace().nth(1).and_then(|v| v.parse().ok()))
}

async fn soak(args: &Args, url: &str, addr: std::net::SocketAddr) {
    let n = *args.sessions.iter().max().unwrap_or(&1);
    let seconds = args.minutes * 60.0;
    eprintln!("bench-service: soak, {n} sessions + 1 REST client for {:.1} min", args.minutes);
    let tasks: Vec<_> = (0..n)
        .map(|i| tokio::spawn(soak_session(url.to_string(), args.size, seconds, args.rate, i)))
        .collect();
    let rest = tokio::spawn(soak_rest(addr, seconds));
    let t0 = Instant::now();
    let mut samples: Vec<(f64, f64, f64)> = Vec::new();
    loop {
        let m = mmvi_tests::service::get(addr, "/metrics", None).await.text();
        let rss = metric(&m, "mmvi_process_resident_bytes").unwrap_or(f64::NAN) / 1e6;
        let gpu = metric(&m, "mmvi_gpu_device_bytes").unwrap_or(f64::NAN) / 1e6;
        let t = t0.elapsed().as_secs_f64();
        eprintln!("  t {t:6.0} s  rss {rss:7.1} MB  gpu device {gpu:7.1} MB");
        samples.push((t, rss, gpu));
        if t >= seconds {
            break;
        }
        tokio::time::sleep(std::time::Duration::from_secs_f64(15f64.min(seconds - t + 0.01))).await;
    }
    let mut all = Vec::new();
    for t in tasks {
        all.push(t.await.expect("soak session"));
    }
    let rest = rest.await.expect("soak REST client");
    let frames: Vec<u64> = all.iter().map(|s| s.frames).collect();
    let failures: Vec<&String> = all.iter().chain([&rest]).flat_map(|s| s.failures.iter()).collect();
    let at = |t: f64| samples.iter().find(|s| s.0 >= t).or(samples.last()).map_or(f64::NAN, |s| s.1);
    let (start, minute, end) = (at(0.0), at(60.0), samples.last().map_or(f64::NAN, |s| s.1));
    let row = json!({
        "scenario": "soak", "sessions": n, "minutes": args.minutes, "size": args.size, "rate": args.rate,
        "frames_per_session_min": frames.iter().min(), "frames_per_session_max": frames.iter().max(),
        "frames_total": frames.iter().sum::<u64>(), "rest_frames": rest.frames,
        "refused": all.iter().map(|s| s.refused).sum::<u64>() + rest.refused,
        "failures": failures.len(), "first_failures": failures.iter().take(5).collect::<Vec<_>>(),
        "rss_mb_start": start, "rss_mb_after_1min": minute, "rss_mb_end": end,
        "rss_end_over_1min": end / minute,
        "samples": samples.iter().map(|s| json!({"t_s": s.0, "rss_mb": s.1, "gpu_device_mb": s.2})).collect::<Vec<_>>(),
    });
    if args.json {
        println!("{row}");
    } else {
        println!(
            "| sessions | minutes | frames per session (min / max) | REST frames | refused | failures | RSS start / 1 min / end (MB) | end ÷ 1 min |"
        );
        println!("|---|---|---|---|---|---|---|---|");
        println!(
            "| {n} | {:.0} | {} / {} | {} | {} | {} | {start:.0} / {minute:.0} / {end:.0} | {:.3} |",
            args.minutes,
            frames.iter().min().unwrap_or(&0),
            frames.iter().max().unwrap_or(&0),
            rest.frames,
            row["refused"],
            failures.len(),
            end / minute
        );
        for f in failures.iter().take(5) {
            println!("failure: {f}");
        }
    }
}

#[tokio::main(flavor = "multi_thread")]
async fn main() {
    let args = match parse_args() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("bench-service: {e}");
            std::process::exit(2);
        }
    };
    let max_sessions = *args.sessions.iter().max().unwrap_or(&1);
    let mut server = None;
    let (url, http_addr) = match &args.url {
        Some(u) => {
            let host = u.trim_start_matches("ws://").split('/').next().unwrap_or("").to_string();
            (u.clone(), host.parse().ok())
        }
        None => {
            let cfg = ServiceConfig {
                listen: "127.0.0.1:0".parse().expect("address"),
                demo_size: args.demo_size,
                max_sessions: max_sessions.max(8),
                request_timeout_secs: 3600,
                ..ServiceConfig::default()
            };
            let state = AppState::new(cfg, Options::default()).unwrap_or_else(|e| {
                eprintln!("bench-service: {e}");
                std::process::exit(2);
            });
            let s = Server::start(state).await.expect("server starts");
            let addr = s.addr();
            server = Some(s);
            (format!("ws://{addr}/ws"), Some(addr))
        }
    };
    let renderer = match http_addr {
        Some(a) => mmvi_tests::service::get(a, "/api/health", None).await.json()["renderer"].clone(),
        None => Value::Null,
    };
    eprintln!(
        "bench-service: {url}, renderer {renderer}, window {}x{}, demo {}³",
        args.width.unwrap_or(args.size),
        args.height.unwrap_or(args.size),
        args.demo_size
    );

    if args.scenario == "soak" {
        let Some(addr) = http_addr else {
            eprintln!("bench-service: the soak needs the server's HTTP address (/metrics)");
            std::process::exit(2);
        };
        soak(&args, &url, addr).await;
        if let Some(s) = server {
            s.shutdown().await;
        }
        return;
    }

    let mut rows = Vec::new();
    for &n in &args.sessions {
        let tasks: Vec<_> = (0..n)
            .map(|i| {
                let drag = Drag {
                    window: (args.width.unwrap_or(args.size), args.height.unwrap_or(args.size)),
                    seconds: args.seconds,
                    rate: args.rate,
                    algorithm: args.algorithm.clone(),
                    release_wait: args.release_wait,
                    first_still: args.first_still,
                };
                tokio::spawn(session(url.clone(), drag, i))
            })
            .collect();
        let mut all = Vec::new();
        for t in tasks {
            all.push(t.await.expect("session task"));
        }
        let fps: Vec<f64> = all.iter().map(|s| s.frames as f64 / s.elapsed).collect();
        let lat: Vec<f64> = all.iter().flat_map(|s| s.latencies_ms.iter().copied()).collect();
        let render: Vec<f64> = all.iter().flat_map(|s| s.render_ms.iter().copied()).collect();
        let enc: Vec<f64> = all.iter().flat_map(|s| s.encode_ms.iter().copied()).collect();
        let bytes: Vec<f64> = all.iter().flat_map(|s| s.bytes.iter().copied()).collect();
        let scales: Vec<f64> = all.iter().flat_map(|s| s.scales.iter().copied()).collect();
        let per = |f: fn(&SessionStats) -> f64| all.iter().map(f).collect::<Vec<f64>>();
        let max = |v: Vec<f64>| v.into_iter().fold(f64::NAN, f64::max);
        let row = json!({
            "sessions": n,
            "algorithm": args.algorithm.clone().unwrap_or_else(|| "default".into()),
            "window": [args.width.unwrap_or(args.size), args.height.unwrap_or(args.size)],
            "first_frame_ms_mean": mean(&per(|s| s.first_frame_ms)),
            "first_frame_ms_max": max(per(|s| s.first_frame_ms)),
            "first_still_ms_max": max(per(|s| s.first_still_ms)),
            "release_to_still_ms_mean": mean(&per(|s| s.release_to_still_ms)),
            "release_to_still_ms_max": max(per(|s| s.release_to_still_ms)),
            "frame_scale_mean": mean(&scales),
            "fps_per_session_mean": mean(&fps),
            "fps_per_session_min": fps.iter().copied().fold(f64::INFINITY, f64::min),
            "fps_total": fps.iter().sum::<f64>(),
            "latency_ms_p50": percentile(&lat, 50.0),
            "latency_ms_p95": percentile(&lat, 95.0),
            "latency_samples": lat.len(),
            "render_ms_mean": mean(&render),
            "encode_ms_mean": mean(&enc),
            "frame_bytes_mean": mean(&bytes),
        });
        eprintln!("{row}");
        rows.push(row);
    }

    let mut encode_rows = Vec::new();
    if let Some(addr) = http_addr.filter(|_| args.encode_reps > 0) {
        let s = args.encode_size;
        eprintln!("bench-service: rendering one {s}x{s} frame for the encode benchmark");
        let t = Instant::now();
        let r = post_json(
            addr,
            "/api/render",
            None,
            // `standard`: the image only feeds the encoders, and a 512² deferred frame on
            // lavapipe would outlast the client's HTTP timeout.
            &json!({"volume": "demo", "width": s, "height": s, "format": "png", "algorithm": "standard"}),
        )
        .await;
        assert_eq!(r.status, 200, "{}", r.text());
        let render_s = t.elapsed().as_secs_f64();
        let img = image::load_from_memory(&r.body).expect("PNG").to_rgba8();
        let defaults = ServiceConfig::default();
        for (format, quality) in
            [(Format::Jpeg, defaults.interactive_quality), (Format::Jpeg, 95), (Format::Png, 0)]
        {
            let mut ms = Vec::new();
            let mut size = 0;
            for _ in 0..args.encode_reps.max(1) {
                let (b, d) = encode::encode(&img, format, quality).expect("encode");
                size = b.len();
                ms.push(d.as_secs_f64() * 1e3);
            }
            let row = json!({
                "format": format.name(), "quality": if format == Format::Png { Value::Null } else { json!(quality) },
                "size": s, "encode_ms_p50": percentile(&ms, 50.0), "encode_ms_min": percentile(&ms, 0.0),
                "bytes": size, "reps": ms.len(), "render_s": render_s,
            });
            eprintln!("{row}");
            encode_rows.push(row);
        }
    }

    if args.json {
        println!(
            "{}",
            json!({"renderer": renderer, "size": args.size, "demo_size": args.demo_size, "sessions": rows, "encode": encode_rows})
        );
    } else {
        println!(
            "| sessions | first frame ms | first still ms | fps per session (mean / min) | total fps | latency p50 / p95 (ms) | release to still ms (mean / max) | frame scale | render ms | encode ms | bytes/frame |"
        );
        println!("|---|---|---|---|---|---|---|---|---|---|---|");
        let f = |r: &Value, k: &str| r[k].as_f64().unwrap_or(f64::NAN);
        for r in &rows {
            println!(
                "| {} | {:.0} | {:.0} | {:.2} / {:.2} | {:.2} | {:.0} / {:.0} | {:.0} / {:.0} | {:.3} | {:.0} | {:.2} | {:.0} |",
                r["sessions"],
                f(r, "first_frame_ms_max"),
                f(r, "first_still_ms_max"),
                f(r, "fps_per_session_mean"),
                f(r, "fps_per_session_min"),
                f(r, "fps_total"),
                f(r, "latency_ms_p50"),
                f(r, "latency_ms_p95"),
                f(r, "release_to_still_ms_mean"),
                f(r, "release_to_still_ms_max"),
                f(r, "frame_scale_mean"),
                f(r, "render_ms_mean"),
                f(r, "encode_ms_mean"),
                f(r, "frame_bytes_mean"),
            );
        }
        println!();
        println!("| encode {0}x{0} | p50 ms | min ms | bytes |", args.encode_size);
        println!("|---|---|---|---|");
        for r in &encode_rows {
            let q = r["quality"].as_u64().map(|q| format!(" q{q}")).unwrap_or_default();
            println!(
                "| {}{} | {:.2} | {:.2} | {} |",
                r["format"].as_str().unwrap_or(""),
                q,
                r["encode_ms_p50"].as_f64().unwrap_or(0.0),
                r["encode_ms_min"].as_f64().unwrap_or(0.0),
                r["bytes"]
            );
        }
    }
    if let Some(s) = server {
        s.shutdown().await;
    }
}
