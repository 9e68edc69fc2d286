import { test } from 'node:test';
import assert from 'node:assert/strict';
import { DrawOrder, FRAME_LOG, fitEdge, frameEdge, frameLogEntry, imageHash, MAX_FRAME_EDGE, pushFrameLog, shotPixels } from '../js/frame-log.js';

test('the image hash is FNV-1a: stable, and different for different bytes', () => {
  assert.equal(imageHash(new Uint8Array()), '811c9dc5', 'the FNV-1a offset basis');
  assert.equal(imageHash(new TextEncoder().encode('a')), 'e40c292c', 'FNV-1a of "a"');
  assert.equal(imageHash(new Uint8Array([1, 2, 3])), imageHash(new Uint8Array([1, 2, 3])));
  assert.notEqual(imageHash(new Uint8Array([1, 2, 3])), imageHash(new Uint8Array([1, 2, 4])));
});

test('a frame decoded after a newer one was drawn is dropped', () => {
  const o = new DrawOrder();
  const a = o.begin();
  const b = o.begin();
  assert.equal(o.draw(b), true, 'the newer one finishes first and is drawn');
  assert.equal(o.draw(a), false, 'the older one is dropped');
  const c = o.begin();
  assert.equal(o.draw(c), true);
  assert.equal(o.draw(c), true, 'the same frame again is no older');
});

test('the frame log entry names the frame, its refinement and its image', () => {
  const header = { frame: 7, still: false, refining: true, scene_seq: 4, algorithm: 'deferred', quality: { level: 1, levels: 4, scale: 0.5 } };
  assert.deepEqual(frameLogEntry(header, { width: 320, height: 200 }, 'abc', 12.5), {
    t: 12.5,
    frame: 7,
    still: false,
    refining: true,
    scene_seq: 4,
    algorithm: 'deferred',
    level: 1,
    width: 320,
    height: 200,
    hash: 'abc',
  });
  const old = frameLogEntry({ still: true }, { width: 8, height: 8 }, 'h', 0);
  assert.equal(old.still, true);
  assert.equal(old.refining, false, 'a server without refinement: never refining');
  assert.equal(old.level, null, 'no quality header: no level');
  assert.equal(old.frame, null);
  assert.equal(old.scene_seq, null);
});

test('the frame log keeps the newest FRAME_LOG frames', () => {
  const log = [];
  for (let i = 0; i < FRAME_LOG + 5; i++) pushFrameLog(log, { frame: i });
  assert.equal(log.length, FRAME_LOG);
  assert.equal(log[0].frame, 5);
  assert.equal(log.at(-1).frame, FRAME_LOG + 4);
  assert.deepEqual(pushFrameLog([{ frame: 0 }, { frame: 1 }], { frame: 2 }, 2), [{ frame: 1 }, { frame: 2 }]);
});

test('frame sizes stay within the frame-edge limit, keep their aspect and are at least 16', () => {
  assert.equal(frameEdge(null), MAX_FRAME_EDGE);
  assert.equal(frameEdge({ limits: { max_frame_edge: 2048 } }), 2048);
  assert.deepEqual(fitEdge(800.4, 600.6, 4096), { w: 800, h: 601 }, 'rounded, never scaled up');
  assert.deepEqual(fitEdge(8000, 4000, 2000), { w: 2000, h: 1000 });
  assert.deepEqual(fitEdge(3, 0, 4096), { w: 16, h: 16 });
});

test('screenshot sizes: the view, scaled, or fixed, within the limit', () => {
  const view = { w: 1000, h: 600 };
  assert.deepEqual(shotPixels('view', view, 4096), { w: 1000, h: 600 });
  assert.deepEqual(shotPixels('x0.5', view, 4096), { w: 500, h: 300 });
  assert.deepEqual(shotPixels('x2', view, 4096), { w: 2000, h: 1200 });
  assert.deepEqual(shotPixels('1920x1080', view, 4096), { w: 1920, h: 1080 });
  assert.deepEqual(shotPixels('3840x2160', view, 1920), { w: 1920, h: 1080 }, 'within the server limit');
});
