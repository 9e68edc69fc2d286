//! Uploads and jobs over real sockets: an upload becomes a job that completes and the new
//! volume renders; truncated files fail the job; cut-off requests, bad forms, cancel and
//! shutdown leave the data directory exactly as it was.

use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use mmvi::service::Options;
use mmvi::service::backend::TestBackend;
use mmvi::service::jobs::{Artifact, JobCtx, JobError, Pipeline, UploadInput};
use mmvi_tests::service::*;
use serde_json::json;

const MANIFEST: &str = "name = \"tiny\"\n[[modality]]\nname = \"a\"\npath = \"a.raw\"\ndims = [4, 4, 4]\ntype = \"u8\"\nspacing = [1.0, 1.0, 1.0]\n";

fn raw_bytes() -> Vec<u8> {
    (0..64u8).map(|i| i * 3).collect()
}

async fn server_with(
    tmp: &tempfile::TempDir,
    pipeline: Option<Arc<dyn Pipeline>>,
    max_upload: usize,
) -> TestServer {
    let mut cfg = test_config();
    cfg.data_dir = Some(data_dir_in(tmp));
    cfg.max_upload_bytes = max_upload;
    cfg.shutdown_grace_secs = 1;
    let options = Options {
        backend: Some(TestBackend::factory(Duration::from_millis(1))),
        pipeline,
        ..Default::default()
    };
    TestServer::start_with(cfg, options).await
}

fn parts<'a>(id: &'a [u8], manifest: &'a [u8], file: &'a str, data: &'a [u8]) -> Vec<Part<'a>> {
    vec![
        Part { name: "id", file_name: None, data: id },
        Part { name: "manifest", file_name: Some("manifest.toml"), data: manifest },
        Part { name: "file", file_name: Some(file), data },
    ]
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn service_upload_completes_a_job_and_the_new_volume_renders() {
    let tmp = tempfile::tempdir().unwrap();
    let srv = server_with(&tmp, None, 1 << 20).await;
    let raw = raw_bytes();
    let r = upload(srv.addr, None, &parts(b"tiny", MANIFEST.as_bytes(), "a.raw", &raw)).await;
    assert_eq!(r.status, 202, "{}", r.text());
    assert!(r.header("location").unwrap().starts_with("/api/jobs/"));
    let body = r.json();
    assert_eq!(body["job"]["volume"], "tiny");
    let job = wait_job(srv.addr, body["url"].as_str().unwrap(), None).await;
    assert_eq!(job["state"], "succeeded", "{job}");
    assert_eq!(job["progress"], 1.0);
    assert_eq!(listing(&tmp.path().join("data")), vec!["tiny"], "the volume folder, nothing else");
    let v = get(srv.addr, "/api/volumes/tiny", None).await;
    assert_eq!(v.status, 200, "{}", v.text());
    assert_eq!(v.json()["modalities"][0]["name"], "a");
    let img =
        post_json(srv.addr, "/api/render", None, &json!({"volume": "tiny", "width": 24, "height": 24})).await;
    assert_eq!(img.status, 200, "{}", img.text());
    image::load_from_memory(&img.body).expect("the new volume renders");
    // The id is taken now.
    let again = upload(srv.addr, None, &parts(b"tiny", MANIFEST.as_bytes(), "a.raw", &raw)).await;
    assert_eq!((again.status, again.error_code().as_str()), (409, "conflict"));
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn service_upload_truncated_files_fail_the_job_and_leave_the_data_dir_unchanged() {
    let tmp = tempfile::tempdir().unwrap();
    let srv = server_with(&tmp, None, 64 << 20).await;
    let data = tmp.path().join("data");
    let before = listing(&data);
    // A raw file shorter than its manifest says.
    let raw = raw_bytes();
    let r = upload(srv.addr, None, &parts(b"short", MANIFEST.as_bytes(), "a.raw", &raw[..40])).await;
    assert_eq!(r.status, 202, "{}", r.text());
    let job = wait_job(srv.addr, r.json()["url"].as_str().unwrap(), None).await;
    assert_eq!(job["state"], "failed", "{job}");
    let err = job["error"].as_str().unwrap();
    assert!(err.contains("truncated") || err.contains("bytes"), "{err}");
    wait_listing(&data, &before).await;
    // The shared ch2 file cut in half: corrupt gzip.
    let ch2 = std::fs::read(mmvi_tests::shared_data("ch2.nii.gz")).unwrap();
    let manifest = "name = \"ch2\"\n[[modality]]\nname = \"T1\"\npath = \"ch2.nii.gz\"\n";
    let r = upload(srv.addr, None, &parts(b"ch2", manifest.as_bytes(), "ch2.nii.gz", &ch2[..ch2.len() / 2]))
        .await;
    assert_eq!(r.status, 202, "{}", r.text());
    let job = wait_job(srv.addr, r.json()["url"].as_str().unwrap(), None).await;
    assert_eq!(job["state"], "failed", "{job}");
    wait_listing(&data, &before).await;
    assert_eq!(get(srv.addr, "/api/volumes/ch2", None).await.status, 404);
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn service_upload_of_the_shared_ch2_completes_and_renders() {
    let tmp = tempfile::tempdir().unwrap();
    let srv = server_with(&tmp, None, 64 << 20).await;
    let ch2 = std::fs::read(mmvi_tests::shared_data("ch2.nii.gz")).unwrap();
    let manifest = "name = \"colin\"\n[[modality]]\nname = \"T1\"\npath = \"ch2.nii.gz\"\n";
    let r = upload(srv.addr, None, &parts(b"ch2", manifest.as_bytes(), "ch2.nii.gz", &ch2)).await;
    assert_eq!(r.status, 202, "{}", r.text());
    let job = wait_job(srv.addr, r.json()["url"].as_str().unwrap(), None).await;
    assert_eq!(job["state"], "succeeded", "{job}");
    let v = get(srv.addr, "/api/volumes/ch2", None).await.json();
    assert_eq!(v["dims"], json!([181, 217, 181]));
    assert_eq!(v["modalities"][0]["name"], "T1");
    let img =
        post_json(srv.addr, "/api/render", None, &json!({"volume": "ch2", "width": 32, "height": 32})).await;
    assert_eq!(img.status, 200, "{}", img.text());
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn service_upload_cut_off_and_malformed_requests_are_4xx_and_leave_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let srv = server_with(&tmp, None, 4096).await;
    let a = srv.addr;
    let data = tmp.path().join("data");
    let before = listing(&data);
    let raw = raw_bytes();

    // The request body stops half-way.
    let (ct, body) = multipart(&parts(b"cut", MANIFEST.as_bytes(), "a.raw", &raw));
    if let Some(r) = http_truncated(a, "/api/volumes", &[("Content-Type", &ct)], &body, body.len() / 2).await
    {
        assert_eq!(r.status, 400, "{}", r.text());
    }
    wait_listing(&data, &before).await;

    let big = vec![7u8; 10_000];
    let bad_manifest = "[[modality]]\nname = \"a\"\npath = \"../../etc/passwd\"\n";
    let cases: Vec<(u16, &str, Vec<Part<'_>>)> = vec![
        (
            400,
            "invalid",
            vec![
                Part { name: "manifest", file_name: None, data: MANIFEST.as_bytes() },
                Part { name: "file", file_name: Some("a.raw"), data: &raw },
            ],
        ),
        (400, "invalid", parts(b"../evil", MANIFEST.as_bytes(), "a.raw", &raw)),
        (400, "invalid", parts(b".hidden", MANIFEST.as_bytes(), "a.raw", &raw)),
        (400, "invalid", parts(b"ok", MANIFEST.as_bytes(), "../a.raw", &raw)),
        (400, "invalid", parts(b"ok", MANIFEST.as_bytes(), "manifest.toml", &raw)),
        (400, "invalid", parts(b"ok", bad_manifest.as_bytes(), "a.raw", &raw)),
        (400, "invalid", parts(b"ok", b"this is [not toml", "a.raw", &raw)),
        (400, "invalid", vec![Part { name: "id", file_name: None, data: b"ok" }]),
        (
            400,
            "invalid",
            vec![
                Part { name: "id", file_name: None, data: b"ok" },
                Part { name: "mystery", file_name: None, data: b"?" },
            ],
        ),
        (413, "payload_too_large", parts(b"big", MANIFEST.as_bytes(), "a.raw", &big)),
    ];
    for (status, code, p) in &cases {
        let r = upload(a, None, p).await;
        assert_eq!((r.status, r.error_code().as_str()), (*status, *code), "{}", r.text());
        wait_listing(&data, &before).await;
    }
    // Not multipart at all.
    let r = post_json(a, "/api/volumes", None, &json!({"id": "x"})).await;
    assert_eq!((r.status, r.error_code().as_str()), (400, "bad_request"));
    // A failed manifest (names no such file) fails the job, not the server.
    let r = upload(
        a,
        None,
        &parts(b"nofile", "[[modality]]\nname = \"a\"\npath = \"a.raw\"\n".as_bytes(), "b.raw", &raw),
    )
    .await;
    assert_eq!(r.status, 400, "the manifest names a.raw, which was not uploaded: {}", r.text());
    wait_listing(&data, &before).await;
    srv.shutdown().await;
}

/// A pipeline that works (slowly) until cancelled.
struct Slow;

impl Pipeline for Slow {
    fn run(&self, input: &UploadInput, work_dir: &Path, ctx: &JobCtx) -> Result<Artifact, JobError> {
        std::fs::write(work_dir.join("partial.mmvi"), b"half-written")
            .map_err(|e| JobError::Failed(e.to_string()))?;
        for i in 0..400 {
            ctx.progress("clustering", i as f64 / 400.0)?;
            std::thread::sleep(Duration::from_millis(25));
        }
        Ok(Artifact { path: work_dir.join("partial.mmvi"), install_name: format!("{}.mmvi", input.id) })
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn service_upload_cancel_and_shutdown_clean_up() {
    let tmp = tempfile::tempdir().unwrap();
    let srv = server_with(&tmp, Some(Arc::new(Slow)), 1 << 20).await;
    let data = tmp.path().join("data");
    let before = listing(&data);
    let raw = raw_bytes();
    let r = upload(srv.addr, None, &parts(b"slow", MANIFEST.as_bytes(), "a.raw", &raw)).await;
    assert_eq!(r.status, 202);
    let url = r.json()["url"].as_str().unwrap().to_string();
    // Running, with progress, and its work folder is hidden from the listing.
    loop {
        let j = get(srv.addr, &url, None).await.json();
        if j["state"] == "running" && j["progress"].as_f64().unwrap() > 0.0 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let vols = get(srv.addr, "/api/volumes", None).await.json();
    assert!(vols["volumes"].as_array().unwrap().is_empty(), "{vols}");
    let c = http(srv.addr, "DELETE", &url, &[], b"").await;
    assert_eq!(c.status, 200);
    let job = wait_job(srv.addr, &url, None).await;
    assert_eq!(job["state"], "cancelled");
    wait_listing(&data, &before).await;
    let m = get(srv.addr, "/metrics", None).await.text();
    assert!(m.contains("mmvi_jobs_total{state=\"cancelled\"} 1"), "{m}");

    // Shutdown while a job runs: it is cancelled after the grace period and cleans up.
    let r = upload(srv.addr, None, &parts(b"slow2", MANIFEST.as_bytes(), "a.raw", &raw)).await;
    assert_eq!(r.status, 202);
    let url = r.json()["url"].as_str().unwrap().to_string();
    loop {
        if get(srv.addr, &url, None).await.json()["state"] == "running" {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let state = srv.state().clone();
    srv.shutdown().await;
    wait_listing(&data, &before).await;
    drop(state);
}
