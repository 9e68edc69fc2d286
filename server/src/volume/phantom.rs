//! The deterministic procedural demo phantom: a head with four co-registered modalities whose
//! structures overlap only partly.
//!
//! | modality | type | shows |
//! |---|---|---|
//! | `CT` | i16, HU | bone bright (skull with dense outer/inner tables and a softer diploë, a vertebra in the neck), soft tissue, CSF a little darker; the lesion is invisible |
//! | `MRI` | u16 | T1-like: scalp fat bright, bone dark, white matter brighter than the folded grey cortex, dark ventricles, a bright (enhancing) lesion seen in MRI only, vessels as dark flow voids |
//! | `vessels` | u8 | a branching vessel tree (two roots rising through the neck and the skull base, then branching through grey and white matter, ventricles and lesion) |
//! | `labels` | u8, labels | the tissue classes of [`label`] |
//!
//! The geometry is defined in normalized coordinates `u ∈ (-1, 1)³` (x right, y anterior,
//! z superior), so every size shows the same head; the world is 1 mm isotropic, centred at
//! the origin (a `size`³ phantom is `size` mm wide). Noise and the vessel tree come from a
//! fixed-seed splitmix64, and each voxel depends only on its own index and the size: the same
//! size gives identical voxels every time, on any number of threads. Built slice-parallel.

use glam::{DMat4, DVec3};
use rayon::prelude::*;

use super::{Modality, MultiVolume, Voxels};

/// Default edge length of the demo phantom.
pub const DEFAULT_DEMO_SIZE: usize = 128;

/// Smallest edge length; smaller requests are raised to it.
pub const MIN_DEMO_SIZE: usize = 2;

/// The label values of the phantom's `labels` modality.
pub mod label {
    pub const AIR: u8 = 0;
    pub const SOFT_TISSUE: u8 = 1;
    pub const BONE: u8 = 2;
    pub const CSF: u8 = 3;
    pub const GREY_MATTER: u8 = 4;
    pub const WHITE_MATTER: u8 = 5;
    pub const VENTRICLE: u8 = 6;
    pub const LESION: u8 = 7;
    /// Names by label value.
    pub const NAMES: [&str; 8] =
        ["air", "soft tissue", "bone", "csf", "grey matter", "white matter", "ventricle", "lesion"];
}

const SEED: u64 = 0x6d6d_7669_2d70_6831; // "mmvi-ph1"

/// A multimodal phantom of `size`³ voxels (`size` below [`MIN_DEMO_SIZE`] is raised to it).
pub fn phantom(size: usize) -> MultiVolume {
    let n = size.max(MIN_DEMO_SIZE);
    let tree = vessel_tree();
    let slice = n * n;
    let total = slice * n;
    let mut ct = vec![0i16; total];
    let mut mri = vec![0u16; total];
    let mut ves = vec![0u8; total];
    let mut lab = vec![0u8; total];
    ct.par_chunks_mut(slice)
        .zip(mri.par_chunks_mut(slice))
        .zip(ves.par_chunks_mut(slice))
        .zip(lab.par_chunks_mut(slice))
        .enumerate()
        .for_each(|(k, (((ct, mri), ves), lab))| build_slice(n, k, &tree, ct, mri, ves, lab));

    let c = -(n as f64 - 1.0) / 2.0;
    let world_from_voxel = DMat4::from_translation(DVec3::splat(c));
    let dims = [n; 3];
    let mut ct = Modality::new("CT", dims, Voxels::I16(ct), world_from_voxel);
    ct.unit = Some("HU".into());
    let mri = Modality::new("MRI", dims, Voxels::U16(mri), world_from_voxel);
    let ves = Modality::new("vessels", dims, Voxels::U8(ves), world_from_voxel);
    let mut lab = Modality::new("labels", dims, Voxels::U8(lab), world_from_voxel);
    lab.labels = true;
    MultiVolume { name: "phantom".into(), modalities: vec![ct, mri, ves, lab] }
}

/// Normalized coordinate of voxel index `i` on an `n`-voxel axis: voxel centres spread
/// evenly over (-1, 1).
#[inline]
fn norm_coord(i: usize, n: usize) -> f64 {
    (2.0 * i as f64 + 1.0 - n as f64) / n as f64
}

/// Index range `[lo, hi)` of voxels whose normalized centre lies in `[a, b]`.
fn index_range(a: f64, b: f64, n: usize) -> (usize, usize) {
    let to_i = |u: f64| (u * n as f64 + n as f64 - 1.0) / 2.0;
    let lo = to_i(a).ceil().max(0.0);
    let hi = (to_i(b).floor() + 1.0).min(n as f64);
    if hi <= lo { (0, 0) } else { (lo as usize, hi as usize) }
}

const HEAD_CENTRE: DVec3 = DVec3::new(0.0, 0.0, 0.08);
const HEAD_RADII: DVec3 = DVec3::new(0.74, 0.90, 0.80);

/// Ellipsoidal radius of the head: 1 on the skin, 0 at the centre.
#[inline]
fn head_radius(u: DVec3) -> f64 {
    ((u - HEAD_CENTRE) / HEAD_RADII).length()
}

/// The tissue at `u` and, for bone in the skull, where in the shell it lies (0 outer, 1 inner).
fn tissue(u: DVec3) -> (u8, f64) {
    use label::*;
    let e = head_radius(u);
    if e > 1.0 {
        // The neck below the head, with a vertebra in it.
        let neck = (u.x / 0.34).powi(2) + ((u.y + 0.08) / 0.38).powi(2) <= 1.0 && u.z < 0.0;
        if !neck {
            return (AIR, 0.0);
        }
        let vertebra = (u.x / 0.09).powi(2) + ((u.y + 0.17) / 0.09).powi(2) <= 1.0;
        return if vertebra { (BONE, 0.5) } else { (SOFT_TISSUE, 0.0) };
    }
    let skull_inner = 0.82 + 0.012 * (5.0 * u.x).sin() * (4.0 * u.y + 1.0).cos();
    if e > 0.92 {
        return (SOFT_TISSUE, 0.0);
    }
    if e > skull_inner {
        return (BONE, (0.92 - e) / (0.92 - skull_inner));
    }
    if e > 0.79 {
        return (CSF, 0.0);
    }
    let lesion_r = 0.11 * (1.0 + 0.15 * (9.0 * u.x).sin() * (7.0 * u.z + 0.5).sin());
    if (u - DVec3::new(0.34, 0.22, 0.28)).length() < lesion_r {
        return (LESION, 0.0);
    }
    for side in [-1.0, 1.0] {
        let v = (u - DVec3::new(0.11 * side, -0.02, 0.14)) / DVec3::new(0.06, 0.26, 0.10);
        // Horns that curve down towards the back.
        let v = v - DVec3::new(0.0, 0.0, -0.6 * (v.y.min(0.0)).powi(2));
        if v.length() < 1.0 {
            return (VENTRICLE, 0.0);
        }
    }
    let gyri = 0.045 * (11.0 * u.x + 1.3).sin() * (9.0 * u.y + 0.4).sin() * (10.0 * u.z + 2.1).sin();
    if e > 0.64 + gyri { (GREY_MATTER, 0.0) } else { (WHITE_MATTER, 0.0) }
}

/// One capsule of the vessel tree, radius varying linearly from `a` to `b`.
struct Segment {
    a: DVec3,
    b: DVec3,
    ra: f64,
    rb: f64,
    lo: DVec3,
    hi: DVec3,
}

impl Segment {
    fn new(a: DVec3, b: DVec3, ra: f64, rb: f64) -> Segment {
        let r = ra.max(rb);
        Segment { a, b, ra, rb, lo: a.min(b) - DVec3::splat(r), hi: a.max(b) + DVec3::splat(r) }
    }

    /// Distance to the axis and the radius at the closest point.
    #[inline]
    fn distance(&self, p: DVec3) -> (f64, f64) {
        let ab = self.b - self.a;
        let t = ((p - self.a).dot(ab) / ab.length_squared().max(1e-300)).clamp(0.0, 1.0);
        let r = self.ra + (self.rb - self.ra) * t;
        ((p - (self.a + ab * t)).length(), r)
    }
}

struct SplitMix(u64);

impl SplitMix {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        mix64(self.0)
    }

    /// Uniform in [0, 1).
    fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in [a, b).
    fn range(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.unit()
    }
}

#[inline]
fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Triangular noise in (-1, 1) for voxel `idx`, stream `s`.
#[inline]
fn noise(idx: u64, s: u64) -> f64 {
    let h = mix64(SEED ^ idx.wrapping_mul(0x2545_f491_4f6c_dd1d) ^ s.wrapping_mul(0x9e37_79b9_7f4a_7c15));
    let a = (h >> 40) as f64 / (1u64 << 24) as f64;
    let b = ((h >> 16) & 0xff_ffff) as f64 / (1u64 << 24) as f64;
    a + b - 1.0
}

/// The vessel tree in normalized coordinates: two roots rising through the neck, entering
/// the skull base and branching six times inside the head.
fn vessel_tree() -> Vec<Segment> {
    let mut rng = SplitMix(SEED);
    let mut out = Vec::new();
    for side in [-1.0, 1.0] {
        let start = DVec3::new(0.16 * side, 0.04, -1.05);
        let dir = DVec3::new(-0.06 * side, 0.05, 1.0).normalize();
        branch(&mut rng, &mut out, start, dir, 0.55, 0.045, 0);
    }
    out
}

fn branch(rng: &mut SplitMix, out: &mut Vec<Segment>, p: DVec3, dir: DVec3, len: f64, r: f64, depth: u32) {
    const MAX_DEPTH: u32 = 6;
    let end = p + dir * len;
    let r_end = r * 0.85;
    out.push(Segment::new(p, end, r, r_end));
    if depth >= MAX_DEPTH {
        return;
    }
    // A random direction perpendicular to the parent splits the two children.
    let any = DVec3::new(rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), rng.range(-1.0, 1.0));
    let perp = dir.cross(any).try_normalize().unwrap_or_else(|| dir.any_orthonormal_vector());
    for sign in [1.0, -1.0] {
        let spread = rng.range(0.45, 0.95);
        let mut d = (dir + perp * (sign * spread)).normalize();
        // Keep the tree inside the head: turn branches back from the skull.
        let tip = end + d * len * 0.75;
        if head_radius(tip) > 0.76 {
            let outward = ((tip - HEAD_CENTRE) / (HEAD_RADII * HEAD_RADII)).normalize();
            let dot = d.dot(outward);
            if dot > 0.0 {
                d = (d - outward * (1.6 * dot)).normalize();
            }
        }
        let shrink = rng.range(0.65, 0.8);
        branch(rng, out, end, d, len * shrink, r * 0.76, depth + 1);
    }
}

#[allow(clippy::too_many_arguments)]
fn build_slice(
    n: usize,
    k: usize,
    tree: &[Segment],
    ct: &mut [i16],
    mri: &mut [u16],
    ves: &mut [u8],
    lab: &mut [u8],
) {
    use label::*;
    let uz = norm_coord(k, n);
    // Half a voxel in normalized units: the soft edge of the vessels, and their least radius.
    let h = 1.0 / n as f64;
    let mut vf = vec![0f32; n * n];
    for s in tree.iter().filter(|s| s.lo.z - h <= uz && uz <= s.hi.z + h) {
        let (i0, i1) = index_range(s.lo.x - h, s.hi.x + h, n);
        let (j0, j1) = index_range(s.lo.y - h, s.hi.y + h, n);
        for j in j0..j1 {
            let uy = norm_coord(j, n);
            for i in i0..i1 {
                let u = DVec3::new(norm_coord(i, n), uy, uz);
                let (d, r) = s.distance(u);
                let r = r.max(1.2 * h);
                let edge = ((r + h - d) / (2.0 * h)).clamp(0.0, 1.0);
                if edge > 0.0 {
                    let core = 1.0 - 0.35 * (d.min(r) / r).powi(2);
                    let v = (edge * core) as f32;
                    let o = &mut vf[i + n * j];
                    *o = o.max(v);
                }
            }
        }
    }
    for j in 0..n {
        let uy = norm_coord(j, n);
        for i in 0..n {
            let o = i + n * j;
            let idx = (o + n * n * k) as u64;
            let u = DVec3::new(norm_coord(i, n), uy, uz);
            let (t, shell) = tissue(u);
            let (mut hu, mut mr) = match t {
                AIR => (-1000.0, 0.0),
                SOFT_TISSUE => (-40.0, 1300.0),
                BONE if u.z < -0.2 && head_radius(u) > 1.0 => (1000.0, 60.0),
                BONE => (1600.0 - 900.0 * (std::f64::consts::PI * shell).sin(), 60.0),
                CSF => (8.0, 180.0),
                GREY_MATTER => (42.0, 650.0),
                WHITE_MATTER => (28.0, 950.0),
                VENTRICLE => (6.0, 160.0),
                _ => (34.0, 1900.0), // LESION: like brain in CT, bright in MRI
            };
            let v = if t == AIR { 0.0 } else { vf[o] as f64 };
            if v > 0.0 {
                hu += (60.0 - hu) * v.min(1.0) * if t == BONE { 0.5 } else { 1.0 };
                mr += (250.0 - mr) * v.min(1.0);
            }
            if t == AIR {
                hu += 5.0 * noise(idx, 0);
                mr = 12.0 * noise(idx, 1).abs();
            } else {
                hu += 10.0 * noise(idx, 0);
                mr += 30.0 * noise(idx, 1);
            }
            ct[o] = hu.round().clamp(-1024.0, 3071.0) as i16;
            mri[o] = mr.round().clamp(0.0, 65535.0) as u16;
            ves[o] = (255.0 * v).round().clamp(0.0, 255.0) as u8;
            lab[o] = t;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::volume::VoxelType;

    #[test]
    fn same_size_gives_identical_voxels() {
        let a = phantom(40);
        let b = phantom(40);
        for (x, y) in a.modalities.iter().zip(&b.modalities) {
            assert_eq!(x.voxels, y.voxels, "{}", x.name);
            assert_eq!(x.world_from_voxel, y.world_from_voxel);
        }
        // On one thread too.
        let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("pool");
        let c = pool.install(|| phantom(40));
        for (x, y) in a.modalities.iter().zip(&c.modalities) {
            assert_eq!(x.voxels, y.voxels, "{}", x.name);
        }
    }

    #[test]
    fn types_world_and_tiny_sizes() {
        for n in [0, 1, 2, 3, 17] {
            let p = phantom(n);
            let n = n.max(MIN_DEMO_SIZE);
            let types: Vec<_> = p.modalities.iter().map(|m| m.voxel_type()).collect();
            assert_eq!(types, [VoxelType::I16, VoxelType::U16, VoxelType::U8, VoxelType::U8]);
            for m in &p.modalities {
                assert_eq!(m.dims, [n; 3]);
                assert_eq!(m.spacing(), [1.0; 3]);
                let (lo, hi) = m.world_bounds();
                assert_eq!(lo, [-(n as f64) / 2.0; 3], "{}", m.name);
                assert_eq!(hi, [n as f64 / 2.0; 3], "{}", m.name);
            }
            assert!(p.modalities[3].labels);
            assert_eq!(p.modalities[0].unit.as_deref(), Some("HU"));
        }
    }

    #[test]
    fn structures_overlap_only_partly() {
        let p = phantom(64);
        let [ct, mri, ves, lab] = [0, 1, 2, 3].map(|i| &p.modalities[i]);
        let n = ct.voxel_count();
        let mean_in = |m: &Modality, l: u8| {
            let (s, c) = (0..n)
                .filter(|&i| lab.voxels.get_f64(i) as u8 == l)
                .fold((0.0, 0usize), |(s, c), i| (s + m.voxels.get_f64(i), c + 1));
            assert!(c > 0, "label {} is empty", label::NAMES[l as usize]);
            s / c as f64
        };
        use label::*;
        // CT: bone bright; the lesion looks like brain.
        assert!(mean_in(ct, BONE) > 700.0);
        assert!((mean_in(ct, LESION) - mean_in(ct, WHITE_MATTER)).abs() < 30.0);
        // MRI: the lesion is bright, bone dark, white brighter than grey.
        assert!(mean_in(mri, LESION) > 1.5 * mean_in(mri, WHITE_MATTER));
        assert!(mean_in(mri, BONE) < 0.2 * mean_in(mri, GREY_MATTER));
        assert!(mean_in(mri, WHITE_MATTER) > mean_in(mri, GREY_MATTER));
        // Vessels cross several tissues but fill none of them.
        let vessel = |i: usize| ves.voxels.get_f64(i) > 127.0;
        let mut crossed = [0usize; 8];
        for i in (0..n).filter(|&i| vessel(i)) {
            crossed[lab.voxels.get_f64(i) as usize] += 1;
        }
        let total: usize = crossed.iter().sum();
        assert!(total > 100, "vessel tree too small: {total} voxels");
        assert_eq!(crossed[AIR as usize], 0, "vessels outside the body");
        let tissues = crossed.iter().filter(|&&c| c > 0).count();
        assert!(tissues >= 4, "vessels cross only {tissues} tissues: {crossed:?}");
        assert!(crossed[BONE as usize] > 0, "vessels never pass the skull base / neck bone");
        for l in [BONE, GREY_MATTER, WHITE_MATTER] {
            let all = (0..n).filter(|&i| lab.voxels.get_f64(i) as u8 == l).count();
            assert!(crossed[l as usize] < all / 2, "vessels fill {}", NAMES[l as usize]);
        }
        // CT-bright and MRI-bright structures are different voxels, mostly.
        let ct_bright = (0..n).filter(|&i| ct.voxels.get_f64(i) > 500.0).count();
        let mri_bright = (0..n).filter(|&i| mri.voxels.get_f64(i) > 1600.0).count();
        let both = (0..n).filter(|&i| ct.voxels.get_f64(i) > 500.0 && mri.voxels.get_f64(i) > 1600.0).count();
        assert!(ct_bright > 0 && mri_bright > 0);
        assert!(both < ct_bright / 10 && both < mri_bright / 10);
    }
}
