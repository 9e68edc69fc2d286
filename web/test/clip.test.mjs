import { test } from 'node:test';
import assert from 'node:assert/strict';
import * as cl from '../js/clip.js';
import { History } from '../js/history.js';
import { defaultCamera } from '../js/orbit.js';
import * as sc from '../js/scene.js';

const cut = () => ({ box: [[0, 0.1, 0], [0.5, 1, 0.9]], planes: [{ normal: [0, 1, 1], offset: 0.3 }] });

test('validateClip mirrors the server: ranges, empty boxes, at most 4 planes, zero normals, offsets', () => {
  assert.equal(cl.validateClip(cut()), null);
  assert.equal(cl.validateClip({}), null, 'both parts may be missing');
  assert.equal(cl.validateClip({ box: [[0, 0, 0], [1, 1, 1]] }), null);
  const bad = (clip) => cl.validateClip(clip)?.field;
  assert.equal(bad(null), 'clip');
  assert.equal(bad([1, 2]), 'clip');
  assert.equal(bad({ box: [[0, 0, 0], [1, 1, 1]], extra: 1 }), 'clip.extra');
  assert.equal(bad({ box: [[0, 0, 0], [1.5, 1, 1]] }), 'clip.box[1][0]');
  assert.equal(bad({ box: [[0, -0.1, 0], [1, 1, 1]] }), 'clip.box[0][1]');
  assert.equal(bad({ box: [[0, 0, 'a'], [1, 1, 1]] }), 'clip.box[0][2]');
  assert.equal(bad({ box: [[0, 0, 0], [1, 1, NaN]] }), 'clip.box[1][2]');
  assert.equal(bad({ box: [[0, 0, 0], [1, 1]] }), 'clip.box');
  assert.equal(bad({ box: [[0.5, 0, 0], [0.5, 1, 1]] }), 'clip.box[0][0]', 'x0 < x1');
  assert.match(cl.validateClip({ box: [[0, 0, 0.7], [1, 1, 0.2]] }).message, /empty along z/);
  const p = (normal, offset = 0) => ({ normal, offset });
  assert.equal(bad({ planes: [p([1, 0, 0]), p([0, 1, 0]), p([0, 0, 1]), p([1, 1, 0])] }), undefined, '4 planes');
  assert.equal(bad({ planes: [p([1, 0, 0]), p([0, 1, 0]), p([0, 0, 1]), p([1, 1, 0]), p([0, 1, 1])] }), 'clip.planes');
  assert.equal(bad({ planes: [p([0, 0, 0])] }), 'clip.planes[0].normal');
  assert.equal(bad({ planes: [p([0, 1, 0]), p([0, Infinity, 0])] }), 'clip.planes[1].normal[1]');
  assert.equal(bad({ planes: [p([0, 1, 0], 1000.5)] }), 'clip.planes[0].offset');
  assert.equal(bad({ planes: [p([0, 1, 0], -1000)] }), undefined, 'd = −1000 is allowed');
  assert.equal(bad({ planes: [{ normal: [0, 1, 0] }] }), 'clip.planes[0].offset', 'offset required');
  assert.equal(bad({ planes: [{ normal: [0, 1, 0], offset: 0, d: 1 }] }), 'clip.planes[0].d');
  assert.equal(bad({ planes: {} }), 'clip.planes');
});

test('readClip rounds as sent and checks again: a box that rounds to empty is refused', () => {
  assert.deepEqual(cl.readClip(null).clip, cl.defaultClip());
  assert.deepEqual(cl.readClip({ planes: [{ normal: [0, 0, 1], offset: 0.123456 }] }).clip, { box: [[0, 0, 0], [1, 1, 1]], planes: [{ normal: [0, 0, 1], offset: 0.1235 }] });
  assert.equal(cl.readClip({ box: [[0.50001, 0, 0], [0.50004, 1, 1]] }).error.field, 'clip.box[0][0]');
});

test('the patch: the whole clip, null when it clips nothing; buildScene carries it', () => {
  assert.equal(cl.clipPatch(cl.defaultClip()), null);
  assert.equal(cl.clipPatch(undefined), null);
  assert.deepEqual(cl.clipPatch(cut()), cut());
  const s = sc.defaultState();
  assert.equal(sc.buildScene(s).clip, null, 'null: the server removes an old clip');
  s.clip = cut();
  assert.deepEqual(sc.buildScene(s).clip, cut(), 'box and every plane, whole');
  s.clip = cl.setBoxBound(cl.defaultClip(), 0, 1, 0.5);
  assert.deepEqual(sc.buildScene(s).clip, { box: [[0, 0, 0], [0.5, 1, 1]], planes: [] });
  assert.equal(cl.validateClip(sc.buildScene(s).clip), null);
});

test('the URL hash carries the clip and round-trips it; a link without one clips nothing', () => {
  const s = sc.defaultState();
  s.tfs = sc.tfsForModalities(['CT']);
  s.clip = cut();
  const h = sc.encodeHash('demo', s);
  const back = sc.stateFromHash({ ...sc.defaultState(), tfs: sc.tfsForModalities(['CT']) }, sc.decodeHash(h));
  assert.deepEqual(back.clip, cut());
  // No clip: none in the link, and restoring it over a clipped state clears the clip.
  const plain = sc.encodeHash('demo', { ...s, clip: cl.defaultClip() });
  assert.ok(!('clip' in sc.decodeHash(plain).scene), 'an empty clip is left out of the link');
  assert.deepEqual(sc.stateFromHash(s, sc.decodeHash(plain)).clip, cl.defaultClip());
});

test('a link with a bad clip restores the rest and skips the clip with a warning', () => {
  const base = { ...sc.defaultState(), tfs: sc.tfsForModalities(['CT']) };
  const scene = { camera: { azimuth_deg: 77 }, clip: { box: [[0.6, 0, 0], [0.2, 1, 1]] } };
  const hash = `v=demo&s=${Buffer.from(JSON.stringify(scene)).toString('base64url')}`;
  const warnings = [];
  const s = sc.stateFromHash(base, sc.decodeHash(hash), warnings);
  assert.equal(s.camera.azimuth_deg, 77);
  assert.deepEqual(s.clip, cl.defaultClip());
  assert.equal(warnings.length, 1);
  assert.equal(warnings[0].field, 'clip.box[0][0]');
  // Nothing refused reaches the link written from that state.
  assert.ok(!('clip' in sc.decodeHash(sc.encodeHash('demo', s)).scene));
});

test('export and import carry the clip; an imported bad clip is skipped with a warning, never sent', () => {
  const s = { ...sc.defaultState(), tfs: sc.tfsForModalities(['CT']) };
  s.clip = cut();
  const doc = sc.exportDocument(s);
  assert.deepEqual(doc.clip, cut());
  assert.ok(!('clip' in sc.exportDocument({ ...s, clip: cl.defaultClip() })), 'no clip field when nothing is clipped');
  const fresh = { ...sc.defaultState(), tfs: sc.tfsForModalities(['CT']) };
  assert.deepEqual(sc.importDocument(fresh, doc).clip, cut());
  // A scene file without a clip clips nothing.
  assert.deepEqual(sc.importDocument(s, { camera: { azimuth_deg: 10 } }).clip, cl.defaultClip());
  // Five planes: the server would refuse it. The rest is imported; the clip stays as it was.
  const planes = Array.from({ length: 5 }, () => ({ normal: [1, 0, 0], offset: 0 }));
  const warnings = [];
  const skipped = [];
  const got = sc.importDocument(s, { camera: { azimuth_deg: 12 }, clip: { planes } }, skipped, warnings);
  assert.equal(got.camera.azimuth_deg, 12);
  assert.deepEqual(got.clip, cut(), 'the clip before the import stays');
  assert.deepEqual(skipped, []);
  assert.equal(warnings[0].field, 'clip.planes');
  assert.deepEqual(sc.buildScene(got).clip, cut(), 'what is sent is the clip kept, never the bad one');
  // A file with only a clip is a scene.
  assert.deepEqual(sc.importDocument(fresh, { clip: { box: [[0, 0, 0], [1, 1, 0.5]] } }).clip.box, [[0, 0, 0], [1, 1, 0.5]]);
});

test('reset scene clears the clip (the default state has none)', () => {
  assert.ok(cl.clipsNothing(sc.defaultState().clip));
  assert.ok(cl.clipsNothing(sc.applyScene(sc.defaultState(), { camera: {} }).clip));
});

test('every clip change is an undo step; a drag (merge) is one step however slow', () => {
  const h = new History({ gapMs: 500 });
  const s = sc.defaultState();
  h.reset(s);
  const a = { ...s, clip: cl.setBoxBound(s.clip, 0, 1, 0.5) };
  h.record(a, 1000, { step: true });
  // A slow drag: a step at its start, its moves seconds apart merged.
  let t = 5000;
  let cur = a;
  for (let i = 0; i < 5; i++) {
    cur = { ...cur, clip: cl.setBoxBound(cur.clip, 2, 1, 0.9 - i * 0.1) };
    h.record(cur, (t += 2000), { step: i === 0, merge: i > 0 });
  }
  assert.deepEqual(h.undo().clip, a.clip, 'the whole drag undone at once');
  assert.deepEqual(h.undo().clip, s.clip, 'then the panel edit');
  assert.equal(h.undo(), null);
});

test('panel edits: bounds clamp to keep the box non-empty; planes add, flip, update, remove', () => {
  let c = cl.defaultClip();
  c = cl.setBoxBound(c, 0, 1, 0.5);
  assert.deepEqual(c.box, [[0, 0, 0], [0.5, 1, 1]]);
  c = cl.setBoxBound(c, 0, 0, 0.9);
  assert.equal(c.box[0][0], 0.49, 'min stays MIN_BOX_SIZE below max');
  c = cl.setBoxBound(c, 1, 1, -3);
  assert.equal(c.box[1][1], 0.01);
  c = cl.setBoxBound(c, 2, 1, 7);
  assert.equal(c.box[1][2], 1);
  assert.equal(cl.validateClip(c), null);
  const cam = { azimuth_deg: 0, elevation_deg: 0, distance: 3, fov_y_deg: 30, target: [0, 0, 0] };
  let p = cl.defaultClip();
  for (let i = 0; i < 4; i++) p = cl.addPlane(p, cam, [1, 1, 1]);
  assert.equal(p.planes.length, 4);
  assert.equal(cl.addPlane(p, cam, [1, 1, 1]), null, 'at most 4');
  // From +x the new plane faces the camera: its normal points at the eye, cutting the near half.
  assert.deepEqual(p.planes[0], { normal: [1, 0, 0], offset: 0 });
  assert.equal(cl.presetOf(p.planes[0].normal), '+x');
  assert.equal(cl.presetSide('+x'), 'R');
  assert.equal(cl.presetSide('-z'), 'I');
  p = cl.updatePlane(p, 1, { offset: 0.2 });
  p = cl.flipPlane(p, 1);
  assert.deepEqual(p.planes[1], { normal: [-1, 0, 0], offset: -0.2 });
  p = cl.updatePlane(p, 2, { normal: [0, 0, -1], offset: 5000 });
  assert.deepEqual(p.planes[2], { normal: [0, 0, -1], offset: 1000 });
  p = cl.removePlane(p, 0);
  assert.equal(p.planes.length, 3);
  assert.equal(cl.validateClip(p), null);
  assert.equal(cl.offsetRange([1, 0, 0]), 0.5);
  // A view plane on a flat box: the fractional normal is the world normal times the extent.
  const n = cl.viewNormal({ ...cam, azimuth_deg: 45 }, [2, 1, 1]);
  assert.ok(Math.abs(n[0] / n[1] - 2) < 1e-3, `${n}`);
});

test('handles: a drag along the axis on screen moves that face by the projected amount, clamped', () => {
  // From the subject's front-right (azimuth 0: the camera on +x, looking at −x), world +y runs
  // to the right on screen and +z up.
  const cam = { azimuth_deg: 0, elevation_deg: 0, distance: 3, fov_y_deg: 0, target: [0, 0, 0] };
  const extent = [100, 100, 100];
  const [w, h] = [400, 400];
  const box = cl.defaultClip().box;
  const hy = cl.faceHandle(cam, box, 1, 1, extent, w, h);
  // Orthographic, one diameter (2 radii) high: the box is 2/√3 radii wide = 400/√3 px.
  const px = 400 / Math.sqrt(3);
  assert.ok(Math.abs(hy.dir[0] - px) < 0.5 && Math.abs(hy.dir[1]) < 1e-6, `+y runs right: ${hy.dir}`);
  assert.ok(Math.abs(hy.x - (200 + px / 2)) < 0.5);
  const hz = cl.faceHandle(cam, box, 2, 0, extent, w, h);
  assert.ok(hz.dir[1] < -100, '+z runs up (screen y down)');
  // Drag the y max face left by a quarter of the box: y max 1 → 0.75. Vertical motion adds nothing.
  const moved = cl.dragFace({ cam, box, axis: 1, side: 1, extent, width: w, height: h, dx: -px / 4, dy: 37 });
  assert.deepEqual(moved, [[0, 0, 0], [1, 0.75, 1]]);
  // Past the other face: clamped to keep the box MIN_BOX_SIZE long; past 1: clamped to 1.
  assert.equal(cl.dragFace({ cam, box, axis: 1, side: 1, extent, width: w, height: h, dx: -5 * px, dy: 0 })[1][1], 0.01);
  assert.equal(cl.dragFace({ cam, box, axis: 1, side: 1, extent, width: w, height: h, dx: 5 * px, dy: 0 })[1][1], 1);
  // Dragging the z min face up by half the box.
  assert.equal(cl.dragFace({ cam, box, axis: 2, side: 0, extent, width: w, height: h, dx: 0, dy: -px / 2 })[0][2], 0.5);
  // The x axis points at the viewer here: its faces do not move.
  assert.deepEqual(cl.dragFace({ cam, box, axis: 0, side: 1, extent, width: w, height: h, dx: 50, dy: 50 }), box);
  // Hit testing: the y max handle, not the x faces that project onto the centre.
  assert.deepEqual(cl.hitFace(cam, box, extent, w, h, hy.x + 3, hy.y - 2, 12), { axis: 1, side: 1 });
  assert.equal(cl.hitFace(cam, box, extent, w, h, 20, 20, 12), null, 'empty space is no handle: the orbit keeps it');
});

test('handles follow the camera: a perspective view from another side', () => {
  const cam = { ...defaultCamera(), azimuth_deg: 90, elevation_deg: 0 }; // on +y, looking at −y: +x runs left
  const extent = [120, 80, 60];
  const hx = cl.faceHandle(cam, cl.defaultClip().box, 0, 1, extent, 640, 480);
  assert.ok(hx.dir[0] < 0 && Math.abs(hx.dir[1]) < 1e-6, `${hx.dir}`);
  const moved = cl.dragFace({ cam, box: cl.defaultClip().box, axis: 0, side: 1, extent, width: 640, height: 480, dx: -0.3 * hx.dir[0], dy: 0 });
  assert.ok(Math.abs(moved[1][0] - 0.7) < 2e-3, `x max ${moved[1][0]}`);
  assert.deepEqual(cl.boxExtent({ bounds: { min: [0, 0, 0], max: [120, 80, 60] } }), extent);
  assert.deepEqual(cl.boxExtent({ dims: [64, 64, 32], spacing: [1, 1, 2] }), [64, 64, 64]);
  assert.deepEqual(cl.boxExtent(null), [1, 1, 1]);
  assert.equal(cl.BOX_EDGES.length, 12);
  assert.equal(cl.describeClip(cut()), 'x 0–50 %, y 10–100 %, z 0–90 %, 1 plane');
});

test('a plane’s cut through the crop box: the polygon drawn over the view', () => {
  const box = cl.defaultClip().box;
  const square = cl.planePolygon(box, { normal: [0, 0, 1], offset: 0 });
  assert.equal(square.length, 4, 'a horizontal plane through the centre cuts a square');
  for (const p of square) assert.ok(Math.abs(p[2] - 0.5) < 1e-9);
  // In order around it: consecutive corners are neighbours (one coordinate differs).
  for (let i = 0; i < 4; i++) {
    const [a, b] = [square[i], square[(i + 1) % 4]];
    assert.equal([0, 1].filter((k) => Math.abs(a[k] - b[k]) > 1e-9).length, 1, `${a} → ${b}`);
  }
  assert.equal(cl.planePolygon(box, { normal: [1, 1, 1], offset: 0 }).length, 6, 'a diagonal plane cuts a hexagon');
  assert.deepEqual(cl.planePolygon(box, { normal: [1, 0, 0], offset: 0.7 }), [], 'a plane beyond the box cuts nothing');
  assert.equal(cl.planePolygon([[0, 0, 0], [0.5, 1, 1]], { normal: [1, 0, 0], offset: 0.25 }).length, 0, 'nor one beyond the crop box');
});
