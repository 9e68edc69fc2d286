//! Replicas sharing one data directory (#15 item 9): a second server starting while the first
//! has an upload in flight leaves that upload's work folder alone (it is locked and recent),
//! removes only what is provably abandoned, and both then see the new volume.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, SystemTime};

use mmvi::service::Options;
use mmvi::service::backend::TestBackend;
use mmvi::service::jobs::{Artifact, JobCtx, JobError, Pipeline, UploadInput};
use mmvi_tests::service::*;

/// Holds the job until `open` is set, then installs the upload as a volume folder (its
/// manifest and raw file, as uploaded).
struct Gate {
    open: Arc<AtomicBool>,
}

impl Pipeline for Gate {
    fn run(&self, input: &UploadInput, work_dir: &Path, ctx: &JobCtx) -> Result<Artifact, JobError> {
        while !self.open.load(Ordering::SeqCst) {
            ctx.progress("waiting at the gate", 0.5)?;
            std::thread::sleep(Duration::from_millis(5));
        }
        let out = work_dir.join("out");
        let io = |e: std::io::Error| JobError::Failed(e.to_string());
        std::fs::create_dir(&out).map_err(io)?;
        for name in ["manifest.toml", "a.raw"] {
            std::fs::copy(input.dir.join(name), out.join(name)).map_err(io)?;
        }
        Ok(Artifact { path: out, install_name: input.id.clone() })
    }
}

const MANIFEST: &str =
    "name = \"r\"\n[[modality]]\nname = \"a\"\npath = \"a.raw\"\ndims = [4, 4, 4]\ntype = \"u8\"\n";

async fn replica(data: &Path, pipeline: Arc<dyn Pipeline>) -> TestServer {
    let mut cfg = test_config();
    cfg.data_dir = Some(data.to_path_buf());
    cfg.shutdown_grace_secs = 1;
    let backend = Some(TestBackend::factory(Duration::from_millis(1)));
    TestServer::start_with(cfg, Options { backend, pipeline: Some(pipeline), ..Default::default() }).await
}

fn work_folders(data: &Path) -> Vec<String> {
    listing(data).into_iter().filter(|n| n.starts_with(".tmp-job-")).collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_two_replicas_on_one_data_dir_keep_each_others_uploads() {
    let tmp = tempfile::tempdir().unwrap();
    let data = data_dir_in(&tmp);
    // Left by a replica that crashed long ago: old and unlocked, so abandoned for certain.
    let dead = data.join(".tmp-job-crashed-job-1");
    std::fs::create_dir_all(dead.join("input")).unwrap();
    std::fs::write(dead.join("input/a.raw"), b"x").unwrap();
    let long_ago = SystemTime::now() - Duration::from_secs(30 * 24 * 3600);
    for p in [dead.join("input/a.raw"), dead.join("input"), dead.clone()] {
        std::fs::File::open(&p).unwrap().set_modified(long_ago).unwrap();
    }

    let open = Arc::new(AtomicBool::new(false));
    let a = replica(&data, Arc::new(Gate { open: open.clone() })).await;
    assert!(!dead.exists(), "the abandoned work folder is removed at start");
    let raw = [7u8; 64];
    let parts = [
        Part { name: "id", file_name: None, data: b"inflight" },
        Part { name: "manifest", file_name: Some("manifest.toml"), data: MANIFEST.as_bytes() },
        Part { name: "file", file_name: Some("a.raw"), data: &raw },
    ];
    let r = upload(a.addr, None, &parts).await;
    assert_eq!(r.status, 202, "{}", r.text());
    let url = r.json()["url"].as_str().unwrap().to_string();
    loop {
        let j = get(a.addr, &url, None).await.json();
        if j["state"] == "running" {
            break;
        }
        assert_eq!(j["state"], "queued", "{j}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let in_flight = work_folders(&data);
    assert_eq!(in_flight.len(), 1, "{in_flight:?}");

    // The second replica starts on the same directory while the upload is in flight.
    let b = replica(&data, Arc::new(Gate { open: Arc::new(AtomicBool::new(true)) })).await;
    assert_eq!(work_folders(&data), in_flight, "the live upload's work folder survives");

    open.store(true, Ordering::SeqCst);
    let job = wait_job(a.addr, &url, None).await;
    assert_eq!(job["state"], "succeeded", "{job}");
    for srv in [&a, &b] {
        let v = get(srv.addr, "/api/volumes/inflight", None).await;
        assert_eq!(v.status, 200, "{}", v.text());
    }
    wait_listing(&data, &["inflight".to_string()]).await;

    // Both delete the volume at once: one 200, one 404 (never a 500), nothing left behind.
    let (x, y) = tokio::join!(
        http(a.addr, "DELETE", "/api/volumes/inflight", &[], b""),
        http(b.addr, "DELETE", "/api/volumes/inflight", &[], b"")
    );
    let mut codes = [x.status, y.status];
    codes.sort();
    assert_eq!(codes, [200, 404], "{} / {}", x.text(), y.text());
    wait_listing(&data, &[]).await;
    a.shutdown().await;
    b.shutdown().await;
}
