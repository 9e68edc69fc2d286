// The session with the server: the connection and what its messages do (`ready`, frames,
// stats, errors, the connection's states), sending the scene (paced within the server's
// message rate), the REST calls, the volume opened, and the `window.mmvi` hooks.

import { $, app, tokens } from './app.js';
import { Connection, socketUrl } from './connection.js';
import { toggleSlices } from './controls.js';
import { imageHash } from './frame-log.js';
import { canvas, drawMarkers, setCenter, showFrame, viewAspect, wantedSize } from './frame-view.js';
import { fitDistance } from './orbit.js';
import { buildEditors, clipSkipped, renderVolumeSelect, showLayersLowered, syncPanels } from './panels.js';
import { describeError, isAuthError, layersLowered, normalizeStats, normalizeVolume, normalizeVolumeList, resizeMsg, sceneMsg } from './protocol.js';
import { defaultSceneState, defaultTfs } from './resets.js';
import { acceptFrame, dropRefused, noteSent } from './scene-versions.js';
import { applyScene, buildScene, pickAlgorithm, stateFromHash, tfsForModalities } from './scene.js';
import { finishStill, saveStill, shotSize } from './screenshot.js';
import { scheduleHash } from './share-link.js';
import { askToken, initTokenDialog } from './token.js';
import { dismissToast, toast } from './ui.js';
import { changed, syncUndo } from './undo.js';
import { mergeVolume, needsDetails, sceneCaps } from './volume-meta.js';

/** Least time between two scene messages: the server renders the newest one anyway. */
const MIN_SEND_INTERVAL_MS = 33;
/** Scene and resize messages as a share of the server's message rate limit. */
const RATE_SHARE = 0.5;
/** Back off while this much is still queued in the socket. */
const MAX_BUFFERED_BYTES = 256 * 1024;
/** Error codes with which the server refuses a scene or resize message (docs/protocol.md). */
const REFUSAL_CODES = new Set(['invalid', 'frame_too_large', 'message_too_large']);

/** The least time between two scene messages for a server allowing `rate` messages a second. */
const sendInterval = (rate) => (rate > 0 ? Math.max(MIN_SEND_INTERVAL_MS, 1000 / (rate * RATE_SHARE)) : MIN_SEND_INTERVAL_MS);

/** The functions `window.mmvi` offers the browser tests and the console. */
export function installHooks() {
  /** Sends app.state as if a control had changed it (tests, console). */
  app.debugChanged = () => changed({ camera: true, lights: true });
  app.defaultTfs = () => defaultTfs();
  /** The scene JSON the page sends for its current state (tests, console): `mmvi.scene()`. */
  app.scene = () => buildScene(app.state, { pan: app.caps.pan, qualityKeys: app.caps.qualityKeys });
  /** Whether a scene change is still waiting to be sent. */
  app.sendPending = () => dirty || sendQueued;
  app.shotPixels = () => shotSize();
}

export async function api(path) {
  const r = await fetch(new URL(path, location.href), { headers: tokens.headers() });
  if (!r.ok) {
    let message = `${r.status} ${r.statusText}`;
    try {
      const j = await r.json();
      message = j.message || j.error?.message || j.error || message;
    } catch {
      // not JSON
    }
    const e = new Error(message);
    e.status = r.status;
    throw e;
  }
  return r.json();
}

// ---- the frame size --------------------------------------------------------------------------
let sentSize = null;
export function sendResize(force = false) {
  const { w, h } = wantedSize();
  if (!force && sentSize && sentSize.w === w && sentSize.h === h) return;
  if (app.conn.send(resizeMsg(w, h))) {
    sentSize = { w, h };
    app.stats.sent(performance.now(), ++app.sentSeq);
    noteSent(app, app.sentSeq, null);
  }
}

// ---- sending the scene ------------------------------------------------------------------------
let dirty = false;
let sendQueued = false;
let lastSend = 0;

export function scheduleSend() {
  dirty = true;
  if (sendQueued) return;
  sendQueued = true;
  const rate = +app.volume?.limits?.max_messages_per_sec;
  const interval = sendInterval(rate);
  const wait = Math.max(0, interval - (performance.now() - lastSend));
  setTimeout(() => requestAnimationFrame(flushScene), wait);
}

export function flushScene() {
  sendQueued = false;
  if (!dirty) return;
  if (app.conn.state !== 'ready') return; // sent in full on the next ready
  if (app.conn.buffered > MAX_BUFFERED_BYTES) {
    scheduleSend();
    return;
  }
  const msg = sceneMsg(buildScene(app.state, { pan: app.caps.pan, qualityKeys: app.caps.qualityKeys }), app.state.algorithm);
  if (app.conn.send(msg)) {
    dirty = false;
    lastSend = performance.now();
    app.stats.sent(lastSend, ++app.sentSeq);
    noteSent(app, app.sentSeq, app.state);
    // The slice views follow the transfer functions (the server colours them with the
    // session's scene, which this message has just set).
    app.slices?.sceneSent(msg.scene);
  }
}

// ---- what the server accepted (scene-versions.js) ---------------------------------------------
/**
 * The server refused a scene or resize message (it got no version and the server's scene
 * stayed as it was): back to the last accepted state, so that the next full scene is not
 * refused the same way, and nothing refused reaches the link.
 */
function onRefused(text) {
  dropRefused(app);
  // Nothing accepted yet in this session (a link the server refuses from the start): the
  // volume's default scene.
  app.state = app.accepted ? structuredClone(app.accepted) : defaultSceneState();
  syncPanels();
  dirty = true;
  changed({ camera: true, lights: true, record: false });
  toast(`The server refused the change (${text}); the last scene it accepted is back.`, { kind: 'error', title: 'Change refused', key: 'refused', timeoutMs: 9000 });
}

// ---- volumes ---------------------------------------------------------------------------------
export async function loadVolumeList() {
  try {
    app.volumes = normalizeVolumeList(await api('api/volumes'));
  } catch (e) {
    app.volumes = [];
    if (e.status !== 401 && e.status !== 403) toast(`The volume list could not be loaded: ${e.message}`, { kind: 'error', key: 'volumes' });
  }
  renderVolumeSelect();
}

export function openVolume(id) {
  const switching = app.volumeId !== null && app.volumeId !== id;
  app.volumeId = id;
  renderVolumeSelect();
  if (switching) {
    app.volume = null;
    canvas.classList.add('stale');
    setCenter(`Loading ${id}…`);
    app.hasFrame = false;
  }
  app.conn.open(id);
}

async function fetchDetails(id) {
  try {
    return normalizeVolume(await api(`api/volumes/${encodeURIComponent(id)}`));
  } catch (e) {
    toast(`Details of ${id} could not be loaded: ${e.message}`, { kind: 'error', key: 'details' });
    return null;
  }
}

/** What the server's scene takes, from the full scene it sends in `ready`. */
function learnCaps(schema) {
  const caps = sceneCaps(schema);
  setPanCap(caps.pan);
  app.caps.qualityKeys = caps.qualityKeys;
  if (!app.caps.pan && app.state.camera.target?.some((x) => x !== 0)) app.state.camera = { ...app.state.camera, target: [0, 0, 0] };
}

function setPanCap(on) {
  app.caps.pan = on;
  for (const e of document.querySelectorAll('[data-needs="pan"]')) {
    e.classList.toggle('unavailable', !on);
    e.title = on ? '' : 'This server’s scene has no pan target yet';
  }
}

async function onReady(msg) {
  const id = app.volumeId;
  app.sentSeq = 1;
  app.sentStates.clear();
  app.stats.reset();
  let meta = normalizeVolume(msg);
  if (!meta.id) meta.id = id;
  learnCaps(meta.defaultScene);
  if (meta.renderer) app.stats.server.renderer = meta.renderer;
  // The server's frame-time budget for interactive frames (absent on older servers).
  app.stats.server.interactive_budget_ms = Number.isFinite(msg?.interactive_budget_ms) ? msg.interactive_budget_ms : null;
  const sameVolume = app.volume && app.volume.id === meta.id;
  const needDetails = needsDetails(meta);

  if (!sameVolume) {
    if (needDetails) meta = mergeVolume(meta, await fetchDetails(id));
    if (app.volumeId !== id) return; // switched again meanwhile
    adoptVolume(meta);
  } else if (needDetails && !app.volume.modalities.every((m) => m.histogram)) {
    app.volume = mergeVolume(meta, await fetchDetails(id));
  }
  sendResize();
  dirty = true;
  flushScene();
  app.slices?.setVolume(app.volume, { keepCrosshair: sameVolume });
  if (!app.hasFrame) setCenter('Waiting for the first frame…');
}

function adoptVolume(meta) {
  const first = app.firstReady;
  app.firstReady = false;
  app.volume = meta;
  let s = structuredClone(app.state);
  if (first && meta.defaultScene) {
    try {
      s = applyScene(s, meta.defaultScene);
    } catch {
      // a server default that is not a scene: ours stay
    }
  }
  if (first) s.camera.distance = fitDistance(s.camera.distance, viewAspect());
  const suggested = meta.defaultScene?.transfer_functions || {};
  s.tfs = tfsForModalities(meta.modalities, {}, suggested);
  const h = app.pendingHash;
  const fromHash = h && (!h.volume || h.volume === meta.id);
  const warnings = [];
  if (fromHash) s = stateFromHash(s, h, warnings);
  clipSkipped(warnings, 'The link');
  app.pendingHash = null;
  s.algorithm = pickAlgorithm(s.algorithm, meta, { first, requested: fromHash ? h.algorithm : null });
  app.state = s;
  app.accepted = null; // states of another volume say nothing about this one
  app.sentStates.clear();
  app.history.reset(s);
  syncUndo();
  buildEditors();
  syncPanels();
  drawMarkers();
  scheduleHash();
  document.title = `${meta.name || meta.id} — mmvi`;
}

// ---- connection -------------------------------------------------------------------------------
let countdown = null;
function showConnState(d) {
  const box = $('conn');
  box.dataset.state = d.state;
  const text = $('conn-text');
  const retry = $('btn-retry');
  clearInterval(countdown);
  retry.hidden = !(d.state === 'reconnecting' || d.state === 'auth');
  const name = app.volumeId || '';
  switch (d.state) {
    case 'connecting':
      text.textContent = 'Connecting…';
      if (!app.hasFrame) setCenter('Connecting to the server…');
      break;
    case 'waiting':
      text.textContent = `Opening ${name}…`;
      break;
    case 'ready':
      text.textContent = `Live · ${name}`;
      canvas.classList.remove('stale');
      toastGone('conn');
      break;
    case 'reconnecting': {
      const tick = () => {
        const s = Math.max(0, Math.ceil((d.retryAt - Date.now()) / 1000));
        text.textContent = `Offline · retry in ${s} s`;
      };
      tick();
      countdown = setInterval(tick, 500);
      canvas.classList.add('stale');
      const why = d.reason ? ` (${d.reason})` : '';
      if (!app.hasFrame) setCenter(`Cannot reach the server${why}. Retrying…`, { error: true });
      else if (d.attempt === 1) toast(`The connection dropped${why}; reconnecting.`, { kind: 'error', key: 'conn', timeoutMs: 0 });
      break;
    }
    case 'auth':
      text.textContent = 'Token needed';
      canvas.classList.add('stale');
      setCenter('This server needs an access token.', { error: true });
      askToken(tokens, d.reason);
      break;
    default:
      text.textContent = 'Offline';
      if (d.reason) setCenter(`Disconnected: ${d.reason}.`, { error: true });
  }
}

function toastGone(key) {
  dismissToast(key);
}

/** The Retry button (while reconnecting or asking for a token) and the token dialog. */
export function initSessionControls() {
  $('btn-retry').addEventListener('click', () => {
    if (app.conn.state === 'auth') askToken(tokens);
    else app.conn.retryNow();
  });
  initTokenDialog(tokens, (t) => {
    app.conn.setToken(t);
    loadVolumeList();
  });
}

function onServerError(m) {
  // A slice or probe that failed (it carries its request's id): the pane keeps its image.
  if (m?.id !== undefined && m.id !== null && app.slices) {
    app.slices.errors.push({ code: m.code, message: m.message, id: m.id });
    return;
  }
  // A server without slice views (an older one): close them, quietly.
  if (m?.code === 'unknown_type' && /slice|probe/.test(String(m.message)) && app.slices) {
    app.slices.unsupported = true;
    toggleSlices(false);
    return;
  }
  const { code, text } = describeError(m);
  app.errors.push({ code, message: text, at: performance.now() });
  if (app.errors.length > 50) app.errors.shift();
  // A server whose scene has no pan target: stop panning rather than failing every frame.
  if (app.caps.pan && /target/.test(text) && app.state.camera.target?.some((x) => x !== 0)) {
    setPanCap(false);
    dropRefused(app); // the refused scene got no version
    app.state.camera = { ...app.state.camera, target: [0, 0, 0] };
    toast('This server does not support panning; the view is centred again.', { key: 'pan' });
    changed({ camera: true });
    return;
  }
  if (app.still && /still/i.test(code + text)) finishStill();
  else if (app.conn.state === 'ready' && REFUSAL_CODES.has(code)) {
    app.errors.at(-1).refused = true;
    onRefused(text);
    return;
  }
  // A refused token before the session is ready: the token dialog says it.
  if (isAuthError(m) && app.conn.state !== 'ready') return;
  if (app.conn.state === 'waiting') {
    // hello was refused (an unknown volume, say): say so where the frame would be.
    setCenter(`${app.volumeId}: ${text}`, { error: true });
    canvas.classList.add('stale');
    $('conn').dataset.state = 'offline';
    $('conn-text').textContent = `${app.volumeId} not opened`;
    const other = app.volumes.find((v) => v.id !== app.volumeId);
    if (other && code.includes('not_found')) toast(`Pick another volume above (for example ${other.id}).`, { key: 'pick' });
  }
  toast(text, { kind: 'error', title: code.replace(/_/g, ' '), key: `err-${code}`, timeoutMs: 9000 });
}

export function connect() {
  const conn = new Connection(socketUrl(location), {
    token: tokens.token,
    helloSize: () => {
      const { w, h } = wantedSize();
      sentSize = { w, h };
      return { width: w, height: h };
    },
    // The first frame comes from the algorithm the link names (#a=standard); later hellos
    // (reconnects, another volume) keep the one in use.
    helloAlgorithm: () => (app.volume ? app.state.algorithm : app.pendingHash?.algorithm ?? (app.firstReady ? null : app.state.algorithm)),
  });
  app.conn = conn;
  conn.addEventListener('state', (e) => showConnState(e.detail));
  conn.addEventListener('ready', (e) => onReady(e.detail));
  conn.addEventListener('frame', (e) => {
    const f = e.detail;
    app.stats.frame(performance.now(), f.header, f.bytes);
    if (acceptFrame(app, f.header)) scheduleHash();
    if (app.still?.via === 'ws' && f.header.still) saveStill(f);
    f.hash = imageHash(f.image);
    showFrame(f);
  });
  conn.addEventListener('stats', (e) => {
    const st = normalizeStats(e.detail);
    app.stats.serverStats(st);
    if (st.still !== false) showLayersLowered(layersLowered(st));
  });
  conn.addEventListener('slice', (e) => app.slices?.onFrame(e.detail));
  conn.addEventListener('message', (e) => {
    if (e.detail?.type === 'probe') app.slices?.onProbe(e.detail);
  });
  conn.addEventListener('error', (e) => onServerError(e.detail));
}
