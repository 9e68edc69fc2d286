//! Path confinement: every path named *inside* a file (a NRRD `data file`, a raw sidecar's
//! `file`, a manifest's `path`) must resolve to a regular file inside one folder (an upload's
//! input folder, a volume's folder in the data directory). Everything else is refused before
//! a byte of it is read, with the file and the field named.
//!
//! Readers call [`confined_path`] when [`ReadOptions::confine`](super::ReadOptions) is set;
//! without it (the command line, where the user names their own files) paths are taken as
//! written.

use std::path::{Component, Path, PathBuf};

use super::{Result, VolumeError};

/// Resolves `named` (as written in field `field` of file `from`) against `from`'s folder and
/// checks that it stays inside `root`, following symbolic links, and that it is a regular file
/// (not a device, FIFO or folder, which could block a reader forever). Returns the resolved,
/// canonical path.
pub fn confined_path(root: &Path, from: &Path, field: &str, named: &str) -> Result<PathBuf> {
    let refuse = |why: &str| VolumeError::field(from, field, format!("`{named}` {why}: refused"));
    if named.trim().is_empty() {
        return Err(refuse("is empty"));
    }
    let p = Path::new(named);
    if p.is_absolute() || p.has_root() {
        return Err(refuse("is an absolute path; only names inside the volume's folder are allowed"));
    }
    if p.components().any(|c| matches!(c, Component::ParentDir | Component::Prefix(_))) {
        return Err(refuse("leaves the volume's folder (`..`)"));
    }
    let joined = from.parent().unwrap_or(Path::new(".")).join(p);
    check_inside(root, from, field, named, &joined)
}

/// Checks that the already-joined `path` is a regular file inside `root` (symbolic links
/// followed). For paths the caller built itself (a manifest entry resolved against the
/// manifest's folder, a raw file beside its sidecar).
pub fn check_inside(root: &Path, from: &Path, field: &str, named: &str, path: &Path) -> Result<PathBuf> {
    let refuse = |why: &str| VolumeError::field(from, field, format!("`{named}` {why}: refused"));
    let root = root.canonicalize().map_err(|e| VolumeError::io(root, e))?;
    let real = match path.canonicalize() {
        Ok(r) => r,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(VolumeError::NotFound { path: path.to_path_buf() });
        }
        Err(e) => return Err(VolumeError::io(path, e)),
    };
    if !real.starts_with(&root) {
        return Err(refuse("resolves outside the volume's folder"));
    }
    let meta = std::fs::metadata(&real).map_err(|e| VolumeError::io(&real, e))?;
    if !meta.is_file() {
        return Err(refuse("is not a regular file"));
    }
    Ok(real)
}

/// As [`check_inside`], but a folder passes too: a manifest entry may name a DICOM series
/// folder (which cannot block a read as a device or FIFO can).
pub fn check_inside_file_or_folder(
    root: &Path,
    from: &Path,
    field: &str,
    named: &str,
    path: &Path,
) -> Result<PathBuf> {
    if path.is_dir() {
        let root_real = root.canonicalize().map_err(|e| VolumeError::io(root, e))?;
        let real = path.canonicalize().map_err(|e| VolumeError::io(path, e))?;
        if !real.starts_with(&root_real) {
            return Err(VolumeError::field(
                from,
                field,
                format!("`{named}` resolves outside the volume's folder: refused"),
            ));
        }
        return Ok(real);
    }
    check_inside(root, from, field, named, path)
}

/// Refuses a file that is not a regular file (a device, FIFO, socket or folder): reading one
/// can block forever or never end. Readers call it on every file they open for voxels.
pub fn check_regular(path: &Path) -> Result<()> {
    let meta = std::fs::metadata(path).map_err(|e| VolumeError::io(path, e))?;
    if meta.is_file() {
        Ok(())
    } else {
        Err(VolumeError::format(path, "not a regular file (a device, FIFO or folder): refused"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_inside_pass_names_outside_are_refused() {
        let d = tempfile::tempdir().unwrap();
        let root = d.path().join("vol");
        std::fs::create_dir_all(root.join("sub")).unwrap();
        std::fs::write(root.join("a.raw"), b"x").unwrap();
        std::fs::write(root.join("sub/b.raw"), b"x").unwrap();
        std::fs::write(d.path().join("secret"), b"x").unwrap();
        let from = root.join("h.nhdr");
        assert!(confined_path(&root, &from, "data file", "a.raw").is_ok());
        assert!(confined_path(&root, &from, "data file", "sub/b.raw").is_ok());
        assert!(confined_path(&root, &from, "data file", "./a.raw").is_ok());
        for bad in ["../secret", "/etc/passwd", "sub/../../secret", "", "sub"] {
            let e = confined_path(&root, &from, "data file", bad).unwrap_err().to_string();
            assert!(e.contains("data file") && e.contains("refused"), "{bad}: {e}");
        }
        #[cfg(unix)]
        {
            std::os::unix::fs::symlink(d.path().join("secret"), root.join("link.raw")).unwrap();
            let e = confined_path(&root, &from, "data file", "link.raw").unwrap_err().to_string();
            assert!(e.contains("outside"), "{e}");
            let e = confined_path(&root, &from, "data file", "missing.raw").unwrap_err();
            assert!(matches!(e, VolumeError::NotFound { .. }), "{e}");
        }
    }

    #[cfg(unix)]
    #[test]
    fn device_files_are_not_regular() {
        assert!(check_regular(Path::new("/dev/zero")).is_err());
        let d = tempfile::tempdir().unwrap();
        assert!(check_regular(d.path()).is_err());
    }
}
