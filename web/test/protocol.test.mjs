import { test } from 'node:test';
import assert from 'node:assert/strict';
import * as p from '../js/protocol.js';
import { backoffDelay, socketUrl } from '../js/connection.js';
import { FrameStats, formatBytes, fpsText, IDLE_MS, overlayRows, qualityText } from '../js/overlay.js';

test('frame encode/parse round trip', () => {
  const png = Uint8Array.from([0x89, 0x50, 0x4e, 0x47, 1, 2, 3]);
  const header = { frame: 7, format: 'png', width: 4, height: 2, render_ms: 1.5, encode_ms: 0.5, still: true };
  const msg = p.encodeFrame(header, png);
  const len = new DataView(msg.buffer).getUint32(0, true);
  assert.equal(len, JSON.stringify(header).length);
  const f = p.parseFrame(msg.buffer);
  assert.deepEqual(f.header, header);
  assert.deepEqual(Array.from(f.image), Array.from(png));
  assert.equal(f.mime, 'image/png');
  // A header without a format: sniffed from the bytes.
  const j = p.parseFrame(p.encodeFrame({ frame: 1 }, Uint8Array.from([0xff, 0xd8, 0xff])));
  assert.equal(j.mime, 'image/jpeg');
  assert.equal(j.header.format, 'jpeg');
});

test('parseFrame rejects junk', () => {
  assert.throws(() => p.parseFrame(new Uint8Array(2)), /too short/);
  const bad = new Uint8Array(8);
  new DataView(bad.buffer).setUint32(0, 100, true);
  assert.throws(() => p.parseFrame(bad), /exceeds/);
});

test('messages', () => {
  assert.deepEqual(p.helloMsg('demo', 't'), { type: 'hello', protocol: 1, volume: 'demo', token: 't' });
  assert.deepEqual(p.helloMsg('demo', null), { type: 'hello', protocol: 1, volume: 'demo' });
  assert.deepEqual(p.helloMsg('demo', null, { width: 640, height: 480 }), { type: 'hello', protocol: 1, volume: 'demo', width: 640, height: 480 });
  assert.deepEqual(p.sceneMsg({}, 'deferred'), { type: 'scene', scene: {}, algorithm: 'deferred' });
  assert.deepEqual(p.resizeMsg(3, 4), { type: 'resize', width: 3, height: 4 });
  assert.deepEqual(p.stillMsg(), { type: 'still' });
  assert.equal(p.parseMessage('nope').type, 'invalid');
  assert.equal(p.parseMessage('{"a":1}').type, 'invalid');
  assert.equal(p.parseMessage('{"type":"ready"}').type, 'ready');
  assert.ok(p.isAuthError({ code: 'unauthorized' }));
  assert.ok(p.isAuthError({ code: 'bad_token' }));
  assert.ok(!p.isAuthError({ code: 'bad_scene' }));
});

test('normalizeVolume reads the shapes the service may send', () => {
  const v = p.normalizeVolume({
    type: 'ready',
    volume: 'demo',
    modalities: [
      { name: 'CT', raw_range: [-1000, 3000], unit: 'HU', histogram: { counts: [1, 2, 3] } },
      { name: 'labels', labels: true, range: { min: 0, max: 5 } },
      'MRI',
    ],
    histograms: { labels: [4, 5] },
    dims: [128, 128, 128],
  });
  assert.equal(v.id, 'demo');
  assert.deepEqual(v.modalities.map((m) => m.name), ['CT', 'labels', 'MRI']);
  assert.deepEqual(v.modalities[0].range, [-1000, 3000]);
  assert.equal(v.modalities[0].unit, 'HU');
  assert.deepEqual(v.modalities[0].histogram.counts, [1, 2, 3]);
  assert.equal(v.modalities[1].labels, true);
  assert.deepEqual(v.modalities[1].range, [0, 5]);
  assert.deepEqual(v.modalities[1].histogram.counts, [4, 5]);
  assert.deepEqual(v.dims, [128, 128, 128]);
  const nested = p.normalizeVolume({ type: 'ready', volume: { id: 'x', name: 'X', modalities: [] } });
  assert.equal(nested.id, 'x');
  assert.equal(nested.name, 'X');
});

test('normalizeVolume reads the service ready message (server/src/service/ws.rs)', () => {
  const ready = {
    type: 'ready',
    protocol: 1,
    session: 3,
    volume: {
      id: 'demo',
      name: 'demo head phantom',
      source: 'builtin',
      dims: [128, 128, 128],
      modalities: [
        { name: 'CT', unit: 'HU', labels: false, window: [-1000, 2000], value_range: [-1024, 3071], source_type: 'i16', histogram: { bins: 4, counts: [9, 3, 2, 1] } },
        { name: 'labels', unit: null, labels: true, window: [0, 4], value_range: [0, 4], source_type: 'u8', histogram: { bins: 2, counts: [5, 1] } },
      ],
    },
    scene: { camera: { azimuth_deg: 30, elevation_deg: 20, distance: 4, fov_y_deg: 30 }, quality: { step_voxels: 0.5, layers: 31 } },
    algorithm: 'standard',
    algorithms: ['standard', 'reference'],
    renderer: 'llvmpipe (Vulkan)',
    limits: { max_frame_edge: 2048, max_messages_per_sec: 60 },
  };
  const v = p.normalizeVolume(ready);
  assert.equal(v.id, 'demo');
  assert.equal(v.name, 'demo head phantom');
  assert.deepEqual(v.modalities[0].range, [-1000, 2000], 'the window, not the data range');
  assert.equal(v.modalities[0].unit, 'HU');
  assert.equal(v.modalities[1].unit, '');
  assert.equal(v.modalities[1].labels, true);
  assert.deepEqual(v.modalities[0].histogram.counts, [9, 3, 2, 1]);
  assert.deepEqual(v.algorithms, ['standard', 'reference']);
  assert.equal(v.defaultAlgorithm, 'standard');
  assert.equal(v.defaultScene.camera.distance, 4);
  assert.equal(v.renderer, 'llvmpipe (Vulkan)');
  assert.equal(v.limits.max_frame_edge, 2048);
  assert.equal(v.protocol, 1);
  // GET /api/volumes/{id}: the volume object with default_scene.
  const rest = p.normalizeVolume({ ...ready.volume, default_scene: { ambient: 0.2 } });
  assert.equal(rest.defaultScene.ambient, 0.2);
  // GET /api/volumes: {volumes: [{id, source, loaded, disk_bytes, modalities: [names] | null}]}
  assert.deepEqual(p.normalizeVolumeList({ volumes: [{ id: 'demo', source: 'builtin', loaded: true, disk_bytes: 0, modalities: ['CT', 'MRI'] }, { id: 'x', modalities: null }] }), [
    { id: 'demo', name: 'demo', modalities: ['CT', 'MRI'] },
    { id: 'x', name: 'x', modalities: [] },
  ]);
});

test('normalizeVolumeList takes an array or {volumes}', () => {
  assert.deepEqual(p.normalizeVolumeList([{ id: 'a', modalities: [{ name: 'CT' }] }]), [{ id: 'a', name: 'a', modalities: ['CT'] }]);
  assert.deepEqual(p.normalizeVolumeList({ volumes: ['b'] }), [{ id: 'b', name: 'b', modalities: [] }]);
  assert.deepEqual(p.normalizeVolumeList(null), []);
});

test('backoff grows exponentially up to the cap', () => {
  const fixed = { random: () => 0.5 };
  assert.deepEqual([0, 1, 2, 3, 4, 5, 10].map((a) => backoffDelay(a, fixed)), [500, 1000, 2000, 4000, 8000, 10000, 10000]);
  const lo = backoffDelay(3, { random: () => 0 });
  const hi = backoffDelay(3, { random: () => 1 });
  assert.ok(lo === 3200 && hi === 4800);
});

test('socketUrl sits next to the page', () => {
  assert.equal(socketUrl(new URL('http://h:8080/')), 'ws://h:8080/ws');
  assert.equal(socketUrl(new URL('https://h/viewer/index.html?x=1#y')), 'wss://h/viewer/ws');
});

test('frame stats: latency by scene version when frames carry scene_seq', () => {
  const s = new FrameStats();
  s.sent(100, 2);
  s.sent(130, 3);
  s.frame(150, { scene_seq: 2 }, 10);
  assert.equal(s.summary(150).latencyMs, 50);
  s.frame(170, { scene_seq: 2 }, 10); // the same version again (a still): no new latency
  assert.equal(s.summary(170).latencyMs, 50);
  s.frame(200, { scene_seq: 3 }, 10);
  assert.equal(s.summary(200).latencyMs, 70);
  s.reset();
  s.sent(300, 2);
  s.frame(340, { scene_seq: 2 }, 10);
  assert.equal(s.summary(340).latencyMs, 40);
});

test('frame stats: fps, latency, last frame', () => {
  const s = new FrameStats(2000);
  s.sent(1000);
  s.sent(1010); // the first unanswered send counts
  s.frame(1100, { width: 64, height: 32, format: 'jpeg', render_ms: 5, encode_ms: 2 }, 4096);
  for (let i = 1; i <= 10; i++) s.frame(1100 + i * 50, { width: 64, height: 32, format: 'jpeg', render_ms: 5, encode_ms: 2 }, 4096);
  const sum = s.summary(1600);
  assert.equal(sum.latencyMs, 100);
  assert.equal(Math.round(sum.fps), 20);
  assert.equal(sum.bytes, 4096);
  assert.equal(s.summary(5000).fps, null, 'idle stream');
  assert.equal(s.summary(5000).idle, true);
  assert.equal(fpsText(s.summary(5000)), 'idle', 'an idle stream says so, not "0"');
  const rows = overlayRows(sum, { adapter: 'llvmpipe' });
  assert.ok(rows.some(([k, v]) => k === 'frame' && v === '4.0 KiB'));
  assert.ok(rows.some(([k]) => k === 'adapter'));
  const r2 = overlayRows(sum, { queue_depth: 2, queue: 5, frames_dropped: 1, queue_ms: 3.25 });
  assert.deepEqual(r2.slice(6), [['queue', '2'], ['queued', '3.3 ms'], ['dropped', '1']]);
  assert.equal(formatBytes(3 * 1024 * 1024), '3.00 MiB');
});

test('normalizeStats: the deferred counters of renderer.deferred, cleared for other algorithms', () => {
  const deferred = {
    type: 'stats', frame: 3, still: true, algorithm: 'deferred', render_ms: 40,
    renderer: {
      algorithm: 'deferred', samples: 10,
      deferred: {
        light_rays_cast: 310, light_rays_skipped: 714, frame_gpu_bytes: 3 * 1024 * 1024,
        passes: [{ pass: 'visibility', ms: 9.14 }, { pass: 'light[0]', ms: 25.3 }, { pass: 'bad' }],
      },
    },
  };
  const s = p.normalizeStats(deferred);
  assert.equal(s.algorithm, 'deferred');
  assert.equal(s.render_ms, 40);
  assert.equal(s.renderer, undefined, 'the renderer object is not the renderer name');
  assert.equal(s.light_rays, '310 cast · 714 skipped');
  assert.equal(s.passes, 'visibility 9.1 · light[0] 25.3');
  assert.equal(s.frame_gpu_bytes, 3 * 1024 * 1024);
  const fs = new FrameStats(2000);
  fs.serverStats({ renderer: 'mmvi renderer on llvmpipe' });
  fs.serverStats(s);
  const rows = overlayRows(fs.summary(0), fs.server);
  assert.ok(rows.some(([k, v]) => k === 'light rays' && v === '310 cast · 714 skipped'), JSON.stringify(rows));
  assert.ok(rows.some(([k, v]) => k === 'GPU frame' && v === '3.00 MiB'));
  assert.ok(rows.some(([k, v]) => k === 'renderer' && v === 'mmvi renderer on llvmpipe'));
  // A standard frame afterwards: the deferred rows go.
  fs.serverStats(p.normalizeStats({ type: 'stats', algorithm: 'standard', renderer: { algorithm: 'standard', samples: 5 } }));
  const after = overlayRows(fs.summary(0), fs.server);
  assert.ok(!after.some(([k]) => k === 'light rays' || k === 'passes (ms)' || k === 'GPU frame'), JSON.stringify(after));
  assert.ok(after.some(([k, v]) => k === 'algorithm' && v === 'standard'));
  // Garbage is ignored, not thrown.
  assert.deepEqual(p.normalizeStats({ renderer: { deferred: { light_rays_cast: 'x', passes: 'y' } } }), { light_rays: null, passes: null, frame_gpu_bytes: null, layers_used: null, layers_requested: null });
  assert.deepEqual(p.normalizeStats(null), {});
});

test('fps comes from the frames received: slow frames show a slow rate, never 0', () => {
  const s = new FrameStats(2000);
  assert.equal(fpsText(s.summary(0)), '–', 'no frame yet');
  // One frame every 2.5 s: never two in the 2 s window, still a rate while they arrive.
  for (let i = 0; i < 5; i++) s.frame(1000 + i * 2500, {}, 10);
  const last = 1000 + 4 * 2500;
  for (const now of [last, last + 1000, last + 2400, last + 5000]) {
    const sum = s.summary(now);
    assert.equal(sum.idle, false, `not idle ${now - last} ms after a frame`);
    assert.ok(Math.abs(sum.fps - 0.4) < 1e-9, `0.4 fps at +${now - last} ms, got ${sum.fps}`);
    assert.notEqual(fpsText(sum), '0');
  }
  // Idle only after several of those gaps.
  assert.equal(s.summary(last + 3 * 2500 + 1).idle, true);
  // One frame a minute (a slow refinement step): a rate with two digits, never "0.0".
  const slow = new FrameStats(2000);
  for (let i = 0; i < 3; i++) slow.frame(i * 60000, {}, 10);
  const slowText = fpsText(slow.summary(120000));
  assert.equal(slowText, '0.017', slowText);
  // Fast frames: the window's rate; a burst pause shorter than IDLE_MS is not idle.
  const f = new FrameStats(2000);
  for (let i = 0; i <= 20; i++) f.frame(i * 100, {}, 10);
  assert.equal(Math.round(f.summary(2000).fps), 10);
  assert.equal(f.summary(2000 + IDLE_MS - 1).idle, false);
  assert.equal(f.summary(2000 + IDLE_MS + 1).idle, true);
  // A single frame after an idle spell: the gap is no rate yet, but the frame counts again.
  f.frame(10_000, {}, 10);
  f.frame(10_250, {}, 10);
  assert.equal(f.summary(10_300).fps, 4);
});

test('frameQuality reads the quality object and ignores garbage', () => {
  const h = { quality: { level: 1, levels: 4, scale: 0.25, step_voxels: 1.5, layers: 15, light_oversampling: 0.5, gradient_shading: 0, budget_ms: 100, predicted_ms: 80.5 } };
  assert.deepEqual(p.frameQuality(h), h.quality);
  assert.equal(p.frameQuality({}), null, 'an older server: no quality');
  assert.equal(p.frameQuality({ quality: 'high' }), null);
  assert.equal(p.frameQuality({ quality: [1] }), null);
  const bad = p.frameQuality({ quality: { level: 9, levels: 4, scale: -1, layers: 'x' } });
  assert.equal(bad.level, 3, 'a level past the last is the last');
  assert.equal(bad.scale, null);
  assert.equal(bad.layers, null);
  assert.equal(bad.budget_ms, null);
});

test('the refining indicator: level counted from 1, hidden on the still and without refinement', () => {
  const r = p.refinementIndicator({ refining: true, still: false, quality: { level: 1, levels: 4, scale: 0.5 } });
  assert.deepEqual(r, { visible: true, text: 'refining 2/4', level: 1, levels: 4 });
  const still = p.refinementIndicator({ refining: false, still: true, quality: { level: 3, levels: 4, scale: 1 } });
  assert.equal(still.visible, false, 'the full still ends the refinement');
  assert.equal(still.text, '');
  assert.equal(p.refinementIndicator({ still: true, refining: true }).visible, false, 'a still is never "refining"');
  assert.equal(p.refinementIndicator({ quality: { level: 0, levels: 4, scale: 0.125 } }).visible, false, 'an interactive frame');
  assert.equal(p.refinementIndicator({ frame: 3, still: false }).visible, false, 'an older server');
  assert.deepEqual(p.refinementIndicator({ refining: true }), { visible: true, text: 'refining', level: null, levels: null });
  assert.equal(p.refinementIndicator(null).visible, false);
});

test('drawSize: a scaled frame is drawn at the window size it stands for', () => {
  assert.deepEqual(p.drawSize({ width: 160, height: 100, quality: { scale: 0.125 } }), { w: 1280, h: 800 });
  assert.deepEqual(p.drawSize({ width: 640, height: 400 }), { w: 640, h: 400 }, 'no quality: its own size');
  assert.deepEqual(p.drawSize({ width: 640, height: 400, quality: { scale: 1 } }), { w: 640, h: 400 });
  // Rounding (422×264 at scale 0.33 stands for 1279×800) keeps the canvas as it is.
  const cur = { w: 1280, h: 800 };
  assert.deepEqual(p.drawSize({ width: 422, height: 264, quality: { scale: 0.33 } }), { w: 1279, h: 800 });
  assert.equal(p.drawSize({ width: 422, height: 264, quality: { scale: 0.33 } }, cur), cur);
  assert.equal(p.drawSize({ width: 0, height: 0 }, cur), cur, 'a header without a size keeps the canvas');
  assert.deepEqual(p.drawSize({ width: 320, height: 200, quality: { scale: 0.5 } }, cur), { w: 640, h: 400 }, 'a real change resizes');
});

test('the overlay shows the quality level of the last frame', () => {
  const s = new FrameStats(2000);
  s.frame(0, { width: 160, height: 100, refining: true, quality: { level: 1, levels: 4, scale: 0.25, budget_ms: 100 } }, 10);
  const rows = overlayRows(s.summary(10), {});
  assert.deepEqual(rows.find(([k]) => k === 'quality'), ['quality', 'level 2/4 · 25 % · refining']);
  s.frame(20, { width: 640, height: 400 }, 10);
  assert.ok(!overlayRows(s.summary(30), {}).some(([k]) => k === 'quality'), 'no row for an older server');
  assert.equal(qualityText({ level: null, levels: null, scale: null, budget_ms: null }), '–');
  assert.deepEqual(overlayRows(s.summary(30), { interactive_budget_ms: 100 }).find(([k]) => k === 'budget'), ['budget', '100 ms'], 'ready.interactive_budget_ms');
  assert.ok(!overlayRows(s.summary(30), { interactive_budget_ms: null }).some(([k]) => k === 'budget'));
});

test('hello carries the algorithm when one is asked for', () => {
  assert.deepEqual(p.helloMsg('demo', null, { width: 8, height: 8 }, 'standard'), { type: 'hello', protocol: 1, volume: 'demo', width: 8, height: 8, algorithm: 'standard' });
  assert.equal('algorithm' in p.helloMsg('demo', null, null, null), false);
  assert.equal('algorithm' in p.helloMsg('demo', null, null, ''), false);
});

test('layersLowered: a still with fewer layers than asked for says 31 → 15', () => {
  const st = (layers, requested, still = true) => p.normalizeStats({ type: 'stats', still, algorithm: 'deferred', renderer: { deferred: { layers, layers_requested: requested } } });
  assert.deepEqual(p.layersLowered(st(15, 31)), { from: 31, to: 15 });
  assert.equal(p.layersLowered(st(31, 31)), null);
  assert.equal(p.layersLowered(st(15, 31, false)), null, 'interactive frames may lower them on purpose');
  assert.equal(p.layersLowered(p.normalizeStats({ type: 'stats', algorithm: 'standard', renderer: {} })), null, 'another algorithm');
  assert.equal(p.layersLowered(p.normalizeStats({ type: 'stats', renderer: { deferred: { layers: 15 } } })), null, 'an older server without layers_requested');
});
