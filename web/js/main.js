// The viewer: wires the connection, the view, the panels and the URL together (web/README.md
// lists the modules).

import { $, app } from './app.js';
import { initButtons, initKeyboard } from './controls.js';
import { initFrameView, initOrbit } from './frame-view.js';
import { StatsOverlay } from './overlay.js';
import { buildPanels, initClip, initLights, initPanelEvents, syncPanels } from './panels.js';
import { connect, initSessionControls, installHooks, loadVolumeList, openVolume } from './session.js';
import { initShareLink } from './share-link.js';

installHooks();
initFrameView();
initShareLink();
initPanelEvents();
initLights();
initClip();
initOrbit(); // after the crop box's handles, which take a press on a handle first
initSessionControls();
initKeyboard();

// ---- start -------------------------------------------------------------------------------------
buildPanels();
initButtons();
syncPanels();
new StatsOverlay($('stats'), app.stats).start();
connect();
(async () => {
  const wanted = app.pendingHash?.volume || new URLSearchParams(location.search).get('volume');
  await loadVolumeList();
  const ids = app.volumes.map((v) => v.id);
  const id = wanted || (ids.includes('demo') ? 'demo' : ids[0]) || 'demo';
  openVolume(id);
})();
