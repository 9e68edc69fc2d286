// Resolve (docs/deferred.md): lights (the accumulation buffer, fixed point or float) + the base
// colour of the visibility pass (ambient composite + background), clamped and encoded to
// 8-bit sRGB as the reference does (lib/output.wgsl). With DFLAG_KEEP_LINEAR the linear
// result (and coverage) replaces the base colour for readback.
// Rust: render::deferred::resolve::ResolvePass.

#include "lib/common.wgsl"
#include "lib/output.wgsl"
#include "lib/deferred_common.wgsl"

@group(1) @binding(0) var<storage, read> frame: FrameInfo;
@group(1) @binding(1) var<storage, read> deferred: DeferredInfo;
@group(1) @binding(4) var<storage, read_write> base: array<vec4<f32>>;
@group(1) @binding(5) var<storage, read_write> accum: array<u32>;
@group(1) @binding(8) var<storage, read_write> out_rgba8: array<u32>;

fn light_channel(i: u32) -> f32 {
    let raw = accum[i];
    if (deferred.flags & DFLAG_FLOAT_ACCUM) != 0u {
        return bitcast<f32>(raw);
    }
    return f32(raw) / deferred.fixed_scale;
}

@compute @workgroup_size(8, 8)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    // This dispatch's slice of rows: frame.first_row is its first row, frame.rows its count.
    let px = vec2<u32>(gid.x, gid.y + frame.first_row);
    if px.x >= frame.width || gid.y >= frame.rows || px.y >= frame.height {
        return;
    }
    let idx = px.y * frame.width + px.x;
    let b = base[idx];
    let lights = vec3<f32>(light_channel(3u * idx), light_channel(3u * idx + 1u), light_channel(3u * idx + 2u));
    let color = b.rgb + lights;
    out_rgba8[idx] = pack_srgb8(color);
    if (deferred.flags & DFLAG_KEEP_LINEAR) != 0u {
        base[idx] = vec4<f32>(color, b.a);
    }
}
