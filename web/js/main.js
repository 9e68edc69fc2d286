// The viewer: wires the connection, the view, the panels and the URL together.

import { drawAnnotations } from './annotations.js';
import { boxExtent } from './clip.js';
import { ClipHandles } from './clip-handles.js';
import { ClipPanel } from './clip-panel.js';
import { Connection, socketUrl } from './connection.js';
import { History } from './history.js';
import { drawLightMarkers, LightsPanel } from './lights.js';
import { attachOrbit, defaultCamera, fitDistance, orbit, zoom } from './orbit.js';
import { FrameStats, StatsOverlay } from './overlay.js';
import { describeError, drawSize, isAuthError, layersLowered, normalizeStats, normalizeVolume, normalizeVolumeList, refinementIndicator, resizeMsg, sceneMsg, stillMsg } from './protocol.js';
import {
  ALGORITHMS,
  applyScene,
  buildScene,
  decodeHash,
  defaultState,
  downloadBlob,
  downloadJson,
  ENTRY_POINT_MODES,
  encodeHash,
  exportDocument,
  importDocument,
  LAYER_CHOICES,
  OVERSAMPLING_CHOICES,
  pickAlgorithm,
  readJsonFile,
  stateFromHash,
  tfsForModalities,
} from './scene.js';
import { isLabelList, LabelEditor } from './label-editor.js';
import { SlicePanes } from './slice-panes.js';
import { TFEditor } from './tf-editor.js';
import { hexToLinear, linearToHex } from './tf.js';
import { dismissToast, el, fitCanvas, icon, rangeRow, selectRow, toast } from './ui.js';

const $ = (id) => document.getElementById(id);

/** Least time between two scene messages: the server renders the newest one anyway. */
const MIN_SEND_INTERVAL_MS = 33;
/** Scene and resize messages as a share of the server's message rate limit. */
const RATE_SHARE = 0.5;
/** Back off while this much is still queued in the socket. */
const MAX_BUFFERED_BYTES = 256 * 1024;
/** The largest frame edge the viewer asks for unless the server names its own limit. */
const MAX_FRAME_EDGE = 4096;
/** How long a screenshot waits for its still; a page may set `window.MMVI_STILL_TIMEOUT_MS`
 * before the viewer loads (the browser test does, on loaded machines; web/README.md). */
const STILL_TIMEOUT_MS = Number.isFinite(window.MMVI_STILL_TIMEOUT_MS) && window.MMVI_STILL_TIMEOUT_MS > 0
  ? window.MMVI_STILL_TIMEOUT_MS
  : 60_000;
const TOKEN_KEY = 'mmvi.token';
const FRAME_LOG = 600;
/** Error codes with which the server refuses a scene or resize message (docs/protocol.md). */
const REFUSAL_CODES = new Set(['invalid', 'frame_too_large', 'message_too_large']);

const ALGORITHM_NOTES = {
  deferred: 'Light-space deferred shading (the paper’s method): shadows from every light at interactive rates.',
  standard: 'Plain multimodal ray casting: no shadows, the fastest.',
  reference: 'Exact single scattering with a shadow ray per sample: ground truth, slow.',
};

// ---- application state -------------------------------------------------------------------
const app = {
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
  // The frames drawn, newest last (at most FRAME_LOG): {t, frame, still, refining, scene_seq,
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
};
window.mmvi = app; // for the browser tests and for poking around from the console
/** Sends app.state as if a control had changed it (tests, console). */
app.debugChanged = () => changed({ camera: true, lights: true });
app.defaultTfs = () => defaultTfs();
/** The scene JSON the page sends for its current state (tests, console): `mmvi.scene()`. */
app.scene = () => buildScene(app.state, { pan: app.caps.pan, qualityKeys: app.caps.qualityKeys });

// ---- tokens ------------------------------------------------------------------------------
function initialToken() {
  const q = new URLSearchParams(location.search).get('token');
  if (q) return q;
  try {
    return sessionStorage.getItem(TOKEN_KEY) || localStorage.getItem(TOKEN_KEY);
  } catch {
    return null;
  }
}

function storeToken(token, remember) {
  try {
    sessionStorage.setItem(TOKEN_KEY, token);
    if (remember) localStorage.setItem(TOKEN_KEY, token);
    else localStorage.removeItem(TOKEN_KEY);
  } catch {
    // storage unavailable (private mode): the token lives for this page only
  }
}

let token = initialToken();

async function api(path) {
  const headers = token ? { Authorization: `Bearer ${token}` } : {};
  const r = await fetch(new URL(path, location.href), { headers });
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

// ---- the view ------------------------------------------------------------------------------
const canvas = $('frame');
const ctx2d = canvas.getContext('2d');
const viewport = $('viewport');
let decodeSeq = 0;
let drawnSeq = 0;

async function showFrame(frame) {
  const seq = ++decodeSeq;
  let bitmap;
  try {
    bitmap = await createImageBitmap(new Blob([frame.image], { type: frame.mime }));
  } catch (e) {
    toast(`A ${frame.header.format} frame could not be decoded (${e.message}).`, { kind: 'error', key: 'decode' });
    return;
  }
  if (seq < drawnSeq) {
    bitmap.close();
    return; // a newer frame is already on screen
  }
  drawnSeq = seq;
  // A frame rendered below the window size (while interacting, the server picks a smaller
  // one to keep within its frame-time budget) is drawn smoothly scaled to the size asked for;
  // the canvas keeps that size, so the view does not jump between frames.
  const image = { width: bitmap.width, height: bitmap.height }; // a closed bitmap is 0×0
  const size = drawSize({ ...frame.header, ...image }, { w: canvas.width, h: canvas.height });
  if (canvas.width !== size.w || canvas.height !== size.h) {
    canvas.width = size.w;
    canvas.height = size.h;
  }
  ctx2d.imageSmoothingEnabled = true;
  ctx2d.imageSmoothingQuality = 'high';
  ctx2d.drawImage(bitmap, 0, 0, canvas.width, canvas.height);
  bitmap.close();
  app.frameCount += 1;
  app.lastHeader = frame.header;
  app.lastFrameAt = performance.now();
  const entry = {
    t: app.lastFrameAt,
    frame: frame.header.frame ?? null,
    still: frame.header.still === true,
    refining: frame.header.refining === true,
    scene_seq: frame.header.scene_seq ?? null,
    algorithm: frame.header.algorithm ?? null,
    level: frame.header.quality?.level ?? null,
    width: image.width,
    height: image.height,
    hash: frame.hash,
  };
  app.frameLog.push(entry);
  if (app.frameLog.length > FRAME_LOG) app.frameLog.shift();
  showRefinement(frame.header);
  if (!app.hasFrame) {
    app.hasFrame = true;
    setCenter(null);
  }
  canvas.classList.remove('stale');
  // For the tests and the console: the frame is on the canvas now (its header, its encoded
  // image and its frameLog entry). Nothing listens in normal use.
  window.dispatchEvent(new CustomEvent('mmvi-frame', { detail: { header: frame.header, image: frame.image, mime: frame.mime, entry } }));
}

/** The small "refining 2/4" badge over the view: on while finer frames follow, off on the still. */
function showRefinement(header) {
  const r = refinementIndicator(header);
  const box = $('refining');
  box.hidden = !r.visible;
  if (r.visible) $('refining-text').textContent = r.text;
}

/** FNV-1a over the image bytes: tells distinct frames apart (tests, console). */
function imageHash(bytes) {
  let h = 0x811c9dc5;
  for (let i = 0; i < bytes.length; i++) h = Math.imul(h ^ bytes[i], 0x01000193);
  return (h >>> 0).toString(16);
}

function setCenter(text, { error = false } = {}) {
  const box = $('center-msg');
  box.hidden = text === null;
  box.classList.toggle('error', error);
  if (text !== null) $('center-text').textContent = text;
}

/** The frame size to ask for: the view's device pixels times the resolution scale. */
function wantedSize() {
  const dpr = Math.min(window.devicePixelRatio || 1, 2);
  let w = viewport.clientWidth * dpr * app.resolutionScale;
  let h = viewport.clientHeight * dpr * app.resolutionScale;
  const edge = +app.volume?.limits?.max_frame_edge || MAX_FRAME_EDGE;
  const k = Math.min(1, edge / Math.max(w, h, 1));
  w = Math.max(16, Math.round(w * k));
  h = Math.max(16, Math.round(h * k));
  return { w, h };
}

const viewAspect = () => viewport.clientWidth / Math.max(1, viewport.clientHeight);

let sentSize = null;
function sendResize(force = false) {
  const { w, h } = wantedSize();
  if (!force && sentSize && sentSize.w === w && sentSize.h === h) return;
  if (app.conn.send(resizeMsg(w, h))) {
    sentSize = { w, h };
    app.stats.sent(performance.now(), ++app.sentSeq);
    noteSent(app.sentSeq, null);
  }
}

let resizeTimer = null;
new ResizeObserver(() => {
  drawMarkers();
  app.clipHandles?.draw();
  if (rows.shot) syncShotSize();
  clearTimeout(resizeTimer);
  resizeTimer = setTimeout(() => sendResize(), 120);
}).observe(viewport);

// ---- sending the scene ------------------------------------------------------------------------
let dirty = false;
let sendQueued = false;
let lastSend = 0;

function scheduleSend() {
  dirty = true;
  if (sendQueued) return;
  sendQueued = true;
  const rate = +app.volume?.limits?.max_messages_per_sec;
  const interval = rate > 0 ? Math.max(MIN_SEND_INTERVAL_MS, 1000 / (rate * RATE_SHARE)) : MIN_SEND_INTERVAL_MS;
  const wait = Math.max(0, interval - (performance.now() - lastSend));
  setTimeout(() => requestAnimationFrame(flushScene), wait);
}

/** Whether a scene change is still waiting to be sent. */
app.sendPending = () => dirty || sendQueued;

function flushScene() {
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
    noteSent(app.sentSeq, app.state);
    // The slice views follow the transfer functions (the server colours them with the
    // session's scene, which this message has just set).
    app.slices?.sceneSent(msg.scene);
  }
}

// ---- what the server accepted ---------------------------------------------------------------
// The server numbers the scene and resize messages it accepts (frame header `scene_seq`) and
// refuses an invalid scene, keeping the one before. The page remembers the state of every
// version it sent; a frame showing version q means the state sent as q is the server's
// scene: only such a state goes into the URL, and a refusal brings it back.
const SENT_KEEP = 64;

/** Version `seq` went out showing `state` (null: a resize, the scene of the version before). */
function noteSent(seq, state) {
  const prev = [...app.sentStates.values()].at(-1) ?? app.accepted;
  const snap = state ? structuredClone(state) : prev;
  if (!snap) return;
  app.sentStates.set(seq, snap);
  if (app.sentStates.size > SENT_KEEP) app.sentStates.delete(app.sentStates.keys().next().value);
}

/** A frame arrived: the versions it shows are accepted. */
function acceptFrame(header) {
  const q = header?.scene_seq;
  let best = null;
  for (const [k, st] of app.sentStates) {
    if (Number.isFinite(q) && k > q) break;
    best = st;
    app.sentStates.delete(k);
  }
  if (best && best !== app.accepted) {
    app.accepted = best;
    scheduleHash();
  }
}

/**
 * The server refused a scene or resize message (it got no version and the server's scene
 * stayed as it was): back to the last accepted state, so that the next full scene is not
 * refused the same way, and nothing refused reaches the link.
 */
function onRefused(text) {
  app.sentSeq = Math.max(1, app.sentSeq - 1);
  app.sentStates.clear();
  // Nothing accepted yet in this session (a link the server refuses from the start): the
  // volume's default scene.
  app.state = app.accepted ? structuredClone(app.accepted) : defaultSceneState();
  syncPanels();
  dirty = true;
  changed({ camera: true, lights: true, record: false });
  toast(`The server refused the change (${text}); the last scene it accepted is back.`, { kind: 'error', title: 'Change refused', key: 'refused', timeoutMs: 9000 });
}

/**
 * Everything that changes the scene ends here. `record: false` for changes that are no step
 * of their own (an undo, a refused scene put back); `step: true` starts a new undo step even
 * right after another change; `merge: true` joins the step in progress (the moves of a drag).
 */
function changed({ camera = false, lights = false, record = true, step = false, merge = false } = {}) {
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

// ---- undo / redo and resets -------------------------------------------------------------------
function syncUndo() {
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

function undo() {
  if (!restore(app.history.undo())) toast('Nothing to undo.', { key: 'undo', timeoutMs: 1500 });
}

function redo() {
  if (!restore(app.history.redo())) toast('Nothing to redo.', { key: 'undo', timeoutMs: 1500 });
}

/** The volume's default transfer functions (the server's suggestion, else presets). */
function defaultTfs() {
  return tfsForModalities(app.volume?.modalities || [], {}, app.volume?.defaultScene?.transfer_functions || {});
}

function resetTfs() {
  app.state = { ...app.state, tfs: defaultTfs() };
  syncPanels();
  changed({ step: true });
}

/** The volume's default scene as a state (the algorithm stays the current one). */
function defaultSceneState() {
  let s = { ...defaultState(), algorithm: app.state.algorithm };
  if (app.volume?.defaultScene) {
    try {
      s = applyScene(s, app.volume.defaultScene);
    } catch {
      // a server default that is not a scene: ours
    }
  }
  s.camera.distance = fitDistance(s.camera.distance, viewAspect());
  s.tfs = defaultTfs();
  if (!app.caps.pan) s.camera.target = [0, 0, 0];
  return s;
}

/** Everything of the scene back to the volume's default (the algorithm stays). */
function resetScene() {
  app.state = defaultSceneState();
  syncPanels();
  changed({ camera: true, lights: true, step: true });
}

// ---- URL hash ------------------------------------------------------------------------------
let hashTimer = null;
function scheduleHash() {
  clearTimeout(hashTimer);
  hashTimer = setTimeout(writeHash, 300);
}

/** The link holds the newest state the server accepted, never one it refused. */
function writeHash() {
  if (!app.volumeId || !app.accepted) return;
  const h = encodeHash(app.volumeId, app.accepted);
  app.writtenHash = h;
  history.replaceState(null, '', `${location.pathname}${location.search}#${h}`);
}

window.addEventListener('hashchange', () => {
  const h = location.hash.replace(/^#/, '');
  if (h === app.writtenHash) return;
  const d = decodeHash(h);
  if (d.volume && d.volume !== app.volumeId) {
    app.pendingHash = d;
    openVolume(d.volume);
    return;
  }
  const warnings = [];
  app.state = stateFromHash(app.state, d, warnings);
  clipSkipped(warnings, 'The link');
  syncPanels();
  changed({ camera: true, lights: true });
});

// ---- volumes ---------------------------------------------------------------------------------
async function loadVolumeList() {
  try {
    app.volumes = normalizeVolumeList(await api('api/volumes'));
  } catch (e) {
    app.volumes = [];
    if (e.status !== 401 && e.status !== 403) toast(`The volume list could not be loaded: ${e.message}`, { kind: 'error', key: 'volumes' });
  }
  renderVolumeSelect();
}

function renderVolumeSelect() {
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

$('volume-select').addEventListener('change', (e) => {
  if (e.target.value && e.target.value !== app.volumeId) openVolume(e.target.value);
});

function openVolume(id) {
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

/** Merges metadata from the REST details into what `ready` said. */
function mergeVolume(a, b) {
  if (!b) return a;
  const byName = new Map(b.modalities.map((m) => [m.name, m]));
  const modalities = (a.modalities.length ? a.modalities : b.modalities).map((m) => {
    const o = byName.get(m.name) || {};
    return { ...m, range: m.range || o.range || null, unit: m.unit || o.unit || '', histogram: m.histogram || o.histogram || null, labels: m.labels || o.labels || false, labelNames: m.labelNames || o.labelNames || null };
  });
  return { ...b, ...a, modalities, algorithms: a.algorithms || b.algorithms, defaultScene: a.defaultScene || b.defaultScene, dims: a.dims || b.dims, spacing: a.spacing || b.spacing, bounds: a.bounds || b.bounds };
}

/** What the server's scene takes, from the full scene it sends in `ready`. */
function learnCaps(schema) {
  const cam = schema?.camera;
  setPanCap(!cam || typeof cam !== 'object' || 'target' in cam);
  const q = schema?.quality;
  app.caps.qualityKeys = q && typeof q === 'object' ? new Set(Object.keys(q)) : null;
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
  const needDetails = !meta.modalities.length || meta.modalities.some((m) => !m.histogram);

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

// ---- transfer functions ------------------------------------------------------------------------
function buildEditors() {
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

$('tf-log').addEventListener('change', () => app.editors.forEach((e) => e.draw()));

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
function addLight() {
  if (!app.lights.add()) toast('At most 8 lights.', { key: 'lights' });
}
$('show-lights').addEventListener('change', (e) => {
  app.showLights = e.target.checked;
  drawMarkers();
});

// ---- clipping -------------------------------------------------------------------------------------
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

/** The crop box and its handles show while the Clipping card is open on screen, or with "show box". */
function clipBoxVisible() {
  if ($('show-clip-box').checked) return true;
  return $('card-clip').open && !document.body.classList.contains('panel-closed');
}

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

/** Says that a clip from a file or a link was skipped (the server would refuse it). */
function clipSkipped(warnings, where) {
  if (!warnings.length) return false;
  const w = warnings[0];
  toast(`${where} has a clip the server would refuse (${w.field}: ${w.message}); it was skipped and the clipping stays as it was.`, { kind: 'warn', title: 'Clip skipped', key: 'clip-skipped', timeoutMs: 9000 });
  return true;
}

function drawMarkers() {
  app.lightMarks = drawLightMarkers($('markers'), app.state, app.showLights);
  drawViewAnnotations();
}

// ---- orientation marker, scale bar, legend ------------------------------------------------------
/** Which annotations are drawn over the view and into screenshots (the checkbox: all or none). */
app.annotations = true;

function drawViewAnnotations() {
  const c = $('annotations');
  const dpr = fitCanvas(c);
  const ctx = c.getContext('2d');
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  ctx.clearRect(0, 0, c.width, c.height);
  app.drawnAnnotations = app.annotations && app.volume ? drawAnnotations(ctx, c.width, c.height, app.state, app.volume, dpr) : null;
}

// ---- rendering and scene panels ----------------------------------------------------------------
const rows = {};
function buildPanels() {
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
function showLayersLowered(low) {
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
function syncShotSize() {
  const { w, h } = shotSize();
  $('btn-screenshot').title = `Screenshot: a full-quality PNG of ${w}×${h} (S)`;
  const opt = rows.shot?.input.querySelector('option[value="view"]');
  if (opt) opt.textContent = `the view’s size (${w} × ${h})`;
}

function setQuality(patch) {
  app.state.quality = { ...app.state.quality, ...patch };
  changed();
}

function setAlgorithm(a) {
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
function syncPanels() {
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

// ---- camera ----------------------------------------------------------------------------------
function setCamera(cam) {
  app.state.camera = cam;
  changed({ camera: true });
}

attachOrbit(viewport, () => app.state.camera, setCamera, {
  canPan: () => app.caps.pan,
  onStart: () => {
    viewport.classList.add('dragging');
    // The view takes the focus from a panel control, so the arrow keys orbit afterwards.
    if (document.activeElement !== viewport) viewport.focus({ preventScroll: true });
  },
  onEnd: () => viewport.classList.remove('dragging'),
});

function resetView() {
  const d = app.volume?.defaultScene?.camera;
  let cam = defaultCamera();
  if (d) {
    try {
      cam = applyScene({ ...defaultState(), camera: cam }, { camera: d }).camera;
    } catch {
      // keep ours
    }
  }
  cam.distance = fitDistance(cam.distance, viewAspect());
  rows.fov.set(cam.fov_y_deg);
  app.state.camera = cam;
  changed({ camera: true, step: true });
}

// ---- screenshot ---------------------------------------------------------------------------------
/** Screenshot sizes offered: the view's pixels (whatever the resolution setting), scaled, or fixed. */
const SHOT_SIZES = [
  ['view', 'the view’s size'],
  ['x0.5', 'half the view'],
  ['x2', 'twice the view'],
  ['1920x1080', '1920 × 1080'],
  ['3840x2160', '3840 × 2160'],
];

app.shotPixels = () => shotSize();

/** The screenshot's pixels for a SHOT_SIZES value, within the server's frame-edge limit. */
function shotSize(choice = app.shotSize) {
  const dpr = Math.min(window.devicePixelRatio || 1, 2);
  let w = viewport.clientWidth * dpr;
  let h = viewport.clientHeight * dpr;
  const fixed = /^(\d+)x(\d+)$/.exec(choice);
  if (fixed) [w, h] = [+fixed[1], +fixed[2]];
  else if (/^x[\d.]+$/.test(choice)) {
    const k = +choice.slice(1);
    w *= k;
    h *= k;
  }
  const edge = +app.volume?.limits?.max_frame_edge || MAX_FRAME_EDGE;
  const k = Math.min(1, edge / Math.max(w, h, 1));
  return { w: Math.max(16, Math.round(w * k)), h: Math.max(16, Math.round(h * k)) };
}

/**
 * A screenshot: the current scene rendered as a still through the server (`POST
 * /api/render`) at the size picked (the view's pixels by default, not the lowered
 * resolution of the live frames), with the annotations drawn in. A server that will not
 * render it (no such endpoint, a size it refuses) gets the still of the live session.
 */
async function screenshot() {
  if (app.conn.state !== 'ready') {
    toast('Not connected: the screenshot needs the server.', { kind: 'error', key: 'still' });
    return;
  }
  if (app.still) return; // one at a time
  const { w, h } = shotSize();
  const state = structuredClone(app.state);
  const abort = new AbortController();
  startStill({ via: 'render', state, abort });
  try {
    const headers = { 'Content-Type': 'application/json', ...(token ? { Authorization: `Bearer ${token}` } : {}) };
    const body = { volume: app.volumeId, scene: buildScene(state, { pan: app.caps.pan, qualityKeys: app.caps.qualityKeys }), algorithm: state.algorithm, width: w, height: h, format: 'png' };
    const r = await fetch(new URL('api/render', location.href), { method: 'POST', headers, body: JSON.stringify(body), signal: abort.signal });
    if (!r.ok) {
      let why = `${r.status} ${r.statusText}`;
      try {
        const j = await r.json();
        why = j.error?.message || j.message || (typeof j.error === 'string' ? j.error : why);
      } catch {
        // not JSON
      }
      throw new Error(why);
    }
    const image = await r.blob();
    if (app.still?.abort !== abort) return; // given up meanwhile
    finishStill();
    const name = shotName();
    app.savedShot = { via: 'render', width: w, height: h, algorithm: r.headers.get('x-mmvi-algorithm') || state.algorithm, renderMs: +r.headers.get('x-mmvi-render-ms') || null };
    downloadBlob(name, await annotatedPng(new Blob([image], { type: image.type || 'image/png' }), state));
    toast(`${name} · ${w}×${h}`, { kind: 'ok', title: 'Screenshot saved', key: 'still', timeoutMs: 3500 });
  } catch (e) {
    if (app.still?.abort !== abort) return;
    finishStill();
    if (e.name === 'AbortError') return;
    toast(`The server did not render the ${w}×${h} screenshot (${e.message}); saving the live view’s still instead.`, { kind: 'warn', key: 'shot-fallback', timeoutMs: 9000 });
    liveStill();
  }
}

/** The live session's next still, saved as the screenshot (at the live frames' size). */
function liveStill() {
  if (app.still || app.conn.state !== 'ready') return;
  flushScene();
  if (!app.conn.send(stillMsg())) return;
  app.stats.sent(performance.now(), null);
  startStill({ via: 'ws', state: structuredClone(app.state) });
}

function startStill(still) {
  $('btn-screenshot').classList.add('busy-btn');
  $('busy').hidden = false;
  app.still = {
    ...still,
    timer: setTimeout(() => {
      still.abort?.abort();
      finishStill();
      toast('The server sent no full-quality frame in time.', { kind: 'error', key: 'still' });
    }, STILL_TIMEOUT_MS),
  };
}

const shotName = () => `mmvi-${app.volumeId || 'view'}-${new Date().toISOString().replace(/[:]/g, '-').replace(/\..*/, '')}.png`;

function finishStill() {
  if (!app.still) return;
  clearTimeout(app.still.timer);
  app.still = null;
  $('btn-screenshot').classList.remove('busy-btn');
  $('busy').hidden = true;
}

async function saveStill(frame) {
  const shown = app.still?.state || app.state;
  finishStill();
  app.savedHeader = frame.header;
  app.savedShot = { via: 'still', width: frame.header.width, height: frame.header.height, algorithm: frame.header.algorithm ?? null, renderMs: frame.header.render_ms ?? null };
  const name = shotName();
  const blob = await annotatedPng(new Blob([frame.image], { type: frame.mime }), shown);
  downloadBlob(name, blob);
  toast(`${name} · ${frame.header.width}×${frame.header.height}`, { kind: 'ok', title: 'Screenshot saved', key: 'still', timeoutMs: 3500 });
}

/**
 * The image as a PNG with the orientation marker, scale bar and legend drawn in (when they
 * are on), sized as on screen relative to the image's height; a PNG without them is passed
 * through as it is.
 */
async function annotatedPng(image, state) {
  if (!app.annotations && image.type === 'image/png') return image;
  const bmp = await createImageBitmap(image);
  const c = document.createElement('canvas');
  c.width = bmp.width;
  c.height = bmp.height;
  const ctx = c.getContext('2d');
  ctx.drawImage(bmp, 0, 0);
  bmp.close();
  // Sized as on screen relative to the image (a smaller image than the view: smaller, down to half).
  const ui = Math.max(0.5, c.height / Math.max(1, viewport.clientHeight));
  app.savedAnnotations = app.annotations && app.volume ? drawAnnotations(ctx, c.width, c.height, state, app.volume, ui) : null;
  return new Promise((res) => c.toBlob(res, 'image/png'));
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
      askToken(d.reason);
      break;
    default:
      text.textContent = 'Offline';
      if (d.reason) setCenter(`Disconnected: ${d.reason}.`, { error: true });
  }
}

function toastGone(key) {
  dismissToast(key);
}

$('btn-retry').addEventListener('click', () => {
  if (app.conn.state === 'auth') askToken();
  else app.conn.retryNow();
});

function askToken(reason) {
  const dlg = $('token-dialog');
  if (dlg.open) return;
  $('token-reason').textContent = token
    ? `The server refused the token${reason ? `: ${reason}` : '.'} Enter another one.`
    : `This server needs an access token${reason ? ` (${reason})` : ''}.`;
  $('token-input').value = '';
  dlg.showModal();
}

$('token-dialog').addEventListener('close', () => {
  const dlg = $('token-dialog');
  if (dlg.returnValue !== 'ok') return;
  const t = $('token-input').value.trim();
  if (!t) return;
  token = t;
  storeToken(t, $('token-remember').checked);
  app.conn.setToken(t);
  loadVolumeList();
});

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
    app.sentSeq = Math.max(1, app.sentSeq - 1); // the refused scene got no version
    app.sentStates.clear();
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

function connect() {
  const conn = new Connection(socketUrl(location), {
    token,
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
    acceptFrame(f.header);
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

// ---- buttons, panel, help, keyboard ---------------------------------------------------------------
function togglePanel(open) {
  const closed = open === undefined ? !document.body.classList.contains('panel-closed') : !open;
  document.body.classList.toggle('panel-closed', closed);
  $('btn-panel').setAttribute('aria-expanded', String(!closed));
  $('btn-panel').setAttribute('aria-pressed', String(!closed));
  app.clipHandles?.draw();
}

/** Shows or hides the slice views (V, the Slices button); `open` undefined toggles. */
function toggleSlices(open) {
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

function initButtons() {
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
  $('btn-share').addEventListener('click', async () => {
    writeHash();
    try {
      await navigator.clipboard.writeText(location.href);
      toast('A link to this view is on the clipboard.', { kind: 'ok', key: 'share', timeoutMs: 3000 });
    } catch {
      toast('Copy the address bar: it holds this view.', { key: 'share' });
    }
  });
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

document.addEventListener('keydown', (e) => {
  const t = e.target;
  if ((e.ctrlKey || e.metaKey) && !e.altKey && !typing(t)) {
    const k = e.key.toLowerCase();
    if (k === 'z' || k === 'y') {
      if (k === 'y' || e.shiftKey) redo();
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
