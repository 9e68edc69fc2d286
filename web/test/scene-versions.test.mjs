import { test } from 'node:test';
import assert from 'node:assert/strict';
import { acceptFrame, dropRefused, noteSent } from '../js/scene-versions.js';

const viewer = () => ({ sentSeq: 1, sentStates: new Map(), accepted: null });
const st = (az) => ({ camera: { azimuth_deg: az } });

test('a frame accepts the versions it shows, and only those', () => {
  const v = viewer();
  noteSent(v, 2, st(10));
  noteSent(v, 3, st(20));
  assert.equal(acceptFrame(v, { scene_seq: 1 }), false, 'a frame of the hello shows neither');
  assert.equal(v.accepted, null);
  assert.equal(acceptFrame(v, { scene_seq: 2 }), true);
  assert.deepEqual(v.accepted, st(10));
  assert.deepEqual([...v.sentStates.keys()], [3], 'version 3 is still on its way');
  assert.equal(acceptFrame(v, { scene_seq: 2 }), false, 'the same version again: no change');
  assert.equal(acceptFrame(v, { scene_seq: 5 }), true);
  assert.deepEqual(v.accepted, st(20));
  assert.equal(v.sentStates.size, 0);
});

test('a frame without scene_seq (an older server) accepts everything sent', () => {
  const v = viewer();
  noteSent(v, 2, st(1));
  noteSent(v, 3, st(2));
  assert.equal(acceptFrame(v, {}), true);
  assert.deepEqual(v.accepted, st(2));
});

test('the state sent is a copy: later edits do not reach what the server accepted', () => {
  const v = viewer();
  const s = st(5);
  noteSent(v, 2, s);
  s.camera.azimuth_deg = 99;
  acceptFrame(v, { scene_seq: 2 });
  assert.equal(v.accepted.camera.azimuth_deg, 5);
});

test('a resize shows the scene of the version before it', () => {
  const v = viewer();
  noteSent(v, 2, null);
  assert.equal(v.sentStates.size, 0, 'nothing sent or accepted yet: nothing to remember');
  noteSent(v, 2, st(1));
  noteSent(v, 3, null);
  assert.deepEqual(v.sentStates.get(3), st(1));
  acceptFrame(v, { scene_seq: 3 });
  noteSent(v, 4, null);
  assert.deepEqual(v.sentStates.get(4), st(1), 'after an acceptance: the accepted state');
});

test('at most `keep` versions are remembered, the oldest go', () => {
  const v = viewer();
  for (let i = 2; i < 10; i++) noteSent(v, i, st(i), 4);
  assert.deepEqual([...v.sentStates.keys()], [6, 7, 8, 9]);
});

test('a refusal takes back the version and forgets what was on its way', () => {
  const v = viewer();
  v.sentSeq = 3;
  noteSent(v, 2, st(1));
  noteSent(v, 3, st(2));
  dropRefused(v);
  assert.equal(v.sentSeq, 2);
  assert.equal(v.sentStates.size, 0);
  v.sentSeq = 1;
  dropRefused(v);
  assert.equal(v.sentSeq, 1, 'never below the hello');
});
