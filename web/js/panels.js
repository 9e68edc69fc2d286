// The side panels: the Rendering and Scene cards' rows (quality, algorithm, camera, shading),
// the transfer-function editors and solo, the Lights card, the Clipping card and the crop
// box's handles, the volume picker, and `syncPanels`, which puts the state into every control.

import { $, app } from './app.js';
import { ClipHandles } from './clip-handles.js';
import { ClipPanel } from './clip-panel.js';
import { boxExtent } from './clip.js';
import { drawMarkers, viewport } from './frame-view.js';
import { isLabelList, LabelEditor } from './label-editor.js';
import { LightsPanel } from './lights.js';
import { ALGORITHMS, ENTRY_POINT_MODES, LAYER_CHOICES, OVERSAMPLING_CHOICES } from './scene.js';
import { SHOT_SIZES, shotSize } from './screenshot.js';
import { openVolume, sendResize } from './session.js';
import { TFEditor } from './tf-editor.js';
import { hexToLinear, linearToHex } from './tf.js';
import { el, rangeRow, selectRow, toast } from './ui.js';
import { changed } from './undo.js';

const ALGORITHM_NOTES = {
  deferred: 'Light-space deferred shading (the paper’s method): shadows from every light at interactive rates.',
  standard: 'Plain multimodal ray casting: no shadows, the fastest.',
  reference: 'Exact single scattering with a shadow ray per sample: ground truth, slow.',
};

export const rows = {};

/** Builds the Rendering and Scene cards' rows. */
export function buildPanels() {
  const q = $('quality-rows');
  rows.layers = selectRow({
    label: 'Layers',
    options: LAYER_CHOICES.map((n) => [n, `${n} visibility nodes`]),
    value: app.state.quality.layers,
    onchange: (v) => setQuality({ layers: +v }),
  });
  rows.step = rangeRow({
    label: 'Step size',
    min: 0.1,
    max: 2,
    step: 0.05,
    value: app.state.quality.step_voxels,
    format: (v) => `${v.toFixed(2)} vx`,
    oninput: (v) => setQuality({ step_voxels: v }),
  });
  rows.oversampling = selectRow({
    label: 'Light samples',
    options: OVERSAMPLING_CHOICES.map((n) => [n, `${n}× light resolution`]),
    value: app.state.quality.light_oversampling,
    onchange: (v) => setQuality({ light_oversampling: +v }),
  });
  rows.entry = selectRow({
    label: 'Light entry',
    options: ENTRY_POINT_MODES.map((m) => [m, m === 'exact' ? 'exact (no light leaks)' : 'paper (fastest)']),
    value: app.state.quality.entry_points,
    onchange: (v) => setQuality({ entry_points: v }),
  });
  rows.scale = rangeRow({
    id: 'res-scale',
    label: 'Resolution',
    min: 0.1,
    max: 1.5,
    step: 0.05,
    value: app.resolutionScale,
    format: (v) => `${Math.round(v * 100)} %`,
    oninput: (v, o) => {
      app.resolutionScale = v;
      if (!o.interactive) sendResize();
    },
  });
  rows.shot = selectRow({
    id: 'shot-size',
    label: 'Screenshot',
    options: SHOT_SIZES,
    value: app.shotSize,
    onchange: (v) => {
      app.shotSize = v;
      syncShotSize();
    },
  });
  q.append(rows.layers, el('p', { id: 'layers-note', class: 'note warn-note', role: 'status', hidden: true }), rows.step, rows.oversampling, rows.entry, rows.scale, rows.shot);
  addTip(rows.shot, TIPS.shot);
  addTip(rows.layers, TIPS.layers);
  addTip(rows.step, TIPS.step);
  addTip(rows.oversampling, TIPS.oversampling);
  addTip(rows.entry, TIPS.entry);

  const s = $('scene-rows');
  rows.fov = rangeRow({
    label: 'Field of view',
    min: 0,
    max: 70,
    step: 1,
    value: app.state.camera.fov_y_deg,
    format: (v) => (v === 0 ? 'ortho' : `${v}°`),
    oninput: (v) => {
      app.state.camera = { ...app.state.camera, fov_y_deg: v };
      changed({ camera: true });
    },
  });
  rows.ambient = rangeRow({
    label: 'Ambient',
    min: 0,
    max: 1,
    step: 0.01,
    value: app.state.ambient,
    format: (v) => v.toFixed(2),
    oninput: (v) => {
      app.state.ambient = v;
      changed();
    },
  });
  rows.phase = rangeRow({
    label: 'Phase g',
    min: -0.9,
    max: 0.9,
    step: 0.01,
    value: app.state.shading.phase_g,
    format: (v) => v.toFixed(2),
    oninput: (v) => {
      app.state.shading = { ...app.state.shading, phase_g: v };
      changed();
    },
  });
  rows.gradient = rangeRow({
    label: 'Gradient shading',
    min: 0,
    max: 1,
    step: 0.01,
    value: app.state.shading.gradient_shading,
    format: (v) => v.toFixed(2),
    oninput: (v) => {
      app.state.shading = { ...app.state.shading, gradient_shading: v };
      changed();
    },
  });
  const bg = el('input', { type: 'color', value: linearToHex(app.state.background), 'aria-label': 'Background colour' });
  bg.addEventListener('input', () => {
    app.state.background = hexToLinear(bg.value);
    changed();
  });
  rows.background = el('label', { class: 'row' }, el('span', { class: 'label' }, 'Background'), bg);
  rows.background.set = (c) => (bg.value = linearToHex(c));
  s.append(rows.fov, rows.ambient, rows.phase, rows.gradient, rows.background);
  addTip(rows.phase, TIPS.phase);
  addTip(rows.gradient, TIPS.gradient);
  addTip(rows.ambient, TIPS.ambient);

  for (const input of document.querySelectorAll('input[name="algorithm"]')) {
    input.addEventListener('change', () => setAlgorithm(input.value));
  }
}

/** "The server used 15 layers, not 31" under the layers row, while it does. */
export function showLayersLowered(low) {
  app.layersLowered = low;
  const note = $('layers-note');
  note.hidden = !low;
  if (low) note.textContent = `The server rendered with ${low.from} → ${low.to} layers: ${low.from} do not fit a frame of this size on its adapter.`;
}

/** Tooltips: what the renderer's jargon means. */
const TIPS = {
  layers: 'Visibility layers: how many depth nodes per pixel the deferred renderer keeps of what the camera sees. More resolve more overlapping structures; fewer need less GPU memory. The server lowers them where a frame would not fit its adapter.',
  step: 'Distance between samples along a ray, in voxels: smaller is finer and slower.',
  oversampling: 'Light samples: the resolution of each light’s image relative to the view. Higher gives sharper shadows and costs time.',
  entry: 'Light entry: where light rays start. exact: where they enter the volume, so every occluder casts its shadow (no light leaks). paper: at the nearest visible depth, as in the paper (fastest, light can leak past occluders in front).',
  phase: 'Phase g (Henyey–Greenstein): how light scatters. 0 evenly in all directions; towards +1 forward (bright when looking into a light); towards −1 back towards the light.',
  gradient: 'Gradient shading: how much the surface-like shading from the data’s gradient adds to the scattered light.',
  ambient: 'Ambient: light that reaches every sample, shadowed or not.',
  shot: 'Screenshot size: the server renders the current scene as a full-quality still at this size (the view’s size is its pixels, whatever the resolution setting above).',
};

function addTip(row, text) {
  const label = row.querySelector('.label');
  label.title = text;
  label.classList.add('has-tip');
  row.dataset.tip = text;
}

/** The screenshot button says the size it will save. */
export function syncShotSize() {
  const { w, h } = shotSize();
  $('btn-screenshot').title = `Screenshot: a full-quality PNG of ${w}×${h} (S)`;
  const opt = rows.shot?.input.querySelector('option[value="view"]');
  if (opt) opt.textContent = `the view’s size (${w} × ${h})`;
}

function setQuality(patch) {
  app.state.quality = { ...app.state.quality, ...patch };
  changed();
}

export function setAlgorithm(a) {
  if (!ALGORITHMS.includes(a)) return;
  if (app.volume?.algorithms && !app.volume.algorithms.includes(a)) {
    toast(`This server does not offer the ${a} renderer.`, { key: 'algorithm' });
    return;
  }
  app.state.algorithm = a;
  syncAlgorithm();
  changed();
}

function syncAlgorithm() {
  const a = app.state.algorithm;
  for (const input of document.querySelectorAll('input[name="algorithm"]')) {
    input.checked = input.value === a;
    input.disabled = Boolean(app.volume?.algorithms && !app.volume.algorithms.includes(input.value));
  }
  $('algorithm-note').textContent = ALGORITHM_NOTES[a] || '';
  // `standard` has no lights: say so where the lights are, with a way to a renderer that has.
  const offered = (x) => !app.volume?.algorithms || app.volume.algorithms.includes(x);
  const lit = offered('deferred') ? 'deferred' : offered('reference') ? 'reference' : null;
  $('lights-note').hidden = a !== 'standard';
  $('btn-lights-renderer').hidden = !lit;
  if (lit) $('btn-lights-renderer').textContent = `Use ${lit}`;
  $('btn-lights-renderer').dataset.algorithm = lit || '';
  const deferred = a === 'deferred';
  const known = app.caps.qualityKeys;
  for (const [r, key] of [[rows.layers, 'layers'], [rows.oversampling, 'light_oversampling'], [rows.entry, 'entry_points'], [rows.step, 'step_voxels']]) {
    const offered = !known || known.has(key);
    const used = offered && (key === 'step_voxels' || deferred);
    r.classList.toggle('disabled', !used);
    r.input.disabled = !used;
    const why = !offered ? 'This server’s renderer has no such setting' : used ? '' : 'Only the deferred renderer uses this';
    r.title = why;
    r.querySelector('.label').title = [r.dataset.tip, why].filter(Boolean).join('\n\n');
  }
}

/** Puts the state into every control (after a hash restore, an import, a new volume). */
export function syncPanels() {
  const s = app.state;
  rows.layers.set(s.quality.layers);
  rows.step.set(s.quality.step_voxels);
  rows.oversampling.set(s.quality.light_oversampling);
  rows.entry.set(s.quality.entry_points);
  rows.fov.set(s.camera.fov_y_deg);
  rows.ambient.set(s.ambient);
  rows.phase.set(s.shading.phase_g);
  rows.gradient.set(s.shading.gradient_shading);
  rows.background.set(s.background);
  syncAlgorithm();
  for (const [name, ed] of app.editors) if (s.tfs[name]) ed.setTF(s.tfs[name]);
  syncSolo();
  app.lights.render();
  $('btn-add-light').disabled = s.lights.length >= 8;
  syncShotSize();
  app.clipPanel.sync();
}

// ---- transfer functions ------------------------------------------------------------------------
export function buildEditors() {
  const list = $('tf-list');
  list.replaceChildren();
  app.editors.clear();
  const mods = app.volume?.modalities || [];
  if (!mods.length) {
    list.append(el('p', { class: 'empty' }, 'This volume reported no modalities.'));
    return;
  }
  for (const m of mods) {
    const tf = app.state.tfs[m.name];
    const Editor = isLabelList(m) ? LabelEditor : TFEditor;
    const ed = new Editor(
      m,
      tf,
      (next) => {
        app.state.tfs[m.name] = next;
        syncSolo();
        changed();
      },
      { logScale: () => $('tf-log').checked, onSolo: solo },
    );
    app.editors.set(m.name, ed);
    list.append(ed.root);
    ed.draw();
  }
}

/**
 * Solo: only `name` visible; the same button again brings back the visibility from before
 * (as does solo on another modality, which then soloes that one).
 */
function solo(name) {
  const tfs = app.state.tfs;
  if (app.solo?.name === name) {
    for (const [n, tf] of Object.entries(tfs)) tf.visible = app.solo.before[n] ?? tf.visible;
    app.solo = null;
  } else {
    const before = app.solo?.before ?? Object.fromEntries(Object.entries(tfs).map(([n, tf]) => [n, tf.visible !== false]));
    for (const [n, tf] of Object.entries(tfs)) tf.visible = n === name;
    app.solo = { name, before };
  }
  app.state = { ...app.state, tfs: structuredClone(tfs) };
  syncPanels();
  changed({ step: true });
}

/** The solo buttons' state: a solo holds while exactly its modality is visible. */
function syncSolo() {
  const visible = Object.entries(app.state.tfs).filter(([, tf]) => tf.visible !== false).map(([n]) => n);
  if (app.solo && !(visible.length === 1 && visible[0] === app.solo.name)) app.solo = null;
  for (const [n, ed] of app.editors) ed.setSolo(app.solo?.name === n);
}

// ---- lights ----------------------------------------------------------------------------------
/** The Lights card and "show lights". */
export function initLights() {
  app.lights = new LightsPanel(
    $('light-list'),
    () => app.state,
    (lights) => {
      app.state.lights = lights;
      $('btn-add-light').disabled = lights.length >= 8;
      changed({ lights: true });
    },
  );
  $('btn-add-light').addEventListener('click', () => addLight());
  $('show-lights').addEventListener('change', (e) => {
    app.showLights = e.target.checked;
    drawMarkers();
  });
}

export function addLight() {
  if (!app.lights.add()) toast('At most 8 lights.', { key: 'lights' });
}

// ---- clipping -------------------------------------------------------------------------------------
/** The Clipping card, and the crop box's handles over the view. */
export function initClip() {
  app.clipPanel = new ClipPanel(
    { boxRows: $('clip-box'), planeList: $('clip-planes'), addButton: $('btn-add-plane'), resetButton: $('btn-reset-clip'), summary: $('clip-summary') },
    {
      get: () => app.state,
      onChange: (clip, { interactive }) => {
        app.state.clip = clip;
        changed({ step: !interactive });
      },
      extent: () => boxExtent(app.volume),
    },
  );

  app.clipHandles = new ClipHandles(viewport, $('clip-overlay'), {
    get: () => ({ camera: app.state.camera, clip: app.state.clip, extent: boxExtent(app.volume) }),
    visible: () => Boolean(app.volume) && clipBoxVisible(),
    // One undo step per drag: the first move starts it, the others join it.
    onDrag: (box, { first, last }) => {
      if (last) return;
      app.state.clip = { ...app.state.clip, box };
      app.clipPanel.sync();
      changed({ step: first, merge: !first });
    },
  });
  $('card-clip').addEventListener('toggle', () => app.clipHandles.draw());
  $('show-clip-box').addEventListener('change', () => app.clipHandles.draw());
}

/** The crop box and its handles show while the Clipping card is open on screen, or with "show box". */
function clipBoxVisible() {
  if ($('show-clip-box').checked) return true;
  return $('card-clip').open && !document.body.classList.contains('panel-closed');
}

/** Says that a clip from a file or a link was skipped (the server would refuse it). */
export function clipSkipped(warnings, where) {
  if (!warnings.length) return false;
  const w = warnings[0];
  toast(`${where} has a clip the server would refuse (${w.field}: ${w.message}); it was skipped and the clipping stays as it was.`, { kind: 'warn', title: 'Clip skipped', key: 'clip-skipped', timeoutMs: 9000 });
  return true;
}

// ---- the volume picker -------------------------------------------------------------------------
export function renderVolumeSelect() {
  const select = $('volume-select');
  const list = [...app.volumes];
  if (app.volumeId && !list.some((v) => v.id === app.volumeId)) list.unshift({ id: app.volumeId, name: app.volumeId, modalities: [] });
  select.replaceChildren(
    ...list.map((v) =>
      el('option', { value: v.id, title: v.modalities.length ? `${v.name}: ${v.modalities.join(', ')}` : v.name }, v.name),
    ),
  );
  if (app.volumeId) select.value = app.volumeId;
  select.disabled = list.length < 2;
}

/** The panels' own events: the histograms' log scale, the volume picker. */
export function initPanelEvents() {
  $('tf-log').addEventListener('change', () => app.editors.forEach((e) => e.draw()));
  $('volume-select').addEventListener('change', (e) => {
    if (e.target.value && e.target.value !== app.volumeId) openVolume(e.target.value);
  });
}
