//! Voxel refinement: Lloyd passes over the voxels themselves, after the clustering of the
//! merged points.
//!
//! Where adaptive quantization merged voxels on a coarse grid (noisy float data), every voxel
//! of a cell shares the cell's cluster; a refinement pass assigns each voxel to its own
//! nearest centre (in its own weighted metric) and moves the centres to the weighted means of
//! their voxels. Passes stream over the voxels in fixed groups (memory: a few K-sized sums,
//! not per-voxel state beyond the ID volume being written).
//!
//! Pruning, per voxel `x` with weights `w` in the cell of point `m` (axis weights `a`), whose
//! point is nearest to centre `c₁` and at least `L` (in the point's metric) from any other:
//! with `s = min_i w_i / a_i`, `d_w(m, c) ≥ √s · d_a(m, c)`, so by the triangle inequality
//! every other centre is at least `√s · L − d_w(x, m)` from `x`. A voxel whose distance to
//! `c₁` stays below that keeps `c₁` without a search; the others are searched in the k-d tree
//! with their own weights. The result is the exact nearest centre either way.
//!
//! Determinism: an assignment is a pure function of the centres; sums are taken per fixed
//! group of consecutive voxels and added in group order.

use rayon::prelude::*;
use serde::Serialize;

use crate::volume::ResampledVolume;

use super::kdtree::KdTree;
use super::quantize::Merged;
use super::weights::Weights;
use super::{Cancelled, Progress};

/// Voxel groups summed apart (fixed, so the sums do not depend on the thread count).
const GROUPS: usize = 16;
/// Voxels between two looks at the cancel flag.
const CANCEL_STRIDE: usize = 1 << 16;

/// What the refinement did.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct RefineReport {
    /// Voxel passes that moved centres (a last, assign-only pass follows them).
    pub passes: usize,
    /// Voxels whose cluster differs from their cell's after the last pass.
    pub changed: u64,
    /// Voxel tree searches and voxels the bound let keep their centre, over all passes.
    pub searched: u64,
    pub skipped: u64,
}

/// Refines `centres` (`K × n`, clustered on `merged`'s points) with `passes` voxel passes,
/// then assigns every voxel to its nearest centre. Label components (`labels[i]`) keep their
/// values (a weighted mode over voxels is not worth its memory here). Returns the centres and
/// the cluster of every voxel.
pub fn refine(
    volume: &ResampledVolume,
    weights: &Weights,
    merged: &Merged,
    mut centres: Vec<f32>,
    labels: &[bool],
    passes: usize,
    progress: &dyn Progress,
) -> Result<(Vec<f32>, Vec<u32>, RefineReport), Cancelled> {
    let n = volume.channels.len();
    let pts = &merged.points;
    let mut ids = vec![0u32; merged.point_of_voxel.len()];
    let mut report = RefineReport { passes, ..Default::default() };
    let mut point_assign: Vec<u32> = vec![u32::MAX; pts.len()];
    progress.begin("refine", passes as u64 + 1);
    for pass in 0..=passes {
        if progress.cancelled() {
            return Err(Cancelled);
        }
        let last = pass == passes;
        let k = centres.len() / n;
        let tree = KdTree::build(&centres, n);
        // Per point: its nearest centre and a lower bound on the distance to the others.
        let lower: Vec<f32> = point_assign
            .par_iter_mut()
            .enumerate()
            .map(|(p, asg)| {
                let (m, a) = (pts.mean(p), pts.axis(p));
                let d = if *asg == u32::MAX { f32::INFINITY } else { dist2(m, a, &centres, *asg, n) };
                let (_, i1, lower) = tree.nearest_bounded(m, a, d, *asg);
                *asg = i1;
                lower.sqrt()
            })
            .collect();
        let per_group = ids.len().div_ceil(GROUPS);
        let ctx = Pass {
            volume,
            weights,
            merged,
            centres: &centres,
            tree: &tree,
            point_assign: &point_assign,
            lower: &lower,
            n,
        };
        let parts: Vec<Option<GroupSums>> = ids
            .par_chunks_mut(per_group.max(1))
            .enumerate()
            .map(|(g, out)| ctx.group(g * per_group, out, k, !last, progress))
            .collect();
        let mut total = GroupSums::new(if last { 0 } else { k * n });
        for part in parts {
            let part = part.ok_or(Cancelled)?;
            total.add(&part);
        }
        report.searched += total.searched;
        report.skipped += total.skipped;
        if last {
            report.changed = total.changed;
        } else {
            for (j, c) in centres.iter_mut().enumerate().take(k * n) {
                if !labels.get(j % n).copied().unwrap_or(false) && total.sw[j] > 0.0 {
                    *c = (total.swx[j] / total.sw[j]) as f32;
                }
            }
        }
        progress.advance(1);
        progress.message(&format!(
            "pass {}: {} voxels searched, {} kept by the bound",
            pass + 1,
            total.searched,
            total.skipped
        ));
    }
    progress.end();
    Ok((centres, ids, report))
}

#[inline]
fn dist2(m: &[f32], a: &[f32], centres: &[f32], c: u32, n: usize) -> f32 {
    let cc = &centres[c as usize * n..(c as usize + 1) * n];
    let mut s = 0f32;
    for t in 0..n {
        let e = m[t] - cc[t];
        s += a[t] * e * e;
    }
    s
}

struct GroupSums {
    sw: Vec<f64>,
    swx: Vec<f64>,
    changed: u64,
    searched: u64,
    skipped: u64,
}

impl GroupSums {
    fn new(len: usize) -> GroupSums {
        GroupSums { sw: vec![0.0; len], swx: vec![0.0; len], changed: 0, searched: 0, skipped: 0 }
    }

    fn add(&mut self, o: &GroupSums) {
        self.sw.iter_mut().zip(&o.sw).for_each(|(a, b)| *a += b);
        self.swx.iter_mut().zip(&o.swx).for_each(|(a, b)| *a += b);
        self.changed += o.changed;
        self.searched += o.searched;
        self.skipped += o.skipped;
    }
}

struct Pass<'a> {
    volume: &'a ResampledVolume,
    weights: &'a Weights,
    merged: &'a Merged,
    centres: &'a [f32],
    tree: &'a KdTree,
    point_assign: &'a [u32],
    lower: &'a [f32],
    n: usize,
}

impl Pass<'_> {
    /// Assigns the voxels `base..base + out.len()`; with `sums`, adds them to their centre's
    /// weighted sums. `None` when cancelled.
    fn group(
        &self,
        base: usize,
        out: &mut [u32],
        k: usize,
        sums: bool,
        progress: &dyn Progress,
    ) -> Option<GroupSums> {
        let n = self.n;
        let mut s = GroupSums::new(if sums { k * n } else { 0 });
        let mut x = [0f32; super::MAX_MODALITIES];
        let mut w = [0f32; super::MAX_MODALITIES];
        let pts = &self.merged.points;
        for (j, o) in out.iter_mut().enumerate() {
            if j % CANCEL_STRIDE == 0 && progress.cancelled() {
                return None;
            }
            let v = base + j;
            let p = self.merged.point_of_voxel[v] as usize;
            let c1 = self.point_assign[p];
            let (m, a) = (pts.mean(p), pts.axis(p));
            let (mut r2, mut ratio, mut d1) = (0f32, f32::INFINITY, 0f32);
            let cc = &self.centres[c1 as usize * n..(c1 as usize + 1) * n];
            for i in 0..n {
                x[i] = self.volume.channels[i].data[v];
                w[i] = self.weights.get(i, v);
                let e = x[i] - m[i];
                r2 += w[i] * e * e;
                ratio = ratio.min(if a[i] > 0.0 { w[i] / a[i] } else { 0.0 });
                let f = x[i] - cc[i];
                d1 += w[i] * f * f;
            }
            let bound = ratio.max(0.0).sqrt() * self.lower[p] - r2.sqrt();
            let id = if d1.sqrt() <= bound * (1.0 - 1e-5) {
                s.skipped += 1;
                c1
            } else {
                s.searched += 1;
                self.tree.nearest_bounded(&x[..n], &w[..n], d1, c1).1
            };
            if id != c1 {
                s.changed += 1;
            }
            *o = id;
            if sums {
                for i in 0..n {
                    s.sw[id as usize * n + i] += w[i] as f64;
                    s.swx[id as usize * n + i] += w[i] as f64 * x[i] as f64;
                }
            }
        }
        Some(s)
    }
}
