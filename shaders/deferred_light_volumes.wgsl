// The light volumes (docs/deferred.md, stage 4; issue 13 parts 1 and 2), rebuilt after every
// pre-classification of the cluster table (transfer-function change): per voxel, the fused
// RGBA of its cluster (so that a light sample is one hardware-filtered fetch), and the
// gradient of that fused alpha in world units at the voxel centre (the transfer functions'
// slopes times central differences of the intensities one voxel apart, clamped at the
// borders: classify_gradient_post), so that shading a splat is one fetch.
// Rust: render::deferred::clustered_gpu::ClusteredGpu::build_light_volumes; CPU twin:
// render::deferred::cpu_twin::LightVolumes.

#include "lib/common.wgsl"
#include "lib/tf.wgsl"
#include "lib/fusion.wgsl"
#include "lib/clustered.wgsl"

@group(1) @binding(0) var fused_out: texture_storage_3d<rgba16float, write>;
@group(1) @binding(1) var gradient_out: texture_storage_3d<rgba16float, write>;

@compute @workgroup_size(4, 4, 4)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    if any(gid >= volume.dims) {
        return;
    }
    textureStore(fused_out, vec3<i32>(gid), fused_table[cluster_of(gid)]);
    // At a voxel centre the post-classified gradient reads the voxel's own row and its six
    // neighbours' (clamped), so this is the fused alpha's gradient by the chain rule of the
    // transfer functions, the same the post-classified light samples and the reference use.
    let g = classify_gradient_post(vec3<f32>(gid), visible_mask()).grad;
    textureStore(gradient_out, vec3<i32>(gid), vec4<f32>(g, 0.0));
}
