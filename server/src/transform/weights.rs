//! Illumination-aware weights (paper §4): per voxel and per modality, the factor `w_i` of the
//! weighted distance `Σ w_i (x_i − c_i)²`.
//!
//! - **occlusion**: `1 − occ_i(x)`, where `occ_i(x)` is the fraction of the voxels within
//!   radius `r` of x whose modality-i intensity lies within `±δ` of x's.
//! - **boundary**: the gradient magnitude of modality i, normalized (see [`boundary_weights`]).
//! - **user**: a constant factor per modality.
//!
//! Schemes combine by product; the product of the spatial schemes is floored at
//! `min_weight` (> 0) so that no voxel drops out of the distance entirely (a voxel whose
//! weights are all zero would be equally close to every centre and would make the weighted
//! mean of a cluster of such voxels undefined).
//!
//! ## The occlusion approximation
//!
//! A naive count visits `(2r+1)³` neighbours per voxel and modality. Instead:
//!
//! 1. **Neighbourhood = cube.** The radius-r neighbourhood is the cube of side `2r+1`
//!    centred on the voxel (not a ball), clipped to the grid; `n_r` is the number of grid
//!    voxels in the clipped cube. A cube is separable, which is what makes step 3 cheap.
//! 2. **Intensity window by bins.** Intensities are binned into `B = ⌈1/δ⌉` bins of width δ.
//!    For x in bin b at fraction f inside it, the window `[x−δ, x+δ]` covers all of bin b,
//!    a fraction `1−f` of bin b−1 and `f` of bin b+1, so
//!    `n_o ≈ C_b + (1−f)·C_{b−1} + f·C_{b+1}`, with `C_b` the number of neighbours in bin b
//!    (exact when the intensities are uniform within a bin; the window keeps its width 2δ).
//! 3. **Counting by separable box sums.** `C_b` at every voxel is a box sum of the indicator
//!    volume `[bin = b]`: a running sum along x, then along y (per slice), then a running sum
//!    of slices along z. That is O(1) per voxel and bin whatever r is, so the whole weight costs
//!    O(B · N) simple additions instead of O(N · (2r+1)³). Bins absent from a slab's slices
//!    are skipped, and each voxel only gathers the three bins it needs.
//! 4. **Histograms where they fit.** With at most 32 bins and r ≤ 2 (the counts fit a byte;
//!    the defaults), the box sums run once over per-voxel B-byte histograms instead of once
//!    per bin (the window's histogram slides along x; rows and slices add as byte vectors):
//!    the same integer counts, combined in the same order, so the same weights bit for bit,
//!    several times faster on noisy data, where every bin occurs in every slice.
//!
//! Work is split into slabs of z-slices (with an r-slice halo) processed in parallel; every
//! voxel's value depends only on integer counts, so the result does not depend on threads.

use std::fmt;
use std::str::FromStr;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::volume::ResampledVolume;

use super::TransformError;

/// Which spatial weights to use: `none`, `occlusion`, `boundary` or `occlusion,boundary`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct WeightScheme {
    pub occlusion: bool,
    pub boundary: bool,
}

impl WeightScheme {
    pub const NONE: WeightScheme = WeightScheme { occlusion: false, boundary: false };

    pub fn is_none(&self) -> bool {
        !self.occlusion && !self.boundary
    }
}

impl FromStr for WeightScheme {
    type Err = TransformError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let mut scheme = WeightScheme::NONE;
        let bad = || TransformError::InvalidParameter {
            name: "weights",
            value: s.to_string(),
            reason: "expected none, occlusion, boundary or occlusion,boundary".into(),
        };
        let parts: Vec<&str> = s.split(',').map(str::trim).collect();
        for p in &parts {
            match p.to_ascii_lowercase().as_str() {
                "none" if parts.len() == 1 => {}
                "occlusion" => scheme.occlusion = true,
                "boundary" => scheme.boundary = true,
                _ => return Err(bad()),
            }
        }
        Ok(scheme)
    }
}

impl fmt::Display for WeightScheme {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match (self.occlusion, self.boundary) {
            (false, false) => f.write_str("none"),
            (true, false) => f.write_str("occlusion"),
            (false, true) => f.write_str("boundary"),
            (true, true) => f.write_str("occlusion,boundary"),
        }
    }
}

/// Default neighbourhood radius of the occlusion weight, in voxels.
pub const DEFAULT_OCCLUSION_RADIUS: usize = 2;
/// Default intensity window half-width δ of the occlusion weight (normalized units).
pub const DEFAULT_OCCLUSION_DELTA: f32 = 0.05;
/// Default floor of the spatial weights.
pub const DEFAULT_MIN_WEIGHT: f32 = 0.01;
/// The gradient magnitude at this percentile maps to a boundary weight of 1.
pub const DEFAULT_BOUNDARY_PERCENTILE: f64 = 0.99;
/// Largest occlusion radius accepted.
pub const MAX_OCCLUSION_RADIUS: usize = 32;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WeightOptions {
    pub scheme: WeightScheme,
    /// Half-side of the occlusion cube, in voxels (1..=32).
    pub occlusion_radius: usize,
    /// Half-width δ of the intensity window, in normalized units (0 < δ ≤ 1).
    pub occlusion_delta: f32,
    /// Gradient-magnitude percentile (over voxels with a nonzero gradient) that maps to 1.
    pub boundary_percentile: f64,
    /// Floor of the product of the spatial weights (> 0).
    pub min_weight: f32,
    /// Per-modality factors by name; modalities not named get 1.
    pub user: Vec<(String, f32)>,
}

impl Default for WeightOptions {
    fn default() -> Self {
        WeightOptions {
            scheme: WeightScheme::NONE,
            occlusion_radius: DEFAULT_OCCLUSION_RADIUS,
            occlusion_delta: DEFAULT_OCCLUSION_DELTA,
            boundary_percentile: DEFAULT_BOUNDARY_PERCENTILE,
            min_weight: DEFAULT_MIN_WEIGHT,
            user: Vec::new(),
        }
    }
}

impl WeightOptions {
    pub fn validate(&self) -> Result<(), TransformError> {
        let bad = |name: &'static str, value: String, reason: &str| {
            Err(TransformError::InvalidParameter { name, value, reason: reason.into() })
        };
        if self.occlusion_radius == 0 || self.occlusion_radius > MAX_OCCLUSION_RADIUS {
            return bad("occlusion-radius", self.occlusion_radius.to_string(), "must be 1..=32 voxels");
        }
        if !(self.occlusion_delta.is_finite() && self.occlusion_delta > 0.0 && self.occlusion_delta <= 1.0) {
            return bad("occlusion-delta", self.occlusion_delta.to_string(), "must be in (0, 1]");
        }
        if !(self.boundary_percentile > 0.0 && self.boundary_percentile <= 1.0) {
            return bad("boundary-percentile", self.boundary_percentile.to_string(), "must be in (0, 1]");
        }
        if !(self.min_weight.is_finite() && self.min_weight > 0.0 && self.min_weight <= 1.0) {
            return bad("min-weight", self.min_weight.to_string(), "must be in (0, 1]");
        }
        for (name, w) in &self.user {
            if !(w.is_finite() && *w > 0.0 && *w <= 1e6) {
                return bad(
                    "user-weights",
                    format!("{name}={w}"),
                    "a factor must be positive, finite and ≤ 1e6",
                );
            }
        }
        Ok(())
    }
}

/// Parses `T1=2,CT=0.5` into (name, factor) pairs.
pub fn parse_user_weights(s: &str) -> Result<Vec<(String, f32)>, TransformError> {
    let mut out: Vec<(String, f32)> = Vec::new();
    for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let bad = |reason: &str| TransformError::InvalidParameter {
            name: "user-weights",
            value: part.to_string(),
            reason: reason.into(),
        };
        let (name, value) = part.split_once('=').ok_or_else(|| bad("expected NAME=FACTOR"))?;
        let name = name.trim();
        if name.is_empty() {
            return Err(bad("empty modality name"));
        }
        let w: f32 = value.trim().parse().map_err(|_| bad("the factor is not a number"))?;
        if out.iter().any(|(n, _)| n == name) {
            return Err(bad("modality named twice"));
        }
        out.push((name.to_string(), w));
    }
    Ok(out)
}

/// The weights of every voxel and modality.
#[derive(Clone, Debug, PartialEq)]
pub enum Weights {
    /// One constant per modality (scheme `none`: the user factors).
    Uniform(Vec<f32>),
    /// One plane per modality, one weight per voxel.
    PerVoxel(Vec<Vec<f32>>),
}

impl Weights {
    #[inline]
    pub fn get(&self, modality: usize, voxel: usize) -> f32 {
        match self {
            Weights::Uniform(u) => u[modality],
            Weights::PerVoxel(p) => p[modality][voxel],
        }
    }

    pub fn modalities(&self) -> usize {
        match self {
            Weights::Uniform(u) => u.len(),
            Weights::PerVoxel(p) => p.len(),
        }
    }
}

/// The user factor of every modality, in channel order; unknown names are an error.
pub fn user_factors(volume: &ResampledVolume, user: &[(String, f32)]) -> Result<Vec<f32>, TransformError> {
    let mut f = vec![1.0f32; volume.channels.len()];
    for (name, w) in user {
        let i = volume.channels.iter().position(|c| &c.name == name).ok_or_else(|| {
            TransformError::UnknownModality {
                name: name.clone(),
                available: volume.channels.iter().map(|c| c.name.clone()).collect::<Vec<_>>().join(", "),
            }
        })?;
        f[i] = *w;
    }
    Ok(f)
}

/// Computes the weights of `volume` as `options` say. `progress` is called once per modality
/// and scheme finished.
pub fn compute_weights(
    volume: &ResampledVolume,
    options: &WeightOptions,
    progress: &(dyn Fn() + Sync),
) -> Result<Weights, TransformError> {
    options.validate()?;
    let user = user_factors(volume, &options.user)?;
    if options.scheme.is_none() {
        return Ok(Weights::Uniform(user));
    }
    let dims = volume.grid.dims;
    let mut planes = Vec::with_capacity(volume.channels.len());
    for (c, ch) in volume.channels.iter().enumerate() {
        let mut w = if options.scheme.occlusion {
            let w = occlusion_weights(&ch.data, dims, options.occlusion_radius, options.occlusion_delta);
            progress();
            w
        } else {
            vec![1.0; ch.data.len()]
        };
        if options.scheme.boundary {
            let b = boundary_weights(&ch.data, dims, volume.grid.spacing, options.boundary_percentile);
            w.par_iter_mut().zip(b.par_iter()).for_each(|(w, b)| *w *= b);
            progress();
        }
        let (floor, u) = (options.min_weight, user[c]);
        w.par_iter_mut().for_each(|w| *w = u * w.max(floor));
        planes.push(w);
    }
    Ok(Weights::PerVoxel(planes))
}

/// Bins of width δ over [0, 1] and the position of x in its bin.
#[derive(Clone, Copy)]
struct Binning {
    bins: usize,
    inv_delta: f32,
}

impl Binning {
    fn new(delta: f32) -> Binning {
        let bins = ((1.0 / delta).ceil() as usize).clamp(1, 4096);
        Binning { bins, inv_delta: 1.0 / delta }
    }

    /// (bin, fraction in [0, 1]) of an intensity (clamped to [0, 1]; NaN counts as 0).
    #[inline]
    fn locate(&self, x: f32) -> (usize, f32) {
        let x = if x.is_nan() { 0.0 } else { x.clamp(0.0, 1.0) };
        let t = x * self.inv_delta;
        let b = (t as usize).min(self.bins - 1);
        (b, (t - b as f32).clamp(0.0, 1.0))
    }
}

/// Number of grid positions in `[i − r, i + r] ∩ [0, n)`.
#[inline]
fn extent(i: usize, r: usize, n: usize) -> usize {
    (i + r).min(n - 1) + 1 - i.saturating_sub(r)
}

/// Occlusion weight `1 − occ(x)` of one modality (see the module notes for the
/// approximation). `data` is x fastest with `dims`.
pub fn occlusion_weights(data: &[f32], dims: [usize; 3], radius: usize, delta: f32) -> Vec<f32> {
    let bins = Binning::new(delta).bins;
    let side = 2 * radius as u64 + 1;
    if bins <= HIST_MAX_BINS && side.pow(3) <= u8::MAX as u64 {
        occlusion_weights_by_histograms(data, dims, radius, delta)
    } else {
        occlusion_weights_by_bins(data, dims, radius, delta)
    }
}

/// Most bins (1/δ) and largest cube (the counts must fit a u8: radius ≤ 2) for which the
/// occlusion is counted with per-voxel histograms.
const HIST_MAX_BINS: usize = 32;

/// [`occlusion_weights`] with one box sum of per-voxel bin histograms instead of one box sum
/// per bin: the window's histogram slides along x (two updates per voxel), then the rows'
/// histograms are summed along y and the slices' along z by running sums of `B`-byte vectors.
/// The same integer counts, combined in the same order, as [`occlusion_weights_by_bins`]:
/// the same weights, bit for bit, at a fraction of the work on noisy data (where every bin
/// occurs in every slice).
fn occlusion_weights_by_histograms(data: &[f32], dims: [usize; 3], radius: usize, delta: f32) -> Vec<f32> {
    let [nx, ny, nz] = dims;
    let slice = nx * ny;
    let n = slice * nz;
    assert_eq!(data.len(), n, "occlusion_weights: data length does not match dims");
    if n == 0 {
        return Vec::new();
    }
    let binning = Binning::new(delta);
    let nb = binning.bins;
    let bins: Vec<u8> = data.par_iter().map(|&x| binning.locate(x).0 as u8).collect();
    let r = radius;
    let ring = 2 * r + 2;
    let threads = rayon::current_num_threads().max(1);
    let slab = nz.div_ceil(threads * 2).max(1);
    let mut out = vec![0f32; n];
    out.par_chunks_mut(slab * slice).enumerate().for_each(|(s, out_slab)| {
        let z0 = s * slab;
        let z1 = (z0 + slab).min(nz);
        // 2D box histograms of the slices in the window (ring buffer by z), their running
        // sum over z, and the per-row histograms of one slice.
        let mut boxes = vec![vec![0u8; slice * nb]; ring];
        let mut acc = vec![0u8; slice * nb];
        let mut rows = vec![0u8; slice * nb];
        let box_2d = |z: usize, rows: &mut [u8], out: &mut [u8]| {
            let src = &bins[z * slice..(z + 1) * slice];
            for (row, dst) in src.chunks_exact(nx).zip(rows.chunks_exact_mut(nx * nb)) {
                let mut h = [0u8; HIST_MAX_BINS];
                for &b in &row[..(r + 1).min(nx)] {
                    h[b as usize] += 1;
                }
                for (x, d) in dst.chunks_exact_mut(nb).enumerate() {
                    d.copy_from_slice(&h[..nb]);
                    if x + r + 1 < nx {
                        h[row[x + r + 1] as usize] += 1;
                    }
                    if x >= r {
                        h[row[x - r] as usize] -= 1;
                    }
                }
            }
            let w = nx * nb;
            let mut col = vec![0u8; w];
            for y in 0..=r.min(ny - 1) {
                col.iter_mut().zip(&rows[y * w..(y + 1) * w]).for_each(|(c, &v)| *c += v);
            }
            for y in 0..ny {
                out[y * w..(y + 1) * w].copy_from_slice(&col);
                if y + r + 1 < ny {
                    col.iter_mut().zip(&rows[(y + r + 1) * w..(y + r + 2) * w]).for_each(|(c, &v)| *c += v);
                }
                if y >= r {
                    col.iter_mut().zip(&rows[(y - r) * w..(y - r + 1) * w]).for_each(|(c, &v)| *c -= v);
                }
            }
        };
        for z in z0.saturating_sub(r)..(z0 + r + 1).min(nz) {
            box_2d(z, &mut rows, &mut boxes[z % ring]);
            acc.iter_mut().zip(&boxes[z % ring]).for_each(|(a, &v)| *a += v);
        }
        for z in z0..z1 {
            if z > z0 {
                if z + r < nz {
                    let slot = (z + r) % ring;
                    box_2d(z + r, &mut rows, &mut boxes[slot]);
                    acc.iter_mut().zip(&boxes[slot]).for_each(|(a, &v)| *a += v);
                }
                if z > r {
                    acc.iter_mut().zip(&boxes[(z - r - 1) % ring]).for_each(|(a, &v)| *a -= v);
                }
            }
            let lo = (z - z0) * slice;
            for (i, o) in out_slab[lo..lo + slice].iter_mut().enumerate() {
                let v = z * slice + i;
                let (b, f) = binning.locate(data[v]);
                let h = &acc[i * nb..(i + 1) * nb];
                // As the per-bin sums add them: bin b − 1, then b, then b + 1.
                let mut count = if b > 0 { (1.0 - f) * h[b - 1] as f32 } else { 0.0 };
                count += h[b] as f32;
                if b + 1 < nb {
                    count += f * h[b + 1] as f32;
                }
                let (x, y) = (i % nx, i / nx);
                let nr = (extent(x, r, nx) * extent(y, r, ny) * extent(z, r, nz)) as f32;
                *o = (1.0 - count / nr).clamp(0.0, 1.0);
            }
        }
    });
    out
}

/// [`occlusion_weights`] by one box sum per bin (any number of bins and radius).
fn occlusion_weights_by_bins(data: &[f32], dims: [usize; 3], radius: usize, delta: f32) -> Vec<f32> {
    let [nx, ny, nz] = dims;
    let slice = nx * ny;
    let n = slice * nz;
    assert_eq!(data.len(), n, "occlusion_weights: data length does not match dims");
    if n == 0 {
        return Vec::new();
    }
    let binning = Binning::new(delta);
    let bins: Vec<u16> = data.par_iter().map(|&x| binning.locate(x).0 as u16).collect();
    // Which bins occur in each row, and in each slice.
    let words = binning.bins.div_ceil(64);
    let row_masks: Vec<u64> = bins
        .par_chunks(nx)
        .flat_map_iter(|row| {
            let mut m = vec![0u64; words];
            for &b in row {
                m[b as usize / 64] |= 1 << (b % 64);
            }
            m
        })
        .collect();
    let present: Vec<Vec<u64>> = row_masks
        .par_chunks(ny * words)
        .map(|rows| {
            let mut m = vec![0u64; words];
            for r in rows.chunks_exact(words) {
                m.iter_mut().zip(r).for_each(|(a, &b)| *a |= b);
            }
            m
        })
        .collect();
    let has = |mask: &[u64], b: usize| mask[b / 64] >> (b % 64) & 1 == 1;

    let threads = rayon::current_num_threads().max(1);
    let slab = nz.div_ceil(threads * 2).max(1);
    let mut out = vec![0f32; n];
    out.par_chunks_mut(slab * slice).enumerate().for_each(|(s, out_slab)| {
        let z0 = s * slab;
        let z1 = (z0 + slab).min(nz);
        let (h0, h1) = (z0.saturating_sub(radius), (z1 + radius).min(nz));
        let union = |a: usize, b: usize| {
            let mut m = vec![0u64; words];
            for p in &present[a..b] {
                for (w, &v) in m.iter_mut().zip(p) {
                    *w |= v;
                }
            }
            m
        };
        let (out_bins, in_bins) = (union(z0, z1), union(h0, h1));
        // The slab's voxels grouped by bin (counting sort), so each bin visits only the voxels
        // that need it.
        let slab_bins = &bins[z0 * slice..z1 * slice];
        let mut starts = vec![0u32; binning.bins + 1];
        for &b in slab_bins {
            starts[b as usize + 1] += 1;
        }
        for b in 0..binning.bins {
            starts[b + 1] += starts[b];
        }
        let mut fill = starts.clone();
        let mut by_bin = vec![0u32; slab_bins.len()];
        for (i, &b) in slab_bins.iter().enumerate() {
            by_bin[fill[b as usize] as usize] = i as u32;
            fill[b as usize] += 1;
        }

        let mut counts = vec![0f32; out_slab.len()];
        let halo_slices = h1 - h0;
        let mut boxes: Vec<Vec<u16>> = vec![Vec::new(); halo_slices];
        let mut rows = vec![0u16; slice];
        let mut acc = vec![0u32; slice];
        for b in 0..binning.bins {
            let needed =
                has(&out_bins, b) || (b > 0 && has(&out_bins, b - 1)) || has_next(&out_bins, b, binning.bins);
            if !has(&in_bins, b) || !needed {
                continue;
            }
            // 2D box counts of [bin = b] for every halo slice that has bin b.
            for (zi, z) in (h0..h1).enumerate() {
                if has(&present[z], b) {
                    let buf = &mut boxes[zi];
                    buf.resize(slice, 0);
                    let masks = &row_masks[z * ny * words..(z + 1) * ny * words];
                    box_count_2d(
                        &bins[z * slice..(z + 1) * slice],
                        masks,
                        b as u16,
                        nx,
                        radius,
                        &mut rows,
                        buf,
                    );
                } else {
                    boxes[zi].clear();
                }
            }
            // Running sum over z of the slice boxes: acc = Σ_{z'=z−r}^{z+r} box(z').
            acc.iter_mut().for_each(|a| *a = 0);
            let add = |acc: &mut [u32], bx: &[u16], sign: bool| {
                if bx.is_empty() {
                    return;
                }
                if sign {
                    acc.iter_mut().zip(bx).for_each(|(a, &v)| *a += v as u32);
                } else {
                    acc.iter_mut().zip(bx).for_each(|(a, &v)| *a -= v as u32);
                }
            };
            for z in z0.saturating_sub(radius)..(z0 + radius + 1).min(nz) {
                add(&mut acc, &boxes[z - h0], true);
            }
            let base = z0 * slice;
            let gather =
                |counts: &mut [f32], acc: &[u32], z: usize, vb: usize, weight: &dyn Fn(f32) -> f32| {
                    let lo = (z - z0) * slice;
                    let range = &by_bin[starts[vb] as usize..starts[vb + 1] as usize];
                    // by_bin is sorted by voxel within a bin, so the voxels of slice z are a run.
                    let from = range.partition_point(|&i| (i as usize) < lo);
                    let to = range.partition_point(|&i| (i as usize) < lo + slice);
                    for &i in &range[from..to] {
                        let i = i as usize;
                        let f = binning.locate(data[base + i]).1;
                        counts[i] += weight(f) * acc[i - lo] as f32;
                    }
                };
            for z in z0..z1 {
                if z > z0 {
                    if z + radius < nz {
                        add(&mut acc, &boxes[z + radius - h0], true);
                    }
                    if z > radius {
                        add(&mut acc, &boxes[z - radius - 1 - h0], false);
                    }
                }
                gather(&mut counts, &acc, z, b, &|_| 1.0);
                if b + 1 < binning.bins {
                    // Voxels of bin b+1 take the fraction (1 − f) of bin b below them.
                    gather(&mut counts, &acc, z, b + 1, &|f| 1.0 - f);
                }
                if b > 0 {
                    // Voxels of bin b−1 take the fraction f of bin b above them.
                    gather(&mut counts, &acc, z, b - 1, &|f| f);
                }
            }
        }
        for (i, o) in out_slab.iter_mut().enumerate() {
            let (x, y, z) = (i % nx, (i / nx) % ny, z0 + i / slice);
            let nr = (extent(x, radius, nx) * extent(y, radius, ny) * extent(z, radius, nz)) as f32;
            *o = (1.0 - counts[i] / nr).clamp(0.0, 1.0);
        }
    });
    out
}

#[inline]
fn has_next(mask: &[u64], b: usize, bins: usize) -> bool {
    b + 1 < bins && mask[(b + 1) / 64] >> ((b + 1) % 64) & 1 == 1
}

/// Box count in 2D: `out[y][x]` = number of `bins == b` in `[x−r, x+r] × [y−r, y+r]`.
/// `masks` holds the bins present in each row (`words` u64 per row); rows without b are
/// skipped.
fn box_count_2d(bins: &[u16], masks: &[u64], b: u16, nx: usize, r: usize, rows: &mut [u16], out: &mut [u16]) {
    let ny = bins.len() / nx;
    let words = masks.len() / ny;
    let (word, bit) = (b as usize / 64, b % 64);
    let has = |y: usize| masks[y * words + word] >> bit & 1 == 1;
    for (y, (src, dst)) in bins.chunks_exact(nx).zip(rows.chunks_exact_mut(nx)).enumerate() {
        if !has(y) {
            continue;
        }
        let ind = |x: usize| (src[x] == b) as u16;
        let mut s: u16 = (0..=r.min(nx - 1)).map(ind).sum();
        for (x, d) in dst.iter_mut().enumerate() {
            *d = s;
            if x + r + 1 < nx {
                s += ind(x + r + 1);
            }
            if x >= r {
                s -= ind(x - r);
            }
        }
    }
    let mut col = vec![0u16; nx];
    for y in (0..=r.min(ny - 1)).filter(|&y| has(y)) {
        col.iter_mut().zip(&rows[y * nx..(y + 1) * nx]).for_each(|(c, &v)| *c += v);
    }
    for y in 0..ny {
        out[y * nx..(y + 1) * nx].copy_from_slice(&col);
        if y + r + 1 < ny && has(y + r + 1) {
            let add = &rows[(y + r + 1) * nx..(y + r + 2) * nx];
            col.iter_mut().zip(add).for_each(|(c, &v)| *c += v);
        }
        if y >= r && has(y - r) {
            let sub = &rows[(y - r) * nx..(y - r + 1) * nx];
            col.iter_mut().zip(sub).for_each(|(c, &v)| *c -= v);
        }
    }
}

/// Boundary weight of one modality: the gradient magnitude (central differences in world
/// units, one-sided at the grid's faces) divided by its `percentile` over the voxels with a
/// nonzero gradient, clamped to [0, 1]. A percentile instead of the maximum keeps one
/// outlier edge from pressing every other boundary towards 0.
pub fn boundary_weights(data: &[f32], dims: [usize; 3], spacing: [f64; 3], percentile: f64) -> Vec<f32> {
    let [nx, ny, nz] = dims;
    let slice = nx * ny;
    let n = slice * nz;
    assert_eq!(data.len(), n, "boundary_weights: data length does not match dims");
    if n == 0 {
        return Vec::new();
    }
    let inv: [f32; 3] =
        std::array::from_fn(|a| if spacing[a] > 0.0 { (1.0 / spacing[a]) as f32 } else { 1.0 });
    let diff = |i: usize, c: usize, len: usize, stride: usize, inv: f32| -> f32 {
        if len < 2 {
            return 0.0;
        }
        let (lo, hi) = (if c > 0 { i - stride } else { i }, if c + 1 < len { i + stride } else { i });
        let steps = ((c + 1).min(len - 1) - c.saturating_sub(1)) as f32;
        (data[hi] - data[lo]) * inv / steps
    };
    let mut g = vec![0f32; n];
    g.par_chunks_mut(slice).enumerate().for_each(|(z, out)| {
        for y in 0..ny {
            for x in 0..nx {
                let i = x + nx * (y + ny * z);
                let gx = diff(i, x, nx, 1, inv[0]);
                let gy = diff(i, y, ny, nx, inv[1]);
                let gz = diff(i, z, nz, slice, inv[2]);
                out[x + nx * y] = (gx * gx + gy * gy + gz * gz).sqrt();
            }
        }
    });
    let max = g.par_iter().copied().reduce(|| 0.0, f32::max);
    if !(max > 0.0 && max.is_finite()) {
        g.iter_mut().for_each(|v| *v = 0.0);
        return g;
    }
    const HIST: usize = 4096;
    let hist = g
        .par_chunks(1 << 16)
        .map(|c| {
            let mut h = vec![0u64; HIST];
            for &v in c.iter().filter(|&&v| v > 0.0) {
                h[((v / max * HIST as f32) as usize).min(HIST - 1)] += 1;
            }
            h
        })
        .reduce(|| vec![0u64; HIST], |a, b| a.iter().zip(&b).map(|(x, y)| x + y).collect());
    let total: u64 = hist.iter().sum();
    let want = (percentile * total as f64).ceil() as u64;
    let mut seen = 0;
    let mut bin = HIST - 1;
    for (i, &h) in hist.iter().enumerate() {
        seen += h;
        if seen >= want {
            bin = i;
            break;
        }
    }
    let norm = (bin + 1) as f32 / HIST as f32 * max;
    g.par_iter_mut().for_each(|v| *v = (*v / norm).min(1.0));
    g
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Naive reference of the same approximation (cube, bins, fractions).
    fn naive(data: &[f32], dims: [usize; 3], r: usize, delta: f32) -> Vec<f32> {
        let b = Binning::new(delta);
        let [nx, ny, nz] = dims;
        let mut out = vec![0.0; data.len()];
        for z in 0..nz {
            for y in 0..ny {
                for x in 0..nx {
                    let i = x + nx * (y + ny * z);
                    let (bv, f) = b.locate(data[i]);
                    let mut c = 0.0f32;
                    let mut nr = 0.0;
                    for zz in z.saturating_sub(r)..(z + r + 1).min(nz) {
                        for yy in y.saturating_sub(r)..(y + r + 1).min(ny) {
                            for xx in x.saturating_sub(r)..(x + r + 1).min(nx) {
                                let (bn, _) = b.locate(data[xx + nx * (yy + ny * zz)]);
                                nr += 1.0;
                                if bn == bv {
                                    c += 1.0;
                                } else if bn + 1 == bv {
                                    c += 1.0 - f;
                                } else if bn == bv + 1 {
                                    c += f;
                                }
                            }
                        }
                    }
                    out[i] = (1.0 - c / nr).clamp(0.0, 1.0);
                }
            }
        }
        out
    }

    fn noise(n: usize, seed: u64) -> Vec<f32> {
        let mut s = seed;
        (0..n)
            .map(|_| {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                (s >> 40) as f32 / (1u64 << 24) as f32
            })
            .collect()
    }

    #[test]
    fn occlusion_matches_the_naive_count() {
        for (dims, r, delta) in
            [([7, 5, 9], 1, 0.1), ([6, 8, 5], 2, 0.05), ([3, 3, 3], 3, 0.3), ([1, 1, 4], 1, 0.5)]
        {
            let n = dims.iter().product();
            // Coarse values so that many voxels share bins.
            let data: Vec<f32> = noise(n, 7).iter().map(|v| (v * 6.0).floor() / 6.0 + 0.01).collect();
            let fast = occlusion_weights(&data, dims, r, delta);
            let slow = naive(&data, dims, r, delta);
            for (i, (a, b)) in fast.iter().zip(&slow).enumerate() {
                assert!((a - b).abs() < 1e-5, "dims {dims:?} r {r} voxel {i}: {a} vs {b}");
            }
        }
    }

    #[test]
    fn occlusion_by_histograms_equals_occlusion_by_bins_bit_for_bit() {
        for (dims, r, delta) in [
            ([23, 17, 13], 2, 0.05),
            ([9, 31, 7], 1, 0.1),
            ([40, 3, 11], 2, 1.0 / 32.0),
            ([2, 2, 9], 2, 0.3),
            ([1, 1, 1], 0, 0.5),
        ] {
            let n = dims.iter().product();
            // Continuous values with a few outside [0, 1] (clamped into the end bins).
            let data: Vec<f32> = noise(n, 11).iter().map(|v| v * 1.1 - 0.05).collect();
            let a = occlusion_weights_by_histograms(&data, dims, r, delta);
            let b = occlusion_weights_by_bins(&data, dims, r, delta);
            assert_eq!(a.len(), b.len());
            for (i, (x, y)) in a.iter().zip(&b).enumerate() {
                assert_eq!(x.to_bits(), y.to_bits(), "dims {dims:?} r {r} δ {delta} voxel {i}: {x} vs {y}");
            }
        }
    }

    #[test]
    fn occlusion_of_a_uniform_volume_is_zero_weight_and_an_isolated_voxel_is_one() {
        let dims = [9, 9, 9];
        let mut data = vec![0.5f32; 729];
        let w = occlusion_weights(&data, dims, 2, 0.05);
        assert!(w.iter().all(|&v| v == 0.0));
        data[4 + 9 * (4 + 9 * 4)] = 0.9;
        let w = occlusion_weights(&data, dims, 2, 0.05);
        // The odd voxel only has itself in its window: occ = 1/125.
        assert!((w[4 + 9 * (4 + 9 * 4)] - (1.0 - 1.0 / 125.0)).abs() < 1e-6);
    }

    #[test]
    fn boundary_is_high_on_an_edge_and_zero_on_plateaus() {
        let dims = [8, 4, 4];
        let data: Vec<f32> = (0..128).map(|i| if i % 8 < 4 { 0.0 } else { 1.0 }).collect();
        let w = boundary_weights(&data, dims, [1.0; 3], 0.99);
        assert_eq!(w[0], 0.0);
        assert_eq!(w[3], 1.0);
        assert_eq!(w[4], 1.0);
        assert_eq!(w[7], 0.0);
    }

    #[test]
    fn schemes_parse_and_print() {
        for s in ["none", "occlusion", "boundary", "occlusion,boundary"] {
            assert_eq!(s.parse::<WeightScheme>().unwrap().to_string(), s);
        }
        assert_eq!("boundary, occlusion".parse::<WeightScheme>().unwrap().to_string(), "occlusion,boundary");
        assert!("none,occlusion".parse::<WeightScheme>().is_err());
        assert!("shadow".parse::<WeightScheme>().is_err());
    }

    #[test]
    fn user_weights_parse() {
        assert_eq!(parse_user_weights("T1=2, CT=0.5").unwrap(), vec![("T1".into(), 2.0), ("CT".into(), 0.5)]);
        assert!(parse_user_weights("T1").is_err());
        assert!(parse_user_weights("T1=x").is_err());
        assert!(parse_user_weights("T1=1,T1=2").is_err());
    }
}
