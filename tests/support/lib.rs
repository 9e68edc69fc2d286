//! Helpers shared by the end-to-end tests: where the shared data and the `mmvi` binary are.

use std::path::PathBuf;

/// The repository root.
pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).parent().expect("tests/ has a parent").to_path_buf()
}

/// A file of the shared data set (`../shared/data/NAME` from the repository root). Panics
/// with a clear message when the folder is missing.
pub fn shared_data(name: &str) -> PathBuf {
    let p = repo_root().join("../shared/data").join(name);
    assert!(
        p.exists(),
        "shared test data {} is missing: tests expect the read-only data set at ../shared/data beside the repository",
        p.display()
    );
    p
}

/// The `mmvi` binary built by `cargo test --workspace` (target/<profile>/mmvi).
pub fn mmvi_bin() -> PathBuf {
    let exe = std::env::current_exe().expect("current test executable");
    // target/<profile>/deps/<test>-<hash>
    let profile_dir = exe.parent().and_then(|d| d.parent()).expect("target/<profile>");
    let bin = profile_dir.join(format!("mmvi{}", std::env::consts::EXE_SUFFIX));
    assert!(
        bin.exists(),
        "{} not found: run the tests with `cargo test --workspace` (or scripts/test) so the binary is built",
        bin.display()
    );
    bin
}

/// A folder under `tests/artifacts/` (git-ignored) for images people look at after a run.
pub fn artifacts_dir(sub: &str) -> PathBuf {
    let d = repo_root().join("tests/artifacts").join(sub);
    std::fs::create_dir_all(&d).expect("create tests/artifacts");
    d
}

pub mod service;
