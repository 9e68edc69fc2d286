// Group 0 of the raw-volume passes (standard, reference): the volume uniform, the baked
// transfer functions, the occupancy grid, and the modalities packed up to four to a texel
// (texture g holds modalities 4g .. 4g + 3; an unused slot holds a 1x1x1 dummy) with
// `sample_group` from the sampling variant the pipeline was built with:
// "lib/raw_sampling.wgsl" resolves to raw_sampling_filtered.wgsl (16-bit unorm, hardware
// trilinear) or raw_sampling_manual.wgsl (16-bit uint, trilinear from 8 textureLoads).
// Label modalities are sampled nearest. One fetch serves every modality of a group (the
// paper's four modalities in one texel). Rust: render::volume_gpu::GpuVolume; CPU twin:
// render::cpu_reference.

@group(0) @binding(0) var<storage, read> volume: VolumeInfo;
@group(0) @binding(1) var tf_table: texture_2d<f32>;
@group(0) @binding(2) var occupancy: texture_3d<u32>;
// World position -> continuous voxel coordinates (voxel centres at integers).
fn voxel_of(p: vec3<f32>) -> vec3<f32> {
    return (p - volume.origin.xyz) / volume.spacing;
}

#include "lib/raw_sampling.wgsl"

// Modalities 4g .. 4g + 3 at voxel coordinates `pv`, in [0, 1] (channels past the last
// modality read 0), from the variant's `group_texel` of texture g.
fn sample_group(g: u32, pv: vec3<f32>) -> vec4<f32> {
    let labels = (volume.label_mask >> (4u * g)) & 15u;
    if g == 0u {
        return group_texel(modalities0, labels, pv);
    }
    return group_texel(modalities1, labels, pv);
}

// The texture groups holding modalities.
fn modality_groups() -> u32 {
    return (volume.modalities + 3u) / 4u;
}

// The bits of `mask` for group g's modalities, as bits 0..3.
fn group_bits(mask: u32, g: u32) -> u32 {
    let present = min(volume.modalities - 4u * g, 4u);
    return (mask >> (4u * g)) & ((1u << present) - 1u);
}

// Fused (rgb, alpha) of the visible modalities at voxel coordinates `pv` (alpha per
// reference step, not yet corrected for the step length), in modality order.
fn classify(pv: vec3<f32>, mask: u32) -> vec4<f32> {
    var f = fusion_begin();
    for (var g = 0u; g < modality_groups(); g++) {
        let group_mask = group_bits(mask, g);
        if group_mask == 0u {
            continue;
        }
        let s = sample_group(g, pv);
        for (var c = 0u; c < 4u; c++) {
            if ((group_mask >> c) & 1u) != 0u {
                f = fusion_add(f, tf_lookup(tf_table, 4u * g + c, s[c]));
            }
        }
    }
    return fusion_end(f);
}

// Fused colour and alpha (as `classify`) and the gradient of the fused alpha in world
// units. Per modality: the TF's alpha slope times the central-difference gradient (one
// voxel apart) of the intensity (chain rule; nothing more to fetch where the TF is flat), or
// for labels the central difference of alpha itself; combined by the product rule of
// 1 - alpha = prod(1 - alpha_i). The six neighbours are fetched once per group, for all of
// its modalities, where one of them needs them.
struct Classified {
    rgba: vec4<f32>,
    grad: vec3<f32>,
}

fn classify_gradient(pv: vec3<f32>, mask: u32) -> Classified {
    let ex = vec3<f32>(1.0, 0.0, 0.0);
    let ey = vec3<f32>(0.0, 1.0, 0.0);
    let ez = vec3<f32>(0.0, 0.0, 1.0);
    var f = fusion_begin();
    var grad_transmit = vec3<f32>(0.0);
    for (var g = 0u; g < modality_groups(); g++) {
        let group_mask = group_bits(mask, g);
        if group_mask == 0u {
            continue;
        }
        let s4 = sample_group(g, pv);
        var fetched = false;
        var xp = vec4<f32>(0.0);
        var xm = vec4<f32>(0.0);
        var yp = vec4<f32>(0.0);
        var ym = vec4<f32>(0.0);
        var zp = vec4<f32>(0.0);
        var zm = vec4<f32>(0.0);
        for (var c = 0u; c < 4u; c++) {
            if ((group_mask >> c) & 1u) == 0u {
                continue;
            }
            let m = 4u * g + c;
            let s = tf_lookup_slope(tf_table, m, s4[c]);
            let label = ((volume.label_mask >> m) & 1u) != 0u;
            var ga = vec3<f32>(0.0);
            if label || s.slope != 0.0 {
                if !fetched {
                    xp = sample_group(g, pv + ex);
                    xm = sample_group(g, pv - ex);
                    yp = sample_group(g, pv + ey);
                    ym = sample_group(g, pv - ey);
                    zp = sample_group(g, pv + ez);
                    zm = sample_group(g, pv - ez);
                    fetched = true;
                }
                if label {
                    ga = vec3<f32>(
                        tf_lookup(tf_table, m, xp[c]).a - tf_lookup(tf_table, m, xm[c]).a,
                        tf_lookup(tf_table, m, yp[c]).a - tf_lookup(tf_table, m, ym[c]).a,
                        tf_lookup(tf_table, m, zp[c]).a - tf_lookup(tf_table, m, zm[c]).a,
                    );
                } else {
                    ga = s.slope * vec3<f32>(xp[c] - xm[c], yp[c] - ym[c], zp[c] - zm[c]);
                }
            }
            grad_transmit = grad_transmit * (1.0 - s.rgba.a) - f.transmit * ga;
            f = fusion_add(f, s.rgba);
        }
    }
    return Classified(fusion_end(f), -grad_transmit / (2.0 * volume.spacing));
}

// The brick holding the trilinear footprint of `pv`.
fn brick_of(pv: vec3<f32>) -> vec3<u32> {
    let top = volume.dims - vec3<u32>(1u);
    let p = clamp(pv, vec3<f32>(0.0), vec3<f32>(top));
    return min(vec3<u32>(floor(p)) / volume.brick_edge, volume.bricks - vec3<u32>(1u));
}

fn brick_occupied(b: vec3<u32>) -> bool {
    return textureLoad(occupancy, vec3<i32>(b), 0).r != 0u;
}

// Ray parameter distance from `pv` to where the ray (voxel-space direction `dv`, inverse
// `inv_dv`) leaves brick `b`.
fn brick_exit(pv: vec3<f32>, dv: vec3<f32>, inv_dv: vec3<f32>, b: vec3<u32>) -> f32 {
    let size = f32(volume.brick_edge);
    let first = b == vec3<u32>(0u);
    let last = b == volume.bricks - vec3<u32>(1u);
    let lo = select(vec3<f32>(b) * size, vec3<f32>(-0.5), first);
    let hi = select(vec3<f32>(b + vec3<u32>(1u)) * size, vec3<f32>(volume.dims) - vec3<f32>(0.5), last);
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
// step rule and empty-space skipping, inside the clip region. Returns (transmittance, samples
// taken).
fn shadow_transmittance(p: vec3<f32>, dir: vec3<f32>, t_max: f32, mask: u32, step_voxels: f32, clip: ClipInfo) -> vec2<f32> {
    let ds_ref = volume.ds_ref;
    let hit = clip_segment(p, dir, clip);
    let t_end = min(hit.y, t_max);
    if t_end <= 0.0 {
        return vec2<f32>(1.0, 0.0);
    }
    let steps = segment_steps(t_end, step_voxels * ds_ref);
    let n = u32(steps.x);
    let ds = steps.y;
    let exponent = ds / ds_ref;
    let dv = dir / volume.spacing;
    let inv_dv = safe_inverse(dv);
    let pv0 = voxel_of(p);
    var trans = 1.0;
    var samples = 0u;
    var k = 0u;
    var last_brick = vec3<u32>(0xffffffffu);
    var occupied = false;
    loop {
        if k >= n || trans < SHADOW_TERMINATION {
            break;
        }
        let t = (f32(k) + 0.5) * ds;
        let pv = pv0 + dv * t;
        let b = brick_of(pv);
        if any(b != last_brick) {
            occupied = brick_occupied(b);
            last_brick = b;
        }
        if !occupied {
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
