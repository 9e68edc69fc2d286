//! Normalization windows: which range of a modality's real values maps to [0, 1].
//!
//! - An explicit window (manifest `window = [min, max]`, real units) is used as given; it must
//!   be finite with `min < max`.
//! - Label volumes use `[min(0, smallest label), largest label]`, so `t * max` gives the label
//!   back.
//! - Otherwise the 0.5th and 99.5th percentiles of the modality's own finite voxels (every
//!   voxel of the file, background included; nearest rank). They are never found by sorting
//!   the volume: 8- and 16-bit types take one parallel pass of an exact counting histogram;
//!   wider types take repeated histogram refinement over the stored values (each round one
//!   parallel sweep that narrows the candidates to one bin), the last round selecting among at
//!   most [`SELECT_LIMIT`] values.
//! - A window that comes out degenerate (a volume that is constant, or one that is 0 in more
//!   than 99.5 % of its voxels such as a thin vessel tree) widens to the full value range; a
//!   constant volume `c` gets `[min(0, c), max(0, c)]` (so zero stays zero and any other
//!   constant maps to 0 or 1), or `[0, 1]` when `c = 0`. No window ever has zero width, so
//!   normalization never divides by zero.

use rayon::prelude::*;

use super::{Modality, Result, VolumeError, Voxels};

/// Default percentiles of the automatic window, in percent.
pub const DEFAULT_PERCENTILES: [f64; 2] = [0.5, 99.5];

/// Below this many candidate values the quantile search copies and selects instead of
/// refining the histogram further.
pub const SELECT_LIMIT: usize = 1 << 16;

const BINS: usize = 4096;
const CHUNK: usize = 1 << 18;

/// The window a modality is normalized through, in real units, `w[0] < w[1]` always.
pub fn window(m: &Modality) -> Result<[f64; 2]> {
    if let Some(w) = m.window {
        if !(w[0].is_finite() && w[1].is_finite() && w[0] < w[1]) {
            return Err(VolumeError::modality(
                m,
                format!("window [{}, {}] must be finite with min < max", w[0], w[1]),
            ));
        }
        return Ok(w);
    }
    if m.labels {
        let [lo, hi] = m.value_range;
        return Ok(widen_degenerate([lo.min(0.0), hi], m.value_range));
    }
    let w = percentile_window(m, DEFAULT_PERCENTILES[0], DEFAULT_PERCENTILES[1]).unwrap_or(m.value_range);
    Ok(widen_degenerate(w, m.value_range))
}

/// Makes a window usable: returned unchanged when `w[0] < w[1]`, else the value range, else
/// (a constant `c`) `[min(0, c), max(0, c)]`, else `[0, 1]`.
pub fn widen_degenerate(w: [f64; 2], value_range: [f64; 2]) -> [f64; 2] {
    let ok = |w: [f64; 2]| w[0].is_finite() && w[1].is_finite() && w[0] < w[1];
    if ok(w) {
        return w;
    }
    if ok(value_range) {
        return value_range;
    }
    let c = if value_range[0].is_finite() { value_range[0] } else { 0.0 };
    let w = [c.min(0.0), c.max(0.0)];
    if ok(w) { w } else { [0.0, 1.0] }
}

/// The `lo_pct`-th and `hi_pct`-th percentiles (0–100) of the modality's real values, nearest
/// rank; `None` when the modality has no finite voxel.
pub fn percentile_window(m: &Modality, lo_pct: f64, hi_pct: f64) -> Option<[f64; 2]> {
    let a = stored_quantile(&m.voxels, lo_pct / 100.0)?;
    let b = stored_quantile(&m.voxels, hi_pct / 100.0)?;
    // A negative slope reverses the order.
    let (a, b) = (m.scale(a), m.scale(b));
    Some([a.min(b), a.max(b)])
}

/// The `q`-quantile (0–1, clamped) of the finite stored values (before slope/intercept),
/// nearest rank: the value of rank `round(q * (n - 1))` in ascending order.
pub fn stored_quantile(v: &Voxels, q: f64) -> Option<f64> {
    let q = if q.is_nan() { 0.5 } else { q.clamp(0.0, 1.0) };
    match v {
        // Up to 16 bits: one pass of an exact counting histogram.
        Voxels::U8(d) => quantile_counting(d, q, 256, |v| v as usize, |b| b as f64),
        Voxels::I8(d) => quantile_counting(d, q, 256, |v| (v as i32 + 128) as usize, |b| b as f64 - 128.0),
        Voxels::U16(d) => quantile_counting(d, q, 65536, |v| v as usize, |b| b as f64),
        Voxels::I16(d) => {
            quantile_counting(d, q, 65536, |v| (v as i32 + 32768) as usize, |b| b as f64 - 32768.0)
        }
        Voxels::U32(d) => quantile_slice(d, q),
        Voxels::I32(d) => quantile_slice(d, q),
        Voxels::F32(d) => quantile_slice(d, q),
        Voxels::F64(d) => quantile_slice(d, q),
    }
}

/// A stored voxel value as f64 (all voxel types convert exactly except huge u32/i32, which
/// f64 also holds exactly).
pub(crate) trait Sample: Copy + Send + Sync {
    fn f64(self) -> f64;
}

macro_rules! impl_sample {
    ($($t:ty),*) => {$(
        impl Sample for $t {
            #[inline(always)]
            fn f64(self) -> f64 {
                self as f64
            }
        }
    )*};
}
impl_sample!(u8, i8, u16, i16, u32, i32, f32, f64);

fn quantile_counting<T: Sample>(
    d: &[T],
    q: f64,
    bins: usize,
    bin: impl Fn(T) -> usize + Sync,
    value: impl Fn(usize) -> f64,
) -> Option<f64> {
    if d.is_empty() {
        return None;
    }
    let hist = d
        .par_chunks(CHUNK)
        .fold(
            || vec![0usize; bins],
            |mut h, c| {
                for &v in c {
                    h[bin(v)] += 1;
                }
                h
            },
        )
        .reduce(
            || vec![0usize; bins],
            |mut a, b| {
                a.iter_mut().zip(b).for_each(|(x, y)| *x += y);
                a
            },
        );
    let rank = ((q * (d.len() - 1) as f64).round() as usize).min(d.len() - 1);
    let mut below = 0;
    for (b, &n) in hist.iter().enumerate() {
        below += n;
        if below > rank {
            return Some(value(b));
        }
    }
    None
}

fn quantile_slice<T: Sample>(d: &[T], q: f64) -> Option<f64> {
    // Pass 1: count, min and max of the finite values.
    let (count, lo, hi) = d
        .par_chunks(CHUNK)
        .map(|c| {
            let mut n = 0usize;
            let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
            for &v in c {
                let v = v.f64();
                if v.is_finite() {
                    n += 1;
                    lo = lo.min(v);
                    hi = hi.max(v);
                }
            }
            (n, lo, hi)
        })
        .reduce(|| (0, f64::INFINITY, f64::NEG_INFINITY), |a, b| (a.0 + b.0, a.1.min(b.1), a.2.max(b.2)));
    if count == 0 {
        return None;
    }
    let rank = ((q * (count - 1) as f64).round() as usize).min(count - 1);
    Some(kth_in_range(d, rank, count, lo, hi))
}

/// The value of rank `k` among the `count` values of `d` that lie in `[lo, hi]`, where `lo`
/// and `hi` are the smallest and largest of them.
fn kth_in_range<T: Sample>(d: &[T], mut k: usize, mut count: usize, mut lo: f64, mut hi: f64) -> f64 {
    loop {
        if lo >= hi {
            return lo;
        }
        if count <= SELECT_LIMIT {
            return select_in_range(d, k, lo, hi);
        }
        // Halves keep the width finite even for the extremes of f64. (A NaN or infinite
        // product casts to 0 or saturates: still monotone.)
        let halves = !(hi - lo).is_finite();
        let (base, per) = if halves {
            (lo / 2.0, BINS as f64 / (hi / 2.0 - lo / 2.0))
        } else {
            (lo, BINS as f64 / (hi - lo))
        };
        let bin = move |v: f64| {
            let x = if halves { v / 2.0 } else { v };
            (((x - base) * per) as usize).min(BINS - 1)
        };
        let hist = d
            .par_chunks(CHUNK)
            .fold(
                || vec![(0usize, f64::INFINITY, f64::NEG_INFINITY); BINS],
                |mut h, c| {
                    for &v in c {
                        let v = v.f64();
                        if v >= lo && v <= hi {
                            let e = &mut h[bin(v)];
                            e.0 += 1;
                            e.1 = e.1.min(v);
                            e.2 = e.2.max(v);
                        }
                    }
                    h
                },
            )
            .reduce(
                || vec![(0usize, f64::INFINITY, f64::NEG_INFINITY); BINS],
                |mut a, b| {
                    for (x, y) in a.iter_mut().zip(b) {
                        x.0 += y.0;
                        x.1 = x.1.min(y.1);
                        x.2 = x.2.max(y.2);
                    }
                    a
                },
            );
        // The bins are monotone in the value, so bin b holds exactly the values in
        // [min_b, max_b] and every value below min_b lies in an earlier bin. Since lo lands
        // in bin 0 and hi in the last bin, each round strictly shrinks the candidate set.
        let mut below = 0usize;
        let mut next = None;
        for &(n, bmin, bmax) in &hist {
            if n > 0 && below + n > k {
                next = Some((n, bmin, bmax));
                break;
            }
            below += n;
        }
        let Some((n, bmin, bmax)) = next else {
            return hi; // unreachable for consistent counts; the largest value is the safe answer
        };
        k -= below;
        if n >= count {
            // No progress (cannot happen with the bins above; a guard against an endless loop).
            return select_in_range(d, k, bmin, bmax);
        }
        count = n;
        lo = bmin;
        hi = bmax;
    }
}

/// Copies the values of `d` in `[lo, hi]` and selects the one of rank `k` among them.
fn select_in_range<T: Sample>(d: &[T], k: usize, lo: f64, hi: f64) -> f64 {
    let mut vals: Vec<f64> = d
        .par_chunks(CHUNK)
        .flat_map_iter(|c| c.iter().map(|v| v.f64()).filter(|v| *v >= lo && *v <= hi))
        .collect();
    if vals.is_empty() {
        return lo;
    }
    let k = k.min(vals.len() - 1);
    *vals.select_nth_unstable_by(k, f64::total_cmp).1
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sorted_quantile(mut v: Vec<f64>, q: f64) -> f64 {
        v.retain(|x| x.is_finite());
        v.sort_by(f64::total_cmp);
        v[((q * (v.len() - 1) as f64).round() as usize).min(v.len() - 1)]
    }

    fn lcg(seed: &mut u64) -> u64 {
        *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        *seed >> 33
    }

    #[test]
    fn quantiles_match_a_sort_for_every_type() {
        let mut s = 7u64;
        let n = 300_000; // above SELECT_LIMIT, so the histogram refinement runs
        let u16s: Vec<u16> = (0..n).map(|_| (lcg(&mut s) % 5000) as u16).collect();
        let u8s: Vec<u8> = (0..n).map(|_| (lcg(&mut s) % 256) as u8).collect();
        let i8s: Vec<i8> = (0..n).map(|_| (lcg(&mut s) % 256) as u8 as i8).collect();
        let u32s: Vec<u32> = (0..n).map(|_| lcg(&mut s) as u32).collect();
        let i16s: Vec<i16> = (0..n).map(|_| (lcg(&mut s) % 3000) as i16 - 1000).collect();
        let f32s: Vec<f32> = (0..n).map(|_| (lcg(&mut s) as f32 / 1e6).powi(3) - 10.0).collect();
        let mut f64s: Vec<f64> = (0..n).map(|_| lcg(&mut s) as f64 * 1e-3).collect();
        f64s[5] = f64::NAN;
        f64s[6] = f64::INFINITY;
        f64s[7] = 1e300; // one far outlier: everything else lands in the first bin
        for q in [0.0, 0.005, 0.3, 0.5, 0.995, 1.0] {
            let want = |v: Vec<f64>| sorted_quantile(v, q);
            assert_eq!(
                stored_quantile(&Voxels::U16(u16s.clone()), q),
                Some(want(u16s.iter().map(|&v| v as f64).collect()))
            );
            assert_eq!(
                stored_quantile(&Voxels::U8(u8s.clone()), q),
                Some(want(u8s.iter().map(|&v| v as f64).collect()))
            );
            assert_eq!(
                stored_quantile(&Voxels::I8(i8s.clone()), q),
                Some(want(i8s.iter().map(|&v| v as f64).collect()))
            );
            assert_eq!(
                stored_quantile(&Voxels::U32(u32s.clone()), q),
                Some(want(u32s.iter().map(|&v| v as f64).collect()))
            );
            assert_eq!(
                stored_quantile(&Voxels::I16(i16s.clone()), q),
                Some(want(i16s.iter().map(|&v| v as f64).collect()))
            );
            assert_eq!(
                stored_quantile(&Voxels::F32(f32s.clone()), q),
                Some(want(f32s.iter().map(|&v| v as f64).collect()))
            );
            assert_eq!(stored_quantile(&Voxels::F64(f64s.clone()), q), Some(want(f64s.clone())));
        }
    }

    #[test]
    fn no_finite_value_gives_none() {
        assert_eq!(stored_quantile(&Voxels::F32(vec![f32::NAN; 10]), 0.5), None);
        assert_eq!(stored_quantile(&Voxels::U8(vec![]), 0.5), None);
    }

    #[test]
    fn degenerate_windows_widen() {
        assert_eq!(widen_degenerate([1.0, 2.0], [0.0, 5.0]), [1.0, 2.0]);
        assert_eq!(widen_degenerate([0.0, 0.0], [0.0, 255.0]), [0.0, 255.0]);
        assert_eq!(widen_degenerate([7.0, 7.0], [7.0, 7.0]), [0.0, 7.0]);
        assert_eq!(widen_degenerate([-3.0, -3.0], [-3.0, -3.0]), [-3.0, 0.0]);
        assert_eq!(widen_degenerate([0.0, 0.0], [0.0, 0.0]), [0.0, 1.0]);
        assert_eq!(widen_degenerate([f64::NAN, 1.0], [f64::NAN, f64::NAN]), [0.0, 1.0]);
    }
}
