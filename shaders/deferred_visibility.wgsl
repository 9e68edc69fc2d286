// Stage 2, the visibility pass (paper §5.2, Algorithm 1; docs/deferred.md): per camera pixel,
// march the view ray front to back with the step and lattice of the reference renderer,
// classify each sample (post-classified, pipeline variant VIS_POST, the default of
// quality.vis_classification; or pre-classified: one ID fetch + one fused-table fetch, the
// paper's choice), and record the approximate
// visibility function (lib/avf.wgsl): L nodes (depth, transmittance), node 0 = first hit,
// the last node = last hit. Also the unshaded composite times the ambient term, plus the
// background behind, as the frame's base colour.
// Rust: render::deferred::visibility::VisibilityPass; CPU twin: cpu_twin::visibility.

#include "lib/common.wgsl"
#include "lib/ray.wgsl"
#include "lib/tf.wgsl"
#include "lib/fusion.wgsl"
#include "lib/deferred_common.wgsl"
#include "lib/clustered.wgsl"
#include "lib/avf.wgsl"

// Pipeline variant: post-classify the view samples (8 IDs, trilinear) instead of the
// pre-classified nearest voxel.
override VIS_POST: bool = false;

@group(1) @binding(0) var<storage, read> frame: FrameInfo;
@group(1) @binding(1) var<storage, read> deferred: DeferredInfo;
@group(1) @binding(3) var<storage, read_write> nodes: array<vec2<f32>>;
@group(1) @binding(4) var<storage, read_write> base: array<vec4<f32>>;
@group(1) @binding(7) var<storage, read_write> counters: array<atomic<u32>>;

@compute @workgroup_size(8, 8)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    // This dispatch's slice of rows: frame.first_row is its first row, frame.rows its count.
    let px = vec2<u32>(gid.x, gid.y + frame.first_row);
    if px.x >= frame.width || gid.y >= frame.rows || px.y >= frame.height {
        return;
    }
    let layers = deferred.layers;
    let threshold = deferred.node_threshold;
    let ray = camera_ray(px);
    var rgb = vec3<f32>(0.0);
    var trans = 1.0;
    var last_t = 1.0;
    var last_hit = 0.0;
    var samples = 0u;
    avf_reset();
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
        let mask = visible_mask();
        var k = 0u;
        loop {
            if k >= n || trans < VIEW_TERMINATION {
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
            var s: vec4<f32>;
            if VIS_POST {
                s = classify_post(pv, mask);
            } else {
                s = classify_pre(pv, mask);
            }
            if s.a > 0.0 {
                let a = correct_alpha(s.a, exponent);
                let start = t0 + f32(k) * ds;
                let end = t0 + f32(k + 1u) * ds;
                last_t = avf_sample(start, end, trans, a, last_t, threshold, layers);
                rgb += (trans * a) * s.rgb;
                trans *= 1.0 - a;
                last_hit = end;
            }
            k += 1u;
        }
    }
    avf_finish(last_hit, trans, last_t, layers);
    let idx = px.y * frame.width + px.x;
    for (var i = 0u; i < layers; i++) {
        nodes[idx * layers + i] = avf_node(i);
    }
    base[idx] = vec4<f32>(frame.ambient * rgb + trans * frame.background, 1.0 - trans);
    let rows = deferred.counter_rows;
    atomicAdd(&counters[C_VIS_SAMPLES * rows + px.y], samples);
    if avf_count > 0u {
        atomicAdd(&counters[C_VIS_HIT_PIXELS * rows + px.y], 1u);
        atomicAdd(&counters[C_VIS_MERGES * rows + px.y], avf_merges);
    }
}
