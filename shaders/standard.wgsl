// The standard renderer (docs/scene.md, "What the renderers compute"): multimodal ray casting of the raw modalities, front
// to back, fusion and opacity correction, early ray termination, empty-space skipping over
// the occupancy grid, optional headlight gradient shading. No shadows.
// Rust: render::standard::StandardPass; CPU twin: render::cpu_reference (Algorithm::Standard).

#include "lib/common.wgsl"
#include "lib/ray.wgsl"
#include "lib/tf.wgsl"
#include "lib/fusion.wgsl"
#include "lib/shading.wgsl"
#include "lib/output.wgsl"
#include "lib/raw_volume.wgsl"

// Pipeline variant: compile the gradient code in or out (PipelineKey::gradient_shading).
override GRADIENT_SHADING: bool = true;

@group(1) @binding(0) var<storage, read> frame: FrameInfo;
@group(1) @binding(1) var<storage, read_write> out_rgba8: array<u32>;
@group(1) @binding(2) var<storage, read_write> out_linear: array<vec4<f32>>;
// Per image row: view samples, shadow samples.
@group(1) @binding(3) var<storage, read_write> counters: array<atomic<u32>>;

@compute @workgroup_size(8, 8)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let px = vec2<u32>(gid.x, gid.y + frame.first_row);
    if gid.x >= frame.width || gid.y >= frame.rows || px.y >= frame.height {
        return;
    }
    let ray = camera_ray(px);
    var rgb = vec3<f32>(0.0);
    var trans = 1.0;
    var samples = 0u;
    let hit = clip_segment(ray.origin, ray.dir, frame.clip);
    let t0 = max(hit.x, 0.0);
    if hit.y > t0 {
        let ds_ref = volume.ds_ref;
        let steps = segment_steps(hit.y - t0, frame.step_voxels * ds_ref);
        let n = u32(steps.x);
        let ds = steps.y;
        let exponent = ds / ds_ref;
        let dv = ray.dir / volume.spacing;
        let inv_dv = safe_inverse(dv);
        let pv0 = voxel_of(ray.origin + ray.dir * t0);
        let mask = frame.visible_mask;
        let shade_gradient = GRADIENT_SHADING && frame.gradient_shading > 0.0;
        var k = 0u;
        var last_brick = vec3<u32>(0xffffffffu);
        var occupied = false;
        loop {
            if k >= n || trans < VIEW_TERMINATION {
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
            var s: vec4<f32>;
            var grad = vec3<f32>(0.0);
            if shade_gradient {
                let cg = classify_gradient(pv, mask);
                s = cg.rgba;
                grad = cg.grad;
            } else {
                s = classify(pv, mask);
            }
            if s.a > 0.0 {
                let a = correct_alpha(s.a, exponent);
                var shade = 1.0;
                if shade_gradient {
                    let w = gradient_weight(length(grad), s.a, ds_ref, frame.gradient_shading);
                    shade = headlight_shading(normal_from_gradient(grad), w, ray.dir);
                }
                rgb += (trans * a * shade) * s.rgb;
                trans *= 1.0 - a;
            }
            k += 1u;
        }
    }
    let color = rgb + trans * frame.background;
    let idx = px.y * frame.width + px.x;
    out_rgba8[idx] = pack_srgb8(color);
    if (frame.flags & FLAG_KEEP_LINEAR) != 0u {
        out_linear[idx] = vec4<f32>(color, 1.0 - trans);
    }
    atomicAdd(&counters[2u * px.y], samples);
}
