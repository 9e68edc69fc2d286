// The Clipping card: the crop box (a min and a max per axis, in % of the volume's box, with a
// slider and a typed value each), up to 4 clip planes (an axis preset or the view's
// direction, an offset slider, flip, remove), "add plane", "reset clipping" and "show box".
// The state and its rules live in clip.js; this file is the DOM.

import { addPlane, AXES, clipsNothing, defaultClip, describeClip, flipPlane, MAX_CLIP_PLANES, offsetRange, PLANE_PRESETS, presetOf, presetSide, removePlane, setBoxBound, updatePlane, viewNormal } from './clip.js';
import { el, icon } from './ui.js';

const pct = (f) => Math.round(f * 1000) / 10; // a fraction as % with one decimal

const TIPS = {
  box: (axis, side) => {
    const a = AXES[axis];
    const end = side === 0 ? `the ${a.low} end` : `the ${a.high} end`;
    return `Crop box along ${a.name} (${a.low} → ${a.high}): how far ${end} of the box is cut back, in % of the volume's size along ${a.name} (0 % is the ${a.low} edge, 100 % the ${a.high} edge). Type a value or drag; the handles in the view do the same.`;
  },
  preset: 'Which way the plane faces. The side it faces is cut away: "+x (cuts R)" removes the part on the subject’s right. “Face the camera” turns it towards you, so you look at the cut.',
  offset: 'Where the plane is: 0 goes through the centre of the box; moving it slides the plane along the way it faces (negative cuts more, positive less).',
  flip: 'Keep the other side of this plane',
  remove: 'Remove this plane',
};

export class ClipPanel {
  /**
   * @param root the card's body (the box rows, the plane list and the buttons are built in it)
   * @param get () => the state (its `clip` and `camera` are read)
   * @param onChange (clip, {interactive}) => void: a slider being moved is interactive; a
   *   typed value, a button or a preset is not (its own undo step)
   * @param extent () => the volume box's extent (mm), for planes facing the camera
   */
  constructor({ boxRows, planeList, addButton, resetButton, summary }, { get, onChange, extent }) {
    this.get = get;
    this.onChange = onChange;
    this.extent = extent;
    this.planeList = planeList;
    this.addButton = addButton;
    this.summary = summary;
    this.boxInputs = [];
    for (let axis = 0; axis < 3; axis++) for (let side = 0; side < 2; side++) boxRows.append(this._boxRow(axis, side));
    addButton.addEventListener('click', () => this.add());
    resetButton.addEventListener('click', () => this.reset());
    this.render();
  }

  get clip() {
    return this.get().clip || defaultClip();
  }

  _set(clip, interactive = false) {
    this.onChange(clip, { interactive });
  }

  add() {
    const next = addPlane(this.clip, this.get().camera, this.extent());
    if (!next) return false;
    this._set(next);
    this.render();
    return true;
  }

  reset() {
    this._set(defaultClip());
    this.render();
  }

  _boxRow(axis, side) {
    const a = AXES[axis];
    const name = `${a.name} ${side === 0 ? 'min' : 'max'} (${side === 0 ? a.low : a.high})`;
    const range = el('input', { type: 'range', min: 0, max: 100, step: 0.5, 'aria-label': `Crop box ${name}, %` });
    const num = el('input', { type: 'number', class: 'num', min: 0, max: 100, step: 'any', inputmode: 'decimal', 'aria-label': `Crop box ${name} in %`, dataset: { clip: `${a.name}${side ? 'max' : 'min'}` } });
    const apply = (v, interactive) => {
      const next = setBoxBound(this.clip, axis, side, v / 100);
      this._set(next, interactive);
      this.sync();
      num.value = String(pct(next.box[side][axis])); // the value kept (clamped), even while typing
    };
    range.addEventListener('input', () => apply(+range.value, true));
    range.addEventListener('change', () => apply(+range.value, false));
    num.addEventListener('change', () => {
      if (num.value.trim() === '' || !Number.isFinite(+num.value)) return this.sync();
      apply(+num.value, false);
    });
    this.boxInputs.push({ axis, side, range, num });
    const label = el('span', { class: 'label has-tip', title: TIPS.box(axis, side) }, name);
    return el('div', { class: 'row clip-row' }, label, range, num);
  }

  /** Rebuilds the plane list (after planes are added or removed, or the state is restored). */
  render() {
    const planes = this.clip.planes;
    this.planeList.replaceChildren(...planes.map((_, i) => this._planeCard(i)));
    this.sync();
  }

  /** Puts the state's clip into the controls (rebuilding the plane list when its length changed). */
  sync() {
    const clip = this.clip;
    if (this.planeList.children.length !== clip.planes.length) {
      this.render();
      return;
    }
    for (const { axis, side, range, num } of this.boxInputs) {
      const v = pct(clip.box[side][axis]);
      range.value = String(v);
      if (document.activeElement !== num) num.value = String(v);
    }
    for (const card of this.planeList.children) card.sync?.();
    this.addButton.disabled = clip.planes.length >= MAX_CLIP_PLANES;
    this.addButton.title = this.addButton.disabled
      ? `At most ${MAX_CLIP_PLANES} planes`
      : 'Add a clip plane through the centre, facing the camera, so that it cuts away the half nearer to you';
    if (this.summary) this.summary.textContent = clipsNothing(clip) ? '' : describeClip(clip);
  }

  _planeCard(i) {
    const plane = () => this.clip.planes[i];
    const n = i + 1;
    const preset = el(
      'select',
      { class: 'plane-preset', 'aria-label': `Direction of plane ${n}`, title: TIPS.preset },
      PLANE_PRESETS.map((p) => el('option', { value: p.id }, `${p.id} (cuts ${presetSide(p.id)})`)),
      el('option', { value: 'view' }, 'face the camera'),
      el('option', { value: 'custom', disabled: true }, 'oblique'),
    );
    preset.addEventListener('change', () => {
      const normal = preset.value === 'view' ? viewNormal(this.get().camera, this.extent()) : PLANE_PRESETS.find((p) => p.id === preset.value)?.normal;
      if (!normal) return;
      this._set(updatePlane(this.clip, i, { normal }));
      this.sync();
    });
    const flip = el('button', { class: 'btn', type: 'button', title: TIPS.flip, 'aria-label': `Flip plane ${n}`, onclick: () => (this._set(flipPlane(this.clip, i)), this.sync()) }, 'Flip');
    const remove = el('button', { class: 'icon-btn small', type: 'button', title: TIPS.remove, 'aria-label': `Remove plane ${n}`, onclick: () => (this._set(removePlane(this.clip, i)), this.render()) }, icon('trash', 14));
    const out = el('output', { class: 'value' });
    const offset = el('input', { type: 'range', step: 0.005, 'aria-label': `Offset of plane ${n}` });
    const apply = (interactive) => {
      this._set(updatePlane(this.clip, i, { offset: +offset.value }), interactive);
      out.textContent = fmt(+offset.value);
    };
    offset.addEventListener('input', () => apply(true));
    offset.addEventListener('change', () => apply(false));
    const fmt = (d) => `${d > 0 ? '+' : ''}${d.toFixed(2)}`;
    const card = el(
      'div',
      { class: 'plane-card', dataset: { index: i } },
      el('div', { class: 'plane-head' }, el('span', { class: 'plane-title' }, `Plane ${n}`), preset, flip, remove),
      el('div', { class: 'row' }, el('span', { class: 'label has-tip', title: TIPS.offset }, 'Offset'), offset, out),
    );
    card.sync = () => {
      const q = plane();
      if (!q) return;
      const id = presetOf(q.normal);
      preset.value = id || 'custom';
      const custom = preset.querySelector('option[value="custom"]');
      custom.textContent = id ? 'oblique' : `oblique (${q.normal.map((c) => c.toFixed(2)).join(', ')})`;
      const r = Math.max(0.5, Math.ceil(offsetRange(q.normal) * 100) / 100);
      offset.min = String(-r);
      offset.max = String(r);
      offset.value = String(q.offset);
      out.textContent = fmt(q.offset);
    };
    return card;
  }
}
