//! Hostile uploads (#15 items 7, 8, 10): jobs that would run forever hit their time limit,
//! a cancel and the time limit act inside the reading stage (not only between stages), the
//! job queue has a length, multipart text fields and the file count are bounded, and a token
//! limited to some volumes cannot create others. Nothing is left in the data directory.

use std::io::Write;
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use mmvi::service::Options;
use mmvi::service::backend::TestBackend;
use mmvi::service::config::ServiceConfig;
use mmvi::service::jobs::{Artifact, JobCtx, JobError, Pipeline, UploadInput};
use mmvi_tests::service::*;

const MANIFEST: &str =
    "name = \"t\"\n[[modality]]\nname = \"a\"\npath = \"a.raw\"\ndims = [4, 4, 4]\ntype = \"u8\"\n";

/// A pipeline that never finishes by itself (it reports progress until cancelled).
struct Forever;

impl Pipeline for Forever {
    fn run(&self, _input: &UploadInput, _work_dir: &Path, ctx: &JobCtx) -> Result<Artifact, JobError> {
        loop {
            ctx.progress("clustering", 0.5)?;
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

async fn server(
    tmp: &tempfile::TempDir,
    pipeline: Option<Arc<dyn Pipeline>>,
    edit: impl FnOnce(&mut ServiceConfig),
) -> TestServer {
    let mut cfg = test_config();
    cfg.data_dir = Some(data_dir_in(tmp));
    cfg.shutdown_grace_secs = 1;
    edit(&mut cfg);
    let backend = Some(TestBackend::factory(Duration::from_millis(1)));
    TestServer::start_with(cfg, Options { backend, pipeline, ..Default::default() }).await
}

fn parts<'a>(id: &'a [u8], raw: &'a [u8]) -> Vec<Part<'a>> {
    vec![
        Part { name: "id", file_name: None, data: id },
        Part { name: "manifest", file_name: Some("manifest.toml"), data: MANIFEST.as_bytes() },
        Part { name: "file", file_name: Some("a.raw"), data: raw },
    ]
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_job_that_never_ends_fails_at_its_time_limit_and_the_queue_is_bounded() {
    let tmp = tempfile::tempdir().unwrap();
    let srv = server(&tmp, Some(Arc::new(Forever)), |c| {
        c.job_timeout_secs = 1;
        c.max_queued_jobs = 1;
    })
    .await;
    let data = tmp.path().join("data");
    let before = listing(&data);
    let raw = [1u8; 64];
    let r = upload(srv.addr, None, &parts(b"forever", &raw)).await;
    assert_eq!(r.status, 202, "{}", r.text());
    let url = r.json()["url"].as_str().unwrap().to_string();
    // The queue holds one job: a second upload is refused while the first is open.
    let second = upload(srv.addr, None, &parts(b"second", &raw)).await;
    assert_eq!((second.status, second.error_code().as_str()), (503, "overloaded"), "{}", second.text());
    let job = wait_job(srv.addr, &url, None).await;
    assert_eq!(job["state"], "failed", "{job}");
    assert!(job["error"].as_str().unwrap().contains("time limit of 1 s"), "{job}");
    wait_listing(&data, &before).await;
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_multipart_fields_and_file_counts_are_bounded() {
    let tmp = tempfile::tempdir().unwrap();
    let srv = server(&tmp, None, |c| c.max_upload_files = 4).await;
    let data = tmp.path().join("data");
    let before = listing(&data);
    let raw = [1u8; 64];
    // A 100 KB `id` text field: refused as it streams, not buffered to the upload limit.
    let long = vec![b'a'; 100_000];
    let r = upload(srv.addr, None, &parts(&long, &raw)).await;
    assert_eq!(r.status, 400, "{}", r.text());
    assert!(r.text().contains("id") && r.text().contains("larger than 65536 bytes"), "{}", r.text());
    // Five files where four are allowed.
    let names: Vec<String> = (0..5).map(|i| format!("f{i}.raw")).collect();
    let mut p = vec![Part { name: "id", file_name: None, data: b"many" }];
    for n in &names {
        p.push(Part { name: "file", file_name: Some(n), data: &raw });
    }
    let r = upload(srv.addr, None, &p).await;
    assert_eq!(r.status, 400, "{}", r.text());
    assert!(r.text().contains("more than 4 files"), "{}", r.text());
    wait_listing(&data, &before).await;
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_upload_outside_the_tokens_volume_list_is_forbidden() {
    let tmp = tempfile::tempdir().unwrap();
    let tokens = tmp.path().join("tokens.toml");
    std::fs::write(
        &tokens,
        "[[tokens]]\nname = \"ed\"\ntoken = \"limited-editor-token-0123\"\nrole = \"editor\"\nvolumes = [\"mine\"]\n",
    )
    .unwrap();
    let srv = server(&tmp, Some(Arc::new(Forever)), |c| c.tokens_file = Some(tokens)).await;
    let data = tmp.path().join("data");
    let before = listing(&data);
    let r = upload(srv.addr, Some("limited-editor-token-0123"), &parts(b"theirs", &[1u8; 64])).await;
    assert_eq!((r.status, r.error_code().as_str()), (403, "forbidden"), "{}", r.text());
    wait_listing(&data, &before).await;
    srv.shutdown().await;
}

/// Eight NRRD files whose gzip data inflates to 1 GiB skipped (`byte skip`, the largest
/// allowed) before 64³ u8 voxels each, and the manifest naming them: about 8 MB to upload,
/// 8 GiB to inflate (seconds of reading), a few MB of memory. The stream is one gzip member of
/// 16 MiB of zeros repeated (the NRRD reader reads concatenated members as one stream).
fn inflating_upload() -> (String, Vec<(String, Vec<u8>)>) {
    let mut member = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::best());
    member.write_all(&vec![0u8; 16 << 20]).unwrap();
    let member = member.finish().unwrap();
    let mut nrrd = b"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 64 64 64\nencoding: gzip\nbyte skip: 1073741824\nspacings: 1 1 1\n\n".to_vec();
    for _ in 0..(1 << 30) / (16 << 20) + 1 {
        nrrd.extend_from_slice(&member);
    }
    let mut manifest = String::from("name = \"big\"\n");
    let mut files = Vec::new();
    for i in 0..mmvi::volume::MAX_MODALITIES {
        manifest.push_str(&format!("[[modality]]\nname = \"m{i}\"\npath = \"m{i}.nrrd\"\n"));
        files.push((format!("m{i}.nrrd"), nrrd.clone()));
    }
    (manifest, files)
}

fn inflating_parts<'a>(id: &'a [u8], manifest: &'a str, files: &'a [(String, Vec<u8>)]) -> Vec<Part<'a>> {
    let mut p = vec![
        Part { name: "id", file_name: None, data: id },
        Part { name: "manifest", file_name: Some("manifest.toml"), data: manifest.as_bytes() },
    ];
    p.extend(files.iter().map(|(n, d)| Part { name: "file", file_name: Some(n), data: d }));
    p
}

/// Polls a job until its stage is `stage` (while running); fails if it ends or moves past it.
async fn wait_stage(addr: std::net::SocketAddr, url: &str, stage: &str) {
    let deadline = tokio::time::Instant::now() + WAIT;
    loop {
        let j = get(addr, url, None).await.json();
        if j["stage"] == stage && j["state"] == "running" {
            return;
        }
        let passed = ["resampling", "clustering", "writing", "installing"]
            .iter()
            .any(|s| j["stage"].as_str().unwrap_or("").starts_with(s));
        assert!(
            !j["state"].as_str().is_some_and(|s| ["succeeded", "failed", "cancelled"].contains(&s)),
            "{j}"
        );
        assert!(!passed, "the job passed `{stage}` before the test saw it: {j}");
        assert!(tokio::time::Instant::now() < deadline, "the job never reached `{stage}`: {j}");
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_cancel_acts_inside_the_reading_stage_of_a_huge_inflating_upload() {
    let tmp = tempfile::tempdir().unwrap();
    let srv = server(&tmp, None, |_| {}).await;
    let data = tmp.path().join("data");
    let before = listing(&data);
    let (manifest, files) = inflating_upload();
    let r = upload(srv.addr, None, &inflating_parts(b"big", &manifest, &files)).await;
    assert_eq!(r.status, 202, "{}", r.text());
    let url = r.json()["url"].as_str().unwrap().to_string();
    wait_stage(srv.addr, &url, "reading").await;
    let c = http(srv.addr, "DELETE", &url, &[], b"").await;
    assert_eq!(c.status, 200, "{}", c.text());
    // Reading all eight files takes seconds; the cancel ends it inside the first ones, so the
    // job ends in the stage it was in (before, it acted only at the next stage).
    let job = wait_job(srv.addr, &url, None).await;
    assert_eq!((job["state"].as_str(), job["stage"].as_str()), (Some("cancelled"), Some("reading")), "{job}");
    assert_eq!(job["error"], "cancelled", "{job}");
    wait_listing(&data, &before).await;
    assert_eq!(get(srv.addr, "/api/volumes/big", None).await.status, 404);
    // The server is fine after: a small upload goes through the real pipeline.
    let ok = upload(srv.addr, None, &parts(b"small", &[7u8; 64])).await;
    assert_eq!(ok.status, 202, "{}", ok.text());
    let job = wait_job(srv.addr, ok.json()["url"].as_str().unwrap(), None).await;
    assert_eq!(job["state"], "succeeded", "{job}");
    assert_eq!(listing(&data), vec!["small.mmvi"]);
    let m = get(srv.addr, "/metrics", None).await.text();
    assert!(m.contains("mmvi_jobs_total{state=\"cancelled\"} 1"), "{m}");
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_time_limit_acts_inside_the_reading_stage() {
    let tmp = tempfile::tempdir().unwrap();
    let srv = server(&tmp, None, |c| c.job_timeout_secs = 1).await;
    let data = tmp.path().join("data");
    let before = listing(&data);
    let (manifest, files) = inflating_upload();
    let r = upload(srv.addr, None, &inflating_parts(b"big", &manifest, &files)).await;
    assert_eq!(r.status, 202, "{}", r.text());
    let job = wait_job(srv.addr, r.json()["url"].as_str().unwrap(), None).await;
    assert_eq!((job["state"].as_str(), job["stage"].as_str()), (Some("failed"), Some("reading")), "{job}");
    assert!(job["error"].as_str().unwrap().contains("time limit of 1 s"), "{job}");
    wait_listing(&data, &before).await;
    srv.shutdown().await;
}
