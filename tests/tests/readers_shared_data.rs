//! The readers against the real test volumes: dims, spacing, voxel type, value range and
//! affines exactly as `docs/test-data.md` states them (read there with nibabel, pynrrd
//! and tifffile).

use mmvi::volume::manifest::load_manifest;
use mmvi::volume::model::mat4_rows;
use mmvi::volume::{Modality, ReadOptions, VoxelType, read_file};
use mmvi_tests::test_data;

fn read(name: &str) -> Modality {
    let p = test_data(name);
    read_file(&p, &ReadOptions::default()).unwrap_or_else(|e| panic!("reading {}: {e}", p.display()))
}

/// Row-major affine from a diagonal and an origin.
fn diag(d: [f64; 3], o: [f64; 3]) -> [[f64; 4]; 4] {
    [[d[0], 0.0, 0.0, o[0]], [0.0, d[1], 0.0, o[1]], [0.0, 0.0, d[2], o[2]], [0.0, 0.0, 0.0, 1.0]]
}

#[track_caller]
fn assert_affine(what: &str, got: [[f64; 4]; 4], want: [[f64; 4]; 4]) {
    for r in 0..4 {
        for c in 0..4 {
            assert!(
                (got[r][c] - want[r][c]).abs() <= 1e-9 * want[r][c].abs().max(1.0),
                "{what}: element ({r},{c}) is {}, README says {}\n got {got:?}\nwant {want:?}",
                got[r][c],
                want[r][c]
            );
        }
    }
}

#[track_caller]
fn assert_spacing(m: &Modality, want: [f64; 3]) {
    let s = m.spacing();
    for a in 0..3 {
        assert!((s[a] - want[a]).abs() < 1e-9, "{}: spacing {s:?}, README says {want:?}", m.name);
    }
}

fn check_colin(name: &str, max: f64) {
    let m = read(name);
    assert_eq!(m.name, name.trim_end_matches(".nii.gz"));
    assert_eq!(m.dims, [181, 217, 181]);
    assert_eq!(m.voxel_type(), VoxelType::U8);
    assert_eq!(m.value_range, [0.0, max], "{name}: range");
    assert_spacing(&m, [1.0; 3]);
    let want = diag([1.0; 3], [-90.0, -125.0, -71.0]);
    assert_affine(name, mat4_rows(&m.world_from_voxel), want);
    assert_eq!(m.file_space, "RAS");
    assert_affine(name, mat4_rows(&m.file_space_from_voxel), want);
    assert_eq!(m.source.as_deref(), Some(test_data(name).as_path()));
    assert!(m.notes.is_empty(), "{:?}", m.notes);
}

#[test]
fn reader_nifti_shared_ch2() {
    check_colin("ch2.nii.gz", 254.0);
}

#[test]
fn reader_nifti_shared_ch2bet() {
    check_colin("ch2bet.nii.gz", 133.0);
}

#[test]
fn reader_nifti_shared_aal() {
    check_colin("aal.nii.gz", 116.0);
}

fn check_brain1(name: &str, ty: VoxelType, max: f64) {
    let m = read(name);
    assert_eq!(m.dims, [256, 256, 25]);
    assert_eq!(m.voxel_type(), ty);
    assert_eq!(m.value_range, [0.0, max], "{name}: range");
    assert_spacing(&m, [0.78125, 0.78125, 6.5]);
    assert_eq!(m.file_space, "left-posterior-superior");
    assert_affine(
        &format!("{name} file space (LPS)"),
        mat4_rows(&m.file_space_from_voxel),
        diag([0.78125, -0.78125, 6.5], [-99.609375, 99.609375, -78.0]),
    );
    // LPS -> RAS negates x and y.
    assert_affine(
        &format!("{name} world (RAS)"),
        mat4_rows(&m.world_from_voxel),
        diag([-0.78125, 0.78125, 6.5], [99.609375, -99.609375, -78.0]),
    );
}

#[test]
fn reader_nrrd_shared_brain1_image() {
    check_brain1("brain1_image.nrrd", VoxelType::I16, 3057.0);
}

#[test]
fn reader_nrrd_shared_brain1_label() {
    check_brain1("brain1_label.nrrd", VoxelType::I32, 1.0);
}

fn check_nuclei(name: &str, ty: VoxelType, max: f64) {
    let m = read(name);
    assert_eq!(m.dims, [256, 256, 60], "{name}: x × y per page, z = pages");
    assert_eq!(m.voxel_type(), ty);
    assert_eq!(m.value_range, [0.0, max], "{name}: range");
    assert_spacing(&m, [1.0; 3]);
    assert!(
        m.notes.iter().any(|n| n.contains("assumed 1 mm")),
        "{name}: the default spacing is recorded: {:?}",
        m.notes
    );
    assert_affine(name, mat4_rows(&m.world_from_voxel), diag([1.0; 3], [0.0; 3]));

    let opts = ReadOptions { spacing: Some([0.2, 0.2, 0.5]), ..Default::default() };
    let m = read_file(&test_data(name), &opts).unwrap();
    assert_spacing(&m, [0.2, 0.2, 0.5]);
}

#[test]
fn reader_tiff_shared_nuclei() {
    check_nuclei("nuclei.tif", VoxelType::U16, 65535.0);
}

#[test]
fn reader_tiff_shared_nuclei_label() {
    check_nuclei("nuclei_label.tif", VoxelType::U32, 20.0);
}

#[test]
fn reader_options_name_labels_window() {
    let opts = ReadOptions {
        name: Some("atlas".into()),
        labels: true,
        window: Some([1.0, 100.0]),
        ..Default::default()
    };
    let m = read_file(&test_data("aal.nii.gz"), &opts).unwrap();
    assert_eq!(m.name, "atlas");
    assert!(m.labels);
    assert_eq!(m.window, Some([1.0, 100.0]));
}

#[test]
fn reader_budget_is_checked_before_reading() {
    let opts = ReadOptions { max_voxels: Some(1_000_000), ..Default::default() };
    let e = read_file(&test_data("ch2.nii.gz"), &opts).unwrap_err().to_string();
    assert!(e.contains("ch2.nii.gz") && e.contains("7109137 voxels exceed the budget of 1000000"), "{e}");
}

#[test]
fn manifest_shared_colin_and_brain1() {
    let dir = tempfile::tempdir().unwrap();
    let data = test_data("ch2.nii.gz").parent().unwrap().to_path_buf();
    // Relative paths, resolved against the manifest's folder.
    let rel = pathdiff(&data, dir.path());
    let text = format!(
        "name = \"two grids\"\n\
         [[modality]]\nname = \"T1\"\npath = \"{rel}/ch2.nii.gz\"\nwindow = [0.0, 200.0]\n\
         [[modality]]\nname = \"atlas\"\npath = \"{rel}/aal.nii.gz\"\nlabels = true\n\
         [[modality]]\nname = \"lesion MRI\"\npath = \"{}\"\n\
         [[modality]]\nname = \"nuclei\"\npath = \"{rel}/nuclei_label.tif\"\nlabels = true\nspacing = [0.5, 0.5, 2.0]\n",
        data.join("brain1_image.nrrd").display()
    );
    let manifest = dir.path().join("set.toml");
    std::fs::write(&manifest, text).unwrap();
    let v = load_manifest(&manifest, 64 << 20).unwrap();
    assert_eq!(v.name, "two grids");
    let names: Vec<&str> = v.modalities.iter().map(|m| m.name.as_str()).collect();
    assert_eq!(names, ["T1", "atlas", "lesion MRI", "nuclei"]);
    assert_eq!(v.modalities[0].window, Some([0.0, 200.0]));
    assert!(v.modalities[1].labels && !v.modalities[0].labels);
    assert_eq!(v.modalities[2].dims, [256, 256, 25]);
    assert_spacing(&v.modalities[3], [0.5, 0.5, 2.0]);
    assert!(v.modalities[3].notes.iter().any(|n| n.contains("from the options")));
}

/// `target` relative to `base` (both absolute), with `/` separators.
fn pathdiff(target: &std::path::Path, base: &std::path::Path) -> String {
    let t: Vec<_> = target.canonicalize().unwrap().components().map(|c| c.as_os_str().to_owned()).collect();
    let b: Vec<_> = base.canonicalize().unwrap().components().map(|c| c.as_os_str().to_owned()).collect();
    let common = t.iter().zip(&b).take_while(|(x, y)| x == y).count();
    let mut parts: Vec<String> = std::iter::repeat_n("..".to_string(), b.len() - common).collect();
    parts.extend(t[common..].iter().map(|c| c.to_string_lossy().into_owned()));
    parts.join("/")
}
