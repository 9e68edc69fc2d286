// Light accumulation with float atomics (SHADER_FLOAT32_ATOMIC): three f32 per pixel, added
// with atomicAdd. Swapped in for lib/accum_fixed.wgsl when the adapter has the feature.

@group(1) @binding(5) var<storage, read_write> accum: array<atomic<f32>>;

fn accum_add(pixel: u32, c: u32, value: f32) {
    if value != 0.0 {
        atomicAdd(&accum[3u * pixel + c], value);
    }
}
