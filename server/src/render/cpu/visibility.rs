//! The visibility pass of the CPU deferred renderer: per pixel the twin's
//! [`visibility`](crate::render::deferred::cpu_twin::visibility) (the same samples, nodes and
//! base colour) with empty space stepped over through the [`SkipGrid`] of the fused
//! opacity, the nodes stored in one flat buffer (`layers` per pixel) with each pixel's gate
//! [first − tol, last + tol] beside it, so that the light pass's visibility queries read
//! contiguous memory and reject most pixels from 8 bytes.

use glam::Vec3;

use super::super::clip::clip_segment;
use super::super::cpu_reference::{correct_alpha, segment_steps};
use super::super::deferred::VisClassification;
use super::super::deferred::cpu_twin::{Avf, ClusteredField, PixelNodes, PixelVisibility, visibility};
use super::super::deferred::uniforms::NO_HIT;
use super::super::uniforms::{FrameUniform, VIEW_TERMINATION};
use super::skip::SkipGrid;

/// The visibility functions of a frame, flat.
pub struct Visibility {
    pub layers: usize,
    /// `layers` nodes (depth, transmittance) per pixel, row-major.
    pub nodes: Vec<[f32; 2]>,
    /// Per pixel the depths between which a light sample may splat into it
    /// ([first − gate, last + gate]; empty for a pixel without hit).
    pub gate: Vec<[f32; 2]>,
}

impl Visibility {
    /// The visibility functions of `nodes` (`layers` per pixel, in pixel order, as the
    /// visibility pass wrote them); `tol` is the splat gate.
    pub fn from_nodes(layers: usize, tol: f32, nodes: Vec<[f32; 2]>) -> Visibility {
        let gate = nodes
            .chunks_exact(layers)
            .map(|p| {
                let (first, last) = (p[0][0], p[layers - 1][0]);
                if first >= 0.5 * NO_HIT {
                    [f32::INFINITY, f32::NEG_INFINITY]
                } else {
                    [first - tol, last + tol]
                }
            })
            .collect();
        Visibility { layers, nodes, gate }
    }

    /// Whether pixel `p`'s ray hit anything.
    #[inline]
    pub fn hit(&self, p: usize) -> bool {
        self.gate[p][0] <= self.gate[p][1]
    }

    /// The twin's `query_gated` on pixel `p` (the same value), its binary search without
    /// branches.
    #[inline]
    pub fn query_gated(&self, p: usize, d: f32) -> f32 {
        let g = self.gate[p];
        if d < g[0] || d > g[1] { 0.0 } else { query_branchless(self.pixel_nodes(p), d) }
    }

    /// [`Visibility::query_gated`] for a caller whose queries move slowly through the
    /// same pixels (one light ray): the node pair of each pixel's last query is kept in
    /// `cache` and walked from, instead of searching all nodes. The same value.
    #[inline]
    pub fn query_gated_near(&self, p: usize, d: f32, cache: &mut QueryCache) -> f32 {
        let g = self.gate[p];
        if d < g[0] || d > g[1] {
            return 0.0;
        }
        let nodes = self.pixel_nodes(p);
        let layers = nodes.len();
        if d <= nodes[0][0] {
            return 1.0;
        }
        let last = nodes[layers - 1];
        if d >= last[0] {
            return last[1];
        }
        // nodes[0] < d < nodes[layers − 1]: the last node at or before d, from the cached one.
        let slot = &mut cache.slots[QueryCache::slot(p)];
        let mut lo = if slot.0 == p { slot.1 as usize } else { search(nodes, d) };
        while nodes[lo + 1][0] <= d {
            lo += 1;
        }
        while nodes[lo][0] > d {
            lo -= 1;
        }
        *slot = (p, lo as u32);
        let (a, b) = (nodes[lo], nodes[lo + 1]);
        let w = (d - a[0]) / (b[0] - a[0]);
        a[1] + (b[1] - a[1]) * w
    }

    /// Bytes held.
    pub fn bytes(&self) -> u64 {
        (std::mem::size_of_val(self.nodes.as_slice()) + std::mem::size_of_val(self.gate.as_slice())) as u64
    }
}

impl PixelNodes for Visibility {
    #[inline]
    fn pixel_nodes(&self, p: usize) -> &[[f32; 2]] {
        &self.nodes[p * self.layers..(p + 1) * self.layers]
    }
}

/// The node pairs of the last queries of one light ray: (pixel, index of the node at or
/// before the queried depth), direct-mapped by pixel.
pub struct QueryCache {
    slots: [(usize, u32); QueryCache::SLOTS],
}

impl QueryCache {
    const SLOTS: usize = 16;

    /// The slot of pixel `p` (Fibonacci hashing: the 2 × 2 pixels of a splat, a row apart,
    /// land in different slots).
    #[inline]
    fn slot(p: usize) -> usize {
        ((p as u32).wrapping_mul(0x9E37_79B9) >> 28) as usize
    }

    pub fn new() -> QueryCache {
        QueryCache { slots: [(usize::MAX, 0); QueryCache::SLOTS] }
    }
}

impl Default for QueryCache {
    fn default() -> Self {
        QueryCache::new()
    }
}

/// The last node at or before `d`, where `nodes[0] ≤ d < nodes[last]`: a binary search whose
/// steps are conditional moves.
#[inline]
fn search(nodes: &[[f32; 2]], d: f32) -> usize {
    let (mut lo, mut size) = (0usize, nodes.len() - 1);
    while size > 1 {
        let half = size / 2;
        let mid = lo + half;
        // Arithmetic, not a branch: the comparison goes either way as often.
        lo += half * (nodes[mid][0] <= d) as usize;
        size -= half;
    }
    lo
}

/// The twin's [`query`](crate::render::deferred::cpu_twin::query) (the same value): the node pair around `d` is found by a binary
/// search whose steps are conditional moves, the interpolation is the twin's. Depths are
/// non-decreasing, so the pair is the one where they pass `d` whatever the search order.
#[inline]
pub fn query_branchless(nodes: &[[f32; 2]], d: f32) -> f32 {
    let layers = nodes.len();
    if layers == 0 || d <= nodes[0][0] {
        return 1.0;
    }
    let last = nodes[layers - 1];
    if d >= last[0] {
        return last[1];
    }
    // nodes[0] ≤ d < nodes[layers − 1]: the last node at or before d.
    let lo = search(nodes, d);
    let (a, b) = (nodes[lo], nodes[lo + 1]);
    let w = (d - a[0]) / (b[0] - a[0]);
    a[1] + (b[1] - a[1]) * w
}

/// The skip grid of the visibility pass for `classification`: with `pre` a voxel is occupied
/// where its cluster's fused opacity is above 0 (what the nearest-voxel sample reads); with
/// `post` where a trilinear sample of the cell it is the lower corner of can have opacity.
pub fn visibility_skip(field: &ClusteredField<'_>, classification: VisClassification) -> SkipGrid {
    match classification {
        VisClassification::Pre => SkipGrid::new(field.dims(), |i| field.fused[field.id_at(i)][3] > 0.0),
        VisClassification::Post => SkipGrid::new(field.dims(), |i| field.post_cell_occupied(i)),
    }
}

/// One pixel's visibility: the twin's loop with empty bricks stepped over (`skip` must be the
/// grid of `classification`), post-classified samples read from `post_voxels` where given
/// ([`ClusteredField::post_voxels`], the same values), or the twin itself without a grid.
#[allow(clippy::too_many_arguments)]
pub fn pixel(
    field: &ClusteredField<'_>,
    skip: Option<&SkipGrid>,
    post_voxels: Option<&[[u16; 4]]>,
    frame: &FrameUniform,
    layers: u32,
    threshold: f32,
    classification: VisClassification,
    x: u32,
    y: u32,
) -> PixelVisibility {
    let Some(skip) = skip else {
        return visibility(field, frame, layers, threshold, classification, x, y);
    };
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
        let jump = SkipGrid::samples_within_reach(dv * ds).max(1);
        let mut k = 0u32;
        while k < n && trans >= VIEW_TERMINATION {
            let t = (k as f32 + 0.5) * ds;
            let pv = pv0 + dv * t;
            if skip.is_clear(pv) {
                // Samples k .. k + jump - 1 all read opacity 0.
                k = k.saturating_add(jump);
                continue;
            }
            let s = match (classification, post_voxels) {
                (VisClassification::Pre, _) => field.classify_pre(pv),
                (VisClassification::Post, Some(v)) => field.classify_post_from(v, pv),
                (VisClassification::Post, None) => field.classify_post(pv),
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

#[cfg(test)]
mod tests {
    use super::super::super::deferred::cpu_twin::query;
    use super::*;

    #[test]
    fn the_branchless_query_is_the_twins() {
        // Non-decreasing depths with repeats (merged and padded nodes), queries around them.
        let mut seed = 7u64;
        let mut next = || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (seed >> 40) as f32 / (1u64 << 24) as f32
        };
        for layers in [2usize, 3, 7, 15, 31, 63] {
            for _ in 0..200 {
                let mut d = next();
                let mut t = 1.0f32;
                let nodes: Vec<[f32; 2]> = (0..layers)
                    .map(|_| {
                        if next() > 0.3 {
                            d += next();
                        }
                        t *= next();
                        [d, t]
                    })
                    .collect();
                for _ in 0..20 {
                    let q = next() * (d + 1.0) - 0.5;
                    assert_eq!(
                        query_branchless(&nodes, q).to_bits(),
                        query(&nodes, q).to_bits(),
                        "{nodes:?} {q}"
                    );
                }
                for n in &nodes {
                    assert_eq!(query_branchless(&nodes, n[0]).to_bits(), query(&nodes, n[0]).to_bits());
                }
                // The cached walk, over a sweep of depths up and down through one pixel and
                // its neighbours (the pattern of a light ray).
                let tol = 0.05;
                let vis = Visibility::from_nodes(layers, tol, [nodes.clone(), nodes.clone()].concat());
                let mut cache = QueryCache::new();
                for i in 0..60 {
                    let q = if i < 30 {
                        i as f32 / 29.0 * (d + 0.2) - 0.1
                    } else {
                        (59 - i) as f32 * 0.7 * d / 29.0
                    };
                    let truth = if q < nodes[0][0] - tol || q > d + tol { 0.0 } else { query(&nodes, q) };
                    for p in [i % 2, 1 - i % 2] {
                        assert_eq!(
                            vis.query_gated_near(p, q, &mut cache).to_bits(),
                            truth.to_bits(),
                            "{nodes:?} {q}"
                        );
                        assert_eq!(vis.query_gated(p, q).to_bits(), truth.to_bits());
                    }
                }
            }
        }
    }
}
