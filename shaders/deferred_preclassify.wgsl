// Pre-classification (docs/architecture.md, paper §5.4 "data access"): after every transfer-function
// change, fuse each cluster's row of intensities into one RGBA (alpha per reference step),
// so that a pre-classified sample is one ID fetch plus one fetch of this table.
// Rust: render::deferred::clustered_gpu::ClusteredGpu::preclassify; CPU twin:
// render::deferred::cpu_twin::fused_table.

#include "lib/common.wgsl"
#include "lib/tf.wgsl"
#include "lib/fusion.wgsl"
#include "lib/clustered.wgsl"

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let k = gid.x + gid.y * groups.x * 64u;
    if k >= clusters.count {
        return;
    }
    var x = Intensities(table_texel(k, 0u), vec4<f32>(0.0));
    if clusters.texels_per_cluster > 1u {
        x.hi = table_texel(k, 1u);
    }
    x.lo *= 1.0 / 65535.0;
    x.hi *= 1.0 / 65535.0;
    fused_table[k] = fuse(x, clusters.visible_mask);
}
