//! The reference grid on the real test volumes: two grids in one world (`ch2` +
//! `brain1_image`), and three files on one grid (`ch2`, `ch2bet`, `aal`) that must copy exactly.

use glam::DVec3;
use mmvi::volume::manifest::load_manifest;
use mmvi::volume::resample::{DEFAULT_MAX_VOXELS, reference_grid, resample};
use mmvi::volume::{Channel, Modality, MultiVolume, ReferenceGrid};
use mmvi_tests::test_data;

/// A manifest in a temporary folder naming test data files by absolute path.
fn load(entries: &[(&str, &str, bool)]) -> MultiVolume {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut text = String::from("name = \"test\"\n");
    for (name, file, labels) in entries {
        text += &format!("[[modality]]\nname = {name:?}\npath = {:?}\nlabels = {labels}\n", test_data(file));
    }
    let manifest = dir.path().join("set.toml");
    std::fs::write(&manifest, text).expect("write manifest");
    load_manifest(&manifest, DEFAULT_MAX_VOXELS).unwrap_or_else(|e| panic!("{}: {e}", manifest.display()))
}

/// The continuous reference-grid index of a world point.
fn grid_index(g: &ReferenceGrid, w: DVec3) -> DVec3 {
    (w - DVec3::from(g.origin)) / DVec3::from(g.spacing)
}

/// Trilinear interpolation of a modality's real values at continuous voxel index `q`, written
/// out independently of the resampler (inside the voxel-centre box only).
fn trilinear(m: &Modality, q: DVec3) -> f64 {
    let i0 = q.floor();
    let f = q - i0;
    let mut v = 0.0;
    for c in 0..8 {
        let (dx, dy, dz) = (c & 1, (c >> 1) & 1, (c >> 2) & 1);
        let w = [1.0 - f.x, f.x][dx] * [1.0 - f.y, f.y][dy] * [1.0 - f.z, f.z][dz];
        if w == 0.0 {
            continue;
        }
        let idx = |a: f64, d: usize, n: usize| ((a as usize) + d).min(n - 1);
        v += w * m.value(idx(i0.x, dx, m.dims[0]), idx(i0.y, dy, m.dims[1]), idx(i0.z, dz, m.dims[2]));
    }
    v
}

fn normalized(c: &Channel, real: f64) -> f32 {
    ((real - c.window[0]) / (c.window[1] - c.window[0])).clamp(0.0, 1.0) as f32
}

#[test]
fn grid_ch2_and_brain1_resample_onto_a_grid_that_covers_both() {
    let v = load(&[("T1", "ch2.nii.gz", false), ("lesion", "brain1_image.nrrd", false)]);
    let (ch2, brain1) = (&v.modalities[0], &v.modalities[1]);
    let g = reference_grid(&v, DEFAULT_MAX_VOXELS).expect("grid");

    // The finest spacing (brain1's in-plane 0.78125 mm), isotropic, covering both boxes.
    for s in g.spacing {
        assert!((s - 0.78125).abs() < 1e-9, "spacing {:?}", g.spacing);
    }
    let (glo, ghi) = g.world_bounds();
    for m in [ch2, brain1] {
        let (lo, hi) = m.world_bounds();
        for a in 0..3 {
            assert!(glo[a] <= lo[a] + 1e-9 && ghi[a] >= hi[a] - 1e-9, "{} axis {a} not covered", m.name);
        }
    }

    // Known voxel centres in world (RAS mm): the files' corners as the data README gives them.
    let w = |m: &Modality, i: f64, j: f64, k: f64| m.world_from_voxel.transform_point3(DVec3::new(i, j, k));
    assert!((w(ch2, 0.0, 0.0, 0.0) - DVec3::new(-90.0, -125.0, -71.0)).length() < 1e-9);
    assert!((w(ch2, 90.0, 125.0, 71.0)).length() < 1e-9, "ch2 voxel (90,125,71) is the world origin");
    // LPS origin (-99.609375, 99.609375, -78) is RAS (99.609375, -99.609375, -78).
    assert!((w(brain1, 0.0, 0.0, 0.0) - DVec3::new(99.609375, -99.609375, -78.0)).length() < 1e-9);
    assert!((w(brain1, 255.0, 255.0, 24.0) - DVec3::new(-99.609375, 99.609375, 78.0)).length() < 1e-9);

    let r = resample(&v, &g).expect("resample");
    let (c_t1, c_les) = (r.channel("T1").expect("T1"), r.channel("lesion").expect("lesion"));

    // A brain1 voxel centre lies on a reference voxel centre in x and y (the grid is in phase
    // with the finest modality), so there the resampled value is brain1's own column,
    // interpolated only between its 6.5 mm slices.
    let mut checked = 0;
    for (i, j, k) in [(128, 128, 12), (100, 140, 10), (60, 200, 15), (0, 0, 0), (255, 255, 24)] {
        let f = grid_index(&g, w(brain1, i as f64, j as f64, k as f64));
        assert!(
            (f.x - f.x.round()).abs() < 1e-6 && (f.y - f.y.round()).abs() < 1e-6,
            "brain1 ({i},{j},{k}) at grid {f}"
        );
        let (gi, gj, gk) = (f.x.round() as usize, f.y.round() as usize, f.z.round() as usize);
        let q = brain1.world_from_voxel.inverse().transform_point3(DVec3::from(g.world_of(gi, gj, gk)));
        assert!((q.x - i as f64).abs() < 1e-6 && (q.y - j as f64).abs() < 1e-6, "{q}");
        let qz = q.z.clamp(0.0, 24.0);
        let (k0, t) = (qz.floor() as usize, qz - qz.floor());
        let k1 = (k0 + 1).min(24);
        let want = brain1.value(i, j, k0) * (1.0 - t) + brain1.value(i, j, k1) * t;
        let got = c_les.data[g.index(gi, gj, gk)];
        assert!((got - normalized(c_les, want)).abs() < 1e-5, "brain1 ({i},{j},{k}): {got} vs {want}");
        if want > 0.0 {
            checked += 1;
        }
    }
    assert!(checked >= 2, "pick voxels with signal");

    // The reference voxel nearest to ch2's voxel (90,125,71) holds ch2 interpolated there.
    let f = grid_index(&g, DVec3::ZERO).round();
    let (gi, gj, gk) = (f.x as usize, f.y as usize, f.z as usize);
    let q = ch2.world_from_voxel.inverse().transform_point3(DVec3::from(g.world_of(gi, gj, gk)));
    assert!((q - DVec3::new(90.0, 125.0, 71.0)).abs().max_element() <= 0.5 * 0.78125 + 1e-9, "{q}");
    let got = c_t1.data[g.index(gi, gj, gk)];
    let want = normalized(c_t1, trilinear(ch2, q));
    assert!(want > 0.0 && (got - want).abs() < 1e-5, "ch2 near the origin: {got} vs {want}");

    // Outside a modality it is 0: the grid's first voxel lies outside both boxes.
    let corner = DVec3::from(g.world_of(0, 0, 0));
    assert!(corner.x < -90.5 && corner.y < -100.0);
    assert_eq!(c_t1.data[0], 0.0);
    assert_eq!(c_les.data[0], 0.0);
    // The two overlap only partly: each has signal where the other is 0 (ch2 reaches
    // higher in z, brain1 lower), and both have signal in the middle.
    let pairs = || c_t1.data.iter().zip(&c_les.data);
    assert!(pairs().any(|(&a, &b)| a > 0.0 && b == 0.0), "T1 only");
    assert!(pairs().any(|(&a, &b)| a == 0.0 && b > 0.0), "lesion only");
    assert!(pairs().any(|(&a, &b)| a > 0.0 && b > 0.0), "both");
}

#[test]
fn grid_colin_trio_keeps_its_grid_and_copies_exactly() {
    let v = load(&[
        ("T1", "ch2.nii.gz", false),
        ("brain", "ch2bet.nii.gz", false),
        ("atlas", "aal.nii.gz", true),
    ]);
    let g = reference_grid(&v, DEFAULT_MAX_VOXELS).expect("grid");
    assert_eq!(g.dims, [181, 217, 181]);
    assert_eq!(g.spacing, [1.0; 3]);
    assert_eq!(g.origin, [-90.0, -125.0, -71.0]);
    let r = resample(&v, &g).expect("resample");
    for (m, c) in v.modalities.iter().zip(&r.channels) {
        assert_eq!(c.name, m.name);
        assert_eq!(c.value_range, m.value_range);
        if m.labels {
            assert_eq!(c.window, [0.0, 116.0], "atlas window is [0, max label]");
        } else {
            assert!(
                c.window[0] < c.window[1] && c.window[1] <= m.value_range[1],
                "{}: {:?}",
                m.name,
                c.window
            );
        }
        let n = m.voxel_count();
        for idx in 0..n {
            let stored = m.voxels.get_f64(idx);
            let t = c.data[idx];
            if m.labels {
                assert_eq!(c.denormalize(t).round(), stored, "{} voxel {idx}", m.name);
            } else {
                assert!((t - normalized(c, m.scale(stored))).abs() < 1e-6, "{} voxel {idx}", m.name);
            }
        }
    }
    // Labels stay labels: every resampled atlas value is one of the file's labels.
    let atlas = &r.channels[2];
    let mut labels = std::collections::BTreeSet::new();
    for &t in &atlas.data {
        let l = atlas.denormalize(t);
        assert!((l - l.round()).abs() < 1e-3, "{l}");
        labels.insert(l.round() as u32);
    }
    assert_eq!(labels.first(), Some(&0));
    assert_eq!(labels.last(), Some(&116));
}

#[test]
fn grid_budget_enlarges_a_real_grid_uniformly() {
    let v = load(&[("T1", "ch2.nii.gz", false), ("lesion", "brain1_image.nrrd", false)]);
    let g = reference_grid(&v, 1_000_000).expect("grid");
    assert!(g.voxel_count() <= 1_000_000, "{:?}", g.dims);
    assert!(g.spacing[0] > 0.78125 && g.spacing.iter().all(|&s| s == g.spacing[0]), "{:?}", g.spacing);
    let r = resample(&v, &g).expect("resample");
    assert_eq!(r.channels[0].data.len(), g.voxel_count());
}
