//! Structs shared with WGSL (`shaders/lib/common.wgsl`) and the geometry that fills them:
//! camera rays, light positions, the volume box. The CPU reference reads the very same
//! structs, so both sides start from identical numbers.

use bytemuck::{Pod, Zeroable};
use glam::Vec3;

use super::clip::ClipUniform;
use super::scene::{LightKind, MAX_LIGHTS, Scene};
use crate::volume::ReferenceGrid;

/// Edge length of an occupancy brick in voxels.
pub const BRICK_SIZE: u32 = 8;
/// Entries per baked transfer function.
pub const TF_SIZE: u32 = 1024;
/// Modalities the raw-volume shaders bind (one 3D texture each).
pub const MAX_MODALITIES: usize = 8;
/// A view ray stops when its transmittance falls below this.
pub const VIEW_TERMINATION: f32 = 1e-3;
/// A shadow ray stops when its transmittance falls below this.
pub const SHADOW_TERMINATION: f32 = 1e-3;

/// Frame flag: write the linear RGBA buffer too.
pub const FLAG_KEEP_LINEAR: u32 = 1;

/// Mirrors WGSL `struct VolumeInfo` (shaders/lib/common.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct VolumeUniform {
    /// Voxel dims.
    pub dims: [u32; 3],
    pub modalities: u32,
    /// Brick grid dims.
    pub bricks: [u32; 3],
    /// Brick edge in voxels.
    pub brick_edge: u32,
    /// World spacing.
    pub spacing: [f32; 3],
    /// The reference step Δs_ref = finest spacing.
    pub ds_ref: f32,
    /// World position of voxel (0, 0, 0)'s centre.
    pub origin: [f32; 4],
    /// World box (voxel centres ± half a voxel).
    pub box_min: [f32; 4],
    pub box_max: [f32; 4],
    /// Mask of label modalities (sampled nearest, never interpolated).
    pub label_mask: u32,
    pub pad0: u32,
    pub pad1: u32,
    pub pad2: u32,
}
const _: () = assert!(std::mem::size_of::<VolumeUniform>() == 112);

/// Mirrors WGSL `struct LightInfo` (shaders/lib/common.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct LightUniform {
    /// Directional: unit vector from the centre towards the light. Point: world position
    /// of the light.
    pub vector: [f32; 3],
    /// 1 for a point light, 0 for a directional one.
    pub point: u32,
    /// Linear RGB × intensity.
    pub radiance: [f32; 3],
    /// Squared distance from the point light to the volume centre (the falloff is
    /// normalized so that the centre receives `intensity`).
    pub distance2: f32,
}
const _: () = assert!(std::mem::size_of::<LightUniform>() == 32);

/// Mirrors WGSL `struct FrameInfo` (shaders/lib/common.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct FrameUniform {
    /// Camera position.
    pub eye: [f32; 3],
    /// 1 perspective, 0 orthographic.
    pub perspective: u32,
    /// Unit view direction.
    pub forward: [f32; 3],
    pub pad0: f32,
    /// Unit screen right.
    pub right: [f32; 3],
    /// Half the view width: tan(fov/2)·aspect, or world units when orthographic.
    pub half_width: f32,
    /// Unit screen up.
    pub up: [f32; 3],
    /// Half the view height.
    pub half_height: f32,
    /// Linear background RGB.
    pub background: [f32; 3],
    pub ambient: f32,
    /// Image size in pixels.
    pub width: u32,
    pub height: u32,
    /// Lights in use (at most `MAX_LIGHTS`).
    pub light_count: u32,
    /// `FLAG_*`.
    pub flags: u32,
    /// The scene's `quality.step_voxels`.
    pub step_voxels: f32,
    /// Henyey–Greenstein anisotropy (`shading.phase_g`).
    pub phase_g: f32,
    /// `shading.gradient_shading`.
    pub gradient_shading: f32,
    pub pad1: f32,
    /// The row slice of this dispatch (`render::chunks`): first row and rows in it.
    pub first_row: u32,
    pub rows: u32,
    /// Mask of visible modalities (bit i = modality i has a transfer function with some
    /// opacity).
    pub visible_mask: u32,
    pub pad2: u32,
    /// The clip region in world units (the scene's crop box and planes, `render::clip`).
    pub clip: ClipUniform,
    pub lights: [LightUniform; MAX_LIGHTS],
}
/// Byte offset of [`FrameUniform::first_row`], followed by [`FrameUniform::rows`]: the row
/// slice written before each dispatch.
pub const ROW_SLICE_OFFSET: u64 = std::mem::offset_of!(FrameUniform, first_row) as u64;
const _: () = assert!(std::mem::offset_of!(FrameUniform, rows) == ROW_SLICE_OFFSET as usize + 4);
const _: () = assert!(
    std::mem::size_of::<FrameUniform>() == 128 + std::mem::size_of::<ClipUniform>() + 32 * MAX_LIGHTS
);

/// Unit vector of (azimuth, elevation): azimuth from +x towards +y, elevation towards +z.
pub fn direction(azimuth_deg: f32, elevation_deg: f32) -> Vec3 {
    let (a, e) = (azimuth_deg.to_radians(), elevation_deg.to_radians());
    Vec3::new(e.cos() * a.cos(), e.cos() * a.sin(), e.sin())
}

/// The world box of the grid, its centre and bounding-sphere radius.
pub fn bounds(grid: &ReferenceGrid) -> (Vec3, Vec3, Vec3, f32) {
    let (lo, hi) = grid.world_bounds();
    let lo = Vec3::new(lo[0] as f32, lo[1] as f32, lo[2] as f32);
    let hi = Vec3::new(hi[0] as f32, hi[1] as f32, hi[2] as f32);
    let centre = 0.5 * (lo + hi);
    let radius = 0.5 * (hi - lo).length();
    (lo, hi, centre, radius)
}

impl VolumeUniform {
    /// `labels[m]` = modality m is a label volume (sampled nearest).
    pub fn new(grid: &ReferenceGrid, labels: &[bool]) -> VolumeUniform {
        let modalities = labels.len();
        let labels_mask = labels.iter().enumerate().fold(0u32, |m, (i, &l)| if l { m | (1 << i) } else { m });
        let (lo, hi, _, _) = bounds(grid);
        let d = grid.dims;
        let b = |n: usize| (n as u32).div_ceil(BRICK_SIZE);
        VolumeUniform {
            dims: [d[0] as u32, d[1] as u32, d[2] as u32],
            modalities: modalities as u32,
            bricks: [b(d[0]), b(d[1]), b(d[2])],
            brick_edge: BRICK_SIZE,
            spacing: [grid.spacing[0] as f32, grid.spacing[1] as f32, grid.spacing[2] as f32],
            ds_ref: grid.finest_spacing() as f32,
            origin: [grid.origin[0] as f32, grid.origin[1] as f32, grid.origin[2] as f32, 0.0],
            box_min: [lo.x, lo.y, lo.z, 0.0],
            box_max: [hi.x, hi.y, hi.z, 0.0],
            label_mask: labels_mask,
            pad0: 0,
            pad1: 0,
            pad2: 0,
        }
    }
}

impl FrameUniform {
    /// Camera, lights and parameters of `scene` for an image of `width` × `height` over `grid`.
    pub fn new(scene: &Scene, grid: &ReferenceGrid, width: u32, height: u32) -> FrameUniform {
        let (box_lo, box_hi, centre, radius) = bounds(grid);
        let cam = &scene.camera;
        let az = cam.azimuth_deg.to_radians();
        let dir = direction(cam.azimuth_deg, cam.elevation_deg);
        // The camera orbits (and looks at) the pan target; lights keep orbiting the centre.
        let target = centre + Vec3::from(cam.target) * radius;
        let eye = target + dir * (cam.distance * radius);
        let forward = -dir;
        // d(dir)/d(azimuth), normalized: well defined at the poles too.
        let right = Vec3::new(-az.sin(), az.cos(), 0.0);
        let up = right.cross(forward).normalize();
        let aspect = width as f32 / height as f32;
        let perspective = cam.fov_y_deg > 0.0;
        let half_h = if perspective { (0.5 * cam.fov_y_deg.to_radians()).tan() } else { radius };
        let mut lights = [LightUniform::zeroed(); MAX_LIGHTS];
        for (dst, l) in lights.iter_mut().zip(&scene.lights) {
            let d = direction(l.azimuth_deg, l.elevation_deg);
            let rgb = Vec3::from(l.color) * l.intensity;
            *dst = match l.kind {
                LightKind::Directional => {
                    LightUniform { vector: d.to_array(), point: 0, radiance: rgb.to_array(), distance2: 0.0 }
                }
                LightKind::Point => {
                    let dist = l.distance * radius;
                    let p = centre + d * dist;
                    LightUniform {
                        vector: p.to_array(),
                        point: 1,
                        radiance: rgb.to_array(),
                        distance2: dist * dist,
                    }
                }
            };
        }
        let bg = scene.background;
        FrameUniform {
            eye: eye.to_array(),
            perspective: perspective as u32,
            forward: forward.to_array(),
            pad0: 0.0,
            right: right.to_array(),
            half_width: half_h * aspect,
            up: up.to_array(),
            half_height: half_h,
            background: bg,
            ambient: scene.ambient,
            width,
            height,
            light_count: scene.lights.len().min(MAX_LIGHTS) as u32,
            flags: 0,
            step_voxels: scene.quality.step_voxels,
            phase_g: scene.shading.phase_g,
            gradient_shading: scene.shading.gradient_shading,
            pad1: 0.0,
            first_row: 0,
            rows: height,
            visible_mask: u32::MAX,
            pad2: 0,
            clip: ClipUniform::new(&scene.clip, box_lo, box_hi),
            lights,
        }
    }

    /// The ray through the centre of pixel (x, y) (row 0 at the top): origin and unit direction.
    /// Mirrors WGSL `camera_ray` (shaders/lib/ray.wgsl).
    pub fn camera_ray(&self, x: u32, y: u32) -> (Vec3, Vec3) {
        let v = Vec3::from;
        let (w, h) = (self.width as f32, self.height as f32);
        let sx = ((x as f32 + 0.5) / w) * 2.0 - 1.0;
        let sy = 1.0 - ((y as f32 + 0.5) / h) * 2.0;
        let (eye, fwd, right, up) = (v(self.eye), v(self.forward), v(self.right), v(self.up));
        let (hw, hh) = (self.half_width, self.half_height);
        if self.perspective != 0 {
            (eye, (fwd + right * (sx * hw) + up * (sy * hh)).normalize())
        } else {
            (eye + right * (sx * hw) + up * (sy * hh), fwd)
        }
    }

    /// Where world point `p` lands: (pixel x, pixel y, depth along the view direction), with
    /// pixel centres at integers + 0.5 − 0.5 = integers (pixel (i, j) is centred at (i, j)).
    /// The inverse of [`FrameUniform::camera_ray`].
    pub fn project(&self, p: Vec3) -> (f32, f32, f32) {
        let v = Vec3::from;
        let d = p - v(self.eye);
        let z = d.dot(v(self.forward));
        let (hw, hh) = (self.half_width, self.half_height);
        let (sx, sy) = if self.perspective != 0 {
            (d.dot(v(self.right)) / (z * hw), d.dot(v(self.up)) / (z * hh))
        } else {
            (d.dot(v(self.right)) / hw, d.dot(v(self.up)) / hh)
        };
        let (w, h) = (self.width as f32, self.height as f32);
        ((sx + 1.0) * 0.5 * w - 0.5, (1.0 - sy) * 0.5 * h - 0.5, z)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid() -> ReferenceGrid {
        ReferenceGrid { dims: [40, 30, 20], spacing: [1.0, 1.5, 2.0], origin: [-10.0, 5.0, 0.0] }
    }

    #[test]
    fn camera_looks_at_the_centre_with_z_up() {
        let mut s = Scene::default();
        s.camera.azimuth_deg = 0.0;
        s.camera.elevation_deg = 0.0;
        let f = FrameUniform::new(&s, &grid(), 64, 48);
        let (_, _, centre, radius) = bounds(&grid());
        // On +x, looking towards -x; screen right = +y, up = +z.
        assert!((Vec3::from_slice(&f.eye[..3]) - (centre + Vec3::X * 4.0 * radius)).length() < 1e-3);
        assert!((Vec3::from_slice(&f.forward[..3]) + Vec3::X).length() < 1e-6);
        assert!((Vec3::from_slice(&f.right[..3]) - Vec3::Y).length() < 1e-6);
        assert!((Vec3::from_slice(&f.up[..3]) - Vec3::Z).length() < 1e-6);
        // The centre projects to the image centre.
        let (x, y, z) = f.project(centre);
        assert!((x - 31.5).abs() < 1e-3 && (y - 23.5).abs() < 1e-3 && (z - 4.0 * radius).abs() < 1e-2);
        // Straight down: still a valid frame.
        s.camera.elevation_deg = 90.0;
        let f = FrameUniform::new(&s, &grid(), 8, 8);
        assert!((Vec3::from_slice(&f.forward[..3]) + Vec3::Z).length() < 1e-6);
        assert!(Vec3::from_slice(&f.up[..3]).is_finite());
    }

    #[test]
    fn pan_target_moves_the_camera_not_the_lights() {
        let mut s = Scene::default();
        s.camera.azimuth_deg = 0.0;
        s.camera.elevation_deg = 0.0;
        s.lights[0].kind = LightKind::Point;
        let still = FrameUniform::new(&s, &grid(), 64, 48);
        s.camera.target = [0.0, 0.5, -0.25];
        let f = FrameUniform::new(&s, &grid(), 64, 48);
        let (_, _, centre, radius) = bounds(&grid());
        let target = centre + Vec3::new(0.0, 0.5, -0.25) * radius;
        // The eye orbits the target at the same distance and looks the same way.
        assert!((Vec3::from_slice(&f.eye[..3]) - (target + Vec3::X * 4.0 * radius)).length() < 1e-3);
        assert_eq!(f.forward, still.forward);
        assert_eq!(f.right, still.right);
        assert_eq!(f.up, still.up);
        // The target is at the image centre; the volume centre moved left (−right) and up.
        let (x, y, _) = f.project(target);
        assert!((x - 31.5).abs() < 1e-3 && (y - 23.5).abs() < 1e-3, "{x} {y}");
        let (x, y, _) = f.project(centre);
        assert!(x < 31.0 && y < 23.0, "the centre is left of and above the image centre: {x} {y}");
        // Lights stay where they were: they orbit the volume centre.
        assert_eq!(f.lights[0].vector, still.lights[0].vector);
    }

    #[test]
    fn project_inverts_camera_ray() {
        for fov in [0.0, 35.0] {
            let mut s = Scene::default();
            s.camera.fov_y_deg = fov;
            s.camera.azimuth_deg = 70.0;
            s.camera.elevation_deg = -30.0;
            let f = FrameUniform::new(&s, &grid(), 50, 30);
            for (px, py) in [(0u32, 0u32), (49, 29), (20, 7)] {
                let (o, d) = f.camera_ray(px, py);
                let (x, y, _) = f.project(o + d * 37.0);
                assert!(
                    (x - px as f32).abs() < 1e-2 && (y - py as f32).abs() < 1e-2,
                    "fov {fov}: ({x}, {y}) for ({px}, {py})"
                );
            }
        }
    }

    #[test]
    fn orthographic_view_is_as_high_as_the_sphere() {
        let mut s = Scene::default();
        s.camera.fov_y_deg = 0.0;
        let f = FrameUniform::new(&s, &grid(), 100, 50);
        let (_, _, _, radius) = bounds(&grid());
        assert!((f.half_height - radius).abs() < 1e-4 && (f.half_width - 2.0 * radius).abs() < 1e-4);
    }

    #[test]
    fn point_light_radiance_is_normalized_at_the_centre() {
        let mut s = Scene::default();
        s.lights[0].kind = LightKind::Point;
        s.lights[0].distance = 2.0;
        s.lights[0].intensity = 3.0;
        let f = FrameUniform::new(&s, &grid(), 8, 8);
        let (_, _, centre, radius) = bounds(&grid());
        let l = f.lights[0];
        let pos = Vec3::from_slice(&l.vector[..3]);
        assert!(((pos - centre).length() - 2.0 * radius).abs() < 1e-3);
        assert!((l.distance2 - (2.0 * radius).powi(2)).abs() < 1e-2);
        assert!((l.radiance[0] - 3.0).abs() < 1e-6);
    }
}
