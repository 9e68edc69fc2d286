// The top bar's buttons, the panel and slice-view toggles, export/import of scenes, and the
// keyboard shortcuts.

import { $, app } from './app.js';
import { drawViewAnnotations, setCamera } from './frame-view.js';
import { undoKey } from './history.js';
import { orbit, zoom } from './orbit.js';
import { addLight, clipSkipped, setAlgorithm, syncPanels } from './panels.js';
import { resetScene, resetTfs, resetView } from './resets.js';
import { downloadJson, exportDocument, importDocument, readJsonFile } from './scene.js';
import { screenshot } from './screenshot.js';
import { copyLink } from './share-link.js';
import { SlicePanes } from './slice-panes.js';
import { icon, toast } from './ui.js';
import { changed, redo, undo } from './undo.js';

export function togglePanel(open) {
  const closed = open === undefined ? !document.body.classList.contains('panel-closed') : !open;
  document.body.classList.toggle('panel-closed', closed);
  $('btn-panel').setAttribute('aria-expanded', String(!closed));
  $('btn-panel').setAttribute('aria-pressed', String(!closed));
  app.clipHandles?.draw();
}

/** Shows or hides the slice views (V, the Slices button); `open` undefined toggles. */
export function toggleSlices(open) {
  const box = $('slices');
  const show = open === undefined ? box.hidden : open;
  box.hidden = !show;
  $('btn-slices').setAttribute('aria-expanded', String(show));
  $('btn-slices').setAttribute('aria-pressed', String(show));
  app.slices?.setOpen(show);
}

function toggleCheck(id) {
  const box = $(id);
  box.checked = !box.checked;
  box.dispatchEvent(new Event('change'));
}

export function initButtons() {
  for (const b of document.querySelectorAll('[data-icon]')) b.prepend(icon(b.dataset.icon, b.classList.contains('btn') ? 14 : 18));
  $('btn-reset').addEventListener('click', resetView);
  $('btn-reset-tf').addEventListener('click', resetTfs);
  $('btn-reset-scene').addEventListener('click', resetScene);
  $('btn-undo').addEventListener('click', undo);
  $('btn-redo').addEventListener('click', redo);
  $('btn-screenshot').addEventListener('click', screenshot);
  $('btn-help').addEventListener('click', () => $('help-dialog').showModal());
  $('btn-panel').addEventListener('click', () => togglePanel());
  $('btn-slices').addEventListener('click', () => toggleSlices());
  $('btn-share').addEventListener('click', copyLink);
  $('btn-export').addEventListener('click', () => downloadJson(`mmvi-${app.volumeId || 'scene'}-scene.json`, exportDocument(app.state)));
  $('btn-import').addEventListener('click', () => $('import-file').click());
  $('import-file').addEventListener('change', async (e) => {
    const file = e.target.files[0];
    e.target.value = '';
    if (!file) return;
    try {
      const skipped = [];
      const warnings = [];
      app.state = importDocument(app.state, await readJsonFile(file), skipped, warnings);
      syncPanels();
      changed({ camera: true, lights: true });
      if (clipSkipped(warnings, file.name)) {
        // said; the modalities skipped, if any, are in the next message
        if (skipped.length) toast(`${file.name}: no transfer function for ${skipped.map((n) => `“${n}”`).join(', ')} (${app.volumeId} has no such modality).`, { kind: 'warn', title: 'Imported in part', key: 'import', timeoutMs: 9000 });
      } else if (skipped.length) {
        const have = Object.keys(app.state.tfs).join(', ') || 'none';
        const list = skipped.map((n) => `“${n}”`).join(', ');
        toast(`${file.name} loaded without the transfer function${skipped.length > 1 ? 's' : ''} of ${list}: ${app.volumeId} has no such modality (it has ${have}).`, { kind: 'warn', title: 'Imported in part', key: 'import', timeoutMs: 9000 });
      } else toast(`${file.name} loaded.`, { kind: 'ok', key: 'import', timeoutMs: 3000 });
    } catch (err) {
      toast(err.message, { kind: 'error', title: 'Import failed', key: 'import' });
    }
  });
  $('show-stats').addEventListener('change', (e) => ($('stats').hidden = !e.target.checked));
  $('show-annotations').addEventListener('change', (e) => {
    app.annotations = e.target.checked;
    drawViewAnnotations();
  });
  $('btn-lights-renderer').addEventListener('click', (e) => setAlgorithm(e.currentTarget.dataset.algorithm));
  // The view alone at first (statistics with I or the checkbox); phones also start with the
  // controls one tap away.
  const phone = matchMedia('(max-width: 760px)').matches;
  togglePanel(!phone);
  // The slice views beside the 3D view: on by default on desktops, off on phones.
  app.slices = new SlicePanes($('slices'), { send: (m) => app.conn?.send(m) ?? false });
  app.toggleSlices = toggleSlices;
  toggleSlices(!phone);
}

/** Whether a key press belongs to a text field (which has its own undo). */
const typing = (t) => t.closest?.('dialog') || (t.tagName === 'INPUT' && !['range', 'checkbox', 'radio', 'color', 'button'].includes(t.type)) || t.tagName === 'TEXTAREA';

/** The keyboard shortcuts (the help dialog lists them). */
export function initKeyboard() {
  document.addEventListener('keydown', (e) => {
    const t = e.target;
    if ((e.ctrlKey || e.metaKey) && !e.altKey && !typing(t)) {
      const action = undoKey(e);
      if (action) {
        if (action === 'redo') redo();
        else undo();
        e.preventDefault();
      }
      return;
    }
    if (e.ctrlKey || e.metaKey || e.altKey) return;
    if (t.closest?.('dialog') || ['INPUT', 'SELECT', 'TEXTAREA'].includes(t.tagName) || t.classList?.contains('tf-canvas')) return;
    const step = e.shiftKey ? 15 : 5;
    const cam = app.state.camera;
    const keys = {
      ArrowLeft: () => setCamera(orbit(cam, -step, 0, 1)),
      ArrowRight: () => setCamera(orbit(cam, step, 0, 1)),
      ArrowUp: () => setCamera(orbit(cam, 0, -step, 1)),
      ArrowDown: () => setCamera(orbit(cam, 0, step, 1)),
      '+': () => setCamera(zoom(cam, 0.9)),
      '=': () => setCamera(zoom(cam, 0.9)),
      '-': () => setCamera(zoom(cam, 1 / 0.9)),
      _: () => setCamera(zoom(cam, 1 / 0.9)),
      r: resetView,
      s: screenshot,
      a: addLight,
      l: () => toggleCheck('show-lights'),
      c: () => toggleCheck('show-clip-box'),
      i: () => toggleCheck('show-stats'),
      o: () => toggleCheck('show-annotations'),
      p: () => togglePanel(),
      v: () => toggleSlices(),
      h: () => $('help-dialog').showModal(),
      '?': () => $('help-dialog').showModal(),
      1: () => setAlgorithm('deferred'),
      2: () => setAlgorithm('standard'),
      3: () => setAlgorithm('reference'),
    };
    const f = keys[e.key.length === 1 ? e.key.toLowerCase() : e.key] || keys[e.key];
    if (f) {
      f();
      e.preventDefault();
    }
  });
}
