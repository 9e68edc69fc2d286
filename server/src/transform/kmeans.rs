//! Weighted k-means with per-point, per-modality weights (docs/architecture.md, stage 1).
//!
//! Distance of point p to centre c: `d_p(c)² = Σ_i a_pi (m_pi − c_i)²` with `a_pi` the point's
//! mean weight; the objective is `Σ_p count_p · d_p(c_{assign p})² = Σ W_pi (m_pi − c_i)²`, and
//! the update that minimizes it is the weighted mean per component,
//! `c_i = Σ_p W_pi m_pi / Σ_p W_pi` (for label modalities the weighted mode instead, so that a
//! table entry is always a real label).
//!
//! How it scales to millions of clusters:
//! - **merged points** ([`super::quantize`]) instead of voxels;
//! - for K ≥ 65 536, splitting starts from the occupied cells of a coarse grid (at most K/16)
//!   instead of from one centre ([`GRID_SEED_MIN_CLUSTERS`]);
//! - **seeding by splitting** (LBG): start from one centre; each round splits the half of the
//!   clusters with the largest weighted squared error (along the per-component spread, towards
//!   the cluster's worst point; a label column gives the worst point's label to one child)
//!   until K is reached (`-k`) or the weighted error is below a target, with one Lloyd
//!   iteration after each round; then Lloyd until the objective stops improving;
//! - **assignment with a k-d tree** over the centres, searched with each point's own axis
//!   weights (see [`super::kdtree`]), started from the current centre, pruning with the best
//!   distance and returning a lower bound on all the others for the next test;
//! - **Hamerly bounds**: per point an upper bound on the distance to its centre and a lower
//!   bound on the distance to any other. After an update the upper bound grows by the own
//!   centre's move measured in the point's metric, the lower bound shrinks by the most any
//!   other centre can have moved in that metric (bounded through the per-axis maximum moves,
//!   and through `√(max_i a_pi)` times the largest Euclidean move), and a point whose upper
//!   bound stays below its lower bound is not searched at all.
//!
//! Determinism: every point's assignment is a pure function of the centres; centre sums are
//! taken per cluster over its points in point order (a counting sort, not a parallel
//! reduction), so results do not depend on the number of threads or their scheduling.

use rayon::prelude::*;
use serde::Serialize;

use crate::volume::ResampledVolume;

use super::gpu_kmeans::GpuAssigner;
use super::kdtree::KdTree;
use super::quantize::WeightedPoints;
use super::weights::Weights;
use super::{Cancelled, Progress, TransformError};

/// How many clusters.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ClusterTarget {
    /// Exactly K (fewer when there are fewer distinct vectors).
    Clusters(usize),
    /// Grow K until the mean weighted absolute error of the merged points falls below this.
    Error(f64),
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct KMeansOptions {
    pub target: ClusterTarget,
    /// Lloyd iterations after the last split, at most.
    pub max_iterations: usize,
    /// Stop when the objective improves by less than this fraction in one iteration.
    pub tolerance: f64,
    /// Lloyd iterations after each split round.
    pub iterations_per_split: usize,
    /// K grows by this fraction per split round (doubling = 1).
    pub growth: f64,
    /// Upper limit of K in `Error` mode.
    pub max_clusters: usize,
    /// Breaks the sign of a split direction along components where the cluster's worst point
    /// lies exactly on the centre; recorded so that a run can be repeated.
    pub seed: u64,
    /// Per modality: a label volume (its centre component is the weighted mode).
    pub labels: Vec<bool>,
    /// Start Lloyd from these centres (`K × dims`, e.g. from a coreset) instead of seeding by
    /// splitting; the target then only decides K through their number.
    pub initial_centres: Option<Vec<f32>>,
}

impl Default for KMeansOptions {
    fn default() -> Self {
        KMeansOptions {
            target: ClusterTarget::Clusters(256),
            max_iterations: 50,
            tolerance: 1e-4,
            iterations_per_split: 1,
            growth: 0.5,
            max_clusters: 1 << 26,
            seed: 0,
            labels: Vec::new(),
            initial_centres: None,
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct KMeansResult {
    /// `K × dims`, row-major. Every cluster has at least one point.
    pub centres: Vec<f32>,
    /// Cluster of each point.
    pub assignment: Vec<u32>,
    /// Lloyd iterations in all (split rounds included).
    pub iterations: usize,
    pub split_rounds: usize,
    /// `Σ W (m − c)²` over points and modalities.
    pub objective: f64,
    /// `Σ W |m − c| / Σ W`: the weighted absolute error of the merged points.
    pub weighted_error: f64,
    /// Tree searches done, and points whose bounds made a search unnecessary.
    pub searches: u64,
    pub skipped: u64,
}

impl KMeansResult {
    pub fn clusters(&self, dims: usize) -> usize {
        self.centres.len().checked_div(dims).unwrap_or(0)
    }
}

/// splitmix64: a small deterministic generator (seeding and tie-breaking only).
#[derive(Clone, Debug)]
pub struct SplitMix64(pub u64);

impl SplitMix64 {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, n).
    pub fn below(&mut self, n: u64) -> u64 {
        ((self.next_u64() as u128 * n as u128) >> 64) as u64
    }
}

#[derive(Clone, Copy, Debug, Default)]
struct ClusterStat {
    sse: f64,
    abs: f64,
    weight: f64,
    size: u32,
    /// The member with the largest weighted squared error.
    worst: u32,
}

struct State<'a> {
    pts: &'a WeightedPoints,
    /// Searches on the GPU instead of the k-d tree ([`super::gpu_kmeans`]).
    gpu: Option<&'a GpuAssigner>,
    /// Asked between GPU dispatches.
    progress: &'a dyn Progress,
    n: usize,
    labels: Vec<bool>,
    centres: Vec<f32>,
    assign: Vec<u32>,
    upper: Vec<f32>,
    lower: Vec<f32>,
    amax_sqrt: Vec<f32>,
    stats: Vec<ClusterStat>,
    /// Points grouped by cluster after the last update.
    order: Vec<u32>,
    start: Vec<u32>,
    iterations: usize,
    searches: u64,
    skipped: u64,
}

const CHUNK: usize = 4096;

impl<'a> State<'a> {
    fn k(&self) -> usize {
        self.centres.len() / self.n
    }

    #[inline]
    fn dist2(&self, p: usize, c: usize) -> f32 {
        let (m, a) = (self.pts.mean(p), self.pts.axis(p));
        let cc = &self.centres[c * self.n..(c + 1) * self.n];
        let mut s = 0f32;
        for t in 0..self.n {
            let e = m[t] - cc[t];
            s += a[t] * e * e;
        }
        s
    }

    /// Assigns every point whose bounds do not rule a change out. Returns how many changed.
    fn assign(&mut self) -> Result<u64, TransformError> {
        match self.gpu {
            Some(gpu) => self.assign_gpu(gpu),
            None => Ok(self.assign_cpu()),
        }
    }

    /// [`State::assign`] with the searches on the GPU: the bounds decide on the CPU which points
    /// need one, the GPU finds their nearest and second-nearest centre (brute force), which give
    /// the new upper and lower bound.
    fn assign_gpu(&mut self, gpu: &GpuAssigner) -> Result<u64, TransformError> {
        let n = self.n;
        let mut upper = std::mem::take(&mut self.upper);
        let me = &*self;
        let parts: Vec<(Vec<u32>, u64)> = upper
            .par_chunks_mut(CHUNK)
            .enumerate()
            .map(|(ci, up)| {
                let (mut need, mut skipped) = (Vec::new(), 0);
                for (j, u) in up.iter_mut().enumerate() {
                    let p = ci * CHUNK + j;
                    if *u <= me.lower[p] {
                        skipped += 1;
                        continue;
                    }
                    *u = me.dist2(p, me.assign[p] as usize).sqrt();
                    if *u <= me.lower[p] {
                        skipped += 1;
                        continue;
                    }
                    need.push(p as u32);
                }
                (need, skipped)
            })
            .collect();
        self.upper = upper;
        let mut need = Vec::new();
        for (v, skipped) in parts {
            need.extend(v);
            self.skipped += skipped;
        }
        let queries: Vec<f32> = need
            .par_iter()
            .flat_map_iter(|&p| {
                let p = p as usize;
                self.pts.mean(p).iter().chain(self.pts.axis(p)).copied()
            })
            .collect();
        let found = gpu.nearest2(&self.centres, n, &queries, self.progress)?;
        drop(queries);
        let mut changed = 0;
        for (&p, r) in need.iter().zip(&found) {
            let p = p as usize;
            if r.index != self.assign[p] {
                changed += 1;
            }
            self.assign[p] = r.index;
            self.upper[p] = r.d1.sqrt();
            self.lower[p] = r.d2.sqrt();
        }
        self.searches += need.len() as u64;
        Ok(changed)
    }

    fn assign_cpu(&mut self) -> u64 {
        let tree = KdTree::build(&self.centres, self.n);
        let mut assign = std::mem::take(&mut self.assign);
        let mut upper = std::mem::take(&mut self.upper);
        let mut lower = std::mem::take(&mut self.lower);
        let me = &*self;
        let counts: Vec<(u64, u64, u64)> = assign
            .par_chunks_mut(CHUNK)
            .zip(upper.par_chunks_mut(CHUNK))
            .zip(lower.par_chunks_mut(CHUNK))
            .enumerate()
            .map(|(ci, ((asg, up), lo))| {
                let (mut changed, mut searched, mut skipped) = (0, 0, 0);
                for j in 0..asg.len() {
                    let p = ci * CHUNK + j;
                    if up[j] <= lo[j] {
                        skipped += 1;
                        continue;
                    }
                    let cur = asg[j];
                    let d = me.dist2(p, cur as usize);
                    up[j] = d.sqrt();
                    if up[j] <= lo[j] {
                        skipped += 1;
                        continue;
                    }
                    searched += 1;
                    let (d1, i1, lower) = tree.nearest_bounded(me.pts.mean(p), me.pts.axis(p), d, cur);
                    if i1 != cur {
                        changed += 1;
                    }
                    asg[j] = i1;
                    up[j] = d1.sqrt();
                    lo[j] = lower.sqrt();
                }
                (changed, searched, skipped)
            })
            .collect();
        self.assign = assign;
        self.upper = upper;
        self.lower = lower;
        let mut changed = 0;
        for (c, s, k) in counts {
            changed += c;
            self.searches += s;
            self.skipped += k;
        }
        changed
    }

    /// Groups points by cluster (counting sort in point order).
    fn group(&mut self) {
        let k = self.k();
        let mut start = vec![0u32; k + 1];
        for &a in &self.assign {
            start[a as usize + 1] += 1;
        }
        for i in 0..k {
            start[i + 1] += start[i];
        }
        let mut fill = start.clone();
        let mut order = vec![0u32; self.assign.len()];
        for (p, &a) in self.assign.iter().enumerate() {
            order[fill[a as usize] as usize] = p as u32;
            fill[a as usize] += 1;
        }
        self.order = order;
        self.start = start;
    }

    /// Moves every centre to the weighted mean of its points, updates the statistics and the
    /// bounds, and relocates empty clusters. Returns the objective.
    fn update(&mut self) -> f64 {
        self.group();
        let n = self.n;
        let k = self.k();
        let old = self.centres.clone();
        let mut centres = std::mem::take(&mut self.centres);
        let mut stats = vec![ClusterStat::default(); k];
        {
            let me = &*self;
            centres.par_chunks_mut(n).zip(stats.par_iter_mut()).enumerate().for_each_init(
                Vec::new,
                |buf: &mut Vec<(f32, f64)>, (c, (centre, stat))| {
                    let members = &me.order[me.start[c] as usize..me.start[c + 1] as usize];
                    if members.is_empty() {
                        return;
                    }
                    for (i, ci) in centre.iter_mut().enumerate() {
                        if me.labels.get(i).copied().unwrap_or(false) {
                            *ci = weighted_mode(me.pts, members, i, buf);
                        } else {
                            let (mut sw, mut swm) = (0f64, 0f64);
                            for &p in members {
                                let w = me.pts.weight(p as usize, i);
                                sw += w;
                                swm += w * me.pts.mean(p as usize)[i] as f64;
                            }
                            if sw > 0.0 {
                                *ci = (swm / sw) as f32;
                            }
                        }
                    }
                    let mut s =
                        ClusterStat { size: members.len() as u32, worst: members[0], ..Default::default() };
                    let mut worst = -1f64;
                    for &p in members {
                        let (m, cnt) = (me.pts.mean(p as usize), me.pts.counts[p as usize] as f64);
                        let a = me.pts.axis(p as usize);
                        let (mut e2, mut e1, mut w) = (0f64, 0f64, 0f64);
                        for i in 0..n {
                            let d = (m[i] - centre[i]) as f64;
                            let wi = a[i] as f64 * cnt;
                            e2 += wi * d * d;
                            e1 += wi * d.abs();
                            w += wi;
                        }
                        s.sse += e2;
                        s.abs += e1;
                        s.weight += w;
                        if e2 > worst {
                            worst = e2;
                            s.worst = p;
                        }
                    }
                    *stat = s;
                },
            );
        }
        self.centres = centres;
        self.stats = stats;
        self.relocate_empty();
        self.move_bounds(&old);
        self.stats.iter().map(|s| s.sse).sum()
    }

    /// Puts each empty cluster on the worst point of the cluster with the largest error.
    fn relocate_empty(&mut self) {
        let empty: Vec<usize> = (0..self.k()).filter(|&c| self.stats[c].size == 0).collect();
        if empty.is_empty() {
            return;
        }
        let mut donors: Vec<usize> = (0..self.k()).filter(|&c| self.stats[c].size >= 2).collect();
        donors.sort_by(|&a, &b| self.stats[b].sse.total_cmp(&self.stats[a].sse).then(a.cmp(&b)));
        for (e, d) in empty.into_iter().zip(donors) {
            let w = self.stats[d].worst as usize;
            let m = self.pts.mean(w).to_vec();
            self.centres[e * self.n..(e + 1) * self.n].copy_from_slice(&m);
        }
    }

    /// Hamerly: loosen the bounds by how far the centres moved.
    fn move_bounds(&mut self, old: &[f32]) {
        let n = self.n;
        let delta: Vec<f32> = old.par_iter().zip(self.centres.par_iter()).map(|(a, b)| b - a).collect();
        let drift: Vec<f32> =
            delta.par_chunks(n).map(|d| d.iter().map(|x| x * x).sum::<f32>().sqrt()).collect();
        // Largest and second largest Euclidean drift, and the largest drift along each axis.
        let (mut m1, mut m1i, mut m2) = (0f32, usize::MAX, 0f32);
        for (i, &d) in drift.iter().enumerate() {
            if d > m1 {
                m2 = m1;
                m1 = d;
                m1i = i;
            } else if d > m2 {
                m2 = d;
            }
        }
        if m1 == 0.0 {
            return;
        }
        let mut axis_max = [0f32; super::MAX_MODALITIES];
        for d in delta.chunks_exact(n) {
            for (m, x) in axis_max.iter_mut().zip(d) {
                *m = m.max(x.abs());
            }
        }
        let (assign, amax, pts) = (&self.assign, &self.amax_sqrt, self.pts);
        self.upper.par_iter_mut().zip(self.lower.par_iter_mut()).enumerate().for_each(|(p, (u, l))| {
            let a = assign[p] as usize;
            let w = pts.axis(p);
            // Own centre: its move measured in the point's own metric (triangle inequality).
            let own: f32 =
                w.iter().zip(&delta[a * n..(a + 1) * n]).map(|(w, d)| w * d * d).sum::<f32>().sqrt();
            // Any other centre moved at most by the per-axis maxima, and at most by the largest
            // Euclidean drift times the point's largest axis factor.
            let by_axis: f32 = w.iter().zip(&axis_max[..n]).map(|(w, m)| w * m * m).sum::<f32>().sqrt();
            let other = by_axis.min(amax[p] * if a == m1i { m2 } else { m1 });
            // Relative slack against rounding in the distance computations.
            *u = (*u + own) * (1.0 + 1e-6);
            *l = ((*l - other) * (1.0 - 1e-6)).max(0.0);
        });
    }

    /// Splits up to `want` of the clusters with the largest error. Returns how many split.
    fn split(&mut self, want: usize, rng: &mut SplitMix64) -> usize {
        let n = self.n;
        let mut cands: Vec<usize> =
            (0..self.k()).filter(|&c| self.stats[c].size >= 2 && self.stats[c].sse > 0.0).collect();
        cands.sort_by(|&a, &b| self.stats[b].sse.total_cmp(&self.stats[a].sse).then(a.cmp(&b)));
        cands.truncate(want);
        cands.sort_unstable();
        let dirs: Vec<Vec<f32>> = cands
            .par_iter()
            .map(|&c| {
                let members = &self.order[self.start[c] as usize..self.start[c + 1] as usize];
                let centre = &self.centres[c * n..(c + 1) * n];
                let mut var = vec![0f64; n];
                let mut sw = vec![0f64; n];
                for &p in members {
                    let m = self.pts.mean(p as usize);
                    for i in 0..n {
                        let w = self.pts.weight(p as usize, i);
                        let d = (m[i] - centre[i]) as f64;
                        var[i] += w * d * d;
                        sw[i] += w;
                    }
                }
                let worst = self.pts.mean(self.stats[c].worst as usize);
                (0..n)
                    .map(|i| {
                        if self.labels.get(i).copied().unwrap_or(false) || sw[i] <= 0.0 {
                            return 0.0;
                        }
                        let sigma = (var[i] / sw[i]).sqrt() as f32;
                        // Towards the worst point; where it lies on the centre the sign is
                        // drawn below, in cluster order, from the seeded generator.
                        if worst[i] < centre[i] { -sigma } else { sigma }
                    })
                    .collect()
            })
            .collect();
        let mut split = 0;
        // How far any centre moved or appeared from its parent: per axis, and in all.
        let mut axis_max = [0f32; super::MAX_MODALITIES];
        let mut max_move = 0f32;
        let mut parted = vec![false; self.k()];
        for (&c, dir) in cands.iter().zip(dirs) {
            let worst = self.pts.mean(self.stats[c].worst as usize).to_vec();
            let centre = self.centres[c * n..(c + 1) * n].to_vec();
            let mut a = centre.clone();
            let mut b = centre.clone();
            for i in 0..n {
                let mut d = dir[i];
                if worst[i] == centre[i] && d != 0.0 && rng.next_u64() & 1 == 1 {
                    d = -d;
                }
                if self.labels.get(i).copied().unwrap_or(false) {
                    // A label column: the child on the worst point's side takes its label, the
                    // other keeps the mode, so mixed labels come apart.
                    a[i] = worst[i];
                } else {
                    // The halves of a normal distribution have their means at ±0.8σ.
                    a[i] = (centre[i] + 0.8 * d).clamp(0.0, 1.0);
                    b[i] = (centre[i] - 0.8 * d).clamp(0.0, 1.0);
                }
            }
            if a == b {
                // No spread outside label columns (or all clamped): split off the worst point.
                if worst == centre {
                    continue;
                }
                a.copy_from_slice(&centre);
                b.copy_from_slice(&worst);
            }
            let (mut ea, mut eb) = (0f32, 0f32);
            for i in 0..n {
                let (da, db) = ((a[i] - centre[i]).abs(), (b[i] - centre[i]).abs());
                axis_max[i] = axis_max[i].max(da).max(db);
                ea += da * da;
                eb += db * db;
            }
            max_move = max_move.max(ea.sqrt()).max(eb.sqrt());
            self.centres[c * n..(c + 1) * n].copy_from_slice(&a);
            self.centres.extend_from_slice(&b);
            parted[c] = true;
            split += 1;
        }
        if split > 0 {
            // A split moves the parent and adds a child, both within `axis_max` of the parent.
            // Members of a split cluster are searched again; for everyone else each centre other
            // than their own is at least `lower − (largest move in the point's metric)` away.
            let (assign, amax, pts) = (&self.assign, &self.amax_sqrt, self.pts);
            self.upper.par_iter_mut().zip(self.lower.par_iter_mut()).enumerate().for_each(|(p, (u, l))| {
                if parted[assign[p] as usize] {
                    *u = f32::INFINITY;
                    *l = 0.0;
                } else {
                    let w = pts.axis(p);
                    let by_axis: f32 =
                        w.iter().zip(&axis_max[..n]).map(|(w, m)| w * m * m).sum::<f32>().sqrt();
                    *l = ((*l - by_axis.min(amax[p] * max_move)) * (1.0 - 1e-6)).max(0.0);
                }
            });
        }
        split
    }

    fn lloyd(&mut self) -> Result<(u64, f64), TransformError> {
        let changed = self.assign()?;
        let objective = self.update();
        self.iterations += 1;
        Ok((changed, objective))
    }

    fn weighted_error(&self) -> f64 {
        let (abs, w) = self.stats.iter().fold((0f64, 0f64), |(a, w), s| (a + s.abs, w + s.weight));
        if w > 0.0 { abs / w } else { 0.0 }
    }
}

/// From this K on, seeding starts from a coarse grid instead of one centre (below it, pure
/// splitting finds slightly better optima: 1–2 % lower NAE at K = 4096 on the benchmark sets).
pub const GRID_SEED_MIN_CLUSTERS: usize = 1 << 16;
/// The grid may have at most K / this many occupied cells, so that a few error-driven split
/// rounds still place the last clusters (at K = 500 000 on 860 000 points: the same NAE as pure
/// splitting, a third of the searches).
const GRID_SEED_FRACTION: usize = 16;

/// Seeding for large K: the occupied cells of the finest regular grid over [0, 1]ⁿ that has at
/// most `k / GRID_SEED_FRACTION` occupied cells (cells of 2^-b per axis, b chosen by counting the distinct prefixes
/// of the points' bit-interleaved coordinates). Splitting then only has to cover the last
/// factor of at most 2ⁿ instead of growing from one centre. Returns the number of cells and the
/// cell of each point (cells numbered in Morton order); `None` when even one bit gives too
/// many cells.
fn grid_seed(points: &WeightedPoints, k: usize) -> Option<(usize, Vec<u32>)> {
    let n = points.dims;
    let bits = (64 / n.max(1)).min(16);
    if bits == 0 {
        return None;
    }
    let morton = |p: usize| -> u64 {
        let q: Vec<u64> = points
            .mean(p)
            .iter()
            .map(|&m| ((m.clamp(0.0, 1.0) * (1u64 << bits) as f32) as u64).min((1 << bits) - 1))
            .collect();
        let mut key = 0u64;
        for level in (0..bits).rev() {
            for qi in &q {
                key = key << 1 | (qi >> level & 1);
            }
        }
        key
    };
    let mut keyed: Vec<(u64, u32)> =
        (0..points.len()).into_par_iter().map(|p| (morton(p), p as u32)).collect();
    keyed.par_sort_unstable();
    let distinct = |b: usize| {
        let shift = n * (bits - b);
        1 + keyed.windows(2).filter(|w| w[0].0 >> shift != w[1].0 >> shift).count()
    };
    let b = (1..=bits).take_while(|&b| distinct(b) <= k / GRID_SEED_FRACTION).last()?;
    let shift = n * (bits - b);
    let mut assign = vec![0u32; points.len()];
    let mut cell = 0u32;
    for (j, &(key, p)) in keyed.iter().enumerate() {
        if j > 0 && keyed[j - 1].0 >> shift != key >> shift {
            cell += 1;
        }
        assign[p as usize] = cell;
    }
    Some((cell as usize + 1, assign))
}

/// The weighted mode of component `i` over `members` (ties: the smaller value).
fn weighted_mode(pts: &WeightedPoints, members: &[u32], i: usize, buf: &mut Vec<(f32, f64)>) -> f32 {
    buf.clear();
    buf.extend(members.iter().map(|&p| (pts.mean(p as usize)[i], pts.weight(p as usize, i))));
    buf.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (mut best, mut best_w) = (buf[0].0, -1f64);
    let mut j = 0;
    while j < buf.len() {
        let v = buf[j].0;
        let mut w = 0f64;
        while j < buf.len() && buf[j].0 == v {
            w += buf[j].1;
            j += 1;
        }
        if w > best_w {
            best = v;
            best_w = w;
        }
    }
    best
}

/// Clusters the merged points. Fails only when `progress` asks to cancel (checked between
/// iterations and split rounds): K larger than the number of points gives one cluster per
/// point; an empty input gives no clusters.
pub fn weighted_kmeans(
    points: &WeightedPoints,
    options: &KMeansOptions,
    progress: &dyn Progress,
) -> Result<KMeansResult, Cancelled> {
    // Without a GPU the only error is a cancel.
    weighted_kmeans_on(points, options, progress, None).map_err(|_| Cancelled)
}

/// [`weighted_kmeans`] with the assignment searches on `gpu` where given
/// ([`super::gpu_kmeans`]); fails also where the GPU does.
pub fn weighted_kmeans_on(
    points: &WeightedPoints,
    options: &KMeansOptions,
    progress: &dyn Progress,
    gpu: Option<&GpuAssigner>,
) -> Result<KMeansResult, TransformError> {
    let n = points.dims;
    let p = points.len();
    let wanted = match options.target {
        ClusterTarget::Clusters(k) => k.max(1),
        ClusterTarget::Error(_) => options.max_clusters.max(1),
    };
    if p == 0 || n == 0 {
        return Ok(KMeansResult {
            centres: Vec::new(),
            assignment: Vec::new(),
            iterations: 0,
            split_rounds: 0,
            objective: 0.0,
            weighted_error: 0.0,
            searches: 0,
            skipped: 0,
        });
    }
    if matches!(options.target, ClusterTarget::Clusters(_)) && wanted >= p {
        // One cluster per distinct vector: exact up to the quantization cell.
        return Ok(KMeansResult {
            centres: points.means.clone(),
            assignment: (0..p as u32).collect(),
            iterations: 0,
            split_rounds: 0,
            objective: 0.0,
            weighted_error: 0.0,
            searches: 0,
            skipped: 0,
        });
    }
    let amax_sqrt = (0..p).map(|q| points.axis(q).iter().copied().fold(0f32, f32::max).sqrt()).collect();
    let mut st = State {
        pts: points,
        gpu,
        progress,
        n,
        labels: options.labels.clone(),
        centres: vec![0.5; n],
        assign: vec![0; p],
        upper: vec![f32::INFINITY; p],
        lower: vec![0.0; p],
        amax_sqrt,
        stats: Vec::new(),
        order: Vec::new(),
        start: Vec::new(),
        iterations: 0,
        searches: 0,
        skipped: 0,
    };
    if let ClusterTarget::Clusters(k) = options.target
        && k >= GRID_SEED_MIN_CLUSTERS
        && let Some((cells, assign)) = grid_seed(points, k)
    {
        st.centres = vec![0.0; cells * n];
        st.assign = assign;
    }
    let initial = options.initial_centres.as_ref().filter(|c| !c.is_empty() && c.len() % n == 0);
    if let Some(c) = initial {
        // Start from given centres: the first assignment searches every point.
        st.centres = c.clone();
        st.assign()?;
    }
    let mut rng = SplitMix64(options.seed);
    let mut objective = st.update();
    let done = |st: &State<'_>| match options.target {
        ClusterTarget::Clusters(k) => st.k() >= k,
        ClusterTarget::Error(e) => st.weighted_error() < e || st.k() >= options.max_clusters,
    };
    progress.begin("split", wanted.min(p) as u64);
    let mut rounds = 0;
    while initial.is_none() && !done(&st) {
        if progress.cancelled() {
            return Err(TransformError::Cancelled);
        }
        let k = st.k();
        // Grow by a fraction per round (splitting everything at once gives worse optima).
        let grow = (((k as f64) * options.growth).ceil() as usize).clamp(1, k);
        let want = match options.target {
            ClusterTarget::Clusters(t) => (t - k).min(grow),
            ClusterTarget::Error(_) => grow.min(options.max_clusters - k),
        };
        if st.split(want, &mut rng) == 0 {
            break;
        }
        rounds += 1;
        for _ in 0..options.iterations_per_split.max(1) {
            objective = st.lloyd()?.1;
        }
        progress.advance((st.k() - k) as u64);
        progress.message(&format!("K = {}, weighted error {:.5}", st.k(), st.weighted_error()));
    }
    progress.end();
    progress.begin("lloyd", options.max_iterations as u64);
    for i in 0..options.max_iterations {
        if progress.cancelled() {
            return Err(TransformError::Cancelled);
        }
        let prev = objective;
        let (changed, obj) = st.lloyd()?;
        objective = obj;
        progress.advance(1);
        let change = if prev > 0.0 { (prev - obj) / prev } else { 0.0 };
        progress.message(&format!(
            "iteration {}, {changed} of {p} points changed, objective change {change:.2e}",
            i + 1
        ));
        if changed == 0 || prev - obj <= options.tolerance * prev {
            break;
        }
    }
    progress.end();
    // Make the assignment final (the last update may have moved centres) and drop empty
    // clusters.
    if st.assign()? > 0 {
        objective = st.update();
    } else {
        st.group();
    }
    let k = st.k();
    let mut remap = vec![u32::MAX; k];
    let mut centres = Vec::with_capacity(k * n);
    for (c, r) in remap.iter_mut().enumerate() {
        if st.start[c + 1] > st.start[c] {
            *r = (centres.len() / n) as u32;
            centres.extend_from_slice(&st.centres[c * n..(c + 1) * n]);
        }
    }
    let assignment: Vec<u32> = st.assign.iter().map(|&a| remap[a as usize]).collect();
    let weighted_error = recompute_error(points, &centres, &assignment);
    Ok(KMeansResult {
        centres,
        assignment,
        iterations: st.iterations,
        split_rounds: rounds,
        objective,
        weighted_error,
        searches: st.searches,
        skipped: st.skipped,
    })
}

fn recompute_error(points: &WeightedPoints, centres: &[f32], assignment: &[u32]) -> f64 {
    let n = points.dims;
    let parts: Vec<(f64, f64)> = (0..points.len().div_ceil(CHUNK))
        .into_par_iter()
        .map(|ci| {
            let (mut a, mut w) = (0f64, 0f64);
            for p in ci * CHUNK..((ci + 1) * CHUNK).min(points.len()) {
                let c = &centres[assignment[p] as usize * n..][..n];
                for (i, ci) in c.iter().enumerate() {
                    let wi = points.weight(p, i);
                    a += wi * (points.mean(p)[i] - ci).abs() as f64;
                    w += wi;
                }
            }
            (a, w)
        })
        .collect();
    let (a, w) = parts.iter().fold((0.0, 0.0), |(x, y), (a, w)| (x + a, y + w));
    if w > 0.0 { a / w } else { 0.0 }
}

/// The result of [`plain_lloyd`].
#[derive(Clone, Debug, PartialEq)]
pub struct PlainResult {
    pub centres: Vec<f32>,
    pub ids: Vec<u32>,
    pub iterations: usize,
}

/// The baseline: Lloyd's algorithm on every voxel (no merging), brute-force assignment over
/// all K centres (no index), Forgy seeding (K distinct voxels drawn with `seed`). Same
/// weighted metric and update; for benchmarks only (O(N·K) per iteration).
pub fn plain_lloyd(
    volume: &ResampledVolume,
    weights: &Weights,
    k: usize,
    seed: u64,
    max_iterations: usize,
    tolerance: f64,
    progress: &dyn Progress,
) -> PlainResult {
    let n = volume.channels.len();
    let voxels = volume.grid.voxel_count();
    let data: Vec<&[f32]> = volume.channels.iter().map(|c| c.data.as_slice()).collect();
    let k = k.clamp(1, voxels.max(1));
    if voxels == 0 || n == 0 {
        return PlainResult { centres: Vec::new(), ids: Vec::new(), iterations: 0 };
    }
    // K voxels with distinct vectors (volumes repeat themselves: distinct voxels are not enough).
    let mut rng = SplitMix64(seed);
    let mut seen = std::collections::HashSet::new();
    let mut centres: Vec<f32> = Vec::with_capacity(k * n);
    let mut tries = 0;
    while centres.len() < k * n && tries < 100 * k {
        let v = rng.below(voxels as u64) as usize;
        let vector: Vec<f32> = data.iter().map(|d| d[v]).collect();
        if seen.insert(vector.iter().map(|x| x.to_bits()).collect::<Vec<u32>>()) {
            centres.extend_from_slice(&vector);
        }
        tries += 1;
    }
    let k = centres.len() / n;
    let mut ids = vec![0u32; voxels];
    let mut prev = f64::INFINITY;
    let mut iterations = 0;
    progress.begin("plain lloyd", max_iterations as u64);
    for _ in 0..max_iterations {
        iterations += 1;
        // Assignment: brute force.
        ids.par_chunks_mut(CHUNK).enumerate().for_each(|(ci, out)| {
            for (j, o) in out.iter_mut().enumerate() {
                let v = ci * CHUNK + j;
                let (mut best, mut bi) = (f32::INFINITY, 0u32);
                for c in 0..k {
                    let cc = &centres[c * n..(c + 1) * n];
                    let mut s = 0f32;
                    for i in 0..n {
                        let e = data[i][v] - cc[i];
                        s += weights.get(i, v) * e * e;
                    }
                    if s < best {
                        best = s;
                        bi = c as u32;
                    }
                }
                *o = bi;
            }
        });
        // Update: per fixed chunk partial sums, combined in chunk order.
        let parts: Vec<(Vec<f64>, Vec<f64>)> = ids
            .par_chunks(1 << 18)
            .enumerate()
            .map(|(ci, chunk)| {
                let (mut sw, mut swx) = (vec![0f64; k * n], vec![0f64; k * n]);
                for (j, &c) in chunk.iter().enumerate() {
                    let v = ci * (1 << 18) + j;
                    for i in 0..n {
                        let w = weights.get(i, v) as f64;
                        sw[c as usize * n + i] += w;
                        swx[c as usize * n + i] += w * data[i][v] as f64;
                    }
                }
                (sw, swx)
            })
            .collect();
        let (mut sw, mut swx) = (vec![0f64; k * n], vec![0f64; k * n]);
        for (a, b) in parts {
            sw.iter_mut().zip(a).for_each(|(x, y)| *x += y);
            swx.iter_mut().zip(b).for_each(|(x, y)| *x += y);
        }
        for j in 0..k * n {
            if sw[j] > 0.0 {
                centres[j] = (swx[j] / sw[j]) as f32;
            }
        }
        let obj: f64 = ids
            .par_chunks(1 << 18)
            .enumerate()
            .map(|(ci, chunk)| {
                let mut s = 0f64;
                for (j, &c) in chunk.iter().enumerate() {
                    let v = ci * (1 << 18) + j;
                    for i in 0..n {
                        let e = (data[i][v] - centres[c as usize * n + i]) as f64;
                        s += weights.get(i, v) as f64 * e * e;
                    }
                }
                s
            })
            .collect::<Vec<_>>()
            .iter()
            .sum();
        progress.advance(1);
        if prev.is_finite() && prev - obj <= tolerance * prev {
            break;
        }
        prev = obj;
    }
    progress.end();
    PlainResult { centres, ids, iterations }
}
