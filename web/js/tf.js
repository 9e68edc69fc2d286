// Transfer-function maths: control points, interpolation, colour maps, hit testing.
//
// A transfer function is what the scene JSON calls `points`: an array of
// `[value, r, g, b, alpha]` with value in [0,1] (the modality's normalized intensity),
// colour in *linear* RGB and alpha the opacity of one step of one reference voxel
// (docs/scene.md). The editor keeps two end points at value 0 and 1 so that the curve
// covers the whole range; interior points are kept sorted by value.
//
// No DOM here: this module is imported by the node unit tests.

/** Smallest gap kept between two neighbouring control points. */
export const MIN_GAP = 1e-3;

export const clamp = (x, lo, hi) => Math.min(hi, Math.max(lo, x));
export const clamp01 = (x) => clamp(x, 0, 1);

/** sRGB-encoded component in [0,1] to linear. */
export function srgbToLinear(c) {
  c = clamp01(c);
  return c <= 0.04045 ? c / 12.92 : Math.pow((c + 0.055) / 1.055, 2.4);
}

/** Linear component in [0,1] to sRGB-encoded. */
export function linearToSrgb(c) {
  c = clamp01(c);
  return c <= 0.0031308 ? c * 12.92 : 1.055 * Math.pow(c, 1 / 2.4) - 0.055;
}

/** "#rrggbb" to sRGB components in [0,1]. */
export function hexToRgb(hex) {
  const m = /^#?([0-9a-f]{6})$/i.exec(String(hex).trim());
  if (!m) throw new Error(`not a colour: ${hex}`);
  const n = parseInt(m[1], 16);
  return [(n >> 16) & 255, (n >> 8) & 255, n & 255].map((v) => v / 255);
}

/** sRGB components in [0,1] to "#rrggbb". */
export function rgbToHex(rgb) {
  return (
    '#' +
    rgb
      .slice(0, 3)
      .map((v) => Math.round(clamp01(v) * 255).toString(16).padStart(2, '0'))
      .join('')
  );
}

/** "#rrggbb" (what a colour input gives, sRGB) to linear RGB, as the scene wants it. */
export const hexToLinear = (hex) => hexToRgb(hex).map(srgbToLinear);
/** Linear RGB to "#rrggbb" for display. */
export const linearToHex = (rgb) => rgbToHex(rgb.map(linearToSrgb));

/** A copy of `points`, sorted by value, clamped to [0,1], non-finite entries dropped. */
export function normalizePoints(points) {
  const out = [];
  for (const p of points || []) {
    if (!Array.isArray(p) || p.length < 5) continue;
    const q = p.slice(0, 5).map(Number);
    if (!q.every(Number.isFinite)) continue;
    out.push(q.map(clamp01));
  }
  out.sort((a, b) => a[0] - b[0]);
  return out;
}

/**
 * Makes sure the points start at value 0 and end at value 1 (extending the first and last
 * point's colour and opacity), as the editor expects. Returns a new array.
 */
export function withEndPoints(points) {
  const pts = normalizePoints(points);
  if (pts.length === 0) return [[0, 0, 0, 0, 0], [1, 1, 1, 1, 0]];
  if (pts[0][0] > 0) pts.unshift([0, ...pts[0].slice(1)]);
  if (pts[pts.length - 1][0] < 1) pts.push([1, ...pts[pts.length - 1].slice(1)]);
  return pts;
}

/**
 * Piecewise-linear evaluation at value `v`: [r, g, b, a]. Outside the points' extent the
 * first/last point holds (the same rule as the renderer's baked texture).
 */
export function evaluate(points, v) {
  const n = points.length;
  if (n === 0) return [0, 0, 0, 0];
  if (v <= points[0][0]) return points[0].slice(1, 5);
  if (v >= points[n - 1][0]) return points[n - 1].slice(1, 5);
  // Binary search for the segment [lo, lo+1] containing v.
  let lo = 0;
  let hi = n - 1;
  while (hi - lo > 1) {
    const mid = (lo + hi) >> 1;
    if (points[mid][0] <= v) lo = mid;
    else hi = mid;
  }
  const a = points[lo];
  const b = points[hi];
  const span = b[0] - a[0];
  const t = span > 0 ? (v - a[0]) / span : 0;
  return [1, 2, 3, 4].map((k) => a[k] + (b[k] - a[k]) * t);
}

/** `n` evenly spaced samples over [0,1] as a Float32Array of n×RGBA. */
export function sample(points, n) {
  const out = new Float32Array(n * 4);
  for (let i = 0; i < n; i++) {
    const c = evaluate(points, n === 1 ? 0 : i / (n - 1));
    out.set(c, i * 4);
  }
  return out;
}

/**
 * Inserts a point at value `v`; its colour is the interpolated colour there and its alpha
 * `alpha` (or the interpolated alpha). Returns `{points, index}`.
 */
export function insertPoint(points, v, alpha) {
  v = clamp01(v);
  const c = evaluate(points, v);
  const a = alpha === undefined ? c[3] : clamp01(alpha);
  const p = [v, c[0], c[1], c[2], a];
  const pts = points.map((q) => q.slice());
  let index = pts.findIndex((q) => q[0] > v);
  if (index < 0) index = pts.length;
  // Keep the end points at the ends.
  index = clamp(index, 1, Math.max(1, pts.length - 1));
  p[0] = clamp(v, pts[index - 1][0] + MIN_GAP, (pts[index] ? pts[index][0] : 1) - MIN_GAP);
  pts.splice(index, 0, p);
  return { points: pts, index };
}

/** Removes the point at `index` unless it is an end point. Returns a new array. */
export function removePoint(points, index) {
  if (index <= 0 || index >= points.length - 1) return points.map((q) => q.slice());
  return points.filter((_, i) => i !== index).map((q) => q.slice());
}

/**
 * Moves point `index` to (`v`, `alpha`): end points keep their value, interior points stay
 * strictly between their neighbours. Returns a new array.
 */
export function movePoint(points, index, v, alpha) {
  const pts = points.map((q) => q.slice());
  const p = pts[index];
  if (!p) return pts;
  const last = pts.length - 1;
  if (index > 0 && index < last) {
    p[0] = clamp(v, pts[index - 1][0] + MIN_GAP, pts[index + 1][0] - MIN_GAP);
  }
  if (alpha !== undefined) p[4] = clamp01(alpha);
  return pts;
}

/** Sets the linear colour of point `index`. Returns a new array. */
export function setPointColor(points, index, rgb) {
  const pts = points.map((q) => q.slice());
  if (pts[index]) pts[index].splice(1, 3, ...rgb.map(clamp01));
  return pts;
}

/**
 * Nearest point to the screen position (px, py) within `radius` pixels, or -1.
 * `toScreen(point) -> [x, y]` maps a control point to the editor's pixels.
 */
export function hitTest(points, px, py, toScreen, radius = 8) {
  let best = -1;
  let bestD = radius * radius;
  points.forEach((p, i) => {
    const [x, y] = toScreen(p);
    const d = (x - px) ** 2 + (y - py) ** 2;
    if (d <= bestD) {
      best = i;
      bestD = d;
    }
  });
  return best;
}

/**
 * Nearest point by value only (for the colour-stop strip): index of the point whose value's
 * x position is within `radius` pixels of px, or -1.
 */
export function hitTestValue(points, px, toX, radius = 7) {
  return hitTest(points, px, 0, (p) => [toX(p[0]), 0], radius);
}

// ---- opacity axis --------------------------------------------------------------------
// Useful per-voxel opacities are small (0.01–0.1), so the editor's vertical axis is a
// power scale: y = alpha^(1/OPACITY_GAMMA). Both directions live here so tests can check
// they are inverse.
export const OPACITY_GAMMA = 2;
export const alphaToAxis = (a) => Math.pow(clamp01(a), 1 / OPACITY_GAMMA);
export const axisToAlpha = (y) => Math.pow(clamp01(y), OPACITY_GAMMA);

// ---- histograms ----------------------------------------------------------------------

/**
 * Bar heights in [0,1] for a histogram's counts; with `log`, heights are
 * log(1+count)/log(1+max) so that small bins remain visible next to the background peak.
 */
export function histogramHeights(counts, log = false) {
  const c = Array.from(counts || [], (x) => (Number.isFinite(+x) && +x > 0 ? +x : 0));
  const max = c.reduce((m, x) => Math.max(m, x), 0);
  if (max === 0) return c.map(() => 0);
  if (log) {
    const lm = Math.log1p(max);
    return c.map((x) => Math.log1p(x) / lm);
  }
  return c.map((x) => x / max);
}

// ---- colour maps ---------------------------------------------------------------------
// Stops in sRGB hex, evenly spaced unless given as [value, hex]. The perceptual maps are
// sampled from matplotlib's viridis/magma/inferno/cividis.

const even = (hexes) => hexes.map((h, i) => [i / (hexes.length - 1), h]);

export const COLORMAPS = {
  grey: even(['#000000', '#ffffff']),
  hot: [
    [0, '#0b0000'],
    [0.365, '#ff0000'],
    [0.746, '#ffff00'],
    [1, '#ffffff'],
  ],
  bone: [
    [0, '#000000'],
    [0.375, '#545474'],
    [0.75, '#a7c7c7'],
    [1, '#ffffff'],
  ],
  viridis: even(['#440154', '#472d7b', '#3b528b', '#2c728e', '#21918c', '#28ae80', '#5ec962', '#addc30', '#fde725']),
  magma: even(['#000004', '#180f3d', '#440f76', '#721f81', '#9e2f7f', '#cd4071', '#f1605d', '#fd9668', '#feca8d', '#fcfdbf']),
  inferno: even(['#000004', '#1b0c41', '#4a0c6b', '#781c6d', '#a52c60', '#cf4446', '#ed6925', '#fb9b06', '#f7d13d', '#fcffa4']),
  cividis: even(['#00224e', '#123570', '#3b496c', '#575d6d', '#707173', '#8a8779', '#a69d75', '#c4b56c', '#e4cf5b', '#fee838']),
};

export const PRESET_NAMES = Object.keys(COLORMAPS);

/** Linear RGB of colour map `name` at value v (interpolated in sRGB, as the maps are defined). */
export function colormapAt(name, v) {
  const stops = COLORMAPS[name];
  if (!stops) throw new Error(`unknown colour map: ${name}`);
  const srgbPoints = stops.map(([x, hex]) => [x, ...hexToRgb(hex), 1]);
  const c = evaluate(srgbPoints, clamp01(v));
  return c.slice(0, 3).map(srgbToLinear);
}

/**
 * Applies colour map `name` to a transfer function and keeps its opacity curve: the result
 * has a point at every existing point's value and at every stop of the map, with alpha
 * interpolated from the old curve and colour from the map.
 */
export function applyColormap(points, name) {
  const pts = withEndPoints(points);
  const values = new Set(pts.map((p) => p[0]));
  for (const [x] of COLORMAPS[name]) values.add(x);
  const sorted = [...values].sort((a, b) => a - b);
  const kept = [];
  for (const v of sorted) {
    if (kept.length && v - kept[kept.length - 1] < MIN_GAP) continue;
    kept.push(v);
  }
  return kept.map((v) => [v, ...colormapAt(name, v), evaluate(pts, v)[3]]);
}

/**
 * A fresh transfer function: colour map `name` with an opacity ramp that is 0 up to `low`
 * and rises to `peak` at value 1 (the defaults are the server's default opacity ramp).
 */
export function presetPoints(name = 'grey', { low = 0.1, peak = 0.1 } = {}) {
  const ramp = [
    [0, 0, 0, 0, 0],
    [low, 0, 0, 0, 0],
    [1, 0, 0, 0, peak],
  ];
  return applyColormap(ramp, name);
}

/** Distinct colours for label volumes (Tableau 10, sRGB). */
export const LABEL_COLORS = ['#4e79a7', '#f28e2b', '#e15759', '#76b7b2', '#59a14f', '#edc948', '#b07aa1', '#ff9da7', '#9c755f', '#bab0ac'];

/**
 * A transfer function for a label volume whose normalized values 0, 1/n, …, 1 are the labels
 * 0..n: piecewise constant (a step halfway between neighbouring labels), one colour per label,
 * label 0 (background) transparent.
 */
export function labelPoints(n, { alpha = 0.1 } = {}) {
  n = Math.max(1, Math.round(n));
  const colour = (k) => hexToLinear(LABEL_COLORS[(k - 1 + LABEL_COLORS.length) % LABEL_COLORS.length]);
  const rgba = (k) => (k === 0 ? [0, 0, 0, 0] : [...colour(k), alpha]);
  const pts = [[0, ...rgba(0)]];
  for (let k = 0; k < n; k++) {
    const b = (k + 0.5) / n;
    pts.push([b, ...rgba(k)], [b, ...rgba(k + 1)]);
  }
  pts.push([1, ...rgba(n)]);
  return pts;
}

/** A transfer function that shows nothing (what a hidden modality is sent as). */
export const hiddenPoints = () => [
  [0, 0, 0, 0, 0],
  [1, 0, 0, 0, 0],
];

/** Points rounded to `digits` decimals (shorter URLs, stable comparisons). */
export function roundPoints(points, digits = 4) {
  const f = 10 ** digits;
  return points.map((p) => p.map((x) => Math.round(x * f) / f));
}

/** CSS linear-gradient of the colours (ignoring alpha) for previews. */
export function cssGradient(points, n = 16) {
  const s = sample(points, n);
  const stops = [];
  for (let i = 0; i < n; i++) {
    const hex = linearToHex([s[i * 4], s[i * 4 + 1], s[i * 4 + 2]]);
    stops.push(`${hex} ${((i / (n - 1)) * 100).toFixed(1)}%`);
  }
  return `linear-gradient(90deg, ${stops.join(', ')})`;
}

// ---- transfer-function presets ---------------------------------------------------------------
// Whole curves (colour and opacity) for common tissue classes. CT presets are in Hounsfield
// units and need the modality's window in HU; the others are in the modality's normalized
// value (0 = window low, 1 = window high). Colours are sRGB hex.

const hu = (stops) => ({ unit: 'HU', stops });
const rel = (stops) => ({ unit: null, stops });

export const TF_PRESETS = {
  'CT bone': hu([[-1000, '#000000', 0], [150, '#c9a27a', 0], [300, '#e8d3b0', 0.25], [700, '#f6ecd8', 0.6], [1500, '#ffffff', 0.85], [3000, '#ffffff', 0.9]]),
  'CT soft tissue': hu([[-1000, '#000000', 0], [-200, '#8a5a3c', 0], [-80, '#d9a066', 0.02], [20, '#c0503a', 0.08], [80, '#e07a5f', 0.15], [250, '#f2cc8f', 0.05], [400, '#ffffff', 0.3], [3000, '#ffffff', 0.35]]),
  'CT lung': hu([[-1000, '#000000', 0], [-950, '#2d4b7a', 0], [-850, '#6f95c9', 0.04], [-650, '#c7d9f2', 0.12], [-450, '#eef3fb', 0.04], [-300, '#f2d0c0', 0], [3000, '#ffffff', 0]]),
  'CT angio': hu([[-1000, '#000000', 0], [100, '#7a1010', 0], [180, '#c2261f', 0.15], [300, '#e5533d', 0.45], [500, '#f7c6a3', 0.65], [1200, '#ffffff', 0.8], [3000, '#ffffff', 0.85]]),
  'MR T1': rel([[0, '#000000', 0], [0.15, '#3a2a22', 0], [0.35, '#8c6d5a', 0.02], [0.6, '#d8b7a0', 0.1], [0.85, '#fff1e0', 0.3], [1, '#ffffff', 0.45]]),
  'MR T2': rel([[0, '#000000', 0], [0.2, '#1c2447', 0], [0.45, '#3b4f8c', 0.02], [0.75, '#8fb3e6', 0.12], [1, '#e8f4ff', 0.4]]),
  'Microscopy (green)': rel([[0, '#000000', 0], [0.08, '#002a10', 0], [0.3, '#00a040', 0.03], [1, '#60ff90', 0.6]]),
  'Microscopy (magenta)': rel([[0, '#000000', 0], [0.08, '#2a0026', 0], [0.3, '#b000a0', 0.03], [1, '#ff70f0', 0.6]]),
};

/** Whether a modality's values are Hounsfield units. */
export const isHU = (modality) => /^hu$/i.test(String(modality?.unit || '').trim());

/**
 * The preset names that fit a modality: none for labels, the CT ones for HU (with a window),
 * the others for everything that is not a label volume.
 */
export function presetsFor(modality) {
  if (modality?.labels) return [];
  const huOk = isHU(modality) && Array.isArray(modality.range) && modality.range[1] > modality.range[0];
  return Object.entries(TF_PRESETS)
    .filter(([, p]) => (p.unit === 'HU' ? huOk : true))
    .map(([name]) => name);
}

/**
 * The points of preset `name` for a modality: HU stops mapped through its window (a stop
 * outside it is cut at the edge, the curve evaluated there), others as they are. Returns null
 * for a preset that does not fit the modality.
 */
export function presetTF(name, modality) {
  const p = TF_PRESETS[name];
  if (!p || !presetsFor(modality).includes(name)) return null;
  let stops = p.stops.map(([x, hex, a]) => [x, ...hexToLinear(hex), a]);
  if (p.unit === 'HU') {
    const [lo, hi] = modality.range;
    const at = (x) => {
      // The stops' piecewise-linear curve at HU x.
      if (x <= stops[0][0]) return stops[0].slice(1);
      for (let i = 1; i < stops.length; i++) {
        if (stops[i][0] >= x) {
          const [a, b] = [stops[i - 1], stops[i]];
          const t = (x - a[0]) / (b[0] - a[0]);
          return a.slice(1).map((c, k) => c + t * (b[k + 1] - c));
        }
      }
      return stops[stops.length - 1].slice(1);
    };
    const inside = stops.filter(([x]) => x > lo && x < hi);
    stops = [[lo, ...at(lo)], ...inside, [hi, ...at(hi)]].map(([x, ...c]) => [(x - lo) / (hi - lo), ...c]);
  }
  return withEndPoints(stops);
}

/** The opacities of `points` times `k` (the per-modality opacity slider), clamped to [0, 1]. */
export function scaleOpacity(points, k) {
  const f = clamp01(Number.isFinite(+k) ? +k : 1);
  return points.map((p) => [p[0], p[1], p[2], p[3], clamp01(p[4] * f)]);
}
