import { test } from 'node:test';
import assert from 'node:assert/strict';
import * as L from '../js/labels.js';
import { evaluate, labelPoints } from '../js/tf.js';
import { tfsForModalities } from '../js/scene.js';
import { normalizeModality } from '../js/protocol.js';

const demo = { name: 'labels', labels: true, range: [0, 5], histogram: { counts: [100, 0, 0, 0, 0, 0, 0, 0, 0, 0] } };
const aal = { name: 'aal', labels: true, range: [0, 9170], labelNames: { 2001: 'Precentral_L', 2002: 'Precentral_R', 9170: 'Vermis_10' } };

test('label values: every integer of a small window, else the named ones (and 0)', () => {
  assert.deepEqual(L.labelValues(demo), [0, 1, 2, 3, 4, 5]);
  assert.deepEqual(L.labelValues(aal), [0, 2001, 2002, 9170]);
  assert.equal(L.labelValues({ ...demo, labels: false }), null, 'an intensity modality is no label list');
  assert.equal(L.labelValues({ labels: true, range: [0, 4000] }), null, 'too many unnamed labels');
  assert.equal(L.labelValues({ labels: true, range: null }), null);
  // Names outside the window are left out.
  assert.deepEqual(L.labelValues({ labels: true, range: [1, 3], labelNames: { 2: 'b', 7: 'x' } }), [2]);
});

test('names from label_names, else "label N"', () => {
  assert.equal(L.labelName(aal, 2002), 'Precentral_R');
  assert.equal(L.labelName(aal, 0), 'label 0');
  assert.equal(L.labelName(demo, 3), 'label 3');
  // The server's field, through the protocol's normalization: keys are label values.
  const m = normalizeModality({ name: 'atlas', labels: true, window: [0, 3], label_names: { 1: 'Left', 2: ' Right ', x: 'bad', 3: '' } }, 0);
  assert.deepEqual(m.labelNames, { 1: 'Left', 2: 'Right' });
  assert.equal(normalizeModality({ name: 'ct' }, 0).labelNames, null);
});

test('the step function puts each label at (k − lo) / (hi − lo), constant up to the midpoints', () => {
  const list = L.labelsFromPoints(L.defaultLabelPoints(demo), demo);
  assert.deepEqual(list.map((l) => l.value), [0, 1, 2, 3, 4, 5]);
  assert.equal(list[0].visible, false, 'label 0 (background) starts hidden');
  assert.ok(list.slice(1).every((l) => l.visible && l.alpha === L.DEFAULT_LABEL_ALPHA));
  // Hide label 3 and recolour label 2.
  list[3].visible = false;
  list[2].color = [1, 0, 0];
  const pts = L.pointsFromLabels(list, demo);
  assert.ok(pts.length <= 256);
  assert.equal(evaluate(pts, 3 / 5)[3], 0, 'label 3 is transparent');
  assert.deepEqual(evaluate(pts, 2 / 5), [1, 0, 0, L.DEFAULT_LABEL_ALPHA]);
  // Just either side of the 2|3 boundary (2.5 / 5): 2's colour below, 3's (hidden) above.
  assert.deepEqual(evaluate(pts, 2.49 / 5), [1, 0, 0, L.DEFAULT_LABEL_ALPHA]);
  assert.equal(evaluate(pts, 2.51 / 5)[3], 0);
  // Read back: the same list (the hidden label keeps its colour).
  const back = L.labelsFromPoints(pts, demo);
  assert.deepEqual(back.map((l) => l.visible), [false, true, true, false, true, true]);
  assert.deepEqual(back[3].color, list[3].color);
});

test('the default step function of a contiguous window is the label curve the viewer had', () => {
  const a = L.defaultLabelPoints(demo);
  const b = labelPoints(5);
  assert.equal(a.length, b.length);
  a.forEach((p, i) => p.forEach((x, j) => assert.ok(Math.abs(x - b[i][j]) < 1e-12, `point ${i}[${j}]: ${x} != ${b[i][j]}`)));
  // tfsForModalities gives a label list modality its step function.
  const tfs = tfsForModalities([aal]);
  const list = L.labelsFromPoints(tfs.aal.points, aal);
  assert.deepEqual(list.map((l) => [l.value, l.visible]), [[0, false], [2001, true], [2002, true], [9170, true]]);
});

test('sparse labels: neighbours split halfway, the window maps lo..hi to 0..1', () => {
  const list = L.labelsFromPoints(L.defaultLabelPoints(aal), aal);
  list[1].visible = false;
  const pts = L.pointsFromLabels(list, aal);
  assert.equal(evaluate(pts, 2001 / 9170)[3], 0);
  assert.ok(evaluate(pts, 2002 / 9170)[3] > 0);
  assert.equal(L.labelToNormalized(9170, aal), 1);
  assert.equal(L.labelToNormalized(0, aal), 0);
});

test('shown again: the visible labels\' opacity, else the default', () => {
  assert.equal(L.shownAlpha([{ visible: true, alpha: 0.3 }, { visible: false, alpha: 0 }]), 0.3);
  assert.equal(L.shownAlpha([{ visible: false, alpha: 0 }]), L.DEFAULT_LABEL_ALPHA);
});

test('voxel counts per label from the histogram, when each bin holds at most one label', () => {
  const counts = new Array(256).fill(0);
  counts[0] = 50;
  counts[Math.floor((2 / 5) * 256)] = 7;
  counts[255] = 3;
  assert.deepEqual(L.labelCounts({ ...demo, histogram: { counts } }), [50, 0, 7, 0, 0, 3]);
  assert.equal(L.labelCounts(aal), null);
});

test('readouts are integers with names', () => {
  assert.equal(L.labelReadout(2002 / 9170, aal), '2002 · Precentral_R');
  assert.equal(L.labelReadout(0.41, demo), '2 · label 2');
});
