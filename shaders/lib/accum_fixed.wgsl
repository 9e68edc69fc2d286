// Light accumulation in fixed point (the fallback without SHADER_FLOAT32_ATOMIC): three u32
// per pixel (linear RGB x DeferredInfo.params.y, rounded), added with atomicAdd. The float
// variant, lib/accum_float.wgsl, replaces this file when the light pass is compiled for an
// adapter with float atomics (render::deferred::DeferredKey::source).

@group(1) @binding(5) var<storage, read_write> accum: array<atomic<u32>>;

// Adds `value` (>= 0) to channel c of pixel `pixel`.
fn accum_add(pixel: u32, c: u32, value: f32) {
    let q = u32(min(value * deferred.fixed_scale + 0.5, 4294967040.0));
    if q != 0u {
        atomicAdd(&accum[3u * pixel + c], q);
    }
}
