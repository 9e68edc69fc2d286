// End-to-end test of the web viewer in headless Chromium (Debian's chromium, driven by
// playwright-core): the page loads from a running `mmvi serve --demo`, a frame appears, a drag
// changes it, adding a light changes it, editing a transfer-function point changes it, the
// screenshot button downloads a PNG, and a reload restores the view from the URL hash; at
// 1280×800 and on a 390×844 phone (touch). Screenshots of every step go to
// tests/artifacts/browser/ (git-ignored).
//
// Clipping (web/README.md, "Clipping"): typing 50 into the crop box's x max changes the frame
// and the link carries the clip (a reload restores it, desktop); the page's clipped scene
// (`mmvi.scene()`) rendered through `POST /api/render` at 64×64 by `deferred` and `reference`,
// with and without the clip: the two agree with the clip (NAE printed) while the clip changes
// each of them a lot; a drag on a crop box handle in the view moves that face only (one undo
// step), and a drag away from the handles still orbits. Only these steps:
// `tests/browser/run --test-name-pattern='page loads|crop|clip'`.
//
// "interactive at the default resolution (1280×800)" checks the interactive service's
// behaviour at the page's default resolution, deterministically: every wait is on the page's
// `mmvi-frame` event (each frame as it lands on the canvas; web/README.md, "Test hooks"), never
// on time. After connecting, a preview below full quality (`quality.scale` < 1) is drawn scaled
// up to the view, then a finer frame with the badge on; a drag of 16 pointer moves, each made
// only once the frame of the one before is shown, gets at least 10 distinct interactive
// frames, each with a `quality` object and each of a newer scene (`scene_seq`) than the one
// before, no still, and an fps reading above 0; after the release come refinement frames
// (`refining: true`, the badge on, levels rising) and then the full still (`refining: false`,
// the top level, scale 1, drawn at its own size), and the badge goes. Then, at 20 %
// resolution with deferred, a still equals `POST /api/render` of the same scene pixel for
// pixel (against the mock, which has no REST render, that step is skipped).
// "interactive timing ..." (only with MMVI_BROWSER_INTERACTIVE=1) is a measurement, not a
// check: it prints the figures of a 5 s drag (see the suite).
//
// Environment:
//   MMVI_BIN              the mmvi binary (default target/debug/mmvi)
//   MMVI_BROWSER_SERVER   "mmvi" (default), "mock" (tests/browser/mock-server.mjs), or a URL
//                         of a server that is already running
//   MMVI_SERVE_ARGS       extra arguments for `mmvi serve --demo` (default "--demo-size 64", a
//                         smaller phantom for the same reason; set it to "" for the full one)
//   CHROMIUM              the browser (default /usr/bin/chromium)
//   MMVI_BROWSER_TIMEOUT_MS  how long to wait for a frame (default 240000: on lavapipe a
//                         deferred still with lights takes tens of seconds on a busy 2-core
//                         machine; the page starts on `standard` (#a=standard) and switches to
//                         deferred for the light step)
//   MMVI_BROWSER_SCALE    the page's resolution setting (?scale=) during the test (default 0.2:
//                         lavapipe renders on the CPU, and the test is about the page, not pixels;
//                         the "interactive" suite runs at the page's default resolution)
//   MMVI_BROWSER_WEB      serve the page's files from this folder (relative to the repository)
//                         instead of the server's (a debug mmvi serves the web/ of the checkout
//                         it was built in; this tests a web/ edit against a binary built
//                         elsewhere). The WebSocket and /api/ still go to the server.
//
//   MMVI_BROWSER_DRAG_ALGORITHM  the algorithm of the interactive check's drag (default
//                         standard; its full-size still after the release is the slow step:
//                         minutes with a debug build on lavapipe; the still == REST step uses
//                         deferred at 20 %)
//   MMVI_BROWSER_INTERACTIVE=1  also run "interactive timing" (a 5 s drag at about 30 moves a
//                         second with the server's default algorithm; prints the time from the
//                         WebSocket opening to the first frame, frames, distinct frames and fps
//                         during the drag, and the time from the release to the still, and
//                         writes them to tests/artifacts/browser/interactive-timing.json; fails
//                         only if no still comes). Skipped, and reported skipped, otherwise.
//
// The interactive suites alone (the timing too with MMVI_BROWSER_INTERACTIVE=1):
// `tests/browser/run --test-name-pattern='interactive'`; a release build (MMVI_BIN) makes the
// full-size stills take seconds instead of minutes.

import assert from 'node:assert/strict';
import { spawn } from 'node:child_process';
import fs from 'node:fs';
import net from 'node:net';
import path from 'node:path';
import { after, before, describe, test } from 'node:test';
import { createRequire } from 'node:module';
import { fileURLToPath } from 'node:url';
import { chromium } from 'playwright-core';

// axe-core's browser build, injected into the page for the accessibility step.
const AXE_SOURCE = createRequire(import.meta.url)('axe-core').source;

const here = path.dirname(fileURLToPath(import.meta.url));
const ROOT = path.resolve(here, '../..');
const ART = path.join(ROOT, 'tests/artifacts/browser');
const SERVER = process.env.MMVI_BROWSER_SERVER || 'mmvi';
const BIN = path.resolve(ROOT, process.env.MMVI_BIN || 'target/debug/mmvi');
const CHROMIUM = process.env.CHROMIUM || '/usr/bin/chromium';
const WAIT_MS = +(process.env.MMVI_BROWSER_TIMEOUT_MS || 240_000);
const STEP_TIMEOUT = { timeout: WAIT_MS * 3 };
const SCALE = +(process.env.MMVI_BROWSER_SCALE || 0.2);
const SERVE_ARGS = (process.env.MMVI_SERVE_ARGS ?? '--demo-size 64').split(/\s+/).filter(Boolean);
const WEB_DIR = process.env.MMVI_BROWSER_WEB ? path.resolve(ROOT, process.env.MMVI_BROWSER_WEB) : null;

fs.mkdirSync(ART, { recursive: true });

// ---- the server ----------------------------------------------------------------------------------
function freePort() {
  return new Promise((resolve, reject) => {
    const s = net.createServer();
    s.once('error', reject);
    s.listen(0, '127.0.0.1', () => {
      const { port } = s.address();
      s.close(() => resolve(port));
    });
  });
}

async function waitForHttp(url, child, logFile, ms) {
  const until = Date.now() + ms;
  let exited = null;
  child?.once('exit', (code, sig) => (exited = `exited with ${code ?? sig}`));
  while (Date.now() < until) {
    if (exited) break;
    try {
      const r = await fetch(url);
      if (r.ok) return;
    } catch {
      // not yet listening
    }
    await new Promise((r) => setTimeout(r, 250));
  }
  const log = fs.existsSync(logFile) ? fs.readFileSync(logFile, 'utf8').slice(-3000) : '';
  throw new Error(`the server at ${url} did not come up (${exited || 'timeout'}); its log:\n${log}`);
}

async function startServer() {
  if (/^https?:\/\//.test(SERVER)) return { url: SERVER.replace(/\/?$/, '/'), stop: async () => {} };
  const port = await freePort();
  const logFile = path.join(ART, 'server.log');
  const log = fs.openSync(logFile, 'w');
  let cmd;
  let args;
  if (SERVER === 'mock') {
    cmd = process.execPath;
    args = [path.join(here, 'mock-server.mjs'), '--listen', `127.0.0.1:${port}`];
  } else {
    if (!fs.existsSync(BIN)) {
      throw new Error(`${BIN} does not exist: build it with \`cargo build --bin mmvi\`, set MMVI_BIN, or run against the mock with MMVI_BROWSER_SERVER=mock`);
    }
    cmd = BIN;
    args = ['serve', '--demo', '--listen', `127.0.0.1:${port}`, ...SERVE_ARGS];
  }
  const child = spawn(cmd, args, {
    cwd: ROOT,
    stdio: ['ignore', log, log],
    env: {
      ...process.env,
      MMVI_ADAPTER: process.env.MMVI_ADAPTER || 'llvmpipe',
      // The server cuts a REST render at its request timeout (60 s by default) and the page
      // then saves the live session's still instead: on a loaded machine the screenshot's
      // still can take longer, so the server's bound is the test's own.
      MMVI_REQUEST_TIMEOUT_SECS: process.env.MMVI_REQUEST_TIMEOUT_SECS || String(Math.ceil(WAIT_MS / 1000)),
    },
  });
  const url = `http://127.0.0.1:${port}/`;
  // The page itself is the readiness check: it is what the test needs.
  await waitForHttp(url, child, logFile, 120_000);
  return {
    url,
    stop: async () => {
      if (child.exitCode !== null) return;
      const gone = new Promise((r) => child.once('exit', r));
      child.kill('SIGTERM');
      const t = setTimeout(() => child.kill('SIGKILL'), 5000);
      await gone;
      clearTimeout(t);
      fs.closeSync(log);
    },
  };
}

// ---- page helpers ---------------------------------------------------------------------------------
/** The canvas scaled down to 96×64 RGB, for blank checks and comparisons. */
const signature = (page) =>
  page.evaluate(() => {
    const src = document.getElementById('frame');
    const c = document.createElement('canvas');
    c.width = 96;
    c.height = 64;
    const g = c.getContext('2d');
    g.drawImage(src, 0, 0, 96, 64);
    const d = g.getImageData(0, 0, 96, 64).data;
    const out = [];
    for (let i = 0; i < d.length; i += 4) out.push(d[i], d[i + 1], d[i + 2]);
    return out;
  });

/** Mean absolute difference per channel, 0..255. */
const meanDiff = (a, b) => a.reduce((s, x, i) => s + Math.abs(x - b[i]), 0) / a.length;

function notBlank(sig) {
  const n = sig.length / 3;
  const [r0, g0, b0] = sig;
  let differ = 0;
  let sum = 0;
  let sum2 = 0;
  for (let i = 0; i < n; i++) {
    const r = sig[3 * i];
    const g = sig[3 * i + 1];
    const b = sig[3 * i + 2];
    if (Math.abs(r - r0) + Math.abs(g - g0) + Math.abs(b - b0) > 24) differ++;
    const l = 0.2126 * r + 0.7152 * g + 0.0722 * b;
    sum += l;
    sum2 += l * l;
  }
  const std = Math.sqrt(Math.max(0, sum2 / n - (sum / n) ** 2));
  return { coverage: differ / n, std };
}

/** Where the page is before an action: frames shown and server errors seen so far. */
const mark = (page) => page.evaluate(() => ({ frames: window.mmvi.frameCount, errors: window.mmvi.errors.length }));
/** The mark of a freshly loaded page. */
const FRESH = { frames: 0, errors: 0 };

/**
 * Waits for a frame newer than the mark `since` that shows everything the page has sent: a still whose
 * `scene_seq` (the server's scene version) is at least the page's last sent version, with
 * nothing left to send. A server without `scene_seq`: a still, or no new frame for 1.5 s.
 * Returns the last frame's header.
 */
async function settled(page, since, what) {
  let outcome;
  try {
    outcome = await page.waitForFunction(
      ([n, e0]) => {
        const m = window.mmvi;
        // A server error (a refused scene, say) will not turn into a frame: stop waiting.
        if (m.errors.length > e0) return m.errors.at(-1);
        const h = m.lastHeader;
        if (m.frameCount <= n || !h || m.sendPending() || m.conn.state !== 'ready') return false;
        if (Number.isFinite(h.scene_seq)) return h.still && h.scene_seq >= m.sentSeq;
        return h.still || performance.now() - m.lastFrameAt > 1500;
      },
      [since.frames, since.errors],
      { timeout: WAIT_MS, polling: 100 },
    );
  } catch (e) {
    const info = await page.evaluate(() => ({
      frames: window.mmvi.frameCount,
      last: window.mmvi.lastHeader,
      sentSeq: window.mmvi.sentSeq,
      state: window.mmvi.conn?.state,
      toasts: [...document.querySelectorAll('.toast')].map((t) => t.textContent),
    }));
    throw new Error(`no new settled frame ${what}: ${JSON.stringify(info)} (${e.message.split('\n')[0]})`);
  }
  const value = await outcome.jsonValue();
  if (value && typeof value === 'object') throw new Error(`the server answered ${what} with an error: ${value.code}: ${value.message}`);
  // Let the last decode land on the canvas.
  await page.waitForTimeout(150);
  return page.evaluate(() => window.mmvi.lastHeader);
}

/** A drag with the mouse, or with one finger on a touch device (through CDP touch events). */
async function drag(page, cdp, from, to, steps = 12) {
  if (!cdp) {
    await page.mouse.move(from.x, from.y);
    await page.mouse.down();
    for (let i = 1; i <= steps; i++) await page.mouse.move(from.x + ((to.x - from.x) * i) / steps, from.y + ((to.y - from.y) * i) / steps);
    await page.mouse.up();
    return;
  }
  const pt = (x, y) => [{ x: Math.round(x), y: Math.round(y), id: 1 }];
  await cdp.send('Input.dispatchTouchEvent', { type: 'touchStart', touchPoints: pt(from.x, from.y) });
  for (let i = 1; i <= steps; i++) {
    await cdp.send('Input.dispatchTouchEvent', { type: 'touchMove', touchPoints: pt(from.x + ((to.x - from.x) * i) / steps, from.y + ((to.y - from.y) * i) / steps) });
  }
  await cdp.send('Input.dispatchTouchEvent', { type: 'touchEnd', touchPoints: [] });
}

async function tap(page, cdp, selector) {
  if (!cdp) return page.click(selector);
  return page.tap(selector);
}

const WEB_MIME = { '.html': 'text/html; charset=utf-8', '.js': 'text/javascript; charset=utf-8', '.css': 'text/css; charset=utf-8', '.json': 'application/json', '.svg': 'image/svg+xml', '.png': 'image/png' };

/** A browser context; with MMVI_BROWSER_WEB its page files come from that folder. */
async function newContext(options) {
  const context = await browser.newContext(options);
  // The page gives a screenshot's still 60 s by default before it gives up on it; on a loaded
  // machine a still can take longer. The test waits on the still itself (the /api/render
  // response, the download), bounded by WAIT_MS, and gives the page as long
  // (`window.MMVI_STILL_TIMEOUT_MS`, web/README.md).
  await context.addInitScript((waitMs) => {
    window.MMVI_STILL_TIMEOUT_MS = waitMs;
  }, WAIT_MS);
  if (WEB_DIR) {
    await context.route(
      (url) => url.href.startsWith(server.url) && !url.pathname.startsWith('/api/') && url.pathname !== '/ws',
      async (route) => {
        const p = new URL(route.request().url()).pathname;
        const file = path.resolve(WEB_DIR, '.' + (p === '/' ? '/index.html' : p));
        if (!file.startsWith(WEB_DIR + path.sep) || !fs.existsSync(file)) return route.fulfill({ status: 404, body: 'not found' });
        return route.fulfill({ status: 200, contentType: WEB_MIME[path.extname(file)] || 'application/octet-stream', body: fs.readFileSync(file) });
      },
    );
  }
  return context;
}

function pngSize(buf) {
  assert.deepEqual([...buf.subarray(0, 8)], [0x89, 0x50, 0x4e, 0x47, 0x0d, 0x0a, 0x1a, 0x0a], 'PNG signature');
  assert.equal(buf.subarray(12, 16).toString('ascii'), 'IHDR');
  return { width: buf.readUInt32BE(16), height: buf.readUInt32BE(20) };
}

// ---- the test -------------------------------------------------------------------------------------
const VIEWPORTS = [
  { name: 'desktop', context: { viewport: { width: 1280, height: 800 }, deviceScaleFactor: 1 } },
  { name: 'phone', context: { viewport: { width: 390, height: 844 }, deviceScaleFactor: 3, isMobile: true, hasTouch: true } },
];

let server;
let browser;

before(async () => {
  if (!fs.existsSync(CHROMIUM)) throw new Error(`${CHROMIUM} is missing: apt-get install chromium (tests/browser/run does)`);
  server = await startServer();
  // playwright-core gives every launch a fresh, temporary --user-data-dir.
  browser = await chromium.launch({
    executablePath: CHROMIUM,
    headless: true,
    args: [
      '--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run', '--disable-background-networking', '--disable-component-update', '--disable-sync',
      // Page files fulfilled by the test have no address: Chromium would then block their
      // WebSocket to 127.0.0.1 as a request into the local network.
      ...(WEB_DIR ? ['--disable-features=LocalNetworkAccessChecks'] : []),
    ],
  });
});

after(async () => {
  await browser?.close();
  await server?.stop();
});

for (const vp of VIEWPORTS) {
  describe(`viewer at ${vp.context.viewport.width}×${vp.context.viewport.height} (${vp.name})`, () => {
    let context;
    let page;
    let cdp = null;
    const errors = [];
    const shot = (step) => page.screenshot({ path: path.join(ART, `${vp.name}-${step}.png`) });
    // Toggles the panel with its button until it is `closed` (or open). A tap right after a
    // touch drag can be taken as part of the gesture and change nothing, so the helper waits
    // for the page's class to flip and taps again if it did not (at most 3 taps).
    const setPanel = async (closed) => {
      const isClosed = () => page.evaluate(() => document.body.classList.contains('panel-closed'));
      for (let i = 0; i < 3 && (await isClosed()) !== closed; i++) {
        await tap(page, cdp, '#btn-panel');
        await page
          .waitForFunction((c) => document.body.classList.contains('panel-closed') === c, closed, { timeout: 3000 })
          .catch(() => {});
      }
      assert.equal(await isClosed(), closed, `the panel did not ${closed ? 'close' : 'open'} after 3 taps`);
      await page.waitForTimeout(350); // the sheet slides (Playwright's clicks also wait until stable)
    };
    const openPanel = async () => {
      if (await page.evaluate(() => document.body.classList.contains('panel-closed'))) await setPanel(false);
    };
    const closePanelOnPhone = async () => {
      if (vp.name === 'phone' && !(await page.evaluate(() => document.body.classList.contains('panel-closed')))) {
        await setPanel(true);
      }
    };

    before(async () => {
      context = await newContext({ ...vp.context, acceptDownloads: true });
      page = await context.newPage();
      page.on('pageerror', (e) => errors.push(`pageerror: ${e.message}`));
      page.on('console', (m) => m.type() === 'error' && errors.push(`console: ${m.text()}`));
      if (vp.context.hasTouch) cdp = await context.newCDPSession(page);
    });

    after(async () => {
      fs.writeFileSync(path.join(ART, `${vp.name}-console.log`), errors.join('\n') + '\n');
      await context?.close();
    });

    test('the page loads and a frame appears', STEP_TIMEOUT, async () => {
      // `#a=standard`: the fast renderer for the steps that need no lights (the server's
      // default, deferred, is used for the light step below).
      await page.goto(`${server.url}?scale=${SCALE}#a=standard`);
      await settled(page, FRESH, 'after loading the page');
      assert.equal(await page.locator('#res-scale').inputValue(), String(SCALE), 'the resolution setting follows ?scale=');
      const sig = await signature(page);
      const { coverage, std } = notBlank(sig);
      await shot('1-first-frame');
      assert.ok(coverage > 0.01 && std > 2, `the canvas looks blank (coverage ${coverage.toFixed(3)}, std ${std.toFixed(2)})`);
      assert.equal(await page.evaluate(() => window.mmvi.conn.state), 'ready');
      assert.ok(await page.locator('.tf-editor').count() >= 1, 'a transfer-function editor per modality');
      // hello names the link's algorithm, so even the very first frame is rendered by it.
      assert.equal(await page.locator('#stats').isHidden(), true, 'the statistics overlay starts off');
      // The jargon has tooltips.
      const tips = await page.evaluate(() => Object.fromEntries([...document.querySelectorAll('.row .label.has-tip')].map((l) => [l.textContent, l.title])));
      for (const k of ['Layers', 'Light entry', 'Light samples', 'Phase g']) assert.ok((tips[k] || '').length > 30, `a tooltip for ${k}: ${JSON.stringify(tips)}`);
      const first = await page.evaluate(() => window.mmvi.frameLog[0]);
      assert.equal(first.algorithm, 'standard', `the first frame after #a=standard: ${JSON.stringify(first)}`);
      assert.deepEqual(errors, [], 'no script errors');
    });

    test('a drag on the view changes the frame', STEP_TIMEOUT, async () => {
      const before = await signature(page);
      const az0 = await page.evaluate(() => window.mmvi.state.camera.azimuth_deg);
      const n = await mark(page);
      const box = await page.locator('#viewport').boundingBox();
      const c = { x: box.x + box.width / 2, y: box.y + box.height / 2 };
      await drag(page, cdp, { x: c.x - 60, y: c.y }, { x: c.x + 60, y: c.y + 25 });
      await settled(page, n, 'after a drag');
      await shot('2-after-drag');
      const az1 = await page.evaluate(() => window.mmvi.state.camera.azimuth_deg);
      assert.notEqual(az1, az0, 'the camera moved');
      const d = meanDiff(before, await signature(page));
      assert.ok(d > 0.5, `the frame did not change (mean difference ${d.toFixed(3)})`);
    });

    test('a pan moves the view and the server takes camera.target', STEP_TIMEOUT, async () => {
      const before = await signature(page);
      const n = await mark(page);
      const box = await page.locator('#viewport').boundingBox();
      const c = { x: box.x + box.width / 2, y: box.y + box.height / 2 };
      if (!cdp) {
        // Shift + left drag pans.
        await page.keyboard.down('Shift');
        await drag(page, cdp, { x: c.x - 40, y: c.y }, { x: c.x + 60, y: c.y + 30 });
        await page.keyboard.up('Shift');
      } else {
        // Two fingers moving together pan.
        const two = (dx, dy) => [
          { x: Math.round(c.x - 40 + dx), y: Math.round(c.y + dy), id: 1 },
          { x: Math.round(c.x + 40 + dx), y: Math.round(c.y + dy), id: 2 },
        ];
        await cdp.send('Input.dispatchTouchEvent', { type: 'touchStart', touchPoints: two(0, 0) });
        for (let i = 1; i <= 10; i++) await cdp.send('Input.dispatchTouchEvent', { type: 'touchMove', touchPoints: two(8 * i, 4 * i) });
        await cdp.send('Input.dispatchTouchEvent', { type: 'touchEnd', touchPoints: [] });
      }
      // settled() fails if the server refuses the scene: the real server must take the pan.
      await settled(page, n, 'after a pan');
      await shot('2a-after-pan');
      const cam = await page.evaluate(() => ({ target: window.mmvi.state.camera.target, pan: window.mmvi.caps?.pan }));
      assert.ok(Array.isArray(cam.target) && cam.target.some((x) => Math.abs(x) > 1e-3), `the pan target moved: ${JSON.stringify(cam)}`);
      const d = meanDiff(before, await signature(page));
      assert.ok(d > 0.5, `the frame did not change after a pan (mean difference ${d.toFixed(3)})`);
    });

    test('a two-finger pinch zooms', STEP_TIMEOUT, async (t) => {
      if (!cdp) return t.skip('touch only');
      const d0 = await page.evaluate(() => window.mmvi.state.camera.distance);
      const box = await page.locator('#viewport').boundingBox();
      const cx = box.x + box.width / 2;
      const cy = box.y + box.height / 2;
      const n = await mark(page);
      const two = (s) => [
        { x: Math.round(cx - s), y: Math.round(cy), id: 1 },
        { x: Math.round(cx + s), y: Math.round(cy), id: 2 },
      ];
      await cdp.send('Input.dispatchTouchEvent', { type: 'touchStart', touchPoints: two(40) });
      for (let s = 50; s <= 120; s += 10) await cdp.send('Input.dispatchTouchEvent', { type: 'touchMove', touchPoints: two(s) });
      await cdp.send('Input.dispatchTouchEvent', { type: 'touchEnd', touchPoints: [] });
      await settled(page, n, 'after a pinch');
      const d1 = await page.evaluate(() => window.mmvi.state.camera.distance);
      assert.ok(d1 < d0 * 0.6, `spreading two fingers moves closer (${d0} -> ${d1})`);
      await shot('2b-after-pinch');
    });

    test('adding a light changes the frame', STEP_TIMEOUT, async () => {
      await openPanel();
      // `standard` has no lights (a headlight only): use a renderer that has them.
      const { algorithm, offered } = await page.evaluate(() => ({ algorithm: window.mmvi.state.algorithm, offered: window.mmvi.volume.algorithms || [] }));
      const switched = algorithm === 'standard';
      // Lights do nothing in standard, and the lights panel says so.
      assert.equal(await page.locator('#lights-note').isVisible(), switched, 'the lights panel says whether lights take effect');
      if (switched) {
        const pick = offered.includes('deferred') ? 'deferred' : 'reference';
        const n = await mark(page);
        await tap(page, cdp, `#algorithm label:has(input[value=${pick}])`);
        await settled(page, n, `after switching to ${pick}`);
      }
      const before = await signature(page);
      const lights0 = await page.evaluate(() => window.mmvi.state.lights.length);
      const n = await mark(page);
      await tap(page, cdp, '#btn-add-light');
      await settled(page, n, 'after adding a light');
      await shot('3-light-added');
      assert.equal(await page.locator('#lights-note').isVisible(), false, 'no note with a renderer that has lights');
      assert.equal(await page.evaluate(() => window.mmvi.state.lights.length), lights0 + 1);
      assert.equal(await page.locator('.light-card').count(), lights0 + 1);
      const d = meanDiff(before, await signature(page));
      assert.ok(d > 0.5, `the frame did not change (mean difference ${d.toFixed(3)})`);
      if (switched) {
        // Back to the fast renderer for the steps that do not need lights.
        const m = await mark(page);
        await tap(page, cdp, '#algorithm label:has(input[value=standard])');
        await settled(page, m, 'after switching back to standard');
      }
    });

    test('dragging on a light\'s gizmo turns the light', STEP_TIMEOUT, async () => {
      await openPanel();
      const gizmo = page.locator('.light-card').last().locator('.gizmo');
      await gizmo.scrollIntoViewIfNeeded();
      const before = await page.evaluate(() => window.mmvi.state.lights.at(-1));
      const box = await gizmo.boundingBox();
      const n = await mark(page);
      // From the upper right of the sphere to its lower left.
      await drag(page, cdp, { x: box.x + box.width * 0.7, y: box.y + box.height * 0.3 }, { x: box.x + box.width * 0.25, y: box.y + box.height * 0.75 }, 6);
      await settled(page, n, 'after turning a light');
      const afterLight = await page.evaluate(() => window.mmvi.state.lights.at(-1));
      const moved = Math.abs(afterLight.azimuth_deg - before.azimuth_deg) + Math.abs(afterLight.elevation_deg - before.elevation_deg);
      assert.ok(moved > 10, `the light turned (${JSON.stringify(before)} -> ${JSON.stringify(afterLight)})`);
      await shot('3b-light-turned');
    });

    test('show lights puts an arrow on the edge for a light outside the view; orientation, scale bar and legend over the view', STEP_TIMEOUT, async () => {
      await openPanel();
      if (!(await page.locator('#show-lights').isChecked())) await tap(page, cdp, 'label:has(#show-lights)');
      assert.equal(await page.locator('#show-lights').isChecked(), true);
      const cam0 = await page.evaluate(() => window.mmvi.state.camera);
      // From the subject's right (azimuth 0, elevation 0), as close as the viewer goes: the
      // lights (a directional one is drawn 1.35 radii out) leave the view.
      const seen = await page.evaluate(() => {
        const m = window.mmvi;
        if (!m.state.lights.length) m.state.lights = [{ type: 'directional', azimuth_deg: 20, elevation_deg: 40, distance: 3, color: [1, 0.5, 0.2], intensity: 1 }];
        m.state.camera = { ...m.state.camera, azimuth_deg: 0, elevation_deg: 0, distance: 1.05, target: [0, 0, 0] };
        m.debugChanged();
        const c = document.getElementById('markers');
        const k = c.width / c.clientWidth;
        const g = c.getContext('2d');
        const alphaAt = (x, y) => g.getImageData(Math.round(x * k), Math.round(y * k), 1, 1).data[3];
        const a = document.getElementById('annotations');
        const ad = a.getContext('2d').getImageData(0, 0, a.width, a.height).data;
        let painted = 0;
        for (let i = 3; i < ad.length; i += 4) if (ad[i] > 0) painted++;
        return { marks: m.lightMarks.map((x) => ({ ...x, alpha: alphaAt(x.x, x.y) })), w: c.clientWidth, h: c.clientHeight, drawn: m.drawnAnnotations, painted };
      });
      await shot('3b-edge-arrows');
      const out = seen.marks.filter((x) => !x.inside);
      assert.ok(out.length >= 1, `a light outside the view: ${JSON.stringify(seen.marks)}`);
      for (const x of out) {
        const onEdge = Math.min(x.x, x.y, seen.w - x.x, seen.h - x.y);
        assert.ok(Math.abs(onEdge - 16) < 1, `the arrow sits on the edge: ${JSON.stringify(x)}`);
        assert.ok(x.alpha > 0, `the arrow is drawn: ${JSON.stringify(x)}`);
      }
      // Orientation from the subject's right: anterior on the right, superior at the top.
      assert.deepEqual(seen.drawn?.letters, { right: 'A', left: 'P', top: 'S', bottom: 'I', toward: 'R' });
      assert.ok(seen.drawn.bar && seen.drawn.bar.px > 10, `a scale bar: ${JSON.stringify(seen.drawn.bar)}`);
      assert.match(seen.drawn.bar.text, /^[\d.]+ (µm|mm|cm|m)$/);
      assert.ok(seen.drawn.legend.length >= 1, 'a legend entry per visible modality');
      assert.ok(seen.painted > 100, 'the annotations are drawn over the view');
      // Back to the camera before, lights hidden again.
      const n = await mark(page);
      await page.evaluate((c) => {
        window.mmvi.state.camera = c;
        window.mmvi.debugChanged();
      }, cam0);
      await tap(page, cdp, 'label:has(#show-lights)');
      await settled(page, n, 'after putting the camera back');
    });

    test('editing a transfer-function point changes the frame', STEP_TIMEOUT, async () => {
      await openPanel();
      const editor = page.locator('.tf-editor').first();
      await editor.scrollIntoViewIfNeeded();
      await page.waitForTimeout(200);
      const before = await signature(page);
      const name = await editor.getAttribute('data-modality');
      // The second interior point: drag it to full opacity.
      const { from, to, alpha0 } = await page.evaluate((m) => {
        const ed = window.mmvi.editors.get(m);
        const i = Math.min(2, ed.points.length - 2);
        const r = ed.canvas.getBoundingClientRect();
        const p = ed.pointClientXY(i);
        return { from: p, to: { x: p.x, y: r.top + 6 }, alpha0: ed.points[i][4] };
      }, name);
      const n = await mark(page);
      await drag(page, cdp, from, to, 8);
      await settled(page, n, 'after editing a transfer-function point');
      await shot('4-tf-edited');
      const alpha1 = await page.evaluate((m) => Math.max(...window.mmvi.state.tfs[m].points.map((p) => p[4])), name);
      assert.ok(alpha1 > alpha0 + 0.3, `the point's opacity went up (${alpha0} -> ${alpha1})`);
      const d = meanDiff(before, await signature(page));
      assert.ok(d > 0.5, `the frame did not change (mean difference ${d.toFixed(3)})`);
    });

    test('undo restores a transfer-function edit, redo brings it back; a click adds a point on the curve; reset', STEP_TIMEOUT, async () => {
      await openPanel();
      const editor = page.locator('.tf-editor').first();
      await editor.scrollIntoViewIfNeeded();
      const name = await editor.getAttribute('data-modality');
      const tfOf = () => page.evaluate((m) => window.mmvi.state.tfs[m].points, name);
      const undo = async () => (cdp ? tap(page, cdp, '#btn-undo') : page.keyboard.press('Control+z'));
      const redo = async () => (cdp ? tap(page, cdp, '#btn-redo') : page.keyboard.press('Control+Shift+z'));
      await page.waitForTimeout(700); // a new undo step
      const points0 = await tfOf();
      const sig0 = await signature(page);
      // An edit: the first interior point to full opacity.
      const { from, to } = await page.evaluate((m) => {
        const ed = window.mmvi.editors.get(m);
        const r = ed.canvas.getBoundingClientRect();
        const p = ed.pointClientXY(1);
        return { from: p, to: { x: p.x + 10, y: r.top + 6 } };
      }, name);
      let n = await mark(page);
      await drag(page, cdp, from, to, 8);
      await settled(page, n, 'after a transfer-function edit');
      const points1 = await tfOf();
      assert.notDeepEqual(points1, points0, 'the edit changed the curve');
      const sig1 = await signature(page);
      await page.waitForTimeout(700);
      // Undo: the curve, and the frame, as before the edit.
      if (!cdp) await page.locator('#viewport').click({ position: { x: 5, y: 5 } }).catch(() => {});
      n = await mark(page);
      await undo();
      await settled(page, n, 'after undo');
      assert.deepEqual(await tfOf(), points0, 'undo restored the curve');
      const sigU = await signature(page);
      assert.ok(meanDiff(sigU, sig0) < meanDiff(sigU, sig1), 'the frame after undo is the one before the edit');
      await shot('4b-after-undo');
      n = await mark(page);
      await redo();
      await settled(page, n, 'after redo');
      assert.deepEqual(await tfOf(), points1, 'redo brought the edit back');
      await page.waitForTimeout(700);

      // A click on empty space, high up in the editor: a point on the curve at that value.
      const spot = await page.evaluate((m) => {
        const ed = window.mmvi.editors.get(m);
        const r = ed.canvas.getBoundingClientRect();
        const xs = ed.points.map((p) => p[0]);
        let v = 0.5;
        for (let k = 0.15; k <= 0.85; k += 0.05) if (xs.every((x) => Math.abs(x - k) > 0.06)) { v = k; break; }
        const pad = 7;
        return { v, x: r.left + pad + v * (r.width - 2 * pad), y: r.top + 8 };
      }, name);
      const before = await tfOf();
      n = await mark(page);
      if (cdp) await page.touchscreen.tap(spot.x, spot.y);
      else await page.mouse.click(spot.x, spot.y);
      await settled(page, n, 'after a click in the editor');
      const after = await tfOf();
      assert.equal(after.length, before.length + 1, 'one point added');
      const added = after.find((p) => !before.some((q) => q[0] === p[0]));
      const curve = await page.evaluate(([pts, v]) => {
        // The curve's opacity at v, linear between the points as tf.js evaluates it.
        for (let i = 1; i < pts.length; i++) if (pts[i][0] >= v) {
          const [a, b] = [pts[i - 1], pts[i]];
          const t = (v - a[0]) / Math.max(1e-9, b[0] - a[0]);
          return a[4] + t * (b[4] - a[4]);
        }
        return pts.at(-1)[4];
      }, [before, added[0]]);
      assert.ok(Math.abs(added[4] - curve) < 2e-3, `the new point sits on the curve (opacity ${added[4]}, curve ${curve}), not at the click height`);
      await page.waitForTimeout(700);

      // Reset transfer functions: the volume's defaults; undo brings the edits back.
      const defaults = await page.evaluate(() => window.mmvi.defaultTfs());
      n = await mark(page);
      await tap(page, cdp, '#btn-reset-tf');
      await settled(page, n, 'after resetting the transfer functions');
      assert.deepEqual(await page.evaluate(() => window.mmvi.state.tfs), defaults);
      n = await mark(page);
      await undo();
      await settled(page, n, 'after undoing the reset');
      assert.deepEqual(await tfOf(), after, 'undo brought the edited curve back');
    });

    test('a preset, the opacity slider and solo change the frame', STEP_TIMEOUT, async () => {
      await openPanel();
      const editor = page.locator('.tf-editor').first();
      await editor.scrollIntoViewIfNeeded();
      const name = await editor.getAttribute('data-modality');
      const presets = await editor.locator('.tissue-preset option').evaluateAll((os) => os.map((o) => o.value).filter(Boolean));
      assert.ok(presets.length >= 1, 'presets offered');
      const pick = presets.includes('CT bone') ? 'CT bone' : presets[0];
      let before = await signature(page);
      let n = await mark(page);
      await editor.locator('.tissue-preset').selectOption(pick);
      await settled(page, n, `after the preset ${pick}`);
      await shot(`4c-preset`);
      let d = meanDiff(before, await signature(page));
      assert.ok(d > 0.5, `the preset ${pick} changed the frame (mean difference ${d.toFixed(3)})`);

      // Opacity slider: the scene's opacities scale, the curve stays.
      const curve = await page.evaluate((m) => window.mmvi.state.tfs[m].points, name);
      before = await signature(page);
      n = await mark(page);
      await editor.locator('.opacity-slider').evaluate((e) => {
        e.value = '0.05';
        e.dispatchEvent(new Event('input', { bubbles: true }));
        e.dispatchEvent(new Event('change', { bubbles: true }));
      });
      await settled(page, n, 'after the opacity slider');
      const tf = await page.evaluate((m) => window.mmvi.state.tfs[m], name);
      assert.equal(tf.opacity, 0.05);
      assert.deepEqual(tf.points, curve, 'the curve is unchanged');
      d = meanDiff(before, await signature(page));
      assert.ok(d > 0.5, `lower opacity changed the frame (mean difference ${d.toFixed(3)})`);

      // Solo: only this modality; again: the others as before.
      const vis = () => page.evaluate(() => Object.fromEntries(Object.entries(window.mmvi.state.tfs).map(([k, v]) => [k, v.visible !== false])));
      const vis0 = await vis();
      n = await mark(page);
      await tap(page, cdp, `.tf-editor[data-modality="${name}"] .solo-btn`);
      await settled(page, n, 'after solo');
      const soloed = await vis();
      assert.ok(Object.entries(soloed).every(([k, v]) => v === (k === name)), `only ${name} visible: ${JSON.stringify(soloed)}`);
      assert.equal(await editor.locator('.solo-btn').getAttribute('aria-pressed'), 'true');
      n = await mark(page);
      await tap(page, cdp, `.tf-editor[data-modality="${name}"] .solo-btn`);
      await settled(page, n, 'after solo again');
      assert.deepEqual(await vis(), vis0, 'visibility as before the solo');
    });

    test('a label modality gets a label list, and a label toggle hides one label', STEP_TIMEOUT, async (t) => {
      await openPanel();
      const editor = page.locator('.label-editor').first();
      if (!(await editor.count())) {
        t.skip('this volume has no label modality');
        return;
      }
      await editor.scrollIntoViewIfNeeded();
      const name = await editor.getAttribute('data-modality');
      assert.equal(await editor.locator('select.preset').count(), 0, 'no colour maps for labels');
      const rows = await editor.locator('.label-row').evaluateAll((rs) =>
        rs.map((r) => ({ value: r.dataset.value, on: r.querySelector('input[type=checkbox]').checked, text: r.querySelector('.label-value').textContent, name: r.querySelector('.label-name').textContent, voxels: +(/(\d+) voxels/.exec(r.title)?.[1] ?? -1) })),
      );
      assert.ok(rows.length >= 2, `labels listed: ${JSON.stringify(rows)}`);
      for (const r of rows) assert.match(r.text, /^-?\d+$/, 'label values are integers');
      // Solo the labels so that the frame shows only them, then hide the largest label.
      let n = await mark(page);
      await tap(page, cdp, `.tf-editor[data-modality="${name}"] .solo-btn`);
      await settled(page, n, 'after solo on the labels');
      // The visible label with the most voxels (the demo's scene shows only some of its labels).
      const target = rows.filter((r) => r.on).sort((a, b) => b.voxels - a.voxels)[0];
      assert.ok(target, `a visible label: ${JSON.stringify(rows)}`);
      const box = `.label-editor[data-modality="${name}"] .label-row[data-value="${target.value}"] input[type=checkbox]`;
      assert.equal(await page.locator(box).isChecked(), true, `${target.name} starts visible`);
      const before = await signature(page);
      await shot('4d-labels');
      n = await mark(page);
      await tap(page, cdp, box);
      await settled(page, n, `after hiding ${target.name}`);
      await shot('4e-label-hidden');
      assert.equal(await page.locator(box).isChecked(), false);
      const alpha = await page.evaluate(([m, v]) => {
        const mod = window.mmvi.volume.modalities.find((x) => x.name === m);
        const [lo, hi] = mod.range;
        const x = (v - lo) / (hi - lo);
        // The step function at the label's value: its opacity.
        const pts = window.mmvi.state.tfs[m].points;
        let a = pts[0][4];
        for (const p of pts) if (p[0] <= x + 1e-9) a = p[4];
        return a;
      }, [name, +target.value]);
      assert.equal(alpha, 0, 'the hidden label has no opacity in the scene');
      const d = meanDiff(before, await signature(page));
      // Renders are deterministic, so any difference is the label going; a small label at the
      // test's low resolution changes few pixels (0.15 on the phone for the demo's label 6).
      assert.ok(d > 0.05, `hiding ${target.name} changed the frame (mean difference ${d.toFixed(3)})`);
      // Back: the label and the others' visibility (two undo steps).
      n = await mark(page);
      await tap(page, cdp, '#btn-undo');
      await tap(page, cdp, '#btn-undo');
      await settled(page, n, 'after undoing the label toggle and the solo');
      assert.equal(await page.locator(box).isChecked(), true);
    });

    test('a slice view shows the value under the cursor', STEP_TIMEOUT, async (t) => {
      if (SERVER === 'mock') {
        t.skip('the mock server cuts no slices (the page closes the slice views on its unknown_type)');
        return;
      }
      await closePanelOnPhone();
      const open = await page.evaluate(() => !document.getElementById('slices').hidden);
      assert.equal(open, vp.name !== 'phone', 'the slice views start open on a desktop, closed on a phone');
      if (!open) await tap(page, cdp, '#btn-slices');
      // Every pane gets its slice from the server.
      await page.waitForFunction(() => [...document.querySelectorAll('#slices .slice-pane')].every((p) => p.dataset.ready === 'true'), null, { timeout: WAIT_MS, polling: 100 });
      await shot('4f-slices');
      const pane = page.locator('#slices .slice-pane[data-axis="axial"] canvas');
      const r = await pane.boundingBox();
      assert.ok(r && r.width > 10 && r.height > 10, `the axial pane has an image: ${JSON.stringify(r)}`);
      const [u, v] = [0.3, 0.6];
      const at = { x: r.x + u * r.width, y: r.y + v * r.height };
      // A click (a tap on the phone) moves the crosshair there: the other two panes follow.
      const before = await page.evaluate(() => window.mmvi.slices.crosshair);
      if (cdp) await page.touchscreen.tap(at.x, at.y);
      else await page.mouse.click(at.x, at.y);
      const cross = await page.evaluate(() => window.mmvi.slices.crosshair);
      assert.ok(Math.abs(cross[0] - (1 - u)) < 0.02 && Math.abs(cross[1] - (1 - v)) < 0.02, `axial: x = 1 − u, y = 1 − v: ${JSON.stringify(cross)}`);
      assert.equal(cross[2], before[2], 'the axial slice itself stays');
      await page.waitForFunction(
        (c) => {
          const pos = (a) => +document.querySelector(`#slices .slice-pane[data-axis="${a}"]`).dataset.position;
          return Math.abs(pos('coronal') - c[1]) < 1e-9 && Math.abs(pos('sagittal') - c[0]) < 1e-9;
        },
        cross,
        { timeout: WAIT_MS, polling: 100 },
      );
      // The value under the cursor (on the phone, where it was tapped: the crosshair).
      const hover = { x: r.x + 0.55 * r.width, y: r.y + 0.4 * r.height };
      if (!cdp) await page.mouse.move(hover.x, hover.y);
      const want = cdp ? cross : await page.evaluate(([a, b]) => {
        const c = window.mmvi.slices.crosshair;
        return [1 - a, 1 - b, c[2]];
      }, [0.55, 0.4]);
      const readout = await (
        await page.waitForFunction(
          (w) => {
            const ro = window.mmvi.slices.readout;
            return ro && ro.point.every((x, i) => Math.abs(x - w[i]) < 0.02) && ro;
          },
          want,
          { timeout: WAIT_MS, polling: 100 },
        )
      ).jsonValue();
      assert.equal(readout.source, cdp ? 'crosshair' : 'cursor');
      await shot('4g-slice-readout');
      // The readout says what the probe endpoint says at that point, modality by modality.
      const id = await page.evaluate(() => window.mmvi.volumeId);
      const q = readout.point.map((x, i) => `${'xyz'[i]}=${x}`).join('&');
      const res = await fetch(new URL(`api/volumes/${id}/probe?${q}`, server.url));
      assert.equal(res.status, 200, await res.clone().text());
      const probe = await res.json();
      assert.deepEqual(readout.values.map((x) => x.name), probe.values.map((x) => x.name));
      assert.ok(probe.values.length >= 1);
      const shown = await page.evaluate(() => Object.fromEntries([...document.querySelectorAll('#slice-readout dd')].map((d) => [d.dataset.modality, d.textContent])));
      for (const [i, p] of probe.values.entries()) {
        const got = readout.values[i];
        assert.ok(Math.abs(got.value - p.value) < 1e-9, `${p.name}: ${got.value} vs the probe's ${p.value}`);
        assert.equal(got.label_name, p.label_name, p.name);
        const text = shown[p.name];
        if (p.labels) assert.ok(text.startsWith(String(p.label)) || text === `label ${p.label}`, `${p.name}: "${text}" names label ${p.label}`);
        else assert.ok(Math.abs(parseFloat(text) - p.value) <= Math.max(1e-6, Math.abs(p.value) * 1e-3), `${p.name}: "${text}" shows ${p.value}`);
        if (p.unit) assert.ok(text.endsWith(` ${p.unit}`), `${p.name}: "${text}" has its unit ${p.unit}`);
      }
      if (vp.name === 'phone') await tap(page, cdp, '#btn-slices'); // the view back to its size
    });

    // ---- clipping (docs: web/README.md, "Clipping") -------------------------------------------
    const openClipCard = async () => {
      await openPanel();
      await page.evaluate(() => {
        const c = document.getElementById('card-clip');
        c.open = true;
        c.scrollIntoView({ block: 'start' });
      });
    };
    const clipOfLink = () =>
      page.evaluate(async () => {
        const { decodeHash } = await import(new URL('js/scene.js', document.baseURI).href);
        return decodeHash(location.hash).scene?.clip ?? null;
      });

    test('crop box: x max to 50 % in the Clipping panel changes the frame, and the link carries the clip', STEP_TIMEOUT, async () => {
      await openClipCard();
      // Opening the card changes no scene: wait for the still of what was sent so far.
      await page.waitForFunction(() => {
        const m = window.mmvi;
        return m.lastHeader?.still && !m.sendPending() && !(m.lastHeader.scene_seq < m.sentSeq);
      }, null, { timeout: WAIT_MS, polling: 100 });
      await page.waitForTimeout(150);
      const before = await signature(page);
      const n = await mark(page);
      const input = page.locator('input[data-clip="xmax"]');
      await input.fill('50');
      await input.press('Enter');
      await page.evaluate(() => document.activeElement?.blur());
      await settled(page, n, 'after moving the crop box’s x max to 50 %');
      const clip = await page.evaluate(() => window.mmvi.state.clip);
      assert.deepEqual(clip.box, [[0, 0, 0], [0.5, 1, 1]], 'x max is 50 %');
      const sent = await page.evaluate(() => window.mmvi.scene().clip);
      assert.deepEqual(sent, { box: [[0, 0, 0], [0.5, 1, 1]], planes: [] }, 'the scene sent carries the whole clip');
      const diff = meanDiff(before, await signature(page));
      console.log(`# ${vp.name}: the crop box at x max 50 % changes the frame by ${diff.toFixed(2)} (mean per channel, 0..255)`);
      await shot('9a-crop-box');
      // The mock only drops the spheres whose centre is cut away: a smaller change.
      assert.ok(diff > (SERVER === 'mock' ? 0.1 : 1), `the frame hardly changed (${diff.toFixed(2)})`);
      assert.equal(await page.locator('#clip-summary').textContent(), 'x 0–50 %');
      await page.waitForTimeout(500); // the hash is written 300 ms after the last change
      assert.deepEqual(await clipOfLink(), { box: [[0, 0, 0], [0.5, 1, 1]], planes: [] }, 'the link carries the clip');
      if (vp.name === 'phone') return; // the desktop run covers the reload
      await page.reload();
      await settled(page, FRESH, 'after reloading with a clip in the link');
      assert.deepEqual(await page.evaluate(() => window.mmvi.state.clip.box), [[0, 0, 0], [0.5, 1, 1]], 'a reload restores the clip');
      assert.equal(await page.locator('input[data-clip="xmax"]').inputValue(), '50', 'and the panel shows it');
    });

    test('a crop box cuts the volume and its shadow in deferred and reference alike (POST /api/render, 64×64)', STEP_TIMEOUT, async (t) => {
      if (vp.name === 'phone') return t.skip('the desktop run covers the renderers');
      if (SERVER === 'mock') return t.skip('the mock server has no POST /api/render');
      const offered = await page.evaluate(() => window.mmvi.volume.algorithms || []);
      for (const a of ['deferred', 'reference']) assert.ok(offered.includes(a), `the server offers ${a}: ${offered}`);
      // The page's clipped scene (mmvi.scene(): what the page sends), with and without its clip.
      const r = await page.evaluate(async () => {
        const m = window.mmvi;
        const scene = m.scene();
        if (!scene.clip) return { error: 'the page’s scene has no clip' };
        const pixels = async (bytes) => {
          const bm = await createImageBitmap(new Blob([bytes], { type: 'image/png' }), { premultiplyAlpha: 'none', colorSpaceConversion: 'none' });
          const c = new OffscreenCanvas(bm.width, bm.height);
          const g = c.getContext('2d');
          g.drawImage(bm, 0, 0);
          return g.getImageData(0, 0, bm.width, bm.height).data;
        };
        // NAE as the server's tests define it (render::output::nae_rgba8): mean |a − b| over RGB, in [0, 1].
        const nae = (a, b) => {
          let s = 0;
          for (let k = 0; k < a.length; k += 4) s += Math.abs(a[k] - b[k]) + Math.abs(a[k + 1] - b[k + 1]) + Math.abs(a[k + 2] - b[k + 2]);
          return s / 255 / ((a.length / 4) * 3);
        };
        const render = async (algorithm, clip) => {
          const body = { volume: m.volumeId, scene: { ...scene, clip }, algorithm, width: 64, height: 64, format: 'png' };
          const res = await fetch(new URL('api/render', location.href), { method: 'POST', headers: { 'Content-Type': 'application/json' }, body: JSON.stringify(body) });
          if (!res.ok) throw new Error(`${algorithm}: ${res.status} ${await res.text()}`);
          return pixels(new Uint8Array(await res.arrayBuffer()));
        };
        try {
          const img = {};
          for (const a of ['deferred', 'reference']) {
            img[`${a}-clipped`] = await render(a, scene.clip);
            img[`${a}-whole`] = await render(a, null);
          }
          return {
            clip: scene.clip,
            lights: scene.lights.length,
            clipped: nae(img['deferred-clipped'], img['reference-clipped']),
            whole: nae(img['deferred-whole'], img['reference-whole']),
            cutDeferred: nae(img['deferred-clipped'], img['deferred-whole']),
            cutReference: nae(img['reference-clipped'], img['reference-whole']),
          };
        } catch (e) {
          return { error: e.message };
        }
      });
      assert.equal(r.error, undefined, r.error);
      console.log(`# deferred vs reference at 64×64 with the page's scene (${r.lights} light(s)), clip ${JSON.stringify(r.clip)}: NAE ${r.clipped.toFixed(5)} clipped, ${r.whole.toFixed(5)} whole; the clip changes deferred by NAE ${r.cutDeferred.toFixed(4)}, reference by ${r.cutReference.toFixed(4)}`);
      assert.ok(r.lights >= 1, 'a light, so that there is a shadow to cut');
      assert.ok(r.cutDeferred > 0.01 && r.cutReference > 0.01, `the clip changes each renderer a lot (deferred ${r.cutDeferred}, reference ${r.cutReference})`);
      assert.ok(r.clipped <= 0.03, `deferred and reference disagree on the clipped scene: NAE ${r.clipped}`);
      assert.ok(r.clipped <= 2 * r.whole + 0.005, `clipping made deferred worse: NAE ${r.clipped} clipped vs ${r.whole} whole`);
      assert.ok(r.clipped < 0.5 * Math.min(r.cutDeferred, r.cutReference), 'the renderers agree far better than the clip changes them');
    });

    test('a handle drag in the view moves that face of the crop box; a drag elsewhere still orbits (clip)', STEP_TIMEOUT, async () => {
      // From the default view: the steps before this one zoomed, panned and orbited, which can
      // put the handles at the view's edge or off it.
      await closePanelOnPhone();
      const r0 = await mark(page);
      const seq0 = await page.evaluate(() => window.mmvi.sentSeq);
      if (cdp) await tap(page, cdp, '#btn-reset');
      else await page.locator('#btn-reset').click();
      // Wait for the reset's frame when the reset changed the camera (a scene was sent).
      await page.waitForTimeout(0);
      const sent = await page.evaluate((s0) => window.mmvi.sentSeq > s0 || window.mmvi.sendPending(), seq0);
      if (sent) await settled(page, r0, 'after resetting the view');
      await openClipCard();
      // On the phone the sheet covers the view: "show box" keeps the box shown with the sheet closed.
      if (vp.name === 'phone') {
        await page.locator('#show-clip-box').check();
        await closePanelOnPhone();
      }
      await page.waitForFunction(() => window.mmvi.clipHandles.handles().length >= 2, null, { timeout: 5000 });
      const view = await page.locator('#viewport').boundingBox();
      const info = await page.evaluate(() => ({ handles: window.mmvi.clipHandles.handles(), box: window.mmvi.state.clip.box, az: window.mmvi.state.camera.azimuth_deg }));
      // The handle whose axis spans the most screen: the x max face where it can be grabbed.
      const len = (h) => Math.hypot(h.dir[0], h.dir[1]);
      // Only handles well inside the view (away from its edges and the overlays there).
      const inside = (h) => h.x > 0.15 * view.width && h.x < 0.85 * view.width && h.y > 0.15 * view.height && h.y < 0.85 * view.height;
      const grab = info.handles.filter(inside);
      assert.ok(grab.length > 0, `a handle inside the view: ${JSON.stringify(info.handles)}`);
      const hd = grab.find((h) => h.axis === 0 && h.side === 1) || grab.sort((p, q) => len(q) - len(p))[0];
      // Inwards by a quarter of the box (the drag projected on the axis on screen).
      const k = hd.side === 1 ? -0.25 : 0.25;
      const from = { x: view.x + hd.x, y: view.y + hd.y };
      const to = { x: from.x + k * hd.dir[0], y: from.y + k * hd.dir[1] };
      const n = await mark(page);
      await drag(page, cdp, from, to, 10);
      await settled(page, n, 'after dragging a crop box handle');
      const after = await page.evaluate(() => ({ box: window.mmvi.state.clip.box, az: window.mmvi.state.camera.azimuth_deg }));
      await shot('9c-handle-drag');
      const moved = after.box[hd.side][hd.axis] - info.box[hd.side][hd.axis];
      assert.ok(Math.abs(moved - k) < 0.05, `face ${'xyz'[hd.axis]} ${hd.side ? 'max' : 'min'} moved by ${moved.toFixed(3)}, expected about ${k}`);
      for (let s = 0; s < 2; s++) for (let a = 0; a < 3; a++) if (s !== hd.side || a !== hd.axis) assert.equal(after.box[s][a], info.box[s][a], 'only that face moved');
      assert.equal(after.az, info.az, 'the handle drag did not orbit');
      // One undo step per drag (the desktop run; the phone has the button too).
      if (!cdp) {
        await page.locator('#viewport').focus();
        await page.keyboard.press('Control+z');
        assert.deepEqual(await page.evaluate(() => window.mmvi.state.clip.box), info.box, 'one undo takes back the whole drag');
        await page.keyboard.press('Control+Shift+z');
        assert.deepEqual(await page.evaluate(() => window.mmvi.state.clip.box), after.box);
      }
      // A drag away from every handle orbits, as without the box.
      const far = { x: view.x + view.width * 0.08, y: view.y + view.height * 0.5 };
      await drag(page, cdp, far, { x: far.x + 60, y: far.y }, 8);
      const orbit = await page.evaluate(() => ({ box: window.mmvi.state.clip.box, az: window.mmvi.state.camera.azimuth_deg }));
      assert.notEqual(orbit.az, after.az, 'a drag elsewhere orbits');
      assert.deepEqual(orbit.box, after.box, 'and leaves the box alone');
      // Back to no clipping for the steps after this one.
      await openClipCard();
      const m = await mark(page);
      await page.locator('#btn-reset-clip').click();
      if (vp.name === 'phone') await page.locator('#show-clip-box').uncheck();
      await page.evaluate(() => (document.getElementById('card-clip').open = false));
      await settled(page, m, 'after reset clipping');
      assert.equal(await page.evaluate(() => window.mmvi.scene().clip), null, 'reset clipping sends no clip');
      await closePanelOnPhone();
    });

    test('the screenshot button downloads a full-quality PNG at the view\'s resolution', STEP_TIMEOUT, async () => {
      await closePanelOnPhone();
      // The view's pixels (device pixels, at most 2 per CSS pixel), not the live frames'
      // lowered resolution (?scale=).
      const view = await page.evaluate(() => {
        const v = document.getElementById('viewport');
        const dpr = Math.min(window.devicePixelRatio || 1, 2);
        return { w: v.clientWidth * dpr, h: v.clientHeight * dpr, choice: window.mmvi.shotSize, size: window.mmvi.shotPixels() };
      });
      assert.equal(view.choice, 'view', 'screenshots are of the view\'s size by default');
      assert.deepEqual(view.size, { w: Math.round(view.w), h: Math.round(view.h) });
      // A debug build on lavapipe renders a full-size still slowly: this one is of the view's
      // size times the test's resolution scale (any factor is a size the page takes).
      await page.evaluate((k) => (window.mmvi.shotSize = `x${k}`), SCALE);
      const want = { width: Math.round(view.w * SCALE), height: Math.round(view.h * SCALE) };
      // Wait on the events themselves: the server's answer to the still's POST /api/render,
      // then the download (the page falls back to the live still only when that answer is
      // not 200, which the assertion below then names).
      const rendered = SERVER === 'mock' ? null : page.waitForResponse((r) => r.request().method() === 'POST' && new URL(r.url()).pathname.endsWith('/api/render'), { timeout: WAIT_MS });
      const [download] = await Promise.all([page.waitForEvent('download', { timeout: WAIT_MS }), tap(page, cdp, '#btn-screenshot')]);
      if (rendered) {
        const r = await rendered;
        if (r.status() !== 200) assert.fail(`POST /api/render answered ${r.status()}: ${await r.text().catch(() => '')}`);
      }
      const file = path.join(ART, `${vp.name}-5-screenshot-download.png`);
      await download.saveAs(file);
      assert.match(download.suggestedFilename(), /^mmvi-.*\.png$/);
      const size = pngSize(fs.readFileSync(file));
      // What was saved, recorded before the download started.
      const saved = await page.evaluate(() => window.mmvi.savedShot);
      if (SERVER === 'mock') {
        // The mock has no POST /api/render: the page falls back to the live session's still.
        assert.equal(saved?.via, 'still');
        assert.ok(size.width >= 16 && size.height >= 16, `a real image: ${JSON.stringify(size)}`);
      } else {
        assert.equal(saved?.via, 'render', 'rendered as a still through POST /api/render');
        assert.deepEqual(size, want, 'the screenshot has the view\'s resolution');
      }
      await page.evaluate(() => (window.mmvi.shotSize = 'view'));
      // The orientation letters, scale bar and legend are drawn into it.
      const drawn = await page.evaluate(() => window.mmvi.savedAnnotations);
      assert.ok(drawn?.letters && drawn.bar && drawn.legend.length >= 1, `annotations in the screenshot: ${JSON.stringify(drawn)}`);
      await shot('5-after-screenshot');
    });

    test('accessibility: no serious or critical axe-core violations; toasts take turns in one region; Tab leaves the curve', STEP_TIMEOUT, async () => {
      await openPanel();
      // The Clipping card open with a plane, so that its controls are checked too.
      await page.evaluate(() => (document.getElementById('card-clip').open = true));
      await page.locator('#btn-add-plane').click();
      await page.locator('.plane-card').first().waitFor({ timeout: 5000 });
      await page.addScriptTag({ content: AXE_SOURCE });
      const violations = await page.evaluate(async () => {
        // eslint-disable-next-line no-undef
        const r = await axe.run(document, { runOnly: { type: 'tag', values: ['wcag2a', 'wcag2aa', 'wcag21a', 'wcag21aa', 'wcag22aa'] }, resultTypes: ['violations'] });
        return r.violations.map((v) => ({ id: v.id, impact: v.impact, help: v.help, nodes: v.nodes.slice(0, 6).map((n) => `${n.target.join(' ')}: ${n.failureSummary}`) }));
      });
      fs.writeFileSync(path.join(ART, `${vp.name}-axe.json`), JSON.stringify(violations, null, 2));
      const bad = violations.filter((v) => v.impact === 'serious' || v.impact === 'critical');
      assert.deepEqual(bad, [], `axe-core: ${JSON.stringify(bad, null, 2)}`);

      if (vp.context.hasTouch) {
        // Phone targets: every visible control (a checkbox by its label) at least 24 × 24 CSS px.
        const small = await page.evaluate(() => {
          const out = [];
          for (const e of document.querySelectorAll('#panel button, #panel input:not(.offscreen), #panel select, #panel summary, .topbar button, .topbar select, .tf-canvas')) {
            if (e.closest('[hidden]') || !e.getClientRects().length) continue;
            const t = (e.type === 'checkbox' || e.type === 'radio') && e.closest('label') ? e.closest('label') : e;
            const r = t.getBoundingClientRect();
            if (r.width < 24 - 0.01 || r.height < 24 - 0.01) out.push(`${e.tagName} ${e.id || e.className} ${e.getAttribute('aria-label') || e.textContent.trim().slice(0, 30)}: ${r.width.toFixed(1)}×${r.height.toFixed(1)}`);
          }
          return out;
        });
        assert.deepEqual(small, [], 'targets under 24 px on the phone');
      }

      // Toasts: one at a time in one region; a newer one displaces the one shown, which comes
      // back when the newer one goes.
      const toasts = await page.evaluate(async () => {
        const ui = await import(new URL('js/ui.js', document.baseURI).href);
        const count = () => document.querySelectorAll('#toasts .toast').length;
        const text = () => document.querySelector('#toasts .toast')?.textContent || '';
        ui.clearToasts();
        ui.toast('first message', { key: 't-1', timeoutMs: 0 });
        ui.toast('second message', { key: 't-2', timeoutMs: 0 });
        ui.toast('third message', { key: 't-3', timeoutMs: 0 });
        const shown = { count: count(), text: text(), more: document.querySelector('#toasts .toast-more')?.textContent || '' };
        document.querySelector('#toasts .toast .toast-close').click();
        const after = { count: count(), text: text() };
        ui.dismissToast('t-2');
        ui.dismissToast('t-1');
        return { shown, after, left: count() };
      });
      assert.equal(toasts.shown.count, 1, 'one toast on screen');
      assert.match(toasts.shown.text, /third message/);
      assert.match(toasts.shown.more, /\+2 more/);
      assert.equal(toasts.after.count, 1);
      assert.match(toasts.after.text, /second message/, 'dismissing the newest brings back the one it displaced');
      assert.equal(toasts.left, 0);

      // Tab moves on from a transfer-function curve (its points are picked with ] and [).
      if (!vp.context.hasTouch) {
        await page.locator('.tf-canvas').first().focus();
        await page.keyboard.press(']');
        await page.keyboard.press('Tab');
        const still = await page.evaluate(() => document.activeElement?.classList.contains('tf-canvas'));
        assert.equal(still, false, 'Tab left the curve');
      }
      await page.evaluate(() => document.activeElement?.blur());
      await shot('5b-accessibility');
      await page.locator('#btn-reset-clip').click();
      await page.evaluate(() => (document.getElementById('card-clip').open = false));
    });

    test('a dropped connection reconnects and frames resume', STEP_TIMEOUT, async () => {
      const n = await mark(page);
      await page.evaluate(() => {
        window.__states = [];
        const conn = window.mmvi.conn;
        conn.addEventListener('state', (e) => window.__states.push(e.detail.state));
        conn.ws.close(4000, 'test: dropped'); // as if the network dropped the socket
      });
      await page.waitForFunction(() => window.__states.includes('ready'), null, { timeout: WAIT_MS });
      const states = await page.evaluate(() => window.__states);
      assert.equal(states[0], 'reconnecting', `states: ${states}`);
      // A drag after the reconnect still renders.
      const box = await page.locator('#viewport').boundingBox();
      await drag(page, cdp, { x: box.x + box.width / 2, y: box.y + box.height / 2 }, { x: box.x + box.width / 2 - 40, y: box.y + box.height / 2 });
      await settled(page, n, 'after reconnecting');
      await shot('6-after-reconnect');
      assert.equal(await page.locator('#conn').getAttribute('data-state'), 'ready');
    });

    test('the volume picker switches volumes without reloading the page', STEP_TIMEOUT, async (t) => {
      const ids = await page.evaluate(() => window.mmvi.volumes.map((v) => v.id));
      if (ids.length < 2) return t.skip(`the server lists ${ids.length} volume(s)`);
      const before = await page.evaluate(() => ({ id: window.mmvi.volumeId, marker: (window.__alive = Math.random()) }));
      const other = ids.find((id) => id !== before.id);
      const n = await mark(page);
      await page.selectOption('#volume-select', other);
      await page.waitForFunction((id) => window.mmvi.volume?.id === id, other, { timeout: WAIT_MS });
      await settled(page, n, `after switching to ${other}`);
      await shot('7-other-volume');
      assert.equal(await page.evaluate(() => window.__alive), before.marker, 'the page was not reloaded');
      const mods = await page.evaluate(() => [...window.mmvi.editors.keys()]);
      assert.ok(mods.length >= 1, 'editors for the new volume');
      // And back, so that the next step sees the first volume again.
      const m = await mark(page);
      await page.selectOption('#volume-select', before.id);
      await page.waitForFunction((id) => window.mmvi.volume?.id === id, before.id, { timeout: WAIT_MS });
      await settled(page, m, `after switching back to ${before.id}`);
    });

    test('keyboard: arrows orbit, R resets the view', STEP_TIMEOUT, async (t) => {
      if (vp.name === 'phone') return t.skip('no keyboard on the phone');
      await page.locator('#viewport').click({ position: { x: 5, y: 5 } }).catch(() => {});
      const az0 = await page.evaluate(() => window.mmvi.state.camera.azimuth_deg);
      const n = await mark(page);
      await page.keyboard.press('ArrowRight');
      const az1 = await page.evaluate(() => window.mmvi.state.camera.azimuth_deg);
      // Like a drag to the right: the volume turns right, the camera's azimuth goes down.
      const turned = (((az0 - az1) % 360) + 360) % 360;
      assert.ok(Math.abs(turned - 5) < 1e-6, `ArrowRight orbits by 5° (${az0} -> ${az1})`);
      await page.keyboard.press('r');
      const reset = await page.evaluate(() => window.mmvi.state.camera);
      const def = await page.evaluate(() => window.mmvi.volume.defaultScene?.camera?.azimuth_deg ?? 30);
      assert.equal(reset.azimuth_deg, def, 'R resets to the default view');
      await settled(page, n, 'after the keyboard');
    });

    test('a scene exported as JSON imports back', STEP_TIMEOUT, async (t) => {
      if (vp.name === 'phone') return t.skip('the desktop run covers export/import');
      await page.locator('#card-scene summary').click();
      const [download] = await Promise.all([page.waitForEvent('download', { timeout: WAIT_MS }), page.click('#btn-export')]);
      const file = path.join(ART, `${vp.name}-scene-export.json`);
      await download.saveAs(file);
      const scene = JSON.parse(fs.readFileSync(file, 'utf8'));
      assert.ok(scene.camera && Array.isArray(scene.lights) && scene.transfer_functions, 'a scene');
      // Change the view, then import the file: the view comes back.
      await page.keyboard.press('ArrowLeft');
      await page.keyboard.press('ArrowLeft');
      const n = await mark(page);
      await page.setInputFiles('#import-file', file);
      await settled(page, n, 'after importing');
      const cam = await page.evaluate(() => window.mmvi.state.camera);
      assert.ok(Math.abs(cam.azimuth_deg - scene.camera.azimuth_deg) < 1e-3, 'camera restored from the file');
      assert.equal(await page.evaluate(() => window.mmvi.state.lights.length), scene.lights.length);
      // A file that is not a scene: a readable error, the view unchanged.
      await page.setInputFiles('#import-file', { name: 'notes.json', mimeType: 'application/json', buffer: Buffer.from('{"hello": 1}') });
      await page.locator('.toast-error', { hasText: 'none of the scene fields' }).waitFor({ timeout: 5000 });
      await shot('7b-import-error');
    });

    test('importing a scene naming a modality the volume lacks keeps the session working and the link clean', STEP_TIMEOUT, async (t) => {
      if (vp.name === 'phone') return t.skip('the desktop run covers import');
      const names = await page.evaluate(() => Object.keys(window.mmvi.state.tfs));
      const tf = { points: [[0, 1, 1, 1, 0], [0.5, 1, 0.5, 0.2, 0.3], [1, 1, 1, 1, 1]] };
      const doc = { camera: { azimuth_deg: 77, elevation_deg: 20, distance: 3.2, fov_y_deg: 30 }, transfer_functions: { [names[0]]: tf, T1: tf } };
      const n = await mark(page);
      await page.setInputFiles('#import-file', { name: 'other-volume.json', mimeType: 'application/json', buffer: Buffer.from(JSON.stringify(doc)) });
      await page.locator('.toast-warn', { hasText: 'T1' }).waitFor({ timeout: 5000 });
      // settled() fails on a server error: the scene sent named no unknown modality.
      await settled(page, n, 'after importing a scene with an unknown modality');
      const st = await page.evaluate(() => ({ names: Object.keys(window.mmvi.state.tfs), az: window.mmvi.state.camera.azimuth_deg }));
      assert.deepEqual(st.names.sort(), [...names].sort(), 'no transfer function for T1');
      assert.ok(Math.abs(st.az - 77) < 1e-6, 'the rest of the scene was imported');

      // A state the server refuses anyway (as a page before this check would have sent it):
      // the page goes back to the last accepted state, and the link never holds the refused one.
      await page.waitForTimeout(500);
      const hash0 = await page.evaluate(() => location.hash);
      const e0 = await page.evaluate(() => window.mmvi.errors.length);
      await page.evaluate((t1) => {
        window.mmvi.state.tfs.T1 = { points: t1.points, visible: true };
        window.mmvi.state.camera = { ...window.mmvi.state.camera, azimuth_deg: 123 };
        window.mmvi.debugChanged();
      }, tf);
      await page.waitForFunction((k) => window.mmvi.errors.length > k && window.mmvi.errors.at(-1).refused, e0, { timeout: WAIT_MS });
      const m = await mark(page);
      await settled(page, m, 'after the server refused a scene');
      await page.waitForTimeout(500); // the hash is written 300 ms after the last change
      const back = await page.evaluate(() => ({ names: Object.keys(window.mmvi.state.tfs), az: window.mmvi.state.camera.azimuth_deg, hash: location.hash }));
      assert.ok(!back.names.includes('T1'), 'the refused transfer function is gone');
      assert.ok(Math.abs(back.az - 77) < 1e-6, `the accepted camera is back (${back.az})`);
      assert.equal(back.hash, hash0, 'the link still holds the accepted state');
      await shot('7c-import-unknown-modality');
      // A reload with that link works.
      await page.reload();
      await settled(page, FRESH, 'after reloading following a refused scene');
      assert.ok(Math.abs((await page.evaluate(() => window.mmvi.state.camera.azimuth_deg)) - 77) < 1e-6);
    });

    test('importing a scene with a clip the server would refuse skips the clip with a warning, never sends it', STEP_TIMEOUT, async (t) => {
      if (vp.name === 'phone') return t.skip('the desktop run covers import');
      const clip0 = await page.evaluate(() => window.mmvi.state.clip);
      const doc = { camera: { azimuth_deg: 64, elevation_deg: 15, distance: 3, fov_y_deg: 30 }, clip: { box: [[0, 0, 0.8], [1, 1, 0.2]] } };
      const n = await mark(page);
      await page.setInputFiles('#import-file', { name: 'bad-clip.json', mimeType: 'application/json', buffer: Buffer.from(JSON.stringify(doc)) });
      await page.locator('.toast-warn', { hasText: 'clip.box[0][2]' }).waitFor({ timeout: 5000 });
      // settled() fails on a server error: nothing refused was sent.
      await settled(page, n, 'after importing a scene with a bad clip');
      const st = await page.evaluate(() => ({ clip: window.mmvi.state.clip, sent: window.mmvi.scene().clip, az: window.mmvi.state.camera.azimuth_deg }));
      assert.ok(Math.abs(st.az - 64) < 1e-6, 'the rest of the scene was imported');
      assert.deepEqual(st.clip, clip0, 'the clip stays as it was');
      await page.waitForTimeout(500); // the hash is written 300 ms after the last change
      const linked = await clipOfLink();
      assert.ok(linked === null || linked.box[0][2] < linked.box[1][2], `the link holds no bad clip: ${JSON.stringify(linked)}`);
      await shot('7d-import-bad-clip');
    });

    test('a reload restores the view from the URL hash', STEP_TIMEOUT, async () => {
      await page.waitForTimeout(500); // the hash is written 300 ms after the last change
      const before = await page.evaluate(() => ({ camera: window.mmvi.state.camera, lights: window.mmvi.state.lights.length, hash: location.hash }));
      assert.match(before.hash, /s=/);
      await page.reload();
      await settled(page, FRESH, 'after reloading');
      const afterState = await page.evaluate(() => ({ camera: window.mmvi.state.camera, lights: window.mmvi.state.lights.length }));
      assert.ok(Math.abs(afterState.camera.azimuth_deg - before.camera.azimuth_deg) < 1e-3, 'azimuth restored');
      assert.ok(Math.abs(afterState.camera.elevation_deg - before.camera.elevation_deg) < 1e-3, 'elevation restored');
      assert.equal(afterState.lights, before.lights, 'lights restored');
      await shot('8-after-reload');
      assert.deepEqual(errors, [], 'no script errors');
    });
  });
}

// ---- interaction at the page's default resolution -------------------------------------------------
// The page as a user meets it: no ?scale=, 1280×800. With a frame-time budget on the server
// (docs/protocol.md, "Quality levels" and "When frames come") frames come small while the user
// drags and are refined to the full still after the release. Every wait here is on the page's
// `mmvi-frame` event (web/README.md, "Test hooks"): a listener installed before the page's
// scripts records each frame as it lands on the canvas, and the test waits on that record,
// never on time. The timeouts are only a safety net.

/** Installed before the page's scripts: records every frame drawn (window.__shown). */
function frameRecorder() {
  window.__shown = [];
  window.__lastStill = null;
  // When the WebSocket opened (the page sends hello then): the time to the first frame.
  const Native = window.WebSocket;
  window.WebSocket = class extends Native {
    constructor(...args) {
      super(...args);
      this.addEventListener('open', () => (window.__wsOpenAt ??= performance.now()));
    }
  };
  window.addEventListener('mmvi-frame', (e) => {
    const { header, image, mime, entry } = e.detail;
    const cv = document.getElementById('frame');
    const rec = {
      i: window.__shown.length,
      t: entry.t,
      still: header.still === true,
      refining: header.refining === true,
      scene_seq: header.scene_seq ?? null,
      sentSeq: window.mmvi.sentSeq,
      algorithm: header.algorithm ?? null,
      quality: header.quality ?? null,
      format: header.format,
      image: [entry.width, entry.height],
      canvas: [cv.width, cv.height],
      badge: !document.getElementById('refining').hidden,
      // The overlay's fps (as text, and the rate it is computed from, counting this frame).
      fps: document.querySelector('#stats dd')?.textContent ?? null,
      rate: window.mmvi.stats.rate(performance.now()).fps,
      hash: entry.hash,
    };
    if (rec.i === 0) {
      // What the canvas shows right after the first frame landed (96×64 RGB).
      const c = document.createElement('canvas');
      c.width = 96;
      c.height = 64;
      const g = c.getContext('2d');
      g.drawImage(cv, 0, 0, 96, 64);
      const d = g.getImageData(0, 0, 96, 64).data;
      rec.sig = [];
      for (let k = 0; k < d.length; k += 4) rec.sig.push(d[k], d[k + 1], d[k + 2]);
    }
    window.__shown.push(rec);
    if (rec.still) window.__lastStill = { header, mime, image: image.slice() };
    // A drag in progress (window.__drag): this frame shows the last move's scene, with nothing
    // left to send, so make the next move now (no round trip to the test in between).
    const d = window.__drag;
    const m = window.mmvi;
    if (d && !d.finished && m.sentSeq > d.seqBefore && !m.sendPending() && rec.scene_seq >= m.sentSeq) {
      d.answered.push(rec);
      if (d.answered.length < d.moves) d.move();
      else d.finished = true;
    }
  });
  // The pointer the test pressed on the view: the drag's moves continue it.
  window.addEventListener('pointerdown', (e) => (window.__pointerId = e.pointerId), true);
  /**
   * `moves` pointer moves of `step` px to the right from (x, y) (CSS px), the pointer the test
   * holds down, each made once the frame of the one before is shown; window.__drag.finished
   * says when the last one has its frame, .answered holds those frames.
   */
  window.__startDrag = ({ x, y, step, moves }) => {
    const view = document.getElementById('viewport');
    const d = { moves, answered: [], finished: false, seqBefore: 0, k: 0 };
    d.move = () => {
      d.k += 1;
      d.seqBefore = window.mmvi.sentSeq;
      const opts = { pointerId: window.__pointerId ?? 1, pointerType: 'mouse', isPrimary: true, buttons: 1, bubbles: true, cancelable: true, clientX: x + step * d.k, clientY: y + (d.k % 2 ? 4 : -4) };
      view.dispatchEvent(new PointerEvent('pointermove', opts));
    };
    window.__drag = d;
    d.move();
  };
}

/** Frames recorded from index `from` on. */
const shownSince = (page, from = 0) => page.evaluate((k) => window.__shown.slice(k), from);
const shownCount = (page) => page.evaluate(() => window.__shown.length);

/**
 * Waits until the page has sent everything and shown a frame of its newest scene version that
 * came after record `from`: returns the first such frame's record. `kind`: 'any', 'still' (only
 * a still counts) or 'refining' (only a refinement frame).
 */
async function shownCurrent(page, from, what, { kind = 'any', timeout = WAIT_MS } = {}) {
  try {
    const h = await page.waitForFunction(
      ([k, want, e0]) => {
        const m = window.mmvi;
        if (m.errors.length > e0) return { error: m.errors.at(-1) };
        if (m.sendPending() || m.conn.state !== 'ready') return false;
        const ok = (r) => want === 'any' || (want === 'still' ? r.still : r.refining);
        const f = window.__shown.slice(k).find((r) => (Number.isFinite(r.scene_seq) ? r.scene_seq >= m.sentSeq : true) && ok(r));
        return f ?? false;
      },
      [from, kind, await page.evaluate(() => window.mmvi.errors.length)],
      { timeout, polling: 'raf' },
    );
    const v = await h.jsonValue();
    if (v.error) throw new Error(`the server answered ${what} with an error: ${v.error.code}: ${v.error.message}`);
    return v;
  } catch (e) {
    if (!/Timeout/.test(e.message)) throw e;
    const info = await page.evaluate(() => ({ sentSeq: window.mmvi.sentSeq, pending: window.mmvi.sendPending(), state: window.mmvi.conn?.state, last: window.__shown.slice(-3).map(({ sig, ...r }) => r) }));
    throw new Error(`no frame of the newest scene ${what} within ${timeout / 1000} s (the safety net): ${JSON.stringify(info)}`);
  }
}

// The first frame of the newest scene sent and, after it, a refining frame of that scene at a
// higher quality level.
async function finerOfNewestScene(page, timeout = WAIT_MS) {
  try {
    const h = await page.waitForFunction(
      (e0) => {
        const m = window.mmvi;
        if (m.errors.length > e0) return { error: m.errors.at(-1) };
        if (m.sendPending() || m.conn.state !== 'ready') return false;
        const current = window.__shown.filter((r) => Number.isFinite(r.scene_seq) && r.scene_seq >= m.sentSeq);
        const preview = current[0];
        // A refinement frame above the preview, or the full still itself where the preview was
        // one step below it (a fast renderer: nothing lies between them).
        const finer = preview && current.slice(1).find((r) => r.quality && preview.quality && r.quality.level > preview.quality.level && (r.refining || (r.still && r.quality.level === r.quality.levels - 1)));
        return finer ? { preview, finer } : false;
      },
      await page.evaluate(() => window.mmvi.errors.length),
      { timeout, polling: 'raf' },
    );
    const v = await h.jsonValue();
    if (v.error) throw new Error(`the server answered the refinement with an error: ${v.error.code}: ${v.error.message}`);
    return v;
  } catch (e) {
    if (!/Timeout/.test(e.message)) throw e;
    const info = await page.evaluate(() => ({ sentSeq: window.mmvi.sentSeq, pending: window.mmvi.sendPending(), state: window.mmvi.conn?.state, last: window.__shown.slice(-4).map(({ sig, ...r }) => r) }));
    throw new Error(`no finer frame of the newest scene within ${timeout / 1000} s (the safety net): ${JSON.stringify(info)}`);
  }
}

// The page keeps the canvas size when a frame's is within 2 px of it (web/js/protocol.js drawSize).
const drawnAtOwnSize = (r) => Math.abs(r.image[0] - r.canvas[0]) <= 2 && Math.abs(r.image[1] - r.canvas[1]) <= 2;
const qualityOk = (q) => q !== null && typeof q === 'object' && Number.isInteger(q.level) && Number.isInteger(q.levels) && q.level >= 0 && q.level < q.levels && q.scale > 0;
const brief = (r) => JSON.stringify({ i: r.i, still: r.still, refining: r.refining, seq: r.scene_seq, level: r.quality?.level, levels: r.quality?.levels, scale: r.quality?.scale, image: r.image, canvas: r.canvas, badge: r.badge });
const isFullStill = (r) => r.still && !r.refining && qualityOk(r.quality) && r.quality.level === r.quality.levels - 1 && r.quality.scale === 1;

// The drag check renders `standard` (MMVI_BROWSER_DRAG_ALGORITHM picks another): the behaviour
// checked is the same for every algorithm, and its full-size still is the one slow step (with
// a debug build on a busy 2-core machine, lavapipe: about 5 minutes for standard at 925×748; a
// deferred one took longer). The still == REST step uses deferred at a small size.
const DRAG_ALGORITHM = process.env.MMVI_BROWSER_DRAG_ALGORITHM || 'standard';
// Only a safety net for the full-size still (see above), not a measure of anything.
const STILL_WAIT_MS = Math.max(WAIT_MS, 1_200_000);
const DRAG_TIMEOUT = { timeout: STILL_WAIT_MS * 3 };
// Pointer moves in the drag, each 12 px to the right, each after the frame of the one before.
const DRAG_MOVES = 16;

describe('interactive at the default resolution (1280×800)', () => {
  let context;
  let page;
  const errors = [];
  const shot = (step) => page.screenshot({ path: path.join(ART, `interactive-${step}.png`) });

  before(async () => {
    context = await newContext({ viewport: { width: 1280, height: 800 }, deviceScaleFactor: 1 });
    await context.addInitScript(frameRecorder);
    page = await context.newPage();
    page.on('pageerror', (e) => errors.push(`pageerror: ${e.message}`));
    page.on('console', (m) => m.type() === 'error' && errors.push(`console: ${m.text()}`));
  });

  after(async () => {
    fs.writeFileSync(path.join(ART, 'interactive-console.log'), errors.join('\n') + '\n');
    const frames = page ? await page.evaluate(() => window.__shown.map(({ sig, ...r }) => r)).catch(() => null) : null;
    fs.writeFileSync(path.join(ART, 'interactive-frames.json'), JSON.stringify(frames, null, 1) + '\n');
    await context?.close();
  });

  test('after connecting, a preview below full quality comes first, drawn scaled up to the view, then finer frames', DRAG_TIMEOUT, async () => {
    await page.goto(`${server.url}#a=${DRAG_ALGORITHM}`);
    await page.waitForFunction(() => window.__shown.length >= 1, null, { timeout: WAIT_MS, polling: 'raf' });
    assert.equal(await page.locator('#res-scale').inputValue(), '1', 'the default resolution');
    await shot('1-preview');
    const [first] = await shownSince(page);
    const view = await page.evaluate(() => ({ w: document.getElementById('viewport').clientWidth, h: document.getElementById('viewport').clientHeight }));
    assert.ok(qualityOk(first.quality), `the first frame has a quality object: ${brief(first)}`);
    assert.equal(first.still, false, 'the first frame is a preview, not the still');
    assert.equal(first.algorithm, DRAG_ALGORITHM, 'the first frame comes from the link\'s algorithm');
    assert.ok(first.quality.level < first.quality.levels - 1 && first.quality.scale < 1, `the preview is below full quality, scaled: ${brief(first)}`);
    assert.ok(first.image[0] > 0 && first.image[0] < first.canvas[0] && first.image[1] < first.canvas[1], `the preview is drawn scaled up to the view: ${brief(first)}`);
    const slack = 2 + 1 / first.quality.scale;
    assert.ok(Math.abs(first.canvas[0] - view.w) <= slack && Math.abs(first.canvas[1] - view.h) <= slack, `the canvas has the view's size ${view.w}×${view.h}: ${brief(first)}`);
    const { coverage, std } = notBlank(first.sig);
    assert.ok(coverage > 0.01 && std > 2, `the canvas showed a blank preview (coverage ${coverage.toFixed(3)}, std ${std.toFixed(2)})`);
    // The refinement of the session's scene has begun (the drag below cuts it short; the
    // release is where the full still is waited for).
    // The view may still settle after `hello` (a `resize` is a newer scene, whose refinement
    // starts again from its own preview), so "finer" is judged within the newest scene: a
    // refining frame above that scene's first frame.
    const { preview, finer } = await finerOfNewestScene(page);
    assert.ok(qualityOk(finer.quality) && finer.quality.level > preview.quality.level, `a finer frame: ${brief(preview)} then ${brief(finer)}`);
    if (finer.refining) assert.ok(finer.badge, `a refinement frame with the badge on: ${brief(finer)}`);
    else assert.ok(isFullStill(finer) && !finer.badge, `else the full still, the badge off: ${brief(finer)}`);
  });

  test('a drag whose every move waits for its frame: interactive frames of ever newer scenes, no still; after the release refinement frames, then the full still, and the badge goes', DRAG_TIMEOUT, async () => {
    const box = await page.locator('#viewport').boundingBox();
    const c = { x: box.x + box.width / 2, y: box.y + box.height / 2 };
    const start = await shownCount(page);
    await page.mouse.move(c.x - 100, c.y);
    await page.mouse.down();
    // Each move waits for the frame of the one before (in the page: web/README.md, "Test hooks").
    await page.evaluate(([x, y, moves]) => window.__startDrag({ x, y, step: 12, moves }), [c.x - 100, c.y, DRAG_MOVES]);
    try {
      await page.waitForFunction(() => window.__drag.finished, null, { timeout: WAIT_MS * DRAG_MOVES, polling: 'raf' });
    } catch (e) {
      const info = await page.evaluate(() => ({ moves: window.__drag.k, answered: window.__drag.answered.length, sentSeq: window.mmvi.sentSeq, pending: window.mmvi.sendPending(), last: window.__shown.slice(-3).map(({ sig, ...r }) => r) }));
      throw new Error(`the drag stalled (the safety net): ${JSON.stringify(info)} (${e.message.split('\n')[0]})`);
    }
    const answered = await page.evaluate(() => window.__drag.answered);
    assert.equal(answered.length, DRAG_MOVES, 'a frame for every move');
    const release = await shownCount(page);
    await shot('2-during-drag');
    await page.mouse.up();

    const since = (await shownSince(page, start)).slice(0, release - start);
    // Frames of the scene before the drag (its refinement) may still land before the first
    // frame of the drag; none after it.
    const firstSeq = answered[0].scene_seq;
    const drag = since.slice(since.findIndex((r) => r.scene_seq >= firstSeq));
    for (let k = 1; k < since.length; k++) assert.ok(since[k].scene_seq >= since[k - 1].scene_seq, `no frame of an older scene after a newer one: ${since.map(brief).join(' ')}`);
    assert.deepEqual(drag.filter((r) => r.still).map(brief), [], 'no still while dragging');
    const interactive = drag.filter((r) => !r.refining);
    for (const r of interactive) assert.ok(qualityOk(r.quality), `every interactive frame has a quality object: ${brief(r)}`);
    for (let k = 1; k < interactive.length; k++) {
      assert.ok(interactive[k].scene_seq > interactive[k - 1].scene_seq, `each interactive frame shows a newer scene than the one before: ${brief(interactive[k - 1])} then ${brief(interactive[k])}`);
    }
    const distinct = new Set(interactive.map((r) => r.hash)).size;
    assert.ok(distinct >= 10, `${distinct} distinct interactive frames in a drag of ${DRAG_MOVES} moves (${interactive.length} interactive of ${drag.length} frames)`);
    // "fps 0" never shows while frames arrive: from the drag's second frame on, the overlay's
    // rate (counting the frame just shown) reads at least "0.1".
    const rates = drag.slice(1).map((r) => r.rate);
    assert.ok(rates.every((f) => f >= 0.05), `the overlay's fps during the drag: ${rates.map((f) => f?.toFixed(2)).join(', ')}`);

    // The release sends nothing: the frames after it refine the last scene of the drag.
    const last = answered.at(-1);
    const still = await shownCurrent(page, release, 'after releasing the drag', { kind: 'still', timeout: STILL_WAIT_MS });
    await shot('3-still-after-release');
    const after = (await shownSince(page, release)).filter((r) => r.i <= still.i);
    const refinement = after.slice(0, -1);
    assert.ok(refinement.length >= 1, `refinement frames before the still: ${after.map(brief).join(' ')}`);
    for (const r of refinement) {
      assert.ok(r.refining && !r.still && qualityOk(r.quality), `a refinement frame: ${brief(r)}`);
      assert.equal(r.scene_seq, last.scene_seq, `the refinement is of the drag's last scene: ${brief(r)}`);
      assert.ok(r.badge, `the badge shows while refining: ${brief(r)}`);
    }
    for (let k = 1; k < refinement.length; k++) assert.ok(refinement[k].quality.level > refinement[k - 1].quality.level, `finer and finer: ${refinement.map(brief).join(' ')}`);
    assert.equal(still.scene_seq, last.scene_seq, 'the still shows the last scene of the drag');
    assert.ok(isFullStill(still), `the still ends the refinement at full quality: ${brief(still)}`);
    assert.ok(drawnAtOwnSize(still), `the still is drawn at its own (the view's) size: ${brief(still)}`);
    assert.equal(still.badge, false, 'the badge goes with the still');
    assert.equal(await page.locator('#refining').isHidden(), true, 'no badge after the still');
    assert.deepEqual(errors, [], 'no script errors');
  });

  test('a still equals POST /api/render of the same scene (deferred, at a small size)', DRAG_TIMEOUT, async (t) => {
    if (SERVER === 'mock') return t.skip('the mock server has no POST /api/render');
    const offered = await page.evaluate(() => window.mmvi.volume.algorithms || []);
    const pick = offered.includes('deferred') ? 'deferred' : DRAG_ALGORITHM;
    // 20 % of the view: a still that is cheap to render twice.
    const from = await shownCount(page);
    await page.evaluate(() => {
      const input = document.getElementById('res-scale');
      input.value = '0.2';
      input.dispatchEvent(new Event('input'));
      input.dispatchEvent(new Event('change'));
    });
    if (pick !== (await page.evaluate(() => window.mmvi.state.algorithm))) await page.click(`#algorithm label:has(input[value=${pick}])`);
    const still = await shownCurrent(page, from, `at 20 % with ${pick}`, { kind: 'still', timeout: STILL_WAIT_MS });
    assert.equal(still.algorithm, pick);
    assert.ok(isFullStill(still), `a full-quality still: ${brief(still)}`);
    assert.equal(still.format, 'png', 'the still is lossless');
    const cmp = await page.evaluate(async () => {
      const m = window.mmvi;
      const { buildScene } = await import(new URL('js/scene.js', location.href).href);
      const live = window.__lastStill;
      const body = { volume: m.volumeId, scene: buildScene(m.accepted, { pan: m.caps.pan, qualityKeys: m.caps.qualityKeys }), algorithm: live.header.algorithm, width: live.header.width, height: live.header.height, format: 'png' };
      const r = await fetch(new URL('api/render', location.href), { method: 'POST', headers: { 'Content-Type': 'application/json' }, body: JSON.stringify(body) });
      if (!r.ok) return { error: `${r.status} ${await r.text()}` };
      const rest = new Uint8Array(await r.arrayBuffer());
      const pixels = async (bytes) => {
        const bm = await createImageBitmap(new Blob([bytes], { type: 'image/png' }), { premultiplyAlpha: 'none', colorSpaceConversion: 'none' });
        const c = new OffscreenCanvas(bm.width, bm.height);
        const g = c.getContext('2d');
        g.drawImage(bm, 0, 0);
        return { w: bm.width, h: bm.height, data: g.getImageData(0, 0, bm.width, bm.height).data };
      };
      const a = await pixels(live.image);
      const b = await pixels(rest);
      let differ = 0;
      let max = 0;
      if (a.w === b.w && a.h === b.h) {
        for (let k = 0; k < a.data.length; k++) {
          const d = Math.abs(a.data[k] - b.data[k]);
          if (d > 0) differ++;
          if (d > max) max = d;
        }
      }
      return { live: [a.w, a.h], rest: [b.w, b.h], differ, max, seq: live.header.scene_seq };
    });
    assert.equal(cmp.error, undefined, `POST /api/render: ${cmp.error}`);
    assert.equal(cmp.seq, still.scene_seq, 'compared the still waited for');
    assert.deepEqual(cmp.rest, cmp.live, 'same size');
    assert.equal(cmp.differ, 0, `the still and the REST render differ in ${cmp.differ} channel values, by up to ${cmp.max}`);
    await shot('5-small-still');
  });
});

// The timed variant: a measurement, not a check (speeds go in BENCHMARKS.md). A fresh page
// at 1280×800 with the server's default algorithm drags back and forth for 5 s at about 30
// moves a second (without waiting for frames), releases and waits for the still, then prints
// (and writes to tests/artifacts/browser/interactive-timing.json) the time from the WebSocket
// opening to the first frame, the frames and distinct frames during the drag, their rate, and
// the time from the release to the still. It fails only when no still comes at all.
const INTERACTIVE = process.env.MMVI_BROWSER_INTERACTIVE === '1';
describe('interactive timing at the default resolution (1280×800)', { skip: !INTERACTIVE && 'a measurement: set MMVI_BROWSER_INTERACTIVE=1 to run it (prints frames and fps of a 5 s drag)' }, () => {
  let context;
  let page;

  before(async () => {
    context = await newContext({ viewport: { width: 1280, height: 800 }, deviceScaleFactor: 1 });
    await context.addInitScript(frameRecorder);
    page = await context.newPage();
  });

  after(async () => {
    await context?.close();
  });

  test('measure: a 5 s drag, frames and fps, time to the first frame, release to still', DRAG_TIMEOUT, async (t) => {
    await page.goto(server.url);
    await page.waitForFunction(() => window.__shown.length >= 1 && window.mmvi.conn.state === 'ready' && !window.mmvi.sendPending(), null, { timeout: WAIT_MS, polling: 'raf' });
    const firstFrame = await page.evaluate(() => ({ ms: window.__shown[0].t - window.__wsOpenAt, size: window.__shown[0].image, algorithm: window.__shown[0].algorithm }));
    const box = await page.locator('#viewport').boundingBox();
    const c = { x: box.x + box.width / 2, y: box.y + box.height / 2 };
    await page.mouse.move(c.x - 150, c.y);
    await page.mouse.down();
    const start = await shownCount(page);
    const t0 = await page.evaluate(() => performance.now());
    const wall = Date.now();
    let moves = 0;
    for (let i = 0; Date.now() - wall < 5000; i++, moves++) {
      // Back and forth, 300 px wide, about 30 moves a second.
      const k = ((i % 60) / 30) * Math.PI;
      await page.mouse.move(c.x - 150 * Math.cos(k), c.y + 40 * Math.sin(k));
      await page.waitForTimeout(33);
    }
    const t1 = await page.evaluate(() => performance.now());
    const release = await shownCount(page);
    await page.mouse.up();
    const drag = (await shownSince(page, start)).slice(0, release - start);
    const sec = (t1 - t0) / 1000;
    const figures = {
      adapter: process.env.MMVI_ADAPTER || 'llvmpipe',
      bin: SERVER === 'mmvi' ? BIN : SERVER,
      algorithm: firstFrame.algorithm,
      first_frame_ms: Math.round(firstFrame.ms),
      first_frame_size: firstFrame.size,
      drag_s: +sec.toFixed(2),
      moves,
      frames: drag.length,
      distinct_frames: new Set(drag.map((r) => r.hash)).size,
      fps: +(drag.length / sec).toFixed(2),
      levels_seen: [...new Set(drag.map((r) => r.quality?.level ?? null))].sort(),
      release_to_still_ms: null,
      still_size: null,
    };
    const report = (line) => {
      fs.writeFileSync(path.join(ART, 'interactive-timing.json'), JSON.stringify(figures, null, 1) + '\n');
      t.diagnostic(line);
      console.log(line);
    };
    // The drag's figures first: a full-size still of a debug build can take minutes.
    report(`interactive timing: first frame ${figures.first_frame_ms} ms after the WebSocket opened (${figures.first_frame_size.join('×')}, ${figures.algorithm}); ${figures.frames} frames (${figures.distinct_frames} distinct) in a ${figures.drag_s} s drag of ${moves} moves = ${figures.fps} fps; levels ${figures.levels_seen.join(',')}`);
    const still = await shownCurrent(page, release, 'after the timed drag', { kind: 'still', timeout: STILL_WAIT_MS });
    figures.release_to_still_ms = Math.round(still.t - t1);
    figures.still_size = still.image;
    report(`interactive timing: release to still ${figures.release_to_still_ms} ms (${figures.still_size.join('×')}, ${still.algorithm})`);
  });
});
