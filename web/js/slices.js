// Slice views: the maths of the three panes (axial, coronal, sagittal) and their crosshair,
// in the server's convention (docs/api.md, `POST /api/slice`): positions are fractions 0..1
// of the volume's world box along the RAS axes (x right, y anterior, z superior), and an
// image point (u, v) runs 0..1 left → right and top → bottom:
//
//   axial    fixed z   u: R → L (x from 1 to 0)   v: A → P (y from 1 to 0)
//   coronal  fixed y   u: R → L (x from 1 to 0)   v: S → I (z from 1 to 0)
//   sagittal fixed x   u: P → A (y from 0 to 1)   v: S → I (z from 1 to 0)
//
// The crosshair is one point [x, y, z] (fractions); each pane shows the slice through it
// and draws it as two lines. DOM-free: the node unit tests import it.

export const AXES = ['axial', 'coronal', 'sagittal'];

/** The world axis (0 x, 1 y, 2 z) each slice is perpendicular to. */
export const NORMAL = { axial: 2, coronal: 1, sagittal: 0 };

/** [axis along u, u flipped], [axis along v, v flipped]. */
const IN_PLANE = {
  axial: [[0, true], [1, true]],
  coronal: [[0, true], [2, true]],
  sagittal: [[1, false], [2, true]],
};

/** The anatomical letters at the left, right, top and bottom of each pane. */
export const EDGES = {
  axial: { left: 'R', right: 'L', top: 'A', bottom: 'P' },
  coronal: { left: 'R', right: 'L', top: 'S', bottom: 'I' },
  sagittal: { left: 'P', right: 'A', top: 'S', bottom: 'I' },
};

const clamp01 = (x) => (Number.isFinite(x) ? Math.min(1, Math.max(0, x)) : 0.5);

export const isAxis = (a) => AXES.includes(a);

/** Box fractions [x, y, z] of image point (u, v) on the slice of `axis` at `position`. */
export function planePoint(axis, position, u, v) {
  const p = [0.5, 0.5, 0.5];
  p[NORMAL[axis]] = clamp01(position);
  const [[ua, uf], [va, vf]] = IN_PLANE[axis];
  p[ua] = uf ? 1 - clamp01(u) : clamp01(u);
  p[va] = vf ? 1 - clamp01(v) : clamp01(v);
  return p;
}

/** Where box fractions `p` fall on a pane of `axis`: {u, v} (the inverse of planePoint). */
export function imagePoint(axis, p) {
  const [[ua, uf], [va, vf]] = IN_PLANE[axis];
  return { u: uf ? 1 - p[ua] : p[ua], v: vf ? 1 - p[va] : p[va] };
}

/** The slice position of `axis` through the crosshair. */
export const positionOf = (axis, crosshair) => crosshair[NORMAL[axis]];

/**
 * A click at (u, v) in the pane of `axis`: the new crosshair (the clicked point; the pane's
 * own position stays) and the axes whose slices changed (the other two).
 */
export function clickCrosshair(axis, crosshair, u, v) {
  const next = planePoint(axis, positionOf(axis, crosshair), u, v);
  const changed = AXES.filter((a) => a !== axis && next[NORMAL[a]] !== crosshair[NORMAL[a]]);
  return { crosshair: next, changed };
}

/** The crosshair moved `steps` voxel layers along the normal of `axis` (mouse wheel, keys). */
export function stepCrosshair(axis, crosshair, dims, steps) {
  const a = NORMAL[axis];
  const n = Math.max(1, dims?.[a] || 1);
  // Onto the centre of the voxel layer, then whole layers.
  const index = Math.min(n - 1, Math.max(0, Math.floor(crosshair[a] * n) + Math.round(steps)));
  const next = crosshair.slice();
  next[a] = (index + 0.5) / n;
  return next;
}

/** The voxel layer (0-based) of `axis` a crosshair is on, and how many there are. */
export function sliceIndex(axis, crosshair, dims) {
  const a = NORMAL[axis];
  const n = Math.max(1, dims?.[a] || 1);
  return { index: Math.min(n - 1, Math.max(0, Math.floor(crosshair[a] * n))), count: n };
}

/**
 * Width and height in mm of a pane of `axis`, from the volume's box (normalized metadata's
 * `bounds: {min, max}` or the server's `bounds_min`/`bounds_max`), else dims × spacing.
 */
export function planeSizeMm(volume, axis) {
  const ext = [0, 1, 2].map((i) => {
    const lo = volume?.bounds?.min?.[i] ?? volume?.bounds_min?.[i];
    const hi = volume?.bounds?.max?.[i] ?? volume?.bounds_max?.[i];
    if (Number.isFinite(lo) && Number.isFinite(hi) && hi > lo) return hi - lo;
    const d = volume?.dims?.[i];
    const s = volume?.spacing?.[i] ?? 1;
    return Number.isFinite(d) && d > 0 && s > 0 ? d * s : 1;
  });
  const [[ua], [va]] = IN_PLANE[axis];
  return [ext[ua], ext[va]];
}

/**
 * The CSS size of a pane's image inside a box of `boxW` × `boxH` CSS px, keeping the plane's
 * aspect (square pixels), and the image size to ask for: CSS size × `dpr`, each edge at least
 * 1 and at most `maxEdge`.
 */
export function paneSize(sizeMm, boxW, boxH, dpr = 1, maxEdge = 4096) {
  const aspect = sizeMm[0] > 0 && sizeMm[1] > 0 ? sizeMm[0] / sizeMm[1] : 1;
  let cssW = Math.max(1, boxW);
  let cssH = cssW / aspect;
  if (cssH > boxH) {
    cssH = Math.max(1, boxH);
    cssW = cssH * aspect;
  }
  const px = (x) => Math.max(1, Math.min(maxEdge, Math.round(x * dpr)));
  return { cssW, cssH, width: px(cssW), height: px(cssH) };
}

/** The `slice` request of a pane (docs/protocol.md). */
export const sliceMsg = (axis, position, width, height) => ({ type: 'slice', axis, position: clamp01(position), width, height, id: axis });

/** The `probe` request for box fractions `p`; `id` is echoed in the answer. */
export const probeMsg = (p, id) => ({ type: 'probe', point: p.map(clamp01), id });

/** A number as a readout shows it: 4 significant digits, no trailing zeros, integers plain. */
export function formatValue(x) {
  if (!Number.isFinite(x)) return '–';
  if (Number.isInteger(x)) return String(x);
  const a = Math.abs(x);
  if (a >= 1e5 || a < 1e-3) return x.toExponential(2);
  return String(Number(x.toPrecision(4)));
}

/**
 * The readout of a probe answer: one {name, text} per modality: an intensity's value with its
 * unit ("40.2 HU"), a label modality's label and name ("2 · lesion", "label 2" without one).
 */
export function readoutEntries(probe) {
  const values = Array.isArray(probe?.values) ? probe.values : [];
  return values.map((v) => {
    const name = String(v?.name ?? '');
    if (v?.labels) {
      const l = Number.isInteger(v.label) ? v.label : Math.round(Number(v.value));
      const n = typeof v.label_name === 'string' && v.label_name ? v.label_name : null;
      return { name, text: n ? `${l} · ${n}` : `label ${l}`, label: l, labelName: n };
    }
    const unit = typeof v?.unit === 'string' && v.unit ? ` ${v.unit}` : '';
    return { name, text: `${formatValue(Number(v?.value))}${unit}`, value: Number(v?.value), unit: v?.unit ?? null };
  });
}

/** A slice frame header, checked: {axis, position, index, count, sizeMm} or null. */
export function sliceHeader(h) {
  if (!h || h.kind !== 'slice' || !isAxis(h.axis)) return null;
  return {
    axis: h.axis,
    position: Number(h.position),
    index: Number.isInteger(h.index) ? h.index : null,
    count: Number.isInteger(h.count) ? h.count : null,
    sizeMm: Array.isArray(h.size_mm) && h.size_mm.length === 2 ? h.size_mm.map(Number) : null,
    sceneSeq: Number.isFinite(h.scene_seq) ? h.scene_seq : null,
  };
}
