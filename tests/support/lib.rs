//! Helpers shared by the end-to-end tests: where the test data and the `mmvi` binary are.

use std::path::PathBuf;

/// The repository root.
pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).parent().expect("tests/ has a parent").to_path_buf()
}

/// The folder of the real test volumes: `$MMVI_TEST_DATA` if set, else `<repo>/.cache/test-data`
/// (filled by `scripts/fetch-test-data`, which `scripts/test` runs first; see
/// `docs/test-data.md`). Panics naming the fetch script when the folder lacks the data set.
pub fn test_data_dir() -> PathBuf {
    let dir = match std::env::var_os("MMVI_TEST_DATA") {
        Some(d) if !d.is_empty() => PathBuf::from(d),
        _ => repo_root().join(".cache/test-data"),
    };
    assert!(
        dir.join("ch2.nii.gz").is_file(),
        "the test data is missing from {}: run scripts/fetch-test-data (it fetches the pinned volumes \
         into <repo>/.cache/test-data, or into $MMVI_TEST_DATA)",
        dir.display()
    );
    dir
}

/// One file of the real test data set (`test_data_dir()/NAME`). Panics naming
/// `scripts/fetch-test-data` when it is missing.
pub fn test_data(name: &str) -> PathBuf {
    let p = test_data_dir().join(name);
    assert!(p.is_file(), "test data file {} is missing: run scripts/fetch-test-data", p.display());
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
