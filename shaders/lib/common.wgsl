// Structs shared by every pass. Mirrored in Rust by server/src/render/uniforms.rs
// (VolumeUniform, LightUniform, FrameUniform); sizes and offsets checked by the test in
// render::wgsl_layout. The constants are generated from Rust (lib/constants.wgsl).

#include "lib/constants.wgsl"

// Rust: VolumeUniform.
struct VolumeInfo {
    // Voxel dims.
    dims: vec3<u32>,
    modalities: u32,
    // Brick grid dims.
    bricks: vec3<u32>,
    // Brick edge in voxels.
    brick_edge: u32,
    // World spacing.
    spacing: vec3<f32>,
    // The reference step = finest spacing.
    ds_ref: f32,
    // World position of voxel (0,0,0)'s centre.
    origin: vec4<f32>,
    box_min: vec4<f32>,
    box_max: vec4<f32>,
    // Mask of label modalities (sampled nearest).
    label_mask: u32,
    pad0: u32,
    pad1: u32,
    pad2: u32,
}

// Rust: LightUniform.
struct LightInfo {
    // Directional: unit vector towards the light. Point: world position.
    vector: vec3<f32>,
    // 1 for a point light, 0 for a directional one.
    point: u32,
    // RGB x intensity.
    radiance: vec3<f32>,
    // Squared distance light -> volume centre (point lights: the falloff's normalization).
    distance2: f32,
}

// Rust: ClipUniform (render::clip). The clip region in world units: the crop box ∩ the planes.
struct ClipInfo {
    // Crop box corners (world).
    lo: vec3<f32>,
    // Planes in use (at most MAX_CLIP_PLANES).
    plane_count: u32,
    hi: vec3<f32>,
    pad0: f32,
    // Keep the points p with xyz · p <= w.
    planes: array<vec4<f32>, MAX_CLIP_PLANES>,
}

// Rust: FrameUniform.
struct FrameInfo {
    // Camera position.
    eye: vec3<f32>,
    // 1 perspective, 0 orthographic.
    perspective: u32,
    // Unit view direction.
    forward: vec3<f32>,
    pad0: f32,
    // Unit screen right and half the view width (tan(fov/2) * aspect, or world units when
    // orthographic).
    right: vec3<f32>,
    half_width: f32,
    // Unit screen up and half the view height.
    up: vec3<f32>,
    half_height: f32,
    // Background RGB.
    background: vec3<f32>,
    ambient: f32,
    width: u32,
    height: u32,
    // Lights in use (at most MAX_LIGHTS).
    light_count: u32,
    // FLAG_*.
    flags: u32,
    step_voxels: f32,
    // Henyey-Greenstein anisotropy.
    phase_g: f32,
    gradient_shading: f32,
    pad1: f32,
    // The row slice of this dispatch (render::chunks): first row and rows in it.
    first_row: u32,
    rows: u32,
    // Bit i: modality i has a transfer function with some opacity.
    visible_mask: u32,
    pad2: u32,
    clip: ClipInfo,
    lights: array<LightInfo, MAX_LIGHTS>,
}
