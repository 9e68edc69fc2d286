import { test } from 'node:test';
import assert from 'node:assert/strict';
import * as o from '../js/orbit.js';

const close = (a, b, eps = 1e-9) => assert.ok(Math.abs(a - b) <= eps, `${a} != ${b}`);
const closeV = (a, b, eps = 1e-9) => a.forEach((x, i) => close(x, b[i], eps));
const cam = (az, el, d = 2.5, fov = 30) => ({ azimuth_deg: az, elevation_deg: el, distance: d, fov_y_deg: fov, target: [0, 0, 0] });

test('directions follow the scene convention (azimuth from +x to +y, elevation to +z)', () => {
  closeV(o.dirFromAngles(0, 0), [1, 0, 0]);
  closeV(o.dirFromAngles(90, 0), [0, 1, 0]);
  closeV(o.dirFromAngles(0, 90), [0, 0, 1]);
  closeV(o.dirFromAngles(180, -90), [0, 0, -1]);
});

test('anglesFromDir inverts dirFromAngles', () => {
  for (const [az, el] of [[30, 20], [-150, -45], [179, 89], [0, 0], [-90, 10]]) {
    const a = o.anglesFromDir(o.dirFromAngles(az, el));
    close(a.azimuth_deg, az, 1e-9);
    close(a.elevation_deg, el, 1e-9);
  }
  const up = o.anglesFromDir([0, 0, 2]);
  close(up.elevation_deg, 90);
});

test('wrapDeg wraps to (-180, 180]', () => {
  assert.equal(o.wrapDeg(190), -170);
  assert.equal(o.wrapDeg(-190), 170);
  assert.equal(o.wrapDeg(180), 180);
  assert.equal(o.wrapDeg(-180), 180);
  assert.equal(o.wrapDeg(720 + 45), 45);
});

test('eye sits at distance radii from the target', () => {
  const c = cam(30, 20, 3);
  close(o.length(o.eye(c)), 3);
  closeV(o.eye(cam(0, 0, 2)), [2, 0, 0]);
  closeV(o.eye({ ...cam(0, 0, 2), target: [0, 1, 0] }), [2, 1, 0]);
});

test('camera basis is orthonormal, looks at the target, and has z up', () => {
  for (const c of [cam(30, 20), cam(-120, -60), cam(0, 89.5), cam(45, -89.5)]) {
    const { forward, right, up, eye } = o.cameraBasis(c);
    for (const v of [forward, right, up]) close(o.length(v), 1, 1e-9);
    close(o.dot(forward, right), 0, 1e-9);
    close(o.dot(forward, up), 0, 1e-9);
    close(o.dot(right, up), 0, 1e-9);
    closeV(forward, o.normalize(o.scale(eye, -1)), 1e-9);
    assert.ok(up[2] > 0, 'image up points towards +z');
    close(right[2], 0, 1e-9);
  }
  // Seen from +x, right is +y.
  closeV(o.cameraBasis(cam(0, 0)).right, [0, 1, 0]);
});

test('orbit: dragging right lowers the azimuth, dragging down raises the elevation, both clamp/wrap', () => {
  const c = o.orbit(cam(0, 0), 10, 5, 1);
  assert.equal(c.azimuth_deg, -10);
  assert.equal(c.elevation_deg, 5);
  assert.equal(o.orbit(cam(0, 80), 0, 100, 1).elevation_deg, o.LIMITS.elevation);
  assert.equal(o.orbit(cam(0, -80), 0, -100, 1).elevation_deg, -o.LIMITS.elevation);
  assert.equal(o.orbit(cam(-175, 0), 10, 0, 1).azimuth_deg, 175);
  assert.equal(c.distance, 2.5, 'other fields are kept');
});

test('zoom multiplies the distance within limits; wheel factor', () => {
  close(o.zoom(cam(0, 0, 2), 0.5).distance, 1.05);
  close(o.zoom(cam(0, 0, 2), 1.5).distance, 3);
  close(o.zoom(cam(0, 0, 10), 100).distance, o.LIMITS.maxDistance);
  assert.equal(o.zoom(cam(0, 0, 2), NaN).distance, 2);
  assert.ok(o.wheelFactor(100) > 1 && o.wheelFactor(-100) < 1);
  close(o.wheelFactor(100) * o.wheelFactor(-100), 1);
});

test('pan moves the target in the image plane, following the pointer', () => {
  const c = cam(0, 0, 2, 90); // seen from +x: right = +y, up = +z
  // Height 100 px at distance 2 with fov 90: the view is 4 units high, 0.04 per pixel.
  close(o.worldPerPixel(c, 100), 0.04);
  const p = o.pan(c, 10, 0, 100); // drag right -> the scene moves right -> the target moves left
  closeV(p.target, [0, -0.4, 0], 1e-9);
  const q = o.pan(c, 0, 10, 100); // drag down -> the target moves up
  closeV(q.target, [0, 0, 0.4], 1e-9);
  assert.ok(o.isPanned(p) && !o.isPanned(c));
  // The eye moves with the target: the view direction is unchanged.
  closeV(o.sub(o.eye(p), p.target), o.eye(c), 1e-9);
  // Orthographic: one diameter high.
  close(o.worldPerPixel(cam(0, 0, 2, 0), 200), 0.01);
  // Limited.
  assert.ok(o.length(o.pan(c, 1e6, 0, 100).target) <= o.LIMITS.maxPan + 1e-9);
});

test('project: the centre lands in the middle, right/up map to +x/+y, behind has negative depth', () => {
  const c = cam(30, 20, 3, 40);
  const mid = o.project(c, [0, 0, 0], 1.6);
  close(mid.x, 0);
  close(mid.y, 0);
  close(mid.depth, 3);
  const { right, up } = o.cameraBasis(c);
  assert.ok(o.project(c, o.scale(right, 0.5), 1.6).x > 0);
  assert.ok(o.project(c, o.scale(up, 0.5), 1.6).y > 0);
  assert.ok(o.project(c, o.scale(o.eye(c), 2), 1.6).depth < 0);
  // A point at the top of the view frustum at the target plane maps to y = 1.
  const top = o.scale(up, 3 * Math.tan((20 * Math.PI) / 180));
  close(o.project(c, top, 1.6).y, 1, 1e-9);
  // Orthographic: y = 1 at one radius up.
  close(o.project(cam(0, 0, 3, 0), [0, 0, 1], 1).y, 1);
  assert.deepEqual(o.ndcToPixels({ x: 0, y: 0 }, 200, 100), [100, 50]);
  assert.deepEqual(o.ndcToPixels({ x: -1, y: 1 }, 200, 100), [0, 0]);
});

test('gizmo: centre of the disc is the direction towards the viewer; round trip', () => {
  const c = cam(30, 20);
  closeV(o.gizmoToDirection(c, 0, 0), o.normalize(o.eye(c)), 1e-9);
  closeV(o.gizmoToDirection(c, 0, 0, true), o.normalize(o.scale(o.eye(c), -1)), 1e-9);
  for (const [x, y, back] of [[0.3, 0.4, false], [-0.7, 0.1, true], [0, -0.99, false]]) {
    const d = o.gizmoToDirection(c, x, y, back);
    close(o.length(d), 1, 1e-9);
    const g = o.directionToGizmo(c, d);
    close(g.x, x, 1e-9);
    close(g.y, y, 1e-9);
    assert.equal(g.back, back);
  }
  // Outside the disc snaps to the rim (perpendicular to the view).
  const rim = o.gizmoToDirection(c, 3, 0);
  closeV(rim, o.cameraBasis(c).right, 1e-9);
});

test('gizmo: the upper left of the disc is a light from the upper left of the view', () => {
  const c = cam(0, 0);
  const d = o.gizmoToDirection(c, -0.5, 0.5);
  const a = o.anglesFromDir(d);
  assert.ok(a.elevation_deg > 0, 'up');
  assert.ok(a.azimuth_deg < 0, 'left of a camera on +x is -y');
});

test('pinch zooms by the change of span and pans by the midpoint', () => {
  const a = o.pinchState({ x: 0, y: 0 }, { x: 100, y: 0 });
  assert.deepEqual(a, { span: 100, x: 50, y: 0 });
  const b = o.pinchState({ x: -50, y: 0 }, { x: 150, y: 0 });
  const c = o.applyPinch(cam(0, 0, 4, 90), a, b, 100);
  close(c.distance, 2);
  assert.ok(!o.isPanned(c));
  const moved = o.applyPinch(cam(0, 0, 4, 90), a, { ...a, x: 60 }, 100);
  assert.ok(o.isPanned(moved));
  assert.ok(!o.isPanned(o.applyPinch(cam(0, 0, 4, 90), a, { ...a, x: 60 }, 100, false)));
});

test('fitDistance moves back for portrait views so that the width fits', () => {
  assert.equal(o.fitDistance(2.5, 1.6), 2.5);
  close(o.fitDistance(2.5, 0.5), 5);
  assert.equal(o.fitDistance(2.5, 0.01), o.LIMITS.maxDistance);
  assert.equal(o.fitDistance(2.5, NaN), 2.5);
  // At the target plane, the portrait half-width equals the landscape half-height.
  const t = Math.tan((15 * Math.PI) / 180);
  close(o.fitDistance(2.5, 0.6) * t * 0.6, 2.5 * t);
});

test('edgeMarker: a point in the view is drawn where it projects', () => {
  const c = cam(0, 0, 4, 30);
  const m = o.edgeMarker(c, [0, 0, 0], 400, 200, 16);
  assert.equal(m.inside, true);
  close(m.x, 200);
  close(m.y, 100);
});

test('edgeMarker: a point off to the right gets the right edge, pointing right', () => {
  const c = cam(0, 0, 4, 30);
  const { right } = o.cameraBasis(c);
  const m = o.edgeMarker(c, o.scale(right, 50), 400, 200, 16);
  assert.equal(m.inside, false);
  close(m.x, 400 - 16);
  close(m.y, 100);
  close(m.angle, 0);
});

test('edgeMarker: above and to the left hits the edge it crosses first, along the direction', () => {
  const c = cam(30, 20, 3, 30);
  const { right, up } = o.cameraBasis(c);
  // 3 units left and 1 up at the target's depth: the direction (-3, -1) on screen (y down).
  const p = o.add(o.scale(right, -30), o.scale(up, 10));
  const m = o.edgeMarker(c, p, 400, 200, 10);
  assert.equal(m.inside, false);
  close(m.angle, Math.atan2(-1, -3), 1e-9);
  // The left edge (inset 10) comes first: x = 10, y = 100 - 190/3.
  close(m.x, 10);
  close(m.y, 100 - 190 / 3, 1e-9);
});

test('edgeMarker: a point behind the camera points the way to turn, not mirrored', () => {
  const c = cam(0, 0, 4, 30);
  const { eye, forward, right } = o.cameraBasis(c);
  // Behind the eye and a little to the right: its projection would land on the left.
  const p = o.add(o.add(eye, o.scale(forward, -5)), o.scale(right, 1));
  const m = o.edgeMarker(c, p, 300, 300, 12);
  assert.equal(m.inside, false);
  close(m.angle, 0);
  close(m.x, 300 - 12);
  // Straight behind: the bottom edge.
  const b = o.edgeMarker(c, o.add(eye, o.scale(forward, -5)), 300, 300, 12);
  assert.equal(b.inside, false);
  close(b.angle, Math.PI / 2);
  close(b.y, 300 - 12);
});

test('edgeMarker: a point inside the view but within the margin counts as outside', () => {
  const c = cam(0, 0, 4, 30);
  const { right } = o.cameraBasis(c);
  // Half-width at the target's depth is 4·tan(15°)·aspect(1) = 1.0718: 0.99 of it is near the edge.
  const p = o.scale(right, 4 * Math.tan((15 * Math.PI) / 180) * 0.99);
  const m = o.edgeMarker(c, p, 200, 200, 16);
  assert.equal(m.inside, false);
  close(m.x, 200 - 16);
  assert.ok(o.edgeMarker(c, p, 200, 200, 0).inside);
});
