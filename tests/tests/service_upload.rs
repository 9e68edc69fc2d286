//! Uploads and jobs over real sockets: an upload becomes a transform job that completes and
//! the new `.mmvi` volume renders; truncated files fail the job; cut-off requests, bad forms,
//! cancel and shutdown leave the data directory exactly as it was.
//!
//! `gpu_*` tests render with the real renderer on the test adapter (lavapipe).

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

/// A server with a data directory: the real renderer when `gpu`, else the CPU test backend.
async fn server_with(
    tmp: &tempfile::TempDir,
    pipeline: Option<Arc<dyn Pipeline>>,
    max_upload: usize,
    gpu: bool,
) -> TestServer {
    let mut cfg = test_config();
    cfg.data_dir = Some(data_dir_in(tmp));
    cfg.max_upload_bytes = max_upload;
    cfg.shutdown_grace_secs = 1;
    let backend =
        if gpu { gpu_options().backend } else { Some(TestBackend::factory(Duration::from_millis(1))) };
    TestServer::start_with(cfg, Options { backend, pipeline, ..Default::default() }).await
}

fn parts<'a>(id: &'a [u8], manifest: &'a [u8], file: &'a str, data: &'a [u8]) -> Vec<Part<'a>> {
    vec![
        Part { name: "id", file_name: None, data: id },
        Part { name: "manifest", file_name: Some("manifest.toml"), data: manifest },
        Part { name: "file", file_name: Some(file), data },
    ]
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn gpu_service_upload_completes_a_transform_job_and_the_new_volume_renders() {
    let tmp = tempfile::tempdir().unwrap();
    let srv = server_with(&tmp, None, 1 << 20, true).await;
    let raw = raw_bytes();
    let mut p = parts(b"tiny", MANIFEST.as_bytes(), "a.raw", &raw);
    p.push(Part { name: "clusters", file_name: None, data: b"8" });
    let r = upload(srv.addr, None, &p).await;
    assert_eq!(r.status, 202, "{}", r.text());
    assert!(r.header("location").unwrap().starts_with("/api/jobs/"));
    let body = r.json();
    assert_eq!(body["job"]["volume"], "tiny");
    let job = wait_job(srv.addr, body["url"].as_str().unwrap(), None).await;
    assert_eq!(job["state"], "succeeded", "{job}");
    assert_eq!(job["progress"], 1.0);
    assert_eq!(listing(&tmp.path().join("data")), vec!["tiny.mmvi"], "the .mmvi file, nothing else");
    let v = get(srv.addr, "/api/volumes/tiny", None).await;
    assert_eq!(v.status, 200, "{}", v.text());
    let v = v.json();
    assert_eq!((v["source"].as_str(), v["clusters"].as_u64()), (Some("mmvi"), Some(8)));
    assert_eq!(v["modalities"][0]["name"], "a");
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
async fn gpu_service_upload_truncated_files_fail_the_job_and_leave_the_data_dir_unchanged() {
    let tmp = tempfile::tempdir().unwrap();
    let srv = server_with(&tmp, None, 64 << 20, true).await;
    let data = tmp.path().join("data");
    let before = listing(&data);
    // A raw file shorter than its manifest says.
    let raw = raw_bytes();
    let r = upload(srv.addr, None, &parts(b"short", MANIFEST.as_bytes(), "a.raw", &raw[..40])).await;
    assert_eq!(r.status, 202, "{}", r.text());
    let job = wait_job(srv.addr, r.json()["url"].as_str().unwrap(), None).await;
    assert_eq!(job["state"], "failed", "{job}");
    let err = job["error"].as_str().unwrap();
    assert!(err.contains("truncated"), "{err}");
    wait_listing(&data, &before).await;
    // The shared ch2 file cut in half: its gzip stream ends early.
    let ch2 = std::fs::read(mmvi_tests::test_data("ch2.nii.gz")).unwrap();
    let manifest = "name = \"ch2\"\n[[modality]]\nname = \"T1\"\npath = \"ch2.nii.gz\"\n";
    let r = upload(srv.addr, None, &parts(b"ch2", manifest.as_bytes(), "ch2.nii.gz", &ch2[..ch2.len() / 2]))
        .await;
    assert_eq!(r.status, 202, "{}", r.text());
    let job = wait_job(srv.addr, r.json()["url"].as_str().unwrap(), None).await;
    assert_eq!(job["state"], "failed", "{job}");
    assert!(job["error"].as_str().unwrap().contains("ch2.nii.gz"), "{job}");
    wait_listing(&data, &before).await;
    assert_eq!(get(srv.addr, "/api/volumes/ch2", None).await.status, 404);
    let m = get(srv.addr, "/metrics", None).await.text();
    assert!(m.contains("mmvi_jobs_total{state=\"failed\"} 2"), "{m}");
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn gpu_service_upload_of_the_shared_ch2_files_completes_and_renders() {
    let tmp = tempfile::tempdir().unwrap();
    let srv = server_with(&tmp, None, 64 << 20, true).await;
    let ch2 = std::fs::read(mmvi_tests::test_data("ch2.nii.gz")).unwrap();
    let bet = std::fs::read(mmvi_tests::test_data("ch2bet.nii.gz")).unwrap();
    let manifest = "name = \"colin\"\n[[modality]]\nname = \"T1\"\npath = \"ch2.nii.gz\"\n\n[[modality]]\nname = \"brain\"\npath = \"ch2bet.nii.gz\"\n";
    let p = [
        Part { name: "id", file_name: None, data: b"ch2" },
        Part { name: "manifest", file_name: Some("manifest.toml"), data: manifest.as_bytes() },
        Part { name: "file", file_name: Some("ch2.nii.gz"), data: &ch2 },
        Part { name: "file", file_name: Some("ch2bet.nii.gz"), data: &bet },
        Part { name: "clusters", file_name: None, data: b"512" },
    ];
    let r = upload(srv.addr, None, &p).await;
    assert_eq!(r.status, 202, "{}", r.text());
    let url = r.json()["url"].as_str().unwrap().to_string();
    // Progress is reported on the way.
    let mut stages = std::collections::BTreeSet::new();
    let job = loop {
        let j = get(srv.addr, &url, None).await.json();
        stages.insert(j["stage"].as_str().unwrap_or("").to_string());
        if ["succeeded", "failed", "cancelled"].contains(&j["state"].as_str().unwrap_or("")) {
            break j;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    assert_eq!(job["state"], "succeeded", "{job}");
    assert!(stages.len() >= 2, "progress stages seen: {stages:?}");
    assert_eq!(listing(&tmp.path().join("data")), vec!["ch2.mmvi"]);
    let v = get(srv.addr, "/api/volumes/ch2", None).await.json();
    assert_eq!(v["dims"], json!([181, 217, 181]));
    let k = v["clusters"].as_u64().unwrap();
    assert!(
        (1..=512).contains(&k),
        "at most the 512 clusters asked for (fewer when fewer distinct vectors exist): {k}"
    );
    let names: Vec<&str> =
        v["modalities"].as_array().unwrap().iter().map(|m| m["name"].as_str().unwrap()).collect();
    assert_eq!(names, vec!["T1", "brain"]);
    let img =
        post_json(srv.addr, "/api/render", None, &json!({"volume": "ch2", "width": 64, "height": 64})).await;
    assert_eq!(img.status, 200, "{}", img.text());
    let img = image::load_from_memory(&img.body).unwrap().to_rgba8();
    assert!(img.pixels().any(|p| p.0[0] > 20), "the head shows up");
    // A session on the new volume gets frames too.
    let mut c = WsClient::connect(&srv.ws_url()).await;
    let ready = c.hello(json!({"type": "hello", "volume": "ch2", "width": 48, "height": 48})).await;
    assert_eq!(ready["volume"]["id"], "ch2");
    c.next_frame().await.decode();
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn service_upload_without_a_manifest_takes_each_file_as_a_modality() {
    let tmp = tempfile::tempdir().unwrap();
    let srv = server_with(&tmp, None, 64 << 20, false).await;
    let label = std::fs::read(mmvi_tests::test_data("brain1_label.nrrd")).unwrap();
    let p = [
        Part { name: "id", file_name: None, data: b"lesion" },
        Part { name: "file", file_name: Some("brain1_label.nrrd"), data: &label },
        Part { name: "clusters", file_name: None, data: b"4" },
    ];
    let r = upload(srv.addr, None, &p).await;
    assert_eq!(r.status, 202, "{}", r.text());
    let job = wait_job(srv.addr, r.json()["url"].as_str().unwrap(), None).await;
    assert_eq!(job["state"], "succeeded", "{job}");
    let v = get(srv.addr, "/api/volumes/lesion", None).await.json();
    assert_eq!(v["modalities"][0]["name"], "brain1_label");
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn service_upload_cut_off_and_malformed_requests_are_4xx_and_leave_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let srv = server_with(&tmp, None, 4096, false).await;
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
        (400, "invalid", {
            let mut p = parts(b"ok", MANIFEST.as_bytes(), "a.raw", &raw);
            p.push(Part { name: "clusters", file_name: None, data: b"0" });
            p
        }),
        (400, "invalid", {
            let mut p = parts(b"ok", MANIFEST.as_bytes(), "a.raw", &raw);
            p.push(Part { name: "clusters", file_name: None, data: b"many" });
            p
        }),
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
    let srv = server_with(&tmp, Some(Arc::new(Slow)), 1 << 20, false).await;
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

/// `dir` as a zip archive with its files under `prefix/` (what zipping a folder gives).
fn zip_folder(dir: &Path, prefix: &str) -> Vec<u8> {
    use std::io::Write;
    let mut z = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let opts = zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Deflated);
    let mut names: Vec<_> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()).collect();
    names.sort();
    for p in names {
        z.start_file(format!("{prefix}/{}", p.file_name().unwrap().to_string_lossy()), opts).unwrap();
        z.write_all(&std::fs::read(&p).unwrap()).unwrap();
    }
    z.finish().unwrap().into_inner()
}

fn dicom_fixture() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/dicom/ct_series")
}

/// A DICOM series zipped as one file is unpacked by the job and read as a series, alone (the
/// modality named after the zip) and through a manifest naming the unpacked folder.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn service_upload_of_a_zipped_dicom_series_is_unpacked_and_read() {
    let tmp = tempfile::tempdir().unwrap();
    let srv = server_with(&tmp, None, 64 << 20, false).await;
    let zipped = zip_folder(&dicom_fixture(), "series");
    let p = [
        Part { name: "id", file_name: None, data: b"ct" },
        Part { name: "file", file_name: Some("ct.zip"), data: &zipped },
        Part { name: "clusters", file_name: None, data: b"4" },
    ];
    let r = upload(srv.addr, None, &p).await;
    assert_eq!(r.status, 202, "{}", r.text());
    let job = wait_job(srv.addr, r.json()["url"].as_str().unwrap(), None).await;
    assert_eq!(job["state"], "succeeded", "{job}");
    let v = get(srv.addr, "/api/volumes/ct", None).await.json();
    assert_eq!(v["modalities"][0]["name"], "ct", "{v}");
    assert_eq!(v["modalities"][0]["unit"], "HU", "{v}");
    let manifest = b"name = \"ct2\"\n[[modality]]\nname = \"CT\"\npath = \"scan/series\"\n";
    let p = [
        Part { name: "id", file_name: None, data: b"ct2" },
        Part { name: "manifest", file_name: Some("manifest.toml"), data: manifest },
        Part { name: "file", file_name: Some("scan.zip"), data: &zipped },
        Part { name: "clusters", file_name: None, data: b"4" },
    ];
    let r = upload(srv.addr, None, &p).await;
    assert_eq!(r.status, 202, "{}", r.text());
    let job = wait_job(srv.addr, r.json()["url"].as_str().unwrap(), None).await;
    assert_eq!(job["state"], "succeeded", "{job}");
    let v = get(srv.addr, "/api/volumes/ct2", None).await.json();
    assert_eq!(v["modalities"][0]["name"], "CT", "{v}");
    srv.shutdown().await;
}

/// `dir` as a zip archive, subfolders too, its files under `prefix/`.
fn zip_tree(dir: &Path, prefix: &str) -> Vec<u8> {
    use std::io::Write;
    fn add(z: &mut zip::ZipWriter<std::io::Cursor<Vec<u8>>>, dir: &Path, prefix: &str) {
        let opts =
            zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Deflated);
        let mut names: Vec<_> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()).collect();
        names.sort();
        for p in names {
            let name = format!("{prefix}/{}", p.file_name().unwrap().to_string_lossy());
            if p.is_dir() {
                add(z, &p, &name);
            } else {
                z.start_file(name, opts).unwrap();
                z.write_all(&std::fs::read(&p).unwrap()).unwrap();
            }
        }
    }
    let mut z = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    add(&mut z, dir, prefix);
    z.finish().unwrap().into_inner()
}

/// An OME-Zarr folder zipped as one file (`cells.ome.zarr/` inside `cells.zip`) is unpacked
/// and read as one modality per channel, named from the channel labels.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn service_upload_of_a_zipped_ome_zarr_gives_one_modality_per_channel() {
    let tmp = tempfile::tempdir().unwrap();
    let srv = server_with(&tmp, None, 64 << 20, false).await;
    let image = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/ome_zarr/three_channels_v04.zarr");
    let zipped = zip_tree(&image, "cells.ome.zarr");
    let p = [
        Part { name: "id", file_name: None, data: b"cells" },
        Part { name: "file", file_name: Some("cells.zip"), data: &zipped },
        Part { name: "clusters", file_name: None, data: b"4" },
    ];
    let r = upload(srv.addr, None, &p).await;
    assert_eq!(r.status, 202, "{}", r.text());
    let job = wait_job(srv.addr, r.json()["url"].as_str().unwrap(), None).await;
    assert_eq!(job["state"], "succeeded", "{job}");
    let v = get(srv.addr, "/api/volumes/cells", None).await.json();
    let names: Vec<&str> =
        v["modalities"].as_array().unwrap().iter().map(|m| m["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["DAPI", "GFP", "mCherry"], "{v}");
    srv.shutdown().await;
}

/// A zip whose entry climbs out of its folder fails the job naming the entry, writes nothing
/// outside, and leaves the data directory as it was.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn service_upload_a_zip_entry_outside_its_folder_fails_the_job_and_leaves_nothing() {
    use std::io::Write;
    let tmp = tempfile::tempdir().unwrap();
    let srv = server_with(&tmp, None, 64 << 20, false).await;
    let mut z = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    z.start_file("../../escaped.dcm", zip::write::SimpleFileOptions::default()).unwrap();
    z.write_all(b"x").unwrap();
    let bad = z.finish().unwrap().into_inner();
    let before = listing(&tmp.path().join("data"));
    let p = [
        Part { name: "id", file_name: None, data: b"evil" },
        Part { name: "file", file_name: Some("evil.zip"), data: &bad },
    ];
    let r = upload(srv.addr, None, &p).await;
    assert_eq!(r.status, 202, "{}", r.text());
    let job = wait_job(srv.addr, r.json()["url"].as_str().unwrap(), None).await;
    assert_eq!(job["state"], "failed", "{job}");
    assert!(job["error"].to_string().contains("leaves the archive's folder"), "{job}");
    assert_eq!(listing(&tmp.path().join("data")), before);
    let found = walkdir(tmp.path()).into_iter().any(|p| p.ends_with("escaped.dcm"));
    assert!(!found, "an entry was written outside its folder");
    srv.shutdown().await;
}

fn walkdir(p: &Path) -> Vec<std::path::PathBuf> {
    let mut out = vec![];
    if let Ok(rd) = std::fs::read_dir(p) {
        for e in rd.flatten() {
            let q = e.path();
            if q.is_dir() {
                out.extend(walkdir(&q));
            }
            out.push(q);
        }
    }
    out
}
