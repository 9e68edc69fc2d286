// Sampling variant "manual" of lib/raw_volume.wgsl: r16uint textures, trilinear from 8
// textureLoads (for adapters without filterable 16-bit normalized formats). Exactly the
// arithmetic of cpu_reference::Field::sample.

@group(0) @binding(3) var modality0: texture_3d<u32>;
@group(0) @binding(4) var modality1: texture_3d<u32>;
@group(0) @binding(5) var modality2: texture_3d<u32>;
@group(0) @binding(6) var modality3: texture_3d<u32>;
@group(0) @binding(7) var modality4: texture_3d<u32>;
@group(0) @binding(8) var modality5: texture_3d<u32>;
@group(0) @binding(9) var modality6: texture_3d<u32>;
@group(0) @binding(10) var modality7: texture_3d<u32>;

// Trilinear interpolation of a u16 texture at voxel coordinates, clamped to the edge,
// in [0, 1].
fn trilinear(t: texture_3d<u32>, pv: vec3<f32>) -> f32 {
    let top = volume.dims - vec3<u32>(1u);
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

// The nearest voxel (label volumes are never interpolated), in [0, 1].
fn nearest(t: texture_3d<u32>, pv: vec3<f32>) -> f32 {
    let top = volume.dims - vec3<u32>(1u);
    let p = clamp(pv, vec3<f32>(0.0), vec3<f32>(top));
    let i = min(vec3<u32>(floor(p + vec3<f32>(0.5))), top);
    return f32(textureLoad(t, vec3<i32>(i), 0).r) * (1.0 / 65535.0);
}

fn filtered(t: texture_3d<u32>, labels: bool, pv: vec3<f32>) -> f32 {
    if labels {
        return nearest(t, pv);
    }
    return trilinear(t, pv);
}

fn sample_modality(m: u32, pv: vec3<f32>) -> f32 {
    let labels = ((volume.label_mask >> m) & 1u) != 0u;
    switch m {
        case 0u: { return filtered(modality0, labels, pv); }
        case 1u: { return filtered(modality1, labels, pv); }
        case 2u: { return filtered(modality2, labels, pv); }
        case 3u: { return filtered(modality3, labels, pv); }
        case 4u: { return filtered(modality4, labels, pv); }
        case 5u: { return filtered(modality5, labels, pv); }
        case 6u: { return filtered(modality6, labels, pv); }
        default: { return filtered(modality7, labels, pv); }
    }
}

