// The viewer's state and the scene JSON it sends (docs/scene.md), the URL-hash encoding
// that makes a view shareable, and JSON export/import.
//
// State = {camera, lights, tfs: {MODALITY: {points, visible, opacity?}}, ambient, background,
//          shading, quality, clip, algorithm}. Colours in the state are linear, as in the scene.
// `clip` (clip.js) is the crop box and clip planes; the scene sent carries it whole, or
// `"clip": null` when it clips nothing (so a merge patch on the server removes an old one).
// `opacity` (default 1) multiplies the curve's opacities in the scene sent (the per-modality
// opacity slider), so the curve itself stays as drawn.
//
// DOM-free apart from `downloadJson` / `readJsonFile`, which only touch the DOM when called.

import { clipPatch, defaultClip, readClip } from './clip.js';
import { defaultLabelPoints } from './labels.js';
import { defaultCamera, isPanned, LIMITS, wrapDeg } from './orbit.js';
import { hiddenPoints, labelPoints, normalizePoints, presetPoints, roundPoints, scaleOpacity, withEndPoints } from './tf.js';

export const ALGORITHMS = ['deferred', 'standard', 'reference'];

/**
 * The algorithm to render with once a volume's metadata is known: the one the user asked for
 * (`requested`, from a shared link) when the server offers it; on the first volume of a page
 * the server's default (`ready.algorithm`, deferred when it is built); later the current one
 * while it is offered; otherwise the server's default, or its first.
 */
export function pickAlgorithm(current, meta, { first = false, requested = null } = {}) {
  const offered = Array.isArray(meta?.algorithms) ? meta.algorithms : null;
  const ok = (a) => typeof a === 'string' && (!offered || offered.includes(a));
  if (ok(requested)) return requested;
  const fallback = ok(meta?.defaultAlgorithm) ? meta.defaultAlgorithm : offered?.[0] ?? current;
  if (first) return fallback;
  return ok(current) ? current : fallback;
}
export const LAYER_CHOICES = [7, 15, 31, 63];
export const OVERSAMPLING_CHOICES = [0.5, 1, 1.25, 2, 4];
export const ENTRY_POINT_MODES = ['exact', 'paper'];
/** Colour maps given to a volume's modalities in order, when the server suggests none. */
export const DEFAULT_PRESETS = ['bone', 'hot', 'viridis', 'magma', 'cividis', 'inferno'];

const finite = (x, fallback) => (Number.isFinite(+x) && x !== null && x !== '' ? +x : fallback);
const clamp = (x, lo, hi) => Math.min(hi, Math.max(lo, x));
const color3 = (c, fallback) =>
  Array.isArray(c) && c.length >= 3 && c.slice(0, 3).every((x) => Number.isFinite(+x))
    ? c.slice(0, 3).map((x) => clamp(+x, 0, 1))
    : fallback.slice();

export function defaultLight(i = 0) {
  // A key light from the upper left of the default view, then lights around it.
  const az = [-40, 120, 200, 60][i % 4];
  const el = [50, 10, 30, -20][i % 4];
  const color = [[1, 1, 1], [1, 0.8, 0.6], [0.6, 0.75, 1], [0.8, 1, 0.7]][i % 4];
  return { type: 'directional', azimuth_deg: az, elevation_deg: el, distance: 3, color, intensity: 1 };
}

export function defaultQuality() {
  return { step_voxels: 0.5, layers: 31, entry_points: 'exact', light_oversampling: 1.25 };
}

export function defaultState() {
  return {
    camera: defaultCamera(),
    lights: [defaultLight(0)],
    tfs: {},
    ambient: 0.15,
    background: [0, 0, 0],
    shading: { phase_g: 0.3, gradient_shading: 0.6 },
    quality: defaultQuality(),
    clip: defaultClip(),
    algorithm: 'deferred',
  };
}

/** Number of labels above 0 in a label modality (from its window), or 0 when unknown or huge. */
/** A label modality's default curve: its label list's step function, else one step per integer. */
function labelDefault(m) {
  if (!m?.labels) return null;
  const list = defaultLabelPoints(m);
  if (list) return list;
  return labelCount(m) > 0 ? labelPoints(labelCount(m)) : null;
}

function labelCount(m) {
  const r = m.range;
  if (!Array.isArray(r)) return 0;
  const n = Math.round(r[1] - r[0]);
  return n >= 1 && n <= 256 ? n : 0;
}

/** Transfer functions for a volume's modalities: kept where `prev` has one, else a preset. */
export function tfsForModalities(modalities, prev = {}, suggested = {}) {
  const out = {};
  modalities.forEach((m, i) => {
    const name = typeof m === 'string' ? m : m.name;
    if (prev[name]) {
      out[name] = { points: withEndPoints(prev[name].points), visible: prev[name].visible !== false };
      if (Number.isFinite(prev[name].opacity) && prev[name].opacity !== 1) out[name].opacity = prev[name].opacity;
    }
    else if (suggested[name]?.points) {
      const pts = withEndPoints(suggested[name].points);
      // The server names invisible modalities (label volumes) with zero opacity: start them
      // hidden, with a curve that shows something when they are turned on.
      if (pts.every((p) => p[4] === 0)) out[name] = { points: labelDefault(m) || presetPoints(DEFAULT_PRESETS[i % DEFAULT_PRESETS.length]), visible: false };
      else out[name] = { points: pts, visible: true };
    }
    else if (labelDefault(m)) out[name] = { points: labelDefault(m), visible: true };
    else out[name] = { points: presetPoints(DEFAULT_PRESETS[i % DEFAULT_PRESETS.length]), visible: true };
  });
  return out;
}

function cleanLight(l, i) {
  const d = defaultLight(i);
  const type = l?.type === 'point' ? 'point' : 'directional';
  return {
    type,
    azimuth_deg: wrapDeg(finite(l?.azimuth_deg, d.azimuth_deg)),
    elevation_deg: clamp(finite(l?.elevation_deg, d.elevation_deg), -90, 90),
    distance: clamp(finite(l?.distance, d.distance), 0.05, 1000),
    color: color3(l?.color, d.color),
    intensity: clamp(finite(l?.intensity, d.intensity), 0, 1000),
  };
}

const r4 = (x) => Math.round(x * 1e4) / 1e4;
const r4v = (v) => v.map(r4);

/**
 * The scene JSON for the server. Hidden modalities are sent with zero opacity (explicit,
 * so a partial-scene merge on the server cannot keep an old visible curve). `opts.pan`
 * says whether the server takes `camera.target`; without it the pan offset is left out.
 */
export function buildScene(state, opts = {}) {
  const c = state.camera;
  const camera = {
    azimuth_deg: r4(c.azimuth_deg),
    elevation_deg: r4(c.elevation_deg),
    distance: r4(c.distance),
    fov_y_deg: r4(c.fov_y_deg),
  };
  if (opts.pan !== false && isPanned(c)) camera.target = r4v(c.target);
  const lights = state.lights.map((l) => {
    const o = {
      type: l.type,
      azimuth_deg: r4(l.azimuth_deg),
      elevation_deg: r4(l.elevation_deg),
      color: r4v(l.color),
      intensity: r4(l.intensity),
    };
    if (l.type === 'point') o.distance = r4(l.distance);
    return o;
  });
  const transfer_functions = {};
  for (const [name, tf] of Object.entries(state.tfs)) {
    const k = Number.isFinite(tf.opacity) ? tf.opacity : 1;
    transfer_functions[name] = { points: tf.visible === false ? hiddenPoints() : roundPoints(k === 1 ? tf.points : scaleOpacity(tf.points, k)) };
  }
  // `opts.qualityKeys`: the quality fields the server's scene has (a server refuses unknown
  // fields); without it, all of them.
  const q = state.quality;
  const quality = {};
  for (const k of ['step_voxels', 'layers', 'entry_points', 'light_oversampling']) {
    if (!opts.qualityKeys || opts.qualityKeys.has(k)) quality[k] = typeof q[k] === 'number' ? r4(q[k]) : q[k];
  }
  const scene = {
    camera,
    lights,
    transfer_functions,
    ambient: r4(state.ambient),
    background: r4v(state.background),
    shading: { phase_g: r4(state.shading.phase_g), gradient_shading: r4(state.shading.gradient_shading) },
    quality,
    // Whole (a merge patch replaces arrays, so planes go as one), or null: no clipping.
    clip: clipPatch(state.clip),
  };
  // No modalities known yet (metadata still loading): leave the transfer functions to the
  // server's defaults, since an empty map would make every modality invisible.
  if (Object.keys(transfer_functions).length === 0) delete scene.transfer_functions;
  return scene;
}

/**
 * Applies a scene JSON (from a file, the URL or the server's defaults) to a state: every
 * field is checked and clamped, missing fields keep the state's values. Returns a new state.
 * Throws an Error with a readable message when `scene` is not a scene at all. A `clip` the
 * server would refuse (clip.js `validateClip`) is skipped, the state's clip kept, and
 * `warnings` (an array, optional) receives `{field, message}` saying why.
 */
export function applyScene(state, scene, warnings = []) {
  if (!scene || typeof scene !== 'object' || Array.isArray(scene)) throw new Error('a scene must be a JSON object');
  const s = structuredClone(state);
  if (scene.camera && typeof scene.camera === 'object') {
    const c = scene.camera;
    s.camera = {
      azimuth_deg: wrapDeg(finite(c.azimuth_deg, s.camera.azimuth_deg)),
      elevation_deg: clamp(finite(c.elevation_deg, s.camera.elevation_deg), -LIMITS.elevation, LIMITS.elevation),
      distance: clamp(finite(c.distance, s.camera.distance), LIMITS.minDistance, LIMITS.maxDistance),
      fov_y_deg: clamp(finite(c.fov_y_deg, s.camera.fov_y_deg), 0, 120),
      target:
        Array.isArray(c.target) && c.target.length === 3 && c.target.every((x) => Number.isFinite(+x))
          ? c.target.map(Number)
          : [0, 0, 0],
    };
  }
  if (Array.isArray(scene.lights)) s.lights = scene.lights.slice(0, 16).map(cleanLight);
  if (scene.transfer_functions && typeof scene.transfer_functions === 'object') {
    for (const [name, tf] of Object.entries(scene.transfer_functions)) {
      const pts = normalizePoints(tf?.points);
      if (pts.length === 0) continue;
      const visible = tf.visible !== undefined ? Boolean(tf.visible) : !pts.every((p) => p[4] === 0);
      s.tfs[name] = { points: withEndPoints(pts), visible };
    }
  }
  if (scene.ambient !== undefined) s.ambient = clamp(finite(scene.ambient, s.ambient), 0, 10);
  if (scene.background !== undefined) s.background = color3(scene.background, s.background);
  if (scene.shading && typeof scene.shading === 'object') {
    s.shading = {
      phase_g: clamp(finite(scene.shading.phase_g, s.shading.phase_g), -0.99, 0.99),
      gradient_shading: clamp(finite(scene.shading.gradient_shading, s.shading.gradient_shading), 0, 1),
    };
  }
  if (scene.quality && typeof scene.quality === 'object') {
    const q = scene.quality;
    s.quality = {
      step_voxels: clamp(finite(q.step_voxels, s.quality.step_voxels), 0.05, 4),
      layers: LAYER_CHOICES.includes(+q.layers) ? +q.layers : s.quality.layers,
      entry_points: ENTRY_POINT_MODES.includes(q.entry_points) ? q.entry_points : s.quality.entry_points,
      light_oversampling: OVERSAMPLING_CHOICES.includes(+q.light_oversampling) ? +q.light_oversampling : s.quality.light_oversampling,
    };
  }
  if (!s.clip) s.clip = defaultClip();
  if (scene.clip !== undefined) {
    const r = readClip(scene.clip);
    if (r.error) warnings.push(r.error);
    else s.clip = r.clip;
  }
  return s;
}

// ---- URL hash --------------------------------------------------------------------------
// "#v=<volume>&a=<algorithm>&s=<base64url(JSON scene, with hidden TFs' real points)>&h=<hidden>
//  &o=<modality:opacity,...>" (o: the opacity sliders not at 1; the scene has the unscaled curves)

function toBase64Url(text) {
  const bytes = new TextEncoder().encode(text);
  let bin = '';
  for (const b of bytes) bin += String.fromCharCode(b);
  return btoa(bin).replace(/\+/g, '-').replace(/\//g, '_').replace(/=+$/, '');
}

function fromBase64Url(s) {
  const b64 = s.replace(/-/g, '+').replace(/_/g, '/') + '==='.slice((s.length + 3) % 4);
  const bin = atob(b64);
  const bytes = Uint8Array.from(bin, (c) => c.charCodeAt(0));
  return new TextDecoder().decode(bytes);
}

/** The URL hash (without '#') for a volume id and a state. */
export function encodeHash(volume, state) {
  const shown = { ...state, tfs: Object.fromEntries(Object.entries(state.tfs).map(([k, v]) => [k, { ...v, visible: true, opacity: 1 }])) };
  const opacity = Object.entries(state.tfs)
    .filter(([, v]) => Number.isFinite(v.opacity) && v.opacity !== 1)
    .map(([k, v]) => `${k}:${r4(v.opacity)}`);
  const scene = buildScene(shown, { pan: true });
  if (scene.clip === null) delete scene.clip;
  const hidden = Object.entries(state.tfs)
    .filter(([, v]) => v.visible === false)
    .map(([k]) => k);
  const p = new URLSearchParams();
  if (volume) p.set('v', volume);
  p.set('a', state.algorithm);
  p.set('s', toBase64Url(JSON.stringify(scene)));
  if (hidden.length) p.set('h', hidden.join(','));
  if (opacity.length) p.set('o', opacity.join(','));
  return p.toString();
}

/**
 * Parses a URL hash: {volume, algorithm, scene, hidden} with any part null when missing or
 * unreadable. Never throws.
 */
export function decodeHash(hash) {
  const out = { volume: null, algorithm: null, scene: null, hidden: [], opacity: {} };
  const p = new URLSearchParams(String(hash || '').replace(/^#/, ''));
  if (p.get('v')) out.volume = p.get('v');
  if (ALGORITHMS.includes(p.get('a'))) out.algorithm = p.get('a');
  if (p.get('h')) out.hidden = p.get('h').split(',').filter(Boolean);
  for (const item of (p.get('o') || '').split(',')) {
    const i = item.lastIndexOf(':');
    const k = i > 0 ? +item.slice(i + 1) : NaN;
    if (Number.isFinite(k) && k >= 0 && k <= 1) out.opacity[item.slice(0, i)] = k;
  }
  const s = p.get('s');
  if (s) {
    try {
      const scene = JSON.parse(fromBase64Url(s));
      if (scene && typeof scene === 'object' && !Array.isArray(scene)) out.scene = scene;
    } catch {
      // A damaged link: ignore the scene, keep the rest.
    }
  }
  return out;
}

/**
 * What a change of the URL hash (the user edited or pasted a link) asks for, given the hash
 * the page wrote itself last (`written`, which is no change) and the open volume:
 * null (nothing), {open: volume, decoded} (another volume, then its state from the link), or
 * {apply: decoded} (the link's state on the open volume).
 */
export function hashChange(hash, written, volumeId) {
  const h = String(hash || '').replace(/^#/, '');
  if (h === written) return null;
  const decoded = decodeHash(h);
  if (decoded.volume && decoded.volume !== volumeId) return { open: decoded.volume, decoded };
  return { apply: decoded };
}

/**
 * Splits a scene's transfer functions into those of modalities the volume has and the rest:
 * {scene (a copy without the unknown ones), unknown: [names]}. A server refuses a scene that
 * names a modality the volume lacks, and every later full scene with it, so such names are
 * dropped before anything is sent; when none is left the scene loses `transfer_functions`.
 * `names` null or empty: nothing is known yet, all kept.
 */
export function splitModalities(scene, names) {
  const tfs = scene?.transfer_functions;
  if (!names || !names.length || !tfs || typeof tfs !== 'object' || Array.isArray(tfs)) return { scene, unknown: [] };
  const known = new Set(names);
  const unknown = Object.keys(tfs).filter((n) => !known.has(n));
  if (!unknown.length) return { scene, unknown };
  const kept = Object.fromEntries(Object.entries(tfs).filter(([n]) => known.has(n)));
  // None left: the scene says nothing about this volume's modalities (rather than "all of
  // them invisible", which is what an empty map would mean).
  const { transfer_functions: _dropped, ...rest } = scene;
  return { scene: Object.keys(kept).length ? { ...rest, transfer_functions: kept } : rest, unknown };
}

/**
 * A state restored from a decoded hash on top of `base`. Transfer functions of modalities
 * `base` does not have (a link made for another volume, or an old damaged one) are ignored;
 * a clip the server would refuse is skipped (`warnings` receives why).
 */
export function stateFromHash(base, decoded, warnings = []) {
  let s = structuredClone(base);
  if (decoded.scene) {
    // A link's scene without a clip clips nothing (encodeHash leaves an empty clip out).
    if (!('clip' in decoded.scene)) s.clip = defaultClip();
    s = applyScene(s, splitModalities(decoded.scene, Object.keys(base.tfs)).scene, warnings);
  }
  if (decoded.algorithm) s.algorithm = decoded.algorithm;
  for (const name of decoded.hidden) if (s.tfs[name]) s.tfs[name].visible = false;
  for (const [name, k] of Object.entries(decoded.opacity || {})) if (s.tfs[name]) s.tfs[name].opacity = k;
  return s;
}

// ---- export / import -------------------------------------------------------------------

/**
 * The exported document: exactly a scene, so that `mmvi render --scene` and
 * `POST /api/render` take it as is (the server refuses unknown fields). Hidden modalities
 * are left out, which the scene defines as invisible.
 */
export function exportDocument(state) {
  const scene = buildScene(state, { pan: true });
  for (const [name, tf] of Object.entries(state.tfs)) if (tf.visible === false) delete scene.transfer_functions[name];
  // No clipping: no clip field (the scene's own way of saying it; docs/scene.md).
  if (scene.clip === null) delete scene.clip;
  return scene;
}

/**
 * Reads an imported scene into a state. Throws a readable Error when it is not a scene.
 * Transfer functions of modalities the state has no editor for (`state.tfs`, the volume's
 * modalities) are skipped: `skipped` (an array, optional) receives their names. A `clip` the
 * server would refuse is skipped too (the state's clip stays): `warnings` receives
 * `{field, message}`. Nothing skipped is ever sent or written into the link.
 */
export function importDocument(state, doc, skipped = [], warnings = []) {
  if (!doc || typeof doc !== 'object' || Array.isArray(doc)) throw new Error('the file is not a scene (expected a JSON object)');
  const known = ['camera', 'lights', 'transfer_functions', 'ambient', 'background', 'shading', 'quality', 'clip'];
  if (!known.some((k) => k in doc)) throw new Error('the file has none of the scene fields (camera, lights, transfer_functions, …)');
  const split = splitModalities(doc, Object.keys(state.tfs));
  skipped.push(...split.unknown);
  doc = split.scene;
  const s = applyScene(state, doc, warnings);
  // As on the server: a scene without a clip clips nothing.
  if (!('clip' in doc)) s.clip = defaultClip();
  if (doc.transfer_functions && typeof doc.transfer_functions === 'object') {
    // As on the server: a modality the scene does not name is invisible.
    for (const name of Object.keys(s.tfs)) if (!(name in doc.transfer_functions)) s.tfs[name].visible = false;
  }
  return s;
}

export function downloadJson(filename, obj) {
  const blob = new Blob([JSON.stringify(obj, null, 2) + '\n'], { type: 'application/json' });
  downloadBlob(filename, blob);
}

export function downloadBlob(filename, blob) {
  const url = URL.createObjectURL(blob);
  const a = document.createElement('a');
  a.href = url;
  a.download = filename;
  document.body.appendChild(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10_000);
}

export async function readJsonFile(file) {
  const text = await file.text();
  try {
    return JSON.parse(text);
  } catch (e) {
    throw new Error(`${file.name} is not valid JSON: ${e.message}`);
  }
}
