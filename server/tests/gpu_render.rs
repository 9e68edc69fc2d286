//! GPU tests of the renderer core (issue #3), on the CPU adapter (lavapipe) by default:
//! GPU vs CPU oracle, physics checks (slab transmittance, shadow geometry, coloured lights),
//! errors. Every test name starts with `gpu_` (nextest runs them two at a time).

use glam::Vec3;
use mmvi::render::backend::AnyRenderer;
use mmvi::render::cpu::CpuRenderer;
use mmvi::render::output::nae_rgba8;
use mmvi::render::scene::{LightKind, TransferFunction};
use mmvi::render::uniforms::{FrameUniform, bounds, direction};
use mmvi::render::{
    Algorithm, Frame, GpuContext, GpuOptions, RenderError, Renderer, Sampling, Scene, render_cpu, test_scenes,
};
use mmvi::volume::{ResampledVolume, resample};
use serde_json::json;

fn context() -> GpuContext {
    match GpuContext::with_options(&GpuOptions::for_tests()) {
        Ok(c) => c,
        Err(e) => panic!("no GPU context for the tests: {e}"),
    }
}

/// Both backends: the GPU renderer on the test adapter and the native CPU backend (the
/// analytic checks hold for both).
fn backends() -> Vec<AnyRenderer> {
    vec![AnyRenderer::Gpu(Renderer::new(&context()).unwrap()), AnyRenderer::Cpu(CpuRenderer::new())]
}

fn scene(v: serde_json::Value) -> Scene {
    Scene::from_value(&v).unwrap_or_else(|e| panic!("bad test scene: {e}"))
}

fn render(r: &mut Renderer, v: &ResampledVolume, s: &Scene, a: Algorithm, w: u32, h: u32) -> Frame {
    let handle = r.upload("test", v).unwrap();
    let f = r.render_linear(&handle, s, a, w, h).unwrap_or_else(|e| panic!("render failed: {e}"));
    r.release(&handle);
    f
}

/// Pixel of a world point.
fn project_ortho(frame: &FrameUniform, p: Vec3) -> (f32, f32) {
    let (x, y, _) = frame.project(p);
    (x, y)
}

/// Mean linear RGB over pixels within `radius` of (cx, cy).
fn disk_mean(f: &Frame, cx: f32, cy: f32, radius: f32) -> Vec3 {
    let mut sum = Vec3::ZERO;
    let mut n = 0;
    for y in 0..f.height {
        for x in 0..f.width {
            if (x as f32 - cx).powi(2) + (y as f32 - cy).powi(2) <= radius * radius {
                let p = f.linear_at(x, y).unwrap();
                sum += Vec3::new(p[0], p[1], p[2]);
                n += 1;
            }
        }
    }
    assert!(n > 0, "empty disk at ({cx}, {cy})");
    sum / n as f32
}

/// The demo phantom at `size`³, resampled onto its reference grid.
fn phantom(size: usize) -> ResampledVolume {
    resample::to_reference(&mmvi::volume::phantom::phantom(size), resample::DEFAULT_MAX_VOXELS).unwrap()
}

/// A scene that shows every modality of the phantom, two coloured lights, gradient shading.
fn phantom_scene() -> Scene {
    scene(json!({
        "camera": {"azimuth_deg": 35, "elevation_deg": 25, "distance": 3.2, "fov_y_deg": 40},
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
        "quality": {"step_voxels": 1.0}
    }))
}

/// Both sampling variants the adapter has: filtered (hardware trilinear on r16unorm) where
/// available, and manual (8 textureLoads, the CPU's arithmetic) always.
fn contexts() -> Vec<GpuContext> {
    let mut out = vec![];
    for sampling in [Sampling::Filtered, Sampling::Manual] {
        match GpuContext::with_options(&GpuOptions { sampling: Some(sampling), ..GpuOptions::for_tests() }) {
            Ok(c) => out.push(c),
            Err(e) if sampling == Sampling::Filtered => eprintln!("no filtered sampling here: {e}"),
            Err(e) => panic!("no GPU context for the tests: {e}"),
        }
    }
    out
}

#[test]
fn gpu_reference_matches_cpu_reference() {
    let v = phantom(32);
    let s = phantom_scene();
    let cpu = render_cpu(&v, &s, Algorithm::Reference, 64, 64).unwrap();
    for ctx in contexts() {
        let mut r = Renderer::new(&ctx).unwrap();
        let gpu = render(&mut r, &v, &s, Algorithm::Reference, 64, 64);
        let nae = nae_rgba8(&gpu.rgba8, &cpu.rgba8).unwrap();
        eprintln!(
            "reference GPU ({:?}) vs CPU on the 32³ phantom at 64²: NAE {nae:.6}; GPU {} samples ({} shadow), CPU {} (no skipping)",
            ctx.sampling(),
            gpu.stats.samples,
            gpu.stats.shadow_samples,
            cpu.stats.samples
        );
        assert!(nae <= 0.005, "{:?}: NAE {nae}", ctx.sampling());
        assert!(gpu.stats.shadow_samples > 0 && gpu.stats.view_samples > 0);
        assert!(gpu.stats.samples < cpu.stats.samples, "no empty space skipped");
    }
    // Not a blank image: the phantom covers a good part of it, and lit parts are bright.
    let lit = cpu.rgba8.chunks(4).filter(|p| p[0] > 60).count();
    assert!(lit > 200, "only {lit} bright pixels");
}

#[test]
fn gpu_standard_matches_cpu_standard() {
    let v = phantom(32);
    let mut s = phantom_scene();
    s.camera = mmvi::render::scene::Camera {
        azimuth_deg: -60.0,
        elevation_deg: 10.0,
        distance: 3.0,
        fov_y_deg: 0.0,
        target: [0.0; 3],
    };
    s.quality.step_voxels = 0.5;
    let cpu = render_cpu(&v, &s, Algorithm::Standard, 64, 48).unwrap();
    for ctx in contexts() {
        let mut r = Renderer::new(&ctx).unwrap();
        let gpu = render(&mut r, &v, &s, Algorithm::Standard, 64, 48);
        let nae = nae_rgba8(&gpu.rgba8, &cpu.rgba8).unwrap();
        eprintln!(
            "standard GPU ({:?}) vs CPU: NAE {nae:.6}; samples GPU {} CPU {}",
            ctx.sampling(),
            gpu.stats.samples,
            cpu.stats.samples
        );
        assert!(nae <= 0.003, "{:?}: NAE {nae}", ctx.sampling());
        // Empty-space skipping: fewer samples classified on the GPU than the CPU (which skips nothing).
        assert!(gpu.stats.view_samples < cpu.stats.view_samples);
    }
}

/// The modalities are packed up to four to a texel (texture g holds modalities 4g .. 4g + 3,
/// one, two or four channels, a group of three padded): volumes of 3 and 6 modalities, labels
/// among them, render on the GPU as on the CPU, standard (with its gradient
/// from the neighbours of each group) and reference (shadow rays), both sampling variants.
#[test]
fn gpu_packed_modalities_match_the_cpu_for_three_and_six() {
    let base = phantom(32);
    let channel = |name: &str| base.channel(name).unwrap().clone();
    let renamed = |name: &str, from: &str, invert: bool| {
        let mut c = channel(from);
        c.name = name.into();
        if invert {
            c.data.iter_mut().for_each(|v| *v = 1.0 - *v);
        }
        c
    };
    let six = ResampledVolume {
        name: "six".into(),
        grid: base.grid.clone(),
        channels: vec![
            channel("labels"),
            channel("MRI"),
            renamed("inverted", "MRI", true),
            renamed("labels2", "labels", false),
            channel("CT"),
            channel("vessels"),
        ],
    };
    let three = ResampledVolume {
        name: "three".into(),
        grid: base.grid.clone(),
        channels: vec![channel("vessels"), channel("labels"), channel("MRI")],
    };
    let mut s = phantom_scene();
    let tfs = |v: serde_json::Value| serde_json::from_value::<TransferFunction>(v).unwrap();
    let map = s.transfer_functions.as_mut().unwrap();
    map.insert(
        "inverted".into(),
        tfs(json!({"points": [[0.0, 0.3, 0.5, 0.9, 0.0], [0.5, 0.3, 0.5, 0.9, 0.0], [0.7, 0.3, 0.6, 0.9, 0.04]]})),
    );
    map.insert(
        "labels2".into(),
        tfs(json!({"points": [[0.0, 0.9, 0.8, 0.1, 0.0], [0.93, 0.9, 0.8, 0.1, 0.0], [0.94, 0.9, 0.8, 0.1, 0.4]]})),
    );
    s.quality.step_voxels = 0.5;
    // Per volume, modalities whose texel channel is checked to matter: the last of a padded
    // group of three, the whole second texture of six.
    for (v, probe) in [(&three, vec!["MRI"]), (&six, vec!["CT", "vessels"])] {
        let mut s = s.clone();
        s.transfer_functions.as_mut().unwrap().retain(|name, _| v.channel(name).is_some());
        for (a, size, tolerance) in [(Algorithm::Standard, 64, 0.003), (Algorithm::Reference, 48, 0.005)] {
            let cpu = render_cpu(v, &s, a, size, size).unwrap();
            let lit = cpu.rgba8.chunks(4).filter(|p| p[0] > 40 || p[1] > 40).count();
            assert!(lit > 100, "{} {a:?}: only {lit} lit pixels on the CPU", v.name);
            // The probed modalities show: without them the image is another one.
            let mut without = s.clone();
            without.transfer_functions.as_mut().unwrap().retain(|name, _| !probe.contains(&name.as_str()));
            let cpu_without = render_cpu(v, &without, a, size, size).unwrap();
            let shown = nae_rgba8(&cpu_without.rgba8, &cpu.rgba8).unwrap();
            assert!(shown > tolerance, "{} {a:?}: {probe:?} change the image by NAE {shown} only", v.name);
            for ctx in contexts() {
                let mut r = Renderer::new(&ctx).unwrap();
                let gpu = render(&mut r, v, &s, a, size, size);
                let nae = nae_rgba8(&gpu.rgba8, &cpu.rgba8).unwrap();
                eprintln!("{} modalities, {a:?}, {:?}: NAE {nae:.6}", v.channels.len(), ctx.sampling());
                assert!(nae <= tolerance, "{} {a:?} {:?}: NAE {nae}", v.name, ctx.sampling());
            }
        }
    }
}

#[test]
fn gpu_slab_transmittance_matches_exp_minus_sigma_l() {
    for mut r in backends() {
        eprintln!("backend {}", r.kind());
        let alpha: f32 = 0.04;
        for (dims_z, spacing_z) in [(6usize, 1.0f64), (20, 1.0), (33, 2.0)] {
            let v = test_scenes::uniform_block([8, 8, dims_z], [1.0, 1.0, spacing_z], 1.0);
            let handle = r.upload("slab", &v).unwrap();
            for step in [0.25f32, 0.5, 1.0, 1.7, 3.0] {
                let s = scene(json!({
                    "camera": {"azimuth_deg": 0, "elevation_deg": 90, "distance": 3, "fov_y_deg": 0},
                    "lights": [],
                    "transfer_functions": {"density": {"points": [[0.0, 0, 0, 0, alpha]]}},
                    "ambient": 0, "background": [1, 1, 1],
                    "quality": {"step_voxels": step}
                }));
                for a in [Algorithm::Standard, Algorithm::Reference] {
                    let f = r.render_linear(&handle, &s, a, 16, 16).unwrap();
                    let got = f.linear_at(8, 8).unwrap()[1];
                    // sigma = -ln(1 - alpha) / ds_ref with ds_ref = finest spacing = 1; L = thickness.
                    let sigma = -(1.0 - alpha as f64).ln();
                    let l = dims_z as f64 * spacing_z;
                    let want = (-sigma * l).exp();
                    let rel = (got as f64 - want).abs() / want;
                    assert!(
                        rel < 0.01,
                        "{a} L={l} step={step}: transmitted {got}, exp(-sigma L) = {want} ({:.3}% off)",
                        rel * 100.0
                    );
                }
            }
            r.release(&handle);
        }
    }
}

/// The scene of the shadow tests: a slab at the bottom and a sphere above it, seen from
/// straight above (orthographic), lit from 45° elevation.
fn shadow_setup() -> (ResampledVolume, Vec3, f32, f32) {
    let centre = [40.0, 20.0, 22.0];
    let v = test_scenes::sphere_over_slab([64, 40, 40], 2, 5, centre, 6.0, 1.0);
    // Slab top face at z = 4.5 (voxel centres 2..4).
    (v, Vec3::from(centre), 6.0, 4.5)
}

fn shadow_scene(lights: serde_json::Value) -> Scene {
    scene(json!({
        "camera": {"azimuth_deg": 0, "elevation_deg": 90, "distance": 3, "fov_y_deg": 0},
        "lights": lights,
        "transfer_functions": {"density": {"points": [[0.0, 1, 1, 1, 0.0], [0.5, 1, 1, 1, 0.6], [1.0, 1, 1, 1, 0.9]]}},
        "ambient": 0.0, "background": [0, 0, 0],
        "shading": {"phase_g": 0.0, "gradient_shading": 0.0},
        "quality": {"step_voxels": 1.0}
    }))
}

/// Where the sphere's shadow centre falls on the plane z = `plane_z`.
fn shadow_centre(v: &ResampledVolume, l: &mmvi::render::scene::Light, sphere: Vec3, plane_z: f32) -> Vec3 {
    let (_, _, centre, radius) = bounds(&v.grid);
    let d = direction(l.azimuth_deg, l.elevation_deg);
    let dir_to_light = match l.kind {
        LightKind::Directional => d,
        LightKind::Point => (centre + d * (l.distance * radius) - sphere).normalize(),
    };
    // sphere - s * dir_to_light reaches plane_z.
    let s = (sphere.z - plane_z) / dir_to_light.z;
    sphere - dir_to_light * s
}

#[test]
fn gpu_sphere_shadow_falls_where_geometry_puts_it_and_moves_with_the_light() {
    for mut r in backends() {
        eprintln!("backend {}", r.kind());
        let (v, sphere, radius, plane_z) = shadow_setup();
        let handle = r.upload("shadow", &v).unwrap();
        let (w, h) = (128u32, 128u32);
        let mut shadows = Vec::new();
        for az in [0.0f32, 180.0] {
            let s = shadow_scene(json!([{"type": "directional", "azimuth_deg": az, "elevation_deg": 45}]));
            let f = r.render_linear(&handle, &s, Algorithm::Reference, w, h).unwrap();
            let fu = FrameUniform::new(&s, &v.grid, w, h);
            let px_per_voxel = w as f32 / (2.0 * fu.half_height);
            let c = shadow_centre(&v, &s.lights[0], sphere, plane_z);
            let (sx, sy) = project_ortho(&fu, c);
            let shadow = disk_mean(&f, sx, sy, (radius - 2.0) * px_per_voxel);
            shadows.push((sx, sy, f, px_per_voxel));
            eprintln!("light azimuth {az}: shadow at pixel ({sx:.1}, {sy:.1}), mean {:.3}", shadow.x);
            assert!(shadow.x < 0.05, "shadow region not dark: {shadow}");
        }
        // Each shadow's place is lit under the other light: the shadow moved with the light.
        for (i, j) in [(0, 1), (1, 0)] {
            let (sx, sy, _, ppv) = &shadows[i];
            let other = &shadows[j].2;
            let lit = disk_mean(other, *sx, *sy, (radius - 2.0) * ppv);
            let shadow = disk_mean(&shadows[i].2, *sx, *sy, (radius - 2.0) * ppv);
            eprintln!("place of shadow {i}: {:.4} in shadow, {:.4} under light {j}", shadow.x, lit.x);
            assert!(
                lit.x > 0.1 && lit.x > 20.0 * shadow.x,
                "place of shadow {i} not lit under light {j}: {lit}"
            );
        }
        // Open slab far from both shadows and the sphere: as bright as the lit places.
        let fu0 = FrameUniform::new(&shadow_scene(json!([])), &v.grid, w, h);
        let (ox, oy) = project_ortho(&fu0, Vec3::new(31.0, 4.0, plane_z));
        let open = disk_mean(&shadows[0].2, ox, oy, 2.0);
        assert!(open.x > 0.1, "open slab not lit: {open}");
        // The sphere itself is where geometry puts it, and lit.
        let fu = FrameUniform::new(&shadow_scene(json!([])), &v.grid, w, h);
        let (cx, cy) = project_ortho(&fu, sphere);
        let top = disk_mean(&shadows[0].2, cx, cy, 2.0);
        assert!(top.x > 0.1, "sphere top not lit: {top}");
        r.release(&handle);
    }
}

#[test]
fn gpu_coloured_light_tints_only_what_it_reaches() {
    for mut r in backends() {
        eprintln!("backend {}", r.kind());
        let (v, sphere, radius, plane_z) = shadow_setup();
        let handle = r.upload("shadow", &v).unwrap();
        let (w, h) = (128u32, 128u32);
        let s = shadow_scene(json!([
            {"type": "directional", "azimuth_deg": 0, "elevation_deg": 45, "color": [1, 1, 1], "intensity": 0.5},
            {"type": "point", "azimuth_deg": 180, "elevation_deg": 50, "distance": 1.5, "color": [1, 0, 0], "intensity": 0.5}
        ]));
        let f = r.render_linear(&handle, &s, Algorithm::Reference, w, h).unwrap();
        let fu = FrameUniform::new(&s, &v.grid, w, h);
        let ppv = w as f32 / (2.0 * fu.half_height);
        let rad = (radius - 2.5) * ppv;
        // In the white light's shadow only the red light arrives: red, no green or blue.
        let (wx, wy) = project_ortho(&fu, shadow_centre(&v, &s.lights[0], sphere, plane_z));
        let in_white_shadow = disk_mean(&f, wx, wy, rad);
        // In the red light's shadow only white arrives: neutral.
        let (rx, ry) = project_ortho(&fu, shadow_centre(&v, &s.lights[1], sphere, plane_z));
        let in_red_shadow = disk_mean(&f, rx, ry, rad);
        // Where both arrive (open slab away from both shadows): red dominates but green is there.
        let (bx, by) = project_ortho(&fu, Vec3::new(8.0, 6.0, plane_z));
        let both = disk_mean(&f, bx, by, 2.0);
        eprintln!("white shadow {in_white_shadow}, red shadow {in_red_shadow}, both {both}");
        assert!(
            in_white_shadow.x > 0.08 && in_white_shadow.y < 0.02 && in_white_shadow.z < 0.02,
            "{in_white_shadow}"
        );
        assert!(in_red_shadow.y > 0.08, "{in_red_shadow}");
        assert!(
            (in_red_shadow.x - in_red_shadow.y).abs() < 0.02
                && (in_red_shadow.y - in_red_shadow.z).abs() < 0.01,
            "{in_red_shadow}"
        );
        assert!(both.x > both.y + 0.05 && both.y > 0.1, "{both}");
        r.release(&handle);
    }
}

#[test]
fn gpu_empty_scene_renders_something() {
    let ctx = context();
    let mut r = Renderer::new(&ctx).unwrap();
    let v = test_scenes::mini_phantom(32);
    let s = Scene::from_json_str("{}").unwrap();
    let handle = r.upload("mini", &v).unwrap();
    for a in [Algorithm::Standard, Algorithm::Reference] {
        let f = r.render(&handle, &s, a, 48, 48).unwrap();
        let lit = f.rgba8.chunks(4).filter(|p| p[0] > 30 || p[1] > 30 || p[2] > 30).count();
        assert!(lit > 100, "{a}: `{{}}` shows almost nothing ({lit} pixels)");
        assert_eq!(f.stats.algorithm, a);
        assert_eq!((f.stats.width, f.stats.height), (48, 48));
        assert!(!f.stats.adapter.is_empty() && f.stats.render_ms > 0.0 && f.stats.samples > 0);
        assert!(f.linear.is_none());
    }
}

#[test]
fn gpu_bad_input_gives_clear_errors() {
    let ctx = context();
    let mut r = Renderer::new(&ctx).unwrap();
    let v = test_scenes::mini_phantom(16);
    let handle = r.upload("mini", &v).unwrap();
    let ok = Scene::default();
    // Unknown modality in the scene.
    let bad = scene(json!({"transfer_functions": {"PET": {"points": [[0, 1, 1, 1, 0.1]]}}}));
    let e = r.render(&handle, &bad, Algorithm::Standard, 16, 16).unwrap_err();
    assert!(matches!(e, RenderError::Scene { .. }) && e.to_string().contains("PET"), "{e}");
    // A scene changed in code to NaN.
    let mut nan = ok.clone();
    nan.lights[0].intensity = f32::NAN;
    let e = r.render(&handle, &nan, Algorithm::Reference, 16, 16).unwrap_err();
    assert!(e.to_string().contains("lights[0].intensity"), "{e}");
    // Sizes.
    for (w, h) in [(0, 16), (16, 0), (9000, 16)] {
        let e = r.render(&handle, &ok, Algorithm::Standard, w, h).unwrap_err();
        assert!(matches!(e, RenderError::ImageSize { .. }), "{e}");
    }
    // Deferred renders a volume uploaded raw from its modalities.
    let f = r.render(&handle, &ok, Algorithm::Deferred, 16, 16).unwrap();
    assert_eq!(f.stats.deferred.as_ref().map(|d| d.source.as_str()), Some("raw"));
    // A released handle.
    r.release(&handle);
    let e = r.render(&handle, &ok, Algorithm::Standard, 16, 16).unwrap_err();
    assert!(matches!(e, RenderError::UnknownVolume { .. }), "{e}");
    // Too large for the 3D texture limit: checked before any allocation (no data needed
    // beyond the lengths, so build the channel lazily small and lie about nothing: use a
    // grid longer than the limit along x with one row).
    let limit = ctx.limits().max_texture_dimension_3d as usize;
    let long = test_scenes::from_fn("long", [limit + 1, 1, 1], [1.0; 3], &["a"], |_, _, _| vec![0.5]);
    let e = r.upload("long", &long).unwrap_err();
    assert!(
        matches!(e, RenderError::DimsTooLarge { .. }) && e.to_string().contains(&limit.to_string()),
        "{e}"
    );
    // Over the memory budget.
    let small_budget =
        GpuContext::with_options(&GpuOptions { memory_budget: Some(1000), ..GpuOptions::for_tests() })
            .unwrap();
    let mut r2 = Renderer::new(&small_budget).unwrap();
    let e = r2.upload("mini", &v).unwrap_err();
    assert!(matches!(e, RenderError::OverMemoryBudget { .. }) && e.to_string().contains("MiB"), "{e}");
    // Inconsistent data, no modalities, too many modalities.
    let mut broken = v.clone();
    broken.channels[0].data.pop();
    assert!(matches!(r.upload("b", &broken).unwrap_err(), RenderError::InvalidVolume { .. }));
    let mut none = v.clone();
    none.channels.clear();
    assert!(matches!(r.upload("n", &none).unwrap_err(), RenderError::InvalidVolume { .. }));
    let mut many = v.clone();
    while many.channels.len() <= 8 {
        let mut c = many.channels[0].clone();
        c.name = format!("c{}", many.channels.len());
        many.channels.push(c);
    }
    assert!(matches!(r.upload("m", &many).unwrap_err(), RenderError::TooManyModalities { .. }));
    // The renderer still works after all that.
    let handle = r.upload("mini", &v).unwrap();
    r.render(&handle, &ok, Algorithm::Standard, 16, 16).unwrap();
}

#[test]
fn gpu_transfer_function_changes_rebuild_occupancy() {
    let ctx = context();
    let mut r = Renderer::new(&ctx).unwrap();
    let v = test_scenes::mini_phantom(32);
    let handle = r.upload("mini", &v).unwrap();
    let only = |name: &str| {
        scene(json!({
            "camera": {"fov_y_deg": 0},
            "transfer_functions": {name: {"points": [[0.0, 1, 1, 1, 0.0], [0.2, 1, 1, 1, 0.0], [1.0, 1, 1, 1, 0.3]]}}
        }))
    };
    let mut last = None;
    for name in ["shell", "vessel", "shell"] {
        let s = only(name);
        let gpu = r.render(&handle, &s, Algorithm::Standard, 48, 48).unwrap();
        let cpu = render_cpu(&v, &s, Algorithm::Standard, 48, 48).unwrap();
        let nae = nae_rgba8(&gpu.rgba8, &cpu.rgba8).unwrap();
        assert!(nae < 0.003, "{name}: NAE {nae} after a TF change");
        if let Some(prev) = &last {
            assert_ne!(prev, &gpu.rgba8, "the image did not change with the TF");
        }
        last = Some(gpu.rgba8);
    }
    // Repeated renders are identical (buffers reused, nothing left over).
    let s = only("tissue");
    let a = r.render(&handle, &s, Algorithm::Standard, 40, 30).unwrap();
    let b = r.render(&handle, &s, Algorithm::Standard, 40, 30).unwrap();
    assert_eq!(a.rgba8, b.rgba8);
    // An invisible scene shows the background and classifies nothing.
    let none = scene(json!({"transfer_functions": {}, "background": [0.5, 0.5, 0.5]}));
    let f = r.render(&handle, &none, Algorithm::Reference, 16, 16).unwrap();
    assert_eq!(f.stats.samples, 0);
    assert!(f.rgba8.chunks(4).all(|p| p == [188, 188, 188, 255]));
    let _ = TransferFunction::default_for(0);
}

/// The repository root (server/..).
fn repo_root() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

/// Compares `frame` with `tests/snapshots/NAME.png`. Tolerances, set on lavapipe (llvmpipe,
/// LLVM 15, Mesa 22.3, which reproduces its own images exactly): mean |a − b| over RGB
/// ≤ 0.01 and the 99th percentile of the per-pixel largest channel difference ≤ 24/255, so
/// other adapters' filtering and float rounding pass while a changed image does not. On
/// failure `tests/artifacts/snapshots/NAME-actual.png` and `NAME-diff.png` are written;
/// `MMVI_UPDATE_SNAPSHOTS=1` rewrites the snapshot instead.
fn check_snapshot(name: &str, frame: &Frame) {
    let path = repo_root().join("tests/snapshots").join(format!("{name}.png"));
    if std::env::var("MMVI_UPDATE_SNAPSHOTS").is_ok_and(|v| v == "1") {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        mmvi::render::output::write_png(&path, &frame.rgba8, frame.width, frame.height).unwrap();
        eprintln!("updated {}", path.display());
        return;
    }
    let golden = image::open(&path)
        .unwrap_or_else(|e| panic!("{}: {e} (MMVI_UPDATE_SNAPSHOTS=1 creates it)", path.display()))
        .to_rgba8();
    assert_eq!((golden.width(), golden.height()), (frame.width, frame.height), "{name}: size changed");
    let g = golden.as_raw();
    let mean = nae_rgba8(g, &frame.rgba8).unwrap();
    let mut worst: Vec<u8> = g
        .chunks(4)
        .zip(frame.rgba8.chunks(4))
        .map(|(a, b)| (0..3).map(|c| a[c].abs_diff(b[c])).max().unwrap_or(0))
        .collect();
    worst.sort_unstable();
    let p99 = worst[(worst.len() - 1) * 99 / 100];
    eprintln!("snapshot {name}: mean {mean:.5}, p99 {p99}/255, max {}/255", worst[worst.len() - 1]);
    if mean > 0.01 || p99 > 24 {
        let dir = repo_root().join("tests/artifacts/snapshots");
        std::fs::create_dir_all(&dir).unwrap();
        let diff: Vec<u8> = g
            .chunks(4)
            .zip(frame.rgba8.chunks(4))
            .flat_map(|(a, b)| {
                let d = |c: usize| a[c].abs_diff(b[c]).saturating_mul(8);
                [d(0), d(1), d(2), 255]
            })
            .collect();
        let actual = dir.join(format!("{name}-actual.png"));
        mmvi::render::output::write_png(&actual, &frame.rgba8, frame.width, frame.height).unwrap();
        mmvi::render::output::write_png(
            &dir.join(format!("{name}-diff.png")),
            &diff,
            frame.width,
            frame.height,
        )
        .unwrap();
        panic!(
            "{name}: differs from {} (mean {mean:.4}, p99 {p99}/255); see {}",
            path.display(),
            actual.display()
        );
    }
}

/// The golden scene of the demo phantom: bone, white matter, vessels and the lesion, two
/// lights.
fn golden_scene() -> Scene {
    let mut s = phantom_scene();
    s.camera = mmvi::render::scene::Camera {
        azimuth_deg: 30.0,
        elevation_deg: 15.0,
        distance: 3.6,
        fov_y_deg: 30.0,
        target: [0.0; 3],
    };
    s
}

#[test]
fn gpu_golden_standard_demo() {
    let ctx = context();
    let mut r = Renderer::new(&ctx).unwrap();
    let v = phantom(64);
    let mut s = golden_scene();
    s.quality.step_voxels = 0.5;
    let f = render(&mut r, &v, &s, Algorithm::Standard, 128, 128);
    check_snapshot("demo64-standard-128", &f);
}

#[test]
fn gpu_golden_reference_demo() {
    let ctx = context();
    let mut r = Renderer::new(&ctx).unwrap();
    let v = phantom(64);
    let f = render(&mut r, &v, &golden_scene(), Algorithm::Reference, 128, 128);
    check_snapshot("demo64-reference-128", &f);
}

#[test]
fn gpu_device_loss_is_an_error_the_caller_recovers_from() {
    let v = test_scenes::mini_phantom(16);
    let s = Scene::default();
    let ctx = context();
    let mut r = Renderer::new(&ctx).unwrap();
    let handle = r.upload("mini", &v).unwrap();
    let before = r.render(&handle, &s, Algorithm::Standard, 32, 32).unwrap();
    ctx.simulate_device_loss();
    let e = r.render(&handle, &s, Algorithm::Standard, 32, 32).unwrap_err();
    assert!(e.is_device_lost(), "{e}");
    assert!(e.to_string().contains("recreate"), "{e}");
    assert!(r.upload("again", &v).unwrap_err().is_device_lost());
    // Recovery: a new context, renderer and upload give the same image.
    let ctx = context();
    let mut r = Renderer::new(&ctx).unwrap();
    let handle = r.upload("mini", &v).unwrap();
    let after = r.render(&handle, &s, Algorithm::Standard, 32, 32).unwrap();
    assert_eq!(before.rgba8, after.rgba8);
}

#[test]
fn gpu_clustered_volume_uploads_ids_table_and_decoded_intensities() {
    use mmvi::transform::{ClusterTarget, NoProgress, TransformOptions, transform};
    let v = phantom(24);
    let opts = TransformOptions { target: ClusterTarget::Clusters(200), ..Default::default() };
    let (cv, _) = transform(&v, &opts, &NoProgress).unwrap();
    let ctx = context();
    let mut r = Renderer::new(&ctx).unwrap();
    let h = r.upload_clustered("clustered", &cv).unwrap();
    let raw = r.upload("decoded", &cv.decode_intensities()).unwrap();
    let gv = r.gpu_volume(&h).unwrap();
    let c = gv.clustered.as_ref().expect("clustered textures");
    assert_eq!(c.clusters as usize, cv.clusters());
    assert_eq!(c.ids.size().depth_or_array_layers, 24);
    assert_eq!(c.texels_per_row, 1);
    assert!(c.error.is_some());
    assert_eq!(h.gpu_bytes(), raw.gpu_bytes() + c.bytes);
    // standard/reference render the decoded intensities.
    let s = phantom_scene();
    let a = r.render(&h, &s, Algorithm::Standard, 32, 32).unwrap();
    let b = r.render(&raw, &s, Algorithm::Standard, 32, 32).unwrap();
    assert_eq!(a.rgba8, b.rgba8);
}
