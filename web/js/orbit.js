// Camera maths and the orbit controller.
//
// The scene's conventions (docs/scene.md): world z is up; the camera orbits the volume
// centre; azimuth is measured from +x towards +y, elevation towards +z; `distance` is in
// bounding-sphere radii; `fov_y_deg` 0 means orthographic, in which case the view is as high
// as the bounding sphere's diameter. All positions here are in units of the bounding-sphere
// radius with the volume centre at the origin. `target` (the pan offset) is only sent to the
// server when it is non-zero.
//
// The maths functions are pure and DOM-free (node unit tests import them); `attachOrbit`
// touches the DOM only when it is called.

export const LIMITS = {
  elevation: 89.5,
  minDistance: 1.05,
  maxDistance: 20,
  maxPan: 3,
};

const DEG = Math.PI / 180;
const clamp = (x, lo, hi) => Math.min(hi, Math.max(lo, x));

export function defaultCamera() {
  return { azimuth_deg: 30, elevation_deg: 20, distance: 2.5, fov_y_deg: 30, target: [0, 0, 0] };
}

/**
 * The distance that shows a portrait view (aspect = width/height < 1) as wide as a landscape
 * view at `distance` is high: at the target plane the half-width d·tan(fov/2)·aspect equals
 * the landscape half-height. Landscape views keep `distance`.
 */
export function fitDistance(distance, aspect) {
  if (!(aspect > 0) || aspect >= 1) return distance;
  return Math.min(LIMITS.maxDistance, distance / aspect);
}

/** Wraps an angle in degrees to (-180, 180]. */
export function wrapDeg(a) {
  let x = ((a + 180) % 360 + 360) % 360 - 180;
  if (x === -180) x = 180;
  return x;
}

// ---- small vector helpers ------------------------------------------------------------
export const add = (a, b) => [a[0] + b[0], a[1] + b[1], a[2] + b[2]];
export const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
export const scale = (a, s) => [a[0] * s, a[1] * s, a[2] * s];
export const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
export const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
export const length = (a) => Math.hypot(a[0], a[1], a[2]);
export const normalize = (a) => {
  const l = length(a);
  return l > 0 ? scale(a, 1 / l) : [0, 0, 0];
};

/** Unit vector for (azimuth, elevation) in degrees: from the centre towards that direction. */
export function dirFromAngles(azimuthDeg, elevationDeg) {
  const az = azimuthDeg * DEG;
  const el = elevationDeg * DEG;
  return [Math.cos(el) * Math.cos(az), Math.cos(el) * Math.sin(az), Math.sin(el)];
}

/** (azimuth, elevation) in degrees of a direction (need not be unit). */
export function anglesFromDir(d) {
  const n = normalize(d);
  const el = Math.asin(clamp(n[2], -1, 1)) / DEG;
  const az = Math.abs(n[0]) < 1e-12 && Math.abs(n[1]) < 1e-12 ? 0 : Math.atan2(n[1], n[0]) / DEG;
  return { azimuth_deg: az, elevation_deg: el };
}

const targetOf = (cam) => (Array.isArray(cam.target) ? cam.target : [0, 0, 0]);

/** Camera position. */
export function eye(cam) {
  return add(targetOf(cam), scale(dirFromAngles(cam.azimuth_deg, cam.elevation_deg), cam.distance));
}

/**
 * Right-handed camera frame: `forward` looks from the eye to the target, `right` and `up`
 * span the image plane (right = forward × z, up = right × forward).
 */
export function cameraBasis(cam) {
  const e = eye(cam);
  const forward = normalize(sub(targetOf(cam), e));
  let right = cross(forward, [0, 0, 1]);
  if (length(right) < 1e-9) {
    // Looking straight up or down: pick the azimuth's tangent as right.
    const az = cam.azimuth_deg * DEG;
    right = [-Math.sin(az), Math.cos(az), 0];
  }
  right = normalize(right);
  const up = normalize(cross(right, forward));
  return { eye: e, forward, right, up };
}

/** Orbit by a mouse/touch movement of (dx, dy) pixels; `degPerPx` sets the speed. */
export function orbit(cam, dx, dy, degPerPx = 0.4) {
  return {
    ...cam,
    azimuth_deg: wrapDeg(cam.azimuth_deg - dx * degPerPx),
    elevation_deg: clamp(cam.elevation_deg + dy * degPerPx, -LIMITS.elevation, LIMITS.elevation),
  };
}

/** Zoom by a factor (< 1 moves closer). */
export function zoom(cam, factor) {
  if (!(factor > 0) || !Number.isFinite(factor)) return { ...cam };
  return { ...cam, distance: clamp(cam.distance * factor, LIMITS.minDistance, LIMITS.maxDistance) };
}

/** Zoom factor for a wheel event's deltaY (pixels): 100 px of wheel is about 10%. */
export const wheelFactor = (deltaY) => Math.exp(clamp(deltaY, -500, 500) * 0.001);

/** World units per screen pixel at the target, for a viewport `heightPx` high. */
export function worldPerPixel(cam, heightPx) {
  const h = Math.max(1, heightPx);
  if (!(cam.fov_y_deg > 0)) return 2 / h; // orthographic: the view is one diameter high
  return (2 * cam.distance * Math.tan((cam.fov_y_deg * DEG) / 2)) / h;
}

/** Pans so that the scene follows a pointer movement of (dx, dy) pixels. */
export function pan(cam, dx, dy, heightPx) {
  const { right, up } = cameraBasis(cam);
  const s = worldPerPixel(cam, heightPx);
  let t = add(targetOf(cam), add(scale(right, -dx * s), scale(up, dy * s)));
  const l = length(t);
  if (l > LIMITS.maxPan) t = scale(t, LIMITS.maxPan / l);
  return { ...cam, target: t };
}

export const isPanned = (cam) => length(targetOf(cam)) > 1e-6;

/**
 * Projects world point `p` to normalized device coordinates for an image of aspect
 * width/height: x, y in [-1,1] (y up) when visible, and `depth` the distance along the view
 * direction (negative behind the camera).
 */
export function project(cam, p, aspect) {
  const { eye: e, forward, right, up } = cameraBasis(cam);
  const d = sub(p, e);
  const depth = dot(d, forward);
  const xr = dot(d, right);
  const yu = dot(d, up);
  if (!(cam.fov_y_deg > 0)) {
    // Orthographic: one diameter (2 radii) high.
    return { x: xr / aspect, y: yu, depth };
  }
  const t = Math.tan((cam.fov_y_deg * DEG) / 2);
  return { x: xr / (depth * t * aspect), y: yu / (depth * t), depth };
}

/** NDC to CSS pixels in a viewport of (width, height). */
export const ndcToPixels = (ndc, width, height) => [((ndc.x + 1) / 2) * width, ((1 - ndc.y) / 2) * height];

/**
 * Where to draw a marker for world point `p` in a view of `width` × `height` CSS pixels:
 * `{inside: true, x, y}` when it projects into the view (at least `margin` px from every
 * edge, in front of the camera), else `{inside: false, x, y, angle}`: a point on the view's
 * edge, inset by `margin`, in the screen direction of `p` from the view's centre, and the
 * angle (radians, screen x right, y down) from the centre towards `p`, which an arrow there
 * points along. The screen direction is the point's offset along the camera's right and up
 * axes, which holds for points behind the camera too (their projection would be mirrored).
 */
export function edgeMarker(cam, p, width, height, margin = 0) {
  const w = Math.max(1, width);
  const h = Math.max(1, height);
  const m = Math.min(margin, w / 2, h / 2);
  const n = project(cam, p, w / h);
  if (n.depth > 1e-6 && Number.isFinite(n.x) && Number.isFinite(n.y)) {
    const [x, y] = ndcToPixels(n, w, h);
    if (x >= m && x <= w - m && y >= m && y <= h - m) return { inside: true, x, y };
  }
  const { eye: e, right, up } = cameraBasis(cam);
  const d = sub(p, e);
  let dx = dot(d, right);
  let dy = -dot(d, up); // screen y grows downwards
  if (Math.hypot(dx, dy) < 1e-12) {
    // Straight behind the camera: any edge is as good; the bottom one.
    dx = 0;
    dy = 1;
  }
  const hw = w / 2 - m;
  const hh = h / 2 - m;
  const t = Math.min(Math.abs(dx) > 1e-12 ? hw / Math.abs(dx) : Infinity, Math.abs(dy) > 1e-12 ? hh / Math.abs(dy) : Infinity);
  return { inside: false, x: w / 2 + dx * t, y: h / 2 + dy * t, angle: Math.atan2(dy, dx) };
}

// ---- the light gizmo -----------------------------------------------------------------
// A small sphere seen from the camera: a point (x, y) on its disc (x right, y up, unit
// radius) is a direction on the front hemisphere (towards the viewer), or, with `back`,
// on the hemisphere behind the volume.

/** World direction for the gizmo position (x, y); outside the disc snaps to the rim. */
export function gizmoToDirection(cam, x, y, back = false) {
  const { forward, right, up } = cameraBasis(cam);
  let r = Math.hypot(x, y);
  if (r > 1) {
    x /= r;
    y /= r;
    r = 1;
  }
  const z = Math.sqrt(Math.max(0, 1 - r * r)) * (back ? -1 : 1);
  // +z points towards the viewer, i.e. against `forward`.
  return normalize(add(add(scale(right, x), scale(up, y)), scale(forward, -z)));
}

/** Gizmo position of a world direction: {x, y, back}. */
export function directionToGizmo(cam, dir) {
  const { forward, right, up } = cameraBasis(cam);
  const n = normalize(dir);
  return { x: dot(n, right), y: dot(n, up), back: dot(n, forward) > 1e-9 };
}

/** Spread and midpoint of two touches, for pinch zoom and two-finger pan. */
export function pinchState(a, b) {
  return { span: Math.hypot(a.x - b.x, a.y - b.y), x: (a.x + b.x) / 2, y: (a.y + b.y) / 2 };
}

/**
 * Camera after a two-finger gesture from `prev` to `cur` pinch states: zoom by the change of
 * span, pan by the movement of the midpoint.
 */
export function applyPinch(cam, prev, cur, heightPx, canPan = true) {
  let c = cam;
  if (prev.span > 0 && cur.span > 0) c = zoom(c, prev.span / cur.span);
  if (canPan) c = pan(c, cur.x - prev.x, cur.y - prev.y, heightPx);
  return c;
}

/**
 * Attaches mouse, touch and wheel handling to `el`. `get()` returns the current camera,
 * `set(cam, {interactive})` receives the new one. `options.canPan()` says whether panning
 * is available. Left drag orbits; right drag, middle drag or shift+left drag pans; the wheel
 * zooms; one finger orbits, two fingers pinch-zoom and pan. Returns a detach function.
 */
export function attachOrbit(el, get, set, options = {}) {
  const canPan = options.canPan || (() => true);
  const pointers = new Map();
  let mode = null;
  let last = null;
  let pinch = null;

  const height = () => el.clientHeight || 1;
  const point = (e) => {
    const r = el.getBoundingClientRect();
    return { x: e.clientX - r.left, y: e.clientY - r.top };
  };

  function down(e) {
    if (e.button !== undefined && e.button > 2) return;
    el.setPointerCapture?.(e.pointerId);
    pointers.set(e.pointerId, point(e));
    if (pointers.size === 2) {
      const [a, b] = [...pointers.values()];
      pinch = pinchState(a, b);
      mode = 'pinch';
    } else if (pointers.size === 1) {
      const wantsPan = e.button === 1 || e.button === 2 || e.shiftKey;
      mode = wantsPan && canPan() ? 'pan' : 'orbit';
      last = point(e);
    }
    options.onStart?.();
    e.preventDefault();
  }

  function move(e) {
    if (!pointers.has(e.pointerId)) return;
    const p = point(e);
    pointers.set(e.pointerId, p);
    if (mode === 'pinch' && pointers.size >= 2) {
      const [a, b] = [...pointers.values()];
      const cur = pinchState(a, b);
      set(applyPinch(get(), pinch, cur, height(), canPan()), { interactive: true });
      pinch = cur;
    } else if (mode === 'orbit' || mode === 'pan') {
      const dx = p.x - last.x;
      const dy = p.y - last.y;
      last = p;
      if (dx === 0 && dy === 0) return;
      set(mode === 'orbit' ? orbit(get(), dx, dy) : pan(get(), dx, dy, height()), { interactive: true });
    }
    e.preventDefault();
  }

  function up(e) {
    if (!pointers.delete(e.pointerId)) return;
    if (pointers.size === 1) {
      // From pinch back to one finger: continue orbiting from where it is.
      mode = 'orbit';
      last = [...pointers.values()][0];
    } else if (pointers.size === 0) {
      mode = null;
      options.onEnd?.();
    }
  }

  function wheel(e) {
    e.preventDefault();
    const dy = e.deltaMode === 1 ? e.deltaY * 16 : e.deltaY;
    set(zoom(get(), wheelFactor(dy)), { interactive: true });
    options.onWheel?.();
  }

  const ctx = (e) => e.preventDefault();
  el.addEventListener('pointerdown', down);
  el.addEventListener('pointermove', move);
  el.addEventListener('pointerup', up);
  el.addEventListener('pointercancel', up);
  el.addEventListener('wheel', wheel, { passive: false });
  el.addEventListener('contextmenu', ctx);
  return () => {
    el.removeEventListener('pointerdown', down);
    el.removeEventListener('pointermove', move);
    el.removeEventListener('pointerup', up);
    el.removeEventListener('pointercancel', up);
    el.removeEventListener('wheel', wheel);
    el.removeEventListener('contextmenu', ctx);
  };
}
