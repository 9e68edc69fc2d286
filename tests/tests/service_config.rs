//! `mmvi serve` as a process: configuration precedence (file < environment < flags, as
//! deployments rely on), refusal of an open non-loopback listen, and a graceful stop on SIGTERM
//! (`gpu_*`: the binary opens the real renderer on the test adapter).

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use mmvi_tests::mmvi_bin;
use serde_json::Value;

fn serve() -> Command {
    let mut c = Command::new(mmvi_bin());
    c.arg("serve");
    // Start from a clean environment as far as mmvi is concerned.
    for (k, _) in std::env::vars() {
        if k.starts_with("MMVI_") && k != "MMVI_ADAPTER" {
            c.env_remove(k);
        }
    }
    c
}

fn print_config(c: &mut Command) -> Value {
    let out = c.arg("--print-config").output().expect("run mmvi serve --print-config");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).expect("JSON config")
}

#[test]
fn service_config_precedence_is_file_then_env_then_flags() {
    let tmp = tempfile::tempdir().unwrap();
    let file = tmp.path().join("mmvi.toml");
    std::fs::write(&file, "listen = \"127.0.0.1:1111\"\nstill_delay_ms = 11\nmax_sessions = 5\n").unwrap();

    let cfg = print_config(serve().arg("--config").arg(&file));
    assert_eq!(cfg["listen"], "127.0.0.1:1111");
    assert_eq!(cfg["still_delay_ms"], 11);
    assert_eq!(cfg["max_sessions"], 5);
    assert_eq!(cfg["max_frame_edge"], 4096, "defaults fill the rest");

    let cfg = print_config(
        serve()
            .arg("--config")
            .arg(&file)
            .env("MMVI_LISTEN", "127.0.0.1:2222")
            .env("MMVI_STILL_DELAY_MS", "22"),
    );
    assert_eq!(cfg["listen"], "127.0.0.1:2222", "environment over file");
    assert_eq!(cfg["still_delay_ms"], 22);
    assert_eq!(cfg["max_sessions"], 5);

    let cfg = print_config(serve().arg("--config").arg(&file).env("MMVI_LISTEN", "127.0.0.1:2222").args([
        "--listen",
        "127.0.0.1:3333",
        "--max-sessions",
        "9",
        "--demo",
    ]));
    assert_eq!(cfg["listen"], "127.0.0.1:3333", "flags over environment");
    assert_eq!(cfg["max_sessions"], 9, "flags over file");
    assert_eq!(cfg["demo"], true);

    // MMVI_CONFIG names the file when --config does not.
    let cfg = print_config(serve().env("MMVI_CONFIG", &file));
    assert_eq!(cfg["listen"], "127.0.0.1:1111");

    // Bad values name their source.
    let out = serve().arg("--print-config").env("MMVI_MAX_SESSIONS", "lots").output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("MMVI_MAX_SESSIONS"));
    std::fs::write(&file, "listen = \"127.0.0.1:1111\"\nmax_sesions = 5\n").unwrap();
    let out = serve().arg("--config").arg(&file).arg("--print-config").output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("max_sesions"));
}

#[test]
fn service_config_refuses_an_open_non_loopback_listen() {
    let out = serve().args(["--listen", "0.0.0.0:0"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--tokens") && err.contains("--insecure"), "{err}");
}

/// GET over a plain TCP socket (this test is synchronous).
fn health(addr: &str) -> Option<String> {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(addr).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(10))).ok()?;
    write!(s, "GET /api/health HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n").ok()?;
    let mut out = String::new();
    s.read_to_string(&mut out).ok()?;
    Some(out)
}

#[test]
fn gpu_service_serve_answers_health_and_stops_on_sigterm() {
    let mut child = serve()
        .args(["--listen", "127.0.0.1:0", "--demo-size", "16"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if let Some(a) = line.strip_prefix("mmvi: listening on http://") {
                let _ = tx.send(a.to_string());
            }
        }
    });
    let addr = match rx.recv_timeout(Duration::from_secs(60)) {
        Ok(a) => a,
        Err(_) => {
            let _ = child.kill();
            panic!("mmvi serve did not say where it listens");
        }
    };
    let h = health(&addr).expect("health answers");
    assert!(h.starts_with("HTTP/1.1 200"), "{h}");
    assert!(h.contains("\"status\":\"ok\""), "{h}");
    let kill = Command::new("kill").args(["-TERM", &child.id().to_string()]).status().unwrap();
    assert!(kill.success());
    let t0 = Instant::now();
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            assert!(status.success(), "exit status after SIGTERM: {status}");
            break;
        }
        if t0.elapsed() > Duration::from_secs(30) {
            let _ = child.kill();
            panic!("mmvi serve did not stop within 30 s of SIGTERM");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}
