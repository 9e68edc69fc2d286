//! Tests of the whole transform on synthetic volumes built directly on a reference grid.

use super::synthetic::blobs;
use super::*;
use crate::volume::{Channel, ReferenceGrid, VoxelType};

fn opts(k: usize) -> TransformOptions {
    TransformOptions { target: ClusterTarget::Clusters(k), ..TransformOptions::default() }
}

fn run(v: &ResampledVolume, o: &TransformOptions) -> (ClusteredVolume, TransformReport) {
    transform(v, o, &NoProgress).expect("transform")
}

fn volume_of(dims: [usize; 3], chans: Vec<(&str, Vec<f32>, bool)>) -> ResampledVolume {
    ResampledVolume {
        name: "test".into(),
        grid: ReferenceGrid { dims, spacing: [1.0; 3], origin: [0.0; 3] },
        channels: chans
            .into_iter()
            .map(|(name, data, labels)| Channel {
                name: name.into(),
                data,
                window: [0.0, 1.0],
                value_range: [0.0, 1.0],
                unit: None,
                labels,
                source_type: VoxelType::F32,
            })
            .collect(),
    }
}

#[test]
fn weighted_centroid_is_the_weighted_mean_of_its_voxels() {
    let v = blobs([24, 20, 16], 3, 5);
    let o = TransformOptions {
        weights: WeightOptions { scheme: "occlusion,boundary".parse().unwrap(), ..Default::default() },
        ..opts(40)
    };
    let (c, _) = run(&v, &o);
    let w = weights::compute_weights(&v, &o.weights, &|| ()).unwrap();
    let k = c.clusters();
    let n = v.channels.len();
    let mut sw = vec![0f64; k * n];
    let mut swx = vec![0f64; k * n];
    for vox in 0..v.grid.voxel_count() {
        let id = c.ids.get(vox) as usize;
        for i in 0..n {
            let wi = w.get(i, vox) as f64;
            sw[id * n + i] += wi;
            swx[id * n + i] += wi * v.channels[i].data[vox] as f64;
        }
    }
    for id in 0..k {
        for i in 0..n {
            let mean = swx[id * n + i] / sw[id * n + i];
            let stored = clustered::unorm16(c.table.row(id)[i]) as f64;
            // u16 storage (±0.5/65535) plus f32 sums.
            assert!(
                (mean - stored).abs() < 2e-5,
                "cluster {id} modality {i}: weighted mean {mean}, table {stored}"
            );
        }
    }
}

#[test]
fn weighting_a_modality_lowers_its_error_at_equal_k() {
    // The paper's Fig. 8 effect, on synthetic blobs.
    let v = blobs([32, 32, 24], 3, 9);
    let (_, plain) = run(&v, &opts(24));
    let weighted = TransformOptions {
        weights: WeightOptions { user: vec![("m1".into(), 8.0)], ..Default::default() },
        ..opts(24)
    };
    let (_, w) = run(&v, &weighted);
    assert_eq!(plain.clusters, w.clusters);
    let (a, b) = (plain.per_modality[1].nae, w.per_modality[1].nae);
    assert!(b < 0.8 * a, "weighted modality: NAE {b} should drop clearly below {a}");
    // The others pay for it.
    assert!(
        w.per_modality[0].nae + w.per_modality[2].nae > plain.per_modality[0].nae + plain.per_modality[2].nae
    );
}

#[test]
fn same_seed_gives_the_same_bytes_whatever_the_threads() {
    let v = blobs([20, 18, 14], 3, 2);
    let o = TransformOptions {
        weights: WeightOptions { scheme: "occlusion,boundary".parse().unwrap(), ..Default::default() },
        seed: 42,
        ..opts(64)
    };
    let bytes = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| run(&v, &o).0.to_bytes().unwrap())
    };
    let one = bytes(1);
    assert_eq!(one, bytes(3));
    assert_eq!(one, bytes(2));
}

#[test]
fn more_clusters_than_distinct_vectors_gives_one_per_vector() {
    let data: Vec<f32> = (0..1000).map(|i| [0.1, 0.4, 0.4, 0.9, 0.25][i % 5]).collect();
    let other: Vec<f32> = (0..1000).map(|i| [0.0, 0.5, 0.5, 1.0, 0.75][i % 5]).collect();
    let v = volume_of([10, 10, 10], vec![("a", data, false), ("b", other, false)]);
    let (c, r) = run(&v, &opts(100));
    assert_eq!(r.distinct_vectors, 4);
    assert_eq!(c.clusters(), 4);
    assert!(r.nae < 1e-5, "{}", r.nae);
    let decoded = c.decode_intensities();
    for (a, b) in decoded.channels.iter().zip(&v.channels) {
        assert!(a.data.iter().zip(&b.data).all(|(x, y)| (x - y).abs() < 1e-5));
    }
}

#[test]
fn target_error_grows_k_until_the_error_is_below_it() {
    let v = blobs([24, 24, 16], 2, 3);
    let o = TransformOptions { target: ClusterTarget::Error(0.004), ..TransformOptions::default() };
    let (c, r) = run(&v, &o);
    assert!(r.weighted_nae < 0.004 + 1e-3, "{}", r.weighted_nae);
    let (_, coarse) = run(&v, &TransformOptions { target: ClusterTarget::Error(0.02), ..o.clone() });
    assert!(coarse.clusters < c.clusters());
    assert!(coarse.weighted_nae < 0.02 + 1e-3);
}

#[test]
fn label_columns_hold_real_labels() {
    let labels: Vec<f32> = (0..4096).map(|i| ((i / 7) % 5) as f32 / 4.0).collect();
    let smooth: Vec<f32> = (0..4096).map(|i| (i as f32 / 4096.0).sqrt()).collect();
    let v = volume_of([16, 16, 16], vec![("t1", smooth, false), ("atlas", labels, true)]);
    let (c, _) = run(&v, &opts(6));
    for k in 0..c.clusters() {
        let l = clustered::unorm16(c.table.row(k)[1]) * 4.0;
        assert!((l - l.round()).abs() < 1e-3, "cluster {k}: label column {l} is not a label");
    }
}

#[test]
fn fast_and_plain_lloyd_reach_comparable_errors() {
    let v = blobs([20, 20, 12], 3, 4);
    let (_, fast) = run(&v, &opts(32));
    let (_, plain) = run(&v, &TransformOptions { algorithm: Algorithm::PlainLloyd, ..opts(32) });
    assert!(plain.iterations > 2, "plain Lloyd ran {} iterations", plain.iterations);
    assert_eq!((fast.clusters, plain.clusters), (32, 32));
    assert!(fast.nae < plain.nae * 1.25, "fast {} plain {}", fast.nae, plain.nae);
    // Volumes repeat themselves: Forgy seeding still finds K distinct vectors.
    let mut half_empty = blobs([20, 20, 12], 2, 4);
    half_empty.channels.iter_mut().for_each(|c| c.data[..2400].iter_mut().for_each(|x| *x = 0.0));
    let (_, plain) = run(&half_empty, &TransformOptions { algorithm: Algorithm::PlainLloyd, ..opts(32) });
    assert_eq!(plain.clusters, 32);
}

#[test]
fn decode_gives_the_table_values_on_the_grid() {
    let v = blobs([10, 9, 8], 5, 1);
    let (c, r) = run(&v, &opts(50));
    let d = c.decode_intensities();
    assert_eq!(d.grid, v.grid);
    assert_eq!(d.channels.len(), 5);
    let mut sum = 0f64;
    for (a, b) in d.channels.iter().zip(&v.channels) {
        assert_eq!(a.name, b.name);
        sum += a.data.iter().zip(&b.data).map(|(x, y)| (x - y).abs() as f64).sum::<f64>();
    }
    let nae = sum / (5 * v.grid.voxel_count()) as f64;
    assert!((nae - r.nae).abs() < 1e-9, "{nae} vs {}", r.nae);
    // 5 modalities: two texels per row.
    let tex = c.table_texture(64).unwrap();
    assert_eq!(tex.texels_per_row, 2);
    for k in 0..c.clusters() as u32 {
        for m in 0..5 {
            assert_eq!(tex.get(k, m), c.table.row(k as usize)[m]);
        }
    }
}

#[test]
fn error_volume_bounds_the_voxel_error() {
    let v = blobs([12, 12, 12], 2, 8);
    let (c, _) = run(&v, &opts(8));
    let e = c.error.as_ref().expect("error volume by default");
    assert!(e.scale > 0.0);
    assert_eq!(e.data.iter().copied().max(), Some(255));
    let (c2, _) = run(&v, &TransformOptions { error_volume: false, ..opts(8) });
    assert!(c2.error.is_none());
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let mut v = blobs([4, 4, 4], 2, 1);
    v.channels[1].data[17] = f32::NAN;
    let e = transform(&v, &opts(4), &NoProgress).unwrap_err();
    assert!(e.to_string().contains("non-finite intensity at voxel 17"), "{e}");
    let v = blobs([4, 4, 4], 2, 1);
    let o = TransformOptions {
        weights: WeightOptions { user: vec![("T9".into(), 2.0)], ..Default::default() },
        ..opts(4)
    };
    let e = transform(&v, &o, &NoProgress).unwrap_err();
    assert!(e.to_string().contains("no modality named `T9`"), "{e}");
    assert!(transform(&v, &opts(0), &NoProgress).is_err());
    let mut short = blobs([4, 4, 4], 1, 1);
    short.channels[0].data.pop();
    assert!(matches!(transform(&short, &opts(4), &NoProgress), Err(TransformError::ChannelLength { .. })));
    let none = ResampledVolume { channels: vec![], ..blobs([2, 2, 2], 1, 1) };
    assert!(matches!(transform(&none, &opts(4), &NoProgress), Err(TransformError::NoModalities)));
}

#[test]
fn large_k_seeds_from_a_grid_and_keeps_the_invariants() {
    // More than 65 536 clusters: grid seeding, 32-bit IDs.
    let mut seed = 5u64;
    let mut noise = |n: usize| -> Vec<f32> {
        (0..n)
            .map(|_| {
                seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                (seed >> 40) as f32 / (1u64 << 24) as f32
            })
            .collect()
    };
    let n = 64 * 64 * 32;
    let v =
        volume_of([64, 64, 32], vec![("a", noise(n), false), ("b", noise(n), false), ("c", noise(n), false)]);
    let o = TransformOptions {
        target: ClusterTarget::Clusters(70_000),
        error_volume: false,
        ..TransformOptions::default()
    };
    let (c, r) = run(&v, &o);
    assert!(r.distinct_vectors > 70_000, "{}", r.distinct_vectors);
    assert_eq!(c.clusters(), 70_000);
    assert_eq!(c.ids.bytes_per_id(), 4);
    assert!(c.ids.max_id() == Some(69_999));
    // Every cluster has voxels, and the same run gives the same bytes.
    let mut used = vec![false; 70_000];
    for i in 0..c.ids.len() {
        used[c.ids.get(i) as usize] = true;
    }
    assert!(used.iter().all(|&u| u));
    assert!(r.nae < 0.01, "{}", r.nae);
    assert_eq!(c.to_bytes().unwrap(), run(&v, &o).0.to_bytes().unwrap());
}

/// A small noisy float set and options that force the scalable path: adaptive quantization
/// (few points allowed), a coreset (many points per cluster) and voxel passes.
fn scalable_case() -> (ResampledVolume, TransformOptions) {
    let v = synthetic::noisy_hurricane([40, 36, 12], 3, 0.08);
    let o = TransformOptions {
        weights: WeightOptions { scheme: "occlusion,boundary".parse().unwrap(), ..Default::default() },
        seed: 9,
        max_points: 6000,
        coreset_min_points: 0,
        ..opts(24)
    };
    (v, o)
}

#[test]
fn scalable_path_is_deterministic_whatever_the_threads() {
    let (v, o) = scalable_case();
    let run_with = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let (c, r) = run(&v, &o);
            (c.to_bytes().unwrap(), r)
        })
    };
    let (one, r) = run_with(1);
    // The path under test really ran: a coarser merge, a coreset and voxel passes.
    assert!(r.distinct_vectors > o.max_points, "{} distinct", r.distinct_vectors);
    assert!(
        r.merged_points <= o.max_points && r.quant_bits < 10,
        "{} points at {} bits",
        r.merged_points,
        r.quant_bits
    );
    assert!(r.coreset_points > 0 && r.coreset_points < r.merged_points);
    assert_eq!(r.refine.as_ref().map(|x| x.passes), Some(o.refine_passes));
    assert_eq!(one, run_with(2).0);
    assert_eq!(one, run_with(3).0);
}

#[test]
fn voxel_passes_give_every_voxel_its_nearest_centre_and_lower_the_error() {
    let (v, o) = scalable_case();
    let (c, r) = run(&v, &o);
    let w = weights::compute_weights(&v, &o.weights, &|| ()).unwrap();
    let (n, k) = (v.channels.len(), c.clusters());
    let table: Vec<f32> =
        (0..k).flat_map(|id| c.table.row(id).iter().map(|&x| clustered::unorm16(x))).collect();
    let dist = |vox: usize, id: usize| -> f32 {
        (0..n).map(|i| w.get(i, vox) * (v.channels[i].data[vox] - table[id * n + i]).powi(2)).sum()
    };
    for vox in 0..v.grid.voxel_count() {
        let own = dist(vox, c.ids.get(vox) as usize);
        let best = (0..k).map(|id| dist(vox, id)).fold(f32::INFINITY, f32::min);
        // The assignment used the f32 centres; the table rounds them to 16 bits.
        assert!(
            own <= best + 2e-4 * w.get(0, vox).max(w.get(1, vox)).max(w.get(2, vox)),
            "voxel {vox}: {own} vs {best}"
        );
    }
    // Without voxel passes every voxel keeps its (coarse) cell's cluster: the error is higher.
    let coarse = TransformOptions { max_points: usize::MAX, quant_bits: r.quant_bits, ..o.clone() };
    let (_, rc) = run(&v, &coarse);
    assert_eq!(rc.refine, None);
    assert!(r.weighted_nae < rc.weighted_nae, "refined {} vs cells {}", r.weighted_nae, rc.weighted_nae);
}

/// Records phases and messages, and cancels once a chosen phase has begun.
struct CancelAt {
    phase: &'static str,
    flag: std::sync::atomic::AtomicBool,
    /// `advance` calls after the flag was set.
    after: std::sync::atomic::AtomicUsize,
    messages: std::sync::Mutex<Vec<String>>,
}

impl CancelAt {
    fn new(phase: &'static str) -> CancelAt {
        CancelAt { phase, flag: false.into(), after: 0.into(), messages: Default::default() }
    }
}

impl Progress for CancelAt {
    fn begin(&self, phase: &str, _total: u64) {
        self.messages.lock().unwrap().push(format!("begin {phase}"));
    }

    fn advance(&self, _steps: u64) {
        if self.flag.load(std::sync::atomic::Ordering::SeqCst) {
            self.after.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        }
    }

    fn message(&self, m: &str) {
        let mut ms = self.messages.lock().unwrap();
        ms.push(m.to_string());
        // Cancel after the first report of the chosen phase: an iteration has run.
        if ms.iter().any(|x| x == &format!("begin {}", self.phase))
            && !ms.last().unwrap().starts_with("begin")
        {
            self.flag.store(true, std::sync::atomic::Ordering::SeqCst);
        }
    }

    fn cancelled(&self) -> bool {
        self.flag.load(std::sync::atomic::Ordering::SeqCst)
    }
}

#[test]
fn lloyd_reports_iterations_and_a_cancel_stops_it_at_the_next_check() {
    let v = blobs([24, 20, 16], 3, 5);
    let p = CancelAt::new("lloyd");
    let e = transform(&v, &opts(40), &p).unwrap_err();
    assert!(matches!(e, TransformError::Cancelled), "{e}");
    let ms = p.messages.lock().unwrap();
    let it = ms.iter().find(|m| m.starts_with("iteration 1,")).expect("an iteration report");
    assert!(it.contains("changed") && it.contains("objective change"), "{it}");
    // Cancelled right after that first report: no further iteration ran, nothing after it.
    assert_eq!(p.after.load(std::sync::atomic::Ordering::SeqCst), 0);
    assert!(!ms.iter().any(|m| m.starts_with("iteration 2,") || m == "begin finalize"), "{ms:?}");
}

#[test]
fn a_cancel_inside_the_voxel_passes_stops_them() {
    let (v, o) = scalable_case();
    // Passes that move centres, then the last assignment: the cancel acts between passes.
    let o = TransformOptions { refine_passes: 2, ..o };
    let p = CancelAt::new("refine");
    let e = transform(&v, &o, &p).unwrap_err();
    assert!(matches!(e, TransformError::Cancelled), "{e}");
    let ms = p.messages.lock().unwrap();
    assert!(ms.iter().any(|m| m.starts_with("pass 1:")), "{ms:?}");
    assert!(!ms.iter().any(|m| m.starts_with("pass 2:") || m == "begin finalize"), "{ms:?}");
}
