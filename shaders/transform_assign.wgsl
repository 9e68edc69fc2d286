// Stage 1 on the GPU (server/src/transform/gpu_kmeans.rs): for every query vector, the nearest
// and the second-nearest cluster centre under the query's own diagonal metric
// `d² = Σ_i w_i (x_i − c_i)²`, by brute force over all centres.
//
// A query is `DIMS` values followed by `DIMS` weights (a merged point's mean and axis weights,
// or a voxel's intensities and weights). The answer per query is three u32: the index of the
// nearest centre (ties: the smaller index, as the CPU's k-d tree breaks them), the bits of its
// squared distance and the bits of the second-smallest squared distance (MAX_DIST where there
// is only one centre). Centres are visited in index order, a tile at a time through
// workgroup memory.

// Modalities per vector (a pipeline constant, so that the loops unroll).
override DIMS: u32 = 3u;

const WORKGROUP: u32 = 64u;
const MAX_DIMS: u32 = 8u;
// Centre components per workgroup tile (8 KiB).
const TILE_FLOATS: u32 = 2048u;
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
@group(0) @binding(1) var<storage, read> centres: array<f32>;
@group(0) @binding(2) var<storage, read> queries: array<f32>;
@group(0) @binding(3) var<storage, read_write> nearest: array<u32>;

var<workgroup> tile: array<f32, TILE_FLOATS>;

@compute @workgroup_size(64)
fn main(@builtin(local_invocation_index) li: u32, @builtin(workgroup_id) wg: vec3<u32>) {
    let q = (wg.y * info.groups_x + wg.x) * WORKGROUP + li;
    let live = q < info.queries;
    var x: array<f32, MAX_DIMS>;
    var w: array<f32, MAX_DIMS>;
    if live {
        let base = q * 2u * DIMS;
        for (var t = 0u; t < DIMS; t++) {
            x[t] = queries[base + t];
            w[t] = queries[base + DIMS + t];
        }
    }
    let per_tile = TILE_FLOATS / DIMS;
    var d1 = MAX_DIST;
    var d2 = MAX_DIST;
    var i1 = 0xffffffffu;
    for (var first = 0u; first < info.centres; first += per_tile) {
        let count = min(per_tile, info.centres - first);
        workgroupBarrier();
        for (var j = li; j < count * DIMS; j += WORKGROUP) {
            tile[j] = centres[first * DIMS + j];
        }
        workgroupBarrier();
        if live {
            for (var c = 0u; c < count; c++) {
                var s = 0.0;
                for (var t = 0u; t < DIMS; t++) {
                    let e = x[t] - tile[c * DIMS + t];
                    s += w[t] * e * e;
                }
                if s < d1 {
                    d2 = d1;
                    d1 = s;
                    i1 = first + c;
                } else if s < d2 {
                    d2 = s;
                }
            }
        }
    }
    if live {
        nearest[3u * q] = i1;
        nearest[3u * q + 1u] = bitcast<u32>(d1);
        nearest[3u * q + 2u] = bitcast<u32>(d2);
    }
}
