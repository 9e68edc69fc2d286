// The editor of a label modality: a list of its labels (value, name, colour, visible) with a
// toggle and a colour per label, "all" / "none", a filter for long lists, the modality's
// opacity slider, visibility and solo; no curve and no colour maps. The list is mapped onto
// the step transfer function the server understands (labels.js); it has the interface of
// TFEditor (root, draw, setTF, tf, setSolo), so the panel holds either.

import { labelCounts, labelsFromPoints, labelValues, pointsFromLabels, shownAlpha } from './labels.js';
import { hexToLinear, linearToHex } from './tf.js';
import { el } from './ui.js';

const pct = (x) => `${Math.round(x * 100)} %`;
/** A filter box from this many labels on. */
const FILTER_FROM = 12;

/** Whether a modality gets the label list (a label modality with a listable set of labels). */
export const isLabelList = (modality) => Boolean(modality?.labels && labelValues(modality));

export class LabelEditor {
  /**
   * @param modality {name, range, labels, labelNames, histogram}
   * @param tf {points, visible, opacity}
   * @param onChange (tf, {interactive}) => void
   * @param options {onSolo: (name) => void}
   */
  constructor(modality, tf, onChange, options = {}) {
    this.modality = modality;
    this.values = labelValues(modality) || [];
    this.counts = labelCounts(modality, this.values);
    this.onChange = onChange;
    this.onSolo = options.onSolo || null;
    this._read(tf);
    this._build();
  }

  _read(tf) {
    this.points = tf.points.map((p) => p.slice());
    this.list = labelsFromPoints(this.points, this.modality, this.values);
    this.visible = tf.visible !== false;
    this.opacity = Number.isFinite(tf.opacity) ? tf.opacity : 1;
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
    this.soloBtn = el(
      'button',
      { class: 'icon-btn small solo-btn', type: 'button', title: `Solo: show only ${m.name} (again: show the others as before)`, 'aria-label': `Solo ${m.name}`, 'aria-pressed': 'false', onclick: () => this.onSolo?.(m.name) },
      'S',
    );
    this.opacityOut = el('output', { class: 'value' }, pct(this.opacity));
    this.opacityInput = el('input', { type: 'range', min: 0, max: 1, step: 0.01, value: this.opacity, class: 'opacity-slider', 'aria-label': `Opacity of ${m.name}`, title: 'Opacity: scales every label' });
    this.opacityInput.addEventListener('input', () => {
      this.opacity = +this.opacityInput.value;
      this.opacityOut.textContent = pct(this.opacity);
      this._emit(true);
    });
    this.opacityInput.addEventListener('change', () => this._emit(false));
    const all = (on) => () => {
      const a = shownAlpha(this.list);
      for (const l of this.list) {
        if (on && !l.visible) l.alpha = l.alpha > 0 ? l.alpha : a;
        l.visible = on;
      }
      this._listChanged(false);
      this._renderRows();
    };
    this.filter =
      this.values.length >= FILTER_FROM
        ? el('input', { type: 'search', class: 'label-filter', placeholder: 'Filter labels', 'aria-label': `Filter the labels of ${m.name}`, oninput: () => this._applyFilter() })
        : null;
    this.rowsBox = el('ul', { class: 'label-list', 'aria-label': `Labels of ${m.name}` });
    this.root = el(
      'div',
      { class: 'tf-editor label-editor' + (this.visible ? '' : ' hidden-modality'), dataset: { modality: m.name } },
      el(
        'div',
        { class: 'tf-head' },
        this.visibleBox,
        el('span', { class: 'tf-name', title: m.name }, m.name),
        el('span', { class: 'badge' }, 'labels'),
        el('span', { class: 'tf-range' }, `${this.values.length} label${this.values.length === 1 ? '' : 's'}`),
        this.soloBtn,
      ),
      el(
        'div',
        { class: 'tf-tools' },
        el('button', { class: 'btn small-btn', type: 'button', onclick: all(true), title: 'Show every label' }, 'All'),
        el('button', { class: 'btn small-btn', type: 'button', onclick: all(false), title: 'Hide every label' }, 'None'),
        this.filter,
        el('label', { class: 'tf-opacity' }, el('span', { class: 'label' }, 'Opacity'), this.opacityInput, this.opacityOut),
      ),
      this.rowsBox,
    );
    this._renderRows();
  }

  _renderRows() {
    this.rowsBox.replaceChildren(
      ...this.list.map((l, i) => {
        const show = el('input', { type: 'checkbox', checked: l.visible, 'aria-label': `Show ${l.name} (${l.value})` });
        show.addEventListener('change', () => {
          l.visible = show.checked;
          if (l.visible && !(l.alpha > 0)) l.alpha = shownAlpha(this.list);
          row.classList.toggle('off', !l.visible);
          this._listChanged(false);
        });
        const colour = el('input', { type: 'color', class: 'swatch', value: linearToHex(l.color), 'aria-label': `Colour of ${l.name} (${l.value})` });
        colour.addEventListener('input', () => {
          l.color = hexToLinear(colour.value);
          this._listChanged(true);
        });
        colour.addEventListener('change', () => this._listChanged(false));
        const count = this.counts ? this.counts[i] : null;
        const row = el(
          'li',
          { class: 'label-row' + (l.visible ? '' : ' off'), dataset: { value: l.value }, title: count !== null ? `${l.name}: ${count} voxels` : l.name },
          el('label', { class: 'check label-toggle' }, show, el('span', { class: 'label-value' }, String(l.value)), el('span', { class: 'label-name' }, l.name)),
          colour,
        );
        return row;
      }),
    );
    this._applyFilter();
  }

  _applyFilter() {
    const q = this.filter?.value.trim().toLowerCase() || '';
    for (const row of this.rowsBox.children) {
      const l = this.list.find((x) => String(x.value) === row.dataset.value);
      row.hidden = Boolean(q) && !(`${l.value} ${l.name}`.toLowerCase().includes(q));
    }
  }

  _listChanged(interactive) {
    this.points = pointsFromLabels(this.list, this.modality);
    this._emit(interactive);
  }

  /** Replaces the labels (an undo, an import, a link) without emitting a change. */
  setTF(tf) {
    this._read(tf);
    this.opacityInput.value = this.opacity;
    this.opacityOut.textContent = pct(this.opacity);
    this.visibleBox.checked = this.visible;
    this.root.classList.toggle('hidden-modality', !this.visible);
    this._renderRows();
  }

  tf() {
    const out = { points: this.points.map((p) => p.slice()), visible: this.visible };
    if (this.opacity !== 1) out.opacity = this.opacity;
    return out;
  }

  setSolo(on) {
    this.soloBtn.setAttribute('aria-pressed', String(Boolean(on)));
    this.soloBtn.classList.toggle('on', Boolean(on));
  }

  draw() {
    // A list draws itself.
  }

  _emit(interactive) {
    this.onChange(this.tf(), { interactive });
  }
}
