// Stage 4, one light pass (paper §5.4, Algorithm 2; docs/deferred.md): one invocation per light
// ray (light-image texel), front to back from the light. Samples are pre-classified (variant
// LIGHT_PRE, quality.light_classification = pre: one hardware-filtered fetch of the fused RGBA
// volume per sample, one of the gradient volume per splat) or post-classified (8 IDs,
// trilinear intensities, the transfer functions, a 6-sample gradient per splat). Texels whose (2r+1)^2 neighbourhood the entry pass left untouched cast no
// ray. `exact` entry points: the ray starts where it enters the volume and only attenuates
// (opacity only, occupancy skipping) up to the nearest depth; `paper`: it starts at the
// nearest depth. Between nearest and farthest, each sample with opacity is projected into
// the camera, its visibility looked up in the four pixels of a bilinear splat, and, unless
// negligible, it adds
//     L * T_l * shading * c * (sigma ds) * v * (A_light / A_camera)
// to those pixels: sigma ds = -ln(1 - alpha) * ds / ds_ref (the midpoint rule of the view
// integral), T_l the light transmittance at the sample's centre, A_light the ray's
// cross-section there, A_camera the pixel's. The ray stops when T_l < DeferredInfo.params.w
// or beyond the farthest depth.
// Rust: render::deferred::light_pass::LightPass; CPU twin: cpu_twin::light_ray_contributions.

#include "lib/common.wgsl"
#include "lib/ray.wgsl"
#include "lib/tf.wgsl"
#include "lib/fusion.wgsl"
#include "lib/shading.wgsl"
#include "lib/light.wgsl"
#include "lib/deferred_common.wgsl"
#include "lib/clustered.wgsl"
#include "lib/avf_query.wgsl"
#include "lib/accum_fixed.wgsl"

// Pipeline variant: compile the gradient code in or out.
override GRADIENT_SHADING: bool = true;
// Pipeline variant: pre-classified light samples (the light volumes) instead of post.
override LIGHT_PRE: bool = true;

fn light_classify(pv: vec3<f32>, mask: u32) -> vec4<f32> {
    if LIGHT_PRE {
        return classify_pre_filtered(pv);
    }
    return classify_post(pv, mask);
}

fn light_gradient(pv: vec3<f32>, mask: u32) -> vec3<f32> {
    if LIGHT_PRE {
        return gradient_pre_filtered(pv);
    }
    return classify_gradient_post(pv, mask).grad;
}

@group(1) @binding(0) var<storage, read> frame: FrameInfo;
@group(1) @binding(1) var<storage, read> deferred: DeferredInfo;
@group(1) @binding(3) var<storage, read_write> nodes: array<vec2<f32>>;
@group(1) @binding(6) var<storage, read_write> entry: array<u32>;
@group(1) @binding(7) var<storage, read_write> counters: array<atomic<u32>>;

struct Band {
    near: f32,
    far: f32,
    touched: bool,
}

// Nearest and farthest light depth over the texel's (2r+1)^2 neighbourhood.
fn entry_band(t: vec2<u32>, side: u32, r: u32) -> Band {
    var near_inv = 0u;
    var far = 0u;
    let lo = vec2<u32>(u32(max(i32(t.x) - i32(r), 0)), u32(max(i32(t.y) - i32(r), 0)));
    let hi = min(t + vec2<u32>(r), vec2<u32>(side - 1u));
    for (var y = lo.y; y <= hi.y; y++) {
        for (var x = lo.x; x <= hi.x; x++) {
            let i = y * side + x;
            near_inv = max(near_inv, entry[2u * i]);
            far = max(far, entry[2u * i + 1u]);
        }
    }
    if far == 0u {
        return Band(0.0, 0.0, false);
    }
    return Band(f32_from_ordered(~near_inv), f32_from_ordered(far), true);
}

// Adds the light held for four pixels to the accumulation buffer (zeros are not added).
fn flush_quad(pix: vec4<u32>, held: array<vec3<f32>, 4>) {
    for (var q = 0u; q < 4u; q++) {
        let e = held[q];
        accum_add(pix[q], 0u, e.r);
        accum_add(pix[q], 1u, e.g);
        accum_add(pix[q], 2u, e.b);
    }
}

// What one light ray did (summed into the counters by `main`).
struct RayCounts {
    casts: u32,
    skipped: u32,
    terminated: u32,
    atten: u32,
    band: u32,
    splats: u32,
    negligible: u32,
    // Quads of pixels the ray's splats were added to (each up to 12 atomic additions).
    flushes: u32,
}

// Marches the light ray of texel t. Every early return comes before the first atomic
// operation (lavapipe crashed on a divergent return between atomics), so the counters are
// added by the caller.
fn trace(t: vec2<u32>, side: u32) -> RayCounts {
    var rc = RayCounts(0u, 0u, 0u, 0u, 0u, 0u, 0u, 0u);
    let band = entry_band(t, side, deferred.dilation);
    if !band.touched {
        rc.skipped = 1u;
        return rc;
    }
    rc.casts = 1u;
    let lc = deferred.cam;
    let light = deferred.light;
    let ray = light_ray(lc, t, side);
    let hit = clip_segment(ray.origin, ray.dir, frame.clip);
    let t_in = max(hit.x, 0.0);
    let t_out = hit.y;
    var t_begin = t_in;
    if (deferred.flags & DFLAG_PAPER_ENTRY) != 0u {
        t_begin = max(band.near, t_in);
    }
    let t_end = min(band.far, t_out);
    let ds_ref = volume.ds_ref;
    let ds = deferred.light_step;
    let exponent = ds / ds_ref;
    // No sample when the ray misses the box or the band lies outside it.
    let n = select(0u, u32(ceil((t_end - t_begin) / ds)), t_out > t_in && t_end > t_begin);
    let dv = ray.dir / volume.spacing;
    let inv_dv = safe_inverse(dv);
    let pv0 = voxel_of(ray.origin + ray.dir * t_begin);
    let mask = visible_mask();
    let layers = deferred.layers;
    let width = frame.width;
    let height = frame.height;
    let pixel_area = deferred.pixel_area;
    let v_eps = deferred.negligible_visibility;
    let shade_gradient = GRADIENT_SHADING && frame.gradient_shading > 0.0;
    let gate = deferred.splat_gate;
    let tl_eps = deferred.light_termination;
    let point_light = lc.point != 0u;
    // Before the nearest depth, samples only attenuate: there they are taken `stride` steps
    // at a time (one sample at the span's centre, its opacity corrected for the longer
    // step), at indices that are multiples of the stride, while the whole span lies before
    // the nearest depth. The CPU twin takes the same samples.
    let stride = max(u32(deferred.attenuation_stride), 1u);
    var tl = 1.0;
    var k = 0u;
    // The splats held for one quad of pixels (top-left corner `held_quad`).
    var held_quad = vec2<f32>(-3.0, -3.0);
    var held_pix = vec4<u32>(0u);
    var held = array<vec3<f32>, 4>();
    loop {
        if k >= n {
            break;
        }
        let coarse = stride > 1u && k % stride == 0u && k + stride <= n
            && t_begin + f32(k + stride) * ds <= band.near;
        let span = select(1u, stride, coarse);
        let s = (f32(k) + 0.5 * f32(span)) * ds;
        let td = t_begin + s;
        let pv = pv0 + dv * s;
        let b = brick_of(pv);
        if !brick_occupied(b) {
            let after = next_sample_after(k, n, 0.0, ds, s + brick_exit(pv, dv, inv_dv, b));
            // A coarse skip lands on a multiple of the stride, as the twin's samples do.
            k = select(after, max(k + stride, after / stride * stride), coarse);
            continue;
        }
        if td < band.near {
            // Attenuation only.
            rc.atten += 1u;
            let a = light_classify(pv, mask).a;
            if a > 0.0 {
                tl *= 1.0 - correct_alpha(a, exponent * f32(span));
                if tl < tl_eps {
                    rc.terminated = 1u;
                    break;
                }
            }
            k += span;
            continue;
        }
        rc.band += 1u;
        // The colour first; the gradient only for samples that turn out visible.
        let c = light_classify(pv, mask);
        if c.a > 0.0 {
            let a = correct_alpha(c.a, exponent);
            let x = ray.origin + ray.dir * td;
            let cam = project_camera(pixel_area, x);
            let x0 = floor(cam.pix.x);
            let y0 = floor(cam.pix.y);
            if cam.ok && x0 >= -1.0 && y0 >= -1.0 && x0 < f32(width) && y0 < f32(height) {
                let fx = cam.pix.x - x0;
                let fy = cam.pix.y - y0;
                // Visibility times bilinear weight of the four pixels (outside: 0).
                var vw = vec4<f32>(0.0);
                var pix = vec4<u32>(0u);
                for (var q = 0u; q < 4u; q++) {
                    let qx = x0 + f32(q & 1u);
                    let qy = y0 + f32(q >> 1u);
                    if qx >= 0.0 && qy >= 0.0 && qx < f32(width) && qy < f32(height) {
                        let w = select(1.0 - fx, fx, (q & 1u) != 0u) * select(1.0 - fy, fy, (q >> 1u) != 0u);
                        let p = u32(qy) * width + u32(qx);
                        pix[q] = p;
                        if w > 0.0 {
                            vw[q] = w * avf_query_gated(p, layers, cam.depth, gate);
                        }
                    }
                }
                if max(max(vw.x, vw.y), max(vw.z, vw.w)) > v_eps {
                    var normal = vec3<f32>(0.0);
                    var gw = 0.0;
                    if shade_gradient {
                        let grad = light_gradient(pv, mask);
                        gw = gradient_weight(length(grad), c.a, ds_ref, frame.gradient_shading);
                        normal = normal_from_gradient(grad);
                    }
                    let ls = light_sample(light, x, ds_ref);
                    let phi = light_shading(normal, gw, ls.to_light, cam.view_dir, frame.phase_g);
                    var a_light = ray.footprint;
                    if point_light {
                        a_light *= td * td;
                    }
                    let sigma_ds = -log(max(1.0 - c.a, 1e-6)) * exponent;
                    let tl_mid = tl * sqrt(1.0 - a);
                    let value = ls.radiance * (tl_mid * phi * sigma_ds * (a_light / cam.area)) * c.rgb;
                    // Consecutive splats into the same four pixels are summed here and
                    // added to the accumulation buffer once, when the ray moves on.
                    let quad = vec2<f32>(x0, y0);
                    if any(quad != held_quad) {
                        flush_quad(held_pix, held);
                        held = array<vec3<f32>, 4>();
                        held_quad = quad;
                        held_pix = pix;
                        rc.flushes += 1u;
                    }
                    for (var q = 0u; q < 4u; q++) {
                        if vw[q] > 0.0 {
                            held[q] += value * vw[q];
                        }
                    }
                    rc.splats += 1u;
                } else {
                    rc.negligible += 1u;
                }
            }
            tl *= 1.0 - a;
            if tl < tl_eps {
                rc.terminated = 1u;
                break;
            }
        }
        k += 1u;
    }
    flush_quad(held_pix, held);
    return rc;
}

@compute @workgroup_size(8, 8)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let side = deferred.light_side;
    // This dispatch's slice of light-image rows: frame.first_row first row, frame.rows count.
    let t = vec2<u32>(gid.x, gid.y + frame.first_row);
    if t.x >= side || gid.y >= frame.rows || t.y >= side {
        return;
    }
    let rc = trace(t, side);
    let row = t.y;
    let rows = deferred.counter_rows;
    atomicAdd(&counters[C_RAYS_CAST * rows + row], rc.casts);
    atomicAdd(&counters[C_RAYS_SKIPPED * rows + row], rc.skipped);
    atomicAdd(&counters[C_RAYS_TERMINATED * rows + row], rc.terminated);
    atomicAdd(&counters[C_ATTEN_SAMPLES * rows + row], rc.atten);
    atomicAdd(&counters[C_BAND_SAMPLES * rows + row], rc.band);
    atomicAdd(&counters[C_SPLATS * rows + row], rc.splats);
    atomicAdd(&counters[C_NEGLIGIBLE * rows + row], rc.negligible);
    atomicAdd(&counters[C_SPLAT_FLUSHES * rows + row], rc.flushes);
}
