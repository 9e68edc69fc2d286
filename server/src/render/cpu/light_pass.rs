//! The light pass of the CPU deferred renderer: the twin's light-ray loop
//! ([`march_light_ray`](crate::render::deferred::cpu_twin::march_light_ray), the arithmetic
//! of `shaders/deferred_light.wgsl`) laid out for a CPU. The two light volumes are
//! interleaved into one 32-byte texel per voxel (fused RGBA + gradient), so a splat filters
//! both from one trilinear cell (8 fetches instead of 16, no second cell computation);
//! empty space is stepped over brick by brick ([`SkipGrid`]) instead of sample by sample;
//! the visibility queries read the flat [`Visibility`] buffer. The samples that are taken
//! are the twin's, in its order, so the light each pixel gets is the twin's.

use glam::Vec3;
use rayon::prelude::*;

use super::super::clip::clip_segment;
use super::super::cpu_reference::{
    correct_alpha, gradient_weight, lerp3, light_sample, light_shading, normal_from_gradient,
};
use super::super::deferred::cpu_twin::{LightVolumes, RayCounts, light_ray, project_camera};
use super::super::deferred::uniforms::{DFLAG_PAPER_ENTRY, DeferredUniform, LightCamera};
use super::super::uniforms::FrameUniform;
use super::skip::SkipGrid;
use super::visibility::{QueryCache, Visibility};

/// Brick edge of the light field's memory layout (voxels): a 4³ brick of 32-byte texels is
/// 2 KiB, so the 8 corners of a trilinear cell usually lie in one brick, and a light ray
/// walks brick after brick instead of touching four rows (four pages) per sample.
const LAYOUT_BRICK: u32 = 4;

/// The light volumes as the CPU light pass reads them.
pub struct LightField {
    dims: [u32; 3],
    top: Vec3,
    /// Per voxel, in 4³ bricks: fused r, g, b, alpha, then the gradient x, y, z, and a pad
    /// (f16-rounded values, as the GPU's textures hold them).
    texels: Vec<[f32; 8]>,
    /// Per axis and coordinate, its part of a voxel's index in `texels` (the index of voxel
    /// (x, y, z) is `offsets[0][x] + offsets[1][y] + offsets[2][z]`).
    offsets: [Vec<u32>; 3],
    skip: SkipGrid,
}

impl LightField {
    /// Interleaves the twin's light volumes of a volume of `dims` voxels into bricks.
    pub fn new(lv: LightVolumes, dims: [u32; 3]) -> LightField {
        let skip = SkipGrid::new(dims, |i| lv.fused[i][3] > 0.0);
        let b = LAYOUT_BRICK;
        let nb = dims.map(|d| d.div_ceil(b));
        let per_brick = (b * b * b) as usize;
        let offsets = [0usize, 1, 2].map(|a| {
            let (row, local) = match a {
                0 => (per_brick as u32, 1),
                1 => (nb[0] * per_brick as u32, b),
                _ => (nb[0] * nb[1] * per_brick as u32, b * b),
            };
            (0..dims[a]).map(|i| (i / b) * row + (i % b) * local).collect::<Vec<u32>>()
        });
        let slots = (nb[0] * nb[1] * nb[2]) as usize * per_brick;
        let texels: Vec<[f32; 8]> = (0..slots)
            .into_par_iter()
            .map(|s| {
                let (brick, local) = ((s / per_brick) as u32, (s % per_brick) as u32);
                let x = (brick % nb[0]) * b + local % b;
                let y = ((brick / nb[0]) % nb[1]) * b + (local / b) % b;
                let z = (brick / (nb[0] * nb[1])) * b + local / (b * b);
                if x >= dims[0] || y >= dims[1] || z >= dims[2] {
                    return [0.0; 8];
                }
                let v = (x + dims[0] * (y + dims[1] * z)) as usize;
                let (f, g) = (lv.fused[v], lv.gradient[v]);
                [f[0], f[1], f[2], f[3], g[0], g[1], g[2], 0.0]
            })
            .collect();
        let top = Vec3::new((dims[0] - 1) as f32, (dims[1] - 1) as f32, (dims[2] - 1) as f32);
        LightField { dims, top, texels, offsets, skip }
    }

    /// Bytes held.
    pub fn bytes(&self) -> u64 {
        let offsets: usize = self.offsets.iter().map(|o| o.len() * 4).sum();
        (std::mem::size_of_val(self.texels.as_slice()) + offsets) as u64 + self.skip.bytes()
    }

    /// The trilinear cell of `pv` (clamped to the grid, as the hardware filter clamps): the
    /// indices of its 8 corners (bit 0 x, bit 1 y, bit 2 z set = the upper neighbour, which
    /// is the voxel itself at the edge) and the fractional position.
    #[inline(always)]
    fn cell(&self, pv: Vec3) -> ([usize; 8], Vec3) {
        let d = self.dims;
        let p = pv.clamp(Vec3::ZERO, self.top);
        // p ≥ 0, so truncation is the floor.
        let i0 = [(p.x as u32).min(d[0] - 1), (p.y as u32).min(d[1] - 1), (p.z as u32).min(d[2] - 1)];
        let f = p - Vec3::new(i0[0] as f32, i0[1] as f32, i0[2] as f32);
        let o = &self.offsets;
        let at = |a: usize| {
            let i = i0[a] as usize;
            (o[a][i] as usize, o[a][(i + 1).min(d[a] as usize - 1)] as usize)
        };
        let ((x0, x1), (y0, y1), (z0, z1)) = (at(0), at(1), at(2));
        let idx = [
            x0 + y0 + z0,
            x1 + y0 + z0,
            x0 + y1 + z0,
            x1 + y1 + z0,
            x0 + y0 + z1,
            x1 + y0 + z1,
            x0 + y1 + z1,
            x1 + y1 + z1,
        ];
        (idx, f)
    }

    /// The filtered alpha at `pv` (the twin's `classify_light(pv)[3]`: where the twin finds
    /// the cell empty, all 8 corners are 0 and so is their interpolation).
    #[inline]
    fn alpha(&self, pv: Vec3) -> f32 {
        let (idx, f) = self.cell(pv);
        let t = &self.texels;
        let r = [
            t[idx[0]][3],
            t[idx[1]][3],
            t[idx[2]][3],
            t[idx[3]][3],
            t[idx[4]][3],
            t[idx[5]][3],
            t[idx[6]][3],
            t[idx[7]][3],
        ];
        lerp3(r, f)
    }

    /// The filtered texel at `pv`: fused RGBA (the twin's `classify_light`) and gradient (its
    /// `gradient_light`). Where the twin finds the cell empty (all 8 corners alpha 0) the
    /// alpha is 0 here too, and the caller skips the sample on it alone, as the twin does.
    #[inline]
    fn texel(&self, pv: Vec3) -> [f32; 8] {
        let (idx, f) = self.cell(pv);
        let t = &self.texels;
        let v =
            [&t[idx[0]], &t[idx[1]], &t[idx[2]], &t[idx[3]], &t[idx[4]], &t[idx[5]], &t[idx[6]], &t[idx[7]]];
        let mut out = [0.0f32; 8];
        for (m, o) in out.iter_mut().enumerate() {
            *o = lerp3([v[0][m], v[1][m], v[2][m], v[3][m], v[4][m], v[5][m], v[6][m], v[7][m]], f);
        }
        out
    }
}

/// What a light ray needs from the frame.
pub struct RayInputs<'a> {
    pub field: &'a LightField,
    /// Voxel coordinates of world point `p` are `(p - origin) / spacing`.
    pub origin: Vec3,
    pub spacing: Vec3,
    pub ds_ref: f32,
    pub frame: &'a FrameUniform,
    pub deferred: &'a DeferredUniform,
    pub vis: &'a Visibility,
}

/// One light ray of light camera `lc` (light `l`) through texel (tx, ty) over its entry
/// band: the twin's `march_light_ray`, with empty bricks stepped over. Every splat goes to
/// `splat(pixel, linear RGB)`.
pub fn march(
    inputs: &RayInputs<'_>,
    lc: &LightCamera,
    l: usize,
    band: (f32, f32),
    tx: u32,
    ty: u32,
    splat: &mut impl FnMut(usize, Vec3),
) -> RayCounts {
    let RayInputs { field, frame, deferred, vis, ds_ref, .. } = *inputs;
    let mut out = RayCounts::default();
    let light = &frame.lights[l];
    let side = deferred.light_side;
    let (origin, dir, footprint) = light_ray(lc, tx, ty, side);
    let (near, far) = clip_segment(origin, dir, &frame.clip);
    let t_in = near.max(0.0);
    if far <= t_in {
        return out;
    }
    let t_begin = if deferred.flags & DFLAG_PAPER_ENTRY != 0 { band.0.max(t_in) } else { t_in };
    let t_end = band.1.min(far);
    if t_end <= t_begin {
        return out;
    }
    let ds = deferred.light_step;
    let exponent = ds / ds_ref;
    let n = ((t_end - t_begin) / ds).ceil() as u32;
    let dv = dir / inputs.spacing;
    let pv0 = (origin + dir * t_begin - inputs.origin) / inputs.spacing;
    let (width, height) = (frame.width, frame.height);
    let pixel_area = deferred.pixel_area;
    let (v_eps, tl_eps) = (deferred.negligible_visibility, deferred.light_termination);
    let stride = (deferred.attenuation_stride as u32).max(1);
    let jump = SkipGrid::samples_within_reach(dv * ds);
    let mut cache = QueryCache::new();
    let mut tl = 1.0f32;
    let mut k = 0u32;
    while k < n {
        let coarse = stride > 1
            && k.is_multiple_of(stride)
            && k + stride <= n
            && t_begin + (k + stride) as f32 * ds <= band.0;
        // Empty space: every sample whose span starts in k .. k + jump reads alpha 0. Land
        // on a sample the twin takes (see `next_taken`).
        if jump > 0 && field.skip.is_clear(pv0 + dv * (k as f32 * ds)) {
            let next = next_taken(k, jump, stride, coarse, |j| t_begin + j as f32 * ds < band.0);
            if next > k {
                k = next;
                continue;
            }
        }
        let span = if coarse { stride } else { 1 };
        let s = (k as f32 + 0.5 * span as f32) * ds;
        let td = t_begin + s;
        let pv = pv0 + dv * s;
        k += span;
        if td < band.0 {
            out.atten += 1;
            let a = field.alpha(pv);
            if a > 0.0 {
                tl *= 1.0 - correct_alpha(a, exponent * span as f32);
                if tl < tl_eps {
                    out.terminated = 1;
                    break;
                }
            }
            continue;
        }
        out.band += 1;
        let c = field.texel(pv);
        if c[3] <= 0.0 {
            continue;
        }
        let a = correct_alpha(c[3], exponent);
        let x = origin + dir * td;
        if let Some((px, py, depth, area, view_dir)) = project_camera(frame, pixel_area, x) {
            // floor(px) ≥ −1 ⇔ px ≥ −1 and floor(px) < width ⇔ px < width (false for NaN);
            // inside, the floor is −1 below 0 and the truncation above (no libm call).
            if px >= -1.0 && py >= -1.0 && px < width as f32 && py < height as f32 {
                let floor = |v: f32| if v < 0.0 { -1.0 } else { (v as u32) as f32 };
                let (x0, y0) = (floor(px), floor(py));
                let (fx, fy) = (px - x0, py - y0);
                let mut vw = [0.0f32; 4];
                let mut pix = [0usize; 4];
                for q in 0..4 {
                    let (qx, qy) = (x0 + (q & 1) as f32, y0 + (q >> 1) as f32);
                    if qx >= 0.0 && qy >= 0.0 && qx < width as f32 && qy < height as f32 {
                        let w = (if q & 1 != 0 { fx } else { 1.0 - fx })
                            * (if q >> 1 != 0 { fy } else { 1.0 - fy });
                        let p = qy as usize * width as usize + qx as usize;
                        pix[q] = p;
                        if w > 0.0 {
                            vw[q] = w * vis.query_gated_near(p, depth, &mut cache);
                        }
                    }
                }
                if vw.iter().cloned().fold(0.0, f32::max) > v_eps {
                    let (mut normal, mut gw) = (Vec3::ZERO, 0.0);
                    if frame.gradient_shading > 0.0 {
                        let grad = Vec3::new(c[4], c[5], c[6]);
                        gw = gradient_weight(grad.length(), c[3], ds_ref, frame.gradient_shading);
                        normal = normal_from_gradient(grad);
                    }
                    let (to_light, _, radiance) = light_sample(light, x, ds_ref);
                    let phi = light_shading(normal, gw, to_light, view_dir, frame.phase_g);
                    let a_light = if lc.point != 0 { footprint * td * td } else { footprint };
                    let sigma_ds = -(1.0 - c[3]).max(1e-6).ln() * exponent;
                    let tl_mid = tl * (1.0 - a).sqrt();
                    let value =
                        radiance * (tl_mid * phi * sigma_ds * (a_light / area)) * Vec3::new(c[0], c[1], c[2]);
                    for q in 0..4 {
                        if vw[q] > 0.0 {
                            splat(pix[q], value * vw[q]);
                        }
                    }
                    out.splat_count += 1;
                } else {
                    out.negligible += 1;
                }
            }
        }
        tl *= 1.0 - a;
        if tl < tl_eps {
            out.terminated = 1;
            break;
        }
    }
    out
}

/// Where a light ray goes on from sample `k` when the samples whose spans start in
/// `k ..= k + jump` are known to read alpha 0: the furthest of those the twin's sampling
/// also visits, so that the samples taken after it are exactly the twin's. The twin visits
/// every index where it steps finely and the multiples of `stride` where it steps coarsely
/// (only before the nearest depth, `before_band(j)`, and only from a multiple); it never
/// returns to coarse steps once fine ones began at a multiple.
fn next_taken(k: u32, jump: u32, stride: u32, coarse: bool, before_band: impl Fn(u32) -> bool) -> u32 {
    let far = k.saturating_add(jump);
    if stride <= 1 || !before_band(far) {
        // Every index from here to `far` is visited (fine steps), or `far` lies in the band,
        // where the twin steps finely: past its last coarse step, which ends before the band.
        return far;
    }
    if coarse {
        // From a multiple, coarse: the twin visits k + j·stride (and all indices, if it turns
        // fine), so the last multiple within reach.
        return k + (jump / stride) * stride;
    }
    // Fine at k: the twin visits every index up to the next multiple (where it may turn
    // coarse); go no further than that multiple.
    let multiple = (k / stride + 1) * stride;
    far.min(multiple)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The twin's visited sample indices of a ray of `n` samples with the band from index
    /// `band` on (`before_band(j)` ⇔ j < band, the coarse condition `k + stride ≤ band`).
    fn twin_visits(n: u32, stride: u32, band: u32) -> Vec<u32> {
        let mut v = Vec::new();
        let mut k = 0;
        while k < n {
            v.push(k);
            let coarse = stride > 1 && k.is_multiple_of(stride) && k + stride <= n && k + stride <= band;
            k += if coarse { stride } else { 1 };
        }
        v
    }

    #[test]
    fn skipping_lands_on_the_twins_samples() {
        for stride in 1..=4u32 {
            for band in 0..40u32 {
                let visits = twin_visits(40, stride, band);
                for &k in &visits {
                    let coarse =
                        stride > 1 && k.is_multiple_of(stride) && k + stride <= 40 && k + stride <= band;
                    for jump in 0..12u32 {
                        let next = next_taken(k, jump, stride, coarse, |j| j < band);
                        assert!(
                            next >= k && next <= k + jump,
                            "stride {stride} band {band} k {k} jump {jump}"
                        );
                        assert!(
                            next >= 40 || visits.contains(&next),
                            "stride {stride} band {band} k {k} jump {jump}: {next} is not a twin sample"
                        );
                    }
                }
            }
        }
    }
}
