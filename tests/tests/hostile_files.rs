//! Hostile files against a real server (CPU test backend, the real upload pipeline): headers
//! and sidecars that name files outside their upload or volume folder (#15 item 1), too many
//! modalities and loads over the memory budget (item 3), device files and FIFOs as data
//! (item 7). Each is refused with the field named, the job fails, and the data directory is
//! left as it was.

use std::path::Path;
use std::time::Duration;

use mmvi::service::Options;
use mmvi::service::backend::TestBackend;
use mmvi::service::config::ServiceConfig;
use mmvi_tests::service::*;

async fn server(tmp: &tempfile::TempDir, edit: impl FnOnce(&mut ServiceConfig)) -> TestServer {
    let mut cfg = test_config();
    cfg.data_dir = Some(data_dir_in(tmp));
    cfg.shutdown_grace_secs = 1;
    edit(&mut cfg);
    let backend = Some(TestBackend::factory(Duration::from_millis(1)));
    TestServer::start_with(cfg, Options { backend, ..Default::default() }).await
}

/// A 4³ u8 "secret" outside the data directory: the bytes a hostile header would turn into
/// voxels.
fn secret(tmp: &tempfile::TempDir) -> std::path::PathBuf {
    let p = tmp.path().join("secret.raw");
    std::fs::write(&p, [0x5au8; 64]).unwrap();
    p
}

/// Uploads `files` (name, bytes) as volume `id`; the finished job.
async fn upload_files(addr: std::net::SocketAddr, id: &str, files: &[(&str, &[u8])]) -> serde_json::Value {
    let mut parts = vec![Part { name: "id", file_name: None, data: id.as_bytes() }];
    for (name, data) in files {
        parts.push(Part { name: "file", file_name: Some(name), data });
    }
    let r = upload(addr, None, &parts).await;
    assert_eq!(r.status, 202, "{}", r.text());
    wait_job(addr, r.json()["url"].as_str().unwrap(), None).await
}

fn assert_refused(job: &serde_json::Value, field: &str) {
    assert_eq!(job["state"], "failed", "{job}");
    let e = job["error"].as_str().unwrap_or("");
    assert!(e.contains(field) && e.contains("refused"), "the error names `{field}`: {e}");
}

fn nhdr(data_file: &str) -> String {
    format!("NRRD0004\ntype: uint8\ndimension: 3\nsizes: 4 4 4\nencoding: raw\ndata file: {data_file}\n\n")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_nhdr_data_file_outside_the_upload_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let secret = secret(&tmp);
    let srv = server(&tmp, |_| {}).await;
    let data = tmp.path().join("data");
    let before = listing(&data);
    let abs = nhdr(&secret.display().to_string());
    // From DATA/.tmp-job-X/input/ three levels up is the temporary folder holding the secret.
    let rel = nhdr("../../../secret.raw");
    for (i, h) in [abs, rel].iter().enumerate() {
        let job = upload_files(srv.addr, &format!("evil{i}"), &[("evil.nhdr", h.as_bytes())]).await;
        assert_refused(&job, "data file");
        wait_listing(&data, &before).await;
    }
    // A name inside the upload is still fine.
    let manifest = "name = \"ok\"\n[[modality]]\nname = \"a\"\npath = \"ok.nhdr\"\n";
    let ok = nhdr("ok.raw");
    let parts = [
        Part { name: "id", file_name: None, data: b"fine" },
        Part { name: "manifest", file_name: Some("manifest.toml"), data: manifest.as_bytes() },
        Part { name: "file", file_name: Some("ok.nhdr"), data: ok.as_bytes() },
        Part { name: "file", file_name: Some("ok.raw"), data: &[9u8; 64] },
    ];
    let r = upload(srv.addr, None, &parts).await;
    assert_eq!(r.status, 202, "{}", r.text());
    let job = wait_job(srv.addr, r.json()["url"].as_str().unwrap(), None).await;
    assert_eq!(job["state"], "succeeded", "{job}");
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_raw_sidecar_file_outside_the_upload_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let secret = secret(&tmp);
    let srv = server(&tmp, |_| {}).await;
    let data = tmp.path().join("data");
    let before = listing(&data);
    for (i, f) in [secret.display().to_string(), "../../../secret.raw".to_string()].iter().enumerate() {
        let json = format!("{{\"dims\":[4,4,4],\"type\":\"u8\",\"file\":{}}}", serde_json::json!(f));
        let job = upload_files(srv.addr, &format!("evil{i}"), &[("evil.json", json.as_bytes())]).await;
        assert_refused(&job, "`file`");
        wait_listing(&data, &before).await;
    }
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_data_dir_manifest_naming_a_file_outside_its_folder_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    secret(&tmp);
    let data = data_dir_in(&tmp);
    std::fs::write(
        data.join("evil.toml"),
        "name = \"evil\"\n[[modality]]\nname = \"s\"\npath = \"../secret.raw\"\ndims = [4, 4, 4]\ntype = \"u8\"\n",
    )
    .unwrap();
    // A folder volume whose header points out of its folder.
    std::fs::create_dir(data.join("evil2")).unwrap();
    std::fs::write(data.join("evil2/h.nhdr"), nhdr("../../secret.raw")).unwrap();
    std::fs::write(
        data.join("evil2/manifest.toml"),
        "name = \"evil2\"\n[[modality]]\nname = \"s\"\npath = \"h.nhdr\"\n",
    )
    .unwrap();
    let srv = server(&tmp, |_| {}).await;
    for (id, field) in [("evil", "modality[0].path"), ("evil2", "data file")] {
        let r = get(srv.addr, &format!("/api/volumes/{id}"), None).await;
        assert_ne!(r.status, 200, "{}", r.text());
        assert!(r.text().contains(field) && r.text().contains("refused"), "{id}: {}", r.text());
    }
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_manifest_naming_one_file_200_times_is_refused_before_reading() {
    let tmp = tempfile::tempdir().unwrap();
    let srv = server(&tmp, |_| {}).await;
    let data = tmp.path().join("data");
    let before = listing(&data);
    let mut manifest = String::from("name = \"bomb\"\n");
    for i in 0..200 {
        manifest.push_str(&format!(
            "[[modality]]\nname = \"m{i}\"\npath = \"a.raw\"\ndims = [4, 4, 4]\ntype = \"u8\"\n"
        ));
    }
    let parts = [
        Part { name: "id", file_name: None, data: b"bomb" },
        Part { name: "manifest", file_name: Some("manifest.toml"), data: manifest.as_bytes() },
        Part { name: "file", file_name: Some("a.raw"), data: &[1u8; 64] },
    ];
    let r = upload(srv.addr, None, &parts).await;
    assert_eq!(r.status, 202, "{}", r.text());
    let job = wait_job(srv.addr, r.json()["url"].as_str().unwrap(), None).await;
    assert_eq!(job["state"], "failed", "{job}");
    assert!(job["error"].as_str().unwrap().contains("200 modalities; 1 to 8"), "{job}");
    wait_listing(&data, &before).await;
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_nine_modalities_are_refused_at_upload_not_at_render() {
    let tmp = tempfile::tempdir().unwrap();
    let srv = server(&tmp, |_| {}).await;
    let raw = [3u8; 64];
    let names: Vec<String> = (0..9).map(|i| format!("m{i}.raw")).collect();
    let mut parts = vec![Part { name: "id", file_name: None, data: b"nine" }];
    let mut manifest = String::from("name = \"nine\"\n");
    for n in &names {
        manifest.push_str(&format!(
            "[[modality]]\nname = \"{n}\"\npath = \"{n}\"\ndims = [4, 4, 4]\ntype = \"u8\"\n"
        ));
    }
    parts.push(Part { name: "manifest", file_name: Some("manifest.toml"), data: manifest.as_bytes() });
    for n in &names {
        parts.push(Part { name: "file", file_name: Some(n), data: &raw });
    }
    let r = upload(srv.addr, None, &parts).await;
    assert_eq!(r.status, 202, "{}", r.text());
    let job = wait_job(srv.addr, r.json()["url"].as_str().unwrap(), None).await;
    assert_eq!(job["state"], "failed", "9 modalities could be uploaded but never rendered: {job}");
    assert!(job["error"].as_str().unwrap().contains("9 modalities; 1 to 8"), "{job}");
    srv.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_load_over_the_memory_budget_is_refused_before_reading() {
    let tmp = tempfile::tempdir().unwrap();
    let srv = server(&tmp, |c| c.max_load_mib = 1).await;
    let data = tmp.path().join("data");
    let before = listing(&data);
    // 80³ u8 = 512000 voxels: 2 MB of host memory as f32, over the 1 MiB budget.
    let manifest =
        "name = \"big\"\n[[modality]]\nname = \"a\"\npath = \"a.raw\"\ndims = [80, 80, 80]\ntype = \"u8\"\n";
    let raw = vec![1u8; 80 * 80 * 80];
    let parts = [
        Part { name: "id", file_name: None, data: b"big" },
        Part { name: "manifest", file_name: Some("manifest.toml"), data: manifest.as_bytes() },
        Part { name: "file", file_name: Some("a.raw"), data: &raw },
    ];
    let r = upload(srv.addr, None, &parts).await;
    assert_eq!(r.status, 202, "{}", r.text());
    let job = wait_job(srv.addr, r.json()["url"].as_str().unwrap(), None).await;
    assert_eq!(job["state"], "failed", "{job}");
    assert!(job["error"].as_str().unwrap().contains("exceed the budget"), "{job}");
    wait_listing(&data, &before).await;
    srv.shutdown().await;
}

#[cfg(unix)]
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_fifo_as_voxel_data_is_refused_not_read_forever() {
    let tmp = tempfile::tempdir().unwrap();
    let data = data_dir_in(&tmp);
    std::fs::create_dir(data.join("fifo")).unwrap();
    let fifo = data.join("fifo/data.raw");
    let st = std::process::Command::new("mkfifo").arg(&fifo).status().expect("mkfifo runs");
    assert!(st.success());
    std::fs::write(data.join("fifo/h.nhdr"), nhdr("data.raw")).unwrap();
    std::fs::write(
        data.join("fifo/manifest.toml"),
        "name = \"fifo\"\n[[modality]]\nname = \"s\"\npath = \"h.nhdr\"\n",
    )
    .unwrap();
    let srv = server(&tmp, |_| {}).await;
    let r = get(srv.addr, "/api/volumes/fifo", None).await;
    assert_ne!(r.status, 200, "{}", r.text());
    assert!(r.text().contains("not a regular file"), "{}", r.text());
    assert!(Path::new(&fifo).exists());
    srv.shutdown().await;
}

/// A small transformed volume (9×8×7 voxels, 3 modalities, 20 clusters) as `.mmvi` bytes.
fn small_mmvi_bytes() -> Vec<u8> {
    use mmvi::transform::{self, ClusterTarget, NoProgress, TransformOptions, synthetic};
    let v = synthetic::blobs([9, 8, 7], 3, 11);
    let o = TransformOptions { target: ClusterTarget::Clusters(20), ..TransformOptions::default() };
    transform::transform(&v, &o, &NoProgress).expect("transform").0.to_bytes().expect("encode")
}

/// `bytes` with the header's grid dims replaced by `dims` (resealed: the checksum is good).
fn with_declared_dims(bytes: &[u8], dims: [u64; 3]) -> Vec<u8> {
    let hlen = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    let header = std::str::from_utf8(&bytes[16..16 + hlen]).unwrap();
    assert!(header.contains("\"dims\":[9,8,7]"), "{header}");
    let h2 = header.replace("\"dims\":[9,8,7]", &format!("\"dims\":[{},{},{}]", dims[0], dims[1], dims[2]));
    let mut out = bytes[..12].to_vec();
    out.extend_from_slice(&(h2.len() as u32).to_le_bytes());
    out.extend_from_slice(h2.as_bytes());
    out.resize(out.len().div_ceil(8) * 8, 0);
    out.extend_from_slice(&bytes[(16 + hlen).div_ceil(8) * 8..]);
    mmvi::transform::file::reseal(&mut out);
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_mmvi_declaring_more_voxels_than_allowed_is_refused_before_reading() {
    let tmp = tempfile::tempdir().unwrap();
    let data = data_dir_in(&tmp);
    let good = small_mmvi_bytes();
    std::fs::write(data.join("good.mmvi"), &good).unwrap();
    // A 2 KB file whose header declares 4096 × 4096 × 255 voxels (8.5 GB of IDs alone).
    std::fs::write(data.join("huge.mmvi"), with_declared_dims(&good, [4096, 4096, 255])).unwrap();
    // 504 voxels on a server allowing 500.
    std::fs::write(data.join("over.mmvi"), &good).unwrap();
    let before = listing(&data);

    let srv = server(&tmp, |c| c.max_voxels = 500).await;
    for (id, needle) in [("huge", "4278190080 voxels"), ("over", "504 voxels")] {
        let r = get(srv.addr, &format!("/api/volumes/{id}"), None).await;
        assert_eq!(r.status, 503, "{id}: {}", r.text());
        let t = r.text();
        assert!(t.contains(needle) && t.contains("at most 500") && t.contains("max_voxels"), "{id}: {t}");
    }
    srv.shutdown().await;

    // With room for it, the same file loads; a budget of 1 MiB refuses a volume that would
    // hold more (the huge header: its decoded intensities alone are 51 GB).
    let srv = server(&tmp, |c| {
        c.max_load_mib = 1;
        c.max_voxels = 1 << 33;
    })
    .await;
    let r = get(srv.addr, "/api/volumes/good", None).await;
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(r.json()["dims"], serde_json::json!([9, 8, 7]), "{}", r.text());
    let r = get(srv.addr, "/api/volumes/huge", None).await;
    assert_eq!(r.status, 503, "{}", r.text());
    assert!(
        r.text().contains("max_load_mib") && r.text().contains("over the budget of 1048576"),
        "{}",
        r.text()
    );
    let r = get(srv.addr, "/api/health", None).await;
    assert_eq!(r.status, 200, "{}", r.text());
    srv.shutdown().await;
    assert_eq!(listing(&data), before, "nothing in the data directory changed");
}
