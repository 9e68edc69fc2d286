// Query of the stored visibility functions (paper §5.4): v(d) = 1 before the first node,
// the last node's transmittance after the last one, linear between the two nodes framing d,
// found by binary search after checking the first and the last node. The includer declares
// `nodes` (L vec2 per pixel: depth, transmittance; see lib/avf.wgsl).
// CPU twin: render::deferred::cpu_twin::query.

// The splat gate of the light pass: v(d) where d lies in the pixel's visible segment
// [first hit - tol, last hit + tol], 0 outside it (matter in front of the first hit or
// behind the last one is not on this pixel's ray, so it does not belong to the pixel).
fn avf_query_gated(pixel: u32, layers: u32, d: f32, tol: f32) -> f32 {
    let base = pixel * layers;
    let first = nodes[base].x;
    let last = nodes[base + layers - 1u].x;
    if first >= 0.5 * NO_HIT || d < first - tol || d > last + tol {
        return 0.0;
    }
    return avf_query(pixel, layers, d);
}

fn avf_query(pixel: u32, layers: u32, d: f32) -> f32 {
    let base = pixel * layers;
    let first = nodes[base];
    if d <= first.x {
        return 1.0;
    }
    let last = nodes[base + layers - 1u];
    if d >= last.x {
        return last.y;
    }
    // Invariant: nodes[lo].x <= d < nodes[hi].x.
    var lo = 0u;
    var hi = layers - 1u;
    loop {
        if hi - lo <= 1u {
            break;
        }
        let mid = lo + (hi - lo) / 2u;
        if nodes[base + mid].x <= d {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let a = nodes[base + lo];
    let b = nodes[base + hi];
    let w = (d - a.x) / (b.x - a.x);
    return a.y + (b.y - a.y) * w;
}
