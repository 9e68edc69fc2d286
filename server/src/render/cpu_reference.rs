//! The CPU twin of the GPU passes (rayon, one pixel per task): the same integral with the
//! same numbers — u16 voxels, baked transfer functions, the frame uniform — in the same
//! order of operations as the WGSL in `shaders/`. It is the oracle the GPU `reference` and
//! `standard` are tested against; use it at tiny sizes only (no empty-space skipping).

use std::time::Instant;

use glam::Vec3;
use rayon::prelude::*;

use super::clip::{ClipUniform, clip_segment};
use super::output::srgb8;
use super::scene::{MAX_LIGHTS, Scene};
use super::uniforms::{
    BRICK_SIZE, FrameUniform, LightUniform, SHADOW_TERMINATION, TF_SIZE, VIEW_TERMINATION, VolumeUniform,
};
use super::volume_gpu::{BakedTransferFunctions, check_volume};
// The voxels as the GPU textures hold them: quantized to u16, up to 4 interleaved per voxel
// (for [`Field::interleaved`]).
pub use super::volume_gpu::{interleave, quantized_channels};
use super::{Algorithm, Frame, RenderError, RenderStats, Result, check_size};
use crate::volume::ResampledVolume;

/// Mirrors `safe_inverse` (shaders/lib/ray.wgsl).
pub fn safe_inverse(d: Vec3) -> Vec3 {
    const EPS: f32 = 1e-12;
    let f = |x: f32| {
        if x.abs() < EPS { if x >= 0.0 { 1.0 / EPS } else { -1.0 / EPS } } else { 1.0 / x }
    };
    Vec3::new(f(d.x), f(d.y), f(d.z))
}

/// Mirrors `intersect_box` (shaders/lib/ray.wgsl): (t_near, t_far).
pub fn intersect_box(origin: Vec3, inv_dir: Vec3, lo: Vec3, hi: Vec3) -> (f32, f32) {
    let t0 = (lo - origin) * inv_dir;
    let t1 = (hi - origin) * inv_dir;
    let tmin = t0.min(t1);
    let tmax = t0.max(t1);
    (tmin.x.max(tmin.y).max(tmin.z), tmax.x.min(tmax.y).min(tmax.z))
}

/// Mirrors `segment_steps` (shaders/lib/ray.wgsl): (samples, piece length).
pub fn segment_steps(len: f32, dt: f32) -> (u32, f32) {
    let n = (len / dt - 1e-4).ceil().max(1.0);
    (n as u32, len / n)
}

/// Mirrors `tf_lookup` (shaders/lib/tf.wgsl).
pub fn tf_lookup(table: &[[f32; 4]], m: usize, x: f32) -> [f32; 4] {
    let n = TF_SIZE as usize;
    let f = x.clamp(0.0, 1.0) * (n - 1) as f32;
    let i = (f as usize).min(n - 2);
    let w = f - i as f32;
    let a = table[m * n + i];
    let b = table[m * n + i + 1];
    std::array::from_fn(|c| a[c] * (1.0 - w) + b[c] * w)
}

/// Mirrors `tf_lookup_slope` (shaders/lib/tf.wgsl): the lookup and d alpha / d x.
pub fn tf_lookup_slope(table: &[[f32; 4]], m: usize, x: f32) -> ([f32; 4], f32) {
    let n = TF_SIZE as usize;
    let f = x.clamp(0.0, 1.0) * (n - 1) as f32;
    let i = (f as usize).min(n - 2);
    let w = f - i as f32;
    let a = table[m * n + i];
    let b = table[m * n + i + 1];
    (std::array::from_fn(|c| a[c] * (1.0 - w) + b[c] * w), (b[3] - a[3]) * (n - 1) as f32)
}

/// Trilinear interpolation of a cell's 8 corners (bit 0 x, bit 1 y, bit 2 z set = the upper
/// neighbour) at fractional position `f`, in the order of the shaders' manual filter
/// (`trilinear` in shaders/lib/raw_sampling_manual.wgsl): x, then y, then z.
#[inline(always)]
pub fn lerp3(r: [f32; 8], f: Vec3) -> f32 {
    let c00 = r[0] + (r[1] - r[0]) * f.x;
    let c10 = r[2] + (r[3] - r[2]) * f.x;
    let c01 = r[4] + (r[5] - r[4]) * f.x;
    let c11 = r[6] + (r[7] - r[6]) * f.x;
    let c0 = c00 + (c10 - c00) * f.y;
    let c1 = c01 + (c11 - c01) * f.y;
    c0 + (c1 - c0) * f.z
}

/// Mirrors `correct_alpha` (shaders/lib/fusion.wgsl).
pub fn correct_alpha(alpha: f32, exponent: f32) -> f32 {
    let t = 1.0 - alpha;
    if t <= 0.0 { 1.0 } else { 1.0 - t.powf(exponent) }
}

/// Mirrors `hg_normalized` (shaders/lib/shading.wgsl).
pub fn hg_normalized(g: f32, cos_theta: f32) -> f32 {
    let d = (1.0 + g * g - 2.0 * g * cos_theta).max(1e-6);
    (1.0 - g * g) / (d * d.sqrt())
}

/// Mirrors `gradient_weight` (shaders/lib/shading.wgsl).
pub fn gradient_weight(grad_len: f32, alpha: f32, ds_ref: f32, gradient_shading: f32) -> f32 {
    gradient_shading * (grad_len * ds_ref / alpha.max(1e-6)).clamp(0.0, 1.0)
}

/// Mirrors `light_shading` (shaders/lib/shading.wgsl).
pub fn light_shading(normal: Vec3, w: f32, to_light: Vec3, view_dir: Vec3, g: f32) -> f32 {
    let phase = hg_normalized(g, to_light.dot(view_dir));
    let surface = normal.dot(to_light).max(0.0);
    phase * (1.0 - w) + surface * w
}

/// Mirrors `headlight_shading` (shaders/lib/shading.wgsl).
pub fn headlight_shading(normal: Vec3, w: f32, view_dir: Vec3) -> f32 {
    (1.0 - w) + normal.dot(view_dir).abs() * w
}

/// Mirrors `normal_from_gradient` (shaders/lib/shading.wgsl).
pub fn normal_from_gradient(grad: Vec3) -> Vec3 {
    let l = grad.length();
    if l <= 0.0 { Vec3::ZERO } else { -grad / l }
}

/// Mirrors `light_sample` (shaders/lib/light.wgsl): (to_light, t_max, radiance).
pub fn light_sample(light: &LightUniform, p: Vec3, ds_ref: f32) -> (Vec3, f32, Vec3) {
    let v = Vec3::from(light.vector);
    let rad = Vec3::from(light.radiance);
    if light.point == 0 {
        return (v, 1e30, rad);
    }
    let to = v - p;
    let r2 = to.dot(to).max(0.25 * ds_ref * ds_ref);
    let r = r2.sqrt();
    (to / r, r, rad * (light.distance2 / r2))
}

fn v3(a: [f32; 4]) -> Vec3 {
    Vec3::new(a[0], a[1], a[2])
}

/// Where one sample position reads: see [`Field::cell`].
#[derive(Clone, Copy)]
struct Cell {
    corners: [usize; 8],
    f: Vec3,
    nearest: usize,
}

/// The sampled volume: u16 voxels and baked transfer functions, as on the GPU.
pub struct Field<'a> {
    vol: &'a VolumeUniform,
    channels: &'a [Vec<u16>],
    /// The same voxels interleaved, up to 4 modalities per voxel (then `channels` is empty):
    /// a sample reads 8 voxels for all modalities at once.
    voxels: Option<&'a [[u16; 4]]>,
    tfs: &'a BakedTransferFunctions,
    mask: u32,
    /// The occupancy grid (1 = a sample in the brick can have opacity) and its brick counts:
    /// samples in empty bricks are skipped, as the GPU skips them. `None`: nothing skipped.
    occupancy: Option<(&'a [u8], [u32; 3])>,
}

impl<'a> Field<'a> {
    /// The field of quantized `channels` (one per modality, [`quantized_channels`]) on `vol`
    /// under the baked transfer functions `tfs`.
    pub fn new(vol: &'a VolumeUniform, channels: &'a [Vec<u16>], tfs: &'a BakedTransferFunctions) -> Self {
        Field { vol, channels, voxels: None, tfs, mask: tfs.visible_mask, occupancy: None }
    }

    /// The field of voxels interleaved by [`interleave`] (`[u16; 4]`, at most 4 modalities).
    pub fn interleaved(
        vol: &'a VolumeUniform,
        voxels: &'a [[u16; 4]],
        tfs: &'a BakedTransferFunctions,
    ) -> Self {
        Field { vol, channels: &[], voxels: Some(voxels), tfs, mask: tfs.visible_mask, occupancy: None }
    }

    /// The field that skips the samples of empty bricks (`occupancy`, from
    /// [`BakedTransferFunctions::occupancy`] over `bricks` bricks of [`BRICK_SIZE`] voxels).
    pub fn with_occupancy(mut self, occupancy: &'a [u8], bricks: [u32; 3]) -> Self {
        self.occupancy = Some((occupancy, bricks));
        self
    }

    /// Whether the sample at voxel coordinates `pv` lies in an empty brick (its opacity is 0:
    /// the brick's ranges cover every voxel its trilinear or nearest lookup reads).
    fn skips(&self, pv: Vec3) -> bool {
        let Some((occ, nb)) = self.occupancy else { return false };
        let d = self.vol.dims;
        let top = Vec3::new((d[0] - 1) as f32, (d[1] - 1) as f32, (d[2] - 1) as f32);
        let p = pv.clamp(Vec3::ZERO, top);
        let b = |x: f32, n: u32| ((x as u32) / BRICK_SIZE).min(n - 1);
        let (bx, by, bz) = (b(p.x, nb[0]), b(p.y, nb[1]), b(p.z, nb[2]));
        occ[(bx + nb[0] * (by + nb[1] * bz)) as usize] == 0
    }
}

impl Field<'_> {
    fn voxel_of(&self, p: Vec3) -> Vec3 {
        (p - v3(self.vol.origin)) / Vec3::from(self.vol.spacing)
    }

    /// Where a sample at voxel coordinates `pv` reads (clamped to the grid, as the hardware
    /// filter clamps): the 8 corners of its trilinear cell, its fractional position, and its
    /// nearest voxel. The same for every modality, so it is found once per position.
    #[inline]
    fn cell(&self, pv: Vec3) -> Cell {
        let d = self.vol.dims;
        let top = [d[0] - 1, d[1] - 1, d[2] - 1];
        let topf = Vec3::new(top[0] as f32, top[1] as f32, top[2] as f32);
        let p = pv.clamp(Vec3::ZERO, topf);
        // p ≥ 0 (a NaN clamps to 0), so truncation is the floor.
        let q = p + Vec3::splat(0.5);
        let n = [(q.x as u32).min(top[0]), (q.y as u32).min(top[1]), (q.z as u32).min(top[2])];
        let i0 = [(p.x as u32).min(top[0]), (p.y as u32).min(top[1]), (p.z as u32).min(top[2])];
        let i1 = [(i0[0] + 1).min(top[0]), (i0[1] + 1).min(top[1]), (i0[2] + 1).min(top[2])];
        let f = p - Vec3::new(i0[0] as f32, i0[1] as f32, i0[2] as f32);
        let at = |x: u32, y: u32, z: u32| (x + d[0] * (y + d[1] * z)) as usize;
        let (a, b) = (i0, i1);
        Cell {
            corners: [
                at(a[0], a[1], a[2]),
                at(b[0], a[1], a[2]),
                at(a[0], b[1], a[2]),
                at(b[0], b[1], a[2]),
                at(a[0], a[1], b[2]),
                at(b[0], a[1], b[2]),
                at(a[0], b[1], b[2]),
                at(b[0], b[1], b[2]),
            ],
            f,
            nearest: at(n[0], n[1], n[2]),
        }
    }

    /// Mirrors a channel of `sample_group` (shaders/lib/raw_volume.wgsl) at a found cell:
    /// nearest for labels, else trilinear.
    #[inline]
    fn sample_at(&self, m: usize, cell: &Cell) -> f32 {
        if let Some(vox) = self.voxels {
            return self.samples_one(vox, m, cell);
        }
        let ch = &self.channels[m];
        if (self.vol.label_mask >> m) & 1 != 0 {
            return ch[cell.nearest] as f32 * (1.0 / 65535.0);
        }
        let k = &cell.corners;
        lerp3(std::array::from_fn(|c| ch[k[c]] as f32), cell.f) * (1.0 / 65535.0)
    }

    /// `sample_at` from interleaved voxels.
    fn samples_one(&self, vox: &[[u16; 4]], m: usize, cell: &Cell) -> f32 {
        if (self.vol.label_mask >> m) & 1 != 0 {
            return vox[cell.nearest][m] as f32 * (1.0 / 65535.0);
        }
        lerp3(std::array::from_fn(|c| vox[cell.corners[c]][m] as f32), cell.f) * (1.0 / 65535.0)
    }

    /// `sample_at` of every visible modality (0 for the others).
    #[inline]
    fn samples(&self, cell: &Cell) -> [f32; 8] {
        let mut x = [0.0f32; 8];
        let n = self.vol.modalities as usize;
        let Some(vox) = self.voxels else {
            for (m, v) in x.iter_mut().enumerate().take(n) {
                if (self.mask >> m) & 1 != 0 {
                    *v = self.sample_at(m, cell);
                }
            }
            return x;
        };
        let k = &cell.corners;
        let c = [vox[k[0]], vox[k[1]], vox[k[2]], vox[k[3]], vox[k[4]], vox[k[5]], vox[k[6]], vox[k[7]]];
        let f = cell.f;
        for (m, xm) in x.iter_mut().enumerate().take(4) {
            *xm = lerp3(std::array::from_fn(|i| c[i][m] as f32), f) * (1.0 / 65535.0);
        }
        let labels = self.vol.label_mask & self.mask;
        if labels != 0 {
            let near = vox[cell.nearest];
            for (m, v) in x.iter_mut().enumerate().take(4) {
                if (labels >> m) & 1 != 0 {
                    *v = near[m] as f32 * (1.0 / 65535.0);
                }
            }
        }
        x
    }

    /// Mirrors `classify` + fusion (shaders/lib/raw_volume.wgsl, fusion.wgsl): (rgb, alpha).
    fn classify(&self, pv: Vec3) -> (Vec3, f32) {
        let x = self.samples(&self.cell(pv));
        let mut transmit = 1.0f32;
        let mut weighted = Vec3::ZERO;
        let mut weight = 0.0f32;
        for (m, &xm) in x.iter().enumerate().take(self.vol.modalities as usize) {
            if (self.mask >> m) & 1 != 0 {
                let c = tf_lookup(&self.tfs.table, m, xm);
                transmit *= 1.0 - c[3];
                weighted += c[3] * Vec3::new(c[0], c[1], c[2]);
                weight += c[3];
            }
        }
        if weight <= 0.0 { (Vec3::ZERO, 0.0) } else { (weighted / weight, 1.0 - transmit) }
    }

    /// Mirrors `classify_gradient` (shaders/lib/raw_volume.wgsl): (rgb, alpha, gradient of
    /// alpha); chain rule per modality (central differences of alpha for labels), product
    /// rule across modalities.
    fn classify_gradient(&self, pv: Vec3) -> (Vec3, f32, Vec3) {
        let table = &self.tfs.table;
        let mut transmit = 1.0f32;
        let mut weighted = Vec3::ZERO;
        let mut weight = 0.0f32;
        let mut grad_transmit = Vec3::ZERO;
        let x = self.samples(&self.cell(pv));
        // The samples at pv ± x, y, z (every visible modality), taken once, on the first
        // modality that needs them.
        let mut around: Option<[[f32; 8]; 6]> = None;
        for m in 0..self.vol.modalities as usize {
            if (self.mask >> m) & 1 == 0 {
                continue;
            }
            let (c, slope) = tf_lookup_slope(table, m, x[m]);
            let is_label = (self.vol.label_mask >> m) & 1 != 0;
            let ga = if is_label || slope != 0.0 {
                let s = around.get_or_insert_with(|| {
                    let at = |o: Vec3| self.samples(&self.cell(pv + o));
                    [at(Vec3::X), at(-Vec3::X), at(Vec3::Y), at(-Vec3::Y), at(Vec3::Z), at(-Vec3::Z)]
                });
                let d = |k: usize| {
                    if is_label {
                        tf_lookup(table, m, s[2 * k][m])[3] - tf_lookup(table, m, s[2 * k + 1][m])[3]
                    } else {
                        s[2 * k][m] - s[2 * k + 1][m]
                    }
                };
                let g = Vec3::new(d(0), d(1), d(2));
                if is_label { g } else { slope * g }
            } else {
                Vec3::ZERO
            };
            grad_transmit = grad_transmit * (1.0 - c[3]) - transmit * ga;
            transmit *= 1.0 - c[3];
            weighted += c[3] * Vec3::new(c[0], c[1], c[2]);
            weight += c[3];
        }
        let grad = -grad_transmit / (2.0 * Vec3::from(self.vol.spacing));
        if weight <= 0.0 { (Vec3::ZERO, 0.0, grad) } else { (weighted / weight, 1.0 - transmit, grad) }
    }

    /// Mirrors `shadow_transmittance` (shaders/lib/raw_volume.wgsl), without skipping.
    fn shadow_transmittance(
        &self,
        p: Vec3,
        dir: Vec3,
        t_max: f32,
        step_voxels: f32,
        clip: &ClipUniform,
    ) -> (f32, u64) {
        let ds_ref = self.vol.ds_ref;
        let (_, far) = clip_segment(p, dir, clip);
        let t_end = far.min(t_max);
        if t_end <= 0.0 {
            return (1.0, 0);
        }
        let (n, ds) = segment_steps(t_end, step_voxels * ds_ref);
        let exponent = ds / ds_ref;
        let dv = dir / Vec3::from(self.vol.spacing);
        let pv0 = self.voxel_of(p);
        let mut trans = 1.0f32;
        let mut samples = 0u64;
        let mut k = 0u32;
        while k < n && trans >= SHADOW_TERMINATION {
            let t = (k as f32 + 0.5) * ds;
            if self.skips(pv0 + dv * t) {
                k += 1;
                continue;
            }
            let a = self.classify(pv0 + dv * t).1;
            samples += 1;
            if a > 0.0 {
                trans *= 1.0 - correct_alpha(a, exponent);
            }
            k += 1;
        }
        (trans, samples)
    }
}

/// One pixel of `standard` or `reference`: colour before the background, transmittance, and
/// its view and shadow samples.
#[derive(Clone, Copy, Debug)]
pub struct Pixel {
    rgb: Vec3,
    trans: f32,
    samples: u64,
    shadow_samples: u64,
}

/// The ray of pixel (x, y) (mirrors the ray loops of `shaders/standard.wgsl` and
/// `shaders/reference.wgsl`). A sample of zero opacity adds nothing, so its gradient is
/// not computed.
pub fn march(field: &Field<'_>, frame: &FrameUniform, reference: bool, x: u32, y: u32) -> Pixel {
    let (origin, dir) = frame.camera_ray(x, y);
    let vol = field.vol;
    let mut px = Pixel { rgb: Vec3::ZERO, trans: 1.0, samples: 0, shadow_samples: 0 };
    let (near, far) = clip_segment(origin, dir, &frame.clip);
    let t0 = near.max(0.0);
    if far <= t0 {
        return px;
    }
    let ds_ref = vol.ds_ref;
    let step_voxels = frame.step_voxels;
    let (n, ds) = segment_steps(far - t0, step_voxels * ds_ref);
    let exponent = ds / ds_ref;
    let dv = dir / Vec3::from(vol.spacing);
    let pv0 = field.voxel_of(origin + dir * t0);
    let gradient_shading = frame.gradient_shading;
    let n_lights = (frame.light_count as usize).min(MAX_LIGHTS);
    let shade_gradient = gradient_shading > 0.0 && (!reference || n_lights > 0);
    let mut k = 0u32;
    while k < n && px.trans >= VIEW_TERMINATION {
        let t = (k as f32 + 0.5) * ds;
        let pv = pv0 + dv * t;
        if field.skips(pv) {
            k += 1;
            continue;
        }
        px.samples += 1;
        let (c, alpha) = field.classify(pv);
        let (c, alpha, grad) =
            if shade_gradient && alpha > 0.0 { field.classify_gradient(pv) } else { (c, alpha, Vec3::ZERO) };
        if alpha > 0.0 {
            let a = correct_alpha(alpha, exponent);
            if reference {
                let mut light = Vec3::splat(frame.ambient);
                if n_lights > 0 {
                    let p = origin + dir * (t0 + t);
                    let mut normal = Vec3::ZERO;
                    let mut w = 0.0;
                    if shade_gradient {
                        w = gradient_weight(grad.length(), alpha, ds_ref, gradient_shading);
                        normal = normal_from_gradient(grad);
                    }
                    for l in &frame.lights[..n_lights] {
                        let (to_light, t_max, radiance) = light_sample(l, p, ds_ref);
                        let (tl, s) =
                            field.shadow_transmittance(p, to_light, t_max, step_voxels, &frame.clip);
                        px.shadow_samples += s;
                        light += radiance * (tl * light_shading(normal, w, to_light, dir, frame.phase_g));
                    }
                }
                px.rgb += (px.trans * a) * c * light;
            } else {
                let mut shade = 1.0;
                if shade_gradient {
                    let w = gradient_weight(grad.length(), alpha, ds_ref, gradient_shading);
                    shade = headlight_shading(normal_from_gradient(grad), w, dir);
                }
                px.rgb += (px.trans * a * shade) * c;
            }
            px.trans *= 1.0 - a;
        }
        k += 1;
    }
    px
}

/// Checks the inputs of a CPU `standard` / `reference` frame: whether it is `reference`, and
/// the scene's transfer functions baked for `volume`.
pub fn raycast_inputs(
    names: &[String],
    labels: &[bool],
    scene: &Scene,
    algorithm: Algorithm,
    width: u32,
    height: u32,
) -> Result<(bool, BakedTransferFunctions)> {
    check_size(width, height)?;
    scene.validate()?;
    let reference = match algorithm {
        Algorithm::Standard => false,
        Algorithm::Reference => true,
        Algorithm::Deferred => return Err(RenderError::NotAvailable { algorithm }),
    };
    let tfs = scene.resolve_transfer_functions(names, labels)?;
    Ok((reference, BakedTransferFunctions::bake(&tfs)))
}

/// The frame of marched `pixels` (row-major) over `frame`'s background.
pub fn raycast_frame(
    pixels: &[Pixel],
    frame: &FrameUniform,
    algorithm: Algorithm,
    lights: u32,
    adapter: &str,
    start: Instant,
) -> Frame {
    let (width, height) = (frame.width, frame.height);
    let bg = Vec3::from(frame.background);
    let mut rgba8 = Vec::with_capacity(pixels.len() * 4);
    let mut linear = Vec::with_capacity(pixels.len() * 4);
    let (mut samples, mut shadow_samples) = (0u64, 0u64);
    for p in pixels {
        let c = p.rgb + p.trans * bg;
        rgba8.extend_from_slice(&srgb8([c.x, c.y, c.z]));
        linear.extend_from_slice(&[c.x, c.y, c.z, 1.0 - p.trans]);
        samples += p.samples;
        shadow_samples += p.shadow_samples;
    }
    Frame {
        width,
        height,
        rgba8,
        linear: Some(linear),
        stats: RenderStats {
            algorithm,
            width,
            height,
            adapter: adapter.into(),
            render_ms: start.elapsed().as_secs_f64() * 1e3,
            samples: samples + shadow_samples,
            view_samples: samples,
            shadow_samples,
            lights,
            volume_gpu_bytes: 0,
            frame_gpu_bytes: 0,
            deferred: None,
        },
    }
}

/// Renders `scene` on the CPU with the math of the GPU `standard` or `reference` pass.
/// The frame holds the linear image too. Meant for tiny sizes (tests, oracles).
pub fn render_cpu(
    volume: &ResampledVolume,
    scene: &Scene,
    algorithm: Algorithm,
    width: u32,
    height: u32,
) -> Result<Frame> {
    let start = Instant::now();
    check_volume(volume)?;
    let names: Vec<String> = volume.channels.iter().map(|c| c.name.clone()).collect();
    let labels: Vec<bool> = volume.channels.iter().map(|c| c.labels).collect();
    let (reference, baked) = raycast_inputs(&names, &labels, scene, algorithm, width, height)?;
    let channels = quantized_channels(volume);
    let vol = VolumeUniform::new(&volume.grid, &labels);
    let mut frame = FrameUniform::new(scene, &volume.grid, width, height);
    frame.visible_mask = baked.visible_mask;
    let field = Field::new(&vol, &channels, &baked);
    let pixels: Vec<Pixel> = (0..width * height)
        .into_par_iter()
        .map(|i| march(&field, &frame, reference, i % width, i / width))
        .collect();
    Ok(raycast_frame(&pixels, &frame, algorithm, scene.lights.len() as u32, "cpu (rayon)", start))
}
