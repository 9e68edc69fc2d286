// Camera rays and ray-box intersection. Mirrored by FrameUniform::camera_ray and
// cpu_reference::intersect_box.

struct Ray {
    origin: vec3<f32>,
    dir: vec3<f32>,
}

// The ray through the centre of pixel `px` (row 0 at the top).
// `eye`, `forward`, `right`, `up` and `size` as in FrameInfo.
fn camera_ray(px: vec2<u32>) -> Ray {
    let sx = ((f32(px.x) + 0.5) / f32(frame.width)) * 2.0 - 1.0;
    let sy = 1.0 - ((f32(px.y) + 0.5) / f32(frame.height)) * 2.0;
    let offset = frame.right * (sx * frame.half_width) + frame.up * (sy * frame.half_height);
    if frame.perspective != 0u {
        return Ray(frame.eye, normalize(frame.forward + offset));
    }
    return Ray(frame.eye + offset, frame.forward);
}

// Direction components this small count as zero (WGSL may assume no infinities).
const DIR_EPS: f32 = 1e-12;

// 1/d with components below DIR_EPS replaced by +-1/DIR_EPS: finite everywhere.
fn safe_inverse(d: vec3<f32>) -> vec3<f32> {
    let s = select(vec3<f32>(-DIR_EPS), vec3<f32>(DIR_EPS), d >= vec3<f32>(0.0));
    let dd = select(d, s, abs(d) < vec3<f32>(DIR_EPS));
    return vec3<f32>(1.0) / dd;
}

// Slab test: (t_near, t_far) of the ray against the box; a miss has t_near > t_far.
fn intersect_box(origin: vec3<f32>, inv_dir: vec3<f32>, lo: vec3<f32>, hi: vec3<f32>) -> vec2<f32> {
    let t0 = (lo - origin) * inv_dir;
    let t1 = (hi - origin) * inv_dir;
    let tmin = min(t0, t1);
    let tmax = max(t0, t1);
    return vec2<f32>(max(max(tmin.x, tmin.y), tmin.z), min(min(tmax.x, tmax.y), tmax.z));
}

// (t_near, t_far) of the ray against the clip region (the crop box, then each plane); a miss
// has t_near > t_far. Every ray of every pass (view, shadow, light) is marched inside it.
// Mirrored by render::clip::clip_segment.
fn clip_segment(origin: vec3<f32>, dir: vec3<f32>, clip: ClipInfo) -> vec2<f32> {
    var hit = intersect_box(origin, safe_inverse(dir), clip.lo, clip.hi);
    let n_planes = min(clip.plane_count, MAX_CLIP_PLANES);
    // A local copy, so that the planes are indexed through memory (dynamic index).
    var planes = clip.planes;
    for (var i = 0u; i < n_planes; i++) {
        let q = planes[i];
        let denom = dot(q.xyz, dir);
        let num = q.w - dot(q.xyz, origin);
        if abs(denom) < PLANE_EPS {
            if num < 0.0 {
                hit.y = -1.0e30;
            }
        } else if denom > 0.0 {
            hit.y = min(hit.y, num / denom);
        } else {
            hit.x = max(hit.x, num / denom);
        }
    }
    return hit;
}

// Samples of a segment of length `len` at nominal step `dt`: n = ceil(len / dt) samples of
// equal length len / n, sample k at the middle of its piece. Returns (n, piece length).
fn segment_steps(len: f32, dt: f32) -> vec2<f32> {
    let n = max(1.0, ceil(len / dt - 1e-4));
    return vec2<f32>(n, len / n);
}
