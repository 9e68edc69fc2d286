// The frame view: frames drawn into the canvas (scaled to the size asked for), the
// "refining 2/4" badge, the message in the middle of the view, the sizes asked for, the
// light markers and annotations over the view, and the orbit/zoom/pan on it.

import { drawAnnotations } from './annotations.js';
import { $, app } from './app.js';
import { DrawOrder, fitEdge, frameEdge, frameLogEntry, pushFrameLog } from './frame-log.js';
import { drawLightMarkers } from './lights.js';
import { attachOrbit } from './orbit.js';
import { rows, syncShotSize } from './panels.js';
import { drawSize, refinementIndicator } from './protocol.js';
import { sendResize } from './session.js';
import { fitCanvas, toast } from './ui.js';
import { changed } from './undo.js';

export const canvas = $('frame');
const ctx2d = canvas.getContext('2d');
export const viewport = $('viewport');
const order = new DrawOrder();

export async function showFrame(frame) {
  const seq = order.begin();
  let bitmap;
  try {
    bitmap = await createImageBitmap(new Blob([frame.image], { type: frame.mime }));
  } catch (e) {
    toast(`A ${frame.header.format} frame could not be decoded (${e.message}).`, { kind: 'error', key: 'decode' });
    return;
  }
  if (!order.draw(seq)) {
    bitmap.close();
    return; // a newer frame is already on screen
  }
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
  const entry = frameLogEntry(frame.header, image, frame.hash, app.lastFrameAt);
  pushFrameLog(app.frameLog, entry);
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

export function setCenter(text, { error = false } = {}) {
  const box = $('center-msg');
  box.hidden = text === null;
  box.classList.toggle('error', error);
  if (text !== null) $('center-text').textContent = text;
}

/** The frame size to ask for: the view's device pixels times the resolution scale. */
export function wantedSize() {
  const dpr = Math.min(window.devicePixelRatio || 1, 2);
  return fitEdge(viewport.clientWidth * dpr * app.resolutionScale, viewport.clientHeight * dpr * app.resolutionScale, frameEdge(app.volume));
}

export const viewAspect = () => viewport.clientWidth / Math.max(1, viewport.clientHeight);

export function drawMarkers() {
  app.lightMarks = drawLightMarkers($('markers'), app.state, app.showLights);
  drawViewAnnotations();
}

export function drawViewAnnotations() {
  const c = $('annotations');
  const dpr = fitCanvas(c);
  const ctx = c.getContext('2d');
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  ctx.clearRect(0, 0, c.width, c.height);
  app.drawnAnnotations = app.annotations && app.volume ? drawAnnotations(ctx, c.width, c.height, app.state, app.volume, dpr) : null;
}

export function setCamera(cam) {
  app.state.camera = cam;
  changed({ camera: true });
}

/** Redraws what follows the view's size, and asks for frames of the new size. */
export function initFrameView() {
  let resizeTimer = null;
  new ResizeObserver(() => {
    drawMarkers();
    app.clipHandles?.draw();
    if (rows.shot) syncShotSize();
    clearTimeout(resizeTimer);
    resizeTimer = setTimeout(() => sendResize(), 120);
  }).observe(viewport);
}

/** Orbit, zoom and pan on the view (after the crop box's handles, which listen first). */
export function initOrbit() {
  attachOrbit(viewport, () => app.state.camera, setCamera, {
    canPan: () => app.caps.pan,
    onStart: () => {
      viewport.classList.add('dragging');
      // The view takes the focus from a panel control, so the arrow keys orbit afterwards.
      if (document.activeElement !== viewport) viewport.focus({ preventScroll: true });
    },
    onEnd: () => viewport.classList.remove('dragging'),
  });
}
