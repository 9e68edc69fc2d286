//! Fuzzing the WebSocket message parser end to end: thousands of mutated and random client
//! messages over one real socket (CPU test backend). After each one a sentinel message must
//! still be answered, and a connection may only end with a close code the protocol defines
//! (never an abnormal close, which is what a panicking session task looks like). The inputs
//! come from a seeded generator, so a failure names its input and reproduces.

use std::time::Duration;

use futures_util::SinkExt;
use mmvi_tests::service::*;
use serde_json::json;
use tokio_tungstenite::tungstenite::Message;

/// Inputs tried per run (recorded in `docs/operations.md`).
const INPUTS: usize = 3000;

/// xorshift64*: deterministic, no dependency.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }

    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

const TEMPLATES: &[&str] = &[
    r#"{"type":"hello","protocol":1,"volume":"demo","width":16,"height":16}"#,
    r#"{"type":"hello","volume":"demo","width":16,"height":16,"algorithm":"standard","scene":{"camera":{"azimuth":10}}}"#,
    r#"{"type":"scene","scene":{"camera":{"azimuth":30,"elevation":10,"distance":2.5}}}"#,
    r#"{"type":"scene","scene":{"lights":[{"kind":"point","position":[1,2,3],"color":[1,0.5,0.2],"intensity":2}]}}"#,
    r#"{"type":"scene","scene":{"transfer":[{"modality":0,"points":[[0,0,0,0,0],[1,1,1,1,1]]}],"step":0.5}}"#,
    r#"{"type":"resize","width":24,"height":8}"#,
    r#"{"type":"still"}"#,
];

const ODD: &[&str] = &[
    "null",
    "true",
    "-1",
    "1e309",
    "NaN",
    "\"\"",
    "[]",
    "{}",
    "[[[[[[[[]]]]]]]]",
    "\"\\u0000\"",
    "0.0",
    "18446744073709551616",
    "-0",
    "\"demo\"",
    "{\"type\":{}}",
];

fn mutate(rng: &mut Rng) -> String {
    let mut s: Vec<char> = TEMPLATES[rng.below(TEMPLATES.len())].chars().collect();
    match rng.below(5) {
        // Replace a value-ish span with an odd JSON value.
        0 => {
            let at = rng.below(s.len());
            let len = rng.below(8).min(s.len() - at);
            let odd: Vec<char> = ODD[rng.below(ODD.len())].chars().collect();
            s.splice(at..at + len, odd);
        }
        // Random printable bytes here and there.
        1 => {
            for _ in 0..1 + rng.below(4) {
                let at = rng.below(s.len());
                s[at] = (32 + rng.below(95) as u8) as char;
            }
        }
        // Cut it short.
        2 => s.truncate(rng.below(s.len())),
        // Duplicate a span (deep or repeated structures).
        3 => {
            let at = rng.below(s.len());
            let len = rng.below(20).min(s.len() - at);
            let span: Vec<char> = s[at..at + len].to_vec();
            for _ in 0..1 + rng.below(8) {
                s.splice(at..at, span.iter().copied());
            }
        }
        // Structured: a known type with fields of random types.
        _ => {
            let kinds = ["hello", "scene", "resize", "still", "bye"];
            let v = json!({
                "type": kinds[rng.below(kinds.len())],
                "volume": serde_json::from_str::<serde_json::Value>(ODD[rng.below(ODD.len())]).unwrap_or(json!("demo")),
                "width": serde_json::from_str::<serde_json::Value>(ODD[rng.below(ODD.len())]).unwrap_or(json!(16)),
                "height": rng.below(1 << 20),
                "scene": serde_json::from_str::<serde_json::Value>(ODD[rng.below(ODD.len())]).unwrap_or(json!({})),
            });
            return v.to_string();
        }
    }
    s.into_iter().collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_fuzzed_websocket_messages_never_break_the_server() {
    let srv = TestServer::start_test_backend(
        {
            let mut c = test_config();
            c.max_messages_per_sec = 1e9;
            c.message_burst = u32::MAX;
            c.still_delay_ms = 1;
            c
        },
        Duration::from_millis(0),
    )
    .await;
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    let mut c = WsClient::connect(&srv.ws_url()).await;
    let (mut closes, mut tried) = (0usize, 0usize);
    for i in 0..INPUTS {
        let input = mutate(&mut rng);
        // A session the input closed may refuse the sentinel: the close is read below.
        let _ = c.ws.send(Message::Text(input.clone().into())).await;
        let _ = c.ws.send(Message::Text(r#"{"type":"sentinel"}"#.into())).await;
        tried += 1;
        loop {
            match c.next().await {
                Event::Text(v)
                    if v["type"] == "error"
                        && v["code"] == "unknown_type"
                        && v["message"].as_str().is_some_and(|m| m.contains("`sentinel`")) =>
                {
                    break;
                }
                Event::Closed(code) => {
                    assert!(
                        matches!(code, Some(1000 | 1002 | 1008 | 1009 | 1013)),
                        "input {i} `{input}` ended the session abnormally: {code:?}"
                    );
                    closes += 1;
                    c = WsClient::connect(&srv.ws_url()).await;
                    break;
                }
                _ => {}
            }
        }
    }
    assert_eq!(tried, INPUTS);
    // Still serving: a fresh session gets its frame, REST still answers.
    let mut fresh = WsClient::connect(&srv.ws_url()).await;
    fresh.hello(json!({"type": "hello", "volume": "demo", "width": 16, "height": 16})).await;
    fresh.next_frame().await;
    assert_eq!(get(srv.addr, "/api/health", None).await.status, 200);
    println!("fuzzed {tried} WebSocket messages, {closes} closed their session with a protocol close code");
    srv.shutdown().await;
}
