//! The native CPU backend (`render/cpu/`, issue #14) against the GPU path on the test
//! adapter (lavapipe by default): the same images (NAE ≤ 0.002) for `standard`, `reference`
//! and `deferred` (both entry-point modes, two coloured lights, a clip, post-classified light
//! samples) on the demo phantom, the same stats fields, and cancellation. The analytic checks
//! (slab transmittance, shadow geometry) run on both backends in `gpu_render.rs`.

use std::sync::OnceLock;

use mmvi::render::cpu::CpuRenderer;
use mmvi::render::output::nae_rgba8;
use mmvi::render::{Algorithm, CancelToken, Frame, GpuContext, GpuOptions, Renderer, Scene, VolumeHandle};
use mmvi::transform::{self, ClusterTarget, ClusteredVolume, NoProgress, TransformOptions};
use mmvi::volume::{ResampledVolume, phantom, resample};
use serde_json::{Value, json};

fn context() -> GpuContext {
    match GpuContext::with_options(&GpuOptions::for_tests()) {
        Ok(c) => c,
        Err(e) => panic!("no GPU context for the tests: {e}"),
    }
}

fn scene(v: Value) -> Scene {
    Scene::from_value(&v).unwrap_or_else(|e| panic!("bad test scene: {e}"))
}

/// The demo phantom at 32³, as read and clustered (K = 1024).
fn demo() -> &'static (ResampledVolume, ClusteredVolume) {
    static V: OnceLock<(ResampledVolume, ClusteredVolume)> = OnceLock::new();
    V.get_or_init(|| {
        let v = resample::to_reference(&phantom::phantom(32), 32 * 32 * 32).expect("resample the phantom");
        let opts = TransformOptions { target: ClusterTarget::Clusters(1024), ..Default::default() };
        let cv = transform::transform(&v, &opts, &NoProgress).expect("transform").0;
        (v, cv)
    })
}

/// The golden scene of the phantom: every modality visible, two coloured lights, gradient
/// shading; `patch` merged in.
fn golden(patch: Value) -> Scene {
    let base = json!({
        "camera": {"azimuth_deg": 30, "elevation_deg": 15, "distance": 3.6, "fov_y_deg": 30},
        "lights": [
            {"type": "directional", "azimuth_deg": -40, "elevation_deg": 50, "intensity": 1.0},
            {"type": "point", "azimuth_deg": 120, "elevation_deg": 10, "distance": 2.0, "color": [1.0, 0.7, 0.4], "intensity": 1.5}
        ],
        "transfer_functions": {
            "CT": {"points": [[0.0, 0.95, 0.9, 0.85, 0.0], [0.55, 0.95, 0.9, 0.85, 0.0], [0.8, 1.0, 0.95, 0.9, 0.3]]},
            "MRI": {"points": [[0.0, 0.8, 0.4, 0.3, 0.0], [0.6, 0.8, 0.4, 0.3, 0.0], [0.7, 0.85, 0.5, 0.4, 0.05], [0.8, 0.85, 0.5, 0.4, 0.0]]},
            "vessels": {"points": [[0.0, 0.9, 0.1, 0.1, 0.0], [0.3, 0.9, 0.1, 0.1, 0.0], [1.0, 1.0, 0.2, 0.1, 0.8]]},
            "labels": {"points": [[0.0, 0.2, 0.9, 0.3, 0.0], [0.93, 0.2, 0.9, 0.3, 0.0], [0.94, 0.2, 0.9, 0.3, 0.5]]}
        },
        "ambient": 0.1, "background": [0.05, 0.05, 0.1],
        "shading": {"phase_g": 0.3, "gradient_shading": 0.6},
        "quality": {"step_voxels": 0.5, "layers": 31}
    });
    scene(mmvi::render::scene::merge(base, patch))
}

struct Pair {
    gpu: Renderer,
    gpu_handle: VolumeHandle,
    cpu: CpuRenderer,
    cpu_handle: VolumeHandle,
}

fn pair() -> Pair {
    let (raw, cv) = demo();
    let mut gpu = Renderer::new(&context()).unwrap();
    let gpu_handle = gpu.upload_with_clusters("demo", raw, cv).unwrap();
    let mut cpu = CpuRenderer::new();
    let cpu_handle = cpu.upload_with_clusters("demo", raw, cv).unwrap();
    Pair { gpu, gpu_handle, cpu, cpu_handle }
}

impl Pair {
    fn both(&mut self, s: &Scene, a: Algorithm, size: u32) -> (Frame, Frame) {
        let g = self.gpu.render(&self.gpu_handle, s, a, size, size).unwrap_or_else(|e| panic!("gpu: {e}"));
        let c = self.cpu.render(&self.cpu_handle, s, a, size, size).unwrap_or_else(|e| panic!("cpu: {e}"));
        (g, c)
    }
}

/// Every golden case: the CPU backend's image is the GPU path's within NAE 0.002, and the
/// frames carry the same stats fields.
#[test]
fn gpu_cpu_backend_matches_the_gpu_on_the_golden_scenes() {
    let mut p = pair();
    let cases: Vec<(&str, Algorithm, Value, u32)> = vec![
        ("standard", Algorithm::Standard, json!({"lights": []}), 96),
        ("reference 2 lights", Algorithm::Reference, json!({}), 48),
        ("deferred exact 2 lights", Algorithm::Deferred, json!({}), 96),
        ("deferred paper 2 lights", Algorithm::Deferred, json!({"quality": {"entry_points": "paper"}}), 96),
        (
            "deferred 1 light post-classified",
            Algorithm::Deferred,
            json!({"lights": [{"type": "directional", "azimuth_deg": -40, "elevation_deg": 50}],
                   "quality": {"light_classification": "post"}}),
            64,
        ),
        (
            "deferred clipped",
            Algorithm::Deferred,
            json!({"clip": {"box": [[0, 0, 0], [0.6, 1, 1]], "planes": [{"normal": [0, 1, 1], "offset": 0.3}]}}),
            96,
        ),
        ("deferred 0 lights", Algorithm::Deferred, json!({"lights": []}), 96),
    ];
    let mut failures = Vec::new();
    for (name, a, patch, size) in cases {
        let s = golden(patch);
        let (g, c) = p.both(&s, a, size);
        let nae = nae_rgba8(&g.rgba8, &c.rgba8).unwrap();
        eprintln!(
            "{name}: NAE {nae:.5}; gpu {:.0} ms, cpu {:.0} ms; samples gpu {} cpu {}",
            g.stats.render_ms, c.stats.render_ms, g.stats.samples, c.stats.samples
        );
        if nae > 0.002 {
            failures.push(format!("{name}: NAE {nae}"));
        }
        let keys = |f: &Frame| {
            let v = serde_json::to_value(&f.stats).unwrap();
            let mut k: Vec<String> = v.as_object().unwrap().keys().cloned().collect();
            if let Some(d) = v.get("deferred").and_then(|d| d.as_object()) {
                k.extend(d.keys().map(|x| format!("deferred.{x}")));
            }
            k.sort();
            k
        };
        assert_eq!(keys(&g), keys(&c), "{name}: the stats fields differ");
        assert_eq!((c.stats.lights, c.stats.algorithm), (g.stats.lights, g.stats.algorithm));
        assert!(c.stats.adapter.starts_with("cpu"), "{}", c.stats.adapter);
        assert!(c.stats.volume_gpu_bytes > 0 && c.stats.frame_gpu_bytes > 0, "{name}: memory reported");
    }
    assert!(failures.is_empty(), "CPU backend differs from the GPU: {failures:?}");
}

/// The light volumes are made once per transfer function, kept between frames, and counted in
/// the renderer's memory; a cancelled frame (token cancelled, or past its deadline) stops
/// with `Cancelled` and leaves the renderer able to draw the next one.
#[test]
fn gpu_cpu_backend_caches_per_transfer_function_and_cancels() {
    let (raw, cv) = demo();
    let mut r = CpuRenderer::new();
    let h = r.upload_with_clusters("demo", raw, cv).unwrap();
    let held = r.gpu_bytes();
    let s = golden(json!({}));
    let first = r.render(&h, &s, Algorithm::Deferred, 48, 48).unwrap();
    let d = first.stats.deferred.as_ref().unwrap();
    assert!(d.light_volumes_built && d.light_volume_bytes > 0);
    assert!(r.gpu_bytes() >= held + d.light_volume_bytes);
    let mut moved = s.clone();
    moved.camera.azimuth_deg += 40.0;
    let second = r.render(&h, &moved, Algorithm::Deferred, 48, 48).unwrap();
    assert!(!second.stats.deferred.as_ref().unwrap().light_volumes_built, "kept across a camera move");

    let cancelled = CancelToken::new();
    cancelled.cancel();
    for a in [Algorithm::Deferred, Algorithm::Standard, Algorithm::Reference] {
        let e = r.render_cancellable(&h, &s, a, 48, 48, &cancelled).unwrap_err();
        assert!(e.is_cancelled(), "{a}: {e}");
    }
    let past = CancelToken::new().with_deadline(std::time::Instant::now());
    let e = r.render_cancellable(&h, &s, Algorithm::Deferred, 48, 48, &past).unwrap_err();
    assert!(e.is_cancelled(), "{e}");
    let again = r.render(&h, &s, Algorithm::Deferred, 48, 48).unwrap();
    assert_eq!(again.rgba8, first.rgba8, "the same frame after the cancelled ones");
    assert!(!again.stats.deferred.as_ref().unwrap().light_volumes_built);

    // A transfer-function change rebuilds them.
    let mut tf = s.clone();
    tf.ambient = 0.2;
    let same_tf = r.render(&h, &tf, Algorithm::Deferred, 48, 48).unwrap();
    assert!(!same_tf.stats.deferred.as_ref().unwrap().light_volumes_built, "ambient is not a TF");
    let recolour = golden(
        json!({"transfer_functions": {"vessels": {"points": [[0.0, 0.1, 0.9, 0.1, 0.0], [1.0, 0.1, 0.9, 0.1, 0.6]]}}}),
    );
    let rebuilt = r.render(&h, &recolour, Algorithm::Deferred, 48, 48).unwrap();
    assert!(rebuilt.stats.deferred.as_ref().unwrap().light_volumes_built);

    assert!(r.release(&h));
    assert_eq!(r.gpu_bytes() - rebuilt.stats.frame_gpu_bytes, 0, "nothing held after release");
    let e = r.render(&h, &s, Algorithm::Deferred, 48, 48).unwrap_err();
    assert!(e.is_bad_input(), "{e}");
}
