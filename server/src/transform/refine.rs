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

use super::gpu_kmeans::GpuAssigner;
use super::kdtree::KdTree;
use super::quantize::Merged;
use super::weights::Weights;
use super::{Progress, TransformError};

/// Voxel groups summed apart (fixed, so the sums do not depend on the thread count).
const GROUPS: usize = 16;
/// Voxels between two looks at the cancel flag.
const CANCEL_STRIDE: usize = 1 << 16;
/// Voxels per parallel slice of a group on the GPU path (bounds on the CPU).
const GPU_SLICE: usize = 1 << 16;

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
/// the cluster of every voxel. With `gpu`, the searches (per point and per voxel) run there
/// ([`super::gpu_kmeans`]); the bounds and sums stay here, in the same order.
#[allow(clippy::too_many_arguments)] // the clustering's state, passed on
pub fn refine(
    volume: &ResampledVolume,
    weights: &Weights,
    merged: &Merged,
    mut centres: Vec<f32>,
    labels: &[bool],
    passes: usize,
    progress: &dyn Progress,
    gpu: Option<&GpuAssigner>,
) -> Result<(Vec<f32>, Vec<u32>, RefineReport), TransformError> {
    let n = volume.channels.len();
    let pts = &merged.points;
    let mut ids = vec![0u32; merged.point_of_voxel.len()];
    let mut report = RefineReport { passes, ..Default::default() };
    let mut point_assign: Vec<u32> = vec![u32::MAX; pts.len()];
    progress.begin("refine", passes as u64 + 1);
    for pass in 0..=passes {
        if progress.cancelled() {
            return Err(TransformError::Cancelled);
        }
        let last = pass == passes;
        let k = centres.len() / n;
        let tree = KdTree::build(&centres, n);
        // Per point: its nearest centre and a lower bound on the distance to the others (on
        // the GPU: the second-nearest distance itself).
        let lower: Vec<f32> = match gpu {
            Some(gpu) => {
                let queries: Vec<f32> = (0..pts.len())
                    .into_par_iter()
                    .flat_map_iter(|p| pts.mean(p).iter().chain(pts.axis(p)).copied())
                    .collect();
                let found = gpu.nearest2(&centres, n, &queries, progress)?;
                point_assign.iter_mut().zip(&found).for_each(|(a, r)| *a = r.index);
                found.iter().map(|r| r.d2.sqrt()).collect()
            }
            None => point_assign
                .par_iter_mut()
                .enumerate()
                .map(|(p, asg)| {
                    let (m, a) = (pts.mean(p), pts.axis(p));
                    let d = if *asg == u32::MAX { f32::INFINITY } else { dist2(m, a, &centres, *asg, n) };
                    let (_, i1, lower) = tree.nearest_bounded(m, a, d, *asg);
                    *asg = i1;
                    lower.sqrt()
                })
                .collect(),
        };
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
        let parts: Vec<Option<GroupSums>> = match gpu {
            Some(gpu) => {
                // Group after group: bounds on the CPU, searches on the GPU, then each group's
                // sums in voxel order (the CPU path's sums, in its order).
                let mut counts = Vec::with_capacity(GROUPS);
                for (g, out) in ids.chunks_mut(per_group.max(1)).enumerate() {
                    counts.push(ctx.group_gpu(g * per_group, out, gpu, progress)?);
                }
                ids.par_chunks(per_group.max(1))
                    .zip(counts)
                    .enumerate()
                    .map(|(g, (out, c))| Some(ctx.sums(g * per_group, out, k, !last, c)))
                    .collect()
            }
            None => ids
                .par_chunks_mut(per_group.max(1))
                .enumerate()
                .map(|(g, out)| ctx.group(g * per_group, out, k, !last, progress))
                .collect(),
        };
        let mut total = GroupSums::new(if last { 0 } else { k * n });
        for part in parts {
            let part = part.ok_or(TransformError::Cancelled)?;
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

/// What the GPU path's search of a group counted.
#[derive(Clone, Copy, Default)]
struct Counts {
    changed: u64,
    searched: u64,
    skipped: u64,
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
    /// Voxel `v`'s intensities and weights into `x` and `w`; its cell's cluster `c1`, the
    /// squared distance to it, and whether the cell bound proves `c1` nearest.
    #[inline]
    fn voxel(&self, v: usize, x: &mut [f32], w: &mut [f32]) -> (u32, f32, bool) {
        let n = self.n;
        let pts = &self.merged.points;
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
        (c1, d1, d1.sqrt() <= bound * (1.0 - 1e-5))
    }

    /// Assigns the voxels `base..base + out.len()` with the searches on the GPU: the cell bound
    /// per voxel in parallel slices, then one search for every voxel it does not settle.
    fn group_gpu(
        &self,
        base: usize,
        out: &mut [u32],
        gpu: &GpuAssigner,
        progress: &dyn Progress,
    ) -> Result<Counts, TransformError> {
        let n = self.n;
        let parts: Vec<(Vec<u32>, Vec<f32>, u64)> = out
            .par_chunks_mut(GPU_SLICE)
            .enumerate()
            .map(|(si, slice)| {
                let mut x = [0f32; super::MAX_MODALITIES];
                let mut w = [0f32; super::MAX_MODALITIES];
                let (mut need, mut queries, mut skipped) = (Vec::new(), Vec::new(), 0);
                for (j, o) in slice.iter_mut().enumerate() {
                    let at = si * GPU_SLICE + j;
                    let (c1, _, keep) = self.voxel(base + at, &mut x, &mut w);
                    *o = c1;
                    if keep {
                        skipped += 1;
                    } else {
                        need.push(at as u32);
                        queries.extend_from_slice(&x[..n]);
                        queries.extend_from_slice(&w[..n]);
                    }
                }
                (need, queries, skipped)
            })
            .collect();
        let mut counts = Counts::default();
        let (mut need, mut queries) = (Vec::new(), Vec::new());
        for (nd, q, skipped) in parts {
            need.extend(nd);
            queries.extend(q);
            counts.skipped += skipped;
        }
        let found = gpu.nearest2(self.centres, n, &queries, progress)?;
        for (&at, r) in need.iter().zip(&found) {
            let o = &mut out[at as usize];
            if r.index != *o {
                counts.changed += 1;
            }
            *o = r.index;
        }
        counts.searched = need.len() as u64;
        Ok(counts)
    }

    /// The GPU path's group sums: those of [`Pass::group`] from the assigned voxels, in voxel
    /// order.
    fn sums(&self, base: usize, ids: &[u32], k: usize, sums: bool, c: Counts) -> GroupSums {
        let n = self.n;
        let mut s = GroupSums::new(if sums { k * n } else { 0 });
        (s.changed, s.searched, s.skipped) = (c.changed, c.searched, c.skipped);
        if sums {
            for (j, &id) in ids.iter().enumerate() {
                let v = base + j;
                for i in 0..n {
                    let w = self.weights.get(i, v) as f64;
                    s.sw[id as usize * n + i] += w;
                    s.swx[id as usize * n + i] += w * self.volume.channels[i].data[v] as f64;
                }
            }
        }
        s
    }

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
        for (j, o) in out.iter_mut().enumerate() {
            if j % CANCEL_STRIDE == 0 && progress.cancelled() {
                return None;
            }
            let v = base + j;
            let (c1, d1, keep) = self.voxel(v, &mut x, &mut w);
            let id = if keep {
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
