// Group 0 of the deferred passes: the clustered volume (docs/deferred.md, paper §5.1): the grid
// uniform, the baked transfer functions and the occupancy grid (the same as the raw passes
// use), the ID volume (r16uint or r32uint), the cluster table (rgba16uint, four modalities per
// texel, rows wrapped over the texture), the per-voxel error (r8unorm, a 1x1x1 dummy when the
// volume has none), and the pre-classified table (one fused RGBA per cluster, rebuilt by
// deferred_preclassify.wgsl after every transfer-function change), and the light volumes
// (rgba16float, one texel per voxel, hardware-filtered with `light_sampler`): the fused RGBA of
// every voxel's cluster and the gradient of that fused alpha (world units), both rebuilt by
// deferred_light_volumes.wgsl after the table (1x1x1 dummies until a light pass needs them).
// Rust: render::deferred::clustered_gpu::ClusteredGpu. Voxel helpers mirror
// lib/raw_volume.wgsl; post-classification gives the numbers of its `classify` on the decoded
// intensities (same trilinear arithmetic, nearest for label modalities).

@group(0) @binding(0) var<storage, read> volume: VolumeInfo;
@group(0) @binding(1) var tf_table: texture_2d<f32>;
@group(0) @binding(2) var occupancy: texture_3d<u32>;
@group(0) @binding(3) var cluster_ids: texture_3d<u32>;
@group(0) @binding(4) var cluster_table: texture_2d<u32>;
@group(0) @binding(5) var cluster_error: texture_3d<f32>;
@group(0) @binding(6) var<storage, read_write> fused_table: array<vec4<f32>>;
@group(0) @binding(7) var<storage, read> clusters: ClusterInfo;
@group(0) @binding(8) var fused_volume: texture_3d<f32>;
@group(0) @binding(9) var gradient_volume: texture_3d<f32>;
@group(0) @binding(10) var light_sampler: sampler;

// Rust: ClusterUniform.
struct ClusterInfo {
    // K.
    count: u32,
    // Clusters per texture line.
    per_line: u32,
    // Texels per cluster (ceil(n / 4)).
    texels_per_cluster: u32,
    // Mask of label modalities.
    label_mask: u32,
    // Error per unit of the r8unorm texel (normalized units).
    error_unit: f32,
    // Error-aware strength.
    error_strength: f32,
    // 1 if an error volume is bound.
    has_error_volume: f32,
    pad0: f32,
    // Visible-modality mask of the baked transfer functions.
    visible_mask: u32,
    pad1: u32,
    pad2: u32,
    pad3: u32,
}

// Pipeline variant: trilinear weights lowered by the per-voxel clustering error.
override ERROR_AWARE: bool = false;

fn voxel_of(p: vec3<f32>) -> vec3<f32> {
    return (p - volume.origin.xyz) / volume.spacing;
}

fn brick_of(pv: vec3<f32>) -> vec3<u32> {
    let top = volume.dims - vec3<u32>(1u);
    let p = clamp(pv, vec3<f32>(0.0), vec3<f32>(top));
    return min(vec3<u32>(floor(p)) / volume.brick_edge, volume.bricks - vec3<u32>(1u));
}

fn brick_occupied(b: vec3<u32>) -> bool {
    return textureLoad(occupancy, vec3<i32>(b), 0).r != 0u;
}

fn brick_exit(pv: vec3<f32>, dv: vec3<f32>, inv_dv: vec3<f32>, b: vec3<u32>) -> f32 {
    let size = f32(volume.brick_edge);
    let first = b == vec3<u32>(0u);
    let last = b == volume.bricks - vec3<u32>(1u);
    let lo = select(vec3<f32>(b) * size, vec3<f32>(-0.5), first);
    let hi = select(vec3<f32>(b + vec3<u32>(1u)) * size, vec3<f32>(volume.dims) - vec3<f32>(0.5), last);
    let t = select(lo - pv, hi - pv, dv >= vec3<f32>(0.0)) * inv_dv;
    return max(min(min(t.x, t.y), t.z), 0.0);
}

fn next_sample_after(k: u32, n: u32, t_start: f32, ds: f32, t_exit: f32) -> u32 {
    let kk = clamp(ceil((t_exit - t_start) / ds - 0.5), 0.0, f32(n));
    return max(k + 1u, u32(kk));
}

fn cluster_of(i: vec3<u32>) -> u32 {
    return textureLoad(cluster_ids, vec3<i32>(i), 0).r;
}

// Texel t of cluster k's row, as u16 values in f32.
fn table_texel(k: u32, t: u32) -> vec4<f32> {
    let per_line = max(clusters.per_line, 1u);
    let tpr = clusters.texels_per_cluster;
    let c = vec2<i32>(i32((k % per_line) * tpr + t), i32(k / per_line));
    return vec4<f32>(textureLoad(cluster_table, c, 0));
}

// Up to eight intensities in [0, 1]: modalities 0-3 in lo, 4-7 in hi.
struct Intensities {
    lo: vec4<f32>,
    hi: vec4<f32>,
}

fn intensity(x: Intensities, m: u32) -> f32 {
    if m < 4u {
        return x.lo[m];
    }
    return x.hi[m - 4u];
}

// The intensities of the nearest voxel (what label modalities use).
fn nearest_intensities(pv: vec3<f32>) -> Intensities {
    let top = volume.dims - vec3<u32>(1u);
    let p = clamp(pv, vec3<f32>(0.0), vec3<f32>(top));
    let i = min(vec3<u32>(floor(p + vec3<f32>(0.5))), top);
    let k = cluster_of(i);
    var x = Intensities(table_texel(k, 0u), vec4<f32>(0.0));
    if clusters.texels_per_cluster > 1u {
        x.hi = table_texel(k, 1u);
    }
    x.lo *= 1.0 / 65535.0;
    x.hi *= 1.0 / 65535.0;
    return x;
}

// Per-voxel clustering error (normalized units) of voxel i.
fn voxel_error(i: vec3<u32>) -> f32 {
    return textureLoad(cluster_error, vec3<i32>(i), 0).r * clusters.error_unit;
}

// Post-classification input: the 8 neighbouring IDs, their table rows, trilinear weights
// (optionally lowered by each voxel's error), label modalities from the nearest voxel.
fn post_intensities(pv: vec3<f32>, mask: u32) -> Intensities {
    let top = volume.dims - vec3<u32>(1u);
    let p = clamp(pv, vec3<f32>(0.0), vec3<f32>(top));
    let i0 = min(vec3<u32>(floor(p)), top);
    let i1 = min(i0 + vec3<u32>(1u), top);
    let f = p - vec3<f32>(i0);
    let two = clusters.texels_per_cluster > 1u;
    var lo: array<vec4<f32>, 8>;
    var hi: array<vec4<f32>, 8>;
    var err: array<f32, 8>;
    for (var c = 0u; c < 8u; c++) {
        let idx = vec3<u32>(select(i0.x, i1.x, (c & 1u) != 0u), select(i0.y, i1.y, (c & 2u) != 0u), select(i0.z, i1.z, (c & 4u) != 0u));
        let k = cluster_of(idx);
        lo[c] = table_texel(k, 0u);
        if two {
            hi[c] = table_texel(k, 1u);
        }
        if ERROR_AWARE && clusters.has_error_volume > 0.5 {
            err[c] = voxel_error(idx);
        }
    }
    var x: Intensities;
    if ERROR_AWARE && clusters.has_error_volume > 0.5 {
        // Weights w_c (1 - strength * error_c), renormalized.
        var sum = 0.0;
        var acc_lo = vec4<f32>(0.0);
        var acc_hi = vec4<f32>(0.0);
        for (var c = 0u; c < 8u; c++) {
            let wx = select(1.0 - f.x, f.x, (c & 1u) != 0u);
            let wy = select(1.0 - f.y, f.y, (c & 2u) != 0u);
            let wz = select(1.0 - f.z, f.z, (c & 4u) != 0u);
            let w = wx * wy * wz * max(1.0 - clusters.error_strength * err[c], 0.0);
            sum += w;
            acc_lo += w * lo[c];
            acc_hi += w * hi[c];
        }
        if sum > 0.0 {
            x = Intensities(acc_lo / sum, acc_hi / sum);
        } else {
            x = Intensities(lo[0], hi[0]);
        }
    } else {
        // The arithmetic of raw_volume.wgsl's trilinear, per component.
        let c00 = lo[0] + (lo[1] - lo[0]) * f.x;
        let c10 = lo[2] + (lo[3] - lo[2]) * f.x;
        let c01 = lo[4] + (lo[5] - lo[4]) * f.x;
        let c11 = lo[6] + (lo[7] - lo[6]) * f.x;
        let c0 = c00 + (c10 - c00) * f.y;
        let c1 = c01 + (c11 - c01) * f.y;
        x.lo = c0 + (c1 - c0) * f.z;
        if two {
            let d00 = hi[0] + (hi[1] - hi[0]) * f.x;
            let d10 = hi[2] + (hi[3] - hi[2]) * f.x;
            let d01 = hi[4] + (hi[5] - hi[4]) * f.x;
            let d11 = hi[6] + (hi[7] - hi[6]) * f.x;
            let d0 = d00 + (d10 - d00) * f.y;
            let d1 = d01 + (d11 - d01) * f.y;
            x.hi = d0 + (d1 - d0) * f.z;
        }
    }
    x.lo *= 1.0 / 65535.0;
    x.hi *= 1.0 / 65535.0;
    if (clusters.label_mask & mask) != 0u {
        let n = nearest_intensities(pv);
        for (var m = 0u; m < volume.modalities; m++) {
            if ((clusters.label_mask >> m) & 1u) != 0u {
                if m < 4u {
                    x.lo[m] = n.lo[m];
                } else {
                    x.hi[m - 4u] = n.hi[m - 4u];
                }
            }
        }
    }
    return x;
}

// Fused (rgb, alpha) of intensities x (alpha per reference step).
fn fuse(x: Intensities, mask: u32) -> vec4<f32> {
    var f = fusion_begin();
    for (var m = 0u; m < volume.modalities; m++) {
        if ((mask >> m) & 1u) != 0u {
            f = fusion_add(f, tf_lookup(tf_table, m, intensity(x, m)));
        }
    }
    return fusion_end(f);
}

// Post-classified (rgb, alpha) at voxel coordinates pv.
fn classify_post(pv: vec3<f32>, mask: u32) -> vec4<f32> {
    return fuse(post_intensities(pv, mask), mask);
}

// The visible-modality mask of the baked transfer functions.
fn visible_mask() -> u32 {
    return clusters.visible_mask;
}

// Pre-classified (rgb, alpha) of the nearest voxel: one ID fetch, one fused-table fetch (the
// mask is baked into the table).
fn classify_pre(pv: vec3<f32>, mask: u32) -> vec4<f32> {
    let top = volume.dims - vec3<u32>(1u);
    let p = clamp(pv, vec3<f32>(0.0), vec3<f32>(top));
    let i = min(vec3<u32>(floor(p + vec3<f32>(0.5))), top);
    return fused_table[cluster_of(i)];
}

// Texture coordinates of voxel coordinates pv (voxel centres at integers); clamp-to-edge
// gives the clamped trilinear of post_intensities at the borders.
fn volume_coords(pv: vec3<f32>) -> vec3<f32> {
    return (pv + vec3<f32>(0.5)) / vec3<f32>(volume.dims);
}

// Pre-classified, trilinearly filtered (rgb, alpha) at voxel coordinates pv: one fetch of the
// fused volume (the mask is baked in). CPU twin: ClusteredField::classify_light_pre.
fn classify_pre_filtered(pv: vec3<f32>) -> vec4<f32> {
    return textureSampleLevel(fused_volume, light_sampler, volume_coords(pv), 0.0);
}

// The gradient of the fused alpha (world units) at pv, trilinearly filtered: one fetch of the
// gradient volume. CPU twin: ClusteredField::gradient_pre.
fn gradient_pre_filtered(pv: vec3<f32>) -> vec3<f32> {
    return textureSampleLevel(gradient_volume, light_sampler, volume_coords(pv), 0.0).xyz;
}

// Post-classified (rgb, alpha) and the gradient of the fused alpha in world units, as
// raw_volume.wgsl's classify_gradient: per modality the TF's alpha slope times the central
// difference (one voxel apart) of the post-classified intensity, or for labels the central
// difference of alpha; combined by the product rule of 1 - alpha = prod(1 - alpha_i). The six
// neighbouring samples are fetched only where some slope is non-zero (or a label is visible).
struct PostGradient {
    rgba: vec4<f32>,
    grad: vec3<f32>,
}

fn classify_gradient_post(pv: vec3<f32>, mask: u32) -> PostGradient {
    let x = post_intensities(pv, mask);
    let labels = clusters.label_mask;
    var need = false;
    for (var m = 0u; m < volume.modalities; m++) {
        if ((mask >> m) & 1u) != 0u {
            if ((labels >> m) & 1u) != 0u || tf_lookup_slope(tf_table, m, intensity(x, m)).slope != 0.0 {
                need = true;
            }
        }
    }
    var xpx = x;
    var xmx = x;
    var xpy = x;
    var xmy = x;
    var xpz = x;
    var xmz = x;
    if need {
        xpx = post_intensities(pv + vec3<f32>(1.0, 0.0, 0.0), mask);
        xmx = post_intensities(pv - vec3<f32>(1.0, 0.0, 0.0), mask);
        xpy = post_intensities(pv + vec3<f32>(0.0, 1.0, 0.0), mask);
        xmy = post_intensities(pv - vec3<f32>(0.0, 1.0, 0.0), mask);
        xpz = post_intensities(pv + vec3<f32>(0.0, 0.0, 1.0), mask);
        xmz = post_intensities(pv - vec3<f32>(0.0, 0.0, 1.0), mask);
    }
    var f = fusion_begin();
    var grad_transmit = vec3<f32>(0.0);
    for (var m = 0u; m < volume.modalities; m++) {
        if ((mask >> m) & 1u) != 0u {
            let s = tf_lookup_slope(tf_table, m, intensity(x, m));
            var ga = vec3<f32>(0.0);
            if ((labels >> m) & 1u) != 0u {
                let gx = tf_lookup(tf_table, m, intensity(xpx, m)).a - tf_lookup(tf_table, m, intensity(xmx, m)).a;
                let gy = tf_lookup(tf_table, m, intensity(xpy, m)).a - tf_lookup(tf_table, m, intensity(xmy, m)).a;
                let gz = tf_lookup(tf_table, m, intensity(xpz, m)).a - tf_lookup(tf_table, m, intensity(xmz, m)).a;
                ga = vec3<f32>(gx, gy, gz);
            } else if s.slope != 0.0 {
                let gx = intensity(xpx, m) - intensity(xmx, m);
                let gy = intensity(xpy, m) - intensity(xmy, m);
                let gz = intensity(xpz, m) - intensity(xmz, m);
                ga = s.slope * vec3<f32>(gx, gy, gz);
            }
            grad_transmit = grad_transmit * (1.0 - s.rgba.a) - f.transmit * ga;
            f = fusion_add(f, s.rgba);
        }
    }
    return PostGradient(fusion_end(f), -grad_transmit / (2.0 * volume.spacing));
}
