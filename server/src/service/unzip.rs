//! Zipped uploads: a `.zip` sent to `POST /api/volumes` (a DICOM series folder as one file) is
//! unpacked by the upload job into a folder of the same stem inside the upload's input folder,
//! which is then read like any other upload file or named by the manifest (`path = "ct"` for
//! `ct.zip`).
//!
//! An archive is untrusted input: entries that would land outside the folder (absolute paths,
//! `..`), symbolic links and special files are refused with the entry named; macOS's
//! `__MACOSX/` and hidden files are skipped, except Zarr v2's metadata (`.zattrs`, `.zgroup`,
//! `.zarray`, `.zmetadata`: a zipped OME-Zarr image needs them); the bytes actually written (not what the headers
//! claim) are counted against a budget, and so is the number of entries, so a zip bomb stops
//! at the budget; the job's cancel flag is checked per entry and per 4 MiB written. On any
//! error the partly written folder is left to the job's work folder, which the job removes.

use std::io::{Read, Write};
use std::path::{Component, Path, PathBuf};

use crate::volume::Cancel;

/// Hidden names that are kept: Zarr v2's metadata files.
const ZARR_METADATA: [&str; 4] = [".zattrs", ".zgroup", ".zarray", ".zmetadata"];

/// Most entries in one archive.
pub const MAX_ENTRIES: usize = 100_000;

/// What `extract` may write.
#[derive(Clone, Debug)]
pub struct UnzipLimits {
    /// Bytes written in all, summed over entries.
    pub max_bytes: u64,
    pub max_entries: usize,
}

/// Whether a file name is a zip archive the job unpacks.
pub fn is_zip(name: &str) -> bool {
    name.len() > 4 && name.to_ascii_lowercase().ends_with(".zip")
}

/// The folder name a zip unpacks into: its name without `.zip`.
pub fn folder_name(name: &str) -> String {
    name[..name.len() - 4].to_string()
}

fn relative_name(raw: &str) -> Result<Option<PathBuf>, String> {
    let p = Path::new(raw);
    let mut out = PathBuf::new();
    for c in p.components() {
        match c {
            Component::Normal(s) => {
                let s = s.to_string_lossy();
                if (s.starts_with('.') && !ZARR_METADATA.contains(&&*s)) || s == "__MACOSX" {
                    return Ok(None); // hidden files and macOS metadata: skipped
                }
                out.push(&*s);
            }
            Component::CurDir => {}
            _ => {
                return Err(format!("entry `{raw}` leaves the archive's folder (absolute or `..`): refused"));
            }
        }
    }
    Ok((!out.as_os_str().is_empty()).then_some(out))
}

/// Unpacks `zip` into the new folder `dest` under `limits`.
pub fn extract(zip: &Path, dest: &Path, limits: &UnzipLimits, cancel: &Cancel) -> Result<(), String> {
    let name = zip.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let err = |m: String| format!("{name}: {m}");
    let file = std::fs::File::open(zip).map_err(|e| err(format!("cannot open: {e}")))?;
    let mut archive =
        zip::ZipArchive::new(file).map_err(|e| err(format!("not a readable zip archive: {e}")))?;
    if archive.len() > limits.max_entries {
        return Err(err(format!("{} entries, at most {}", archive.len(), limits.max_entries)));
    }
    std::fs::create_dir(dest).map_err(|e| err(format!("cannot create {}: {e}", dest.display())))?;
    let mut written = 0u64;
    let mut buf = vec![0u8; 4 << 20];
    for i in 0..archive.len() {
        cancel.check().map_err(|e| e.to_string())?;
        let mut entry = archive.by_index(i).map_err(|e| err(format!("entry {i}: {e}")))?;
        let raw =
            entry.name().map_err(|e| err(format!("entry {i}: a name that is not text: {e}")))?.into_owned();
        let Some(rel) = relative_name(&raw).map_err(err)? else { continue };
        if entry.is_symlink() {
            return Err(err(format!("entry `{raw}` is a symbolic link: refused")));
        }
        let target = dest.join(&rel);
        if entry.is_dir() {
            std::fs::create_dir_all(&target).map_err(|e| err(format!("`{raw}`: {e}")))?;
            continue;
        }
        if !entry.is_file() {
            return Err(err(format!("entry `{raw}` is not a regular file: refused")));
        }
        if let Some(parent) = target.parent() {
            std::fs::create_dir_all(parent).map_err(|e| err(format!("`{raw}`: {e}")))?;
        }
        let mut out = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&target)
            .map_err(|e| err(format!("`{raw}`: {e}")))?;
        loop {
            let n = entry.read(&mut buf).map_err(|e| err(format!("`{raw}`: {e}")))?;
            if n == 0 {
                break;
            }
            written += n as u64;
            if written > limits.max_bytes {
                return Err(err(format!("unpacks to more than {} bytes: refused", limits.max_bytes)));
            }
            out.write_all(&buf[..n]).map_err(|e| err(format!("`{raw}`: {e}")))?;
            cancel.check().map_err(|e| e.to_string())?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn make(path: &Path, entries: &[(&str, &[u8])]) {
        let f = std::fs::File::create(path).unwrap();
        let mut z = zip::ZipWriter::new(f);
        let opts =
            zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Deflated);
        for (name, data) in entries {
            if name.ends_with('/') {
                z.add_directory(*name, opts).unwrap();
            } else {
                z.start_file(*name, opts).unwrap();
                z.write_all(data).unwrap();
            }
        }
        z.finish().unwrap();
    }

    fn limits() -> UnzipLimits {
        UnzipLimits { max_bytes: 1 << 20, max_entries: 100 }
    }

    #[test]
    fn unpacks_folders_and_skips_hidden_and_macos_entries() {
        let d = tempfile::tempdir().unwrap();
        let z = d.path().join("ct.zip");
        make(
            &z,
            &[
                ("ct/", b""),
                ("ct/a.dcm", b"aa"),
                ("ct/sub/b.dcm", b"bbb"),
                ("__MACOSX/ct/._a.dcm", b"x"),
                ("ct/.DS_Store", b"x"),
                ("ct/img.zarr/.zattrs", b"{}"),
                ("ct/img.zarr/0/.zarray", b"{}"),
            ],
        );
        let dest = d.path().join("ct");
        extract(&z, &dest, &limits(), &Cancel::never()).unwrap();
        assert_eq!(std::fs::read(dest.join("ct/a.dcm")).unwrap(), b"aa");
        assert_eq!(std::fs::read(dest.join("ct/sub/b.dcm")).unwrap(), b"bbb");
        assert!(!dest.join("__MACOSX").exists() && !dest.join("ct/.DS_Store").exists());
        assert!(dest.join("ct/img.zarr/.zattrs").is_file() && dest.join("ct/img.zarr/0/.zarray").is_file());
        assert!(is_zip("CT.ZIP") && !is_zip(".zip") && folder_name("ct.zip") == "ct");
    }

    #[test]
    fn entries_outside_the_folder_are_refused_naming_the_entry() {
        let d = tempfile::tempdir().unwrap();
        for bad in ["../evil.dcm", "/etc/evil.dcm", "ct/../../evil.dcm"] {
            let z = d.path().join("bad.zip");
            make(&z, &[(bad, b"x")]);
            let dest = d.path().join(format!("out-{}", bad.len()));
            let e = extract(&z, &dest, &limits(), &Cancel::never()).unwrap_err();
            assert!(e.contains("leaves the archive's folder") || e.contains("not a readable"), "{bad}: {e}");
            assert!(!d.path().join("evil.dcm").exists());
        }
    }

    #[test]
    fn a_zip_bomb_stops_at_the_byte_budget_and_too_many_entries_are_refused() {
        let d = tempfile::tempdir().unwrap();
        let z = d.path().join("bomb.zip");
        let zeros = vec![0u8; 4 << 20]; // deflates to a few KiB
        make(&z, &[("a.raw", &zeros)]);
        assert!(std::fs::metadata(&z).unwrap().len() < 64 << 10);
        let e = extract(&z, &d.path().join("o"), &limits(), &Cancel::never()).unwrap_err();
        assert!(e.contains("unpacks to more than 1048576 bytes"), "{e}");
        let many: Vec<(String, Vec<u8>)> = (0..101).map(|i| (format!("f{i}"), vec![1u8])).collect();
        let refs: Vec<(&str, &[u8])> = many.iter().map(|(n, b)| (n.as_str(), b.as_slice())).collect();
        make(&z, &refs);
        let e = extract(&z, &d.path().join("o2"), &limits(), &Cancel::never()).unwrap_err();
        assert!(e.contains("101 entries, at most 100"), "{e}");
        let junk = d.path().join("junk.zip");
        std::fs::write(&junk, b"PK not really").unwrap();
        assert!(
            extract(&junk, &d.path().join("o3"), &limits(), &Cancel::never())
                .unwrap_err()
                .contains("not a readable zip")
        );
    }
}
