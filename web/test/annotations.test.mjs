import { test } from 'node:test';
import assert from 'node:assert/strict';
import * as a from '../js/annotations.js';
import { worldPerPixel } from '../js/orbit.js';

const cam = (az, el, d = 4, fov = 30) => ({ azimuth_deg: az, elevation_deg: el, distance: d, fov_y_deg: fov, target: [0, 0, 0] });
const close = (x, y, eps = 1e-9) => assert.ok(Math.abs(x - y) <= eps, `${x} != ${y}`);

test('orientation letters: the six views along the RAS axes', () => {
  // From the subject's right (+x), nose to the viewer's right: anterior on the right.
  assert.deepEqual(a.orientationLetters(cam(0, 0)), { right: 'A', left: 'P', top: 'S', bottom: 'I', toward: 'R' });
  // From the front (+y): the subject's left is on the viewer's right.
  assert.deepEqual(a.orientationLetters(cam(90, 0)), { right: 'L', left: 'R', top: 'S', bottom: 'I', toward: 'A' });
  // From behind (−y): right on the right.
  assert.deepEqual(a.orientationLetters(cam(-90, 0)), { right: 'R', left: 'L', top: 'S', bottom: 'I', toward: 'P' });
  // From the left (−x): posterior on the right.
  assert.deepEqual(a.orientationLetters(cam(180, 0)), { right: 'P', left: 'A', top: 'S', bottom: 'I', toward: 'L' });
  // From above (+z), camera azimuth −90 (its up towards +y): anterior at the top, right on the right.
  const top = a.orientationLetters(cam(-90, 89.5));
  assert.equal(top.toward, 'S');
  assert.equal(top.right, 'R');
  assert.equal(top.top, 'A');
  // From below.
  const below = a.orientationLetters(cam(-90, -89.5));
  assert.equal(below.toward, 'I');
  assert.equal(below.right, 'R');
  assert.equal(below.top, 'P');
});

test('orientation letters: an oblique view names both axes, the stronger first', () => {
  // Camera at azimuth 45 (between +x and +y): screen right is (−sin 45, cos 45, 0) = towards
  // left and anterior equally; the tie goes to x.
  const o = a.orientationLetters(cam(45, 0));
  assert.equal(o.right, 'LA');
  assert.equal(o.left, 'RP');
  assert.equal(o.toward, 'RA');
  // Azimuth 30: right = (−0.5, 0.866, 0): anterior first, then left.
  assert.equal(a.orientationLetters(cam(30, 0)).right, 'AL');
  // Azimuth 10: right = (−0.17, 0.98, 0): only anterior.
  assert.equal(a.orientationLetters(cam(10, 0)).right, 'A');
  // Elevation 20 tilts up a little: still superior only.
  assert.equal(a.orientationLetters(cam(30, 20)).top, 'S');
});

test('directionLetters ignores small components and the zero vector', () => {
  assert.equal(a.directionLetters([0, 0, 1]), 'S');
  assert.equal(a.directionLetters([0.1, -0.15, -0.98]), 'I');
  assert.equal(a.directionLetters([0, 0, 0]), '');
});

test('axis triad: screen directions of R, A, S, back to front', () => {
  const t = a.axisTriad(cam(0, 0));
  const by = Object.fromEntries(t.map((x) => [x.letter, x]));
  // Looking from +x: R points at the viewer, A to the right, S up (screen y down).
  close(by.R.x, 0);
  close(by.R.y, 0);
  assert.equal(by.R.towardViewer, true);
  close(by.A.x, 1);
  close(by.S.y, -1);
  assert.equal(t.at(-1).letter, 'R', 'the axis towards the viewer is drawn last');
});

test('bounding radius from the world box, else from dims and spacing', () => {
  close(a.boundingRadius({ bounds: { min: [0, 0, 0], max: [30, 40, 0] } }), 25);
  close(a.boundingRadius({ dims: [10, 10, 10], spacing: [2, 2, 2] }), Math.sqrt(3) * 10);
  assert.equal(a.boundingRadius({}), null);
  assert.equal(a.boundingRadius(null), null);
});

test('mm per pixel: the view height at the target in radii times the radius', () => {
  const c = cam(30, 20, 4, 30);
  // 4 radii away at 30°: the view is 2·4·tan(15°) radii high.
  close(a.mmPerPixel(c, 800, 100), (2 * 4 * Math.tan(Math.PI / 12) * 100) / 800, 1e-12);
  close(a.mmPerPixel(c, 800, 100), worldPerPixel(c, 800) * 100, 1e-12);
  // Orthographic: one diameter high.
  close(a.mmPerPixel(cam(0, 0, 4, 0), 500, 100), 200 / 500, 1e-12);
  assert.equal(a.mmPerPixel(c, 800, null), null);
});

test('scale bar: the longest 1/2/5 length that fits, its pixels and text', () => {
  // 0.5 mm per pixel, at most 120 px = 60 mm: 50 mm = 100 px.
  assert.deepEqual(a.scaleBar(0.5, 120), { mm: 50, px: 100, text: '5 cm' });
  // 0.1 mm per pixel, 120 px = 12 mm: 10 mm = 100 px.
  const b = a.scaleBar(0.1, 120);
  assert.equal(b.mm, 10);
  close(b.px, 100, 1e-9);
  assert.equal(b.text, '1 cm');
  // 0.03 mm per pixel, 120 px = 3.6 mm: 2 mm.
  assert.equal(a.scaleBar(0.03, 120).mm, 2);
  assert.equal(a.scaleBar(0.03, 120).text, '2 mm');
  // Exactly at a nice length: it is taken.
  assert.equal(a.scaleBar(1, 100).mm, 100);
  // Microscopy scale: 0.0025 mm per pixel, 120 px = 0.3 mm: 0.2 mm.
  assert.equal(a.scaleBar(0.0025, 120).mm, 0.2);
  assert.equal(a.scaleBar(0.0025, 120).text, '0.2 mm');
  assert.equal(a.scaleBar(0.0001, 120).text, '10 µm');
  for (const k of [0.013, 0.7, 3.3, 41]) {
    const s = a.scaleBar(k, 150);
    assert.ok(s.px <= 150 + 1e-9 && s.px > 150 / 2.5 - 1e-9, `${k}: ${s.px} px`);
  }
  assert.equal(a.scaleBar(0, 120), null);
  assert.equal(a.scaleBar(NaN, 120), null);
});

test('legend: visible modalities with opacity, the opacity factor applied, in volume order', () => {
  const volume = {
    modalities: [
      { name: 'CT', range: [-1000, 2000], unit: 'HU', labels: false },
      { name: 'MRI', range: [0, 1], unit: '', labels: false },
      { name: 'labels', range: [0, 5], unit: '', labels: true },
      { name: 'empty', range: null, unit: '', labels: false },
    ],
  };
  const tfs = {
    labels: { points: [[0, 1, 0, 0, 0], [1, 1, 0, 0, 0.4]], visible: true },
    CT: { points: [[0, 1, 1, 1, 0], [1, 1, 1, 1, 0.5]], visible: true, opacity: 0.5 },
    MRI: { points: [[0, 1, 1, 1, 0], [1, 1, 1, 1, 0.5]], visible: false },
    empty: { points: [[0, 1, 1, 1, 0], [1, 1, 1, 1, 0]], visible: true },
  };
  const e = a.legendEntries({ tfs }, volume);
  assert.deepEqual(e.map((x) => x.name), ['CT', 'labels']);
  assert.equal(e[0].points[1][4], 0.25);
  assert.equal(e[0].low, -1000);
  assert.equal(e[0].unit, 'HU');
  assert.equal(e[1].labels, true);
});
