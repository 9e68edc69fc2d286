// Every scene change ends in `changed` (it records the undo step, sends the scene, writes the
// link, redraws what follows), and undo/redo: the top bar's arrows and Ctrl+Z / Ctrl+Shift+Z
// / Ctrl+Y (controls.js, history.js `undoKey`) step through history.js's states.

import { $, app } from './app.js';
import { drawMarkers, drawViewAnnotations } from './frame-view.js';
import { syncPanels } from './panels.js';
import { scheduleSend } from './session.js';
import { scheduleHash } from './share-link.js';
import { toast } from './ui.js';

/**
 * Everything that changes the scene ends here. `record: false` for changes that are no step
 * of their own (an undo, a refused scene put back); `step: true` starts a new undo step even
 * right after another change; `merge: true` joins the step in progress (the moves of a drag).
 */
export function changed({ camera = false, lights = false, record = true, step = false, merge = false } = {}) {
  if (record) app.history.record(app.state, performance.now(), { step, merge });
  else app.history.replace(app.state);
  syncUndo();
  scheduleSend();
  scheduleHash();
  if (camera || lights) drawMarkers();
  else drawViewAnnotations(); // the legend follows the transfer functions
  if (camera) app.lights?.drawGizmos();
  app.clipHandles?.draw(); // the crop box follows the camera and the clip
}

export function syncUndo() {
  $('btn-undo').disabled = !app.history.canUndo;
  $('btn-redo').disabled = !app.history.canRedo;
}

function restore(state) {
  if (!state) return false;
  app.state = state;
  syncPanels();
  changed({ camera: true, lights: true, record: false });
  return true;
}

export function undo() {
  if (!restore(app.history.undo())) toast('Nothing to undo.', { key: 'undo', timeoutMs: 1500 });
}

export function redo() {
  if (!restore(app.history.redo())) toast('Nothing to redo.', { key: 'undo', timeoutMs: 1500 });
}
