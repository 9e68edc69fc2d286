// The approximate visibility function (AVF) of one view ray (paper §5.2, adaptive
// transparency of Salvi et al.): up to L nodes (depth, transmittance), depth = the ray
// parameter of the pixel's ray. Built in private memory by the visibility pass; node 0 is the
// first hit (transmittance 1), the last node the last hit. When a node would make L + 1, the
// interior node whose removal changes the area under the curve least goes.
// CPU twin: render::deferred::cpu_twin::Avf (same arithmetic, same order).

var<private> avf_depth: array<f32, 64>;
var<private> avf_trans: array<f32, 64>;
var<private> avf_count: u32;
// Merges done (a counter for the statistics).
var<private> avf_merges: u32;

fn avf_reset() {
    avf_count = 0u;
    avf_merges = 0u;
}

// Area between the curve through i-1, i, i+1 and the chord from i-1 to i+1.
fn avf_area(i: u32) -> f32 {
    let d0 = avf_depth[i - 1u];
    let t0 = avf_trans[i - 1u];
    let twice = (avf_depth[i] - d0) * (avf_trans[i + 1u] - t0) - (avf_depth[i + 1u] - d0) * (avf_trans[i] - t0);
    return 0.5 * abs(twice);
}

// Removes the interior node of least area (the first one on ties).
fn avf_remove_least() {
    var best = 1u;
    var best_area = avf_area(1u);
    for (var i = 2u; i + 1u < avf_count; i++) {
        let a = avf_area(i);
        if a < best_area {
            best_area = a;
            best = i;
        }
    }
    for (var i = best; i + 1u < avf_count; i++) {
        avf_depth[i] = avf_depth[i + 1u];
        avf_trans[i] = avf_trans[i + 1u];
    }
    avf_count -= 1u;
    avf_merges += 1u;
}

// Appends a node (depths never decrease); merges when more than `layers` nodes are held.
fn avf_push(depth: f32, trans: f32, layers: u32) {
    avf_depth[avf_count] = depth;
    avf_trans[avf_count] = trans;
    avf_count += 1u;
    if avf_count > layers {
        avf_remove_least();
    }
}

// One classified view sample over the piece [start, end] of the ray, with corrected opacity
// `a` > 0 and transmittance `trans` before it. `last_t` is the transmittance of the last node
// (1 before the first hit). Adds the first-hit node, and, once the opacity accumulated since
// the last node exceeds `threshold`, a node at the end of the piece, preceded by one at its
// start when nodes lie further back (so a plateau before a sudden drop stays flat).
// Returns the new `last_t`.
fn avf_sample(start: f32, end: f32, trans: f32, a: f32, last_t: f32, threshold: f32, layers: u32) -> f32 {
    var lt = last_t;
    if avf_count == 0u {
        avf_push(start, 1.0, layers);
        lt = 1.0;
    }
    let after = trans * (1.0 - a);
    if lt - after > threshold {
        if avf_depth[avf_count - 1u] < start {
            avf_push(start, trans, layers);
        }
        avf_push(end, after, layers);
        lt = after;
    }
    return lt;
}

// Closes the function at the last hit: records the opacity gathered since the last node.
fn avf_finish(last_hit: f32, trans: f32, last_t: f32, layers: u32) {
    if avf_count > 0u && trans < last_t {
        avf_push(last_hit, trans, layers);
    }
}

// Node i of the stored function: nodes past the count repeat the last one, a pixel with no
// hit stores (NO_HIT, 1) everywhere.
fn avf_node(i: u32) -> vec2<f32> {
    if avf_count == 0u {
        return vec2<f32>(NO_HIT, 1.0);
    }
    let j = min(i, avf_count - 1u);
    return vec2<f32>(avf_depth[j], avf_trans[j]);
}
