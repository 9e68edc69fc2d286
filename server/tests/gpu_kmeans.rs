//! GPU tests of stage 1's clustering on the GPU (`transform::gpu_kmeans`, issue #19 part 2), on
//! the CPU adapter (lavapipe) by default: the assignment pass finds the brute-force nearest and
//! second-nearest centre, and a transform with its searches on the GPU gives the CPU path's
//! clusters, within the stated tolerance: assignments identical except at near-ties, NAE within
//! 1 % relative. Every test name starts with `gpu_`.

use std::sync::atomic::{AtomicBool, Ordering};

use mmvi::render::GpuOptions;
use mmvi::transform::gpu_kmeans::{GpuAssigner, nearest2_cpu};
use mmvi::transform::kmeans::SplitMix64;
use mmvi::transform::{
    self, ClusterTarget, NoProgress, Progress, TransformError, TransformOptions, WeightOptions, synthetic,
};

fn assigner() -> GpuAssigner {
    GpuAssigner::new(&GpuOptions::for_tests()).unwrap_or_else(|e| panic!("no GPU for the tests: {e}"))
}

fn uniform(rng: &mut SplitMix64) -> f32 {
    (rng.next_u64() >> 40) as f32 / (1u64 << 24) as f32
}

#[test]
fn gpu_nearest2_is_the_brute_force_nearest_and_second_nearest() {
    let gpu = assigner();
    let mut rng = SplitMix64(5);
    // 1500 centres of 3 modalities span three workgroup tiles; 100 000 queries several dispatches.
    for (dims, k, count) in [(3usize, 1500usize, 100_000usize), (5, 300, 20_000), (2, 1, 1000)] {
        let centres: Vec<f32> = (0..k * dims).map(|_| uniform(&mut rng)).collect();
        let queries: Vec<f32> = (0..count)
            .flat_map(|_| {
                let x: Vec<f32> = (0..dims).map(|_| uniform(&mut rng)).collect();
                let w: Vec<f32> = (0..dims).map(|_| 0.05 + uniform(&mut rng)).collect();
                x.into_iter().chain(w)
            })
            .collect();
        if k == 1500 {
            assert!(gpu.batch_queries(k, dims) < count, "several dispatches");
        }
        let got = gpu.nearest2(&centres, dims, &queries, &NoProgress).unwrap();
        assert_eq!(got.len(), count);
        let mut differ = 0;
        for (q, g) in queries.chunks_exact(2 * dims).zip(&got) {
            let c = nearest2_cpu(&centres, dims, q);
            if k == 1 {
                assert_eq!(g.d2, f32::INFINITY);
            }
            assert!((g.d1 - c.d1).abs() <= 1e-5 * c.d1.max(1e-6), "d1 {} vs {}", g.d1, c.d1);
            if c.d2.is_finite() {
                assert!((g.d2 - c.d2).abs() <= 1e-5 * c.d2.max(1e-6), "d2 {} vs {}", g.d2, c.d2);
            }
            if g.index != c.index {
                // Only where the two nearest are within rounding of each other.
                assert!(c.d2 - c.d1 <= 1e-5 * c.d1.max(1e-6), "index {} vs {} at {c:?}", g.index, c.index);
                differ += 1;
            }
        }
        assert!(differ * 10_000 <= count, "{differ} of {count} differ");
    }
}

/// A small noisy float set on the scalable path (adaptive merge, coreset, voxel passes).
fn scalable() -> (mmvi::volume::ResampledVolume, TransformOptions) {
    let v = synthetic::noisy_hurricane([40, 36, 12], 3, 0.08);
    let o = TransformOptions {
        target: ClusterTarget::Clusters(24),
        weights: WeightOptions { scheme: "occlusion,boundary".parse().unwrap(), ..Default::default() },
        seed: 9,
        max_points: 6000,
        coreset_min_points: 0,
        ..TransformOptions::default()
    };
    (v, o)
}

/// Runs the transform on the CPU and with `gpu`; checks the tolerance; returns the fraction of
/// voxels with the same cluster.
fn compare(v: &mmvi::volume::ResampledVolume, o: &TransformOptions, gpu: &GpuAssigner) -> f64 {
    let (cc, rc) = transform::transform_on(v, o, &NoProgress, None).unwrap();
    let (cg, rg) = transform::transform_on(v, o, &NoProgress, Some(gpu)).unwrap();
    assert_eq!(rc.device, "cpu");
    assert!(rg.device.starts_with("gpu: "), "{}", rg.device);
    assert_eq!(rc.clusters, rg.clusters);
    assert!((rg.nae - rc.nae).abs() <= 0.01 * rc.nae, "NAE gpu {} vs cpu {}", rg.nae, rc.nae);
    assert!(
        (rg.weighted_nae - rc.weighted_nae).abs() <= 0.01 * rc.weighted_nae,
        "weighted NAE gpu {} vs cpu {}",
        rg.weighted_nae,
        rc.weighted_nae
    );
    let voxels = v.grid.voxel_count();
    let same = (0..voxels).filter(|&i| cc.ids.get(i) == cg.ids.get(i)).count();
    eprintln!(
        "{same} of {voxels} voxels agree; NAE cpu {} gpu {}; searches cpu {} gpu {}",
        rc.nae, rg.nae, rc.searches, rg.searches
    );
    // Deterministic: the GPU path twice gives the same bytes.
    let (again, _) = transform::transform_on(v, o, &NoProgress, Some(gpu)).unwrap();
    assert_eq!(cg.to_bytes().unwrap(), again.to_bytes().unwrap(), "same run, same bytes");
    same as f64 / voxels as f64
}

#[test]
fn gpu_transform_gives_the_cpu_clusters_on_merged_points() {
    let gpu = assigner();
    // 8-bit-like blobs: every voxel takes its merged point's cluster (no voxel pass).
    let v = synthetic::blobs([24, 20, 16], 3, 5);
    let o = TransformOptions { target: ClusterTarget::Clusters(40), ..TransformOptions::default() };
    let same = compare(&v, &o, &gpu);
    assert!(same >= 0.999, "{same} of the voxels have the CPU path's cluster");
}

#[test]
fn gpu_transform_gives_the_cpu_clusters_on_the_scalable_path() {
    let gpu = assigner();
    let (v, o) = scalable();
    let same = compare(&v, &o, &gpu);
    assert!(same >= 0.999, "{same} of the voxels have the CPU path's cluster");
    // With voxel passes that move centres (sums on the CPU in voxel order).
    let same = compare(&v, &TransformOptions { refine_passes: 2, ..o }, &gpu);
    assert!(same >= 0.999, "{same} of the voxels have the CPU path's cluster");
}

/// Cancels once the voxel passes begin.
struct CancelInRefine(AtomicBool);

impl Progress for CancelInRefine {
    fn begin(&self, phase: &str, _total: u64) {
        if phase == "refine" {
            self.0.store(true, Ordering::SeqCst);
        }
    }

    fn cancelled(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
}

#[test]
fn gpu_transform_cancel_inside_the_voxel_passes_stops_it() {
    let gpu = assigner();
    let (v, o) = scalable();
    let p = CancelInRefine(AtomicBool::new(false));
    let e = transform::transform_on(&v, &o, &p, Some(&gpu)).unwrap_err();
    assert!(matches!(e, TransformError::Cancelled), "{e}");
}

#[test]
fn gpu_device_names_parse_and_a_bad_one_is_a_clear_error() {
    use transform::ClusterDevice;
    assert_eq!("gpu".parse::<ClusterDevice>(), Ok(ClusterDevice::Gpu));
    assert_eq!(" CPU ".parse::<ClusterDevice>(), Ok(ClusterDevice::Cpu));
    assert_eq!("auto".parse::<ClusterDevice>(), Ok(ClusterDevice::Auto));
    assert_eq!("tpu".parse::<ClusterDevice>(), Err("unknown device `tpu`: expected cpu, gpu or auto".into()));
    // `cpu` opens nothing; the options default to it.
    assert!(GpuAssigner::open(ClusterDevice::Cpu).unwrap().is_none());
    assert_eq!(TransformOptions::default().device, ClusterDevice::Cpu);
}
