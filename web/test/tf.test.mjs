import { test } from 'node:test';
import assert from 'node:assert/strict';
import * as tf from '../js/tf.js';

const close = (a, b, eps = 1e-9) => assert.ok(Math.abs(a - b) <= eps, `${a} != ${b}`);
const closeAll = (a, b, eps = 1e-9) => {
  assert.equal(a.length, b.length);
  a.forEach((x, i) => close(x, b[i], eps));
};

const ramp = [
  [0, 0, 0, 0, 0],
  [0.5, 1, 0, 0, 0.2],
  [1, 1, 1, 1, 1],
];

test('evaluate interpolates linearly between points', () => {
  closeAll(tf.evaluate(ramp, 0.25), [0.5, 0, 0, 0.1]);
  closeAll(tf.evaluate(ramp, 0.75), [1, 0.5, 0.5, 0.6]);
  closeAll(tf.evaluate(ramp, 0.5), [1, 0, 0, 0.2]);
});

test('evaluate holds the end values outside the points', () => {
  const inner = [[0.2, 0.1, 0.2, 0.3, 0.4], [0.8, 0.5, 0.6, 0.7, 0.8]];
  closeAll(tf.evaluate(inner, 0), [0.1, 0.2, 0.3, 0.4]);
  closeAll(tf.evaluate(inner, 1), [0.5, 0.6, 0.7, 0.8]);
  assert.deepEqual(tf.evaluate([], 0.5), [0, 0, 0, 0]);
});

test('evaluate handles two points at the same value (a step)', () => {
  const step = [[0, 0, 0, 0, 0], [0.5, 0, 0, 0, 0], [0.5, 1, 1, 1, 1], [1, 1, 1, 1, 1]];
  closeAll(tf.evaluate(step, 0.49), [0, 0, 0, 0]);
  closeAll(tf.evaluate(step, 0.51), [1, 1, 1, 1]);
});

test('sample returns n RGBA samples spanning [0,1]', () => {
  const s = tf.sample(ramp, 5);
  assert.equal(s.length, 20);
  closeAll(Array.from(s.slice(0, 4)), [0, 0, 0, 0]);
  closeAll(Array.from(s.slice(16, 20)), [1, 1, 1, 1]);
  closeAll(Array.from(s.slice(4, 8)), [0.5, 0, 0, 0.1], 1e-6);
});

test('normalizePoints sorts, clamps and drops junk', () => {
  const p = tf.normalizePoints([[0.9, 2, 0, 0, 0.5], [0.1, 0, 0, 0, -1], 'x', [NaN, 0, 0, 0, 0], [0.5, 0, 0]]);
  assert.deepEqual(p, [[0.1, 0, 0, 0, 0], [0.9, 1, 0, 0, 0.5]]);
});

test('withEndPoints adds points at 0 and 1', () => {
  const p = tf.withEndPoints([[0.3, 1, 0, 0, 0.5]]);
  assert.deepEqual(p, [[0, 1, 0, 0, 0.5], [0.3, 1, 0, 0, 0.5], [1, 1, 0, 0, 0.5]]);
  assert.equal(tf.withEndPoints([]).length, 2);
});

test('insertPoint keeps order and takes the interpolated colour', () => {
  const { points, index } = tf.insertPoint(ramp, 0.25, 0.5);
  assert.equal(index, 1);
  assert.equal(points.length, 4);
  closeAll(points[1], [0.25, 0.5, 0, 0, 0.5]);
  for (let i = 1; i < points.length; i++) assert.ok(points[i][0] > points[i - 1][0]);
  // Inserting at an end point lands strictly inside.
  const at0 = tf.insertPoint(ramp, 0);
  assert.equal(at0.index, 1);
  assert.ok(at0.points[1][0] > 0);
  const at1 = tf.insertPoint(ramp, 1);
  assert.equal(at1.index, 2);
  assert.ok(at1.points[2][0] < 1 && at1.points[3][0] === 1);
  // The input is not modified.
  assert.equal(ramp.length, 3);
});

test('movePoint keeps interior points between neighbours and end points in place', () => {
  let p = tf.movePoint(ramp, 1, 2, 0.7);
  assert.ok(p[1][0] < 1 && p[1][0] > 0.99);
  close(p[1][4], 0.7);
  p = tf.movePoint(ramp, 1, -1, 5);
  assert.ok(p[1][0] > 0 && p[1][0] < 0.01);
  close(p[1][4], 1);
  p = tf.movePoint(ramp, 0, 0.5, 0.3);
  assert.equal(p[0][0], 0);
  close(p[0][4], 0.3);
  p = tf.movePoint(ramp, 2, 0.2, 0.1);
  assert.equal(p[2][0], 1);
});

test('removePoint refuses end points', () => {
  assert.equal(tf.removePoint(ramp, 0).length, 3);
  assert.equal(tf.removePoint(ramp, 2).length, 3);
  assert.deepEqual(tf.removePoint(ramp, 1), [ramp[0], ramp[2]]);
});

test('setPointColor replaces the colour only', () => {
  const p = tf.setPointColor(ramp, 1, [0.1, 0.2, 0.3]);
  assert.deepEqual(p[1], [0.5, 0.1, 0.2, 0.3, 0.2]);
});

test('hitTest finds the nearest point within the radius', () => {
  const toScreen = (p) => [p[0] * 100, (1 - p[4]) * 100];
  assert.equal(tf.hitTest(ramp, 51, 79, toScreen), 1);
  assert.equal(tf.hitTest(ramp, 70, 79, toScreen), -1);
  assert.equal(tf.hitTest(ramp, 2, 98, toScreen), 0);
  assert.equal(tf.hitTestValue(ramp, 97, (v) => v * 100), 2);
});

test('opacity axis mapping is monotone and inverse', () => {
  for (const a of [0, 0.01, 0.1, 0.5, 1]) close(tf.axisToAlpha(tf.alphaToAxis(a)), a, 1e-12);
  assert.ok(tf.alphaToAxis(0.01) > 0.01);
});

test('sRGB <-> linear round trip and known values', () => {
  close(tf.srgbToLinear(1), 1);
  close(tf.srgbToLinear(0), 0);
  close(tf.srgbToLinear(0.5), 0.21404, 1e-5);
  for (const c of [0, 0.001, 0.2, 0.5, 0.9, 1]) close(tf.linearToSrgb(tf.srgbToLinear(c)), c, 1e-9);
  assert.equal(tf.linearToHex(tf.hexToLinear('#3b528b')), '#3b528b');
  assert.deepEqual(tf.hexToRgb('#ff8000'), [1, 128 / 255, 0]);
  assert.throws(() => tf.hexToRgb('red'));
});

test('histogramHeights: linear and log', () => {
  assert.deepEqual(tf.histogramHeights([0, 5, 10]), [0, 0.5, 1]);
  const log = tf.histogramHeights([0, 1, 1000], true);
  assert.equal(log[0], 0);
  assert.equal(log[2], 1);
  assert.ok(log[1] > 0.09 && log[1] < 0.11);
  assert.deepEqual(tf.histogramHeights([0, 0]), [0, 0]);
  assert.deepEqual(tf.histogramHeights([-1, NaN, 2]), [0, 0, 1]);
});

test('colour maps: ends and monotone lightness of the perceptual maps', () => {
  for (const name of tf.PRESET_NAMES) {
    const c0 = tf.colormapAt(name, 0);
    const c1 = tf.colormapAt(name, 1);
    assert.equal(c0.length, 3);
    const lum = (c) => 0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2];
    assert.ok(lum(c1) > lum(c0), name);
  }
  assert.equal(tf.linearToHex(tf.colormapAt('viridis', 0)), '#440154');
  assert.equal(tf.linearToHex(tf.colormapAt('viridis', 1)), '#fde725');
  assert.equal(tf.linearToHex(tf.colormapAt('grey', 0.5)), '#808080');
  for (const name of ['viridis', 'magma', 'inferno', 'cividis']) {
    let prev = -1;
    for (let i = 0; i <= 20; i++) {
      const c = tf.colormapAt(name, i / 20);
      const l = 0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2];
      assert.ok(l >= prev - 1e-6, `${name} lightness falls at ${i / 20}`);
      prev = l;
    }
  }
  assert.throws(() => tf.colormapAt('nope', 0));
});

test('applyColormap keeps the opacity curve and takes the map colours', () => {
  const p = tf.applyColormap(ramp, 'viridis');
  for (const v of [0, 0.1, 0.25, 0.5, 0.8, 1]) close(tf.evaluate(p, v)[3], tf.evaluate(ramp, v)[3], 1e-9);
  assert.ok(p.length >= 9);
  assert.equal(tf.linearToHex(p[p.length - 1].slice(1, 4)), '#fde725');
  for (let i = 1; i < p.length; i++) assert.ok(p[i][0] > p[i - 1][0]);
});

test('presetPoints: transparent below the threshold, peak at 1', () => {
  const p = tf.presetPoints('hot', { low: 0.3, peak: 0.4 });
  close(tf.evaluate(p, 0.2)[3], 0);
  close(tf.evaluate(p, 1)[3], 0.4);
  assert.equal(p[0][0], 0);
  assert.equal(p[p.length - 1][0], 1);
});

test('hiddenPoints is fully transparent; roundPoints rounds', () => {
  assert.ok(tf.hiddenPoints().every((p) => p[4] === 0));
  assert.deepEqual(tf.roundPoints([[0.123456, 1, 1, 1, 0.000049]], 4), [[0.1235, 1, 1, 1, 0]]);
});

test('cssGradient gives a CSS gradient', () => {
  assert.match(tf.cssGradient(ramp, 4), /^linear-gradient\(90deg, #000000 0\.0%.*#ffffff 100\.0%\)$/);
});

test('labelPoints: one colour per label, steps halfway, background transparent', () => {
  const p = tf.labelPoints(4, { alpha: 0.2 });
  assert.equal(p[0][0], 0);
  assert.equal(p.at(-1)[0], 1);
  for (let i = 1; i < p.length; i++) assert.ok(p[i][0] >= p[i - 1][0], 'values never decrease');
  assert.equal(tf.evaluate(p, 0)[3], 0, 'label 0 is transparent');
  const at = (k) => tf.evaluate(p, k / 4);
  for (let k = 1; k <= 4; k++) assert.equal(at(k)[3], 0.2);
  assert.notDeepEqual(at(1).slice(0, 3), at(2).slice(0, 3));
  // Constant within a label's interval.
  assert.deepEqual(tf.evaluate(p, 0.2), tf.evaluate(p, 0.3));
  assert.equal(tf.linearToHex(at(1).slice(0, 3)), tf.LABEL_COLORS[0]);
});

test('presets: CT ones in HU through the window, none for labels, MR/microscopy everywhere else', async () => {
  const t = await import('../js/tf.js');
  const ct = { name: 'CT', unit: 'HU', range: [-1000, 2000], labels: false };
  const mr = { name: 'T1', unit: '', range: [0, 4095], labels: false };
  assert.ok(t.presetsFor(ct).includes('CT bone'));
  assert.ok(t.presetsFor(ct).includes('MR T1'));
  assert.ok(!t.presetsFor(mr).some((n) => n.startsWith('CT')), 'no HU presets without HU');
  assert.deepEqual(t.presetsFor({ ...ct, labels: true }), []);
  assert.ok(!t.presetsFor({ ...ct, range: null }).includes('CT bone'), 'HU presets need the window');
  for (const name of t.presetsFor(ct)) {
    const pts = t.presetTF(name, ct);
    assert.equal(pts[0][0], 0);
    assert.equal(pts.at(-1)[0], 1);
    for (let i = 1; i < pts.length; i++) assert.ok(pts[i][0] >= pts[i - 1][0], `${name}: sorted`);
    assert.ok(pts.every((p) => p.every((x) => x >= 0 && x <= 1)), `${name}: in range`);
    assert.ok(pts.some((p) => p[4] > 0), `${name}: shows something`);
  }
  // CT bone: transparent at soft tissue (40 HU), opaque-ish at dense bone (1500 HU).
  const bone = t.presetTF('CT bone', ct);
  const v = (h) => (h + 1000) / 3000;
  assert.equal(t.evaluate(bone, v(40))[3], 0);
  assert.ok(t.evaluate(bone, v(1500))[3] > 0.8);
  // A narrow window cuts the curve at its edges, evaluated there.
  const narrow = t.presetTF('CT bone', { ...ct, range: [0, 1000] });
  assert.ok(Math.abs(narrow.at(-1)[4] - t.evaluate(bone, v(1000))[3]) < 1e-9);
  assert.equal(t.presetTF('CT bone', mr), null);
  assert.equal(t.presetTF('nope', ct), null);
});

test('scaleOpacity multiplies the opacities and keeps colours and values', async () => {
  const t = await import('../js/tf.js');
  const pts = [[0, 1, 0, 0, 0], [0.5, 0, 1, 0, 0.8], [1, 0, 0, 1, 1]];
  assert.deepEqual(t.scaleOpacity(pts, 0.5), [[0, 1, 0, 0, 0], [0.5, 0, 1, 0, 0.4], [1, 0, 0, 1, 0.5]]);
  assert.deepEqual(t.scaleOpacity(pts, 7), pts, 'at most 1×');
  assert.deepEqual(t.scaleOpacity(pts, NaN), pts);
});
