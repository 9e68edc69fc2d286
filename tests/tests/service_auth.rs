//! Tokens and roles over real sockets (the real renderer on the test adapter): no or wrong token refused (REST and WebSocket), viewer
//! may view and render but not upload, editor may upload, admin may delete, access lists hide
//! volumes; an open server refuses a non-loopback address unless `--insecure`.

use std::time::Duration;

use mmvi::service::backend::TestBackend;
use mmvi::service::{AppState, Options, ServiceError};
use mmvi_tests::service::*;
use serde_json::json;

const VIEWER: &str = "viewer-token-0123456789";
const LIMITED: &str = "limited-viewer-token-0123";
const EDITOR: &str = "editor-token-0123456789";
const ADMIN: &str = "admin-token-0123456789";

fn tokens_file(dir: &std::path::Path) -> std::path::PathBuf {
    let p = dir.join("tokens.toml");
    std::fs::write(
        &p,
        format!(
            r#"
[[tokens]]
name = "vera"
token = "{VIEWER}"
role = "viewer"

[[tokens]]
name = "lim"
token = "{LIMITED}"
role = "viewer"
volumes = ["other"]

[[tokens]]
name = "ed"
token = "{EDITOR}"
role = "editor"

[[tokens]]
name = "ada"
token = "{ADMIN}"
role = "admin"
"#
        ),
    )
    .unwrap();
    p
}

const MANIFEST: &str = "name = \"tiny\"\n[[modality]]\nname = \"a\"\npath = \"a.raw\"\ndims = [4, 4, 4]\ntype = \"u8\"\nspacing = [1.0, 1.0, 1.0]\n";

fn raw_bytes() -> Vec<u8> {
    (0..64u8).map(|i| i * 3).collect()
}

/// The real renderer; volumes `demo` (phantom) and `other` (in memory); a data directory.
async fn server(tmp: &tempfile::TempDir) -> TestServer {
    let mut cfg = test_config();
    cfg.tokens_file = Some(tokens_file(tmp.path()));
    cfg.data_dir = Some(data_dir_in(tmp));
    cfg.demo = true;
    let options =
        Options { memory_volumes: vec![("other".into(), tiny_volume("other", 8))], ..gpu_options() };
    TestServer::start_with(cfg, options).await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn gpu_service_auth_rest_roles_and_access_lists() {
    let tmp = tempfile::tempdir().unwrap();
    let srv = server(&tmp).await;
    let a = srv.addr;
    // Health, metrics and the API document stay open (probes and scrapers carry no token).
    assert_eq!(get(a, "/api/health", None).await.status, 200);
    assert_eq!(get(a, "/metrics", None).await.status, 200);

    for token in [None, Some("wrong-token-0123456789"), Some("")] {
        let r = get(a, "/api/volumes", token).await;
        assert_eq!(r.status, 401, "{token:?}");
        assert_eq!(r.error_code(), "unauthorized");
        assert!(r.header("www-authenticate").is_some());
        let r =
            post_json(a, "/api/render", token, &json!({"volume": "other", "width": 8, "height": 8})).await;
        assert_eq!(r.status, 401);
    }
    // ?token= works too (links, browsers).
    assert_eq!(get(a, &format!("/api/volumes?token={VIEWER}"), None).await.status, 200);

    let all = get(a, "/api/volumes", Some(VIEWER)).await.json();
    let ids: Vec<&str> =
        all["volumes"].as_array().unwrap().iter().map(|v| v["id"].as_str().unwrap()).collect();
    assert_eq!(ids, vec!["demo", "other"]);
    let r =
        post_json(a, "/api/render", Some(VIEWER), &json!({"volume": "other", "width": 8, "height": 8})).await;
    assert_eq!(r.status, 200, "{}", r.text());

    // The access list: only `other`; `demo` looks like it does not exist.
    let lim = get(a, "/api/volumes", Some(LIMITED)).await.json();
    assert_eq!(lim["volumes"].as_array().unwrap().len(), 1);
    assert_eq!(lim["volumes"][0]["id"], "other");
    let r = get(a, "/api/volumes/demo", Some(LIMITED)).await;
    assert_eq!((r.status, r.error_code().as_str()), (404, "volume_not_found"));
    let r =
        post_json(a, "/api/render", Some(LIMITED), &json!({"volume": "demo", "width": 8, "height": 8})).await;
    assert_eq!(r.status, 404);

    // A viewer cannot upload; an editor can.
    let raw = raw_bytes();
    let parts = [
        Part { name: "id", file_name: None, data: b"tiny" },
        Part { name: "manifest", file_name: None, data: MANIFEST.as_bytes() },
        Part { name: "file", file_name: Some("a.raw"), data: &raw },
    ];
    let data_dir = tmp.path().join("data");
    let before = listing(&data_dir);
    let r = upload(a, Some(VIEWER), &parts).await;
    assert_eq!((r.status, r.error_code().as_str()), (403, "forbidden"));
    let r = upload(a, None, &parts).await;
    assert_eq!(r.status, 401);
    wait_listing(&data_dir, &before).await;
    let r = upload(a, Some(EDITOR), &parts).await;
    assert_eq!(r.status, 202, "{}", r.text());
    let url = r.json()["url"].as_str().unwrap().to_string();
    // Jobs are visible to their owner and admins only.
    assert_eq!(get(a, &url, Some(VIEWER)).await.status, 404);
    let job = wait_job(a, &url, Some(EDITOR)).await;
    assert_eq!(job["state"], "succeeded", "{job}");
    assert_eq!(get(a, &url, Some(ADMIN)).await.status, 200);

    // Only an admin deletes.
    let r =
        http(a, "DELETE", "/api/volumes/tiny", &[("Authorization", &format!("Bearer {EDITOR}"))], b"").await;
    assert_eq!((r.status, r.error_code().as_str()), (403, "forbidden"));
    let r =
        http(a, "DELETE", "/api/volumes/demo", &[("Authorization", &format!("Bearer {ADMIN}"))], b"").await;
    assert_eq!(r.status, 403, "built-in volumes cannot be deleted");
    let r =
        http(a, "DELETE", "/api/volumes/tiny", &[("Authorization", &format!("Bearer {ADMIN}"))], b"").await;
    assert_eq!(r.status, 200, "{}", r.text());
    wait_listing(&data_dir, &before).await;
    assert_eq!(get(a, "/api/volumes/tiny", Some(ADMIN)).await.status, 404);
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn gpu_service_auth_websocket_tokens() {
    let tmp = tempfile::tempdir().unwrap();
    let srv = server(&tmp).await;
    // No token: error, then the server closes (1008 policy).
    for hello in [
        json!({"type": "hello", "volume": "other"}),
        json!({"type": "hello", "volume": "other", "token": "wrong-token-0123456789"}),
        json!({"type": "hello", "volume": "other", "token": 42}),
    ] {
        let mut c = WsClient::connect(&srv.ws_url()).await;
        c.send(&hello).await;
        assert_eq!(c.expect_error().await["code"], "unauthorized", "{hello}");
        loop {
            if let Event::Closed(code) = c.next().await {
                assert_eq!(code, Some(1008));
                break;
            }
        }
    }
    // A wrong token on the upgrade is refused before the upgrade.
    match tokio_tungstenite::connect_async(format!("{}?token=wrong-token-0123456789", srv.ws_url())).await {
        Err(tokio_tungstenite::tungstenite::Error::Http(resp)) => assert_eq!(resp.status().as_u16(), 401),
        other => panic!("expected 401, got {other:?}"),
    }
    // Token in hello.
    let mut c = WsClient::connect(&srv.ws_url()).await;
    let ready = c
        .hello(json!({"type": "hello", "volume": "other", "token": VIEWER, "width": 16, "height": 16}))
        .await;
    assert_eq!(ready["role"], "viewer");
    c.next_frame().await;
    // Token on the upgrade URL; the access list applies.
    let mut c = WsClient::connect(&format!("{}?token={LIMITED}", srv.ws_url())).await;
    c.send(&json!({"type": "hello", "volume": "demo"})).await;
    assert_eq!(c.expect_error().await["code"], "volume_not_found");
    c.hello(json!({"type": "hello", "volume": "other", "width": 16, "height": 16})).await;
    c.next_frame().await;
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn service_auth_open_server_refuses_non_loopback_unless_insecure() {
    let mut cfg = test_config();
    cfg.listen = "0.0.0.0:0".parse().unwrap();
    let options = || Options { backend: Some(TestBackend::factory(Duration::ZERO)), ..Default::default() };
    // Refused before anything starts (no render thread, no socket).
    match AppState::new(cfg.clone(), options()) {
        Err(ServiceError::Insecure(_)) => {}
        Err(e) => panic!("expected Insecure, got {e}"),
        Ok(_) => panic!("an open server must not listen on 0.0.0.0"),
    }
    cfg.insecure = true;
    let srv = TestServer::start_with(cfg, options()).await;
    let local = std::net::SocketAddr::from(([127, 0, 0, 1], srv.addr.port()));
    assert_eq!(get(local, "/api/health", None).await.status, 200);
    srv.shutdown().await;
    // With a tokens file, 0.0.0.0 is fine.
    let tmp = tempfile::tempdir().unwrap();
    let mut cfg = test_config();
    cfg.listen = "0.0.0.0:0".parse().unwrap();
    cfg.tokens_file = Some(tokens_file(tmp.path()));
    let srv = TestServer::start_with(cfg, options()).await;
    srv.shutdown().await;
}
