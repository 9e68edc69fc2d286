//! The deferred light-space method on the CPU: the passes of the CPU twin
//! (`deferred/cpu_twin.rs`, the arithmetic of `shaders/deferred_*.wgsl`) arranged for a CPU —
//! the transfer-function-dependent tables (fused cluster table, light volumes) kept across
//! frames, the visibility pass over tiles of pixels, the entry points rasterized into
//! per-thread images merged by max, the light rays in per-thread groups that splat into
//! their own accumulation buffers (summed in a fixed order at the end instead of atomics),
//! early ray termination, and the [`CancelToken`] checked between tiles and light rows.

use std::time::Instant;

use glam::Vec3;
use rayon::prelude::*;

use super::super::deferred::cpu_twin::{
    ClusteredField, DeferredSetup, LightVolumes, PixelNodes, RayCounts, bake_for, entry_band,
    march_light_ray, rasterize_pixel, resolve,
};
use super::super::deferred::{DeferredOptions, DeferredStats, PassTime, VisClassification};
use super::super::scene::{LightClassification, MAX_LIGHTS};
use super::super::volume_gpu::BakedTransferFunctions;
use super::super::{Algorithm, CancelToken, Frame, RenderError, RenderStats, Result, Scene};
use super::light_pass::{self, LightField, RayInputs};
use super::skip::SkipGrid;
use super::tiles;
use super::visibility::{self, Visibility};
use crate::transform::ClusteredVolume;

/// What a volume keeps between deferred frames: the baked transfer functions the tables
/// were made for, the visibility pass's skip grid, and the light volumes (made on first use,
/// dropped when the transfer functions change).
pub struct DeferredCache {
    baked: BakedTransferFunctions,
    error_strength: f32,
    /// The visibility pass's skip grid and the classification it was made for.
    visibility_skip: Option<(VisClassification, SkipGrid)>,
    /// The voxels' cluster intensities for post-classified visibility (`Some(None)`: made,
    /// but the fast path does not apply to this volume and these transfer functions).
    post_voxels: Option<Option<Vec<[u16; 4]>>>,
    light_field: Option<LightField>,
}

impl DeferredCache {
    /// Bytes of the light volumes (fused RGBA + gradient interleaved, f32, + the empty-cell
    /// mask: 33 per voxel), the skip grids and the post-classified visibility's voxels (8 per
    /// voxel).
    pub fn bytes(&self) -> u64 {
        self.light_field.as_ref().map_or(0, |lf| lf.bytes())
            + self.visibility_skip.as_ref().map_or(0, |(_, g)| g.bytes())
            + self.post_voxels.as_ref().and_then(|v| v.as_ref()).map_or(0, |v| 8 * v.len() as u64)
    }
}

/// Renders one deferred frame of `volume`; `cache` is the volume's.
#[allow(clippy::too_many_arguments)] // the renderer's entry point, passed on
pub fn render(
    volume: &ClusteredVolume,
    cache: &mut Option<DeferredCache>,
    scene: &Scene,
    width: u32,
    height: u32,
    options: &DeferredOptions,
    cancel: &CancelToken,
    adapter: &str,
) -> Result<Frame> {
    let start = Instant::now();
    options.validate()?;
    let baked = bake_for(volume, scene, width, height)?;
    let strength = options.error_aware_strength;
    let reuse = cache.as_ref().is_some_and(|c| c.baked == baked && c.error_strength == strength);
    if !reuse {
        *cache = None; // free the old light volumes first
    }
    let cache = cache.get_or_insert_with(|| DeferredCache {
        baked,
        error_strength: strength,
        visibility_skip: None,
        post_voxels: None,
        light_field: None,
    });
    let DeferredCache { baked, light_field, visibility_skip, post_voxels, .. } = cache;
    let mut passes = Vec::new();
    let t0 = Instant::now();
    let field = ClusteredField::new(volume, baked, strength);
    let vis = scene.quality.vis_classification;
    if visibility_skip.as_ref().is_some_and(|(c, _)| *c != vis) {
        *visibility_skip = None;
    }
    let (_, skip) = visibility_skip.get_or_insert_with(|| (vis, visibility::visibility_skip(&field, vis)));
    let post_voxels = match vis {
        VisClassification::Post => post_voxels.get_or_insert_with(|| field.post_voxels()).as_deref(),
        VisClassification::Pre => None,
    };
    passes.push(PassTime { pass: "preclassify".into(), ms: t0.elapsed().as_secs_f64() * 1e3 });
    let light_pre =
        scene.quality.light_classification == LightClassification::Pre && !scene.lights.is_empty();
    let mut built = false;
    if light_pre && light_field.is_none() {
        let t0 = Instant::now();
        *light_field = Some(LightField::new(LightVolumes::new(&field), field.dims()));
        built = true;
        passes.push(PassTime { pass: "light_volumes".into(), ms: t0.elapsed().as_secs_f64() * 1e3 });
    }
    let lf = if light_pre { light_field.as_ref() } else { None };
    let out =
        frame(&field, skip, post_voxels, lf, volume, scene, width, height, options, cancel, &mut passes);
    let (rgba8, linear, mut stats) = out?;
    stats.light_volumes_built = built;
    stats.light_volume_bytes = cache.bytes();
    stats.light_classification = if light_pre || scene.lights.is_empty() {
        scene.quality.light_classification
    } else {
        LightClassification::Post
    };
    if options.pass_timing {
        stats.passes = passes;
    } else {
        stats.timing = "none".into();
    }
    let light_samples = stats.attenuation_samples + stats.band_samples;
    Ok(Frame {
        width,
        height,
        rgba8,
        linear: Some(linear),
        stats: RenderStats {
            algorithm: Algorithm::Deferred,
            width,
            height,
            adapter: adapter.into(),
            render_ms: start.elapsed().as_secs_f64() * 1e3,
            samples: stats.visibility_samples + light_samples,
            view_samples: stats.visibility_samples,
            shadow_samples: light_samples,
            lights: scene.lights.len() as u32,
            volume_gpu_bytes: 0, // set by the renderer (it knows the whole volume)
            frame_gpu_bytes: stats.frame_gpu_bytes,
            deferred: Some(stats),
        },
    })
}

type FrameParts = (Vec<u8>, Vec<f32>, DeferredStats);

/// One thread group's share of a light pass: its accumulation buffer (linear RGB per pixel),
/// its ray counts, rays cast, rays skipped.
type GroupLight = (Vec<[f32; 3]>, RayCounts, u64, u64);

#[allow(clippy::too_many_arguments)]
fn frame(
    field: &ClusteredField<'_>,
    skip: &SkipGrid,
    post_voxels: Option<&[[u16; 4]]>,
    light_field: Option<&LightField>,
    volume: &ClusteredVolume,
    scene: &Scene,
    width: u32,
    height: u32,
    options: &DeferredOptions,
    cancel: &CancelToken,
    passes: &mut Vec<PassTime>,
) -> Result<FrameParts> {
    let what = format!("rendering deferred {width}x{height} on the CPU");
    let DeferredSetup { frame, deferred, geometry, cams, layers } =
        DeferredSetup::new(volume, scene, width, height, options, field.mask);
    let pixels = width as usize * height as usize;

    // Visibility: nodes (written in place into one flat buffer) and base colour per pixel.
    let t0 = Instant::now();
    let mut flat = vec![[0.0f32; 2]; pixels * layers as usize];
    let per_pixel =
        tiles::fill_pixels(width, height, layers as usize, &mut flat, cancel, &what, |x, y, out| {
            let v = visibility::pixel(
                field,
                Some(skip),
                post_voxels,
                &frame,
                layers,
                options.node_threshold,
                scene.quality.vis_classification,
                x,
                y,
            );
            out.copy_from_slice(&v.nodes);
            (v.base, v.samples, v.merges)
        })?;
    let mut stats = empty_stats(scene, layers, geometry.side, geometry.dilation);
    let nodes = Visibility::from_nodes(layers as usize, deferred.splat_gate, flat);
    let mut base = Vec::with_capacity(pixels);
    for (p, &(b, samples, merges)) in per_pixel.iter().enumerate() {
        stats.visibility_samples += samples as u64;
        stats.node_merges += merges as u64;
        stats.hit_pixels += nodes.hit(p) as u64;
        base.push(b);
    }
    drop(per_pixel);
    passes.push(PassTime { pass: "visibility".into(), ms: t0.elapsed().as_secs_f64() * 1e3 });

    // Light passes.
    let side = geometry.side;
    let texels = side as usize * side as usize;
    let groups = tiles::groups();
    let inputs = light_field.map(|lf| RayInputs {
        field: lf,
        origin: Vec3::from_slice(&field.vol.origin[..3]),
        spacing: Vec3::from(field.vol.spacing),
        ds_ref: field.vol.ds_ref,
        frame: &frame,
        deferred: &deferred,
        vis: &nodes,
    });
    let mut light = vec![[0.0f32; 3]; pixels];
    for (l, lc) in cams.iter().enumerate().take(MAX_LIGHTS) {
        // Entry points: per-thread images merged by max (exact in any order).
        let t0 = Instant::now();
        let chunk = pixels.div_ceil(groups);
        let (img, writes) = (0..groups)
            .into_par_iter()
            .map(|g| {
                let mut img = vec![[0u32; 2]; texels];
                let mut writes = 0u64;
                for (k, idx) in (g * chunk..((g + 1) * chunk).min(pixels)).enumerate() {
                    if k % tiles::TILE_PIXELS as usize == 0 && cancel.is_cancelled() {
                        break;
                    }
                    writes +=
                        rasterize_pixel(&frame, nodes.pixel_nodes(idx), idx, lc, &geometry, &mut img) as u64;
                }
                (img, writes)
            })
            .reduce(
                || (vec![[0u32; 2]; texels], 0),
                |(mut a, wa), (b, wb)| {
                    for (x, y) in a.iter_mut().zip(&b) {
                        x[0] = x[0].max(y[0]);
                        x[1] = x[1].max(y[1]);
                    }
                    (a, wa + wb)
                },
            );
        cancel.check(&what)?;
        stats.entry_texel_writes += writes;
        passes.push(PassTime { pass: format!("entry[{l}]"), ms: t0.elapsed().as_secs_f64() * 1e3 });

        // Light rays: group g takes the texel rows g, g + groups, ... and splats into its own
        // buffer; the buffers are summed in group order.
        let t0 = Instant::now();
        let parts: Vec<Option<GroupLight>> = (0..groups)
            .into_par_iter()
            .map(|g| {
                let mut acc = vec![[0.0f32; 3]; pixels];
                let (mut counts, mut cast, mut skipped) = (RayCounts::default(), 0u64, 0u64);
                let mut sink = |p: usize, v: Vec3| {
                    let a = &mut acc[p];
                    a[0] += v.x;
                    a[1] += v.y;
                    a[2] += v.z;
                };
                for ty in (g as u32..side).step_by(groups) {
                    if cancel.is_cancelled() {
                        return None;
                    }
                    for tx in 0..side {
                        match entry_band(&img, side, tx, ty, geometry.dilation) {
                            None => skipped += 1,
                            Some(band) => {
                                cast += 1;
                                counts += match &inputs {
                                    Some(inputs) => light_pass::march(inputs, lc, l, band, tx, ty, &mut sink),
                                    None => march_light_ray(
                                        field, &frame, &deferred, &cams, &nodes, l, band, tx, ty, &mut sink,
                                    ),
                                };
                            }
                        }
                    }
                }
                Some((acc, counts, cast, skipped))
            })
            .collect();
        cancel.check(&what)?;
        for part in parts {
            let (acc, counts, cast, skipped) = part
                .ok_or_else(|| RenderError::Cancelled { what: what.clone(), reason: "cancelled".into() })?;
            for (a, b) in light.iter_mut().zip(&acc) {
                a[0] += b[0];
                a[1] += b[1];
                a[2] += b[2];
            }
            stats.light_rays_cast += cast;
            stats.light_rays_skipped += skipped;
            stats.light_rays_terminated += counts.terminated;
            stats.attenuation_samples += counts.atten;
            stats.band_samples += counts.band;
            stats.splats += counts.splat_count;
            stats.negligible_samples += counts.negligible;
        }
        passes.push(PassTime { pass: format!("light[{l}]"), ms: t0.elapsed().as_secs_f64() * 1e3 });
    }

    // Resolve.
    let t0 = Instant::now();
    let mut rgba8 = vec![0u8; pixels * 4];
    let mut linear = vec![0.0f32; pixels * 4];
    rgba8.par_chunks_mut(4).zip(linear.par_chunks_mut(4)).enumerate().for_each(|(i, (s, lin))| {
        let (a, b) = resolve(base[i], light[i]);
        s.copy_from_slice(&a);
        lin.copy_from_slice(&b);
    });
    passes.push(PassTime { pass: "resolve".into(), ms: t0.elapsed().as_secs_f64() * 1e3 });

    let total = stats.light_rays_cast + stats.light_rays_skipped;
    stats.skipped_share = if total > 0 { stats.light_rays_skipped as f64 / total as f64 } else { 0.0 };
    stats.visibility_bytes = nodes.bytes();
    // The frame's working memory: nodes and gates, base colours, light sum, the groups'
    // accumulation buffers and entry images, the output.
    let per_group = (pixels * 12 + texels * 8) as u64;
    stats.frame_gpu_bytes =
        stats.visibility_bytes + (pixels * (16 + 12 + 4 + 16)) as u64 + groups as u64 * per_group;
    Ok((rgba8, linear, stats))
}

fn empty_stats(scene: &Scene, layers: u32, side: u32, dilation: u32) -> DeferredStats {
    DeferredStats {
        layers,
        layers_requested: scene.quality.layers,
        entry_points: scene.quality.entry_points,
        source: "clustered".into(),
        vis_classification: scene.quality.vis_classification,
        light_classification: scene.quality.light_classification,
        light_volumes_built: false,
        light_volume_bytes: 0,
        accumulation: "per-thread".into(),
        light_image_side: side,
        entry_dilation: dilation,
        timing: "cpu".into(),
        passes: Vec::new(),
        preclassified: true,
        visibility_samples: 0,
        hit_pixels: 0,
        node_merges: 0,
        entry_texel_writes: 0,
        light_rays_cast: 0,
        light_rays_skipped: 0,
        light_rays_terminated: 0,
        attenuation_samples: 0,
        band_samples: 0,
        splats: 0,
        splat_flushes: 0,
        negligible_samples: 0,
        skipped_share: 0.0,
        frame_gpu_bytes: 0,
        visibility_bytes: 0,
    }
}
