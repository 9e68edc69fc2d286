// Screenshots: the current scene rendered by the server as a full-quality still at the size
// picked (`POST /api/render`), else the live session's next still, saved as a PNG with the
// orientation letters, scale bar and legend drawn in.

import { drawAnnotations } from './annotations.js';
import { $, app, tokens } from './app.js';
import { frameEdge, shotPixels } from './frame-log.js';
import { viewport } from './frame-view.js';
import { stillMsg } from './protocol.js';
import { buildScene, downloadBlob } from './scene.js';
import { flushScene } from './session.js';
import { toast } from './ui.js';

/** How long a screenshot waits for its still; a page may set `window.MMVI_STILL_TIMEOUT_MS`
 * before the viewer loads (the browser test does, on loaded machines; web/README.md). */
const STILL_TIMEOUT_MS = Number.isFinite(window.MMVI_STILL_TIMEOUT_MS) && window.MMVI_STILL_TIMEOUT_MS > 0
  ? window.MMVI_STILL_TIMEOUT_MS
  : 60_000;

/** Screenshot sizes offered: the view's pixels (whatever the resolution setting), scaled, or fixed. */
export const SHOT_SIZES = [
  ['view', 'the view’s size'],
  ['x0.5', 'half the view'],
  ['x2', 'twice the view'],
  ['1920x1080', '1920 × 1080'],
  ['3840x2160', '3840 × 2160'],
];

/** The screenshot's pixels for a SHOT_SIZES value, within the server's frame-edge limit. */
export function shotSize(choice = app.shotSize) {
  const dpr = Math.min(window.devicePixelRatio || 1, 2);
  return shotPixels(choice, { w: viewport.clientWidth * dpr, h: viewport.clientHeight * dpr }, frameEdge(app.volume));
}

/**
 * A screenshot: the current scene rendered as a still through the server (`POST
 * /api/render`) at the size picked (the view's pixels by default, not the lowered
 * resolution of the live frames), with the annotations drawn in. A server that will not
 * render it (no such endpoint, a size it refuses) gets the still of the live session.
 */
export async function screenshot() {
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
    const headers = { 'Content-Type': 'application/json', ...tokens.headers() };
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

export function finishStill() {
  if (!app.still) return;
  clearTimeout(app.still.timer);
  app.still = null;
  $('btn-screenshot').classList.remove('busy-btn');
  $('busy').hidden = true;
}

export async function saveStill(frame) {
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
