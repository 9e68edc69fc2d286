// Group 0 of the raw-volume passes (standard, reference): the modalities as one r16uint 3D
// texture each (unused slots hold a 1x1x1 dummy), the baked transfer functions, the
// occupancy grid. Rust: render::volume_gpu::GpuVolume. Sampling is manual trilinear
// (textureLoad), exactly what cpu_reference does.

@group(0) @binding(0) var<uniform> volume: VolumeInfo;
@group(0) @binding(1) var tf_table: texture_2d<f32>;
@group(0) @binding(2) var occupancy: texture_3d<u32>;
@group(0) @binding(3) var modality0: texture_3d<u32>;
@group(0) @binding(4) var modality1: texture_3d<u32>;
@group(0) @binding(5) var modality2: texture_3d<u32>;
@group(0) @binding(6) var modality3: texture_3d<u32>;
@group(0) @binding(7) var modality4: texture_3d<u32>;
@group(0) @binding(8) var modality5: texture_3d<u32>;
@group(0) @binding(9) var modality6: texture_3d<u32>;
@group(0) @binding(10) var modality7: texture_3d<u32>;

// World position -> continuous voxel coordinates (voxel centres at integers).
fn voxel_of(p: vec3<f32>) -> vec3<f32> {
    return (p - volume.origin.xyz) / volume.spacing.xyz;
}

// Trilinear interpolation of a u16 texture at voxel coordinates, clamped to the edge,
// in [0, 1].
fn trilinear(t: texture_3d<u32>, pv: vec3<f32>) -> f32 {
    let top = volume.dims.xyz - vec3<u32>(1u);
    let p = clamp(pv, vec3<f32>(0.0), vec3<f32>(top));
    let i0 = min(vec3<u32>(floor(p)), top);
    let i1 = min(i0 + vec3<u32>(1u), top);
    let f = p - vec3<f32>(i0);
    let a = vec3<i32>(i0);
    let b = vec3<i32>(i1);
    let c000 = f32(textureLoad(t, vec3<i32>(a.x, a.y, a.z), 0).r);
    let c100 = f32(textureLoad(t, vec3<i32>(b.x, a.y, a.z), 0).r);
    let c010 = f32(textureLoad(t, vec3<i32>(a.x, b.y, a.z), 0).r);
    let c110 = f32(textureLoad(t, vec3<i32>(b.x, b.y, a.z), 0).r);
    let c001 = f32(textureLoad(t, vec3<i32>(a.x, a.y, b.z), 0).r);
    let c101 = f32(textureLoad(t, vec3<i32>(b.x, a.y, b.z), 0).r);
    let c011 = f32(textureLoad(t, vec3<i32>(a.x, b.y, b.z), 0).r);
    let c111 = f32(textureLoad(t, vec3<i32>(b.x, b.y, b.z), 0).r);
    let c00 = c000 + (c100 - c000) * f.x;
    let c10 = c010 + (c110 - c010) * f.x;
    let c01 = c001 + (c101 - c001) * f.x;
    let c11 = c011 + (c111 - c011) * f.x;
    let c0 = c00 + (c10 - c00) * f.y;
    let c1 = c01 + (c11 - c01) * f.y;
    return (c0 + (c1 - c0) * f.z) * (1.0 / 65535.0);
}

fn sample_modality(m: u32, pv: vec3<f32>) -> f32 {
    switch m {
        case 0u: { return trilinear(modality0, pv); }
        case 1u: { return trilinear(modality1, pv); }
        case 2u: { return trilinear(modality2, pv); }
        case 3u: { return trilinear(modality3, pv); }
        case 4u: { return trilinear(modality4, pv); }
        case 5u: { return trilinear(modality5, pv); }
        case 6u: { return trilinear(modality6, pv); }
        default: { return trilinear(modality7, pv); }
    }
}

// Fused (rgb, alpha) of the visible modalities at voxel coordinates `pv` (alpha per
// reference step, not yet corrected for the step length).
fn classify(pv: vec3<f32>, mask: u32) -> vec4<f32> {
    var f = fusion_begin();
    for (var m = 0u; m < volume.dims.w; m++) {
        if ((mask >> m) & 1u) != 0u {
            f = fusion_add(f, tf_lookup(tf_table, m, sample_modality(m, pv)));
        }
    }
    return fusion_end(f);
}

// Gradient of the fused alpha in world units (central differences one voxel apart).
fn alpha_gradient(pv: vec3<f32>, mask: u32) -> vec3<f32> {
    let gx = classify(pv + vec3<f32>(1.0, 0.0, 0.0), mask).a - classify(pv - vec3<f32>(1.0, 0.0, 0.0), mask).a;
    let gy = classify(pv + vec3<f32>(0.0, 1.0, 0.0), mask).a - classify(pv - vec3<f32>(0.0, 1.0, 0.0), mask).a;
    let gz = classify(pv + vec3<f32>(0.0, 0.0, 1.0), mask).a - classify(pv - vec3<f32>(0.0, 0.0, 1.0), mask).a;
    return vec3<f32>(gx, gy, gz) / (2.0 * volume.spacing.xyz);
}

// The brick holding the trilinear footprint of `pv`.
fn brick_of(pv: vec3<f32>) -> vec3<u32> {
    let top = volume.dims.xyz - vec3<u32>(1u);
    let p = clamp(pv, vec3<f32>(0.0), vec3<f32>(top));
    return min(vec3<u32>(floor(p)) / volume.bricks.w, volume.bricks.xyz - vec3<u32>(1u));
}

fn brick_occupied(b: vec3<u32>) -> bool {
    return textureLoad(occupancy, vec3<i32>(b), 0).r != 0u;
}

// Ray parameter distance from `pv` to where the ray (voxel-space direction `dv`, inverse
// `inv_dv`) leaves brick `b`.
fn brick_exit(pv: vec3<f32>, dv: vec3<f32>, inv_dv: vec3<f32>, b: vec3<u32>) -> f32 {
    let size = f32(volume.bricks.w);
    let first = b == vec3<u32>(0u);
    let last = b == volume.bricks.xyz - vec3<u32>(1u);
    let lo = select(vec3<f32>(b) * size, vec3<f32>(-0.5), first);
    let hi = select(vec3<f32>(b + vec3<u32>(1u)) * size, vec3<f32>(volume.dims.xyz) - vec3<f32>(0.5), last);
    let t = select(lo - pv, hi - pv, dv >= vec3<f32>(0.0)) * inv_dv;
    return max(min(min(t.x, t.y), t.z), 0.0);
}

// Index of the first sample at or after parameter `t_exit` on the lattice
// t = t_start + (k + 0.5) * ds, at least k + 1 and at most n.
fn next_sample_after(k: u32, n: u32, t_start: f32, ds: f32, t_exit: f32) -> u32 {
    let kk = clamp(ceil((t_exit - t_start) / ds - 0.5), 0.0, f32(n));
    return max(k + 1u, u32(kk));
}

// Transmittance from `p` towards the light along `dir` for `t_max`, marched with the view's
// step rule and empty-space skipping. Returns (transmittance, samples taken).
fn shadow_transmittance(p: vec3<f32>, dir: vec3<f32>, t_max: f32, mask: u32, step_voxels: f32) -> vec2<f32> {
    let ds_ref = volume.spacing.w;
    let hit = intersect_box(p, safe_inverse(dir), volume.box_min.xyz, volume.box_max.xyz);
    let t_end = min(hit.y, t_max);
    if t_end <= 0.0 {
        return vec2<f32>(1.0, 0.0);
    }
    let steps = segment_steps(t_end, step_voxels * ds_ref);
    let n = u32(steps.x);
    let ds = steps.y;
    let exponent = ds / ds_ref;
    let dv = dir / volume.spacing.xyz;
    let inv_dv = safe_inverse(dv);
    let pv0 = voxel_of(p);
    var trans = 1.0;
    var samples = 0u;
    var k = 0u;
    loop {
        if k >= n || trans < SHADOW_TERMINATION {
            break;
        }
        let t = (f32(k) + 0.5) * ds;
        let pv = pv0 + dv * t;
        let b = brick_of(pv);
        if !brick_occupied(b) {
            k = next_sample_after(k, n, 0.0, ds, t + brick_exit(pv, dv, inv_dv, b));
            continue;
        }
        samples += 1u;
        let a = classify(pv, mask).a;
        if a > 0.0 {
            trans *= 1.0 - correct_alpha(a, exponent);
        }
        k += 1u;
    }
    return vec2<f32>(trans, f32(samples));
}
