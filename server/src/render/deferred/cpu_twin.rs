//! The CPU twin of the deferred passes (vello-style: every compute stage has a CPU version it
//! is tested against): the approximate visibility function (insertion, merging, query), the
//! pre-classified table, the visibility pass, the entry-point rasterization, the light pass
//! with its estimator, and the resolve — the same arithmetic in the same order as the WGSL in
//! `shaders/deferred_*.wgsl`, on the same structs. Tiny sizes only (no empty-space skipping,
//! one thread per pixel or light ray through rayon).

use glam::Vec3;
use rayon::prelude::*;

use super::super::clip::clip_segment;
use super::super::cpu_reference::{
    correct_alpha, gradient_weight, lerp3, light_sample, light_shading, normal_from_gradient, segment_steps,
    tf_lookup, tf_lookup_slope,
};
use super::super::output::srgb8;
use super::super::scene::{LightClassification, MAX_LIGHTS, Scene};
use super::super::uniforms::{FrameUniform, VIEW_TERMINATION, VolumeUniform, bounds};
use super::super::volume_gpu::BakedTransferFunctions;
use super::super::{Algorithm, Frame, RenderStats, Result, check_size};
use super::uniforms::{DFLAG_PAPER_ENTRY, DeferredUniform, FrameGeometry, LightCamera, NO_HIT, light_side};
use super::{DeferredOptions, VisClassification, check_clustered};
use crate::transform::ClusteredVolume;

// ---------------------------------------------------------------------------------------
// The approximate visibility function.

/// One view ray's visibility function while it is built (mirrors `shaders/lib/avf.wgsl`).
#[derive(Clone, Debug)]
pub struct Avf {
    layers: usize,
    depth: Vec<f32>,
    trans: Vec<f32>,
    /// Interior nodes removed so far.
    pub merges: u32,
}

impl Avf {
    pub fn new(layers: u32) -> Avf {
        let layers = layers.max(2) as usize;
        Avf {
            layers,
            depth: Vec::with_capacity(layers + 1),
            trans: Vec::with_capacity(layers + 1),
            merges: 0,
        }
    }

    pub fn len(&self) -> usize {
        self.depth.len()
    }

    pub fn is_empty(&self) -> bool {
        self.depth.is_empty()
    }

    /// Mirrors `avf_area`.
    fn area(&self, i: usize) -> f32 {
        let (d0, t0) = (self.depth[i - 1], self.trans[i - 1]);
        let twice =
            (self.depth[i] - d0) * (self.trans[i + 1] - t0) - (self.depth[i + 1] - d0) * (self.trans[i] - t0);
        0.5 * twice.abs()
    }

    /// Mirrors `avf_remove_least`: removes the interior node of least area (first on ties).
    fn remove_least(&mut self) {
        let mut best = 1;
        let mut best_area = self.area(1);
        let mut i = 2;
        while i + 1 < self.depth.len() {
            let a = self.area(i);
            if a < best_area {
                best_area = a;
                best = i;
            }
            i += 1;
        }
        self.depth.remove(best);
        self.trans.remove(best);
        self.merges += 1;
    }

    /// Mirrors `avf_push`.
    pub fn push(&mut self, depth: f32, trans: f32) {
        self.depth.push(depth);
        self.trans.push(trans);
        if self.depth.len() > self.layers {
            self.remove_least();
        }
    }

    /// Mirrors `avf_sample`: one classified sample over [start, end] with corrected opacity
    /// `a` and transmittance `trans` before it; returns the new last-node transmittance.
    pub fn sample(&mut self, start: f32, end: f32, trans: f32, a: f32, last_t: f32, threshold: f32) -> f32 {
        let mut lt = last_t;
        if self.depth.is_empty() {
            self.push(start, 1.0);
            lt = 1.0;
        }
        let after = trans * (1.0 - a);
        if lt - after > threshold {
            if self.depth[self.depth.len() - 1] < start {
                self.push(start, trans);
            }
            self.push(end, after);
            lt = after;
        }
        lt
    }

    /// Mirrors `avf_finish`.
    pub fn finish(&mut self, last_hit: f32, trans: f32, last_t: f32) {
        if !self.depth.is_empty() && trans < last_t {
            self.push(last_hit, trans);
        }
    }

    /// The stored form (mirrors `avf_node`): `layers` nodes, the last one repeated; a ray
    /// without hit stores (NO_HIT, 1).
    pub fn nodes(&self) -> Vec<[f32; 2]> {
        (0..self.layers)
            .map(|i| match self.depth.len() {
                0 => [NO_HIT, 1.0],
                n => {
                    let j = i.min(n - 1);
                    [self.depth[j], self.trans[j]]
                }
            })
            .collect()
    }
}

/// Mirrors `avf_query` (shaders/lib/avf_query.wgsl) on one pixel's stored nodes.
pub fn query(nodes: &[[f32; 2]], d: f32) -> f32 {
    let layers = nodes.len();
    if layers == 0 || d <= nodes[0][0] {
        return 1.0;
    }
    let last = nodes[layers - 1];
    if d >= last[0] {
        return last[1];
    }
    let (mut lo, mut hi) = (0usize, layers - 1);
    while hi - lo > 1 {
        let mid = lo + (hi - lo) / 2;
        if nodes[mid][0] <= d {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let (a, b) = (nodes[lo], nodes[hi]);
    let w = (d - a[0]) / (b[0] - a[0]);
    a[1] + (b[1] - a[1]) * w
}

/// Mirrors `avf_query_gated`: v(d) within [first − tol, last + tol] of the pixel's visible
/// segment, 0 outside it and for pixels without a hit.
pub fn query_gated(nodes: &[[f32; 2]], d: f32, tol: f32) -> f32 {
    let (Some(first), Some(last)) = (nodes.first(), nodes.last()) else { return 0.0 };
    if first[0] >= 0.5 * NO_HIT || d < first[0] - tol || d > last[0] + tol {
        return 0.0;
    }
    query(nodes, d)
}

// ---------------------------------------------------------------------------------------
// The clustered field.

/// The clustered volume as the deferred shaders see it: IDs, the u16 table, the baked
/// transfer functions and the fused (pre-classified) table.
pub struct ClusteredField<'a> {
    pub vol: VolumeUniform,
    volume: &'a ClusteredVolume,
    baked: &'a BakedTransferFunctions,
    pub mask: u32,
    labels: u32,
    pub fused: Vec<[f32; 4]>,
    error_strength: f32,
    /// The light volumes, where the light samples are pre-classified.
    pub light_volumes: Option<LightVolumes>,
}

/// Mirrors the light volumes of `shaders/deferred_light_volumes.wgsl`: per voxel the fused
/// RGBA of its cluster and the post-classified gradient of the fused alpha at the voxel
/// centre (world units), both rounded to f16 as the rgba16float textures store them.
pub struct LightVolumes {
    pub fused: Vec<[f32; 4]>,
    pub gradient: Vec<[f32; 3]>,
    /// Per trilinear cell (indexed by its lower corner), whether all its 8 corners have zero
    /// fused alpha: a sample there has alpha exactly 0 and is skipped without filtering
    /// (empty-space skipping that changes no pixel).
    pub empty_cells: Vec<bool>,
}

fn f16_round(x: f32) -> f32 {
    half::f16::from_f32(x).to_f32()
}

impl LightVolumes {
    pub fn new(field: &ClusteredField<'_>) -> LightVolumes {
        let d = field.dims();
        let n = (d[0] * d[1] * d[2]) as usize;
        let (fused, gradient): (Vec<[f32; 4]>, Vec<[f32; 3]>) = (0..n)
            .into_par_iter()
            .map(|v| {
                let v = v as u32;
                let i = [v % d[0], (v / d[0]) % d[1], v / (d[0] * d[1])];
                let c = field.fused[field.id(i)];
                let g = field.gradient_at_voxel(i);
                (c.map(f16_round), g.to_array().map(f16_round))
            })
            .unzip();
        let empty_cells = empty_cells(d, &fused);
        LightVolumes { fused, gradient, empty_cells }
    }

    /// Whether the trilinear cell of `pv` (clamped as [`trilinear_cell`] clamps) is empty.
    fn cell_is_empty(&self, dims: [u32; 3], pv: Vec3) -> bool {
        let top = Vec3::new((dims[0] - 1) as f32, (dims[1] - 1) as f32, (dims[2] - 1) as f32);
        let p = pv.clamp(Vec3::ZERO, top);
        let (x, y, z) = (p.x as u32, p.y as u32, p.z as u32);
        self.empty_cells[(x + dims[0] * (y + dims[1] * z)) as usize]
    }
}

/// Per cell (lower corner v, upper neighbours clamped to the grid), whether all 8 corners
/// have zero alpha.
fn empty_cells(d: [u32; 3], fused: &[[f32; 4]]) -> Vec<bool> {
    let n = (d[0] * d[1] * d[2]) as usize;
    (0..n)
        .into_par_iter()
        .map(|v| {
            let v = v as u32;
            let (x, y, z) = (v % d[0], (v / d[0]) % d[1], v / (d[0] * d[1]));
            let xs = [x, (x + 1).min(d[0] - 1)];
            let ys = [y, (y + 1).min(d[1] - 1)];
            let zs = [z, (z + 1).min(d[2] - 1)];
            zs.iter().all(|&k| {
                ys.iter().all(|&j| xs.iter().all(|&i| fused[(i + d[0] * (j + d[1] * k)) as usize][3] <= 0.0))
            })
        })
        .collect()
}

fn v3(a: [f32; 4]) -> Vec3 {
    Vec3::new(a[0], a[1], a[2])
}

/// Mirrors `fusion_begin/add/end` (shaders/lib/fusion.wgsl): (rgb, alpha).
fn fuse(baked: &BakedTransferFunctions, mask: u32, n: usize, x: impl Fn(usize) -> f32) -> [f32; 4] {
    let mut transmit = 1.0f32;
    let mut weighted = Vec3::ZERO;
    let mut weight = 0.0f32;
    for m in 0..n {
        if (mask >> m) & 1 != 0 {
            let c = tf_lookup(&baked.table, m, x(m));
            transmit *= 1.0 - c[3];
            weighted += c[3] * Vec3::new(c[0], c[1], c[2]);
            weight += c[3];
        }
    }
    if weight <= 0.0 {
        [0.0; 4]
    } else {
        let c = weighted / weight;
        [c.x, c.y, c.z, 1.0 - transmit]
    }
}

/// The pre-classified table (mirrors `shaders/deferred_preclassify.wgsl`): per cluster, its
/// row fused into one RGBA.
pub fn fused_table(volume: &ClusteredVolume, baked: &BakedTransferFunctions, mask: u32) -> Vec<[f32; 4]> {
    let n = volume.table.modalities;
    (0..volume.clusters())
        .into_par_iter()
        .map(|k| {
            let row = volume.table.row(k);
            fuse(baked, mask, n, |m| row[m] as f32 * (1.0 / 65535.0))
        })
        .collect()
}

impl<'a> ClusteredField<'a> {
    pub fn new(volume: &'a ClusteredVolume, baked: &'a BakedTransferFunctions, error_strength: f32) -> Self {
        let labels: Vec<bool> = volume.modalities.iter().map(|m| m.labels).collect();
        let vol = super::clustered_gpu::volume_uniform(&volume.grid, &labels);
        let label_mask = labels.iter().enumerate().fold(0u32, |a, (i, &l)| if l { a | (1 << i) } else { a });
        let mask = baked.visible_mask;
        ClusteredField {
            vol,
            volume,
            baked,
            mask,
            labels: label_mask,
            fused: fused_table(volume, baked, mask),
            error_strength,
            light_volumes: None,
        }
    }

    /// The trilinear interpolation (clamp-to-edge, what the hardware filter computes) of a
    /// per-voxel field at voxel coordinates pv.
    fn filtered<const N: usize>(&self, data: &[[f32; N]], pv: Vec3) -> [f32; N] {
        let d = self.dims();
        let (corner, f) = trilinear_cell(d, pv);
        let at = |c: usize| {
            let i = corner(c);
            data[(i[0] + d[0] * (i[1] + d[1] * i[2])) as usize]
        };
        let v: [[f32; N]; 8] = std::array::from_fn(at);
        std::array::from_fn(|m| lerp3(std::array::from_fn(|c| v[c][m]), f))
    }

    /// Mirrors the light pass's `light_classify`: `classify_pre_filtered` (one filtered fetch
    /// of the fused volume) where the light volumes are made, else `classify_post`.
    pub fn classify_light(&self, pv: Vec3) -> [f32; 4] {
        match &self.light_volumes {
            Some(lv) if lv.cell_is_empty(self.dims(), pv) => [0.0; 4],
            Some(lv) => self.filtered(&lv.fused, pv),
            None => self.classify_post(pv),
        }
    }

    /// Mirrors the light pass's `light_gradient`: `gradient_pre_filtered` or `classify_gradient_post`.
    pub fn gradient_light(&self, pv: Vec3) -> Vec3 {
        match &self.light_volumes {
            Some(lv) => Vec3::from_array(self.filtered(&lv.gradient, pv)),
            None => self.gradient_post(pv),
        }
    }

    pub fn dims(&self) -> [u32; 3] {
        [self.vol.dims[0], self.vol.dims[1], self.vol.dims[2]]
    }

    /// The cluster ID of voxel `i` (x-fastest index).
    pub fn id_at(&self, i: usize) -> usize {
        self.volume.ids.get(i) as usize
    }

    fn id(&self, i: [u32; 3]) -> usize {
        let d = self.dims();
        self.volume.ids.get((i[0] + d[0] * (i[1] + d[1] * i[2])) as usize) as usize
    }

    /// Whether a post-classified sample whose trilinear cell has lower corner `i` (voxel
    /// index, x-fastest) can have opacity: some visible modality's transfer function is above
    /// 0 between the smallest and largest intensity of the cell's corners. Trilinear weights,
    /// error-aware or not, keep every intensity within that range, so `false` means alpha 0.
    pub fn post_cell_occupied(&self, i: usize) -> bool {
        let d = self.dims().map(|v| v as usize);
        let (x, y, z) = (i % d[0], (i / d[0]) % d[1], i / (d[0] * d[1]));
        let next = |v: usize, k: usize| (v + 1).min(d[k] - 1);
        let nm = (self.vol.modalities as usize).min(8);
        let mut lo = [u16::MAX; 8];
        let mut hi = [0u16; 8];
        for zz in [z, next(z, 2)] {
            for yy in [y, next(y, 1)] {
                for xx in [x, next(x, 0)] {
                    let row = self.volume.table.row(self.id_at(xx + d[0] * (yy + d[1] * zz)));
                    for m in 0..nm.min(row.len()) {
                        lo[m] = lo[m].min(row[m]);
                        hi[m] = hi[m].max(row[m]);
                    }
                }
            }
        }
        (0..nm).any(|m| self.mask & (1 << m) != 0 && self.baked.max_alpha(m, lo[m], hi[m]) > 0.0)
    }

    fn row(&self, i: [u32; 3]) -> [f32; 8] {
        let r = self.volume.table.row(self.id(i));
        std::array::from_fn(|m| r.get(m).map_or(0.0, |&v| v as f32))
    }

    fn voxel_error(&self, i: [u32; 3]) -> f32 {
        match &self.volume.error {
            Some(e) => {
                let d = self.dims();
                e.data[(i[0] + d[0] * (i[1] + d[1] * i[2])) as usize] as f32 * (e.scale / 255.0)
            }
            None => 0.0,
        }
    }

    pub fn voxel_of(&self, p: Vec3) -> Vec3 {
        (p - v3(self.vol.origin)) / Vec3::from(self.vol.spacing)
    }

    fn nearest_index(&self, pv: Vec3) -> [u32; 3] {
        let d = self.dims();
        let top = Vec3::new((d[0] - 1) as f32, (d[1] - 1) as f32, (d[2] - 1) as f32);
        let p = pv.clamp(Vec3::ZERO, top);
        [
            // p + 0.5 > 0 (clamped), so truncation is the floor (and no libm call).
            ((p.x + 0.5) as u32).min(d[0] - 1),
            ((p.y + 0.5) as u32).min(d[1] - 1),
            ((p.z + 0.5) as u32).min(d[2] - 1),
        ]
    }

    /// Mirrors `post_intensities` (shaders/lib/clustered.wgsl).
    pub fn post_intensities(&self, pv: Vec3) -> [f32; 8] {
        let (corner, f) = trilinear_cell(self.dims(), pv);
        let rows: [[f32; 8]; 8] = std::array::from_fn(|c| self.row(corner(c)));
        let error_aware = self.error_strength > 0.0 && self.volume.error.is_some();
        let mut x = [0.0f32; 8];
        if error_aware {
            let mut sum = 0.0f32;
            let mut acc = [0.0f32; 8];
            for (c, row) in rows.iter().enumerate() {
                let wx = if c & 1 != 0 { f.x } else { 1.0 - f.x };
                let wy = if c & 2 != 0 { f.y } else { 1.0 - f.y };
                let wz = if c & 4 != 0 { f.z } else { 1.0 - f.z };
                let w = wx * wy * wz * (1.0 - self.error_strength * self.voxel_error(corner(c))).max(0.0);
                sum += w;
                for m in 0..8 {
                    acc[m] += w * row[m];
                }
            }
            for m in 0..8 {
                x[m] = if sum > 0.0 { acc[m] / sum } else { rows[0][m] };
            }
        } else {
            for (m, x) in x.iter_mut().enumerate() {
                *x = lerp3(std::array::from_fn(|c| rows[c][m]), f);
            }
        }
        for v in x.iter_mut() {
            *v *= 1.0 / 65535.0;
        }
        if self.labels & self.mask != 0 {
            let near = self.row(self.nearest_index(pv));
            for (m, v) in x.iter_mut().enumerate() {
                if (self.labels >> m) & 1 != 0 {
                    *v = near[m] * (1.0 / 65535.0);
                }
            }
        }
        x
    }

    /// Mirrors `classify_post`.
    pub fn classify_post(&self, pv: Vec3) -> [f32; 4] {
        let x = self.post_intensities(pv);
        fuse(self.baked, self.mask, self.vol.modalities as usize, |m| x[m])
    }

    /// The cluster intensities of every voxel (x-fastest), four modalities interleaved as
    /// the table holds them (u16), for [`ClusteredField::classify_post_from`]: post-classified
    /// samples without the ID indirection and with four lanes instead of eight. `None` where
    /// that path does not apply (more than four modalities, a visible label modality,
    /// error-aware weights); then `classify_post` it is.
    pub fn post_voxels(&self) -> Option<Vec<[u16; 4]>> {
        let n = self.vol.modalities as usize;
        if n > 4 || self.labels & self.mask != 0 || (self.error_strength > 0.0 && self.volume.error.is_some())
        {
            return None;
        }
        let d = self.dims();
        let count = d[0] as usize * d[1] as usize * d[2] as usize;
        Some(
            (0..count)
                .into_par_iter()
                .map(|i| {
                    let row = self.volume.table.row(self.id_at(i));
                    std::array::from_fn(|m| row.get(m).copied().unwrap_or(0))
                })
                .collect(),
        )
    }

    /// `classify_post` from [`ClusteredField::post_voxels`], bit for bit: the same cell, the
    /// same lerps per modality, the same fusion.
    #[inline]
    pub fn classify_post_from(&self, voxels: &[[u16; 4]], pv: Vec3) -> [f32; 4] {
        let d = self.dims();
        let (corner, f) = trilinear_cell(d, pv);
        let at = |c: usize| {
            let i = corner(c);
            voxels[(i[0] + d[0] * (i[1] + d[1] * i[2])) as usize]
        };
        let rows: [[u16; 4]; 8] = std::array::from_fn(at);
        let mut x = [0.0f32; 4];
        for (m, x) in x.iter_mut().enumerate() {
            *x = lerp3(std::array::from_fn(|c| rows[c][m] as f32), f) * (1.0 / 65535.0);
        }
        fuse(self.baked, self.mask, self.vol.modalities as usize, |m| x[m])
    }

    /// Mirrors `classify_pre`.
    pub fn classify_pre(&self, pv: Vec3) -> [f32; 4] {
        self.fused[self.id(self.nearest_index(pv))]
    }

    /// Mirrors `classify_gradient_post`: the gradient of the fused alpha (chain rule per
    /// modality, alpha differences for labels, product rule across modalities).
    pub fn gradient_post(&self, pv: Vec3) -> Vec3 {
        self.gradient_with(pv, |p| self.post_intensities(p))
    }

    /// `gradient_post` at the centre of voxel `i`, as the light volumes take it. There every
    /// trilinear weight but the voxel's own is 0, so `post_intensities` is the voxel's row
    /// (and its ±1 neighbours', clamped at the edge) scaled, bit for bit: 7 rows instead of
    /// 56. Not with error-aware weights (their normalization rounds), where it falls back.
    pub fn gradient_at_voxel(&self, i: [u32; 3]) -> Vec3 {
        let pv = Vec3::new(i[0] as f32, i[1] as f32, i[2] as f32);
        if self.error_strength > 0.0 && self.volume.error.is_some() {
            return self.gradient_post(pv);
        }
        let d = self.dims();
        let top = Vec3::new((d[0] - 1) as f32, (d[1] - 1) as f32, (d[2] - 1) as f32);
        self.gradient_with(pv, |p| {
            let p = p.clamp(Vec3::ZERO, top);
            let mut x = self.row([p.x as u32, p.y as u32, p.z as u32]);
            for v in x.iter_mut() {
                *v *= 1.0 / 65535.0;
            }
            x
        })
    }

    /// The gradient of the fused alpha from the intensities `at(p)` at pv and its ±1
    /// neighbours along each axis.
    fn gradient_with(&self, pv: Vec3, at: impl Fn(Vec3) -> [f32; 8]) -> Vec3 {
        let table = &self.baked.table;
        let n = self.vol.modalities as usize;
        let x = at(pv);
        let visible = |m: usize| (self.mask >> m) & 1 != 0;
        let label = |m: usize| (self.labels >> m) & 1 != 0;
        let need = (0..n).any(|m| visible(m) && (label(m) || tf_lookup_slope(table, m, x[m]).1 != 0.0));
        let around = |o: Vec3| if need { (at(pv + o), at(pv - o)) } else { (x, x) };
        let (px, mx) = around(Vec3::X);
        let (py, my) = around(Vec3::Y);
        let (pz, mz) = around(Vec3::Z);
        let mut transmit = 1.0f32;
        let mut grad_transmit = Vec3::ZERO;
        for m in 0..n {
            if !visible(m) {
                continue;
            }
            let (c, slope) = tf_lookup_slope(table, m, x[m]);
            let ga = if label(m) {
                let a = |v: &[f32; 8]| tf_lookup(table, m, v[m])[3];
                Vec3::new(a(&px) - a(&mx), a(&py) - a(&my), a(&pz) - a(&mz))
            } else if slope != 0.0 {
                slope * Vec3::new(px[m] - mx[m], py[m] - my[m], pz[m] - mz[m])
            } else {
                Vec3::ZERO
            };
            grad_transmit = grad_transmit * (1.0 - c[3]) - transmit * ga;
            transmit *= 1.0 - c[3];
        }
        -grad_transmit / (2.0 * Vec3::from(self.vol.spacing))
    }
}

// ---------------------------------------------------------------------------------------
// Projections (mirrors shaders/lib/deferred_common.wgsl).

/// Mirrors `project_camera`: (pixel x, pixel y, depth, pixel cross-section, view direction).
#[inline(always)]
pub fn project_camera(frame: &FrameUniform, pixel_area: f32, x: Vec3) -> Option<(f32, f32, f32, f32, Vec3)> {
    let (eye, fwd, right, up) =
        (Vec3::from(frame.eye), Vec3::from(frame.forward), Vec3::from(frame.right), Vec3::from(frame.up));
    let v = x - eye;
    let z = v.dot(fwd);
    let (sx, sy, depth, area, dir);
    if frame.perspective != 0 {
        if z <= 1e-6 {
            return None;
        }
        let d = v.length();
        sx = v.dot(right) / (z * frame.half_width);
        sy = v.dot(up) / (z * frame.half_height);
        let c = z / d;
        depth = d;
        area = d * d * pixel_area * c * c * c;
        dir = v / d;
    } else {
        sx = v.dot(right) / frame.half_width;
        sy = v.dot(up) / frame.half_height;
        depth = z;
        area = pixel_area;
        dir = fwd;
    }
    let (w, h) = (frame.width as f32, frame.height as f32);
    Some(((sx + 1.0) * 0.5 * w - 0.5, (1.0 - sy) * 0.5 * h - 0.5, depth, area, dir))
}

/// Mirrors `light_ray`: (origin, direction, footprint).
#[inline]
pub fn light_ray(lc: &LightCamera, tx: u32, ty: u32, side: u32) -> (Vec3, Vec3, f32) {
    let sx = ((tx as f32 + 0.5) / side as f32) * 2.0 - 1.0;
    let sy = 1.0 - ((ty as f32 + 0.5) / side as f32) * 2.0;
    let h = lc.half_extent;
    let offset = Vec3::from(lc.right) * (sx * h) + Vec3::from(lc.up) * (sy * h);
    if lc.point != 0 {
        let dir = (Vec3::from(lc.forward) + offset).normalize();
        let c = dir.dot(Vec3::from(lc.forward));
        (Vec3::from(lc.origin), dir, lc.texel_footprint * c * c * c)
    } else {
        (Vec3::from(lc.origin) + offset, Vec3::from(lc.forward), lc.texel_footprint)
    }
}

/// Mirrors `project_light`: (texel x, texel y, light depth), `None` behind a point light.
pub fn project_light(lc: &LightCamera, side: u32, x: Vec3) -> Option<(f32, f32, f32)> {
    let v = x - Vec3::from(lc.origin);
    let z = v.dot(Vec3::from(lc.forward));
    let h = lc.half_extent;
    let (sx, sy, depth);
    if lc.point != 0 {
        if z <= 1e-6 {
            return None;
        }
        sx = v.dot(Vec3::from(lc.right)) / (z * h);
        sy = v.dot(Vec3::from(lc.up)) / (z * h);
        depth = v.length();
    } else {
        sx = v.dot(Vec3::from(lc.right)) / h;
        sy = v.dot(Vec3::from(lc.up)) / h;
        depth = z;
    }
    let s = side as f32;
    Some(((sx + 1.0) * 0.5 * s - 0.5, (1.0 - sy) * 0.5 * s - 0.5, depth))
}

/// Mirrors `ordered_from_f32`.
pub fn ordered_from_f32(f: f32) -> u32 {
    let b = f.to_bits();
    if b & 0x8000_0000 != 0 { !b } else { b | 0x8000_0000 }
}

/// Mirrors `f32_from_ordered`.
pub fn f32_from_ordered(u: u32) -> f32 {
    if u & 0x8000_0000 != 0 { f32::from_bits(u & 0x7fff_ffff) } else { f32::from_bits(!u) }
}

// ---------------------------------------------------------------------------------------
// The passes.

/// What the visibility pass computed for one pixel.
#[derive(Clone, Debug)]
pub struct PixelVisibility {
    /// The stored nodes (`layers` of them).
    pub nodes: Vec<[f32; 2]>,
    /// Base colour (rgb, coverage).
    pub base: [f32; 4],
    /// Interior nodes merged away.
    pub merges: u32,
    /// Samples classified.
    pub samples: u32,
}

/// The visibility pass of one pixel (mirrors `shaders/deferred_visibility.wgsl`, without
/// empty-space skipping): stored nodes, base colour (rgb, coverage), samples, merges.
pub fn visibility(
    field: &ClusteredField<'_>,
    frame: &FrameUniform,
    layers: u32,
    threshold: f32,
    classification: VisClassification,
    x: u32,
    y: u32,
) -> PixelVisibility {
    let (origin, dir) = frame.camera_ray(x, y);
    let vol = &field.vol;
    let mut avf = Avf::new(layers);
    let (mut rgb, mut trans, mut last_t, mut last_hit) = (Vec3::ZERO, 1.0f32, 1.0f32, 0.0f32);
    let mut samples = 0u32;
    let (near, far) = clip_segment(origin, dir, &frame.clip);
    let t0 = near.max(0.0);
    if far > t0 {
        let ds_ref = vol.ds_ref;
        let (n, ds) = segment_steps(far - t0, frame.step_voxels * ds_ref);
        let exponent = ds / ds_ref;
        let dv = dir / Vec3::from(vol.spacing);
        let pv0 = field.voxel_of(origin + dir * t0);
        let mut k = 0u32;
        while k < n && trans >= VIEW_TERMINATION {
            let t = (k as f32 + 0.5) * ds;
            let pv = pv0 + dv * t;
            let s = match classification {
                VisClassification::Pre => field.classify_pre(pv),
                VisClassification::Post => field.classify_post(pv),
            };
            samples += 1;
            if s[3] > 0.0 {
                let a = correct_alpha(s[3], exponent);
                let start = t0 + k as f32 * ds;
                let end = t0 + (k + 1) as f32 * ds;
                last_t = avf.sample(start, end, trans, a, last_t, threshold);
                rgb += (trans * a) * Vec3::new(s[0], s[1], s[2]);
                trans *= 1.0 - a;
                last_hit = end;
            }
            k += 1;
        }
    }
    avf.finish(last_hit, trans, last_t);
    let bg = Vec3::from(frame.background);
    let c = frame.ambient * rgb + trans * bg;
    PixelVisibility { nodes: avf.nodes(), base: [c.x, c.y, c.z, 1.0 - trans], merges: avf.merges, samples }
}

/// The entry-point image of one light (mirrors `shaders/deferred_entry.wgsl`): per texel,
/// (inverted ordered nearest, ordered farthest), 0 = untouched.
pub fn rasterize_entry(
    frame: &FrameUniform,
    nodes: &[Vec<[f32; 2]>],
    lc: &LightCamera,
    geometry: &FrameGeometry,
) -> Vec<[u32; 2]> {
    let side = geometry.side;
    let mut img = vec![[0u32; 2]; (side * side) as usize];
    for (idx, n) in nodes.iter().enumerate() {
        rasterize_pixel(frame, n, idx, lc, geometry, &mut img);
    }
    img
}

/// The entry-point writes of pixel `idx` (its stored nodes `n`) into `img`: a max per texel,
/// so pixels may be rasterized in any order or into separate images merged by max.
/// Returns the texel writes.
pub fn rasterize_pixel(
    frame: &FrameUniform,
    n: &[[f32; 2]],
    idx: usize,
    lc: &LightCamera,
    geometry: &FrameGeometry,
    img: &mut [[u32; 2]],
) -> u32 {
    let side = geometry.side;
    let width = frame.width;
    let first = n[0][0];
    if first >= 0.5 * NO_HIT {
        return 0;
    }
    let last = n[n.len() - 1][0];
    let (origin, dir) = frame.camera_ray(idx as u32 % width, idx as u32 / width);
    let p0 = origin + dir * (first - geometry.view_pad).max(0.0);
    let p1 = origin + dir * (last + geometry.view_pad);
    let (q0, q1) = (project_light(lc, side, p0), project_light(lc, side, p1));
    let steps = match (q0, q1) {
        (Some(a), Some(b)) => ((b.0 - a.0).abs().max((b.1 - a.1).abs())).ceil().min(2.0 * side as f32),
        _ => side as f32,
    };
    let n = steps as u32 + 1;
    let mut writes = 0;
    for s in 0..n {
        let f = if n == 1 { 0.0 } else { s as f32 / (n - 1) as f32 };
        let Some(q) = project_light(lc, side, p0.lerp(p1, f)) else { continue };
        let (tx, ty) = ((q.0 + 0.5).floor(), (q.1 + 0.5).floor());
        if tx < 0.0 || ty < 0.0 || tx >= side as f32 || ty >= side as f32 {
            continue;
        }
        let t = (ty as u32 * side + tx as u32) as usize;
        img[t][0] = img[t][0].max(!ordered_from_f32(q.2 - geometry.depth_pad));
        img[t][1] = img[t][1].max(ordered_from_f32(q.2 + geometry.depth_pad));
        writes += 1;
    }
    writes
}

/// Mirrors `entry_band` (shaders/deferred_light.wgsl): (near, far) or `None` = no ray.
pub fn entry_band(img: &[[u32; 2]], side: u32, tx: u32, ty: u32, r: u32) -> Option<(f32, f32)> {
    let (mut near_inv, mut far) = (0u32, 0u32);
    let (x0, y0) = (tx.saturating_sub(r), ty.saturating_sub(r));
    let (x1, y1) = ((tx + r).min(side - 1), (ty + r).min(side - 1));
    for y in y0..=y1 {
        for x in x0..=x1 {
            let e = img[(y * side + x) as usize];
            near_inv = near_inv.max(e[0]);
            far = far.max(e[1]);
        }
    }
    (far != 0).then(|| (f32_from_ordered(!near_inv), f32_from_ordered(far)))
}

/// The trilinear cell of voxel coordinates `pv` in a grid of `dims`, clamped to the edge
/// (what the hardware filter does): corner `c` (bit 0 x, bit 1 y, bit 2 z set = the upper
/// neighbour) and the fractional position in the cell.
fn trilinear_cell(dims: [u32; 3], pv: Vec3) -> (impl Fn(usize) -> [u32; 3], Vec3) {
    let top = [dims[0] - 1, dims[1] - 1, dims[2] - 1];
    let p = pv.clamp(Vec3::ZERO, Vec3::new(top[0] as f32, top[1] as f32, top[2] as f32));
    let i0 = [
        // p ≥ 0 (clamped), so truncation is the floor.
        (p.x as u32).min(top[0]),
        (p.y as u32).min(top[1]),
        (p.z as u32).min(top[2]),
    ];
    let i1 = [(i0[0] + 1).min(top[0]), (i0[1] + 1).min(top[1]), (i0[2] + 1).min(top[2])];
    let f = p - Vec3::new(i0[0] as f32, i0[1] as f32, i0[2] as f32);
    let corner = move |c: usize| {
        [
            if c & 1 != 0 { i1[0] } else { i0[0] },
            if c & 2 != 0 { i1[1] } else { i0[1] },
            if c & 4 != 0 { i1[2] } else { i0[2] },
        ]
    };
    (corner, f)
}

/// The sample counts of one light ray (or, summed, of a light pass).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RayCounts {
    pub atten: u64,
    pub band: u64,
    pub splat_count: u64,
    pub negligible: u64,
    /// 1 where the ray stopped at the termination threshold.
    pub terminated: u64,
}

impl std::ops::AddAssign for RayCounts {
    fn add_assign(&mut self, o: RayCounts) {
        self.atten += o.atten;
        self.band += o.band;
        self.splat_count += o.splat_count;
        self.negligible += o.negligible;
        self.terminated += o.terminated;
    }
}

/// What one light ray adds: (pixel, linear RGB) splats, and its sample counts.
#[derive(Default)]
struct RayOutput {
    splats: Vec<(usize, Vec3)>,
    counts: RayCounts,
}

#[allow(clippy::too_many_arguments)]
fn light_ray_contributions(
    field: &ClusteredField<'_>,
    frame: &FrameUniform,
    deferred: &DeferredUniform,
    cams: &[LightCamera],
    nodes: &[Vec<[f32; 2]>],
    l: usize,
    band: (f32, f32),
    tx: u32,
    ty: u32,
) -> RayOutput {
    let mut splats = Vec::new();
    let counts = march_light_ray(field, frame, deferred, cams, nodes, l, band, tx, ty, &mut |p, v| {
        splats.push((p, v))
    });
    RayOutput { splats, counts }
}

/// The stored visibility nodes of each pixel, as the light rays read them (a list per pixel
/// here, one flat buffer in the CPU backend).
pub trait PixelNodes {
    /// The nodes of pixel `p`.
    fn pixel_nodes(&self, p: usize) -> &[[f32; 2]];
}

impl PixelNodes for [Vec<[f32; 2]>] {
    fn pixel_nodes(&self, p: usize) -> &[[f32; 2]] {
        &self[p]
    }
}

/// One light ray of light `l` through texel (tx, ty) over its entry band (mirrors the ray
/// loop of `shaders/deferred_light.wgsl`): every splat goes to `splat(pixel, linear RGB)`.
#[allow(clippy::too_many_arguments)]
pub fn march_light_ray<N: PixelNodes + ?Sized>(
    field: &ClusteredField<'_>,
    frame: &FrameUniform,
    deferred: &DeferredUniform,
    cams: &[LightCamera],
    nodes: &N,
    l: usize,
    band: (f32, f32),
    tx: u32,
    ty: u32,
    splat: &mut impl FnMut(usize, Vec3),
) -> RayCounts {
    let mut out = RayCounts::default();
    let lc = &cams[l];
    let light = &frame.lights[l];
    let side = deferred.light_side;
    let (origin, dir, footprint) = light_ray(lc, tx, ty, side);
    let vol = &field.vol;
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
    let ds_ref = vol.ds_ref;
    let ds = deferred.light_step;
    let exponent = ds / ds_ref;
    let n = ((t_end - t_begin) / ds).ceil() as u32;
    let dv = dir / Vec3::from(vol.spacing);
    let pv0 = field.voxel_of(origin + dir * t_begin);
    let (width, height) = (frame.width, frame.height);
    let pixel_area = deferred.pixel_area;
    let (v_eps, tl_eps) = (deferred.negligible_visibility, deferred.light_termination);
    // Before the nearest depth, `stride` samples at a time (as the light pass takes them).
    let stride = (deferred.attenuation_stride as u32).max(1);
    let mut tl = 1.0f32;
    let mut k = 0u32;
    while k < n {
        let coarse = stride > 1
            && k.is_multiple_of(stride)
            && k + stride <= n
            && t_begin + (k + stride) as f32 * ds <= band.0;
        let span = if coarse { stride } else { 1 };
        let s = (k as f32 + 0.5 * span as f32) * ds;
        let td = t_begin + s;
        let pv = pv0 + dv * s;
        k += span;
        if td < band.0 {
            out.atten += 1;
            let a = field.classify_light(pv)[3];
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
        let c = field.classify_light(pv);
        if c[3] <= 0.0 {
            continue;
        }
        let a = correct_alpha(c[3], exponent);
        let x = origin + dir * td;
        if let Some((px, py, depth, area, view_dir)) = project_camera(frame, pixel_area, x) {
            let (x0, y0) = (px.floor(), py.floor());
            if x0 >= -1.0 && y0 >= -1.0 && x0 < width as f32 && y0 < height as f32 {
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
                            vw[q] = w * query_gated(nodes.pixel_nodes(p), depth, deferred.splat_gate);
                        }
                    }
                }
                if vw.iter().cloned().fold(0.0, f32::max) > v_eps {
                    let (mut normal, mut gw) = (Vec3::ZERO, 0.0);
                    if frame.gradient_shading > 0.0 {
                        let grad = field.gradient_light(pv);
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

/// Counts of a CPU deferred frame.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TwinCounts {
    pub visibility_samples: u64,
    pub rays_cast: u64,
    pub rays_skipped: u64,
    pub attenuation_samples: u64,
    pub band_samples: u64,
    pub splats: u64,
    pub negligible: u64,
}

/// Everything the CPU twin computed for one frame.
pub struct TwinFrame {
    pub frame: Frame,
    /// Per pixel, the stored visibility nodes.
    pub nodes: Vec<Vec<[f32; 2]>>,
    /// Per light, the entry-point image.
    pub entry: Vec<Vec<[u32; 2]>>,
    /// Linear light RGB per pixel (before adding the base colour).
    pub lights: Vec<[f32; 3]>,
    pub counts: TwinCounts,
}

/// The per-frame numbers of a deferred frame on the CPU: the frame and deferred uniforms,
/// the light cameras and geometry, the visibility layers.
pub struct DeferredSetup {
    pub frame: FrameUniform,
    pub deferred: DeferredUniform,
    pub geometry: FrameGeometry,
    pub cams: Vec<LightCamera>,
    pub layers: u32,
}

impl DeferredSetup {
    /// The uniforms of `scene` over `volume` at `width` × `height`, for the visible
    /// modalities `mask` (what the GPU path writes before its passes).
    pub fn new(
        volume: &ClusteredVolume,
        scene: &Scene,
        width: u32,
        height: u32,
        options: &DeferredOptions,
        mask: u32,
    ) -> DeferredSetup {
        let mut frame = FrameUniform::new(scene, &volume.grid, width, height);
        frame.visible_mask = mask;
        let layers = scene.quality.layers;
        let (_, _, centre, radius) = bounds(&volume.grid);
        let side = light_side(&frame, centre, radius, scene.quality.light_oversampling);
        let (geometry, cams) = FrameGeometry::new(
            &frame,
            &volume.grid,
            side,
            scene.quality.step_voxels,
            options.light_step_factor,
        );
        let deferred =
            super::deferred_uniform(&frame, scene, options, &geometry, &cams, layers, false, false, 1);
        DeferredSetup { frame, deferred, geometry, cams, layers }
    }
}

/// Checks the inputs of a CPU deferred frame and bakes the scene's transfer functions for
/// `volume`.
pub fn bake_for(
    volume: &ClusteredVolume,
    scene: &Scene,
    width: u32,
    height: u32,
) -> Result<BakedTransferFunctions> {
    check_size(width, height)?;
    scene.validate()?;
    check_clustered(volume)?;
    let names: Vec<String> = volume.modalities.iter().map(|m| m.name.clone()).collect();
    let labels: Vec<bool> = volume.modalities.iter().map(|m| m.labels).collect();
    let tfs = scene.resolve_transfer_functions(&names, &labels)?;
    Ok(BakedTransferFunctions::bake(&tfs))
}

/// The resolve of one pixel (mirrors `shaders/deferred_resolve.wgsl`): base colour plus the
/// accumulated light; (sRGB8, linear RGB + coverage).
pub fn resolve(base: [f32; 4], light: [f32; 3]) -> ([u8; 4], [f32; 4]) {
    let c = [base[0] + light[0], base[1] + light[1], base[2] + light[2]];
    (srgb8(c), [c[0], c[1], c[2], base[3]])
}

/// Renders `scene` on the CPU with the deferred method and the numbers of the GPU passes
/// (float accumulation, summed in a fixed order). Tiny sizes only.
pub fn render_deferred_cpu(
    volume: &ClusteredVolume,
    scene: &Scene,
    width: u32,
    height: u32,
    options: &DeferredOptions,
) -> Result<TwinFrame> {
    let start = std::time::Instant::now();
    let baked = bake_for(volume, scene, width, height)?;
    let mut field = ClusteredField::new(volume, &baked, options.error_aware_strength);
    if scene.quality.light_classification == LightClassification::Pre && !scene.lights.is_empty() {
        field.light_volumes = Some(LightVolumes::new(&field));
    }
    let DeferredSetup { frame, deferred, geometry, cams, layers } =
        DeferredSetup::new(volume, scene, width, height, options, field.mask);
    let pixels = (width * height) as usize;
    let vis: Vec<PixelVisibility> = (0..pixels)
        .into_par_iter()
        .map(|i| {
            visibility(
                &field,
                &frame,
                layers,
                options.node_threshold,
                scene.quality.vis_classification,
                i as u32 % width,
                i as u32 / width,
            )
        })
        .collect();
    let nodes: Vec<Vec<[f32; 2]>> = vis.iter().map(|v| v.nodes.clone()).collect();
    let side = geometry.side;
    let mut lights = vec![[0.0f32; 3]; pixels];
    let mut entry = Vec::new();
    let mut counts = TwinCounts::default();
    for (l, lc) in cams.iter().enumerate().take(MAX_LIGHTS) {
        let img = rasterize_entry(&frame, &nodes, lc, &geometry);
        let rays: Vec<Option<RayOutput>> = (0..side * side)
            .into_par_iter()
            .map(|t| {
                let (tx, ty) = (t % side, t / side);
                entry_band(&img, side, tx, ty, geometry.dilation).map(|band| {
                    light_ray_contributions(&field, &frame, &deferred, &cams, &nodes, l, band, tx, ty)
                })
            })
            .collect();
        for r in rays {
            match r {
                None => counts.rays_skipped += 1,
                Some(r) => {
                    counts.rays_cast += 1;
                    counts.attenuation_samples += r.counts.atten;
                    counts.band_samples += r.counts.band;
                    counts.splats += r.counts.splat_count;
                    counts.negligible += r.counts.negligible;
                    for (p, v) in r.splats {
                        for c in 0..3 {
                            lights[p][c] += v[c];
                        }
                    }
                }
            }
        }
        entry.push(img);
    }
    counts.visibility_samples = vis.iter().map(|v| v.samples as u64).sum();
    let mut rgba8 = Vec::with_capacity(pixels * 4);
    let mut linear = Vec::with_capacity(pixels * 4);
    for (i, v) in vis.iter().enumerate() {
        let (srgb, lin) = resolve(v.base, lights[i]);
        rgba8.extend_from_slice(&srgb);
        linear.extend_from_slice(&lin);
    }
    let frame_out = Frame {
        width,
        height,
        rgba8,
        linear: Some(linear),
        stats: RenderStats {
            algorithm: Algorithm::Deferred,
            width,
            height,
            adapter: "cpu (rayon)".into(),
            render_ms: start.elapsed().as_secs_f64() * 1e3,
            samples: counts.attenuation_samples + counts.band_samples,
            view_samples: 0,
            shadow_samples: counts.attenuation_samples + counts.band_samples,
            lights: scene.lights.len() as u32,
            volume_gpu_bytes: 0,
            frame_gpu_bytes: 0,
            deferred: None,
        },
    };
    Ok(TwinFrame { frame: frame_out, nodes, entry, lights, counts })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The CPU backend's post-classified samples from the voxels' intensities are the twin's,
    /// bit for bit, and the cells the post skip grid calls empty read opacity 0.
    #[test]
    fn post_samples_from_the_voxels_are_the_twins() {
        use crate::render::test_scenes::mini_phantom;
        use crate::transform::{self, ClusterTarget, NoProgress, TransformOptions};
        let v = mini_phantom(12);
        let opts = TransformOptions { target: ClusterTarget::Clusters(64), ..Default::default() };
        let cv = transform::transform(&v, &opts, &NoProgress).expect("transform").0;
        let baked = bake_for(&cv, &Scene::default(), 8, 8).expect("bake");
        let field = ClusteredField::new(&cv, &baked, 0.0);
        let voxels = field.post_voxels().expect("three modalities, no labels");
        let d = field.dims();
        let mut seed = 11u64;
        let mut next = || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (seed >> 40) as f32 / (1u64 << 24) as f32
        };
        let (mut opaque, mut empty_cells) = (0, 0);
        for _ in 0..5000 {
            // Inside, on and a little outside the grid (clamped as the GPU does).
            let pv = Vec3::new(next(), next(), next())
                * Vec3::new(d[0] as f32 + 1.0, d[1] as f32 + 1.0, d[2] as f32 + 1.0)
                - Vec3::splat(0.5);
            let (a, b) = (field.classify_post_from(&voxels, pv), field.classify_post(pv));
            assert_eq!(a.map(f32::to_bits), b.map(f32::to_bits), "{pv}");
            opaque += (b[3] > 0.0) as u32;
            let top = Vec3::new((d[0] - 1) as f32, (d[1] - 1) as f32, (d[2] - 1) as f32);
            let p = pv.clamp(Vec3::ZERO, top);
            let i = p.x as usize + d[0] as usize * (p.y as usize + d[1] as usize * p.z as usize);
            if !field.post_cell_occupied(i) {
                empty_cells += 1;
                assert_eq!(b[3], 0.0, "{pv}: a cell called empty has opacity");
            }
        }
        assert!(opaque > 100 && empty_cells > 100, "opaque {opaque}, empty {empty_cells}");
    }

    #[test]
    fn the_voxel_gradient_is_gradient_post_at_the_voxel() {
        use crate::render::test_scenes::mini_phantom;
        use crate::transform::{self, ClusterTarget, NoProgress, TransformOptions};
        let v = mini_phantom(12);
        let opts = TransformOptions { target: ClusterTarget::Clusters(64), ..Default::default() };
        let cv = transform::transform(&v, &opts, &NoProgress).expect("transform").0;
        let scene = Scene::default();
        let baked = bake_for(&cv, &scene, 8, 8).expect("bake");
        let field = ClusteredField::new(&cv, &baked, 0.0);
        let d = field.dims();
        let mut nonzero = 0;
        for z in 0..d[2] {
            for y in 0..d[1] {
                for x in 0..d[0] {
                    let g = field.gradient_at_voxel([x, y, z]);
                    let truth = field.gradient_post(Vec3::new(x as f32, y as f32, z as f32));
                    assert_eq!(
                        g.to_array().map(f32::to_bits),
                        truth.to_array().map(f32::to_bits),
                        "{x} {y} {z}"
                    );
                    nonzero += (g != Vec3::ZERO) as u32;
                }
            }
        }
        assert!(nonzero > 100, "{nonzero} voxels with a gradient");
    }

    #[test]
    fn ordered_floats_keep_their_order() {
        let v = [-1e30f32, -2.5, -0.0, 0.0, 1e-20, 0.5, 3.0, 1e30];
        for w in v.windows(2) {
            assert!(ordered_from_f32(w[0]) <= ordered_from_f32(w[1]), "{} vs {}", w[0], w[1]);
        }
        for x in v {
            assert_eq!(f32_from_ordered(ordered_from_f32(x)).to_bits(), x.to_bits());
        }
        // 0 never encodes a depth (untouched texels), nor does its inverse.
        assert!(v.iter().all(|&x| ordered_from_f32(x) != 0 && !ordered_from_f32(x) != 0));
    }

    /// A transmittance curve T(d) sampled like the visibility pass: pieces of length `ds`
    /// with opacities `alphas`.
    fn build(alphas: &[f32], ds: f32, layers: u32, threshold: f32) -> (Avf, Vec<(f32, f32)>) {
        let mut avf = Avf::new(layers);
        let (mut trans, mut last_t, mut last_hit) = (1.0f32, 1.0f32, 0.0f32);
        let mut truth = vec![(0.0, 1.0)];
        for (k, &a) in alphas.iter().enumerate() {
            let (start, end) = (k as f32 * ds, (k + 1) as f32 * ds);
            if a > 0.0 {
                last_t = avf.sample(start, end, trans, a, last_t, threshold);
                trans *= 1.0 - a;
                last_hit = end;
            }
            truth.push((end, trans));
        }
        avf.finish(last_hit, trans, last_t);
        (avf, truth)
    }

    fn truth_at(truth: &[(f32, f32)], d: f32) -> f32 {
        for w in truth.windows(2) {
            if d <= w[1].0 {
                let f = (d - w[0].0) / (w[1].0 - w[0].0);
                return w[0].1 + (w[1].1 - w[0].1) * f.clamp(0.0, 1.0);
            }
        }
        truth[truth.len() - 1].1
    }

    #[test]
    fn no_hit_is_visible_everywhere() {
        let (avf, _) = build(&[0.0; 10], 1.0, 7, 0.01);
        let nodes = avf.nodes();
        assert_eq!(nodes.len(), 7);
        assert!(nodes.iter().all(|n| *n == [NO_HIT, 1.0]));
        assert_eq!(query(&nodes, 5.0), 1.0);
    }

    #[test]
    fn a_single_opaque_step_is_exact() {
        // Empty, then one piece that takes 90 %.
        let mut alphas = vec![0.0; 20];
        alphas[12] = 0.9;
        let (avf, _) = build(&alphas, 0.5, 7, 0.01);
        let nodes = avf.nodes();
        assert_eq!(nodes[0], [6.0, 1.0]);
        assert!((nodes[6][0] - 6.5).abs() < 1e-6 && (nodes[6][1] - 0.1).abs() < 1e-6);
        assert_eq!(query(&nodes, 5.9), 1.0);
        assert!((query(&nodes, 6.25) - 0.55).abs() < 1e-6);
        assert!((query(&nodes, 9.0) - 0.1).abs() < 1e-6);
    }

    #[test]
    fn plateau_before_a_drop_stays_flat() {
        // A thin layer, a gap, then a sudden drop: without the start node the interpolation
        // would slope through the gap.
        let mut alphas = vec![0.0; 40];
        alphas[2] = 0.2;
        alphas[30] = 0.8;
        let (avf, truth) = build(&alphas, 1.0, 7, 0.01);
        let nodes = avf.nodes();
        for d in [5.0f32, 15.0, 29.5, 30.0, 30.5, 35.0] {
            let (v, t) = (query(&nodes, d), truth_at(&truth, d));
            assert!((v - t).abs() < 1e-6, "v({d}) = {v}, truth {t}");
        }
    }

    #[test]
    fn merging_keeps_the_area_error_small() {
        // A smooth exponential over 200 pieces, compressed to L nodes.
        let alphas = vec![0.02f32; 200];
        for layers in [7u32, 15, 31, 63] {
            let (avf, truth) = build(&alphas, 0.5, layers, 0.001);
            assert!(avf.len() <= layers as usize);
            assert!(avf.merges > 0);
            let nodes = avf.nodes();
            let mut max_err = 0.0f32;
            for i in 0..1000 {
                let d = i as f32 * 0.1;
                max_err = max_err.max((query(&nodes, d) - truth_at(&truth, d)).abs());
            }
            // Piecewise-linear approximation of a convex curve with L nodes.
            let bound = match layers {
                7 => 0.05,
                15 => 0.012,
                31 => 0.004,
                _ => 0.002,
            };
            assert!(max_err < bound, "L = {layers}: max error {max_err}");
            // First and last hit survive every merge.
            assert_eq!(nodes[0], [0.0, 1.0]);
            assert!((nodes[layers as usize - 1][0] - 100.0).abs() < 1e-4);
        }
    }

    #[test]
    fn merge_removes_the_least_area_node() {
        let mut avf = Avf::new(3);
        avf.push(0.0, 1.0);
        avf.push(1.0, 0.5);
        avf.push(2.0, 0.45);
        // Full: the next push removes the interior node of least area.
        avf.push(3.0, 0.4);
        // Candidates: node 1 (area of (0,1),(1,.5),(2,.45)) = 0.5*|1*(-.55) - 2*(-.5)| = 0.225;
        // node 2 (area of (1,.5),(2,.45),(3,.4)) = 0 → removed.
        assert_eq!(avf.nodes(), vec![[0.0, 1.0], [1.0, 0.5], [3.0, 0.4]]);
        assert_eq!(avf.merges, 1);
    }

    #[test]
    fn query_checks_ends_and_interpolates() {
        let nodes =
            vec![[1.0, 1.0], [2.0, 0.5], [4.0, 0.25], [4.0, 0.25], [4.0, 0.25], [4.0, 0.25], [4.0, 0.25]];
        assert_eq!(query(&nodes, 0.5), 1.0);
        assert_eq!(query(&nodes, 1.0), 1.0);
        assert!((query(&nodes, 1.5) - 0.75).abs() < 1e-7);
        assert!((query(&nodes, 3.0) - 0.375).abs() < 1e-7);
        assert_eq!(query(&nodes, 4.0), 0.25);
        assert_eq!(query(&nodes, 100.0), 0.25);
    }
}
