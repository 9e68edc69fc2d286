// Sampling variant "manual" of lib/raw_volume.wgsl: the modalities packed up to four to a
// texel (texture g holds modalities 4g .. 4g + 3 as r16uint, rg16uint or rgba16uint),
// trilinear from 8 textureLoads for the whole group (for adapters without filterable 16-bit
// normalized formats). Per channel exactly the arithmetic of cpu_reference::Field::sample.

@group(0) @binding(3) var modalities0: texture_3d<u32>;
@group(0) @binding(4) var modalities1: texture_3d<u32>;

// Trilinear interpolation of a u16 texture's four channels at voxel coordinates, clamped to
// the edge, in [0, 1].
fn trilinear(t: texture_3d<u32>, pv: vec3<f32>) -> vec4<f32> {
    let top = volume.dims - vec3<u32>(1u);
    let p = clamp(pv, vec3<f32>(0.0), vec3<f32>(top));
    let i0 = min(vec3<u32>(floor(p)), top);
    let i1 = min(i0 + vec3<u32>(1u), top);
    let f = p - vec3<f32>(i0);
    let a = vec3<i32>(i0);
    let b = vec3<i32>(i1);
    let c000 = vec4<f32>(textureLoad(t, vec3<i32>(a.x, a.y, a.z), 0));
    let c100 = vec4<f32>(textureLoad(t, vec3<i32>(b.x, a.y, a.z), 0));
    let c010 = vec4<f32>(textureLoad(t, vec3<i32>(a.x, b.y, a.z), 0));
    let c110 = vec4<f32>(textureLoad(t, vec3<i32>(b.x, b.y, a.z), 0));
    let c001 = vec4<f32>(textureLoad(t, vec3<i32>(a.x, a.y, b.z), 0));
    let c101 = vec4<f32>(textureLoad(t, vec3<i32>(b.x, a.y, b.z), 0));
    let c011 = vec4<f32>(textureLoad(t, vec3<i32>(a.x, b.y, b.z), 0));
    let c111 = vec4<f32>(textureLoad(t, vec3<i32>(b.x, b.y, b.z), 0));
    let c00 = c000 + (c100 - c000) * f.x;
    let c10 = c010 + (c110 - c010) * f.x;
    let c01 = c001 + (c101 - c001) * f.x;
    let c11 = c011 + (c111 - c011) * f.x;
    let c0 = c00 + (c10 - c00) * f.y;
    let c1 = c01 + (c11 - c01) * f.y;
    return (c0 + (c1 - c0) * f.z) * (1.0 / 65535.0);
}

// The nearest voxel (label volumes are never interpolated), in [0, 1].
fn nearest(t: texture_3d<u32>, pv: vec3<f32>) -> vec4<f32> {
    let top = volume.dims - vec3<u32>(1u);
    let p = clamp(pv, vec3<f32>(0.0), vec3<f32>(top));
    let i = min(vec3<u32>(floor(p + vec3<f32>(0.5))), top);
    return vec4<f32>(textureLoad(t, vec3<i32>(i), 0)) * (1.0 / 65535.0);
}

// The texel of one group at `pv` (`sample_group` in lib/raw_volume.wgsl picks the texture);
// bit c of `labels` = channel c is a label modality.
fn group_texel(t: texture_3d<u32>, labels: u32, pv: vec3<f32>) -> vec4<f32> {
    var v = trilinear(t, pv);
    if labels != 0u {
        v = select(v, nearest(t, pv), (vec4<u32>(labels) & vec4<u32>(1u, 2u, 4u, 8u)) != vec4<u32>(0u));
    }
    return v;
}
