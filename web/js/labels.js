// Label modalities (atlases, masks: `labels: true` in the volume's modality metadata) as a
// list of labels rather than a curve: value, name, colour, visible.
//
// The server knows only transfer-function points over the normalized value, so the list is
// mapped onto a step function: label k sits at v = (k − lo) / (hi − lo) (lo, hi: the
// modality's window, docs/scene.md "their value is label / max label" for lo = 0), and holds
// its colour and opacity from halfway to the label below to halfway to the label above. A
// hidden label has opacity 0 (its colour stays in the points, so it comes back in it). The
// scene, the link and the undo history keep the points; the list is read back from them.
//
// Names come from the modality's `label_names` (an object, label value → name) when the
// server sends it; otherwise "label N". The labels listed are the named ones (and 0 when the
// window holds it), or, without names, every integer of the window when there are at most
// MAX_LABELS of them.
//
// Pure and DOM-free (node imports it).

import { evaluate, hexToLinear, LABEL_COLORS } from './tf.js';

/** At most this many labels: 2 points per label boundary keep a scene within 256 points. */
export const MAX_LABELS = 127;
/** The opacity a label gets when it is shown again and no other label says otherwise. */
export const DEFAULT_LABEL_ALPHA = 0.1;

/** The modality's window [lo, hi] as integers, or null. */
function window(modality) {
  const r = modality?.range;
  if (!Array.isArray(r) || r.length !== 2 || !r.every(Number.isFinite)) return null;
  return [Math.round(r[0]), Math.round(r[1])];
}

/** The label names the server sent, as a Map from integer value to name. */
export function labelNames(modality) {
  const out = new Map();
  const n = modality?.labelNames;
  if (!n || typeof n !== 'object') return out;
  for (const [k, v] of Object.entries(n)) {
    const value = Number(k);
    if (Number.isInteger(value) && typeof v === 'string' && v.trim()) out.set(value, v.trim());
  }
  return out;
}

/** The label values to list (sorted integers), or null when the modality is no label list. */
export function labelValues(modality) {
  if (!modality?.labels) return null;
  const w = window(modality);
  const names = labelNames(modality);
  let values;
  if (names.size) {
    values = [...names.keys()];
    if (w) {
      values = values.filter((k) => k >= w[0] && k <= w[1]);
      if (w[0] <= 0 && w[1] >= 0) values.push(0);
    }
  } else {
    if (!w || w[1] <= w[0] || w[1] - w[0] + 1 > MAX_LABELS) return null;
    values = [];
    for (let k = w[0]; k <= w[1]; k++) values.push(k);
  }
  values = [...new Set(values)].sort((a, b) => a - b);
  return values.length && values.length <= MAX_LABELS ? values : null;
}

/** A label's name: the server's, else "label N". */
export function labelName(modality, value, names = labelNames(modality)) {
  return names.get(value) ?? `label ${value}`;
}

/** The normalized value of label `k` in the window [lo, hi]. */
export function labelToNormalized(k, modality) {
  const w = window(modality);
  if (!w || w[1] <= w[0]) return 0;
  return Math.min(1, Math.max(0, (k - w[0]) / (w[1] - w[0])));
}

/** The list read back from transfer-function points: [{value, name, color, alpha, visible}]. */
export function labelsFromPoints(points, modality, values = labelValues(modality)) {
  if (!values) return [];
  const names = labelNames(modality);
  return values.map((value) => {
    const c = evaluate(points, labelToNormalized(value, modality));
    return { value, name: labelName(modality, value, names), color: c.slice(0, 3), alpha: c[3], visible: c[3] > 0 };
  });
}

/**
 * The step transfer function of a list: each label's colour and opacity (0 when hidden) from
 * halfway to its lower neighbour to halfway to its upper one; below the first label the first
 * holds, above the last the last.
 */
export function pointsFromLabels(list, modality) {
  const sorted = [...list].sort((a, b) => a.value - b.value);
  if (!sorted.length) return [[0, 0, 0, 0, 0], [1, 0, 0, 0, 0]];
  const rgba = (l) => [...l.color, l.visible ? l.alpha : 0];
  const pts = [[0, ...rgba(sorted[0])]];
  for (let i = 0; i + 1 < sorted.length; i++) {
    const b = (labelToNormalized(sorted[i].value, modality) + labelToNormalized(sorted[i + 1].value, modality)) / 2;
    pts.push([b, ...rgba(sorted[i])], [b, ...rgba(sorted[i + 1])]);
  }
  pts.push([1, ...rgba(sorted.at(-1))]);
  return pts;
}

/** The opacity for a label shown again: the visible labels' largest, else the default. */
export function shownAlpha(list) {
  const a = Math.max(0, ...list.filter((l) => l.visible).map((l) => l.alpha));
  return a > 0 ? a : DEFAULT_LABEL_ALPHA;
}

/** Voxels of each label from the modality's histogram of normalized values (bins over [0, 1]). */
export function labelCounts(modality, values = labelValues(modality)) {
  const h = modality?.histogram;
  const counts = Array.isArray(h) ? h : h?.counts;
  const w = window(modality);
  if (!values || !w || !Array.isArray(counts) || !counts.length) return null;
  const n = counts.length;
  // More labels in the window than bins: a bin holds several of them.
  if (w[1] - w[0] + 1 > n) return null;
  return values.map((k) => counts[Math.min(n - 1, Math.floor(labelToNormalized(k, modality) * n))] ?? 0);
}

/** A readout of a normalized value of a label modality: the nearest label, an integer, and its name. */
export function labelReadout(v, modality) {
  const w = window(modality);
  if (!w) return null;
  const k = Math.round(w[0] + v * (w[1] - w[0]));
  return `${k} · ${labelName(modality, k)}`;
}

/**
 * The default step function of a label list: label 0 hidden, the others in LABEL_COLORS
 * order with DEFAULT_LABEL_ALPHA; null for a modality that is no label list.
 */
export function defaultLabelPoints(modality) {
  const values = labelValues(modality);
  if (!values) return null;
  let j = 0;
  const list = values.map((value) => {
    const colour = value === 0 ? [0, 0, 0] : hexToLinear(LABEL_COLORS[j++ % LABEL_COLORS.length]);
    return { value, color: colour, alpha: value === 0 ? 0 : DEFAULT_LABEL_ALPHA, visible: value !== 0 };
  });
  return pointsFromLabels(list, modality);
}
