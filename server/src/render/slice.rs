//! Slice views on the CPU: an axial, coronal or sagittal cut through the resampled modalities,
//! coloured by the scene's transfer functions, and a probe of every modality's value at a
//! point. Pure functions over a [`ResampledVolume`]; the service (`service/slice.rs`) wraps
//! them in REST and WebSocket requests (`docs/api.md`, `docs/protocol.md`).
//!
//! **Positions** are fractions 0..1 of the volume's world box (the reference grid's box,
//! voxel centres ± half a voxel) along each world axis (RAS: x right, y anterior, z superior).
//! A fraction `f` along an axis of `n` voxels is the continuous voxel coordinate `f·n − ½`, so
//! voxel `i`'s centre is at `(i + ½) / n`.
//!
//! **Planes** (image column u left → right, row v top → bottom, both 0..1 across the box):
//!
//! | axis | fixed | left → right | top → bottom |
//! |---|---|---|---|
//! | `axial` | z | R → L (x from 1 to 0) | A → P (y from 1 to 0) |
//! | `coronal` | y | R → L (x from 1 to 0) | S → I (z from 1 to 0) |
//! | `sagittal` | x | P → A (y from 0 to 1) | S → I (z from 1 to 0) |
//!
//! Axial and coronal slices are drawn as radiologists read them (the patient's right on the
//! left of the image, seen from the feet and from the front). The image spans the box's
//! cross-section exactly: a client that wants square pixels asks for a size with the aspect
//! ratio [`plane_size_mm`] gives.
//!
//! **Sampling**: pixel centres; trilinear for intensity modalities, nearest for label
//! modalities (as the 3D renderers sample them); outside the grid the edge voxels hold.
//!
//! **Colour**: the 3D view's fusion of modalities at one sample (`docs/scene.md`): per
//! modality `(c_i, α_i) = TF_i(x_i)`, `α = 1 − Π(1 − α_i)`, `c = Σ α_i c_i / Σ α_i`,
//! composited over black (`α · c`). A slice is one sample thick, and transfer-function
//! opacities are per step of one voxel (0.05 is typical), so each function's opacity is first
//! scaled so that its most opaque point is fully opaque: `α_i ← α_i / max_v α_i(v)`. A
//! modality without a transfer function, or one that is transparent everywhere, adds nothing.

use rayon::prelude::*;

use super::output::srgb8;
use super::scene::TransferFunction;
use crate::volume::{Channel, ReferenceGrid, ResampledVolume};

/// A slice orientation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Axis {
    /// Constant z (superior): seen from the feet.
    Axial,
    /// Constant y (anterior): seen from the front.
    Coronal,
    /// Constant x (right): seen from the patient's left.
    Sagittal,
}

/// The three axes, in the order the viewer shows them.
pub const AXES: [Axis; 3] = [Axis::Axial, Axis::Coronal, Axis::Sagittal];

impl Axis {
    /// `axial`, `coronal`, `sagittal`.
    pub fn parse(s: &str) -> Option<Axis> {
        match s {
            "axial" => Some(Axis::Axial),
            "coronal" => Some(Axis::Coronal),
            "sagittal" => Some(Axis::Sagittal),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Axis::Axial => "axial",
            Axis::Coronal => "coronal",
            Axis::Sagittal => "sagittal",
        }
    }

    /// 0, 1, 2 in [`AXES`] order.
    pub fn index(self) -> usize {
        match self {
            Axis::Axial => 0,
            Axis::Coronal => 1,
            Axis::Sagittal => 2,
        }
    }

    /// The world axis (0 = x, 1 = y, 2 = z) the slice is perpendicular to.
    pub fn normal(self) -> usize {
        match self {
            Axis::Axial => 2,
            Axis::Coronal => 1,
            Axis::Sagittal => 0,
        }
    }

    /// The in-plane world axes: (along the image's columns, along its rows), each with
    /// whether the fraction falls as u (or v) grows.
    pub fn in_plane(self) -> ((usize, bool), (usize, bool)) {
        match self {
            Axis::Axial => ((0, true), (1, true)),
            Axis::Coronal => ((0, true), (2, true)),
            Axis::Sagittal => ((1, false), (2, true)),
        }
    }

    /// The anatomical letters at the image's left, right, top and bottom edges.
    pub fn edge_letters(self) -> [&'static str; 4] {
        match self {
            Axis::Axial => ["R", "L", "A", "P"],
            Axis::Coronal => ["R", "L", "S", "I"],
            Axis::Sagittal => ["P", "A", "S", "I"],
        }
    }
}

/// The box fractions of image point (u, v) (each 0..1, u left → right, v top → bottom) of a
/// slice at `position` (fraction along the axis).
pub fn plane_point(axis: Axis, position: f64, u: f64, v: f64) -> [f64; 3] {
    let mut p = [0.0; 3];
    p[axis.normal()] = position;
    let ((ua, uflip), (va, vflip)) = axis.in_plane();
    p[ua] = if uflip { 1.0 - u } else { u };
    p[va] = if vflip { 1.0 - v } else { v };
    p
}

/// The image point (u, v) where box fractions `p` fall on a slice of `axis` (the inverse of
/// [`plane_point`] for the in-plane axes).
pub fn image_point(axis: Axis, p: [f64; 3]) -> (f64, f64) {
    let ((ua, uflip), (va, vflip)) = axis.in_plane();
    let u = if uflip { 1.0 - p[ua] } else { p[ua] };
    let v = if vflip { 1.0 - p[va] } else { p[va] };
    (u, v)
}

/// Width and height in mm of a slice of `axis` through `grid`'s box.
pub fn plane_size_mm(grid: &ReferenceGrid, axis: Axis) -> [f64; 2] {
    let ((ua, _), (va, _)) = axis.in_plane();
    let extent = |a: usize| grid.dims[a] as f64 * grid.spacing[a];
    [extent(ua), extent(va)]
}

/// World position (mm) of box fractions `p`.
pub fn world_of_fraction(grid: &ReferenceGrid, p: [f64; 3]) -> [f64; 3] {
    let (lo, hi) = grid.world_bounds();
    std::array::from_fn(|a| lo[a] + p[a] * (hi[a] - lo[a]))
}

/// The voxel whose cell holds box fractions `p` (clamped to the grid).
pub fn voxel_of_fraction(grid: &ReferenceGrid, p: [f64; 3]) -> [usize; 3] {
    std::array::from_fn(|a| {
        let n = grid.dims[a];
        ((p[a] * n as f64).floor().max(0.0) as usize).min(n - 1)
    })
}

/// Continuous voxel coordinate of fraction `f` along an axis of `n` voxels, clamped to the
/// voxel centres `[0, n − 1]`.
#[inline]
fn voxel_coord(f: f64, n: usize) -> f64 {
    (f * n as f64 - 0.5).clamp(0.0, (n - 1) as f64)
}

/// The normalized intensity (0..1) of `channel` at box fractions `p`: nearest for a label
/// modality, else trilinear.
pub fn sample(channel: &Channel, grid: &ReferenceGrid, p: [f64; 3]) -> f32 {
    let d = grid.dims;
    let q: [f64; 3] = std::array::from_fn(|a| voxel_coord(p[a], d[a]));
    let data = &channel.data;
    if channel.labels {
        let i: [usize; 3] = std::array::from_fn(|a| (q[a].round() as usize).min(d[a] - 1));
        return data[grid.index(i[0], i[1], i[2])];
    }
    let i0: [usize; 3] = std::array::from_fn(|a| (q[a].floor() as usize).min(d[a] - 1));
    let i1: [usize; 3] = std::array::from_fn(|a| (i0[a] + 1).min(d[a] - 1));
    let f: [f32; 3] = std::array::from_fn(|a| (q[a] - i0[a] as f64) as f32);
    let at = |x: usize, y: usize, z: usize| data[grid.index(x, y, z)];
    let lerp = |a: f32, b: f32, t: f32| a + (b - a) * t;
    let c00 = lerp(at(i0[0], i0[1], i0[2]), at(i1[0], i0[1], i0[2]), f[0]);
    let c10 = lerp(at(i0[0], i1[1], i0[2]), at(i1[0], i1[1], i0[2]), f[0]);
    let c01 = lerp(at(i0[0], i0[1], i1[2]), at(i1[0], i0[1], i1[2]), f[0]);
    let c11 = lerp(at(i0[0], i1[1], i1[2]), at(i1[0], i1[1], i1[2]), f[0]);
    lerp(lerp(c00, c10, f[1]), lerp(c01, c11, f[1]), f[2])
}

/// A transfer function with its opacity scaled for a one-sample-thick slice.
struct SliceTf<'a> {
    tf: &'a TransferFunction,
    /// The function's largest opacity (> 0).
    max_alpha: f32,
}

fn slice_tfs(tfs: &[Option<TransferFunction>]) -> Vec<Option<SliceTf<'_>>> {
    tfs.iter()
        .map(|tf| {
            let tf = tf.as_ref()?;
            let max = tf.points.iter().map(|p| p[4]).fold(0.0f32, f32::max);
            (max > 0.0).then_some(SliceTf { tf, max_alpha: max })
        })
        .collect()
}

/// The fused colour (linear RGB over black) of normalized intensities `x` (one per modality).
fn fuse(tfs: &[Option<SliceTf<'_>>], x: impl Iterator<Item = f32>) -> [f32; 3] {
    let mut transmit = 1.0f32;
    let mut sum_a = 0.0f32;
    let mut sum_c = [0.0f32; 3];
    for (tf, x) in tfs.iter().zip(x) {
        let Some(tf) = tf else { continue };
        let [r, g, b, a] = tf.tf.eval(x);
        let a = (a / tf.max_alpha).clamp(0.0, 1.0);
        if a <= 0.0 {
            continue;
        }
        transmit *= 1.0 - a;
        sum_a += a;
        sum_c[0] += a * r;
        sum_c[1] += a * g;
        sum_c[2] += a * b;
    }
    if sum_a <= 0.0 {
        return [0.0; 3];
    }
    let alpha = 1.0 - transmit;
    sum_c.map(|c| alpha * c / sum_a)
}

/// Renders a `width` × `height` slice of `axis` at `position` (fraction 0..1 along the axis)
/// as RGBA8 sRGB (alpha 255), coloured by `tfs` (one per modality of `volume`, in its order;
/// `None` = invisible). Callers check the size; `position` is clamped to 0..1.
pub fn render_slice(
    volume: &ResampledVolume,
    tfs: &[Option<TransferFunction>],
    axis: Axis,
    position: f64,
    width: u32,
    height: u32,
) -> image::RgbaImage {
    let position = if position.is_finite() { position.clamp(0.0, 1.0) } else { 0.5 };
    let tfs = slice_tfs(tfs);
    let (w, h) = (width.max(1) as usize, height.max(1) as usize);
    let mut raw = vec![0u8; w * h * 4];
    raw.par_chunks_mut(w * 4).enumerate().for_each(|(row, out)| {
        let v = (row as f64 + 0.5) / h as f64;
        for (col, px) in out.chunks_exact_mut(4).enumerate() {
            let u = (col as f64 + 0.5) / w as f64;
            let p = plane_point(axis, position, u, v);
            let x = volume.channels.iter().map(|c| sample(c, &volume.grid, p));
            px.copy_from_slice(&srgb8(fuse(&tfs, x)));
        }
    });
    image::RgbaImage::from_raw(w as u32, h as u32, raw).expect("buffer of w × h × 4 bytes")
}

/// One modality's value at a probed point.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct ProbeValue {
    pub name: String,
    /// In the modality's units (its window mapped back; the resampled volume holds values
    /// clamped to the window, so values beyond it read as its ends).
    pub value: f64,
    /// The normalized intensity (0..1) the transfer functions see.
    pub normalized: f32,
    pub unit: Option<String>,
    pub labels: bool,
    /// A label modality's label (the value rounded); None for intensity modalities.
    pub label: Option<i64>,
}

/// Every modality's value at box fractions `p` (each clamped to 0..1), sampled as slices are.
pub fn probe(volume: &ResampledVolume, p: [f64; 3]) -> Vec<ProbeValue> {
    let p = p.map(|f| if f.is_finite() { f.clamp(0.0, 1.0) } else { 0.5 });
    volume
        .channels
        .iter()
        .map(|c| {
            let t = sample(c, &volume.grid, p);
            let value = c.denormalize(t);
            ProbeValue {
                name: c.name.clone(),
                value,
                normalized: t,
                unit: c.unit.clone(),
                labels: c.labels,
                label: c.labels.then(|| value.round() as i64),
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::volume::VoxelType;

    /// A known phantom: `a` = (i + 10 j + 100 k) / 1000 at voxel (i, j, k) (a window of
    /// [0, 1000] real units), and the labels 0..=3 in `l` = (i + j + k) mod 4 (window [0, 3]).
    fn phantom(dims: [usize; 3]) -> ResampledVolume {
        let grid = ReferenceGrid { dims, spacing: [1.0, 2.0, 0.5], origin: [-3.0, 4.0, 10.0] };
        let mut a = Vec::new();
        let mut l = Vec::new();
        for k in 0..dims[2] {
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    a.push((i + 10 * j + 100 * k) as f32 / 1000.0);
                    l.push(((i + j + k) % 4) as f32 / 3.0);
                }
            }
        }
        let ch = |name: &str, data, window, labels| Channel {
            name: name.into(),
            data,
            window,
            value_range: window,
            unit: Some("HU".into()),
            labels,
            source_type: VoxelType::I16,
        };
        ResampledVolume {
            name: "p".into(),
            grid,
            channels: vec![ch("a", a, [0.0, 1000.0], false), ch("l", l, [0.0, 3.0], true)],
        }
    }

    fn centre(grid: &ReferenceGrid, i: [usize; 3]) -> [f64; 3] {
        std::array::from_fn(|a| (i[a] as f64 + 0.5) / grid.dims[a] as f64)
    }

    #[test]
    fn the_value_at_a_voxel_centre_is_the_voxel() {
        let v = phantom([5, 4, 3]);
        for k in 0..3 {
            for j in 0..4 {
                for i in 0..5 {
                    let p = probe(&v, centre(&v.grid, [i, j, k]));
                    let want = (i + 10 * j + 100 * k) as f64;
                    assert!((p[0].value - want).abs() < 1e-3, "({i},{j},{k}): {} vs {want}", p[0].value);
                    assert_eq!(p[0].unit.as_deref(), Some("HU"));
                    assert_eq!(p[1].label, Some(((i + j + k) % 4) as i64));
                    assert_eq!(p[0].label, None);
                    assert_eq!(voxel_of_fraction(&v.grid, centre(&v.grid, [i, j, k])), [i, j, k]);
                }
            }
        }
    }

    #[test]
    fn between_centres_intensities_interpolate_and_labels_do_not() {
        let v = phantom([5, 4, 3]);
        // Halfway between voxels (1,1,1) and (2,1,1).
        let mut p = centre(&v.grid, [1, 1, 1]);
        p[0] += 0.5 / 5.0;
        let got = probe(&v, p);
        assert!((got[0].value - 111.5).abs() < 1e-3, "{}", got[0].value);
        let l = got[1].label.unwrap();
        assert!(l == 3 || l == 0, "a label of either neighbour, never a mix: {l}");
        // Outside the box the edge holds; NaN is the centre.
        assert!((probe(&v, [-1.0, 0.0, 0.0])[0].value - 0.0).abs() < 1e-3);
        assert!((probe(&v, [f64::NAN; 3])[0].value - probe(&v, [0.5; 3])[0].value).abs() < 1e-9);
    }

    #[test]
    fn planes_map_the_image_to_ras_as_documented() {
        // Axial: the patient's right (x = 1) on the left, anterior (y = 1) at the top.
        assert_eq!(plane_point(Axis::Axial, 0.3, 0.0, 0.0), [1.0, 1.0, 0.3]);
        assert_eq!(plane_point(Axis::Coronal, 0.3, 0.0, 0.0), [1.0, 0.3, 1.0]);
        assert_eq!(plane_point(Axis::Sagittal, 0.3, 0.0, 0.0), [0.3, 0.0, 1.0]);
        for axis in AXES {
            let p = plane_point(axis, 0.7, 0.25, 0.6);
            let (u, v) = image_point(axis, p);
            assert!((u - 0.25).abs() < 1e-12 && (v - 0.6).abs() < 1e-12, "{axis:?}");
            assert_eq!(p[axis.normal()], 0.7);
            assert_eq!(Axis::parse(axis.name()), Some(axis));
        }
        assert_eq!(Axis::parse("Axial"), None);
        let g = ReferenceGrid { dims: [10, 20, 30], spacing: [1.0, 0.5, 2.0], origin: [0.0; 3] };
        assert_eq!(plane_size_mm(&g, Axis::Axial), [10.0, 10.0]);
        assert_eq!(plane_size_mm(&g, Axis::Sagittal), [10.0, 60.0]);
        let w = world_of_fraction(&g, [0.0, 0.5, 1.0]);
        assert_eq!(w, [-0.5, 4.75, 59.0]);
    }

    #[test]
    fn slice_pixels_show_the_voxels_through_the_transfer_function() {
        // 4 × 4 × 2 voxels: a 4 × 4 axial slice at the upper layer has one pixel per voxel.
        let v = phantom([4, 4, 2]);
        // Grey ramp over the value, opacity 0.1 everywhere: scaled to opaque.
        let grey = TransferFunction { points: vec![[0.0, 0.0, 0.0, 0.0, 0.1], [1.0, 1.0, 1.0, 1.0, 0.1]] };
        let img = render_slice(&v, &[Some(grey), None], Axis::Axial, 0.75, 4, 4);
        for (col, row, px) in img.enumerate_pixels().map(|(c, r, p)| (c as usize, r as usize, p)) {
            let (i, j, k) = (3 - col, 3 - row, 1); // R → L, A → P
            let t = (i + 10 * j + 100 * k) as f32 / 1000.0;
            assert_eq!(px.0, srgb8([t, t, t]), "pixel ({col}, {row}) = voxel ({i}, {j}, {k})");
        }
        // Nothing visible: black.
        let img = render_slice(&v, &[None, None], Axis::Coronal, 0.5, 3, 2);
        assert!(img.pixels().all(|p| p.0 == [0, 0, 0, 255]));
    }

    #[test]
    fn modalities_fuse_as_in_the_3d_view() {
        let red = TransferFunction { points: vec![[0.0, 1.0, 0.0, 0.0, 0.5]] };
        let blue = TransferFunction { points: vec![[0.0, 0.0, 0.0, 1.0, 0.25]] };
        let tfs = [Some(red), Some(blue)];
        let s = slice_tfs(&tfs);
        // Both scaled to opaque: α = 1, c = the mean of red and blue.
        let c = fuse(&s, [0.3f32, 0.7].into_iter());
        assert!((c[0] - 0.5).abs() < 1e-6 && c[1] == 0.0 && (c[2] - 0.5).abs() < 1e-6, "{c:?}");
        // A label function that shows only label 1 of 0..=2 (normalized 0.5).
        let only1 = TransferFunction {
            points: vec![[0.0, 1.0, 1.0, 0.0, 0.0], [0.5, 1.0, 1.0, 0.0, 0.8], [0.5001, 1.0, 1.0, 0.0, 0.0]],
        };
        let tfs = [Some(only1)];
        let s = slice_tfs(&tfs);
        assert_eq!(fuse(&s, [0.5f32].into_iter()), [1.0, 1.0, 0.0]);
        assert_eq!(fuse(&s, [1.0f32].into_iter()), [0.0; 3]);
    }
}
