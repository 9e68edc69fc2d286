//! Clipping: the scene's crop box and clip planes (docs/scene.md, "Clipping"), and the one
//! convex region they cut out of the volume, which every renderer honours the same way.
//!
//! The scene gives them in fractions of the volume's world box (0 = the box's low corner,
//! 1 = its high corner, per axis): `"clip": {"box": [[x0, y0, z0], [x1, y1, z1]],
//! "planes": [{"normal": [nx, ny, nz], "offset": d}]}`. A plane keeps the points p with
//! n · (p − 0.5) ≤ d. The region kept is the box ∩ every plane's half-space: convex, so a ray
//! crosses it in one interval. Each renderer marches every ray (view rays, shadow rays, the
//! deferred light rays) only inside that interval ([`clip_segment`], mirrored by WGSL
//! `clip_segment` in `shaders/lib/ray.wgsl`), so what is clipped away neither shows nor
//! casts a shadow. Gradients at the cut are those of the data (the samples next to the cut
//! still see the voxels behind it), as in the slice views.

use bytemuck::{Pod, Zeroable};
use glam::Vec3;
use serde::{Deserialize, Serialize};

use super::RenderError;

/// The most clip planes a scene may hold (the size of the planes array in the frame uniform).
pub const MAX_CLIP_PLANES: usize = 4;

/// The scene's clipping. The default (the whole box, no plane) clips nothing.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Clip {
    /// The crop box `[[x0, y0, z0], [x1, y1, z1]]` in fractions of the volume's world box:
    /// each in [0, 1], x0 < x1, y0 < y1, z0 < z1.
    #[serde(rename = "box")]
    pub crop: [[f32; 3]; 2],
    /// Up to [`MAX_CLIP_PLANES`] planes; each keeps the side n · (p − 0.5) ≤ d.
    pub planes: Vec<ClipPlane>,
}

impl Default for Clip {
    fn default() -> Self {
        Clip { crop: [[0.0; 3], [1.0; 3]], planes: Vec::new() }
    }
}

/// One clip plane, in the volume's fractional coordinates.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClipPlane {
    /// Finite, not zero; need not be a unit vector (d is measured in units of |n|).
    pub normal: [f32; 3],
    /// Finite, in [−1000, 1000].
    pub offset: f32,
}

fn clip_err(field: impl Into<String>, message: impl Into<String>) -> RenderError {
    RenderError::Scene { field: field.into(), message: message.into() }
}

impl Clip {
    /// True when nothing is clipped (the scene leaves `clip` out of its JSON then).
    pub fn is_none(&self) -> bool {
        *self == Clip::default()
    }

    /// Checks ranges; the error names the field (`clip.box[1][2]`, `clip.planes[0].normal`).
    pub fn validate(&self) -> Result<(), RenderError> {
        for (c, corner) in self.crop.iter().enumerate() {
            for (i, &v) in corner.iter().enumerate() {
                let field = format!("clip.box[{c}][{i}]");
                if !v.is_finite() {
                    return Err(clip_err(field, format!("must be a finite number, got {v}")));
                }
                if !(0.0..=1.0).contains(&v) {
                    return Err(clip_err(
                        field,
                        format!("{v} is out of range [0, 1] (a fraction of the volume box)"),
                    ));
                }
            }
        }
        for (i, axis) in ["x", "y", "z"].iter().enumerate() {
            let (lo, hi) = (self.crop[0][i], self.crop[1][i]);
            if lo >= hi {
                return Err(clip_err(
                    format!("clip.box[0][{i}]"),
                    format!("the box is empty along {axis}: {lo} is not less than {hi}"),
                ));
            }
        }
        if self.planes.len() > MAX_CLIP_PLANES {
            return Err(clip_err(
                "clip.planes",
                format!("{} planes, at most {MAX_CLIP_PLANES}", self.planes.len()),
            ));
        }
        for (p, plane) in self.planes.iter().enumerate() {
            for (i, &v) in plane.normal.iter().enumerate() {
                if !v.is_finite() {
                    return Err(clip_err(
                        format!("clip.planes[{p}].normal[{i}]"),
                        format!("must be a finite number, got {v}"),
                    ));
                }
            }
            let len = Vec3::from(plane.normal).length();
            if !(len >= 1e-6 && len.is_finite()) {
                return Err(clip_err(format!("clip.planes[{p}].normal"), "must not be the zero vector"));
            }
            let d = plane.offset;
            if !d.is_finite() || d.abs() > 1000.0 {
                return Err(clip_err(
                    format!("clip.planes[{p}].offset"),
                    format!("{d} must be a finite number in [-1000, 1000]"),
                ));
            }
        }
        Ok(())
    }
}

/// Mirrors WGSL `struct ClipInfo` (shaders/lib/common.wgsl): the clip region in world units.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct ClipUniform {
    /// The crop box's low world corner.
    pub lo: [f32; 3],
    /// Planes in use (at most `MAX_CLIP_PLANES`).
    pub plane_count: u32,
    /// The crop box's high world corner.
    pub hi: [f32; 3],
    pub pad0: f32,
    /// World planes: keep the points p with xyz · p ≤ w.
    pub planes: [[f32; 4]; MAX_CLIP_PLANES],
}
const _: () = assert!(std::mem::size_of::<ClipUniform>() == 32 + 16 * MAX_CLIP_PLANES);

impl ClipUniform {
    /// `clip` over the world box [`box_lo`, `box_hi`]. A fractional point f is the world
    /// point lo + f ∘ e (e = hi − lo), so n · (f − 0.5) ≤ d becomes (n / e) · (p − c) ≤ d with
    /// c the box centre: the world plane n' = n / e, w = d + n' · c.
    pub fn new(clip: &Clip, box_lo: Vec3, box_hi: Vec3) -> ClipUniform {
        let e = (box_hi - box_lo).max(Vec3::splat(f32::MIN_POSITIVE));
        let c = 0.5 * (box_lo + box_hi);
        let lo = box_lo + Vec3::from(clip.crop[0]) * e;
        let hi = box_lo + Vec3::from(clip.crop[1]) * e;
        let mut planes = [[0.0; 4]; MAX_CLIP_PLANES];
        let n_planes = clip.planes.len().min(MAX_CLIP_PLANES);
        for (dst, p) in planes.iter_mut().zip(&clip.planes) {
            let n = Vec3::from(p.normal) / e;
            *dst = [n.x, n.y, n.z, p.offset + n.dot(c)];
        }
        // The full box stays exactly the volume box (no rounding through the fractions).
        let lo = Vec3::select(glam::BVec3::from(clip.crop[0].map(|v| v <= 0.0)), box_lo, lo);
        let hi = Vec3::select(glam::BVec3::from(clip.crop[1].map(|v| v >= 1.0)), box_hi, hi);
        ClipUniform { lo: lo.to_array(), plane_count: n_planes as u32, hi: hi.to_array(), pad0: 0.0, planes }
    }

    /// The region is the whole volume box (no crop, no plane).
    pub fn is_whole(&self, box_lo: Vec3, box_hi: Vec3) -> bool {
        self.plane_count == 0 && Vec3::from(self.lo) == box_lo && Vec3::from(self.hi) == box_hi
    }

    /// Whether world point `p` is kept (inside the box and on the kept side of every plane).
    pub fn contains(&self, p: Vec3) -> bool {
        let (lo, hi) = (Vec3::from(self.lo), Vec3::from(self.hi));
        p.cmpge(lo).all()
            && p.cmple(hi).all()
            && self.planes[..self.plane_count as usize]
                .iter()
                .all(|q| Vec3::new(q[0], q[1], q[2]).dot(p) <= q[3])
    }
}

/// Plane normals · direction this small count as parallel (the ray never crosses the plane).
pub const PLANE_EPS: f32 = 1e-12;

/// (t_near, t_far) of the ray against the clip region; a miss has t_near > t_far. Mirrors WGSL
/// `clip_segment` (shaders/lib/ray.wgsl) step by step.
pub fn clip_segment(origin: Vec3, dir: Vec3, clip: &ClipUniform) -> (f32, f32) {
    let lo = Vec3::from(clip.lo);
    let hi = Vec3::from(clip.hi);
    let (mut near, mut far) =
        super::cpu_reference::intersect_box(origin, super::cpu_reference::safe_inverse(dir), lo, hi);
    for q in &clip.planes[..(clip.plane_count as usize).min(MAX_CLIP_PLANES)] {
        let n = Vec3::new(q[0], q[1], q[2]);
        let denom = n.dot(dir);
        let num = q[3] - n.dot(origin);
        if denom.abs() < PLANE_EPS {
            if num < 0.0 {
                // Parallel and on the cut side: nothing of the ray is kept.
                far = -1.0e30;
            }
        } else if denom > 0.0 {
            far = far.min(num / denom);
        } else {
            near = near.max(num / denom);
        }
    }
    (near, far)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit() -> (Vec3, Vec3) {
        (Vec3::new(-1.0, -2.0, -4.0), Vec3::new(1.0, 2.0, 4.0))
    }

    #[test]
    fn default_clip_is_the_whole_box_and_serializes_to_the_contract() {
        let (lo, hi) = unit();
        let c = Clip::default();
        assert!(c.is_none());
        assert!(ClipUniform::new(&c, lo, hi).is_whole(lo, hi));
        let v = serde_json::to_value(&c).unwrap();
        assert_eq!(v, serde_json::json!({"box": [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]], "planes": []}));
    }

    #[test]
    fn crop_box_maps_fractions_onto_the_world_box() {
        let (lo, hi) = unit();
        let c = Clip { crop: [[0.25, 0.0, 0.5], [0.75, 1.0, 1.0]], planes: vec![] };
        let u = ClipUniform::new(&c, lo, hi);
        assert_eq!(&u.lo[..3], &[-0.5, -2.0, 0.0]);
        assert_eq!(&u.hi[..3], &[0.5, 2.0, 4.0]);
        assert!(u.contains(Vec3::new(0.0, 0.0, 1.0)));
        assert!(!u.contains(Vec3::new(0.0, 0.0, -1.0)));
        // A ray along +z through the centre enters at z = 0.
        let (n, f) = clip_segment(Vec3::new(0.0, 0.0, -10.0), Vec3::Z, &u);
        assert!((n - 10.0).abs() < 1e-5 && (f - 14.0).abs() < 1e-5, "{n} {f}");
    }

    #[test]
    fn a_plane_keeps_the_side_the_contract_names_and_scales_with_the_box() {
        let (lo, hi) = unit();
        // Keep x_frac − 0.5 ≤ 0.25, i.e. x_frac ≤ 0.75, i.e. world x ≤ 0.5.
        let c = Clip {
            crop: Clip::default().crop,
            planes: vec![ClipPlane { normal: [1.0, 0.0, 0.0], offset: 0.25 }],
        };
        let u = ClipUniform::new(&c, lo, hi);
        assert!(u.contains(Vec3::new(0.49, 0.0, 0.0)));
        assert!(!u.contains(Vec3::new(0.51, 0.0, 0.0)));
        let (n, f) = clip_segment(Vec3::new(-5.0, 0.0, 0.0), Vec3::X, &u);
        assert!((n - 4.0).abs() < 1e-5 && (f - 5.5).abs() < 1e-5, "{n} {f}");
        // From the other side the plane moves the entry, not the exit.
        let (n, f) = clip_segment(Vec3::new(5.0, 0.0, 0.0), -Vec3::X, &u);
        assert!((n - 4.5).abs() < 1e-5 && (f - 6.0).abs() < 1e-5, "{n} {f}");
        // Parallel to the plane: kept side passes whole, cut side misses.
        let (n, f) = clip_segment(Vec3::new(0.0, -5.0, 0.0), Vec3::Y, &u);
        assert!(n < f);
        let (n, f) = clip_segment(Vec3::new(0.9, -5.0, 0.0), Vec3::Y, &u);
        assert!(n > f);
        // A diagonal plane in fractions is a plane with normal n / e in the world.
        let c = Clip {
            crop: Clip::default().crop,
            planes: vec![ClipPlane { normal: [1.0, 1.0, 1.0], offset: 0.0 }],
        };
        let u = ClipUniform::new(&c, lo, hi);
        for (p, kept) in [(Vec3::new(-0.1, -0.2, -0.4), true), (Vec3::new(0.1, 0.2, 0.4), false)] {
            assert_eq!(u.contains(p), kept, "{p}");
        }
    }

    #[test]
    fn validation_names_the_field() {
        let bad = |json: serde_json::Value| -> String {
            let c: Clip = serde_json::from_value(json).unwrap();
            match c.validate() {
                Err(RenderError::Scene { field, .. }) => field,
                other => panic!("{other:?}"),
            }
        };
        assert_eq!(bad(serde_json::json!({"box": [[0, 0, 0], [1, 1.5, 1]]})), "clip.box[1][1]");
        assert_eq!(bad(serde_json::json!({"box": [[0.6, 0, 0], [0.5, 1, 1]]})), "clip.box[0][0]");
        assert_eq!(
            bad(serde_json::json!({"planes": [{"normal": [0, 0, 0], "offset": 0}]})),
            "clip.planes[0].normal"
        );
        assert_eq!(
            bad(serde_json::json!({"planes": [{"normal": [1, 0, 0], "offset": 1e9}]})),
            "clip.planes[0].offset"
        );
        let five: Vec<_> = (0..5).map(|_| serde_json::json!({"normal": [1, 0, 0], "offset": 0})).collect();
        assert_eq!(bad(serde_json::json!({ "planes": five })), "clip.planes");
        assert!(
            serde_json::from_value::<Clip>(serde_json::json!({"planes": [{"normal": [1, 0, 0]}]})).is_err()
        );
        assert!(serde_json::from_value::<Clip>(serde_json::json!({"boxes": []})).is_err());
    }
}
