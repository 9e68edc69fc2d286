// The URL hash, the view's share link: written (300 ms after a change) with the newest state
// the server accepted, read when the user changes it, and copied by the Share button.

import { app } from './app.js';
import { clipSkipped, syncPanels } from './panels.js';
import { encodeHash, hashChange, stateFromHash } from './scene.js';
import { openVolume } from './session.js';
import { toast } from './ui.js';
import { changed } from './undo.js';

let hashTimer = null;
export function scheduleHash() {
  clearTimeout(hashTimer);
  hashTimer = setTimeout(writeHash, 300);
}

/** The link holds the newest state the server accepted, never one it refused. */
export function writeHash() {
  if (!app.volumeId || !app.accepted) return;
  const h = encodeHash(app.volumeId, app.accepted);
  app.writtenHash = h;
  history.replaceState(null, '', `${location.pathname}${location.search}#${h}`);
}

/** A link pasted or edited in the address bar: another volume opens, else the view follows it. */
export function initShareLink() {
  window.addEventListener('hashchange', () => {
    const change = hashChange(location.hash, app.writtenHash, app.volumeId);
    if (!change) return;
    if (change.open) {
      app.pendingHash = change.decoded;
      openVolume(change.open);
      return;
    }
    const d = change.apply;
    const warnings = [];
    app.state = stateFromHash(app.state, d, warnings);
    clipSkipped(warnings, 'The link');
    syncPanels();
    changed({ camera: true, lights: true });
  });
}

/** The Share button: the link to this view onto the clipboard. */
export async function copyLink() {
  writeHash();
  try {
    await navigator.clipboard.writeText(location.href);
    toast('A link to this view is on the clipboard.', { kind: 'ok', key: 'share', timeoutMs: 3000 });
  } catch {
    toast('Copy the address bar: it holds this view.', { key: 'share' });
  }
}
