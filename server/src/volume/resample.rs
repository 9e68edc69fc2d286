//! The reference grid (docs/architecture.md), resampling every modality onto it, normalization.
//!
//! **Grid.** The union of the modalities' world boxes (each voxel centre ± ½ voxel, see
//! [`Modality::world_bounds`]), axis-aligned in world (RAS mm), isotropic voxels of the finest
//! spacing found along any axis of any modality. When that grid fits the budget, it is laid out
//! in phase with the first modality that has the finest spacing, along every world axis where
//! that modality's voxel axis runs with exactly that spacing: its voxel centres are then
//! reference voxel centres, so it is copied without any interpolation blur (the usual case of
//! co-registered files on one grid, e.g. `ch2` + `ch2bet` + `aal`, comes out exact). Otherwise
//! the grid is centred on the union box. Over budget, the voxel size grows by the same factor on
//! all axes until the voxel count is ≤ `max_voxels`; the grid is then centred on the union.
//!
//! **Sampling.** A reference voxel centre is taken into each modality's voxel space through the
//! inverse of its `world_from_voxel`. A modality covers the box `[-½, n - ½]` of its voxel
//! indices per axis (the same box as its world bounds). Inside that box intensities are
//! trilinear with the indices clamped to the edge voxels, so the outer half voxel repeats the
//! edge value (as a GPU texture with clamp-to-edge does) and a grid that coincides with the
//! modality reproduces it exactly; label volumes take the nearest voxel. Outside the box the
//! modality is 0. Interpolation happens on the real values, then the window maps them to
//! [0, 1] (clamped); see [`super::normalize`] for the windows. Each modality is resampled with
//! rayon, one task per reference z-slice.

use glam::{DMat4, DVec3};
use rayon::prelude::*;

use super::normalize::{self, Sample};
use super::{
    Cancel, Channel, Modality, MultiVolume, ReferenceGrid, ResampledVolume, Result, VolumeError, Voxels,
};

/// Default voxel budget of the reference grid (64 Mi voxels).
pub const DEFAULT_MAX_VOXELS: u64 = 64 * 1024 * 1024;

/// The largest voxel budget accepted (4 Gi voxels; one channel of that is 16 GiB of f32).
pub const MAX_SUPPORTED_VOXELS: u64 = 1 << 32;

/// Relative tolerance for "this spacing is the finest" and "this box edge is on a voxel edge".
const TOL: f64 = 1e-6;

/// The reference grid (docs/architecture.md): the union of the modalities' world boxes, axis-aligned,
/// voxel size = the finest spacing, enlarged until it fits `max_voxels`.
pub fn reference_grid(volume: &MultiVolume, max_voxels: u64) -> Result<ReferenceGrid> {
    if max_voxels == 0 || max_voxels > MAX_SUPPORTED_VOXELS {
        return Err(VolumeError::Budget { max_voxels, limit: MAX_SUPPORTED_VOXELS });
    }
    if volume.modalities.is_empty() {
        let name = if volume.name.is_empty() { "the data set" } else { volume.name.as_str() };
        return Err(VolumeError::Invalid {
            message: format!("{name} has no modalities: nothing to put on a reference grid"),
        });
    }
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    let mut finest = f64::INFINITY;
    for m in &volume.modalities {
        check_modality(m)?;
        let (a, b) = m.world_bounds();
        for ax in 0..3 {
            lo[ax] = lo[ax].min(a[ax]);
            hi[ax] = hi[ax].max(b[ax]);
        }
        finest = m.spacing().into_iter().fold(finest, f64::min);
    }
    if !(finest.is_finite() && finest > 0.0) || lo.iter().chain(&hi).any(|v| !v.is_finite()) {
        return Err(VolumeError::Invalid {
            message: format!("the modalities' world boxes are not finite ({lo:?} to {hi:?})"),
        });
    }
    let phase = grid_phase(volume, finest);
    let mut spacing = finest;
    // Each round multiplies the spacing by at least 1.001, so 10 000 rounds reach any budget
    // from any finite start (the count shrinks with the cube of the spacing).
    for _ in 0..10_000 {
        let aligned = spacing == finest;
        let (dims, origin) = layout(lo, hi, spacing, if aligned { phase } else { [None; 3] });
        let count = dims.iter().product::<f64>();
        if count <= max_voxels as f64 {
            return Ok(ReferenceGrid { dims: dims.map(|d| d as usize), spacing: [spacing; 3], origin });
        }
        spacing *= (count / max_voxels as f64).cbrt().max(1.001);
    }
    Err(VolumeError::Invalid {
        message: format!("no grid of at most {max_voxels} voxels covers the world box {lo:?} to {hi:?}"),
    })
}

/// Rejects what cannot be sampled: empty dims, a voxel count that does not match, a singular
/// or non-finite affine.
fn check_modality(m: &Modality) -> Result<()> {
    if m.dims.contains(&0) {
        return Err(VolumeError::modality(m, format!("dims {:?} hold no voxel", m.dims)));
    }
    let count = m.dims.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
    if count != Some(m.voxels.len()) {
        return Err(VolumeError::modality(
            m,
            format!("dims {:?} do not match the {} voxels it holds", m.dims, m.voxels.len()),
        ));
    }
    if !super::model::affine_is_usable(&m.world_from_voxel) {
        return Err(VolumeError::modality(m, "world_from_voxel is singular or not finite"));
    }
    let s = m.spacing();
    if s.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
        return Err(VolumeError::modality(m, format!("spacing {s:?} is not finite and positive")));
    }
    Ok(())
}

/// For each world axis, the world coordinate of a voxel centre of the first modality with the
/// finest spacing, where one of its voxel axes runs along that world axis with that spacing.
fn grid_phase(volume: &MultiVolume, finest: f64) -> [Option<f64>; 3] {
    let mut phase = [None; 3];
    let Some(anchor) = volume.modalities.iter().find(|m| m.spacing().iter().any(|s| close(*s, finest)))
    else {
        return phase;
    };
    let a = anchor.world_from_voxel;
    let cols = [a.x_axis.truncate(), a.y_axis.truncate(), a.z_axis.truncate()];
    for col in cols {
        let len = col.length();
        if !close(len, finest) {
            continue;
        }
        for (ax, p) in phase.iter_mut().enumerate() {
            let off_axis = (0..3).filter(|&o| o != ax).map(|o| col[o].abs()).fold(0.0, f64::max);
            if close(col[ax].abs(), len) && off_axis <= TOL * len {
                *p = Some(a.w_axis[ax]);
            }
        }
    }
    phase
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= TOL * a.abs().max(b.abs())
}

/// Dims (as f64, so absurd sizes do not overflow) and origin of a grid of voxel size `s`
/// covering `[lo, hi]`: in phase with `phase[ax]` where given, else centred.
fn layout(lo: [f64; 3], hi: [f64; 3], s: f64, phase: [Option<f64>; 3]) -> ([f64; 3], [f64; 3]) {
    let mut dims = [1.0; 3];
    let mut origin = [0.0; 3];
    for ax in 0..3 {
        match phase[ax] {
            Some(c) => {
                // First centre c - n s with its voxel's lower edge at or below lo.
                let n = ((c - 0.5 * s - lo[ax]) / s - TOL).ceil();
                origin[ax] = c - n * s;
                dims[ax] = ((hi[ax] - (origin[ax] - 0.5 * s)) / s - TOL).ceil().max(1.0);
            }
            None => {
                dims[ax] = ((hi[ax] - lo[ax]) / s - TOL).ceil().max(1.0);
                origin[ax] = 0.5 * (lo[ax] + hi[ax]) - 0.5 * (dims[ax] - 1.0) * s;
            }
        }
    }
    (dims, origin)
}

/// Resamples every modality into `grid` (trilinear, nearest for labels) and normalizes it.
pub fn resample(volume: &MultiVolume, grid: &ReferenceGrid) -> Result<ResampledVolume> {
    resample_cancellable(volume, grid, &Cancel::never())
}

/// [`resample`], checking `cancel` before each modality's window, after it, and per
/// reference z-slice: a cancel ends it within one slice of work with
/// [`VolumeError::Cancelled`].
pub fn resample_cancellable(
    volume: &MultiVolume,
    grid: &ReferenceGrid,
    cancel: &Cancel,
) -> Result<ResampledVolume> {
    let mut channels = Vec::with_capacity(volume.modalities.len());
    for m in &volume.modalities {
        cancel.check()?;
        let w = normalize::window(m)?;
        cancel.check()?;
        channels.push(resample_modality_cancellable(m, grid, w, cancel)?);
    }
    Ok(ResampledVolume { name: volume.name.clone(), grid: grid.clone(), channels })
}

/// `reference_grid` then `resample`.
pub fn to_reference(volume: &MultiVolume, max_voxels: u64) -> Result<ResampledVolume> {
    let grid = reference_grid(volume, max_voxels)?;
    resample(volume, &grid)
}

/// Resamples one modality into `grid` and maps its real values through `window` (real units,
/// `window[0] < window[1]`; from [`normalize::window`] unless the caller has its own).
pub fn resample_modality(m: &Modality, grid: &ReferenceGrid, window: [f64; 2]) -> Result<Channel> {
    resample_modality_cancellable(m, grid, window, &Cancel::never())
}

/// [`resample_modality`], checking `cancel` per reference z-slice.
pub fn resample_modality_cancellable(
    m: &Modality,
    grid: &ReferenceGrid,
    window: [f64; 2],
    cancel: &Cancel,
) -> Result<Channel> {
    check_modality(m)?;
    check_grid(grid)?;
    if !(window[0].is_finite() && window[1].is_finite() && window[0] < window[1]) {
        return Err(VolumeError::modality(
            m,
            format!("window [{}, {}] must be finite with min < max", window[0], window[1]),
        ));
    }
    let voxel_from_world = m.world_from_voxel.inverse();
    let map = Map::new(&voxel_from_world, grid);
    let norm = Norm {
        slope: m.scale_slope / (window[1] - window[0]),
        inter: (m.scale_inter - window[0]) / (window[1] - window[0]),
    };
    let mut data = vec![0f32; grid.voxel_count()];
    macro_rules! run {
        ($d:expr) => {
            if m.labels {
                fill(&mut data, grid, &map, |q| nearest($d, m.dims, q), norm, cancel)
            } else {
                fill(&mut data, grid, &map, |q| trilinear($d, m.dims, q), norm, cancel)
            }
        };
    }
    match &m.voxels {
        Voxels::U8(d) => run!(d),
        Voxels::I8(d) => run!(d),
        Voxels::U16(d) => run!(d),
        Voxels::I16(d) => run!(d),
        Voxels::U32(d) => run!(d),
        Voxels::I32(d) => run!(d),
        Voxels::F32(d) => run!(d),
        Voxels::F64(d) => run!(d),
    }
    cancel.check()?;
    Ok(Channel {
        name: m.name.clone(),
        data,
        window,
        value_range: m.value_range,
        unit: m.unit.clone(),
        labels: m.labels,
        source_type: m.voxel_type(),
    })
}

fn check_grid(g: &ReferenceGrid) -> Result<()> {
    let ok_dims = !g.dims.contains(&0)
        && g.dims
            .iter()
            .try_fold(1u64, |a, &d| a.checked_mul(d as u64))
            .is_some_and(|n| n <= MAX_SUPPORTED_VOXELS);
    let ok_geom =
        g.spacing.iter().all(|s| s.is_finite() && *s > 0.0) && g.origin.iter().all(|o| o.is_finite());
    if ok_dims && ok_geom {
        Ok(())
    } else {
        Err(VolumeError::Invalid {
            message: format!(
                "reference grid dims {:?}, spacing {:?}, origin {:?}: dims must be ≥ 1 (at most {MAX_SUPPORTED_VOXELS} voxels), spacing finite and positive, origin finite",
                g.dims, g.spacing, g.origin
            ),
        })
    }
}

/// Real value → [0, 1]: `clamp(slope * stored + inter)` folds scl_slope/scl_inter and the
/// window into one multiply-add.
#[derive(Clone, Copy)]
struct Norm {
    slope: f64,
    inter: f64,
}

/// Reference voxel (i, j, k) → the modality's continuous voxel coordinates:
/// `q0 + i dx + j dy + k dz`.
struct Map {
    q0: DVec3,
    dx: DVec3,
    dy: DVec3,
    dz: DVec3,
}

impl Map {
    fn new(voxel_from_world: &DMat4, grid: &ReferenceGrid) -> Map {
        let [sx, sy, sz] = grid.spacing;
        Map {
            q0: voxel_from_world.transform_point3(DVec3::from(grid.origin)),
            dx: voxel_from_world.transform_vector3(DVec3::new(sx, 0.0, 0.0)),
            dy: voxel_from_world.transform_vector3(DVec3::new(0.0, sy, 0.0)),
            dz: voxel_from_world.transform_vector3(DVec3::new(0.0, 0.0, sz)),
        }
    }
}

/// Fills the grid slice by slice; once `cancel` is set the remaining slices are left as they
/// are (the caller checks it after and drops the data).
fn fill<F>(data: &mut [f32], grid: &ReferenceGrid, map: &Map, sample: F, norm: Norm, cancel: &Cancel)
where
    F: Fn(DVec3) -> Option<f64> + Sync,
{
    let [nx, ny, _] = grid.dims;
    data.par_chunks_mut(nx * ny).enumerate().for_each(|(k, slice)| {
        if cancel.is_cancelled() {
            return;
        }
        for j in 0..ny {
            let row = map.q0 + map.dy * j as f64 + map.dz * k as f64;
            let out = &mut slice[j * nx..(j + 1) * nx];
            for (i, o) in out.iter_mut().enumerate() {
                let q = row + map.dx * i as f64;
                *o = match sample(q) {
                    Some(v) => (norm.slope * v + norm.inter).clamp(0.0, 1.0) as f32,
                    None => 0.0,
                };
            }
        }
    });
}

/// Whether continuous voxel coordinate `q` lies in `[-½, n - ½]` (a hair of slack for
/// rounding, so grid centres on a modality's edge count as inside). NaN is outside.
#[inline(always)]
fn inside(q: f64, n: usize) -> bool {
    q >= -0.5 - 1e-9 && q <= n as f64 - 0.5 + 1e-9
}

#[inline(always)]
fn nearest<T: Sample>(d: &[T], dims: [usize; 3], q: DVec3) -> Option<f64> {
    if !(inside(q.x, dims[0]) && inside(q.y, dims[1]) && inside(q.z, dims[2])) {
        return None;
    }
    // Inside means q ≥ -½, so the cast truncates a non-negative number: round half up.
    let idx = |v: f64, n: usize| (((v + 0.5).max(0.0)) as usize).min(n - 1);
    let (i, j, k) = (idx(q.x, dims[0]), idx(q.y, dims[1]), idx(q.z, dims[2]));
    Some(d[i + dims[0] * (j + dims[1] * k)].f64())
}

/// Lower voxel index, whether there is an upper neighbour, and the weight of the upper one,
/// for a coordinate clamped to the edge voxels' centres (the outer half voxel repeats the edge
/// value). A coordinate within rounding of a voxel centre snaps to it, so coinciding grids
/// copy. Casts instead of `floor`/`round`: they are library calls on baseline x86-64.
#[inline(always)]
fn split(v: f64, n: usize) -> (usize, usize, f64) {
    let v = v.clamp(0.0, (n - 1) as f64);
    let mut i0 = v as usize;
    let mut t = v - i0 as f64;
    if t < 1e-9 {
        t = 0.0;
    } else if t > 1.0 - 1e-9 {
        i0 += 1;
        t = 0.0;
    }
    let i0 = i0.min(n - 1);
    let step = usize::from(i0 + 1 < n && t > 0.0);
    (i0, step, t)
}

#[inline(always)]
fn trilinear<T: Sample>(d: &[T], dims: [usize; 3], q: DVec3) -> Option<f64> {
    if !(inside(q.x, dims[0]) && inside(q.y, dims[1]) && inside(q.z, dims[2])) {
        return None;
    }
    let (x0, sx, fx) = split(q.x, dims[0]);
    let (y0, sy, fy) = split(q.y, dims[1]);
    let (z0, sz, fz) = split(q.z, dims[2]);
    let (row, slice) = (dims[0], dims[0] * dims[1]);
    let base = x0 + row * y0 + slice * z0;
    let (ox, oy, oz) = (sx, sy * row, sz * slice);
    let at = |o: usize| d[base + o].f64();
    let lerp = |a: f64, b: f64, t: f64| a + (b - a) * t;
    // A zero weight takes one fetch instead of two (and keeps coinciding grids exact).
    let line = |o: usize| if ox == 0 { at(o) } else { lerp(at(o), at(o + ox), fx) };
    let plane = |o: usize| if oy == 0 { line(o) } else { lerp(line(o), line(o + oy), fy) };
    Some(if oz == 0 { plane(0) } else { lerp(plane(0), plane(oz), fz) })
}

#[cfg(test)]
mod tests {
    use glam::{DMat4, DVec3};

    use super::*;

    fn grid_modality(
        name: &str,
        dims: [usize; 3],
        f: impl Fn(usize, usize, usize) -> f32,
        w: DMat4,
    ) -> Modality {
        let mut v = Vec::with_capacity(dims.iter().product());
        for k in 0..dims[2] {
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    v.push(f(i, j, k));
                }
            }
        }
        Modality::new(name, dims, Voxels::F32(v), w)
    }

    fn translate_scale(t: [f64; 3], s: [f64; 3]) -> DMat4 {
        DMat4::from_translation(DVec3::from(t)) * DMat4::from_scale(DVec3::from(s))
    }

    fn one(m: Modality) -> MultiVolume {
        MultiVolume { name: "t".into(), modalities: vec![m] }
    }

    #[test]
    fn a_single_modality_is_its_own_grid_and_copies_exactly() {
        let m = grid_modality(
            "a",
            [7, 5, 3],
            |i, j, k| (i + 10 * j + 100 * k) as f32,
            translate_scale([-3.0, 2.0, 10.0], [2.0; 3]),
        );
        let mut m = m;
        m.window = Some([0.0, 300.0]);
        let v = one(m.clone());
        let g = reference_grid(&v, DEFAULT_MAX_VOXELS).unwrap();
        assert_eq!(g.dims, [7, 5, 3]);
        assert_eq!(g.spacing, [2.0; 3]);
        assert_eq!(g.origin, [-3.0, 2.0, 10.0]);
        let r = resample(&v, &g).unwrap();
        let c = &r.channels[0];
        for k in 0..3 {
            for j in 0..5 {
                for i in 0..7 {
                    assert_eq!(c.denormalize(c.data[g.index(i, j, k)]).round(), m.value(i, j, k));
                    assert_eq!(c.data[g.index(i, j, k)], (m.value(i, j, k) / 300.0) as f32);
                }
            }
        }
    }

    #[test]
    fn union_grid_covers_all_and_is_in_phase_with_the_finest() {
        // A: 1 mm, 20³ from the origin. B: 0.5 mm, x flipped, 10 × 12 × 4, partly outside A.
        let a = grid_modality("a", [20; 3], |_, _, _| 1.0, translate_scale([0.0; 3], [1.0; 3]));
        let b = grid_modality(
            "b",
            [10, 12, 4],
            |i, _, _| i as f32,
            translate_scale([22.25, -1.0, 3.0], [-0.5, 0.5, 0.5]),
        );
        let v = MultiVolume { name: "ab".into(), modalities: vec![a.clone(), b.clone()] };
        let g = reference_grid(&v, DEFAULT_MAX_VOXELS).unwrap();
        assert_eq!(g.spacing, [0.5; 3]);
        let (glo, ghi) = g.world_bounds();
        for m in [&a, &b] {
            let (lo, hi) = m.world_bounds();
            for ax in 0..3 {
                assert!(glo[ax] <= lo[ax] + 1e-9 && ghi[ax] >= hi[ax] - 1e-9, "{} axis {ax}", m.name);
            }
        }
        // At most one extra voxel per side beyond the union.
        let ulo = [-1.25, -1.25, -0.5];
        let uhi = [22.5, 20.0, 20.0];
        for ax in 0..3 {
            assert!(
                ulo[ax] - glo[ax] < 0.5 + 1e-9 && ghi[ax] - uhi[ax] < 0.5 + 1e-9,
                "axis {ax}: {glo:?} {ghi:?}"
            );
        }
        // Every voxel centre of B is a reference voxel centre.
        for (i, j, k) in [(0, 0, 0), (9, 11, 3), (4, 7, 2)] {
            let w = b.world_from_voxel.transform_point3(DVec3::new(i as f64, j as f64, k as f64));
            for ax in 0..3 {
                let f = (w[ax] - g.origin[ax]) / g.spacing[ax];
                assert!((f - f.round()).abs() < 1e-9, "B voxel ({i},{j},{k}) axis {ax} at {f}");
            }
        }
        let r = resample(&v, &g).unwrap();
        let cb = r.channel("b").unwrap();
        let w = b.world_from_voxel.transform_point3(DVec3::new(3.0, 5.0, 1.0));
        let ix = ((DVec3::from(w.to_array()) - DVec3::from(g.origin)) / DVec3::from(g.spacing)).round();
        let t = cb.data[g.index(ix.x as usize, ix.y as usize, ix.z as usize)];
        assert_eq!(t, (3.0f64 / 9.0) as f32, "window {:?}", cb.window);
    }

    #[test]
    fn trilinear_is_exact_on_a_linear_ramp() {
        // A rotated, anisotropic modality holding f = 3i + 5j − 2k + 7, sampled on a grid that
        // shares nothing with it.
        let f = |i: f64, j: f64, k: f64| 3.0 * i + 5.0 * j - 2.0 * k + 7.0;
        let w = DMat4::from_translation(DVec3::new(1.0, -2.0, 0.5))
            * DMat4::from_rotation_z(0.3)
            * DMat4::from_rotation_x(-0.2)
            * DMat4::from_scale(DVec3::new(0.9, 1.3, 2.1));
        let mut m = grid_modality("ramp", [12, 10, 8], |i, j, k| f(i as f64, j as f64, k as f64) as f32, w);
        m.window = Some([-100.0, 200.0]);
        let v = one(m.clone());
        let g = reference_grid(&v, 20_000).unwrap();
        assert!(g.voxel_count() <= 20_000);
        let c = &resample(&v, &g).unwrap().channels[0];
        let inv = m.world_from_voxel.inverse();
        let mut checked = 0;
        for k in 0..g.dims[2] {
            for j in 0..g.dims[1] {
                for i in 0..g.dims[0] {
                    let q = inv.transform_point3(DVec3::from(g.world_of(i, j, k)));
                    let t = c.data[g.index(i, j, k)];
                    let interior = (0..3).all(|a| q[a] >= 0.0 && q[a] <= (m.dims[a] - 1) as f64);
                    let outside = (0..3).any(|a| q[a] < -0.5 - 1e-6 || q[a] > m.dims[a] as f64 - 0.5 + 1e-6);
                    if interior {
                        let want = f(q.x, q.y, q.z);
                        assert!(
                            (c.denormalize(t) - want).abs() < 1e-3,
                            "at {q:?}: {} vs {want}",
                            c.denormalize(t)
                        );
                        checked += 1;
                    } else if outside {
                        assert_eq!(t, 0.0, "outside the modality at {q:?}");
                    }
                }
            }
        }
        assert!(checked > 1000, "only {checked} interior voxels");
    }

    #[test]
    fn the_half_voxel_border_repeats_the_edge_and_beyond_is_zero() {
        // 4 voxels along x (values 10, 20, 30, 40), 1 mm; sample every 0.25 mm.
        let mut m = grid_modality("edge", [4, 1, 1], |i, _, _| 10.0 * (i + 1) as f32, DMat4::IDENTITY);
        m.window = Some([0.0, 40.0]);
        let g = ReferenceGrid { dims: [25, 1, 1], spacing: [0.25, 1.0, 1.0], origin: [-1.5, 0.0, 0.0] };
        let c = resample_modality(&m, &g, [0.0, 40.0]).unwrap();
        let at = |x: f64| c.denormalize(c.data[((x + 1.5) / 0.25).round() as usize]);
        assert_eq!(at(-1.5), 0.0);
        assert_eq!(at(-0.75), 0.0);
        assert_eq!(at(-0.5), 10.0); // the edge itself is inside
        assert_eq!(at(-0.25), 10.0);
        assert_eq!(at(0.0), 10.0);
        assert!((at(0.25) - 12.5).abs() < 1e-4);
        assert!((at(2.5) - 35.0).abs() < 1e-4);
        assert_eq!(at(3.25), 40.0);
        assert_eq!(at(3.5), 40.0);
        assert_eq!(at(3.75), 0.0);
        assert_eq!(at(4.5), 0.0);
    }

    #[test]
    fn labels_stay_integer() {
        let w = translate_scale([0.3, -0.2, 0.1], [1.0, 1.5, 2.0]);
        let mut m = Modality::new(
            "lab",
            [9, 7, 5],
            Voxels::U8((0..9 * 7 * 5).map(|i| ((i * 7) % 6) as u8 * 3).collect()),
            w * DMat4::from_rotation_y(0.4),
        );
        m.labels = true;
        let v = one(m.clone());
        let g = reference_grid(&v, 5000).unwrap();
        let c = &resample(&v, &g).unwrap().channels[0];
        assert_eq!(c.window, [0.0, 15.0]);
        assert!(c.labels);
        let mut seen = std::collections::BTreeSet::new();
        for &t in &c.data {
            let l = c.denormalize(t);
            assert!((l - l.round()).abs() < 1e-4, "label {l} is not an integer");
            seen.insert(l.round() as i64);
        }
        assert!(seen.iter().all(|l| [0, 3, 6, 9, 12, 15].contains(l)), "{seen:?}");
        assert!(seen.len() >= 5, "{seen:?}");
    }

    #[test]
    fn budget_enlarges_the_grid_uniformly() {
        let m =
            grid_modality("big", [100, 50, 20], |_, _, _| 1.0, translate_scale([0.0; 3], [1.0, 1.0, 2.0]));
        let v = one(m.clone());
        let full = reference_grid(&v, DEFAULT_MAX_VOXELS).unwrap();
        assert_eq!(full.dims, [100, 50, 40]); // 2 mm along z at 1 mm isotropic
        for budget in [1u64, 7, 1000, 100_000, 199_999] {
            let g = reference_grid(&v, budget).unwrap();
            assert!(g.voxel_count() as u64 <= budget, "{budget}: {:?}", g.dims);
            assert!(g.spacing[0] > 1.0 && g.spacing[0] == g.spacing[1] && g.spacing[1] == g.spacing[2]);
            let (lo, hi) = g.world_bounds();
            let (mlo, mhi) = m.world_bounds();
            for a in 0..3 {
                assert!(lo[a] <= mlo[a] + 1e-9 && hi[a] >= mhi[a] - 1e-9);
            }
            // Not needlessly coarse: a few percent finer would not fit.
            let finer = g.spacing[0] / 1.05;
            let count: f64 = (0..3).map(|a| ((mhi[a] - mlo[a]) / finer - 1e-6).ceil().max(1.0)).product();
            assert!(count > budget as f64 || budget == 1, "{budget}: spacing {} is too coarse", g.spacing[0]);
        }
        assert_eq!(reference_grid(&v, 1).unwrap().dims, [1, 1, 1]);
    }

    #[test]
    fn bad_budgets_and_geometry_are_clear_errors() {
        let m = grid_modality("m", [4; 3], |_, _, _| 1.0, DMat4::IDENTITY);
        let v = one(m.clone());
        let e = reference_grid(&v, 0).unwrap_err().to_string();
        assert!(e.contains("voxel budget of 0"), "{e}");
        let e = reference_grid(&v, u64::MAX).unwrap_err().to_string();
        assert!(e.contains("out of range"), "{e}");
        let e = reference_grid(&MultiVolume::default(), 100).unwrap_err().to_string();
        assert!(e.contains("no modalities"), "{e}");
        let mut bad = m.clone();
        bad.world_from_voxel.x_axis.x = f64::NAN;
        let e = reference_grid(&one(bad), 100).unwrap_err().to_string();
        assert!(e.contains("modality `m`") && e.contains("singular or not finite"), "{e}");
        let mut bad = m.clone();
        bad.dims = [4, 4, 5];
        let e = reference_grid(&one(bad), 100).unwrap_err().to_string();
        assert!(e.contains("do not match"), "{e}");
        let mut bad = m.clone();
        bad.window = Some([3.0, 3.0]);
        let g = reference_grid(&v, 100).unwrap();
        let e = resample(&one(bad), &g).unwrap_err().to_string();
        assert!(e.contains("window [3, 3]"), "{e}");
        let e = resample_modality(
            &m,
            &ReferenceGrid { dims: [0, 1, 1], spacing: [1.0; 3], origin: [0.0; 3] },
            [0.0, 1.0],
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("reference grid dims [0, 1, 1]"), "{e}");
        // A tiny spacing with a huge box is enlarged, not allocated.
        let huge = grid_modality("h", [2; 3], |_, _, _| 1.0, translate_scale([0.0; 3], [1e-9, 1e9, 1.0]));
        let g = reference_grid(&one(huge), 1 << 20).unwrap();
        assert!(g.voxel_count() <= 1 << 20);
    }

    #[test]
    fn constant_and_sparse_volumes_normalize_without_dividing_by_zero() {
        let g = ReferenceGrid { dims: [4, 4, 4], spacing: [1.0; 3], origin: [0.0; 3] };
        for (c, want) in [(5.0f32, 1.0f32), (0.0, 0.0), (-7.0, 0.0)] {
            let m = grid_modality("c", [4; 3], |_, _, _| c, DMat4::IDENTITY);
            let ch = &resample(&one(m), &g).unwrap().channels[0];
            assert!(ch.window[0] < ch.window[1], "{:?}", ch.window);
            assert!(ch.data.iter().all(|&t| t == want), "constant {c}: {:?}", &ch.data[..4]);
        }
        // 99.9 % zeros: the percentile window would be [0, 0]; it widens to the range.
        let m = Modality::new(
            "sparse",
            [10, 10, 10],
            Voxels::U8((0..1000).map(|i| if i == 500 { 200 } else { 0 }).collect()),
            DMat4::IDENTITY,
        );
        assert_eq!(normalize::window(&m).unwrap(), [0.0, 200.0]);
    }

    #[test]
    fn the_default_window_is_the_percentiles_in_real_units() {
        // 0..999 with slope 2, intercept −10: nearest-rank 0.5 % and 99.5 % are 5 and 994.
        let m = Modality::new("p", [1000, 1, 1], Voxels::U16((0..1000).collect()), DMat4::IDENTITY)
            .with_scaling(2.0, -10.0);
        assert_eq!(normalize::window(&m).unwrap(), [0.0, 1978.0]);
        let neg = m.clone().with_scaling(-1.0, 0.0);
        assert_eq!(normalize::window(&neg).unwrap(), [-994.0, -5.0]);
        let g = ReferenceGrid { dims: [1000, 1, 1], spacing: [1.0; 3], origin: [0.0; 3] };
        let c = &resample(&one(m), &g).unwrap().channels[0];
        assert_eq!(c.value_range, [-10.0, 1988.0]);
        assert_eq!(c.data[0], 0.0);
        assert_eq!(c.data[999], 1.0);
        assert!((c.data[500] as f64 - 990.0 / 1978.0).abs() < 1e-6);
    }

    #[test]
    fn a_cancel_stops_resampling_within_a_slice_per_thread() {
        use std::sync::Arc;
        use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
        let m = grid_modality("a", [4, 4, 1024], |i, _, _| i as f32, DMat4::IDENTITY);
        let v = one(m.clone());
        let g = reference_grid(&v, DEFAULT_MAX_VOXELS).unwrap();
        // Set before: nothing is resampled.
        let flag = Arc::new(AtomicBool::new(true));
        let e = resample_cancellable(&v, &g, &Cancel::new(flag.clone())).unwrap_err();
        assert!(matches!(e, VolumeError::Cancelled), "{e}");
        // Set by the first sample: each thread finishes at most the slice it is in, so far
        // fewer than the 1024 slices are sampled, and the result is the cancel, not a grid.
        flag.store(false, Ordering::SeqCst);
        let cancel = Cancel::new(flag.clone());
        let map = Map::new(&m.world_from_voxel.inverse(), &g);
        let samples = AtomicUsize::new(0);
        let mut data = vec![0f32; g.voxel_count()];
        let sample = |_q: DVec3| {
            flag.store(true, Ordering::SeqCst);
            samples.fetch_add(1, Ordering::Relaxed);
            Some(1.0)
        };
        fill(&mut data, &g, &map, sample, Norm { slope: 1.0, inter: 0.0 }, &cancel);
        let slices = samples.load(Ordering::Relaxed).div_ceil(16);
        assert!(slices < 512, "{slices} of 1024 slices sampled after the cancel");
        assert!(matches!(cancel.check(), Err(VolumeError::Cancelled)));
    }
}
