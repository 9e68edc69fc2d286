// Stage 1 on the GPU (server/src/transform/gpu_kmeans.rs): for every query vector, the nearest
// and the second-nearest cluster centre under the query's own diagonal metric
// `d² = Σ_i w_i (x_i − c_i)²`, by brute force over all centres.
//
// Vectors are `VECS` vec4s (modalities padded with zeros to a multiple of 4). A query is its
// values then its weights (a merged point's mean and axis weights, or a voxel's intensities
// and weights); a centre is its values. The distance is summed component by component in
// modality order, each term `(w × e) × e`, as the CPU path sums it (padding adds exact zeros).
// The answer per query is three u32: the index of the nearest centre (ties: the smaller index,
// as the CPU's k-d tree breaks them), the bits of its squared distance and the bits of the
// second-smallest squared distance (MAX_DIST where there is only one centre).
//
// Every invocation reads the same centre at the same time (a broadcast load, cached); no
// workgroup memory and no barriers, so that a software adapter (lavapipe) runs the loop as
// plain SIMD code.

// vec4s per vector: 1 for up to 4 modalities, 2 for up to 8 (a pipeline constant).
override VECS: u32 = 1u;

const WORKGROUP: u32 = 64u;
// "No centre": the largest finite f32 (the CPU reads it as infinity).
const MAX_DIST: f32 = 3.40282347e+38;

struct AssignInfo {
    // Queries in this dispatch.
    queries: u32,
    // Centres in `centres` (K).
    centres: u32,
    // Workgroups along x (the dispatch is 2D where a batch needs more than 65 535).
    groups_x: u32,
    pad0: u32,
}

@group(0) @binding(0) var<storage, read> info: AssignInfo;
@group(0) @binding(1) var<storage, read> centres: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> queries: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> nearest: array<u32>;

// Adds the four terms of `p` to `s` in order.
fn add4(s: f32, p: vec4<f32>) -> f32 {
    return (((s + p.x) + p.y) + p.z) + p.w;
}

@compute @workgroup_size(64)
fn main(@builtin(local_invocation_index) li: u32, @builtin(workgroup_id) wg: vec3<u32>) {
    let q = (wg.y * info.groups_x + wg.x) * WORKGROUP + li;
    if q >= info.queries {
        return;
    }
    let base = q * 2u * VECS;
    let x0 = queries[base];
    let w0 = queries[base + VECS];
    var x1 = vec4<f32>(0.0);
    var w1 = vec4<f32>(0.0);
    if VECS > 1u {
        x1 = queries[base + 1u];
        w1 = queries[base + VECS + 1u];
    }
    var d1 = MAX_DIST;
    var d2 = MAX_DIST;
    var i1 = 0xffffffffu;
    let k = info.centres;
    for (var c = 0u; c < k; c++) {
        let e0 = x0 - centres[c * VECS];
        var s = add4(0.0, w0 * e0 * e0);
        if VECS > 1u {
            let e1 = x1 - centres[c * VECS + 1u];
            s = add4(s, w1 * e1 * e1);
        }
        if s < d1 {
            d2 = d1;
            d1 = s;
            i1 = c;
        } else if s < d2 {
            d2 = s;
        }
    }
    nearest[3u * q] = i1;
    nearest[3u * q + 1u] = bitcast<u32>(d1);
    nearest[3u * q + 2u] = bitcast<u32>(d2);
}
