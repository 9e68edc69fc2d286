//! The `.mmvi` file through the public API: round trip, every kind of corruption refused with
//! a message, interrupted writes leave nothing under the final name.

use mmvi::transform::file::{self, FileError};
use mmvi::transform::{self, ClusterTarget, ClusteredVolume, NoProgress, TransformOptions, synthetic};

fn small() -> ClusteredVolume {
    let v = synthetic::blobs([9, 8, 7], 3, 11);
    let o = TransformOptions { target: ClusterTarget::Clusters(20), ..TransformOptions::default() };
    transform::transform(&v, &o, &NoProgress).expect("transform").0
}

#[test]
fn saves_loads_and_describes() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("small.mmvi");
    let v = small();
    v.save(&path).unwrap();
    assert_eq!(ClusteredVolume::load(&path).unwrap(), v);
    let info = transform::describe(&path).unwrap();
    assert_eq!(info.header.clusters, v.clusters() as u64);
    assert_eq!(info.voxels, 9 * 8 * 7);
    let tags: Vec<&str> = info.sections.iter().map(|s| s.tag.as_str()).collect();
    assert_eq!(tags, ["IDS ", "TABL", "ERRV"]);
    assert_eq!(info.file_bytes, std::fs::metadata(&path).unwrap().len());
    // Only the final file is left in the folder.
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
}

#[test]
fn bad_magic_is_refused() {
    let mut b = small().to_bytes().unwrap();
    b[0] = b'X';
    let e = ClusteredVolume::from_bytes(&b).unwrap_err();
    assert!(matches!(e, FileError::BadMagic { .. }));
    assert!(e.to_string().contains("not a .mmvi file"), "{e}");
    let e = ClusteredVolume::from_bytes(b"hello").unwrap_err();
    assert!(e.to_string().contains("not a .mmvi file"), "{e}");
}

#[test]
fn another_version_is_refused() {
    let mut b = small().to_bytes().unwrap();
    b[8..12].copy_from_slice(&2u32.to_le_bytes());
    let e = ClusteredVolume::from_bytes(&b).unwrap_err();
    assert!(e.to_string().contains("unsupported .mmvi format version 2"), "{e}");
    file::reseal(&mut b);
    assert!(matches!(ClusteredVolume::from_bytes(&b), Err(FileError::UnsupportedVersion { found: 2 })));
}

#[test]
fn every_truncation_is_refused() {
    let b = small().to_bytes().unwrap();
    for len in 0..b.len() {
        let e = ClusteredVolume::from_bytes(&b[..len]).expect_err(&format!("truncated to {len} bytes"));
        assert!(!e.to_string().is_empty());
    }
    // Appending bytes breaks the trailer too.
    let mut longer = b.clone();
    longer.extend_from_slice(&[0; 8]);
    assert!(ClusteredVolume::from_bytes(&longer).is_err());
}

#[test]
fn every_flipped_byte_is_refused() {
    let b = small().to_bytes().unwrap();
    for i in 0..b.len() {
        let mut c = b.clone();
        c[i] ^= 0x5a;
        let e = ClusteredVolume::from_bytes(&c).expect_err(&format!("byte {i} flipped"));
        let msg = e.to_string();
        if (12..b.len() - 8).contains(&i) {
            // Past magic and version, before the trailer: the checksum catches it.
            assert!(
                msg.contains("checksum mismatch") || msg.contains("header") || msg.contains("truncated"),
                "byte {i}: {msg}"
            );
        }
    }
}

#[test]
fn an_id_out_of_range_is_refused() {
    let v = small();
    let k = v.clusters() as u16;
    let mut b = v.to_bytes().unwrap();
    let info_ids = {
        let hlen = u32::from_le_bytes(b[12..16].try_into().unwrap()) as usize;
        (16 + hlen).div_ceil(8) * 8 + 16
    };
    b[info_ids + 10..info_ids + 12].copy_from_slice(&k.to_le_bytes());
    file::reseal(&mut b);
    let e = ClusteredVolume::from_bytes(&b).unwrap_err();
    assert!(
        e.to_string().contains(&format!("voxel 5 has cluster ID {k}, but there are only {k} clusters")),
        "{e}"
    );
}

#[test]
fn garbage_never_panics() {
    let mut s = 99u64;
    for len in [0usize, 7, 16, 24, 100, 1000] {
        for _ in 0..50 {
            let mut g: Vec<u8> = (0..len)
                .map(|_| {
                    s = s.wrapping_mul(6364136223846793005).wrapping_add(1);
                    (s >> 56) as u8
                })
                .collect();
            if len >= 16 {
                g[..8].copy_from_slice(&file::MAGIC);
                g[8..12].copy_from_slice(&1u32.to_le_bytes());
            }
            file::reseal(&mut g);
            assert!(ClusteredVolume::from_bytes(&g).is_err());
        }
    }
}

#[test]
fn an_interrupted_write_leaves_no_file_under_the_final_name() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("out.mmvi");
    let bytes = small().to_bytes().unwrap();
    let e = file::write_atomic(&path, |w| {
        w.write_all(&bytes[..bytes.len() / 2])?;
        Err(std::io::Error::other("disk full (simulated)"))
    })
    .unwrap_err();
    assert!(e.to_string().contains("disk full"), "{e}");
    assert!(!path.exists());
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0, "the temporary file is removed");

    // An older file under the final name survives a failed rewrite intact.
    let v = small();
    v.save(&path).unwrap();
    let before = std::fs::read(&path).unwrap();
    let e = file::write_atomic(&path, |w| {
        w.write_all(b"MMVI half")?;
        Err(std::io::Error::other("crash"))
    })
    .unwrap_err();
    assert!(e.to_string().contains("crash"), "{e}");
    assert_eq!(std::fs::read(&path).unwrap(), before);
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
}

#[test]
fn loading_a_missing_file_names_it() {
    let e = ClusteredVolume::load(std::path::Path::new("/nonexistent/x.mmvi")).unwrap_err();
    assert!(e.to_string().contains("/nonexistent/x.mmvi"), "{e}");
}
