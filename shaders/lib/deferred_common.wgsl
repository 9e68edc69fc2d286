// Structs, constants and geometry shared by the deferred passes (docs/deferred.md).
// Mirrored in Rust by server/src/render/deferred/uniforms.rs (DeferredUniform, LightCamera,
// render::deferred::cpu_twin (projections).

// The constants (MAX_LAYERS, NO_HIT, DFLAG_*, the counter slots C_*) are generated from Rust
// into lib/constants.wgsl, which lib/common.wgsl includes.

// Rust: LightCamera. The light's "camera": orthographic for a directional light, perspective
// for a point light, framing the volume's bounding sphere.
struct LightCamera {
    // Directional: centre of the light plane (outside the bounding sphere). Point: the
    // light's position.
    origin: vec3<f32>,
    // 1 for a point light (perspective), 0 for a directional one (orthographic).
    point: u32,
    // Unit direction of travel through the image centre.
    forward: vec3<f32>,
    // Half extent of the image (world units for directional, tan(half angle) for point).
    half_extent: f32,
    // Unit image right.
    right: vec3<f32>,
    // Texel footprint: world area (directional) or area on the unit plane (point; times
    // cos^3 * distance^2 gives the ray's cross-section).
    texel_footprint: f32,
    // Unit image up.
    up: vec3<f32>,
    pad0: f32,
}

// Rust: DeferredUniform. `cam` and `light` are the light of the current entry and light pass:
// render::deferred copies them in before each light's passes (the shaders never index a
// light array with a run-time index, and the light passes bind no uniform beyond four: both
// crashed lavapipe 22.3's compiler).
struct DeferredInfo {
    // Visibility layers L.
    layers: u32,
    // Side of the light images (texels).
    light_side: u32,
    // DFLAG_*.
    flags: u32,
    // Rows of each counter slot (C_*).
    counter_rows: u32,
    // Transmittance drop that makes a visibility node.
    node_threshold: f32,
    // Fixed-point scale of the light accumulation (accum_fixed.wgsl).
    fixed_scale: f32,
    // Visibility below this is negligible (the splat is skipped).
    negligible_visibility: f32,
    // A light ray stops below this transmittance.
    light_termination: f32,
    // Camera pixel footprint on the unit plane (pw * ph).
    pixel_area: f32,
    // Pads (world units): light depths, view segments, and the splat gate tolerance.
    light_depth_pad: f32,
    view_pad: f32,
    splat_gate: f32,
    // Light-ray step (world; at most the reference step, at most a camera pixel at the
    // volume centre).
    light_step: f32,
    // Attenuation stride before the nearest visible depth (samples, as f32).
    attenuation_stride: f32,
    pad0: f32,
    pad1: f32,
    // From here on: the light slot (LightSlot) of the current light.
    // Entry-point dilation radius (texels).
    dilation: u32,
    // Index of the current light.
    light_index: u32,
    pad2: u32,
    pad3: u32,
    cam: LightCamera,
    light: LightInfo,
}

// IEEE float -> u32 whose unsigned order is the float order (atomicMin/Max on depths).
fn ordered_from_f32(f: f32) -> u32 {
    let b = bitcast<u32>(f);
    if (b & 0x80000000u) != 0u {
        return ~b;
    }
    return b | 0x80000000u;
}

fn f32_from_ordered(u: u32) -> f32 {
    if (u & 0x80000000u) != 0u {
        return bitcast<f32>(u & 0x7fffffffu);
    }
    return bitcast<f32>(~u);
}

// A world point seen from the camera: continuous pixel coordinates (pixel centres at
// integers, row 0 at the top), the ray parameter of the pixel's ray (distance from the eye;
// for orthographic views the distance from the image plane), the pixel's cross-section at
// that point, and the view direction there.
struct CameraPoint {
    pix: vec2<f32>,
    depth: f32,
    area: f32,
    view_dir: vec3<f32>,
    ok: bool,
}

// Mirrors cpu_twin::project_camera. `pixel_area` = (2 half_w / W) (2 half_h / H).
fn project_camera(pixel_area: f32, x: vec3<f32>) -> CameraPoint {
    let v = x - frame.eye;
    let z = dot(v, frame.forward);
    var cp: CameraPoint;
    cp.ok = true;
    var sx = 0.0;
    var sy = 0.0;
    if frame.perspective != 0u {
        if z <= 1e-6 {
            cp.ok = false;
            return cp;
        }
        let d = length(v);
        sx = dot(v, frame.right) / (z * frame.half_width);
        sy = dot(v, frame.up) / (z * frame.half_height);
        let c = z / d;
        cp.depth = d;
        cp.area = d * d * pixel_area * c * c * c;
        cp.view_dir = v / d;
    } else {
        sx = dot(v, frame.right) / frame.half_width;
        sy = dot(v, frame.up) / frame.half_height;
        cp.depth = z;
        cp.area = pixel_area;
        cp.view_dir = frame.forward;
    }
    cp.pix = vec2<f32>((sx + 1.0) * 0.5 * f32(frame.width) - 0.5, (1.0 - sy) * 0.5 * f32(frame.height) - 0.5);
    return cp;
}

// The light ray through the centre of light texel `t` of a `side` x `side` image, and the
// ray's cross-section factor (multiply by distance^2 for point lights).
struct LightRay {
    origin: vec3<f32>,
    dir: vec3<f32>,
    // Directional: cross-section (world area). Point: solid angle of the texel.
    footprint: f32,
}

// Mirrors cpu_twin::light_ray.
fn light_ray(lc: LightCamera, t: vec2<u32>, side: u32) -> LightRay {
    let sx = ((f32(t.x) + 0.5) / f32(side)) * 2.0 - 1.0;
    let sy = 1.0 - ((f32(t.y) + 0.5) / f32(side)) * 2.0;
    let h = lc.half_extent;
    let offset = lc.right * (sx * h) + lc.up * (sy * h);
    if lc.point != 0u {
        let dir = normalize(lc.forward + offset);
        let c = dot(dir, lc.forward);
        return LightRay(lc.origin, dir, lc.texel_footprint * c * c * c);
    }
    return LightRay(lc.origin + offset, lc.forward, lc.texel_footprint);
}

// A world point in the light image: continuous texel coordinates (x, y) and light depth (z,
// the light ray's parameter); w = 1 when the point is in front of the light.
// Mirrors cpu_twin::project_light.
fn project_light(lc: LightCamera, side: u32, x: vec3<f32>) -> vec4<f32> {
    let v = x - lc.origin;
    let z = dot(v, lc.forward);
    let h = lc.half_extent;
    var sx = 0.0;
    var sy = 0.0;
    var depth = z;
    var ok = 1.0;
    if lc.point != 0u {
        if z <= 1e-6 {
            return vec4<f32>(0.0, 0.0, 0.0, 0.0);
        }
        sx = dot(v, lc.right) / (z * h);
        sy = dot(v, lc.up) / (z * h);
        depth = length(v);
    } else {
        sx = dot(v, lc.right) / h;
        sy = dot(v, lc.up) / h;
    }
    let s = f32(side);
    return vec4<f32>((sx + 1.0) * 0.5 * s - 0.5, (1.0 - sy) * 0.5 * s - 0.5, depth, ok);
}
