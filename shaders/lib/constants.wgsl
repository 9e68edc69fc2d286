// GENERATED from Rust by render::wgsl_constants::constants_wgsl: do not edit.
// Regenerate: MMVI_UPDATE_WGSL=1 cargo test -p mmvi --lib wgsl_constants

// Limits (render::scene, render::uniforms, render::clip).
const MAX_LIGHTS: u32 = 16u;
const MAX_MODALITIES: u32 = 8u;
const TF_SIZE: u32 = 1024u;
const MAX_CLIP_PLANES: u32 = 4u;

// Normal · direction this small counts as parallel to a clip plane (render::clip).
const PLANE_EPS: f32 = 1e-12;

// Rays stop below these transmittances.
const VIEW_TERMINATION: f32 = 0.001;
const SHADOW_TERMINATION: f32 = 0.001;

// FrameInfo.size.w flags of the ray casters.
const FLAG_KEEP_LINEAR: u32 = 1u;

// Most visibility nodes per pixel (quality.layers is 7, 15, 31 or 63).
const MAX_LAYERS: u32 = 63u;

// Depth of the first node of a pixel whose ray hits nothing.
const NO_HIT: f32 = 1e30;

// DeferredInfo.config.z flags.
const DFLAG_PAPER_ENTRY: u32 = 1u;
const DFLAG_FLOAT_ACCUM: u32 = 2u;
const DFLAG_KEEP_LINEAR: u32 = 4u;

// Counter slots (render::deferred::uniforms::counter; DeferredInfo.config.w rows each,
// row = camera row or light-image row).
const C_VIS_SAMPLES: u32 = 0u;
const C_VIS_HIT_PIXELS: u32 = 1u;
const C_VIS_MERGES: u32 = 2u;
const C_ENTRY_WRITES: u32 = 3u;
const C_RAYS_CAST: u32 = 4u;
const C_RAYS_SKIPPED: u32 = 5u;
const C_ATTEN_SAMPLES: u32 = 6u;
const C_BAND_SAMPLES: u32 = 7u;
const C_SPLATS: u32 = 8u;
const C_NEGLIGIBLE: u32 = 9u;
const C_RAYS_TERMINATED: u32 = 10u;
const C_SPLAT_FLUSHES: u32 = 11u;
const COUNTER_SLOTS: u32 = 12u;
