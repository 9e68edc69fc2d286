// Sampling variant "filtered" of lib/raw_volume.wgsl: the modalities packed up to four to a
// texel (texture g holds modalities 4g .. 4g + 3 as r16unorm, rg16unorm or rgba16unorm),
// sampled with the hardware's trilinear filter (clamp to edge): one fetch per sample for up
// to four modalities. Label modalities take the nearest voxel (one textureLoad for the group).

@group(0) @binding(3) var modalities0: texture_3d<f32>;
@group(0) @binding(4) var modalities1: texture_3d<f32>;
@group(0) @binding(5) var linear_clamp: sampler;

// The texel of one group at `pv` (`sample_group` in lib/raw_volume.wgsl picks the texture);
// bit c of `labels` = channel c is a label modality.
fn group_texel(t: texture_3d<f32>, labels: u32, pv: vec3<f32>) -> vec4<f32> {
    let uvw = (pv + vec3<f32>(0.5)) / vec3<f32>(volume.dims);
    var v = textureSampleLevel(t, linear_clamp, uvw, 0.0);
    if labels != 0u {
        let top = volume.dims - vec3<u32>(1u);
        let p = clamp(pv, vec3<f32>(0.0), vec3<f32>(top));
        let i = min(vec3<u32>(floor(p + vec3<f32>(0.5))), top);
        let nearest = textureLoad(t, vec3<i32>(i), 0);
        v = select(v, nearest, (vec4<u32>(labels) & vec4<u32>(1u, 2u, 4u, 8u)) != vec4<u32>(0u));
    }
    return v;
}
