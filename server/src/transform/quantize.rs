//! Quantization and merging: voxels whose intensity vectors fall into the same cell of a
//! `bits`-per-modality grid become one weighted point.
//!
//! A point keeps, per modality, the sum of its voxels' weights `W_i = Σ w_i` and the
//! weighted mean of their exact intensities `m_i = Σ w_i x_i / W_i`. Because
//! `Σ_v w_i (x_i − c)² = W_i (m_i − c)² + Σ_v w_i (x_i − m_i)²`, clustering the points with
//! weights `W` minimizes exactly the voxel objective under the one constraint that voxels of
//! one cell share a cluster, and the weighted centroid of a cluster of points equals the
//! weighted mean of its voxels.

use std::sync::atomic::{AtomicU64, Ordering};

use rayon::prelude::*;

use crate::volume::ResampledVolume;

use super::TransformError;
use super::weights::Weights;

/// Default bits per modality of the quantization grid.
pub const DEFAULT_QUANT_BITS: u32 = 10;

/// The merged points.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct WeightedPoints {
    /// Modalities per point.
    pub dims: usize,
    /// `len × dims`: weighted mean intensity of the merged voxels per modality.
    pub means: Vec<f32>,
    /// `len × dims`: mean weight of the merged voxels per modality (`W_i / count`). This is
    /// the point's axis weight in the distance; the objective uses `count × axis`.
    pub axis: Vec<f32>,
    /// Voxels merged into each point.
    pub counts: Vec<u32>,
}

impl WeightedPoints {
    pub fn len(&self) -> usize {
        self.counts.len()
    }

    pub fn is_empty(&self) -> bool {
        self.counts.is_empty()
    }

    #[inline]
    pub fn mean(&self, p: usize) -> &[f32] {
        &self.means[p * self.dims..(p + 1) * self.dims]
    }

    #[inline]
    pub fn axis(&self, p: usize) -> &[f32] {
        &self.axis[p * self.dims..(p + 1) * self.dims]
    }

    /// Total weight `W_i` of modality `i` of point `p`.
    #[inline]
    pub fn weight(&self, p: usize, i: usize) -> f64 {
        self.axis[p * self.dims + i] as f64 * self.counts[p] as f64
    }

    /// Points built directly (tests, benchmarks): one point per row of `means`.
    pub fn from_rows(dims: usize, means: Vec<f32>, axis: Vec<f32>, counts: Vec<u32>) -> WeightedPoints {
        assert_eq!(means.len(), counts.len() * dims);
        assert_eq!(axis.len(), counts.len() * dims);
        WeightedPoints { dims, means, axis, counts }
    }
}

/// Bits per modality actually used: at most `requested`, and at most `64 / n` so that a
/// cell index fits one u64.
pub fn effective_bits(requested: u32, modalities: usize) -> u32 {
    requested.min((64 / modalities.max(1)) as u32).max(1)
}

/// Voxels per block of the merge.
const BLOCK: usize = 1 << 20;
/// Groups summed apart in the accumulation, and the memory they may take.
const GROUPS: usize = 8;
const GROUP_BYTES: usize = 256 << 20;

/// The merged points and, per voxel, the index of its point.
pub struct Merged {
    pub points: WeightedPoints,
    pub point_of_voxel: Vec<u32>,
    /// Bits per modality used.
    pub bits: u32,
    /// Bits per modality asked for (after [`effective_bits`]) and the distinct vectors there;
    /// `bits` is lower where that count exceeded the point budget (adaptive quantization).
    pub requested_bits: u32,
    pub distinct_at_requested: usize,
}

/// Quantizes `volume`'s vectors with `bits` per modality and merges equal cells.
/// Points are ordered by cell index, so the result does not depend on threads.
pub fn merge(volume: &ResampledVolume, weights: &Weights, bits: u32) -> Result<Merged, TransformError> {
    merge_bounded(volume, weights, bits, usize::MAX)
}

/// The cell of a `bits`-per-modality key in a grid of `coarse` bits per modality.
fn coarsen_key(key: u64, n: usize, bits: u32, coarse: u32) -> u64 {
    let (b, shift) = (bits as usize, bits - coarse);
    let mask = (1u64 << bits) - 1;
    let mut out = 0u64;
    for i in 0..n {
        out |= ((key >> (b * i) & mask) >> shift) << (coarse as usize * i);
    }
    out
}

/// [`merge`] with adaptive quantization: where `bits` per modality would give more than
/// `max_points` distinct vectors (noisy float data: nearly one per voxel), the finest grid
/// with at most `max_points` occupied cells is used instead. The count per coarser grid comes
/// from the distinct cells already found (no second pass over the voxels to choose), and the
/// per-point sums, the memory that scales with the point count, are only ever made for the
/// chosen grid. What the coarser cells cost in error is bounded by the voxel refinement of the
/// clustering (`kmeans` then assigns voxels, not cells).
pub fn merge_bounded(
    volume: &ResampledVolume,
    weights: &Weights,
    bits: u32,
    max_points: usize,
) -> Result<Merged, TransformError> {
    let n = volume.channels.len();
    let requested = effective_bits(bits, n);
    let mut m = merge_at(volume, weights, requested, max_points)?;
    m.requested_bits = requested;
    Ok(m)
}

fn merge_at(
    volume: &ResampledVolume,
    weights: &Weights,
    bits: u32,
    max_points: usize,
) -> Result<Merged, TransformError> {
    let key_bits = bits as usize * volume.channels.len();
    // The bitmap pays where it is not much bigger than the voxels' own buffers.
    if key_bits <= BITMAP_MAX_KEY_BITS as usize && (1u64 << key_bits) <= 64 * volume.grid.voxel_count() as u64
    {
        merge_bitmap(volume, weights, bits, max_points)
    } else {
        merge_sorted(volume, weights, bits, max_points)
    }
}

/// Longest cell index (bits per modality × modalities) merged with a bitmap of the occupied
/// cells instead of a sort: 2³⁰ bits are 128 MiB (10 bits × 3 modalities). The bitmap is
/// used only with at least one voxel per 64 of its bits (the noisy 25 M-voxel set: yes;
/// 7 M voxels of 8-bit MRI at 10 bits × 3: no, they sort as before).
const BITMAP_MAX_KEY_BITS: u32 = 30;

/// A bitmap over the cells of a grid, set from several threads.
struct CellBitmap {
    words: Vec<AtomicU64>,
}

impl CellBitmap {
    fn new(key_bits: u32) -> CellBitmap {
        let len = (1usize << key_bits).div_ceil(64);
        CellBitmap { words: (0..len).map(|_| AtomicU64::new(0)).collect() }
    }

    #[inline]
    fn set(&self, key: u32) {
        let (w, bit) = (key as usize / 64, 1u64 << (key % 64));
        // Most cells are set many times on smooth data: read before the locked write.
        if self.words[w].load(Ordering::Relaxed) & bit == 0 {
            self.words[w].fetch_or(bit, Ordering::Relaxed);
        }
    }

    fn count(&self) -> usize {
        self.words.par_iter().map(|w| w.load(Ordering::Relaxed).count_ones() as usize).sum()
    }

    /// The same cells on a grid of `coarse` bits per modality (from `bits`).
    fn coarsen(&self, n: usize, bits: u32, coarse: u32) -> CellBitmap {
        let out = CellBitmap::new(coarse * n as u32);
        self.words.par_iter().enumerate().for_each(|(i, w)| {
            let mut m = w.load(Ordering::Relaxed);
            while m != 0 {
                let key = (i * 64) as u64 + m.trailing_zeros() as u64;
                out.set(coarsen_key(key, n, bits, coarse) as u32);
                m &= m - 1;
            }
        });
        out
    }

    /// Per word, the set bits in the words before it: the rank of a key is its point number
    /// (points ordered by cell index, as the sorting merge orders them).
    fn ranks(&self) -> Vec<u32> {
        let counts: Vec<u32> =
            self.words.par_iter().map(|w| w.load(Ordering::Relaxed).count_ones()).collect();
        let mut acc = 0u32;
        counts
            .into_iter()
            .map(|c| {
                let r = acc;
                acc += c;
                r
            })
            .collect()
    }

    #[inline]
    fn rank(&self, ranks: &[u32], key: u32) -> u32 {
        let (w, b) = (key as usize / 64, key % 64);
        let below = self.words[w].load(Ordering::Relaxed) & ((1u64 << b) - 1);
        ranks[w] + below.count_ones()
    }
}

/// The cell of a normalized value on a grid of `levels` cells per axis (NaN in cell 0).
fn cell_of(x: f32, levels: f32, max_q: u64) -> u64 {
    let x = if x.is_nan() { 0.0 } else { x };
    ((x * levels) as i64).clamp(0, max_q as i64) as u64
}

/// [`merge_sorted`] for short cell indices: the occupied cells are marked in a bitmap (one
/// pass over the voxels, no sort), the distinct count at every coarser grid comes from the
/// bitmap's set bits, and a voxel's point number is the rank of its cell among the occupied
/// ones. The same points in the same order as the sorting merge.
fn merge_bitmap(
    volume: &ResampledVolume,
    weights: &Weights,
    bits: u32,
    max_points: usize,
) -> Result<Merged, TransformError> {
    let n = volume.channels.len();
    let voxels = volume.grid.voxel_count();
    if voxels > u32::MAX as usize {
        return Err(TransformError::TooManyVoxels { voxels: voxels as u64, limit: u32::MAX as u64 });
    }
    let levels = (1u64 << bits) as f32;
    let max_q = (1u64 << bits) - 1;
    let channels: Vec<&[f32]> = volume.channels.iter().map(|c| c.data.as_slice()).collect();
    // Each voxel's cell index, in the buffer that ends as its point number.
    let mut point_of_voxel = vec![0u32; voxels];
    let fine = CellBitmap::new(bits * n as u32);
    point_of_voxel.par_chunks_mut(BLOCK).enumerate().for_each(|(b, keys)| {
        for (o, k) in keys.iter_mut().enumerate() {
            let v = b * BLOCK + o;
            let mut key = 0u32;
            for (i, c) in channels.iter().enumerate() {
                key |= (cell_of(c[v], levels, max_q) as u32) << (bits as usize * i);
            }
            *k = key;
            fine.set(key);
        }
    });
    let distinct = fine.count();
    let (mut used, mut used_bits, mut p) = (fine, bits, distinct);
    if distinct > max_points && bits > 1 {
        // Adaptive quantization: the finest coarser grid whose occupied cells fit the budget.
        let mut coarse = bits - 1;
        loop {
            used = used.coarsen(n, used_bits, coarse);
            (used_bits, p) = (coarse, used.count());
            if p <= max_points || coarse == 1 {
                break;
            }
            coarse -= 1;
        }
        // The cell of every voxel on that grid (a power-of-two grid: the fine cell's bits
        // shifted, exactly the cell the coarse quantization of the value gives).
        point_of_voxel.par_iter_mut().for_each(|k| *k = coarsen_key(*k as u64, n, bits, used_bits) as u32);
    }
    let ranks = used.ranks();
    point_of_voxel.par_iter_mut().for_each(|k| *k = used.rank(&ranks, *k));
    drop(ranks);
    drop(used);
    let mut m = accumulate(volume, weights, point_of_voxel, p, used_bits);
    m.distinct_at_requested = distinct;
    Ok(m)
}

/// The merge by sorting `(cell, voxel)` pairs, for any cell-index length.
fn merge_sorted(
    volume: &ResampledVolume,
    weights: &Weights,
    bits: u32,
    max_points: usize,
) -> Result<Merged, TransformError> {
    let n = volume.channels.len();
    let voxels = volume.grid.voxel_count();
    if voxels > u32::MAX as usize {
        return Err(TransformError::TooManyVoxels { voxels: voxels as u64, limit: u32::MAX as u64 });
    }
    let levels = (1u64 << bits) as f32;
    let max_q = (1u64 << bits) - 1;
    let channels: Vec<&[f32]> = volume.channels.iter().map(|c| c.data.as_slice()).collect();
    let key = |v: usize| -> u64 {
        let mut k = 0u64;
        for (i, c) in channels.iter().enumerate() {
            k |= cell_of(c[v], levels, max_q) << (bits as usize * i);
        }
        k
    };
    // 1. Per block of voxels: sort (cell, voxel) pairs, number the block's distinct cells and
    //    write each voxel's block-local number. Blocks are fixed, so nothing depends on threads.
    let mut point_of_voxel = vec![0u32; voxels];
    let local: Vec<Vec<u64>> = point_of_voxel
        .par_chunks_mut(BLOCK)
        .enumerate()
        .map(|(b, ids)| {
            let base = b * BLOCK;
            let mut pairs: Vec<(u64, u32)> = (0..ids.len()).map(|o| (key(base + o), o as u32)).collect();
            pairs.sort_unstable_by_key(|p| p.0);
            let mut cells = Vec::new();
            for &(k, o) in &pairs {
                if cells.last() != Some(&k) {
                    cells.push(k);
                }
                ids[o as usize] = (cells.len() - 1) as u32;
            }
            cells
        })
        .collect();
    // 2. All distinct cells, sorted; each block's numbers become global ones.
    let mut cells: Vec<u64> = local.concat();
    cells.par_sort_unstable();
    cells.dedup();
    let p = cells.len();
    if p > max_points && bits > 1 {
        // Adaptive quantization: the finest coarser grid whose occupied cells fit the budget.
        drop(local);
        drop(point_of_voxel);
        let mut coarse = bits - 1;
        while coarse > 1 {
            let mut c: Vec<u64> = cells.par_iter().map(|&k| coarsen_key(k, n, bits, coarse)).collect();
            c.par_sort_unstable();
            c.dedup();
            if c.len() <= max_points {
                break;
            }
            coarse -= 1;
        }
        drop(cells);
        let mut m = merge_sorted(volume, weights, coarse, usize::MAX)?;
        m.distinct_at_requested = p;
        return Ok(m);
    }
    point_of_voxel.par_chunks_mut(BLOCK).zip(local.par_iter()).for_each(|(ids, block_cells)| {
        let remap: Vec<u32> = block_cells
            .iter()
            .map(|k| cells.binary_search(k).expect("a block's cells are among all cells") as u32)
            .collect();
        ids.iter_mut().for_each(|i| *i = remap[*i as usize]);
    });
    drop(local);
    drop(cells);

    Ok(accumulate(volume, weights, point_of_voxel, p, bits))
}

/// Step 3 of a merge: per point `Σ w`, `Σ w·x` and the count, from each voxel's point.
fn accumulate(
    volume: &ResampledVolume,
    weights: &Weights,
    point_of_voxel: Vec<u32>,
    p: usize,
    bits: u32,
) -> Merged {
    let n = volume.channels.len();
    let voxels = point_of_voxel.len();
    let channels: Vec<&[f32]> = volume.channels.iter().map(|c| c.data.as_slice()).collect();
    // Summed per fixed group of consecutive voxels, groups added in order (deterministic);
    // groups keep their own P-sized sums, so with many points one group is used.
    let groups = if p * n * 16 * GROUPS <= GROUP_BYTES { GROUPS } else { 1 };
    let per_group = voxels.div_ceil(groups);
    type Sums = (Vec<f64>, Vec<f64>, Vec<u32>);
    let partial: Vec<Sums> = (0..groups)
        .into_par_iter()
        .map(|g| {
            let (mut sw, mut swx, mut cnt) = (vec![0f64; p * n], vec![0f64; p * n], vec![0u32; p]);
            for v in g * per_group..((g + 1) * per_group).min(voxels) {
                let q = point_of_voxel[v] as usize;
                cnt[q] += 1;
                for (i, c) in channels.iter().enumerate() {
                    let w = weights.get(i, v) as f64;
                    sw[q * n + i] += w;
                    swx[q * n + i] += w * c[v] as f64;
                }
            }
            (sw, swx, cnt)
        })
        .collect();
    let mut it = partial.into_iter();
    let (mut sw, mut swx, mut counts) = it.next().unwrap_or_default();
    for (a, b, c) in it {
        sw.par_iter_mut().zip(a).for_each(|(x, y)| *x += y);
        swx.par_iter_mut().zip(b).for_each(|(x, y)| *x += y);
        counts.iter_mut().zip(c).for_each(|(x, y)| *x += y);
    }
    let mut means = vec![0f32; p * n];
    let mut axis = vec![0f32; p * n];
    means.par_iter_mut().zip(axis.par_iter_mut()).enumerate().for_each(|(j, (m, a))| {
        let c = counts[j / n].max(1) as f64;
        // Weights are positive (the options forbid 0), so sw > 0 for every point.
        *m = if sw[j] > 0.0 { swx[j] / sw[j] } else { 0.0 } as f32;
        *a = (sw[j] / c) as f32;
    });
    Merged {
        points: WeightedPoints { dims: n, means, axis, counts },
        point_of_voxel,
        bits,
        requested_bits: bits,
        distinct_at_requested: p,
    }
}

/// A weighted coreset of `points`: the points merged again on a grid of `bits` per modality
/// (their means quantized), with the same weighted-mean rule, so that clustering the coreset
/// minimizes the points' objective under the constraint that points of one coarse cell share
/// a cluster. Returns the coreset (ordered by cell) and the coreset point of every point.
pub fn coarsen(points: &WeightedPoints, bits: u32) -> (WeightedPoints, Vec<u32>) {
    let n = points.dims;
    let bits = effective_bits(bits, n);
    let levels = (1u64 << bits) as f32;
    let max_q = ((1u64 << bits) - 1) as i64;
    let mut keyed: Vec<(u64, u32)> = (0..points.len())
        .into_par_iter()
        .map(|p| {
            let mut k = 0u64;
            for (i, &x) in points.mean(p).iter().enumerate() {
                k |= (((x * levels) as i64).clamp(0, max_q) as u64) << (bits as usize * i);
            }
            (k, p as u32)
        })
        .collect();
    keyed.par_sort_unstable();
    let mut of_point = vec![0u32; points.len()];
    let (mut sw, mut swx, mut counts) = (Vec::new(), Vec::new(), Vec::<u32>::new());
    for (j, &(k, p)) in keyed.iter().enumerate() {
        if j == 0 || keyed[j - 1].0 != k {
            sw.extend(std::iter::repeat_n(0f64, n));
            swx.extend(std::iter::repeat_n(0f64, n));
            counts.push(0);
        }
        let q = counts.len() - 1;
        of_point[p as usize] = q as u32;
        counts[q] = counts[q].saturating_add(points.counts[p as usize]);
        for i in 0..n {
            let w = points.weight(p as usize, i);
            sw[q * n + i] += w;
            swx[q * n + i] += w * points.mean(p as usize)[i] as f64;
        }
    }
    let means = (0..sw.len()).map(|j| if sw[j] > 0.0 { (swx[j] / sw[j]) as f32 } else { 0.0 }).collect();
    let axis = (0..sw.len()).map(|j| (sw[j] / counts[j / n].max(1) as f64) as f32).collect();
    (WeightedPoints { dims: n, means, axis, counts }, of_point)
}

/// The finest grid (bits per modality, at most `bits`) on which `points` occupy at most
/// `max_cells` cells, with that count; `None` when even one bit gives more.
pub fn bits_for_cells(points: &WeightedPoints, bits: u32, max_cells: usize) -> Option<u32> {
    let n = points.dims;
    let mut b = effective_bits(bits, n);
    while b >= 1 {
        let levels = (1u64 << b) as f32;
        let max_q = ((1u64 << b) - 1) as i64;
        let mut keys: Vec<u64> = (0..points.len())
            .into_par_iter()
            .map(|p| {
                let mut k = 0u64;
                for (i, &x) in points.mean(p).iter().enumerate() {
                    k |= (((x * levels) as i64).clamp(0, max_q) as u64) << (b as usize * i);
                }
                k
            })
            .collect();
        keys.par_sort_unstable();
        keys.dedup();
        if keys.len() <= max_cells {
            return Some(b);
        }
        b -= 1;
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::volume::{Channel, ReferenceGrid, VoxelType};

    fn volume(chans: Vec<Vec<f32>>) -> ResampledVolume {
        let n = chans[0].len();
        ResampledVolume {
            name: "t".into(),
            grid: ReferenceGrid { dims: [n, 1, 1], spacing: [1.0; 3], origin: [0.0; 3] },
            channels: chans
                .into_iter()
                .enumerate()
                .map(|(i, data)| Channel {
                    name: format!("m{i}"),
                    data,
                    window: [0.0, 1.0],
                    value_range: [0.0, 1.0],
                    unit: None,
                    labels: false,
                    source_type: VoxelType::F32,
                })
                .collect(),
        }
    }

    #[test]
    fn equal_cells_merge_with_weighted_means() {
        let v = volume(vec![vec![0.5, 0.5001, 0.9, 0.5], vec![0.1, 0.1, 0.2, 0.1]]);
        let w = Weights::PerVoxel(vec![vec![1.0, 3.0, 1.0, 2.0], vec![1.0; 4]]);
        let m = merge(&v, &w, 10).unwrap();
        assert_eq!(m.points.len(), 2);
        assert_eq!(m.point_of_voxel, vec![0, 0, 1, 0]);
        assert_eq!(m.points.counts, vec![3, 1]);
        let expect = (0.5 * 1.0 + 0.5001 * 3.0 + 0.5 * 2.0) / 6.0;
        assert!((m.points.mean(0)[0] as f64 - expect).abs() < 1e-7);
        assert!((m.points.weight(0, 0) - 6.0).abs() < 1e-6);
        assert_eq!(m.points.axis(1), &[1.0, 1.0]);
    }

    #[test]
    fn too_many_cells_choose_a_coarser_grid_and_keep_the_means() {
        // 64 voxels on a ramp: 64 cells at 10 bits, 4 at 2 bits.
        let ramp: Vec<f32> = (0..64).map(|i| i as f32 / 64.0).collect();
        let v = volume(vec![ramp.clone(), ramp.iter().map(|x| 1.0 - x).collect()]);
        let w = Weights::Uniform(vec![1.0, 2.0]);
        let full = merge(&v, &w, 10).unwrap();
        assert_eq!((full.points.len(), full.bits), (64, 10));
        let m = merge_bounded(&v, &w, 10, 20).unwrap();
        assert_eq!((m.requested_bits, m.distinct_at_requested), (10, 64));
        assert!(m.points.len() <= 20 && m.bits < 10, "{} points at {} bits", m.points.len(), m.bits);
        // The finest grid that fits: one bit more would not.
        assert!(merge_bounded(&v, &w, m.bits + 1, usize::MAX).unwrap().points.len() > 20);
        // Each point's mean is the mean of its voxels; weights add up.
        let total: f64 = (0..m.points.len()).map(|p| m.points.weight(p, 1)).sum();
        assert!((total - 128.0).abs() < 1e-9);
        for p in 0..m.points.len() {
            let members: Vec<usize> = (0..64).filter(|&x| m.point_of_voxel[x] as usize == p).collect();
            let mean = members.iter().map(|&x| ramp[x] as f64).sum::<f64>() / members.len() as f64;
            assert!((m.points.mean(p)[0] as f64 - mean).abs() < 1e-6);
        }
        // Coarsening the full points gives the same as merging coarsely.
        let (c, of) = coarsen(&full.points, m.bits);
        assert_eq!(c.counts, m.points.counts);
        assert_eq!(of.len(), 64);
        for (a, b) in c.means.iter().zip(&m.points.means) {
            assert!((a - b).abs() < 1e-6);
        }
        assert_eq!(bits_for_cells(&full.points, 10, 20), Some(m.bits));
    }

    #[test]
    fn bitmap_and_sorting_merges_give_the_same_points() {
        let mut s = 0x9e3779b97f4a7c15u64;
        let mut r = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 40) as f32 / (1u64 << 24) as f32
        };
        // Three noisy modalities, a few values outside [0, 1] and exactly on cell edges.
        let mut chans: Vec<Vec<f32>> = (0..3).map(|_| (0..6000).map(|_| r() * 1.2 - 0.1).collect()).collect();
        chans[0][..4].copy_from_slice(&[0.0, 1.0, 0.5, 0.25]);
        let v = volume(chans);
        let w = Weights::PerVoxel((0..3).map(|_| (0..6000).map(|_| 0.01 + r()).collect()).collect());
        for max in [usize::MAX, 4000, 700, 30, 1] {
            let a = merge_bitmap(&v, &w, 10, max).unwrap();
            let b = merge_sorted(&v, &w, 10, max).unwrap();
            assert_eq!((a.bits, a.distinct_at_requested), (b.bits, b.distinct_at_requested), "max {max}");
            assert_eq!(a.point_of_voxel, b.point_of_voxel, "max {max}");
            assert_eq!(a.points, b.points, "max {max}");
            assert!(a.points.len() <= max || a.bits == 1);
        }
        // Two modalities at 10 bits take the bitmap path too.
        let two = volume(v.channels[..2].iter().map(|c| c.data.clone()).collect());
        let w2 = Weights::Uniform(vec![1.0, 1.0]);
        assert_eq!(
            merge(&two, &w2, 10).unwrap().points,
            merge_sorted(&two, &w2, 10, usize::MAX).unwrap().points
        );
    }

    #[test]
    fn bits_shrink_with_many_modalities() {
        assert_eq!(effective_bits(10, 3), 10);
        assert_eq!(effective_bits(10, 7), 9);
        assert_eq!(effective_bits(10, 16), 4);
    }
}
