// Clipping (docs/scene.md, "Clipping"): the crop box and up to 4 clip planes of the scene, in
// fractions of the volume's world box (0 its low corner, 1 its high corner, per axis).
//
//   clip = {box: [[x0, y0, z0], [x1, y1, z1]], planes: [{normal: [nx, ny, nz], offset: d}]}
//
// A plane keeps the points p with n · (p − 0.5) ≤ d. The state always holds a clip (the
// default, the whole box and no plane, clips nothing); the scene sent carries it whole, or
// `null` when it clips nothing (a merge patch then removes it on the server).
//
// This module is the pure part: the server's validation rules, the patch, the presets, and
// the geometry of the handles in the view (a face's screen direction, a drag → a new box).
// DOM-free, so node tests import it.

import { cameraBasis, ndcToPixels, project } from './orbit.js';

/** The most clip planes a scene may hold (the server's limit). */
export const MAX_CLIP_PLANES = 4;
/** The least size of the crop box along an axis that the panel and the handles leave (a fraction). */
export const MIN_BOX_SIZE = 0.01;
/** The largest |offset| the server takes. */
export const MAX_OFFSET = 1000;

/** World axis names (RAS+, as the orientation marker): [low end, high end] per axis. */
export const AXES = [
  { name: 'x', low: 'L', high: 'R' },
  { name: 'y', low: 'P', high: 'A' },
  { name: 'z', low: 'I', high: 'S' },
];

const r4 = (x) => Math.round(x * 1e4) / 1e4 + 0; // + 0: no −0 in the JSON
const clamp = (x, lo, hi) => Math.min(hi, Math.max(lo, x));
const isNum = (x) => typeof x === 'number' && Number.isFinite(x);

export function defaultClip() {
  return { box: [[0, 0, 0], [1, 1, 1]], planes: [] };
}

/** Whether `clip` clips nothing (absent, null, or the whole box with no plane). */
export function clipsNothing(clip) {
  if (!clip) return true;
  return clip.box.every((c, k) => c.every((v) => v === k)) && !clip.planes.length;
}

/**
 * The server's rules (render::clip::Clip::validate) for a clip from outside (a file, a link):
 * null when `clip` is a valid clip object, else `{field, message}` naming the first problem.
 * `box` and `planes` may each be missing (the server takes the default then).
 */
export function validateClip(clip) {
  const fail = (field, message) => ({ field, message });
  if (!clip || typeof clip !== 'object' || Array.isArray(clip)) return fail('clip', 'must be an object {box, planes}');
  for (const k of Object.keys(clip)) if (k !== 'box' && k !== 'planes') return fail(`clip.${k}`, 'unknown field (a clip has box and planes)');
  if (clip.box !== undefined) {
    const b = clip.box;
    if (!Array.isArray(b) || b.length !== 2 || !b.every((c) => Array.isArray(c) && c.length === 3)) {
      return fail('clip.box', 'must be [[x0, y0, z0], [x1, y1, z1]]');
    }
    for (let c = 0; c < 2; c++) {
      for (let i = 0; i < 3; i++) {
        const v = b[c][i];
        if (!isNum(v)) return fail(`clip.box[${c}][${i}]`, `must be a finite number, got ${JSON.stringify(v)}`);
        if (v < 0 || v > 1) return fail(`clip.box[${c}][${i}]`, `${v} is out of range [0, 1] (a fraction of the volume box)`);
      }
    }
    for (let i = 0; i < 3; i++) {
      if (!(b[0][i] < b[1][i])) return fail(`clip.box[0][${i}]`, `the box is empty along ${AXES[i].name}: ${b[0][i]} is not less than ${b[1][i]}`);
    }
  }
  if (clip.planes !== undefined) {
    const ps = clip.planes;
    if (!Array.isArray(ps)) return fail('clip.planes', 'must be an array of {normal, offset}');
    if (ps.length > MAX_CLIP_PLANES) return fail('clip.planes', `${ps.length} planes, at most ${MAX_CLIP_PLANES}`);
    for (let p = 0; p < ps.length; p++) {
      const q = ps[p];
      if (!q || typeof q !== 'object' || Array.isArray(q)) return fail(`clip.planes[${p}]`, 'must be {normal, offset}');
      for (const k of Object.keys(q)) if (k !== 'normal' && k !== 'offset') return fail(`clip.planes[${p}].${k}`, 'unknown field (a plane has normal and offset)');
      if (!Array.isArray(q.normal) || q.normal.length !== 3) return fail(`clip.planes[${p}].normal`, 'must be [nx, ny, nz]');
      for (let i = 0; i < 3; i++) if (!isNum(q.normal[i])) return fail(`clip.planes[${p}].normal[${i}]`, `must be a finite number, got ${JSON.stringify(q.normal[i])}`);
      if (!(Math.hypot(...q.normal) >= 1e-6)) return fail(`clip.planes[${p}].normal`, 'must not be the zero vector');
      if (!isNum(q.offset) || Math.abs(q.offset) > MAX_OFFSET) return fail(`clip.planes[${p}].offset`, `${JSON.stringify(q.offset)} must be a finite number in [-1000, 1000]`);
    }
  }
  return null;
}

/**
 * A clip from outside as the state holds it: `{clip}` (missing parts the default, numbers
 * rounded as sent) when it passes the server's rules (checked after the rounding, so what is
 * sent is what was checked), else `{error: {field, message}}`. `null` is "no clipping".
 */
export function readClip(clip) {
  if (clip === null) return { clip: defaultClip() };
  const error = validateClip(clip);
  if (error) return { error };
  const out = {
    box: clip.box ? clip.box.map((c) => c.map(r4)) : defaultClip().box,
    planes: (clip.planes || []).map((q) => ({ normal: q.normal.map(r4), offset: r4(q.offset) })),
  };
  const again = validateClip(out);
  return again ? { error: again } : { clip: out };
}

/** The `clip` of the scene sent: the whole clip object, or null when it clips nothing. */
export function clipPatch(clip) {
  if (clipsNothing(clip)) return null;
  return {
    box: clip.box.map((c) => c.map(r4)),
    planes: clip.planes.map((q) => ({ normal: q.normal.map(r4), offset: r4(q.offset) })),
  };
}

// ---- editing ---------------------------------------------------------------------------------

/**
 * The box with one bound set: axis `axis` (0..2), `side` 0 (min) or 1 (max), `value` a
 * fraction, clamped to [0, 1] and to keep the box at least MIN_BOX_SIZE long on that axis.
 */
export function setBoxBound(clip, axis, side, value) {
  const box = clip.box.map((c) => c.slice());
  const v = isNum(value) ? value : box[side][axis];
  box[side][axis] = side === 0 ? clamp(r4(v), 0, r4(box[1][axis] - MIN_BOX_SIZE)) : clamp(r4(v), r4(box[0][axis] + MIN_BOX_SIZE), 1);
  return { ...clip, box };
}

/** Axis presets of a plane's normal (the side the normal points to is cut away). */
export const PLANE_PRESETS = [
  { id: '+x', normal: [1, 0, 0] },
  { id: '-x', normal: [-1, 0, 0] },
  { id: '+y', normal: [0, 1, 0] },
  { id: '-y', normal: [0, -1, 0] },
  { id: '+z', normal: [0, 0, 1] },
  { id: '-z', normal: [0, 0, -1] },
];

/** The preset id of a normal ('+x', …), or null for any other direction. */
export function presetOf(normal) {
  const l = Math.hypot(...normal);
  const p = PLANE_PRESETS.find((q) => q.normal.every((c, i) => Math.abs(c - normal[i] / l) < 1e-6));
  return p ? p.id : null;
}

/** The anatomical side a preset cuts away ("R" for +x). */
export function presetSide(id) {
  const axis = 'xyz'.indexOf(id[1]);
  return id[0] === '+' ? AXES[axis].high : AXES[axis].low;
}

/**
 * The normal (in box fractions, unit length, rounded) of a plane facing the viewer: it cuts
 * away the half nearer the camera, so the cut face is seen. A fractional normal n is the world
 * plane n ∘ (1/e) (e the box's extent), so the world normal w (towards the eye) is n = w ∘ e.
 */
export function viewNormal(cam, extent = [1, 1, 1]) {
  const { forward } = cameraBasis(cam);
  const n = forward.map((c, i) => -c * extent[i]);
  const l = Math.hypot(...n) || 1;
  return n.map((c) => r4(c / l));
}

/** The offsets a plane can take and still cut the box: ±0.5 · (|nx| + |ny| + |nz|). */
export function offsetRange(normal) {
  return 0.5 * (Math.abs(normal[0]) + Math.abs(normal[1]) + Math.abs(normal[2]));
}

/** A new plane through the centre facing the viewer, or null when there are MAX_CLIP_PLANES. */
export function addPlane(clip, cam, extent) {
  if (clip.planes.length >= MAX_CLIP_PLANES) return null;
  return { ...clip, planes: [...clip.planes, { normal: viewNormal(cam, extent), offset: 0 }] };
}

/** Plane `i` with `patch` ({normal}, {offset}) applied, the offset kept in the server's range. */
export function updatePlane(clip, i, patch) {
  const planes = clip.planes.map((q, j) => {
    if (j !== i) return q;
    const next = { ...q, ...patch };
    next.normal = next.normal.map(r4);
    next.offset = clamp(r4(isNum(next.offset) ? next.offset : q.offset), -MAX_OFFSET, MAX_OFFSET);
    return next;
  });
  return { ...clip, planes };
}

/** Plane `i` turned round: the other side is kept (n → −n, d → −d). */
export function flipPlane(clip, i) {
  const q = clip.planes[i];
  return updatePlane(clip, i, { normal: q.normal.map((c) => (c === 0 ? 0 : -c)), offset: q.offset === 0 ? 0 : -q.offset });
}

export function removePlane(clip, i) {
  return { ...clip, planes: clip.planes.filter((_, j) => j !== i) };
}

// ---- geometry of the handles ---------------------------------------------------------------
// The camera maths of orbit.js works in bounding-sphere radii with the volume centre at the
// origin: a fraction f of the box is the point (f − 0.5) ∘ e / R, e the box's extent and R half
// its diagonal (the scene's unit of distance).

/** The world box's extent (mm) from the volume's metadata (bounds, else dims × spacing), or a cube. */
export function boxExtent(volume) {
  const lo = volume?.bounds?.min;
  const hi = volume?.bounds?.max;
  if (Array.isArray(lo) && Array.isArray(hi) && lo.length === 3 && hi.length === 3) {
    const e = [0, 1, 2].map((i) => hi[i] - lo[i]);
    if (e.every((x) => x > 0 && Number.isFinite(x))) return e;
  }
  const d = volume?.dims;
  const s = volume?.spacing || [1, 1, 1];
  if (Array.isArray(d) && d.length === 3) {
    const e = [0, 1, 2].map((i) => d[i] * s[i]);
    if (e.every((x) => x > 0 && Number.isFinite(x))) return e;
  }
  return [1, 1, 1];
}

/** The point of the camera's space (radii, centre at 0) of fraction `f` of a box of `extent`. */
export function fractionToWorld(f, extent) {
  const r = Math.hypot(...extent) / 2 || 1;
  return [0, 1, 2].map((i) => ((f[i] - 0.5) * extent[i]) / r);
}

/** The 8 corners of the crop box (fractions), index bit i = the high side along axis i. */
export function boxCorners(box) {
  const out = [];
  for (let k = 0; k < 8; k++) out.push([0, 1, 2].map((i) => box[(k >> i) & 1][i]));
  return out;
}

/** The 12 edges of the box as pairs of corner indices. */
export const BOX_EDGES = (() => {
  const e = [];
  for (let k = 0; k < 8; k++) for (let i = 0; i < 3; i++) if (!(k & (1 << i))) e.push([k, k | (1 << i)]);
  return e;
})();

/** The 6 faces: {axis, side} with side 0 the min face, 1 the max face. */
export const FACES = [0, 1, 2].flatMap((axis) => [{ axis, side: 0 }, { axis, side: 1 }]);

/** The centre (fractions) of one face of the box. */
export function faceCentre(box, axis, side) {
  const c = [0, 1, 2].map((i) => (box[0][i] + box[1][i]) / 2);
  c[axis] = box[side][axis];
  return c;
}

/**
 * A fraction `f` of the box in view pixels (x right, y down) of a view `width` × `height`:
 * [x, y], or null behind (or too close to) the camera.
 */
export function toPixels(cam, f, extent, width, height) {
  const n = project(cam, fractionToWorld(f, extent), width / Math.max(1, height));
  if (!(n.depth > 1e-3) || !Number.isFinite(n.x) || !Number.isFinite(n.y)) return null;
  return ndcToPixels(n, width, height);
}

/**
 * A handle moves its face only where its axis spans at least this many pixels per whole box
 * on screen; an axis pointing at the viewer has no handle (it would only block orbit drags).
 */
export const MIN_AXIS_PX = 20;

/**
 * Where a face's handle is and which way its axis runs on screen: {x, y, dir: [dx, dy],
 * grabbable} with dir the pixels per unit fraction along the axis (growing values) and
 * grabbable whether it spans MIN_AXIS_PX, or null when the face centre is not in front of
 * the camera.
 */
export function faceHandle(cam, box, axis, side, extent, width, height) {
  const c = faceCentre(box, axis, side);
  const p = toPixels(cam, c, extent, width, height);
  if (!p) return null;
  const h = 0.01;
  const q = c.slice();
  q[axis] += h;
  const p2 = toPixels(cam, q, extent, width, height);
  const dir = p2 ? [(p2[0] - p[0]) / h, (p2[1] - p[1]) / h] : [0, 0];
  return { x: p[0], y: p[1], dir, grabbable: Math.hypot(dir[0], dir[1]) >= MIN_AXIS_PX };
}

/**
 * The box after dragging the handle of face (axis, side) by (dx, dy) pixels from where the
 * drag began (`box` and `cam` as they were then): the drag projected onto the axis's screen
 * direction moves that face, clamped to [0, 1] and to keep the box at least MIN_BOX_SIZE
 * long. An axis that points at the viewer (under MIN_AXIS_PX on screen per whole box) does not move.
 */
export function dragFace({ cam, box, axis, side, extent, width, height, dx, dy }) {
  const hd = faceHandle(cam, box, axis, side, extent, width, height);
  const out = box.map((c) => c.slice());
  if (!hd || !hd.grabbable) return out;
  const [vx, vy] = hd.dir;
  const len2 = vx * vx + vy * vy;
  const delta = (dx * vx + dy * vy) / len2;
  const v = box[side][axis] + delta;
  out[side][axis] = side === 0 ? clamp(r4(v), 0, r4(box[1][axis] - MIN_BOX_SIZE)) : clamp(r4(v), r4(box[0][axis] + MIN_BOX_SIZE), 1);
  return out;
}

/**
 * The face whose handle is within `radius` px of (x, y), the nearest grabbable one:
 * {axis, side}, or null.
 */
export function hitFace(cam, box, extent, width, height, x, y, radius) {
  let best = null;
  let bestD = radius;
  for (const f of FACES) {
    const hd = faceHandle(cam, box, f.axis, f.side, extent, width, height);
    if (!hd || !hd.grabbable) continue;
    const d = Math.hypot(hd.x - x, hd.y - y);
    if (d <= bestD) {
      bestD = d;
      best = f;
    }
  }
  return best;
}

/**
 * Where plane {normal, offset} cuts the crop box: the corners (fractions) of that polygon in
 * order around it, or [] when the plane misses the box.
 */
export function planePolygon(box, plane) {
  const n = plane.normal;
  const side = (p) => n[0] * (p[0] - 0.5) + n[1] * (p[1] - 0.5) + n[2] * (p[2] - 0.5) - plane.offset;
  const corners = boxCorners(box);
  const pts = [];
  for (const [i, j] of BOX_EDGES) {
    const a = corners[i];
    const b = corners[j];
    const sa = side(a);
    const sb = side(b);
    if ((sa < 0 && sb < 0) || (sa > 0 && sb > 0) || sa === sb) continue;
    const t = sa / (sa - sb);
    pts.push([0, 1, 2].map((k) => a[k] + t * (b[k] - a[k])));
  }
  if (pts.length < 3) return [];
  // Order around the centroid, in a basis of the plane.
  const c = [0, 1, 2].map((k) => pts.reduce((sum, p) => sum + p[k], 0) / pts.length);
  const l = Math.hypot(...n);
  const nn = n.map((x) => x / l);
  const helper = Math.abs(nn[0]) < 0.9 ? [1, 0, 0] : [0, 1, 0];
  const u = normalize3(cross3(nn, helper));
  const v = cross3(nn, u);
  const ang = (p) => {
    const d = [p[0] - c[0], p[1] - c[1], p[2] - c[2]];
    return Math.atan2(d[0] * v[0] + d[1] * v[1] + d[2] * v[2], d[0] * u[0] + d[1] * u[1] + d[2] * u[2]);
  };
  return pts.sort((p, q) => ang(p) - ang(q));
}

const cross3 = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
const normalize3 = (a) => {
  const l = Math.hypot(...a) || 1;
  return a.map((x) => x / l);
};

/** A short description of a clip for a toast or a tooltip ("x 0–50 %, 1 plane"). */
export function describeClip(clip) {
  if (clipsNothing(clip)) return 'no clipping';
  const parts = [];
  clip.box[0].forEach((lo, i) => {
    const hi = clip.box[1][i];
    if (lo > 0 || hi < 1) parts.push(`${AXES[i].name} ${Math.round(lo * 100)}–${Math.round(hi * 100)} %`);
  });
  if (clip.planes.length) parts.push(`${clip.planes.length} plane${clip.planes.length > 1 ? 's' : ''}`);
  return parts.join(', ');
}
