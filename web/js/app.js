// The viewer's state, shared by its modules, and the access token. `window.mmvi` is this
// object, for the browser tests and the console (web/README.md, "Test hooks"); session.js
// adds its functions.

import { History } from './history.js';
import { FrameStats } from './overlay.js';
import { decodeHash, defaultState } from './scene.js';
import { TokenStore } from './token.js';

export const $ = (id) => document.getElementById(id);

export const app = {
  state: defaultState(),
  volumeId: null,
  volume: null, // normalized metadata of the open volume
  volumes: [],
  // What the server's scene takes: learned from the full scene in `ready` (pan needs
  // camera.target; quality fields differ between renderers). null = not known, send all.
  caps: { pan: true, qualityKeys: null },
  conn: null,
  stats: new FrameStats(),
  history: new History(),
  editors: new Map(),
  solo: null, // {name, before: {modality: visible}} while one modality is soloed
  lights: null,
  showLights: false,
  // `?scale=0.25` starts with a lower resolution (slow servers, CPU renderers).
  resolutionScale: Math.min(1.5, Math.max(0.1, +new URLSearchParams(location.search).get('scale') || 1)),
  frameCount: 0,
  // The server numbers scene versions: hello is 1, then every scene and resize message it
  // accepts (frame header `scene_seq`). sentSeq is the version of the last one sent, so a
  // frame with scene_seq >= sentSeq shows everything sent so far.
  sentSeq: 0,
  errors: [], // error messages from the server, newest last (for the tests and the console)
  lastHeader: null,
  // Header of the frame the last screenshot saved (set before the download starts, so a test
  // that waits on the download event reads the frame it got, not the last one drawn).
  savedHeader: null,
  // The last screenshot saved: {via: 'render' | 'still', width, height, algorithm, renderMs}.
  savedShot: null,
  shotSize: 'view',
  lastFrameAt: 0,
  // The frames drawn, newest last (at most FRAME_LOG, frame-log.js): {t, frame, still, refining, scene_seq,
  // level, width, height, hash}, for the tests and for poking around from the console.
  frameLog: [],
  hasFrame: false,
  // State of each scene version sent and not yet shown (scene_seq -> state), and the newest
  // state a frame has shown (what the server accepted; the URL holds it).
  sentStates: new Map(),
  accepted: null,
  pendingHash: decodeHash(location.hash),
  firstReady: true,
  still: null,
  writtenHash: null,
  // Which annotations are drawn over the view and into screenshots (the checkbox: all or none).
  annotations: true,
};
window.mmvi = app; // for the browser tests and for poking around from the console

/** The access token of this page (token.js). */
export const tokens = new TokenStore({
  query: new URLSearchParams(location.search).get('token'),
  session: () => sessionStorage,
  local: () => localStorage,
});
