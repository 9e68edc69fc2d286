// Stage 3, light entry points (paper §5.3; docs/deferred.md), in a compute pass (wgpu has no
// geometry shaders): per camera pixel with a hit, the visible segment [first hit, last hit]
// of its ray (padded by one view step at both ends) is walked in steps of at most one light
// texel; every texel it crosses keeps the nearest and the farthest light depth (padded by
// DeferredInfo.camera.y) with atomicMax on ordered-float u32 (the nearest stored inverted, so
// that 0 = untouched for both). The footprint of at least one texel comes from the light pass,
// which takes min/max over a (2r+1)^2 neighbourhood (r = DeferredInfo.extra.x).
// Rust: render::deferred::entry_points::EntryPass; CPU twin: cpu_twin::rasterize_entry.

#include "lib/common.wgsl"
#include "lib/ray.wgsl"
#include "lib/deferred_common.wgsl"

@group(1) @binding(0) var<storage, read> frame: FrameInfo;
@group(1) @binding(1) var<storage, read> deferred: DeferredInfo;
@group(1) @binding(3) var<storage, read_write> nodes: array<vec2<f32>>;
@group(1) @binding(6) var<storage, read_write> entry: array<atomic<u32>>;
@group(1) @binding(7) var<storage, read_write> counters: array<atomic<u32>>;

@compute @workgroup_size(8, 8)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    // This dispatch's slice of rows: frame.first_row is its first row, frame.rows its count.
    let px = vec2<u32>(gid.x, gid.y + frame.first_row);
    if px.x >= frame.width || gid.y >= frame.rows || px.y >= frame.height {
        return;
    }
    let layers = deferred.layers;
    let side = deferred.light_side;
    let idx = px.y * frame.width + px.x;
    let first = nodes[idx * layers].x;
    if first >= 0.5 * NO_HIT {
        return;
    }
    let last = nodes[idx * layers + layers - 1u].x;
    let lc = deferred.cam;
    let ray = camera_ray(px);
    let pad_view = deferred.view_pad;
    let pad_light = deferred.light_depth_pad;
    let p0 = ray.origin + ray.dir * max(first - pad_view, 0.0);
    let p1 = ray.origin + ray.dir * (last + pad_view);
    let q0 = project_light(lc, side, p0);
    let q1 = project_light(lc, side, p1);
    // Steps of at most one texel between the projected ends (behind a point light: one step
    // per texel of the image side, at most).
    var steps = f32(side);
    if q0.w > 0.5 && q1.w > 0.5 {
        steps = min(ceil(max(abs(q1.x - q0.x), abs(q1.y - q0.y))), 2.0 * f32(side));
    }
    let n = u32(steps) + 1u;
    var writes = 0u;
    for (var s = 0u; s < n; s++) {
        let f = select(f32(s) / f32(n - 1u), 0.0, n == 1u);
        let q = project_light(lc, side, mix(p0, p1, f));
        if q.w < 0.5 {
            continue;
        }
        let tx = floor(q.x + 0.5);
        let ty = floor(q.y + 0.5);
        if tx < 0.0 || ty < 0.0 || tx >= f32(side) || ty >= f32(side) {
            continue;
        }
        let t = u32(ty) * side + u32(tx);
        atomicMax(&entry[2u * t], ~ordered_from_f32(q.z - pad_light));
        atomicMax(&entry[2u * t + 1u], ordered_from_f32(q.z + pad_light));
        writes += 1u;
    }
    atomicAdd(&counters[C_ENTRY_WRITES * deferred.counter_rows + px.y], writes);
}
