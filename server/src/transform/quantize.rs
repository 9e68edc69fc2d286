//! Quantization and merging: voxels whose intensity vectors fall into the same cell of a
//! `bits`-per-modality grid become one weighted point.
//!
//! A point keeps, per modality, the sum of its voxels' weights `W_i = Σ w_i` and the
//! weighted mean of their exact intensities `m_i = Σ w_i x_i / W_i`. Because
//! `Σ_v w_i (x_i − c)² = W_i (m_i − c)² + Σ_v w_i (x_i − m_i)²`, clustering the points with
//! weights `W` minimizes exactly the voxel objective under the one constraint that voxels of
//! one cell share a cluster, and the weighted centroid of a cluster of points equals the
//! weighted mean of its voxels.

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
}

/// Quantizes `volume`'s vectors with `bits` per modality and merges equal cells.
/// Points are ordered by cell index, so the result does not depend on threads.
pub fn merge(volume: &ResampledVolume, weights: &Weights, bits: u32) -> Result<Merged, TransformError> {
    let n = volume.channels.len();
    let voxels = volume.grid.voxel_count();
    if voxels > u32::MAX as usize {
        return Err(TransformError::TooManyVoxels { voxels: voxels as u64, limit: u32::MAX as u64 });
    }
    let bits = effective_bits(bits, n);
    let levels = (1u64 << bits) as f32;
    let max_q = (1u64 << bits) - 1;
    let channels: Vec<&[f32]> = volume.channels.iter().map(|c| c.data.as_slice()).collect();
    let key = |v: usize| -> u64 {
        let mut k = 0u64;
        for (i, c) in channels.iter().enumerate() {
            let x = c[v];
            let x = if x.is_nan() { 0.0 } else { x };
            let q = ((x * levels) as i64).clamp(0, max_q as i64) as u64;
            k |= q << (bits as usize * i);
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
    point_of_voxel.par_chunks_mut(BLOCK).zip(local.par_iter()).for_each(|(ids, block_cells)| {
        let remap: Vec<u32> = block_cells
            .iter()
            .map(|k| cells.binary_search(k).expect("a block's cells are among all cells") as u32)
            .collect();
        ids.iter_mut().for_each(|i| *i = remap[*i as usize]);
    });
    drop(local);
    drop(cells);

    // 3. Per point: Σ w, Σ w·x, count. Summed per fixed group of consecutive voxels, groups
    //    added in order (deterministic); groups keep their own P-sized sums, so with many
    //    points one group is used.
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
    Ok(Merged { points: WeightedPoints { dims: n, means, axis, counts }, point_of_voxel, bits })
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
    fn bits_shrink_with_many_modalities() {
        assert_eq!(effective_bits(10, 3), 10);
        assert_eq!(effective_bits(10, 7), 9);
        assert_eq!(effective_bits(10, 16), 4);
    }
}
