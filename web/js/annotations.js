// What is drawn over the view and into screenshots so that an image says how it is oriented
// and how large things are: an orientation marker (L/R/A/P/S/I), a scale bar and a colour
// legend of the visible modalities' transfer functions.
//
// The world is RAS+ (docs/architecture.md): +x towards the subject's right, +y anterior,
// +z superior; the camera's right and up axes come from its azimuth and elevation
// (orbit.js `cameraBasis`). Distances in the scene are in bounding-sphere radii (half the
// world box's diagonal), so millimetres per pixel are `worldPerPixel · radius`.
//
// The maths is pure; the drawing functions take a 2D context and touch no DOM, so node
// imports this module.

import { cameraBasis, worldPerPixel } from './orbit.js';
import { evaluate, linearToSrgb } from './tf.js';

/** Letters of the positive and negative ends of the world axes x, y, z (RAS+). */
export const AXIS_LETTERS = [
  ['R', 'L'],
  ['A', 'P'],
  ['S', 'I'],
];

/** A component counts in a direction's letters from this share of the largest one. */
const SECONDARY = 0.5;

/**
 * The anatomical letters of a world direction: its dominant axis first, then any other axis
 * at least half as strong ("RA" for a direction between right and anterior). Components
 * below 0.2 never count, so a view straight along an axis gets one letter.
 */
export function directionLetters(v) {
  const comps = v
    .map((c, axis) => ({ axis, c, a: Math.abs(c) }))
    .filter((x) => x.a >= 0.2)
    .sort((p, q) => (Math.abs(q.a - p.a) > 1e-9 ? q.a - p.a : p.axis - q.axis));
  if (!comps.length) return '';
  const top = comps[0].a;
  return comps
    .filter((x) => x.a >= top * SECONDARY)
    .map((x) => AXIS_LETTERS[x.axis][x.c > 0 ? 0 : 1])
    .join('');
}

/**
 * The letters at the view's edges: `right` is where the camera's right axis points, `top`
 * its up axis, `left`/`bottom` the opposites; `toward` is what the camera looks from (the
 * side of the subject facing the viewer).
 */
export function orientationLetters(cam) {
  const { forward, right, up } = cameraBasis(cam);
  const neg = (v) => v.map((x) => -x);
  return {
    right: directionLetters(right),
    left: directionLetters(neg(right)),
    top: directionLetters(up),
    bottom: directionLetters(neg(up)),
    toward: directionLetters(neg(forward)),
  };
}

/**
 * The world axes as seen in the view, for the small axis triad: for each axis its positive
 * letter, its screen direction (x right, y down, unit length for an axis in the image plane,
 * shorter when it points at or away from the viewer) and whether it points towards the
 * viewer. Sorted back to front, so that drawing in order puts the nearest on top.
 */
export function axisTriad(cam) {
  const { forward, right, up } = cameraBasis(cam);
  return [0, 1, 2]
    .map((axis) => ({
      axis,
      letter: AXIS_LETTERS[axis][0],
      x: right[axis],
      y: -up[axis],
      towardViewer: forward[axis] < 0,
      depth: forward[axis],
    }))
    .sort((a, b) => b.depth - a.depth);
}

/** Half the diagonal of the world box, in world units (mm): the scene's unit of distance. */
export function boundingRadius(volume) {
  const lo = volume?.bounds?.min;
  const hi = volume?.bounds?.max;
  if (Array.isArray(lo) && Array.isArray(hi) && lo.length === 3 && hi.length === 3) {
    const r = Math.hypot(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]) / 2;
    if (r > 0 && Number.isFinite(r)) return r;
  }
  const d = volume?.dims;
  const s = volume?.spacing || [1, 1, 1];
  if (Array.isArray(d) && d.length === 3) {
    const r = Math.hypot(d[0] * s[0], d[1] * s[1], d[2] * s[2]) / 2;
    if (r > 0 && Number.isFinite(r)) return r;
  }
  return null;
}

/** Millimetres (world units) per image pixel at the camera's target, for an image `heightPx` high. */
export function mmPerPixel(cam, heightPx, radius) {
  if (!(radius > 0)) return null;
  return worldPerPixel(cam, heightPx) * radius;
}

/**
 * The scale bar: the longest "nice" length (1, 2 or 5 × 10^k mm) that is at most `maxPx`
 * pixels long at `mmPerPx`, as {mm, px, text}; null without a scale.
 */
export function scaleBar(mmPerPx, maxPx = 120) {
  if (!(mmPerPx > 0) || !Number.isFinite(mmPerPx) || !(maxPx > 0)) return null;
  const maxMm = mmPerPx * maxPx;
  let k = 10 ** Math.floor(Math.log10(maxMm));
  let mm = k;
  for (const f of [5, 2, 1]) {
    if (f * k <= maxMm * (1 + 1e-9)) {
      mm = f * k;
      break;
    }
  }
  // Rounding noise: 0.30000000000000004 -> 0.3.
  mm = +mm.toPrecision(6);
  return { mm, px: mm / mmPerPx, text: lengthText(mm) };
}

/** "5 mm", "2 cm", "0.5 mm", "20 µm", "1 m". */
export function lengthText(mm) {
  if (mm >= 1000) return `${+(mm / 1000).toPrecision(6)} m`;
  if (mm >= 10) return `${+(mm / 10).toPrecision(6)} cm`;
  if (mm >= 0.1) return `${+mm.toPrecision(6)} mm`;
  return `${+(mm * 1000).toPrecision(6)} µm`;
}

/**
 * The legend's entries: every visible modality with some opacity, in the volume's order:
 * {name, points (the curve, opacity factor applied), low, high (real values of normalized
 * 0 and 1, or null), unit, labels}.
 */
export function legendEntries(state, volume) {
  const out = [];
  for (const m of volume?.modalities || []) {
    const tf = state.tfs?.[m.name];
    if (!tf || tf.visible === false) continue;
    const k = Number.isFinite(tf.opacity) ? tf.opacity : 1;
    if (!(k > 0) || !tf.points?.some((p) => p[4] > 0)) continue;
    const r = Array.isArray(m.range) ? m.range : null;
    out.push({ name: m.name, points: tf.points.map((p) => [p[0], p[1], p[2], p[3], p[4] * k]), low: r ? r[0] : null, high: r ? r[1] : null, unit: m.unit || '', labels: Boolean(m.labels) });
  }
  return out;
}

const srgb = (rgb, a = 1) => {
  const [r, g, b] = rgb.map((c) => Math.round(linearToSrgb(Math.min(1, Math.max(0, c))) * 255));
  return `rgba(${r},${g},${b},${a})`;
};

const num = (x) => (Math.abs(x) >= 100 || Number.isInteger(x) ? String(Math.round(x)) : x.toPrecision(3));

/**
 * Draws the orientation marker, the scale bar and the legend into `ctx` over an image of
 * `width` × `height` pixels; `ui` is the size of one CSS pixel in image pixels (the device
 * pixel ratio on screen, more for a screenshot larger than the view). `opts.show`: which of
 * `orientation`, `scale`, `legend` to draw (all by default). Returns what it drew:
 * {letters, bar, legend: [names]} (null for a part not drawn).
 */
export function drawAnnotations(ctx, width, height, state, volume, ui = 1, opts = {}) {
  const show = { orientation: true, scale: true, legend: true, ...(opts.show || {}) };
  const drawn = { letters: null, bar: null, legend: null };
  const cam = state.camera;
  const font = (px, bold = false) => `${bold ? 'bold ' : ''}${Math.round(px * ui)}px system-ui, sans-serif`;
  const pad = 10 * ui;
  ctx.save();
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  ctx.lineJoin = 'round';
  const outlined = (text, x, y, fill = '#f2f5f9') => {
    ctx.lineWidth = 3 * ui;
    ctx.strokeStyle = 'rgba(8,10,14,0.85)';
    ctx.strokeText(text, x, y);
    ctx.fillStyle = fill;
    ctx.fillText(text, x, y);
  };

  if (show.orientation) {
    const o = orientationLetters(cam);
    drawn.letters = o;
    ctx.font = font(13, true);
    ctx.textBaseline = 'middle';
    ctx.textAlign = 'center';
    outlined(o.top, width / 2, pad + 7 * ui);
    outlined(o.bottom, width / 2, height - pad - 7 * ui);
    ctx.textAlign = 'left';
    outlined(o.left, pad, height / 2);
    ctx.textAlign = 'right';
    outlined(o.right, width - pad, height / 2);
    // The axis triad in the lower left corner.
    const R = 22 * ui;
    const cx = pad + R + 6 * ui;
    const cy = height - pad - R - 22 * ui;
    const colours = ['#ff6b6b', '#6bdc7b', '#6ba8ff'];
    ctx.textAlign = 'center';
    ctx.font = font(11, true);
    for (const a of axisTriad(cam)) {
      const ex = cx + a.x * R;
      const ey = cy + a.y * R;
      ctx.strokeStyle = 'rgba(8,10,14,0.8)';
      ctx.lineWidth = 4 * ui;
      ctx.beginPath();
      ctx.moveTo(cx, cy);
      ctx.lineTo(ex, ey);
      ctx.stroke();
      ctx.strokeStyle = colours[a.axis];
      ctx.globalAlpha = a.towardViewer ? 1 : 0.6;
      ctx.lineWidth = 2 * ui;
      ctx.stroke();
      ctx.globalAlpha = 1;
      const l = Math.hypot(a.x, a.y);
      const k = l > 1e-3 ? (R + 8 * ui) / (l * R) : 0;
      outlined(a.letter, cx + a.x * R * Math.max(1, k * l), cy + a.y * R * Math.max(1, k * l), colours[a.axis]);
    }
  }

  if (show.scale) {
    const bar = scaleBar(mmPerPixel(cam, height, boundingRadius(volume)), Math.min(140 * ui, width * 0.3));
    drawn.bar = bar;
    if (bar) {
      const x1 = width - pad;
      const x0 = x1 - bar.px;
      const y = height - pad - 4 * ui;
      ctx.strokeStyle = 'rgba(8,10,14,0.85)';
      ctx.lineWidth = 5 * ui;
      ctx.beginPath();
      ctx.moveTo(x0, y - 5 * ui);
      ctx.lineTo(x0, y);
      ctx.lineTo(x1, y);
      ctx.lineTo(x1, y - 5 * ui);
      ctx.stroke();
      ctx.strokeStyle = '#f2f5f9';
      ctx.lineWidth = 2 * ui;
      ctx.stroke();
      ctx.font = font(12);
      ctx.textAlign = 'center';
      ctx.textBaseline = 'bottom';
      outlined(bar.text, (x0 + x1) / 2, y - 7 * ui);
    }
  }

  if (show.legend) {
    const entries = legendEntries(state, volume);
    drawn.legend = [];
    const barW = Math.min(120 * ui, width * 0.3);
    const barH = 8 * ui;
    const rowH = 32 * ui;
    let y = pad + 24 * ui;
    const x1 = width - pad;
    const x0 = x1 - barW;
    for (const e of entries) {
      if (y + rowH > height * 0.6) break;
      drawn.legend.push(e.name);
      ctx.font = font(12, true);
      ctx.textAlign = 'right';
      ctx.textBaseline = 'bottom';
      outlined(e.name, x1, y);
      // The curve's colour with its opacity, over a checker-free dark strip.
      ctx.fillStyle = 'rgba(8,10,14,0.85)';
      ctx.fillRect(x0 - ui, y + 2 * ui, barW + 2 * ui, barH + 2 * ui);
      const n = Math.max(2, Math.round(barW));
      const maxA = Math.max(1e-6, ...e.points.map((p) => p[4]));
      for (let i = 0; i < n; i++) {
        const c = evaluate(e.points, i / (n - 1));
        // Opacity shown relative to the curve's peak, so that thin curves stay readable.
        ctx.fillStyle = srgb(c, 0.15 + 0.85 * Math.sqrt(c[3] / maxA));
        ctx.fillRect(x0 + (i / n) * barW, y + 3 * ui, barW / n + 0.5, barH);
      }
      if (e.low !== null && e.high !== null && !e.labels) {
        ctx.font = font(10);
        ctx.textBaseline = 'top';
        ctx.textAlign = 'left';
        outlined(num(e.low), x0, y + barH + 5 * ui);
        ctx.textAlign = 'right';
        outlined(`${num(e.high)}${e.unit ? ` ${e.unit}` : ''}`, x1, y + barH + 5 * ui);
      }
      y += rowH + 10 * ui;
    }
  }
  ctx.restore();
  return drawn;
}
