//! GPU tests of clipping (the scene's `clip`: crop box and clip planes, docs/scene.md) on the
//! CPU adapter (lavapipe) by default: what is clipped away neither shows nor casts a shadow in
//! `reference` and `deferred`; the two agree on a clipped phantom as they do unclipped; every
//! GPU renderer matches its CPU twin with a clip. Every test name starts with `gpu_`.
//! Images go to `tests/artifacts/clip/` (git-ignored).

use std::path::PathBuf;

use glam::Vec3;
use mmvi::render::deferred::{DeferredOptions, render_deferred_cpu};
use mmvi::render::output::{nae_rgba8, write_png};
use mmvi::render::scene::merge;
use mmvi::render::uniforms::FrameUniform;
use mmvi::render::{
    Algorithm, Frame, GpuContext, GpuOptions, Renderer, Sampling, Scene, render_cpu, test_scenes,
};
use mmvi::transform::{self, ClusterTarget, ClusteredVolume, NoProgress, TransformOptions};
use mmvi::volume::ResampledVolume;
use serde_json::{Value, json};

/// Manual trilinear sampling: the ray casters interpolate as the deferred light pass and the
/// CPU twins do.
fn context() -> GpuContext {
    let opts = GpuOptions { sampling: Some(Sampling::Manual), ..GpuOptions::for_tests() };
    GpuContext::with_options(&opts).unwrap_or_else(|e| panic!("no GPU context for the tests: {e}"))
}

fn scene(v: Value) -> Scene {
    Scene::from_value(&v).unwrap_or_else(|e| panic!("bad test scene: {e}"))
}

fn save(name: &str, f: &Frame) {
    let d = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/artifacts/clip");
    std::fs::create_dir_all(&d).expect("create tests/artifacts/clip");
    let _ = write_png(&d.join(format!("{name}.png")), &f.rgba8, f.width, f.height);
}

/// Mean linear red over the pixels within `radius` of (cx, cy).
fn disk_mean(f: &Frame, cx: f32, cy: f32, radius: f32) -> f32 {
    let (mut sum, mut n) = (0.0, 0);
    for y in 0..f.height {
        for x in 0..f.width {
            if (x as f32 - cx).powi(2) + (y as f32 - cy).powi(2) <= radius * radius {
                sum += f.linear_at(x, y).unwrap()[0];
                n += 1;
            }
        }
    }
    assert!(n > 0, "empty disk at ({cx}, {cy})");
    sum / n as f32
}

/// A slab (z voxels 2..4) under a sphere (centre z 22, radius 6) on a 64 × 40 × 40 grid; seen
/// from straight above, lit from 45°, the sphere's shadow falls on the open slab.
const DIMS: [usize; 3] = [64, 40, 40];
const SPHERE: [f32; 3] = [40.0, 20.0, 22.0];
const RADIUS: f32 = 6.0;
const SLAB_TOP: f32 = 4.5;

fn slab_only() -> ResampledVolume {
    test_scenes::from_fn("slab", DIMS, [1.0; 3], &["density"], |_, _, k| {
        vec![if (2..5).contains(&k) { 1.0 } else { 0.0 }]
    })
}

fn shadow_scene(clip: Value) -> Scene {
    let mut v = json!({
        "camera": {"azimuth_deg": 0, "elevation_deg": 90, "distance": 3, "fov_y_deg": 0},
        "lights": [{"type": "directional", "azimuth_deg": 0, "elevation_deg": 45}],
        "transfer_functions": {"density": {"points": [[0.0, 1, 1, 1, 0.0], [0.5, 1, 1, 1, 0.6], [1.0, 1, 1, 1, 0.9]]}},
        "ambient": 0.0, "background": [0, 0, 0],
        "shading": {"phase_g": 0.0, "gradient_shading": 0.0},
        "quality": {"step_voxels": 1.0, "layers": 15}
    });
    if !clip.is_null() {
        v["clip"] = clip;
    }
    scene(v)
}

/// A crop box and, separately, a plane each cut the sphere away (keeping z ≤ 0.3 of the box,
/// world z ≤ 11.5, well between slab and sphere). In `reference` and `deferred` alike the
/// sphere then neither shows nor casts its shadow: the frame equals that of the slab alone,
/// and the shadow's place is as bright as the open slab. Unclipped, the place is dark.
#[test]
fn gpu_clipped_away_material_neither_shows_nor_casts_a_shadow() {
    let ctx = context();
    let mut r = Renderer::new(&ctx).unwrap();
    let both = test_scenes::sphere_over_slab(DIMS, 2, 5, SPHERE, RADIUS, 1.0);
    let slab = slab_only();
    let hb = r.upload("both", &both).unwrap();
    let hs = r.upload("slab", &slab).unwrap();
    let (w, h) = (96u32, 96u32);
    let clips = [
        ("box", json!({"box": [[0, 0, 0], [1, 1, 0.3]]})),
        ("plane", json!({"planes": [{"normal": [0, 0, 1], "offset": -0.2}]})),
    ];
    let fu = FrameUniform::new(&shadow_scene(Value::Null), &both.grid, w, h);
    let px_per_voxel = w as f32 / (2.0 * fu.half_height);
    // The light shines from +x at 45°: the sphere's shadow centre lies −x of the sphere.
    let shadow = Vec3::new(SPHERE[0] - (SPHERE[2] - SLAB_TOP), SPHERE[1], SLAB_TOP);
    let (sx, sy, _) = fu.project(shadow);
    let (ox, oy, _) = fu.project(Vec3::new(8.0, 8.0, SLAB_TOP));
    let disk = (RADIUS - 2.0) * px_per_voxel;
    for algorithm in [Algorithm::Reference, Algorithm::Deferred] {
        let unclipped = r.render_linear(&hb, &shadow_scene(Value::Null), algorithm, w, h).unwrap();
        let dark = disk_mean(&unclipped, sx, sy, disk);
        let open = disk_mean(&unclipped, ox, oy, 2.0 * px_per_voxel);
        eprintln!("{algorithm:?} unclipped: shadow place {dark:.4}, open slab {open:.4}");
        assert!(open > 0.1, "{algorithm:?}: the open slab is not lit ({open})");
        assert!(dark < 0.25 * open, "{algorithm:?}: no shadow to clip away ({dark} vs {open})");
        save(&format!("{algorithm:?}-unclipped"), &unclipped);
        for (name, clip) in &clips {
            let s = shadow_scene(clip.clone());
            let f = r.render_linear(&hb, &s, algorithm, w, h).unwrap();
            let alone = r.render_linear(&hs, &s, algorithm, w, h).unwrap();
            save(&format!("{algorithm:?}-{name}"), &f);
            let lit = disk_mean(&f, sx, sy, disk);
            let open_c = disk_mean(&f, ox, oy, 2.0 * px_per_voxel);
            let nae = nae_rgba8(&f.rgba8, &alone.rgba8).unwrap();
            eprintln!(
                "{algorithm:?} clipped by the {name}: shadow place {lit:.4}, open slab {open_c:.4}, NAE against the slab alone {nae:.6}"
            );
            assert!(
                nae <= 1e-3,
                "{algorithm:?}/{name}: the clipped sphere still changes the frame (NAE {nae})"
            );
            assert!(
                (lit - open_c).abs() <= 0.05 * open_c && lit > 0.1,
                "{algorithm:?}/{name}: the clipped sphere still casts a shadow ({lit} vs open {open_c})"
            );
        }
    }
    r.release(&hb);
    r.release(&hs);
}

fn mini() -> ClusteredVolume {
    let opts = TransformOptions { target: ClusterTarget::Clusters(256), ..Default::default() };
    transform::transform(&test_scenes::mini_phantom(24), &opts, &NoProgress).unwrap().0
}

fn mini_scene(clip: Value) -> Scene {
    let mut v = json!({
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
    });
    if !clip.is_null() {
        v["clip"] = clip;
    }
    scene(v)
}

/// The crop of the must-show list: a box that keeps two thirds of the phantom along x and a
/// slanted plane. `deferred` and `reference` agree on the clipped phantom as closely as on
/// the whole one, while the clip changes the frame a lot.
#[test]
fn gpu_crop_box_cuts_deferred_and_reference_alike() {
    let ctx = context();
    let mut r = Renderer::new(&ctx).unwrap();
    let cv = mini();
    let h = r.upload_clustered("mini", &cv).unwrap();
    let clip = json!({"box": [[0, 0, 0], [0.6, 1, 1]], "planes": [{"normal": [0, 1, 1], "offset": 0.3}]});
    let (w, hh) = (64u32, 64u32);
    let mut nae_of = Vec::new();
    let mut frames = Vec::new();
    for c in [Value::Null, clip] {
        let s = mini_scene(c);
        let reference = r.render(&h, &s, Algorithm::Reference, w, hh).unwrap();
        let deferred = r.render(&h, &s, Algorithm::Deferred, w, hh).unwrap();
        let nae = nae_rgba8(&deferred.rgba8, &reference.rgba8).unwrap();
        nae_of.push(nae);
        save(&format!("mini-{}-reference", frames.len()), &reference);
        save(&format!("mini-{}-deferred", frames.len()), &deferred);
        frames.push((reference, deferred));
    }
    let cut = nae_rgba8(&frames[0].0.rgba8, &frames[1].0.rgba8).unwrap();
    eprintln!(
        "deferred vs reference: NAE {:.5} whole, {:.5} clipped; the clip changes the reference by NAE {cut:.4}",
        nae_of[0], nae_of[1]
    );
    assert!(cut > 0.01, "the clip hardly changed the frame (NAE {cut})");
    assert!(nae_of[1] <= 0.02, "deferred and reference disagree on the clipped phantom: NAE {}", nae_of[1]);
    assert!(
        nae_of[1] <= 2.0 * nae_of[0] + 0.002,
        "clipping made deferred worse: NAE {} clipped vs {} whole",
        nae_of[1],
        nae_of[0]
    );
    r.release(&h);
}

/// Every GPU renderer against its CPU twin with a crop box and two planes, one of them parallel
/// to the view axis of some rays.
#[test]
fn gpu_clip_matches_the_cpu_twins() {
    let ctx = context();
    let mut r = Renderer::new(&ctx).unwrap();
    let clip = json!({"box": [[0.1, 0, 0.05], [0.7, 0.9, 1]], "planes": [
        {"normal": [0, 1, 1], "offset": 0.3},
        {"normal": [0, 0, -1], "offset": 0.35}
    ]});
    let s = mini_scene(clip);
    let raw = test_scenes::mini_phantom(24);
    let hr = r.upload("raw", &raw).unwrap();
    for algorithm in [Algorithm::Standard, Algorithm::Reference] {
        let gpu = r.render(&hr, &s, algorithm, 48, 48).unwrap();
        let cpu = render_cpu(&raw, &s, algorithm, 48, 48).unwrap();
        let nae = nae_rgba8(&gpu.rgba8, &cpu.rgba8).unwrap();
        let unclipped = render_cpu(&raw, &mini_scene(Value::Null), algorithm, 48, 48).unwrap();
        let cut = nae_rgba8(&unclipped.rgba8, &cpu.rgba8).unwrap();
        eprintln!("{algorithm:?} GPU vs CPU with the clip: NAE {nae:.6} (the clip itself: {cut:.4})");
        assert!(cut > 0.01, "{algorithm:?}: the clip hardly changed the frame");
        assert!(nae <= 0.005, "{algorithm:?}: GPU and CPU differ with a clip: NAE {nae}");
    }
    r.release(&hr);
    let cv = mini();
    let h = r.upload_clustered("mini", &cv).unwrap();
    let o = DeferredOptions::default();
    r.set_deferred_options(o.clone()).unwrap();
    let gpu = r.render(&h, &s, Algorithm::Deferred, 32, 32).unwrap();
    let twin = render_deferred_cpu(&cv, &s, 32, 32, &o).unwrap();
    let nae = nae_rgba8(&gpu.rgba8, &twin.frame.rgba8).unwrap();
    eprintln!("deferred GPU vs CPU twin with the clip: NAE {nae:.6}");
    assert!(nae <= 0.002, "deferred GPU and CPU twin differ with a clip: NAE {nae}");
    // A scene patch `{"clip": null}` removes the clip again (the JSON merge patch).
    let back = Scene::from_value(&merge(s.to_value(), json!({"clip": null}))).unwrap();
    assert!(back.clip.is_none());
    r.release(&h);
}
