// Resolve to 8-bit sRGB: clamp linear RGB to [0, 1], encode sRGB, round, pack RGBA8 with
// alpha 255 (the background is composited). Mirrored by render::output::srgb8.

fn linear_to_srgb(c: f32) -> f32 {
    let x = clamp(c, 0.0, 1.0);
    if x <= 0.0031308 {
        return 12.92 * x;
    }
    return 1.055 * pow(x, 1.0 / 2.4) - 0.055;
}

fn pack_srgb8(rgb: vec3<f32>) -> u32 {
    let r = u32(floor(linear_to_srgb(rgb.r) * 255.0 + 0.5));
    let g = u32(floor(linear_to_srgb(rgb.g) * 255.0 + 0.5));
    let b = u32(floor(linear_to_srgb(rgb.b) * 255.0 + 0.5));
    return r | (g << 8u) | (b << 16u) | (255u << 24u);
}
