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
    // Distinct cells, sorted.
    let mut cells: Vec<u64> = (0..voxels).into_par_iter().map(key).collect();
    cells.par_sort_unstable();
    cells.dedup();
    cells.shrink_to_fit();
    let p = cells.len();
    let point_of_voxel: Vec<u32> = (0..voxels)
        .into_par_iter()
        .map(|v| cells.binary_search(&key(v)).expect("every voxel's cell is in the list") as u32)
        .collect();
    drop(cells);

    // Group voxels by point (counting sort, in voxel order), then accumulate each point in
    // parallel, each in a fixed order.
    let mut start = vec![0u32; p + 1];
    for &q in &point_of_voxel {
        start[q as usize + 1] += 1;
    }
    for i in 0..p {
        start[i + 1] += start[i];
    }
    let mut fill = start.clone();
    let mut order = vec![0u32; voxels];
    for (v, &q) in point_of_voxel.iter().enumerate() {
        order[fill[q as usize] as usize] = v as u32;
        fill[q as usize] += 1;
    }
    drop(fill);

    let mut means = vec![0f32; p * n];
    let mut axis = vec![0f32; p * n];
    let counts: Vec<u32> = (0..p).map(|q| start[q + 1] - start[q]).collect();
    means.par_chunks_mut(n).zip(axis.par_chunks_mut(n)).enumerate().for_each(|(q, (m, a))| {
        let members = &order[start[q] as usize..start[q + 1] as usize];
        for i in 0..n {
            let (mut sw, mut swx, mut sx) = (0f64, 0f64, 0f64);
            for &v in members {
                let (w, x) = (weights.get(i, v as usize) as f64, channels[i][v as usize] as f64);
                sw += w;
                swx += w * x;
                sx += x;
            }
            let c = members.len() as f64;
            m[i] = if sw > 0.0 { swx / sw } else { sx / c } as f32;
            a[i] = (sw / c) as f32;
        }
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
