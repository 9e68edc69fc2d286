import { test } from 'node:test';
import assert from 'node:assert/strict';
import { History, undoKey } from '../js/history.js';

const st = (az, tf = 0.1) => ({ camera: { azimuth_deg: az }, tfs: { CT: { points: [[0, 1, 1, 1, tf]], visible: true } } });

test('undo and redo step through the changes', () => {
  const h = new History({ gapMs: 500 });
  h.reset(st(0));
  assert.equal(h.canUndo, false);
  assert.equal(h.undo(), null, 'nothing to undo');
  h.record(st(10), 1000);
  h.record(st(20), 3000);
  assert.deepEqual(h.undo(), st(10));
  assert.deepEqual(h.undo(), st(0));
  assert.equal(h.undo(), null);
  assert.deepEqual(h.redo(), st(10));
  assert.deepEqual(h.redo(), st(20));
  assert.equal(h.redo(), null);
});

test('changes close together are one step; an explicit step is its own', () => {
  const h = new History({ gapMs: 500 });
  h.reset(st(0));
  for (let i = 1; i <= 20; i++) h.record(st(i), 1000 + i * 30); // a drag
  h.record(st(20, 0.9), 5000); // a TF edit later
  assert.deepEqual(h.undo(), st(20), 'the TF edit undone');
  assert.deepEqual(h.undo(), st(0), 'the whole drag undone at once');
  const k = new History({ gapMs: 500 });
  k.reset(st(0));
  k.record(st(1), 100);
  k.record(st(2), 110, { step: true });
  assert.deepEqual(k.undo(), st(1));
});

test('a change after an undo drops the redo; no-op changes are no steps; a copy is returned', () => {
  const h = new History({ gapMs: 500 });
  h.reset(st(0));
  h.record(st(1), 1000);
  h.record(st(1), 3000); // the same state again
  const u = h.undo();
  assert.deepEqual(u, st(0));
  u.camera.azimuth_deg = 99; // the caller's copy
  h.record(st(5), 3100); // within gapMs of nothing: still a new step after an undo
  assert.equal(h.canRedo, false);
  assert.deepEqual(h.undo(), st(0));
  h.replace(st(7));
  assert.deepEqual(h.redo(), st(5));
  assert.deepEqual(h.undo(), st(7), 'replace() changed the current state without a step');
});

test('the history is bounded', () => {
  const h = new History({ limit: 3, gapMs: 0 });
  h.reset(st(0));
  for (let i = 1; i <= 10; i++) h.record(st(i), i * 10);
  let n = 0;
  while (h.undo()) n++;
  assert.equal(n, 3);
});

test('Ctrl+Z undoes, Ctrl+Shift+Z and Ctrl+Y redo, other keys are no history step', () => {
  assert.equal(undoKey({ key: 'z', shiftKey: false }), 'undo');
  assert.equal(undoKey({ key: 'Z', shiftKey: true }), 'redo');
  assert.equal(undoKey({ key: 'y', shiftKey: false }), 'redo');
  assert.equal(undoKey({ key: 'Y', shiftKey: true }), 'redo');
  assert.equal(undoKey({ key: 'c', shiftKey: false }), null);
});
