//! GPU tests of the deferred renderer (issue #7) on the CPU adapter (lavapipe) by default:
//! the passes against their CPU twin (visibility functions, base colour, the whole frame),
//! the error against the `reference` renderer on the demo phantom and on the ch2/ch2bet/aal
//! manifest for several camera/light placements (exact and paper entry points), fixed point
//! against float atomics, frame memory independent of the number of lights, light-ray
//! skipping, errors. Every test name starts with `gpu_`.
//!
//! The reference renders the decoded clustered volume (the same intensities the deferred
//! passes read) with the same step and transfer functions, so the error measures the method.
//! Images of every comparison go to `tests/artifacts/deferred/` (git-ignored).

use std::path::PathBuf;
use std::sync::OnceLock;

use mmvi::render::deferred::{
    Accumulation, DeferredOptions, VisClassification, cpu_twin, render_deferred_cpu,
};
use mmvi::render::output::{nae_linear, nae_rgba8, write_png};
use mmvi::render::{Algorithm, Frame, GpuContext, GpuOptions, Renderer, Scene};
use mmvi::transform::{self, ClusterTarget, ClusteredVolume, NoProgress, TransformOptions};
use mmvi::volume::{self, ResampledVolume, manifest::ManifestEntry, phantom, resample};
use serde_json::{Value, json};

/// The CPU adapter with manual trilinear sampling in the raw passes: the reference then
/// interpolates exactly as the deferred light pass does (8 loads, the same arithmetic).
fn context() -> GpuContext {
    let opts =
        GpuOptions { sampling: Some(mmvi::render::volume_gpu::Sampling::Manual), ..GpuOptions::for_tests() };
    match GpuContext::with_options(&opts) {
        Ok(c) => c,
        Err(e) => panic!("no GPU context for the tests: {e}"),
    }
}

fn scene(v: Value) -> Scene {
    Scene::from_value(&v).unwrap_or_else(|e| panic!("bad test scene: {e}"))
}

fn artifacts() -> PathBuf {
    let d = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/artifacts/deferred");
    std::fs::create_dir_all(&d).expect("create tests/artifacts/deferred");
    d
}

fn save(name: &str, f: &Frame) {
    let _ = write_png(&artifacts().join(format!("{name}.png")), &f.rgba8, f.width, f.height);
}

/// Reference | deferred | 10 × |difference|, each scaled up 4 ×, to look at after a run.
fn save_compare(name: &str, a: &Frame, b: &Frame) {
    let (w, h) = (a.width as usize, a.height as usize);
    let s = 4usize;
    let (ow, oh) = (3 * w * s, h * s);
    let mut out = vec![0u8; ow * oh * 4];
    for y in 0..oh {
        for x in 0..ow {
            let (panel, px, py) = (x / (w * s), (x % (w * s)) / s, y / s);
            let i = 4 * (py * w + px);
            let o = 4 * (y * ow + x);
            for c in 0..3 {
                out[o + c] = match panel {
                    0 => a.rgba8[i + c],
                    1 => b.rgba8[i + c],
                    _ => ((a.rgba8[i + c] as i32 - b.rgba8[i + c] as i32).unsigned_abs() * 10).min(255) as u8,
                };
            }
            out[o + 3] = 255;
        }
    }
    let _ = write_png(&artifacts().join(format!("{name}-compare.png")), &out, ow as u32, oh as u32);
}

fn cluster(v: &ResampledVolume, k: usize) -> ClusteredVolume {
    let opts = TransformOptions { target: ClusterTarget::Clusters(k), ..Default::default() };
    transform::transform(v, &opts, &NoProgress).unwrap_or_else(|e| panic!("transform failed: {e}")).0
}

/// The demo phantom at 40³, clustered (K = 2048).
fn demo() -> &'static ClusteredVolume {
    static V: OnceLock<ClusteredVolume> = OnceLock::new();
    V.get_or_init(|| {
        let mv = phantom::phantom(40);
        let v = resample::to_reference(&mv, 40 * 40 * 40).expect("resample the phantom");
        cluster(&v, 2048)
    })
}

/// The real test data (`$MMVI_TEST_DATA`, else `<repo>/.cache/test-data`, filled by
/// `scripts/fetch-test-data`; docs/test-data.md); fails naming the fetch script when missing.
fn test_data(name: &str) -> PathBuf {
    let dir = match std::env::var_os("MMVI_TEST_DATA") {
        Some(d) if !d.is_empty() => PathBuf::from(d),
        _ => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../.cache/test-data"),
    };
    let p = dir.join(name);
    assert!(p.is_file(), "test data file {} is missing: run scripts/fetch-test-data", p.display());
    p
}

/// The ch2 / ch2bet / aal manifest of the test data, downsampled to about 48³ voxels.
fn colin() -> &'static ClusteredVolume {
    static V: OnceLock<ClusteredVolume> = OnceLock::new();
    V.get_or_init(|| {
        let data = test_data("ch2.nii.gz").parent().expect("data folder").to_path_buf();
        let dir = tempfile::tempdir().expect("temp dir");
        let entry = |name: &str, file: &str, labels: bool| ManifestEntry {
            name: name.into(),
            path: data.join(file),
            labels,
            ..Default::default()
        };
        let path = dir.path().join("colin.toml");
        volume::manifest::write_manifest(
            &path,
            "colin27",
            &[
                entry("T1", "ch2.nii.gz", false),
                entry("brain", "ch2bet.nii.gz", false),
                entry("atlas", "aal.nii.gz", true),
            ],
        )
        .expect("write the manifest");
        let budget = 48 * 48 * 48;
        let mv =
            volume::manifest::load_manifest(&path, resample::DEFAULT_MAX_VOXELS).expect("load the manifest");
        let v = resample::to_reference(&mv, budget).expect("resample the manifest");
        cluster(&v, 2048)
    })
}

fn demo_tfs() -> Value {
    json!({
        "CT": {"points": [[0.0, 0.9, 0.85, 0.8, 0.0], [0.45, 0.9, 0.85, 0.8, 0.0], [0.8, 0.95, 0.9, 0.85, 0.35], [1.0, 1.0, 1.0, 1.0, 0.5]]},
        "MRI": {"points": [[0.0, 0.8, 0.5, 0.4, 0.0], [0.2, 0.8, 0.5, 0.4, 0.0], [0.6, 0.85, 0.6, 0.5, 0.04], [1.0, 0.9, 0.7, 0.6, 0.08]]},
        "vessels": {"points": [[0.0, 0.9, 0.2, 0.2, 0.0], [0.3, 0.9, 0.2, 0.2, 0.0], [1.0, 0.95, 0.25, 0.2, 0.5]]}
    })
}

fn colin_tfs() -> Value {
    json!({
        "T1": {"points": [[0.0, 0.9, 0.8, 0.7, 0.0], [0.25, 0.9, 0.8, 0.7, 0.0], [0.6, 0.95, 0.85, 0.75, 0.06], [1.0, 1.0, 0.9, 0.8, 0.12]]},
        "brain": {"points": [[0.0, 0.9, 0.5, 0.4, 0.0], [0.3, 0.9, 0.5, 0.4, 0.0], [0.7, 0.95, 0.6, 0.5, 0.2], [1.0, 1.0, 0.7, 0.6, 0.4]]}
    })
}

/// Six camera/light placements: side, behind the volume (opposite the camera), point
/// lights, orthographic, two coloured lights, a low camera with the light on the far side.
fn placements() -> Vec<(&'static str, Value, Value)> {
    vec![
        (
            "front-left",
            json!({"azimuth_deg": 30, "elevation_deg": 20, "distance": 4.0, "fov_y_deg": 30}),
            json!([{"type": "directional", "azimuth_deg": -40, "elevation_deg": 50, "intensity": 1.0}]),
        ),
        (
            "far-side",
            json!({"azimuth_deg": 30, "elevation_deg": 20, "distance": 4.0, "fov_y_deg": 30}),
            json!([{"type": "directional", "azimuth_deg": 210, "elevation_deg": -10, "intensity": 1.5}]),
        ),
        (
            "point",
            json!({"azimuth_deg": 120, "elevation_deg": 10, "distance": 3.5, "fov_y_deg": 35}),
            json!([{"type": "point", "azimuth_deg": 60, "elevation_deg": 40, "distance": 3.0, "intensity": 1.5}]),
        ),
        (
            "ortho-side",
            json!({"azimuth_deg": 0, "elevation_deg": 0, "distance": 4.0, "fov_y_deg": 0}),
            json!([{"type": "directional", "azimuth_deg": 90, "elevation_deg": 0, "intensity": 1.0}]),
        ),
        (
            "two-lights",
            json!({"azimuth_deg": -60, "elevation_deg": 45, "distance": 4.0, "fov_y_deg": 30}),
            json!([
                {"type": "directional", "azimuth_deg": 20, "elevation_deg": 60, "color": [1.0, 0.8, 0.6], "intensity": 1.0},
                {"type": "point", "azimuth_deg": -150, "elevation_deg": 0, "distance": 2.5, "color": [0.5, 0.7, 1.0], "intensity": 1.0}
            ]),
        ),
        (
            "below-far-side",
            json!({"azimuth_deg": 200, "elevation_deg": -30, "distance": 4.0, "fov_y_deg": 40}),
            json!([{"type": "directional", "azimuth_deg": 20, "elevation_deg": 35, "intensity": 1.5}]),
        ),
    ]
}

/// Renders reference and deferred (exact and paper entry points, pre-classified light
/// samples; exact with post-classified ones) for every placement; returns (name, nae exact,
/// nae paper, reference mean brightness, nae exact with post-classified light samples).
fn nae_table(
    r: &mut Renderer,
    label: &str,
    cv: &ClusteredVolume,
    tfs: &Value,
    size: u32,
) -> Vec<(String, f64, f64, f64, f64)> {
    let h = r.upload_clustered(label, cv).expect("upload");
    let mut out = Vec::new();
    for (name, camera, lights) in placements() {
        let base = json!({
            "camera": camera, "lights": lights, "transfer_functions": tfs,
            "ambient": 0.15, "background": [0.0, 0.0, 0.0],
            "shading": {"phase_g": 0.2, "gradient_shading": 0.5},
            "quality": {"step_voxels": 0.5, "layers": 31, "entry_points": "exact"}
        });
        let exact = scene(base.clone());
        assert_eq!(exact.quality.light_oversampling, mmvi::render::scene::DEFAULT_LIGHT_OVERSAMPLING);
        let paper =
            scene(mmvi::render::scene::merge(base.clone(), json!({"quality": {"entry_points": "paper"}})));
        let post =
            scene(mmvi::render::scene::merge(base, json!({"quality": {"light_classification": "post"}})));
        let reference = r.render(&h, &exact, Algorithm::Reference, size, size).expect("reference");
        let de = r.render(&h, &exact, Algorithm::Deferred, size, size).expect("deferred exact");
        let dp = r.render(&h, &paper, Algorithm::Deferred, size, size).expect("deferred paper");
        let dpost = r.render(&h, &post, Algorithm::Deferred, size, size).expect("deferred post");
        assert_eq!(
            dpost.stats.deferred.as_ref().unwrap().light_classification,
            mmvi::render::scene::LightClassification::Post
        );
        save(&format!("{label}-{name}-reference"), &reference);
        save(&format!("{label}-{name}-exact"), &de);
        save(&format!("{label}-{name}-paper"), &dp);
        save_compare(&format!("{label}-{name}-exact"), &reference, &de);
        let e = nae_rgba8(&reference.rgba8, &de.rgba8).unwrap();
        let p = nae_rgba8(&reference.rgba8, &dp.rgba8).unwrap();
        let q = nae_rgba8(&reference.rgba8, &dpost.rgba8).unwrap();
        let st = de.stats.deferred.as_ref().unwrap();
        assert_eq!(st.light_classification, mmvi::render::scene::LightClassification::Pre);
        eprintln!(
            "{label} {name}: NAE exact {e:.4} paper {p:.4} exact+post {q:.4}; rays cast {} skipped {} ({:.0}%), atten {} band {} splats {} negligible {}",
            st.light_rays_cast,
            st.light_rays_skipped,
            100.0 * st.skipped_share,
            st.attenuation_samples,
            st.band_samples,
            st.splats,
            st.negligible_samples
        );
        let mean = |f: &Frame| f.rgba8.iter().map(|&c| c as f64).sum::<f64>() / f.rgba8.len() as f64 / 255.0;
        out.push((name.to_string(), e, p, mean(&reference), q));
    }
    r.release(&h);
    out
}

fn check_table(label: &str, table: &[(String, f64, f64, f64, f64)]) {
    for (name, e, p, mean, q) in table {
        eprintln!("{label} {name}: exact {e:.4} paper {p:.4} exact+post {q:.4} (reference mean {mean:.3})");
    }
    // The defaults (post-classified visibility, light oversampling 1.25) measured 0.0039–0.0060
    // on the demo and 0.0046–0.0071 on Colin27 (docs/deferred.md); 0.008 keeps that gain.
    for (name, e, _, _, q) in table {
        assert!(*e <= 0.008, "{label} {name}: NAE {e} > 0.008 (images in tests/artifacts/deferred)");
        assert!(*q <= 0.008, "{label} {name}: NAE {q} > 0.008 with post-classified light samples");
    }
}

/// NAE ≤ 0.008 against the reference on the demo phantom, 31 layers, six placements
/// (one with the light on the far side of the volume from the camera, one below with the
/// light behind), exact entry points; paper entry points measured.
#[test]
fn gpu_deferred_nae_vs_reference_demo() {
    let ctx = context();
    let mut r = Renderer::new(&ctx).unwrap();
    let table = nae_table(&mut r, "demo", demo(), &demo_tfs(), 64);
    check_table("demo", &table);
}

/// The same on the ch2 / ch2bet / aal manifest of the test data.
#[test]
fn gpu_deferred_nae_vs_reference_colin() {
    let ctx = context();
    let mut r = Renderer::new(&ctx).unwrap();
    let table = nae_table(&mut r, "colin", colin(), &colin_tfs(), 64);
    check_table("colin", &table);
}

/// Paper entry points leak light where an occluder the camera does not see lies between
/// the light and the visible band; exact ones do not. The camera is close to the head, so
/// most of it is outside the view; the light comes from the side through that unseen part.
/// (With the view rays terminated at T < 1e-3 an occluder hidden *behind* the band can only
/// leak light through the band's own optical depth of ln 1000, so the leak shows where the
/// occluder is outside the frustum; see docs/deferred.md.)
#[test]
fn gpu_deferred_paper_entry_points_leak_exact_do_not() {
    let ctx = context();
    let mut r = Renderer::new(&ctx).unwrap();
    let h = r.upload_clustered("demo", demo()).unwrap();
    let base = json!({
        "camera": {"azimuth_deg": 0, "elevation_deg": 10, "distance": 1.25, "fov_y_deg": 30},
        "lights": [{"type": "directional", "azimuth_deg": 90, "elevation_deg": 10, "intensity": 1.5}],
        "transfer_functions": demo_tfs(),
        "ambient": 0.1,
        "shading": {"phase_g": 0.2, "gradient_shading": 0.5},
        "quality": {"step_voxels": 0.5, "layers": 31}
    });
    // Zoomed in this far, pre-classified light samples (the fused RGBA volume, filtered after
    // classification) differ from the reference's post-classified ones by more than the leak
    // does (measured, not asserted: `light_pre_nae`), so the leak is measured with
    // post-classified light samples on both sides.
    let exact_pre_light = scene(base.clone());
    let paper_pre_light =
        scene(mmvi::render::scene::merge(base.clone(), json!({"quality": {"entry_points": "paper"}})));
    let base = mmvi::render::scene::merge(base, json!({"quality": {"light_classification": "post"}}));
    let exact = scene(base.clone());
    let paper =
        scene(mmvi::render::scene::merge(base.clone(), json!({"quality": {"entry_points": "paper"}})));
    let reference = r.render(&h, &exact, Algorithm::Reference, 64, 64).unwrap();
    // Zoomed in this far a voxel covers about three pixels and the nearest-voxel
    // pre-classification of the visibility pass shows as blocks (measured, not asserted);
    // post-classified visibility integrates what the reference does.
    let exact_pre_vis =
        scene(mmvi::render::scene::merge(base.clone(), json!({"quality": {"vis_classification": "pre"}})));
    let pre = r.render(&h, &exact_pre_vis, Algorithm::Deferred, 64, 64).unwrap();
    let pre_nae = nae_rgba8(&reference.rgba8, &pre.rgba8).unwrap();
    assert_eq!(exact.quality.vis_classification, VisClassification::Post);
    let de = r.render(&h, &exact, Algorithm::Deferred, 64, 64).unwrap();
    let dp = r.render(&h, &paper, Algorithm::Deferred, 64, 64).unwrap();
    let de_pre_light = r.render(&h, &exact_pre_light, Algorithm::Deferred, 64, 64).unwrap();
    let light_pre_nae = nae_rgba8(&reference.rgba8, &de_pre_light.rgba8).unwrap();
    let dp_pre_light = r.render(&h, &paper_pre_light, Algorithm::Deferred, 64, 64).unwrap();
    let paper_pre_nae = nae_rgba8(&reference.rgba8, &dp_pre_light.rgba8).unwrap();
    save_compare("leak-exact", &reference, &de);
    save_compare("leak-paper", &reference, &dp);
    let e = nae_rgba8(&reference.rgba8, &de.rgba8).unwrap();
    let p = nae_rgba8(&reference.rgba8, &dp.rgba8).unwrap();
    let mean = |f: &Frame| f.rgba8.iter().map(|&c| c as f64).sum::<f64>() / f.rgba8.len() as f64 / 255.0;
    let (se, sp) = (de.stats.deferred.clone().unwrap(), dp.stats.deferred.clone().unwrap());
    eprintln!(
        "leak: NAE exact {e:.4} (attenuation samples {}), paper {p:.4} (attenuation samples {}); mean reference {:.4} exact {:.4} paper {:.4}; exact with pre-classified visibility {pre_nae:.4}",
        se.attenuation_samples,
        sp.attenuation_samples,
        mean(&reference),
        mean(&de),
        mean(&dp)
    );
    eprintln!(
        "leak: with pre-classified light samples exact {light_pre_nae:.4} paper {paper_pre_nae:.4}; mean {:.4} {:.4}",
        mean(&de_pre_light),
        mean(&dp_pre_light)
    );
    assert_eq!(sp.attenuation_samples, 0, "paper rays start at the band");
    assert!(se.attenuation_samples > 0, "exact rays attenuate before the band");
    assert!(e <= 0.01, "exact NAE {e}");
    assert!(p > 2.0 * e, "paper ({p}) should leak visibly more than exact ({e})");
    assert!(mean(&dp) > mean(&de), "the leak brightens the image");
}

fn opts(f: impl FnOnce(&mut DeferredOptions)) -> DeferredOptions {
    let mut o = DeferredOptions::default();
    f(&mut o);
    o
}

fn mini() -> ClusteredVolume {
    cluster(&mmvi::render::test_scenes::mini_phantom(24), 256)
}

fn mini_scene() -> Scene {
    scene(json!({
        "camera": {"azimuth_deg": 35, "elevation_deg": 25, "distance": 3.2, "fov_y_deg": 40},
        "lights": [
            {"type": "directional", "azimuth_deg": -40, "elevation_deg": 50, "intensity": 1.0},
            {"type": "point", "azimuth_deg": 120, "elevation_deg": 10, "distance": 2.0, "color": [1.0, 0.7, 0.4], "intensity": 1.5}
        ],
        "transfer_functions": {
            "shell": {"points": [[0.0, 0.9, 0.85, 0.8, 0.0], [0.3, 0.9, 0.85, 0.8, 0.0], [0.9, 1.0, 0.95, 0.9, 0.5]]},
            "tissue": {"points": [[0.0, 0.8, 0.3, 0.2, 0.0], [0.2, 0.8, 0.3, 0.2, 0.0], [1.0, 0.9, 0.5, 0.3, 0.15]]},
            "vessel": {"points": [[0.0, 0.2, 0.4, 1.0, 0.0], [0.5, 0.2, 0.4, 1.0, 0.3], [1.0, 0.3, 0.5, 1.0, 0.8]]}
        },
        "ambient": 0.1, "background": [0.05, 0.05, 0.1],
        "shading": {"phase_g": 0.3, "gradient_shading": 0.6},
        "quality": {"step_voxels": 0.5, "layers": 15}
    }))
}

/// The visibility pass against its CPU twin: the same nodes (insertion, merging) and base
/// colour per pixel, pre- and post-classified.
#[test]
fn gpu_deferred_visibility_matches_cpu_twin() {
    let ctx = context();
    let mut r = Renderer::new(&ctx).unwrap();
    let cv = mini();
    let h = r.upload_clustered("mini", &cv).unwrap();
    for class in [VisClassification::Pre, VisClassification::Post] {
        let mut s = mini_scene();
        s.quality.vis_classification = class;
        let o = opts(|o| o.debug_readback = true);
        r.set_deferred_options(o.clone()).unwrap();
        let f = r.render_linear(&h, &s, Algorithm::Deferred, 32, 32).unwrap();
        let dbg = r.deferred_debug().expect("debug readback").clone();
        let twin = render_deferred_cpu(&cv, &s, 32, 32, &o).unwrap();
        let layers = dbg.layers as usize;
        let (mut worst, mut same_count, mut hits) = (0.0f32, 0, 0);
        let (mut sum_dv, mut count_dv) = (0.0f32, 0usize);
        for (p, cpu) in twin.nodes.iter().enumerate() {
            let gpu = &dbg.nodes[p * layers..(p + 1) * layers];
            let used = |n: &[[f32; 2]]| n.windows(2).filter(|w| w[0] != w[1]).count() + 1;
            if cpu[0][0] < 1e29 {
                hits += 1;
                same_count += (used(cpu) == used(gpu)) as usize;
            }
            assert_eq!(gpu[0][0] >= 1e29, cpu[0][0] >= 1e29, "pixel {p}: hit on one side only");
            let (d0, d1) = (cpu[0][0].min(1e3), cpu[layers - 1][0].min(1e3));
            for k in 0..=40 {
                let d = d0 - 1.0 + (d1 - d0 + 2.0) * k as f32 / 40.0;
                let dv = (cpu_twin::query(cpu, d) - cpu_twin::query(gpu, d)).abs();
                worst = worst.max(dv);
                sum_dv += dv;
                count_dv += 1;
            }
        }
        let lin = f.linear.as_ref().unwrap();
        let twin_lin = twin.frame.linear.as_ref().unwrap();
        let mut base_err = 0.0f32;
        for p in 0..32 * 32 {
            base_err = base_err.max((lin[4 * p + 3] - twin_lin[4 * p + 3]).abs());
        }
        let mean = sum_dv / count_dv as f32;
        eprintln!(
            "{class:?}: {hits} hit pixels, {same_count} with the same node count, |Δv| mean {mean:.2e} max {worst:.2e}, max |Δcoverage| {base_err:.2e}"
        );
        assert!(hits > 100);
        assert!(
            same_count as f64 >= 0.95 * hits as f64,
            "node counts differ in {} pixels",
            hits - same_count
        );
        // Float rounding (pow, fused multiply-adds) can move a threshold crossing or the
        // termination by one sample: at most about one node threshold apart, rarely.
        assert!(worst <= o.node_threshold + 1e-3, "visibility functions differ by {worst}");
        assert!(mean < 1e-4, "visibility functions differ on average by {mean}");
        assert!(base_err < 2e-3, "coverage differs by {base_err}");
    }
}

/// The whole frame against the CPU twin (visibility, entry points, light passes, resolve),
/// with pre-classified light samples (the light volumes, the default) and post-classified ones.
#[test]
fn gpu_deferred_frame_matches_cpu_twin() {
    for mode in ["pre", "post"] {
        let s = scene(mmvi::render::scene::merge(
            mini_scene().to_value(),
            json!({"quality": {"light_classification": mode}}),
        ));
        eprintln!("light_classification = {mode}");
        frame_matches_cpu_twin(&s);
    }
}

fn frame_matches_cpu_twin(s: &Scene) {
    let s = s.clone();
    let ctx = context();
    let mut r = Renderer::new(&ctx).unwrap();
    let cv = mini();
    let h = r.upload_clustered("mini", &cv).unwrap();
    let o = opts(|o| o.debug_readback = true);
    r.set_deferred_options(o.clone()).unwrap();
    let f = r.render_linear(&h, &s, Algorithm::Deferred, 32, 32).unwrap();
    let dbg = r.deferred_debug().unwrap().clone();
    let twin = render_deferred_cpu(&cv, &s, 32, 32, &o).unwrap();
    save_compare("twin", &twin.frame, &f);
    let st = f.stats.deferred.as_ref().unwrap();
    let tc = &twin.counts;
    eprintln!(
        "gpu: cast {} skipped {} band {} splats {}; cpu: cast {} skipped {} band {} splats {}",
        st.light_rays_cast,
        st.light_rays_skipped,
        st.band_samples,
        st.splats,
        tc.rays_cast,
        tc.rays_skipped,
        tc.band_samples,
        tc.splats
    );
    // The last light's entry image: the same touched texels.
    let touched = |e: &[[u32; 2]]| e.iter().filter(|t| t[1] != 0).count();
    let (tg, tcpu) = (touched(&dbg.entry), touched(twin.entry.last().unwrap()));
    assert!(
        (tg as f64 - tcpu as f64).abs() <= 0.01 * tcpu as f64 + 2.0,
        "entry texels: gpu {tg}, cpu {tcpu}"
    );
    let rel = |a: u64, b: u64| (a as f64 - b as f64).abs() / (b as f64).max(1.0);
    assert!(rel(st.light_rays_cast, tc.rays_cast) < 0.01, "rays cast");
    assert!(rel(st.splats, tc.splats) < 0.02, "splats");
    let lights: Vec<f32> = dbg.lights.iter().flat_map(|p| [p[0], p[1], p[2], 0.0]).collect();
    let twin_lights: Vec<f32> = twin.lights.iter().flat_map(|p| [p[0], p[1], p[2], 0.0]).collect();
    let nl = nae_linear(&lights, &twin_lights).unwrap();
    let n = nae_rgba8(&f.rgba8, &twin.frame.rgba8).unwrap();
    eprintln!("GPU vs CPU twin: NAE {n:.5} (lights only {nl:.5})");
    assert!(n <= 0.002 && nl <= 0.002, "GPU and CPU twin differ: NAE {n}, lights {nl}");
}

/// Fixed-point and float-atomic accumulation give the same image (NAE ≤ 0.002).
#[test]
fn gpu_deferred_fixed_point_matches_float_atomics() {
    let ctx = context();
    assert!(
        ctx.has_float32_atomics(),
        "adapter {} lacks SHADER_FLOAT32_ATOMIC: the float path cannot be tested here",
        ctx.adapter_name()
    );
    let mut r = Renderer::new(&ctx).unwrap();
    let h = r.upload_clustered("demo", demo()).unwrap();
    let (_, camera, lights) = placements().swap_remove(4);
    let s = scene(json!({"camera": camera, "lights": lights, "transfer_functions": demo_tfs()}));
    let mut frames = Vec::new();
    for acc in [Accumulation::Float, Accumulation::FixedPoint] {
        r.set_deferred_options(opts(|o| o.accumulation = acc)).unwrap();
        let f = r.render_linear(&h, &s, Algorithm::Deferred, 64, 64).unwrap();
        assert_eq!(
            f.stats.deferred.as_ref().unwrap().accumulation,
            if acc == Accumulation::Float { "float" } else { "fixed-point" }
        );
        frames.push(f);
    }
    let n = nae_rgba8(&frames[0].rgba8, &frames[1].rgba8).unwrap();
    let nl = nae_linear(frames[0].linear.as_ref().unwrap(), frames[1].linear.as_ref().unwrap()).unwrap();
    eprintln!("fixed point vs float atomics: NAE {n:.6} (linear {nl:.2e})");
    assert!(n <= 0.002 && nl <= 0.002, "NAE {n}, linear {nl}");
}

/// The light volumes (pre-classified light samples): made at the first frame with a light,
/// 16 bytes per voxel counted in the renderer's GPU bytes and reported, rebuilt after a
/// transfer-function change and only then; none with post-classified light samples.
#[test]
fn gpu_deferred_light_volumes_are_built_once_per_transfer_function_change() {
    let ctx = context();
    let mut r = Renderer::new(&ctx).unwrap();
    let cv = mini();
    let voxels = cv.ids.len() as u64;
    let h = r.upload_clustered("mini", &cv).unwrap();
    let post = scene(mmvi::render::scene::merge(
        mini_scene().to_value(),
        json!({"quality": {"light_classification": "post"}}),
    ));
    let f = r.render(&h, &post, Algorithm::Deferred, 24, 24).unwrap();
    let st = f.stats.deferred.unwrap();
    assert!(!st.light_volumes_built && st.light_volume_bytes == 0, "post makes no light volumes");
    let before = r.gpu_bytes();
    let pre = mini_scene();
    let f = r.render(&h, &pre, Algorithm::Deferred, 24, 24).unwrap();
    let st = f.stats.deferred.unwrap();
    assert!(st.light_volumes_built, "the first pre frame builds them");
    assert_eq!(st.light_volume_bytes, 16 * voxels);
    assert_eq!(r.gpu_bytes(), before + 16 * voxels, "counted in the renderer's GPU bytes");
    assert!(st.passes.iter().any(|p| p.pass == "light_volumes"), "timed: {:?}", st.passes);
    let f = r.render(&h, &pre, Algorithm::Deferred, 24, 24).unwrap();
    assert!(!f.stats.deferred.unwrap().light_volumes_built, "same transfer functions: kept");
    let changed = scene(mmvi::render::scene::merge(
        pre.to_value(),
        json!({"transfer_functions": {"tissue": {"points": [[0.0, 0.8, 0.3, 0.2, 0.0], [1.0, 0.9, 0.5, 0.3, 0.3]]}}}),
    ));
    let f = r.render(&h, &changed, Algorithm::Deferred, 24, 24).unwrap();
    let st = f.stats.deferred.unwrap();
    assert!(st.preclassified && st.light_volumes_built, "a transfer-function change rebuilds them");
    assert_eq!(r.gpu_bytes(), before + 16 * voxels, "rebuilt in place");
}

/// The frame's GPU bytes do not depend on the number of lights; the visibility functions
/// take W × H × L × 8 bytes.
#[test]
fn gpu_deferred_memory_does_not_grow_with_lights() {
    let ctx = context();
    let mut r = Renderer::new(&ctx).unwrap();
    let h = r.upload_clustered("mini", &mini()).unwrap();
    let light = json!({"type": "directional", "azimuth_deg": -40, "elevation_deg": 50});
    let point = json!({"type": "point", "azimuth_deg": 100, "elevation_deg": 20, "distance": 3.0});
    let mut bytes = Vec::new();
    for lights in [json!([light]), json!([light, point, light, point])] {
        let s = scene(json!({"lights": lights, "quality": {"layers": 31}}));
        let f = r.render(&h, &s, Algorithm::Deferred, 48, 40).unwrap();
        let st = f.stats.deferred.unwrap();
        assert_eq!(st.visibility_bytes, 48 * 40 * 31 * 8);
        assert_eq!(f.stats.frame_gpu_bytes, st.frame_gpu_bytes);
        bytes.push((st.frame_gpu_bytes, r.gpu_bytes(), st.light_rays_cast + st.light_rays_skipped));
    }
    eprintln!("1 light: {:?}; 4 lights: {:?}", bytes[0], bytes[1]);
    assert_eq!(bytes[0].0, bytes[1].0, "frame GPU bytes with 1 and 4 lights");
    assert_eq!(bytes[0].1, bytes[1].1, "renderer GPU bytes with 1 and 4 lights");
    assert_eq!(bytes[1].2, 4 * bytes[0].2, "every light pass covers the light image");
}

/// Light rays are cast only where the visible segments project: untouched texels are
/// counted as skipped, and the counts add up to the light image.
#[test]
fn gpu_deferred_skips_untouched_light_texels() {
    let ctx = context();
    let mut r = Renderer::new(&ctx).unwrap();
    let h = r.upload_clustered("mini", &mini()).unwrap();
    let s = scene(json!({"lights": [{"type": "directional", "azimuth_deg": 0, "elevation_deg": 89}],
        "quality": {"light_oversampling": 2.0}}));
    let f = r.render(&h, &s, Algorithm::Deferred, 32, 32).unwrap();
    let st = f.stats.deferred.unwrap();
    // Oversampling 2 of a 32² frame in which the volume's sphere is about as wide as the view.
    let side = st.light_image_side as u64;
    assert!((32..=128).contains(&side), "{side}");
    assert_eq!(st.light_rays_cast + st.light_rays_skipped, side * side);
    assert!(st.light_rays_skipped > 0 && st.light_rays_cast > 0, "{st:?}");
    assert!((st.skipped_share - st.light_rays_skipped as f64 / (side * side) as f64).abs() < 1e-12);
    assert!(st.splats > 0 && st.splats <= st.band_samples);
    assert_eq!(st.passes.iter().filter(|p| p.pass.starts_with("light[")).count(), 1);
}

/// NAE against the reference for 7/15/31/63 visibility layers (the paper's Fig. 9b), and
/// against the 63-layer image (the error of the visibility compression alone).
#[test]
fn gpu_deferred_more_layers_less_error() {
    let ctx = context();
    let mut r = Renderer::new(&ctx).unwrap();
    let h = r.upload_clustered("demo", demo()).unwrap();
    let (_, camera, lights) = placements().swap_remove(0);
    let base = json!({"camera": camera, "lights": lights, "transfer_functions": demo_tfs()});
    let reference = r.render(&h, &scene(base.clone()), Algorithm::Reference, 64, 64).unwrap();
    let mut frames = Vec::new();
    for layers in [7, 15, 31, 63] {
        let s = scene(mmvi::render::scene::merge(base.clone(), json!({"quality": {"layers": layers}})));
        frames.push(r.render(&h, &s, Algorithm::Deferred, 64, 64).unwrap());
    }
    let naes: Vec<f64> = frames.iter().map(|f| nae_rgba8(&reference.rgba8, &f.rgba8).unwrap()).collect();
    let vs63: Vec<f64> = frames.iter().map(|f| nae_rgba8(&frames[3].rgba8, &f.rgba8).unwrap()).collect();
    eprintln!("NAE for 7/15/31/63 layers: vs reference {naes:.4?}, vs 63 layers {vs63:.4?}");
    assert!(vs63[0] >= vs63[2], "fewer layers should not be closer to 63 layers: {vs63:?}");
    assert!(naes.iter().all(|&n| n <= 0.01), "{naes:?}");
}

/// A volume uploaded without a clustered representation renders deferred from its raw
/// modalities (what the service's plain uploads get), against the reference as well as the
/// clustered path does.
#[test]
fn gpu_deferred_renders_raw_volumes_too() {
    let ctx = context();
    let mut r = Renderer::new(&ctx).unwrap();
    let v = mmvi::render::test_scenes::mini_phantom(24);
    let raw = r.upload("raw", &v).unwrap();
    assert!(!r.has_clustered(&raw));
    let s = mini_scene();
    let reference = r.render(&raw, &s, Algorithm::Reference, 48, 48).unwrap();
    let f = r.render(&raw, &s, Algorithm::Deferred, 48, 48).unwrap();
    save_compare("raw", &reference, &f);
    let st = f.stats.deferred.as_ref().unwrap();
    assert_eq!(st.source, "raw");
    assert!(!st.preclassified);
    let n = nae_rgba8(&reference.rgba8, &f.rgba8).unwrap();
    eprintln!("raw source: NAE {n:.4} against the reference");
    assert!(n <= 0.01, "NAE {n}");
}

/// Bad requests give clear errors: bad options, a malformed clustered volume, a released
/// handle.
#[test]
fn gpu_deferred_bad_input_gives_clear_errors() {
    let ctx = context();
    let mut r = Renderer::new(&ctx).unwrap();
    let raw = r.upload("raw", &mmvi::render::test_scenes::mini_phantom(8)).unwrap();
    let e = r.set_deferred_options(opts(|o| o.node_threshold = -1.0)).unwrap_err().to_string();
    assert!(e.contains("deferred.node_threshold"), "{e}");
    let mut bad = mini();
    if let mmvi::transform::ClusterIds::U16(ids) = &mut bad.ids {
        ids[0] = 60000;
    }
    let e = r.upload_clustered("bad", &bad).unwrap_err().to_string();
    assert!(e.contains("out of range"), "{e}");
    let h = r.upload_clustered("mini", &mini()).unwrap();
    assert!(r.has_clustered(&h) && !r.has_clustered(&raw));
    // The standard and reference renderers draw the same handle (decoded intensities).
    for a in [Algorithm::Standard, Algorithm::Reference, Algorithm::Deferred] {
        r.render(&h, &Scene::default(), a, 16, 16).unwrap_or_else(|e| panic!("{a}: {e}"));
    }
    assert!(r.release(&h));
    let e = r.render(&h, &Scene::default(), Algorithm::Deferred, 16, 16).unwrap_err();
    assert!(matches!(e, mmvi::render::RenderError::UnknownVolume { .. }), "{e}");
}

/// A volume uploaded with its on-the-fly clusters (`upload_with_clusters`, what the service
/// does for the demo and manifests): deferred draws the clusters as from a `.mmvi` upload,
/// standard and reference the original modalities as from a raw upload; a clustered volume
/// on another grid or with other modalities is refused with a clear error.
#[test]
fn gpu_deferred_upload_with_clusters_keeps_the_originals_for_the_ray_casters() {
    let ctx = context();
    let mut r = Renderer::new(&ctx).unwrap();
    let v = mmvi::render::test_scenes::mini_phantom(24);
    let cv = cluster(&v, 256);
    let both = r.upload_with_clusters("both", &v, &cv).unwrap();
    let raw = r.upload("raw", &v).unwrap();
    let clustered = r.upload_clustered("clustered", &cv).unwrap();
    assert!(r.has_clustered(&both));
    let s = mini_scene();
    for a in [Algorithm::Standard, Algorithm::Reference] {
        let f = r.render(&both, &s, a, 32, 32).unwrap();
        let g = r.render(&raw, &s, a, 32, 32).unwrap();
        assert_eq!(f.rgba8, g.rgba8, "{a} renders the original modalities");
        let decoded = r.render(&clustered, &s, a, 32, 32).unwrap();
        assert_ne!(decoded.rgba8, g.rgba8, "{a}: a .mmvi upload draws the decoded clusters instead");
    }
    let f = r.render(&both, &s, Algorithm::Deferred, 32, 32).unwrap();
    let g = r.render(&clustered, &s, Algorithm::Deferred, 32, 32).unwrap();
    assert_eq!(f.stats.deferred.as_ref().unwrap().source, "clustered");
    let n = nae_rgba8(&f.rgba8, &g.rgba8).unwrap();
    assert!(n <= 1e-3, "deferred draws the clusters as from a .mmvi upload: NAE {n}");

    let small = mmvi::render::test_scenes::mini_phantom(16);
    let e = r.upload_with_clusters("bad", &small, &cv).unwrap_err().to_string();
    assert!(e.contains("grid"), "{e}");
    let mut renamed = v.clone();
    renamed.channels[0].name = "other".into();
    let e = r.upload_with_clusters("bad", &renamed, &cv).unwrap_err().to_string();
    assert!(e.contains("modalities"), "{e}");
}

/// The error of the light-sampling choices (measured, printed for docs/deferred.md): the
/// attenuation stride before the nearest depth (1, 2, 4), the light oversampling (1, 1.25,
/// 1.5, 2) and the visibility pass's classification on the demo phantom, two placements, 31
/// layers, exact entry points, against the reference. The default stride costs at most 0.001
/// of NAE over taking every step, the default oversampling at most 0.001 over 2 with fewer
/// than half the band samples, and post-classified visibility has less error than pre.
#[test]
fn gpu_deferred_light_sampling_choices_error() {
    let ctx = context();
    let mut r = Renderer::new(&ctx).unwrap();
    let h = r.upload_clustered("demo", demo()).unwrap();
    for (name, camera, lights) in placements().into_iter().take(2) {
        let base = json!({
            "camera": camera, "lights": lights, "transfer_functions": demo_tfs(),
            "ambient": 0.15, "background": [0.0, 0.0, 0.0],
            "shading": {"phase_g": 0.2, "gradient_shading": 0.5},
            "quality": {"step_voxels": 0.5, "layers": 31, "entry_points": "exact", "light_oversampling": 2.0}
        });
        r.set_deferred_options(DeferredOptions::default()).unwrap();
        let reference = r.render(&h, &scene(base.clone()), Algorithm::Reference, 64, 64).unwrap();
        let mut by_stride = Vec::new();
        let mut by_os = Vec::new();
        for (stride, os) in [(1, 2.0), (2, 2.0), (4, 2.0), (2, 1.5), (2, 1.25), (2, 1.0)] {
            r.set_deferred_options(opts(|o| o.attenuation_stride = stride)).unwrap();
            let s = scene(mmvi::render::scene::merge(
                base.clone(),
                json!({"quality": {"light_oversampling": os}}),
            ));
            let f = r.render(&h, &s, Algorithm::Deferred, 64, 64).unwrap();
            let e = nae_rgba8(&reference.rgba8, &f.rgba8).unwrap();
            let st = f.stats.deferred.as_ref().unwrap();
            eprintln!(
                "choices {name}: stride {stride} oversampling {os}: NAE {e:.4}; side {} rays {} atten {} band {} splats {}",
                st.light_image_side, st.light_rays_cast, st.attenuation_samples, st.band_samples, st.splats
            );
            if os == 2.0 {
                by_stride.push((stride, e, st.attenuation_samples));
            }
            if stride == 2 {
                by_os.push((os, e, st.band_samples));
            }
        }
        // The default oversampling (1.25) against 2: at most 0.001 more error, fewer than half
        // the band samples.
        let at = |os: f64| *by_os.iter().find(|b| b.0 == os).expect("measured");
        let (two, default) = (at(2.0), at(mmvi::render::scene::DEFAULT_LIGHT_OVERSAMPLING as f64));
        assert!(default.1 <= two.1 + 0.001, "{name}: oversampling 1.25 NAE {} vs 2: {}", default.1, two.1);
        assert!(2 * default.2 < two.2, "{name}: band samples {} at 1.25 vs {} at 2", default.2, two.2);
        // The default light step (two view steps, at most a pixel) against one view step.
        let fine_step = {
            r.set_deferred_options(opts(|o| o.light_step_factor = 1.0)).unwrap();
            r.render(&h, &scene(base.clone()), Algorithm::Deferred, 64, 64).unwrap()
        };
        r.set_deferred_options(DeferredOptions::default()).unwrap();
        let default_step = r.render(&h, &scene(base.clone()), Algorithm::Deferred, 64, 64).unwrap();
        let (ef, ed) = (
            nae_rgba8(&reference.rgba8, &fine_step.rgba8).unwrap(),
            nae_rgba8(&reference.rgba8, &default_step.rgba8).unwrap(),
        );
        let band = |f: &Frame| f.stats.deferred.as_ref().unwrap().band_samples;
        eprintln!(
            "choices {name}: light step 1 view step NAE {ef:.4} band {}, default {ed:.4} band {}",
            band(&fine_step),
            band(&default_step)
        );
        assert!(ed <= ef + 0.001, "{name}: default light step NAE {ed} vs one view step {ef}");
        assert!(band(&default_step) < band(&fine_step), "{name}: the default light step takes fewer samples");
        // Post-classified visibility (the default) against the nearest voxel's fused row.
        let post = r.render(&h, &scene(base.clone()), Algorithm::Deferred, 64, 64).unwrap();
        let pre_vis = scene(mmvi::render::scene::merge(
            base.clone(),
            json!({"quality": {"vis_classification": "pre"}}),
        ));
        let pre = r.render(&h, &pre_vis, Algorithm::Deferred, 64, 64).unwrap();
        let (ep, eq) = (
            nae_rgba8(&reference.rgba8, &post.rgba8).unwrap(),
            nae_rgba8(&reference.rgba8, &pre.rgba8).unwrap(),
        );
        eprintln!("choices {name}: visibility post NAE {ep:.4}, pre {eq:.4}");
        assert!(ep < eq, "{name}: post-classified visibility NAE {ep} not below pre {eq}");
        let (e1, a1) = (by_stride[0].1, by_stride[0].2);
        let (e2, a2) = (by_stride[1].1, by_stride[1].2);
        assert!(e2 <= e1 + 0.001, "{name}: stride 2 NAE {e2} vs every step {e1}");
        assert!(a2 < a1, "{name}: stride 2 takes fewer attenuation samples ({a2} vs {a1})");
    }
    r.set_deferred_options(DeferredOptions::default()).unwrap();
    r.release(&h);
}
