//! The CPU backend's deferred renderer (`render/cpu/`: flat visibility buffer, bricked light
//! volumes, empty space stepped over by bricks) against the CPU twin it was laid out from
//! (`render/deferred/cpu_twin.rs`, the arithmetic of the WGSL): the same samples in the same
//! order, so the same light per pixel up to the order the splats are summed in. No GPU.

use std::sync::OnceLock;

use mmvi::render::cpu::CpuRenderer;
use mmvi::render::deferred::DeferredOptions;
use mmvi::render::deferred::cpu_twin::render_deferred_cpu;
use mmvi::render::{Algorithm, Scene};
use mmvi::transform::{self, ClusterTarget, ClusteredVolume, NoProgress, TransformOptions};
use mmvi::volume::{ResampledVolume, phantom, resample};
use serde_json::{Value, json};

/// The demo phantom at 60³ (not a multiple of the bricks; room for empty bricks around it),
/// clustered (K = 1024).
fn demo() -> &'static (ResampledVolume, ClusteredVolume) {
    static V: OnceLock<(ResampledVolume, ClusteredVolume)> = OnceLock::new();
    V.get_or_init(|| {
        let v = resample::to_reference(&phantom::phantom(60), 60 * 60 * 60).expect("resample the phantom");
        let opts = TransformOptions { target: ClusterTarget::Clusters(1024), ..Default::default() };
        let cv = transform::transform(&v, &opts, &NoProgress).expect("transform").0;
        (v, cv)
    })
}

fn scene(patch: Value) -> Scene {
    let base = json!({
        "camera": {"azimuth_deg": 30, "elevation_deg": 15, "distance": 3.6, "fov_y_deg": 30},
        "lights": [{"type": "directional", "azimuth_deg": -40, "elevation_deg": 50, "intensity": 1.0}],
        "transfer_functions": {
            "CT": {"points": [[0.0, 0.95, 0.9, 0.85, 0.0], [0.55, 0.95, 0.9, 0.85, 0.0], [0.8, 1.0, 0.95, 0.9, 0.3]]},
            "MRI": {"points": [[0.0, 0.8, 0.4, 0.3, 0.0], [0.6, 0.8, 0.4, 0.3, 0.0], [0.7, 0.85, 0.5, 0.4, 0.05], [0.8, 0.85, 0.5, 0.4, 0.0]]},
            "vessels": {"points": [[0.0, 0.9, 0.1, 0.1, 0.0], [0.3, 0.9, 0.1, 0.1, 0.0], [1.0, 1.0, 0.2, 0.1, 0.8]]},
            "labels": {"points": [[0.0, 0.2, 0.9, 0.3, 0.0], [0.93, 0.2, 0.9, 0.3, 0.0], [0.94, 0.2, 0.9, 0.3, 0.5]]}
        },
        "ambient": 0.1, "background": [0.05, 0.05, 0.1],
        "shading": {"phase_g": 0.3, "gradient_shading": 0.6},
        "quality": {"step_voxels": 0.5, "layers": 15}
    });
    let v = mmvi::render::scene::merge(base, patch);
    Scene::from_value(&v).unwrap_or_else(|e| panic!("bad test scene: {e}"))
}

/// Every case: the backend's linear image equals the twin's within float summation order,
/// and it took no more light samples and fewer visibility samples (the skipped ones read
/// opacity 0), with post-classified (the default) and pre-classified visibility.
#[test]
fn cpu_backend_deferred_is_its_twin() {
    let (raw, cv) = demo();
    let cases: Vec<(&str, Value, DeferredOptions)> = vec![
        ("front light", json!({}), DeferredOptions::default()),
        (
            "light behind",
            json!({"lights": [{"type": "directional", "azimuth_deg": 210, "elevation_deg": -15}]}),
            DeferredOptions::default(),
        ),
        (
            "two lights, one a point light",
            json!({"lights": [
                {"type": "directional", "azimuth_deg": -40, "elevation_deg": 50},
                {"type": "point", "azimuth_deg": 120, "elevation_deg": 10, "distance": 2.0, "color": [1.0, 0.7, 0.4], "intensity": 1.5}
            ]}),
            DeferredOptions::default(),
        ),
        ("paper entry points", json!({"quality": {"entry_points": "paper"}}), DeferredOptions::default()),
        ("attenuation stride 4", json!({}), DeferredOptions { attenuation_stride: 4, ..Default::default() }),
        ("attenuation stride 1", json!({}), DeferredOptions { attenuation_stride: 1, ..Default::default() }),
        (
            "light step of one view step",
            json!({}),
            DeferredOptions { light_step_factor: 1.0, ..Default::default() },
        ),
        (
            "orthographic, zoomed out",
            json!({"camera": {"fov_y_deg": 0, "distance": 6.0}}),
            DeferredOptions::default(),
        ),
        (
            "post-classified light samples",
            json!({"quality": {"light_classification": "post"}}),
            DeferredOptions::default(),
        ),
        ("no lights", json!({"lights": []}), DeferredOptions::default()),
        (
            "pre-classified visibility (nearest voxel)",
            json!({"quality": {"vis_classification": "pre"}}),
            DeferredOptions::default(),
        ),
    ];
    let mut failures = Vec::new();
    for (name, patch, options) in cases {
        let s = scene(patch);
        let mut cpu = CpuRenderer::new();
        cpu.set_deferred_options(options.clone()).unwrap();
        let h = cpu.upload_with_clusters("demo", raw, cv).unwrap();
        let size = 48;
        let fast = cpu
            .render_linear(&h, &s, Algorithm::Deferred, size, size)
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        let twin =
            render_deferred_cpu(cv, &s, size, size, &options).unwrap_or_else(|e| panic!("{name}: twin: {e}"));
        let (a, b) = (fast.linear.as_ref().unwrap(), twin.frame.linear.as_ref().unwrap());
        let peak = b.iter().cloned().fold(0.0f32, f32::max).max(1e-6);
        let worst = a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
        let d = fast.stats.deferred.as_ref().unwrap();
        println!(
            "{name}: worst |fast − twin| {worst:.2e} (peak {peak:.3}); splats {} / twin {}; light samples {} / twin {}",
            d.splats,
            twin.counts.splats,
            d.attenuation_samples + d.band_samples,
            twin.counts.attenuation_samples + twin.counts.band_samples
        );
        if worst > 2e-5 * peak.max(1.0) {
            failures.push(format!("{name}: worst difference {worst}"));
        }
        if d.splats != twin.counts.splats || d.light_rays_cast != twin.counts.rays_cast {
            failures.push(format!(
                "{name}: splats {} rays {} vs the twin's {} {}",
                d.splats, d.light_rays_cast, twin.counts.splats, twin.counts.rays_cast
            ));
        }
        if d.attenuation_samples + d.band_samples > twin.counts.attenuation_samples + twin.counts.band_samples
        {
            failures.push(format!("{name}: more light samples than the twin"));
        }
        // The skip grid of either classification steps over samples that read opacity 0.
        let twin_vis = twin.counts.visibility_samples;
        if d.visibility_samples >= twin_vis {
            failures.push(format!(
                "{name}: visibility samples {} not below the twin's {twin_vis}",
                d.visibility_samples
            ));
        }
    }
    assert!(failures.is_empty(), "{failures:?}");
}
