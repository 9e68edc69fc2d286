//! Structs shared with the deferred shaders (`shaders/lib/deferred_common.wgsl`,
//! `shaders/lib/clustered.wgsl`) and the geometry that fills them: the light cameras that
//! frame the bounding sphere, the camera pixel footprint, the entry-point footprint, the
//! fixed-point scale. The CPU twin reads the same structs.

use bytemuck::{Pod, Zeroable};
use glam::Vec3;

use super::super::scene::{MAX_LIGHTS, Scene};
use super::super::uniforms::{FrameUniform, LightUniform, bounds};
use crate::volume::ReferenceGrid;

/// Most visibility nodes per pixel (`quality.layers` ≤ 63). Mirrors WGSL `MAX_LAYERS`.
pub const MAX_LAYERS: u32 = 63;
/// Depth of node 0 of a pixel whose ray hits nothing. Mirrors WGSL `NO_HIT`.
pub const NO_HIT: f32 = 1e30;

/// `DeferredUniform::flags` (WGSL `DFLAG_*`).
pub const DFLAG_PAPER_ENTRY: u32 = 1;
pub const DFLAG_FLOAT_ACCUM: u32 = 2;
pub const DFLAG_KEEP_LINEAR: u32 = 4;

/// Counter slots (WGSL `C_*`): each holds one u32 per camera row or light-image row.
pub mod counter {
    pub const VIS_SAMPLES: usize = 0;
    pub const VIS_HIT_PIXELS: usize = 1;
    pub const VIS_MERGES: usize = 2;
    pub const ENTRY_WRITES: usize = 3;
    pub const RAYS_CAST: usize = 4;
    pub const RAYS_SKIPPED: usize = 5;
    pub const ATTEN_SAMPLES: usize = 6;
    pub const BAND_SAMPLES: usize = 7;
    pub const SPLATS: usize = 8;
    pub const NEGLIGIBLE: usize = 9;
    pub const RAYS_TERMINATED: usize = 10;
    pub const SPLAT_FLUSHES: usize = 11;
    pub const SLOTS: usize = 12;
}

/// Largest light-image side (texels).
pub const MAX_LIGHT_SIDE: u32 = 4096;
/// Largest entry-point dilation radius (texels).
pub const MAX_DILATION: u32 = 8;
/// Most cluster-table texels a row may take (8 modalities / 4 per texel).
pub const MAX_TEXELS_PER_ROW: u32 = 2;

/// Mirrors WGSL `struct LightCamera` (shaders/lib/deferred_common.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct LightCamera {
    /// Directional: centre of the light plane. Point: the light's position.
    pub origin: [f32; 3],
    /// 1 for a point light (a perspective image), 0 for a directional one (orthographic).
    pub point: u32,
    /// Unit direction of travel at the image centre.
    pub forward: [f32; 3],
    /// Half extent of the image (world units, or tan(half angle) for a point light).
    pub half_extent: f32,
    /// Unit image right.
    pub right: [f32; 3],
    /// Texel footprint (world area, or area on the unit plane for a point light).
    pub texel_footprint: f32,
    /// Unit image up.
    pub up: [f32; 3],
    pub pad0: f32,
}
const _: () = assert!(std::mem::size_of::<LightCamera>() == 64);

impl LightCamera {
    /// The light camera at `origin` looking along `forward` (perspective for a point light),
    /// with its image basis from [`basis`].
    pub fn new(
        origin: Vec3,
        point: bool,
        forward: Vec3,
        half_extent: f32,
        texel_footprint: f32,
    ) -> LightCamera {
        let (right, up) = basis(forward);
        LightCamera {
            origin: origin.to_array(),
            point: point as u32,
            forward: forward.to_array(),
            half_extent,
            right: right.to_array(),
            texel_footprint,
            up: up.to_array(),
            pad0: 0.0,
        }
    }
}

/// Mirrors WGSL `struct DeferredInfo` (shaders/lib/deferred_common.wgsl). `cam` and `light`
/// are the light of the current entry and light pass, copied in from a [`LightSlot`] before
/// that light's passes.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct DeferredUniform {
    /// Visibility layers L.
    pub layers: u32,
    /// Side of the light images (texels).
    pub light_side: u32,
    /// `DFLAG_*`.
    pub flags: u32,
    /// Rows of each counter slot (`C_*`).
    pub counter_rows: u32,
    /// Transmittance drop that makes a visibility node.
    pub node_threshold: f32,
    /// Fixed-point scale of the light accumulation ([`fixed_point_scale`]).
    pub fixed_scale: f32,
    /// Visibility below this is negligible (the splat is skipped).
    pub negligible_visibility: f32,
    /// A light ray stops below this transmittance.
    pub light_termination: f32,
    /// Camera pixel footprint on the unit plane (pw · ph; world area when orthographic).
    pub pixel_area: f32,
    /// Pads (world units): light depths, view segments, and the splat gate tolerance.
    pub light_depth_pad: f32,
    pub view_pad: f32,
    pub splat_gate: f32,
    /// Light-ray step (world units).
    pub light_step: f32,
    /// Attenuation stride before the nearest visible depth (samples, as f32).
    pub attenuation_stride: f32,
    pub pad0: f32,
    pub pad1: f32,
    /// From here on the [`LightSlot`] of the current light. Entry-point dilation radius
    /// (texels).
    pub dilation: u32,
    /// Index of the current light.
    pub light_index: u32,
    pub pad2: u32,
    pub pad3: u32,
    pub cam: LightCamera,
    pub light: LightUniform,
}
const _: () = assert!(std::mem::size_of::<DeferredUniform>() == 80 + 64 + 32);

/// Byte offset of [`DeferredUniform::dilation`]: a [`LightSlot`] is copied there.
pub const LIGHT_SLOT_OFFSET: u64 = std::mem::offset_of!(DeferredUniform, dilation) as u64;

/// What is copied into the [`DeferredUniform`] (from `extra` on) to make a light current:
/// mirrors the tail of WGSL `struct DeferredInfo`.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct LightSlot {
    pub dilation: u32,
    pub light_index: u32,
    pub pad2: u32,
    pub pad3: u32,
    pub cam: LightCamera,
    pub light: LightUniform,
}
const _: () = assert!(std::mem::size_of::<LightSlot>() == 16 + 64 + 32);
const _: () = assert!(
    LIGHT_SLOT_OFFSET as usize + std::mem::size_of::<LightSlot>() == std::mem::size_of::<DeferredUniform>()
);

/// Bytes between two [`LightSlot`]s in the staging buffer (a multiple of the copy alignment).
pub const SLOT_STRIDE: u64 = 256;

/// Mirrors WGSL `struct ClusterInfo` (shaders/lib/clustered.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct ClusterUniform {
    /// K.
    pub count: u32,
    /// Clusters per texture line.
    pub per_line: u32,
    /// Texels per cluster (⌈modalities / 4⌉).
    pub texels_per_cluster: u32,
    /// Mask of label modalities.
    pub label_mask: u32,
    /// Error per unit of the r8unorm texel (normalized units).
    pub error_unit: f32,
    /// Error-aware strength.
    pub error_strength: f32,
    /// 1 if an error volume is bound.
    pub has_error_volume: f32,
    pub pad0: f32,
    /// Visible-modality mask of the baked transfer functions.
    pub visible_mask: u32,
    pub pad1: u32,
    pub pad2: u32,
    pub pad3: u32,
}
const _: () = assert!(std::mem::size_of::<ClusterUniform>() == 48);

/// An orthonormal (right, up) pair for a direction of travel `forward`.
pub fn basis(forward: Vec3) -> (Vec3, Vec3) {
    let hint = if forward.z.abs() > 0.99 { Vec3::X } else { Vec3::Z };
    let right = forward.cross(hint).normalize();
    let up = right.cross(forward).normalize();
    (right, up)
}

/// Largest half angle (degrees) of a point light's image when the light is inside or very
/// near the bounding sphere (beyond it, parts of the volume get no light from it).
pub const MAX_POINT_HALF_ANGLE_DEG: f32 = 80.0;

/// The light camera of light `l` of `frame` (whose light vectors the reference uses too),
/// framing the bounding sphere (`centre`, `radius`), for a `side`² light image.
pub fn light_camera(frame: &FrameUniform, l: usize, centre: Vec3, radius: f32, side: u32) -> LightCamera {
    let light = &frame.lights[l];
    let side = side.max(1) as f32;
    if light.point == 0 {
        let forward = -Vec3::from(light.vector).normalize();
        // A margin of one texel keeps the sphere's rim inside the image.
        let h = radius * (1.0 + 2.0 / side);
        let origin = centre - forward * (2.0 * radius);
        let texel = 2.0 * h / side;
        LightCamera::new(origin, false, forward, h, texel * texel)
    } else {
        let p = Vec3::from(light.vector);
        let to_centre = centre - p;
        let dist = to_centre.length();
        let forward = if dist > 1e-6 * radius { to_centre / dist } else { Vec3::NEG_Z };
        let max_half = MAX_POINT_HALF_ANGLE_DEG.to_radians();
        let half = if dist > radius * 1.0001 { (radius / dist).asin().min(max_half) } else { max_half };
        let h = half.tan() * (1.0 + 2.0 / side);
        let texel = 2.0 * h / side;
        LightCamera::new(p, true, forward, h, texel * texel)
    }
}

/// Largest factor by which a zoomed-in camera enlarges the light images.
pub const MAX_ZOOM: f32 = 8.0;

/// Half width and half height of the camera's view at the volume centre (world units).
pub fn view_half_extents(frame: &FrameUniform, centre: Vec3) -> (f32, f32) {
    let d = if frame.perspective != 0 {
        (centre - Vec3::from(frame.eye)).dot(Vec3::from(frame.forward)).max(0.0)
    } else {
        1.0
    };
    (frame.half_width * d, frame.half_height * d)
}

/// Side of the light images, matched to the camera's footprint: a light image spans the
/// bounding sphere (diameter `2 radius`), and its texels are `oversampling` times finer than
/// a camera pixel at the volume centre, so a camera pixel there keeps about `oversampling²`
/// light rays whether the volume fills the view or a small part of it; at most
/// `oversampling × max(width, height) × MAX_ZOOM`, in [8, `MAX_LIGHT_SIDE`].
pub fn light_side(frame: &FrameUniform, centre: Vec3, radius: f32, oversampling: f32) -> u32 {
    let (w, h) = (frame.width.max(1) as f32, frame.height.max(1) as f32);
    let os = oversampling.max(0.0);
    let pixel = pixel_at_centre(frame, centre).max(1e-12 * radius);
    let s = (os * 2.0 * radius / pixel).min(os * w.max(h) * MAX_ZOOM).ceil();
    (s as u32).clamp(8, MAX_LIGHT_SIDE)
}

/// The camera pixel's footprint on the unit plane (perspective) or in world units
/// (orthographic): (2 half_w / W) · (2 half_h / H).
pub fn pixel_area(frame: &FrameUniform) -> f32 {
    let (w, h) = (frame.width.max(1) as f32, frame.height.max(1) as f32);
    (2.0 * frame.half_width / w) * (2.0 * frame.half_height / h)
}

/// The smaller side of a camera pixel at the volume centre (world units).
pub fn pixel_at_centre(frame: &FrameUniform, centre: Vec3) -> f32 {
    let (hw, hh) = view_half_extents(frame, centre);
    (2.0 * hw / frame.width.max(1) as f32).min(2.0 * hh / frame.height.max(1) as f32)
}

/// The largest side of a camera pixel anywhere in the bounding sphere (world units).
pub fn max_pixel_world(frame: &FrameUniform, centre: Vec3, radius: f32) -> f32 {
    let (w, h) = (frame.width.max(1) as f32, frame.height.max(1) as f32);
    let p = (2.0 * frame.half_width / w).max(2.0 * frame.half_height / h);
    if frame.perspective != 0 { p * ((Vec3::from(frame.eye) - centre).length() + radius) } else { p }
}

/// The smallest side of a light texel anywhere in the bounding sphere (world units).
pub fn min_texel_world(lc: &LightCamera, centre: Vec3, radius: f32, side: u32) -> f32 {
    let t = 2.0 * lc.half_extent / side.max(1) as f32;
    if lc.point != 0 {
        let dist = (Vec3::from(lc.origin) - centre).length();
        t * (dist - radius).max(1e-3 * radius)
    } else {
        t
    }
}

/// Phase-function maximum of Henyey–Greenstein with anisotropy g (4π-normalized).
fn hg_max(g: f32) -> f32 {
    let g = g.abs().min(0.99);
    (1.0 + g) / ((1.0 - g) * (1.0 - g))
}

/// Fixed-point scale of the light accumulation: 2^20 (a resolution of 1e-6 in linear units)
/// unless the brightest pixel the scene can make would overflow u32, then smaller.
pub fn fixed_point_scale(frame: &FrameUniform, scene: &Scene, centre: Vec3, radius: f32, ds_ref: f32) -> f32 {
    let shade = hg_max(scene.shading.phase_g).max(1.0);
    let mut bound = 1.0f32;
    for light in frame.lights.iter().take(scene.lights.len().min(MAX_LIGHTS)) {
        let rad = light.radiance[0].max(light.radiance[1]).max(light.radiance[2]);
        let falloff = if light.point != 0 {
            let dist = (Vec3::from(light.vector) - centre).length();
            let near = (dist - radius).max(0.5 * ds_ref);
            light.distance2 / (near * near)
        } else {
            1.0
        };
        bound += rad * shade * falloff;
    }
    // Estimator spread and splat overlap: a safety factor of 4.
    let scale = 2f32.powi(31) / (4.0 * bound);
    scale.clamp(1.0, 2f32.powi(20))
}

/// Geometry of one frame of the deferred renderer that the shaders and the CPU twin share.
#[derive(Clone, Debug)]
pub struct FrameGeometry {
    pub centre: Vec3,
    pub radius: f32,
    /// The reference step Δs_ref (finest spacing).
    pub ds_ref: f32,
    pub side: u32,
    pub dilation: u32,
    pub depth_pad: f32,
    pub view_pad: f32,
    /// A light sample splats into a pixel only within this distance of the pixel's visible
    /// segment [first hit, last hit].
    pub gate: f32,
    /// Step of the light rays: `light_step_factor` view steps, or a camera pixel at the
    /// volume centre when that is smaller (at least a quarter of the view step), so that the
    /// light samples stay denser than the pixels along the rays too (no moiré when zoomed in).
    pub light_step: f32,
}

impl FrameGeometry {
    /// The light cameras, dilation radius and pads of `frame` over `grid`.
    pub fn new(
        frame: &FrameUniform,
        grid: &ReferenceGrid,
        side: u32,
        step_voxels: f32,
        light_step_factor: f32,
    ) -> (FrameGeometry, Vec<LightCamera>) {
        let (_, _, centre, radius) = bounds(grid);
        let n = (frame.light_count as usize).min(MAX_LIGHTS);
        let cams: Vec<LightCamera> = (0..n).map(|l| light_camera(frame, l, centre, radius, side)).collect();
        let ds_ref = grid.finest_spacing() as f32;
        let ds = step_voxels * ds_ref;
        let pixel = max_pixel_world(frame, centre, radius);
        let texel =
            cams.iter().map(|c| min_texel_world(c, centre, radius, side)).fold(f32::INFINITY, f32::min);
        let dilation = if texel.is_finite() && texel > 0.0 {
            ((pixel / texel + 0.5).ceil() as u32).clamp(1, MAX_DILATION)
        } else {
            1
        };
        let geometry = FrameGeometry {
            centre,
            radius,
            ds_ref,
            side,
            dilation,
            depth_pad: 1.5 * pixel + ds,
            view_pad: ds,
            gate: ds,
            light_step: (light_step_factor * ds).min(pixel_at_centre(frame, centre)).max(0.25 * ds),
        };
        (geometry, cams)
    }
}
