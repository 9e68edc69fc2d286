// One transfer-function editor per modality: the opacity curve over the modality's
// histogram (linear or log), draggable control points, a colour strip with colour stops,
// colour maps, tissue presets (whole curves: CT bone, lung, …), a visibility toggle, a solo
// button and an opacity slider (a factor on the whole curve's opacity).
//
// Mouse/touch: drag a point to move it (value across, opacity up); press on empty space to
// add a point on the curve at that value (then drag it to set its opacity); double-click or right-click a point to remove it; click a colour stop
// (the markers under the curve) to pick its colour. Keyboard (canvas focused): arrows move
// the selected point, Delete removes it, ] / [ (or Page Down / Page Up) select the next /
// previous point, Home / End the first / last. Tab always moves on to the next control, so
// the canvas never holds the focus.

import {
  alphaToAxis,
  applyColormap,
  axisToAlpha,
  clamp01,
  evaluate,
  hexToLinear,
  histogramHeights,
  hitTest,
  hitTestValue,
  insertPoint,
  linearToHex,
  linearToSrgb,
  movePoint,
  PRESET_NAMES,
  presetsFor,
  presetTF,
  removePoint,
  sample,
  setPointColor,
} from './tf.js';
import { labelReadout } from './labels.js';
import { el, fitCanvas, icon } from './ui.js';

const PAD_X = 7;
/** Pointer travel before a pressed point starts to move. */
const DRAG_SLOP_PX = 4;
const PAD_TOP = 8;
const PAD_BOTTOM = 6;
const GRID_ALPHAS = [0.01, 0.05, 0.1, 0.25, 0.5, 1];
const LABELLED_ALPHAS = new Set([0.01, 0.1, 0.5]);

const css = (rgb, a = 1) => {
  const [r, g, b] = rgb.map((c) => Math.round(linearToSrgb(c) * 255));
  return `rgba(${r},${g},${b},${a})`;
};

export class TFEditor {
  /**
   * @param modality {name, range, unit, histogram, labels}
   * @param tf {points, visible}
   * @param onChange (tf, {interactive}) => void
   * @param options {logScale: () => boolean, onSolo: (name) => void}
   */
  constructor(modality, tf, onChange, options = {}) {
    this.modality = modality;
    this.points = tf.points.map((p) => p.slice());
    this.visible = tf.visible !== false;
    this.opacity = Number.isFinite(tf.opacity) ? tf.opacity : 1;
    this.onSolo = options.onSolo || null;
    this.onChange = onChange;
    this.logScale = options.logScale || (() => false);
    this.selected = -1;
    this.hover = -1;
    this.drag = null;
    this.heights = null;
    this._build();
  }

  _build() {
    const m = this.modality;
    this.visibleBox = el('input', {
      type: 'checkbox',
      class: 'eye-toggle',
      checked: this.visible,
      title: `Show ${m.name}`,
      'aria-label': `Show ${m.name}`,
      onchange: () => {
        this.visible = this.visibleBox.checked;
        this.root.classList.toggle('hidden-modality', !this.visible);
        this._emit(false);
      },
    });
    // Labels are categories: no colour maps for them.
    this.preset = m.labels
      ? null
      : el(
          'select',
          { class: 'preset', title: 'Colour map', 'aria-label': `Colour map for ${m.name}` },
          el('option', { value: '' }, 'Colour map…'),
          PRESET_NAMES.map((n) => el('option', { value: n }, n)),
        );
    this.preset?.addEventListener('change', () => {
      if (!this.preset.value) return;
      this.points = applyColormap(this.points, this.preset.value);
      this.preset.value = '';
      this.selected = -1;
      this.draw();
      this._emit(false);
    });
    const presets = presetsFor(m);
    this.tissue = presets.length
      ? el(
          'select',
          { class: 'preset tissue-preset', title: 'Preset: a whole curve (colour and opacity) for a tissue or channel', 'aria-label': `Preset for ${m.name}` },
          el('option', { value: '' }, 'Preset…'),
          presets.map((n) => el('option', { value: n }, n)),
        )
      : null;
    this.tissue?.addEventListener('change', () => {
      const pts = presetTF(this.tissue.value, m);
      this.tissue.value = '';
      if (!pts) return;
      this.points = pts;
      this.selected = -1;
      if (!this.visible) {
        this.visible = true;
        this.visibleBox.checked = true;
        this.root.classList.remove('hidden-modality');
      }
      this.draw();
      this._emit(false);
    });
    this.soloBtn = el(
      'button',
      { class: 'icon-btn small solo-btn', type: 'button', title: `Solo: show only ${m.name} (again: show the others as before)`, 'aria-label': `Solo ${m.name}`, 'aria-pressed': 'false', onclick: () => this.onSolo?.(m.name) },
      'S',
    );
    this.opacityOut = el('output', { class: 'value' }, pct(this.opacity));
    this.opacityInput = el('input', { type: 'range', min: 0, max: 1, step: 0.01, value: this.opacity, class: 'opacity-slider', 'aria-label': `Opacity of ${m.name}`, title: 'Opacity: scales the whole curve' });
    this.opacityInput.addEventListener('input', () => {
      this.opacity = +this.opacityInput.value;
      this.opacityOut.textContent = pct(this.opacity);
      this._emit(true);
    });
    this.opacityInput.addEventListener('change', () => this._emit(false));
    const range = m.range ? `${fmt(m.range[0])} – ${fmt(m.range[1])}${m.unit ? ' ' + m.unit : ''}` : '';
    this.canvas = el('canvas', {
      class: 'tf-canvas',
      tabindex: 0,
      role: 'application',
      'aria-label': `Opacity curve of ${m.name}: drag points, click to add one on the curve, double-click to remove; keys: ] and [ select a point, arrows move it, Delete removes it`,
    });
    this.strip = el('canvas', { class: 'tf-strip', title: 'Colour stops: click one to change its colour' });
    this.colorInput = el('input', { type: 'color', class: 'offscreen', tabindex: -1, 'aria-hidden': 'true' });
    this.readout = el('div', { class: 'tf-readout' }, '\u00a0');
    this.removeBtn = el(
      'button',
      { class: 'icon-btn small', title: 'Remove the selected point (Delete)', 'aria-label': 'Remove point', disabled: true, onclick: () => this._remove(this.selected) },
      icon('trash', 14),
    );
    this.root = el(
      'div',
      { class: 'tf-editor' + (this.visible ? '' : ' hidden-modality'), dataset: { modality: m.name } },
      el(
        'div',
        { class: 'tf-head' },
        this.visibleBox,
        el('span', { class: 'tf-name', title: m.name }, m.name),
        m.labels ? el('span', { class: 'badge' }, 'labels') : null,
        el('span', { class: 'tf-range' }, range),
        this.soloBtn,
      ),
      el('div', { class: 'tf-tools' }, this.tissue, this.preset, el('label', { class: 'tf-opacity' }, el('span', { class: 'label' }, 'Opacity'), this.opacityInput, this.opacityOut)),
      this.canvas,
      this.strip,
      el('div', { class: 'tf-foot' }, this.readout, this.removeBtn),
      this.colorInput,
    );
    this._bind();
  }

  /** Replaces the points (e.g. from an imported scene) without emitting a change. */
  setTF(tf) {
    this.points = tf.points.map((p) => p.slice());
    this.visible = tf.visible !== false;
    this.opacity = Number.isFinite(tf.opacity) ? tf.opacity : 1;
    this.opacityInput.value = this.opacity;
    this.opacityOut.textContent = pct(this.opacity);
    this.visibleBox.checked = this.visible;
    this.root.classList.toggle('hidden-modality', !this.visible);
    if (this.selected >= this.points.length) this.selected = -1;
    this.draw();
  }

  tf() {
    const out = { points: this.points.map((p) => p.slice()), visible: this.visible };
    if (this.opacity !== 1) out.opacity = this.opacity;
    return out;
  }

  /** Shows whether this modality is soloed. */
  setSolo(on) {
    this.soloBtn.setAttribute('aria-pressed', String(Boolean(on)));
    this.soloBtn.classList.toggle('on', Boolean(on));
  }

  _emit(interactive) {
    this.onChange(this.tf(), { interactive });
  }

  // ---- geometry ----
  _size() {
    return { w: this.canvas.clientWidth, h: this.canvas.clientHeight };
  }
  _x(v) {
    const { w } = this._size();
    return PAD_X + v * (w - 2 * PAD_X);
  }
  _y(a) {
    const { h } = this._size();
    return h - PAD_BOTTOM - alphaToAxis(a) * (h - PAD_TOP - PAD_BOTTOM);
  }
  _value(x) {
    const { w } = this._size();
    return clamp01((x - PAD_X) / Math.max(1, w - 2 * PAD_X));
  }
  _alpha(y) {
    const { h } = this._size();
    return axisToAlpha((h - PAD_BOTTOM - y) / Math.max(1, h - PAD_TOP - PAD_BOTTOM));
  }
  _toScreen = (p) => [this._x(p[0]), this._y(p[4])];

  /** Client (page) coordinates of point i, for tests and scripted use. */
  pointClientXY(i) {
    const r = this.canvas.getBoundingClientRect();
    const [x, y] = this._toScreen(this.points[i]);
    return { x: r.left + x, y: r.top + y };
  }

  _local(e, target = this.canvas) {
    const r = target.getBoundingClientRect();
    return { x: e.clientX - r.left, y: e.clientY - r.top };
  }

  // ---- interaction ----
  _bind() {
    const c = this.canvas;
    c.addEventListener('pointerdown', (e) => {
      if (e.button === 2) return;
      const p = this._local(e);
      let i = hitTest(this.points, p.x, p.y, this._toScreen, e.pointerType === 'touch' ? 16 : 9);
      if (i < 0) {
        // A new point on the curve at the pressed value, with the curve's opacity there (not
        // the press height: a stray click must not make an opaque blob); dragging it then
        // sets its opacity.
        const r = insertPoint(this.points, this._value(p.x));
        this.points = r.points;
        i = r.index;
        this._emit(true);
      }
      this.selected = i;
      // The point follows the pointer only once it has moved a few pixels: a click does not
      // move it.
      this.drag = { id: e.pointerId, index: i, x: p.x, y: p.y, moved: false };
      c.setPointerCapture(e.pointerId);
      c.focus({ preventScroll: true });
      this.draw();
      e.preventDefault();
    });
    c.addEventListener('pointermove', (e) => {
      const p = this._local(e);
      if (this.drag && this.drag.id === e.pointerId) {
        if (!this.drag.moved && Math.hypot(p.x - this.drag.x, p.y - this.drag.y) < DRAG_SLOP_PX) return;
        this.drag.moved = true;
        this.points = movePoint(this.points, this.drag.index, this._value(p.x), this._alpha(p.y));
        this.draw();
        this._emit(true);
      } else {
        const h = hitTest(this.points, p.x, p.y, this._toScreen, 9);
        if (h !== this.hover) {
          this.hover = h;
          c.style.cursor = h >= 0 ? 'grab' : 'crosshair';
          this.draw();
        }
      }
    });
    const end = (e) => {
      if (!this.drag || this.drag.id !== e.pointerId) return;
      this.drag = null;
      this._emit(false);
    };
    c.addEventListener('pointerup', end);
    c.addEventListener('pointercancel', end);
    c.addEventListener('pointerleave', () => {
      if (this.hover >= 0 && !this.drag) {
        this.hover = -1;
        this.draw();
      }
    });
    c.addEventListener('dblclick', (e) => {
      const p = this._local(e);
      const i = hitTest(this.points, p.x, p.y, this._toScreen, 10);
      if (i >= 0) this._remove(i);
    });
    c.addEventListener('contextmenu', (e) => {
      e.preventDefault();
      const p = this._local(e);
      const i = hitTest(this.points, p.x, p.y, this._toScreen, 10);
      if (i >= 0) this._remove(i);
    });
    c.addEventListener('keydown', (e) => this._key(e));

    this.strip.addEventListener('click', (e) => {
      const p = this._local(e, this.strip);
      let i = hitTestValue(this.points, p.x, (v) => this._x(v), e.pointerType === 'touch' ? 14 : 8);
      if (i < 0) {
        // A new colour stop: a point with the curve's opacity there.
        const r = insertPoint(this.points, this._value(p.x));
        this.points = r.points;
        i = r.index;
        this._emit(false);
      }
      this.selected = i;
      this.draw();
      this.colorInput.value = linearToHex(this.points[i].slice(1, 4));
      this.colorInput.click();
    });
    this.colorInput.addEventListener('input', () => {
      if (this.selected < 0) return;
      this.points = setPointColor(this.points, this.selected, hexToLinear(this.colorInput.value));
      this.draw();
      this._emit(true);
    });
    this.colorInput.addEventListener('change', () => this._emit(false));

    new ResizeObserver(() => this.draw()).observe(this.canvas);
  }

  _key(e) {
    const n = this.points.length;
    const pick = { ']': 1, PageDown: 1, '[': -1, PageUp: -1 }[e.key];
    if ((pick || e.key === 'Home' || e.key === 'End') && n) {
      let next = e.key === 'Home' ? 0 : e.key === 'End' ? n - 1 : this.selected < 0 ? (pick > 0 ? 0 : n - 1) : this.selected + pick;
      next = Math.max(0, Math.min(n - 1, next));
      this.selected = next;
      this.draw();
      e.preventDefault();
      e.stopPropagation();
      return;
    }
    if (this.selected < 0) return;
    const p = this.points[this.selected];
    const step = e.shiftKey ? 0.05 : 0.01;
    let moved = null;
    if (e.key === 'ArrowLeft') moved = [p[0] - step, p[4]];
    if (e.key === 'ArrowRight') moved = [p[0] + step, p[4]];
    if (e.key === 'ArrowUp') moved = [p[0], axisToAlpha(alphaToAxis(p[4]) + step)];
    if (e.key === 'ArrowDown') moved = [p[0], axisToAlpha(Math.max(0, alphaToAxis(p[4]) - step))];
    if (moved) {
      this.points = movePoint(this.points, this.selected, moved[0], moved[1]);
      this.draw();
      this._emit(false);
      e.preventDefault();
      e.stopPropagation();
    } else if (e.key === 'Delete' || e.key === 'Backspace') {
      this._remove(this.selected);
      e.preventDefault();
      e.stopPropagation();
    }
  }

  _remove(i) {
    if (i <= 0 || i >= this.points.length - 1) return;
    this.points = removePoint(this.points, i);
    this.selected = -1;
    this.hover = -1;
    this.draw();
    this._emit(false);
  }

  // ---- drawing ----
  draw() {
    if (!this.canvas.isConnected) return;
    this._drawCurve();
    this._drawStrip();
    this._updateReadout();
  }

  _drawCurve() {
    const dpr = fitCanvas(this.canvas);
    const ctx = this.canvas.getContext('2d');
    const { w, h } = this._size();
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.clearRect(0, 0, w, h);
    ctx.fillStyle = '#0b0e13';
    ctx.fillRect(0, 0, w, h);

    const colours = sample(this.points, 128);
    const colourAt = (v) => {
      const i = Math.round(clamp01(v) * 127) * 4;
      return [colours[i], colours[i + 1], colours[i + 2]];
    };

    // Histogram, tinted by the colour it maps to.
    const counts = this.modality.histogram?.counts;
    if (counts && counts.length) {
      const hs = histogramHeights(counts, this.logScale());
      const x0 = this._x(0);
      const bw = (this._x(1) - x0) / hs.length;
      const top = PAD_TOP;
      const span = h - PAD_TOP - PAD_BOTTOM;
      for (let i = 0; i < hs.length; i++) {
        if (hs[i] <= 0) continue;
        const v = (i + 0.5) / hs.length;
        const bh = hs[i] * span;
        ctx.fillStyle = css(mix(colourAt(v), [0.35, 0.35, 0.35], 0.5), 0.55);
        ctx.fillRect(x0 + i * bw, top + span - bh, Math.max(1, bw - (bw > 3 ? 0.5 : 0)), bh);
      }
    } else {
      ctx.fillStyle = '#3a4250';
      ctx.font = '11px system-ui, sans-serif';
      ctx.fillText('no histogram', PAD_X + 4, h - PAD_BOTTOM - 6);
    }

    // Opacity grid.
    ctx.font = '9px system-ui, sans-serif';
    ctx.textAlign = 'left';
    for (const a of GRID_ALPHAS) {
      const y = Math.round(this._y(a)) + 0.5;
      ctx.strokeStyle = 'rgba(255,255,255,0.07)';
      ctx.lineWidth = 1;
      ctx.beginPath();
      ctx.moveTo(PAD_X, y);
      ctx.lineTo(w - PAD_X, y);
      ctx.stroke();
      if (LABELLED_ALPHAS.has(a)) {
        ctx.fillStyle = 'rgba(200,210,225,0.5)';
        ctx.fillText(String(a), PAD_X + 2, y - 2);
      }
    }
    ctx.textAlign = 'left';

    // Area under the curve, coloured by the transfer function.
    const grad = ctx.createLinearGradient(this._x(0), 0, this._x(1), 0);
    for (let i = 0; i <= 16; i++) grad.addColorStop(i / 16, css(colourAt(i / 16), 0.35));
    const path = this._curvePath();
    ctx.beginPath();
    ctx.moveTo(this._x(0), this._y(0));
    for (const [x, y] of path) ctx.lineTo(x, y);
    ctx.lineTo(this._x(1), this._y(0));
    ctx.closePath();
    ctx.fillStyle = grad;
    ctx.fill();

    // The curve itself.
    ctx.beginPath();
    path.forEach(([x, y], i) => (i ? ctx.lineTo(x, y) : ctx.moveTo(x, y)));
    ctx.strokeStyle = 'rgba(235,240,250,0.9)';
    ctx.lineWidth = 1.5;
    ctx.stroke();

    // Points.
    this.points.forEach((p, i) => {
      const [x, y] = this._toScreen(p);
      const sel = i === this.selected;
      const hov = i === this.hover;
      ctx.beginPath();
      ctx.arc(x, y, sel ? 6.5 : hov ? 6 : 5, 0, Math.PI * 2);
      ctx.fillStyle = css(p.slice(1, 4));
      ctx.fill();
      ctx.lineWidth = sel ? 2.5 : 1.5;
      ctx.strokeStyle = sel ? '#4da3ff' : '#e8edf5';
      ctx.stroke();
    });
  }

  /**
   * The opacity curve in pixels: piecewise linear in alpha, which the power axis bends, so
   * it is sampled, with every control point included exactly.
   */
  _curvePath() {
    const N = 96;
    const values = new Set(this.points.map((p) => p[0]));
    for (let i = 0; i <= N; i++) values.add(i / N);
    const out = [];
    for (const v of [...values].sort((a, b) => a - b)) {
      const at = this.points.filter((p) => p[0] === v);
      if (at.length) for (const p of at) out.push(this._toScreen(p));
      else out.push([this._x(v), this._y(evaluate(this.points, v)[3])]);
    }
    return out;
  }

  _drawStrip() {
    const dpr = fitCanvas(this.strip);
    const ctx = this.strip.getContext('2d');
    const w = this.strip.clientWidth;
    const h = this.strip.clientHeight;
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.clearRect(0, 0, w, h);
    const s = sample(this.points, 256);
    const x0 = this._x(0);
    const x1 = this._x(1);
    const bar = Math.max(6, h - 9);
    for (let i = 0; i < 256; i++) {
      ctx.fillStyle = css([s[i * 4], s[i * 4 + 1], s[i * 4 + 2]]);
      ctx.fillRect(x0 + ((x1 - x0) * i) / 256, 0, (x1 - x0) / 256 + 1, bar);
    }
    ctx.strokeStyle = 'rgba(255,255,255,0.15)';
    ctx.strokeRect(x0 + 0.5, 0.5, x1 - x0 - 1, bar - 1);
    // Colour stops: a small marker under each point.
    this.points.forEach((p, i) => {
      const x = this._x(p[0]);
      ctx.beginPath();
      ctx.moveTo(x, bar - 3);
      ctx.lineTo(x + 5, h - 0.5);
      ctx.lineTo(x - 5, h - 0.5);
      ctx.closePath();
      ctx.fillStyle = css(p.slice(1, 4));
      ctx.fill();
      ctx.lineWidth = i === this.selected ? 2 : 1;
      ctx.strokeStyle = i === this.selected ? '#4da3ff' : '#e8edf5';
      ctx.stroke();
    });
  }

  _updateReadout() {
    const i = this.selected >= 0 ? this.selected : this.hover;
    this.removeBtn.disabled = !(this.selected > 0 && this.selected < this.points.length - 1);
    if (i < 0 || !this.points[i]) {
      this.readout.textContent = 'Click: add a point on the curve · drag: move · double-click: remove';
      this.readout.classList.add('hint');
      return;
    }
    this.readout.classList.remove('hint');
    const p = this.points[i];
    const r = this.modality.range;
    const raw = r ? ` (${fmt(r[0] + p[0] * (r[1] - r[0]))}${this.modality.unit ? ' ' + this.modality.unit : ''})` : '';
    // A label modality (one whose labels are too many to list) reads as the nearest label, an integer, and its name.
    const value = this.modality.labels && labelReadout(p[0], this.modality) ? `label ${labelReadout(p[0], this.modality)}` : `value ${p[0].toFixed(3)}${raw}`;
    this.readout.textContent = `${value} · opacity ${p[4] < 0.1 ? p[4].toFixed(4) : p[4].toFixed(3)}`;
  }
}

const pct = (k) => `${Math.round(k * 100)} %`;

function mix(a, b, t) {
  return a.map((x, i) => x * (1 - t) + b[i] * t);
}

function fmt(x) {
  const a = Math.abs(x);
  if (a >= 1000 || Number.isInteger(x)) return String(Math.round(x));
  if (a >= 10) return x.toFixed(1);
  return x.toPrecision(3);
}
