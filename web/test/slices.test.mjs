import { test } from 'node:test';
import assert from 'node:assert/strict';
import * as S from '../js/slices.js';

const close = (a, b, eps = 1e-12) => assert.ok(Math.abs(a - b) <= eps, `${a} vs ${b}`);

test('panes map their image to RAS as the server cuts it', () => {
  // Upper left corner of each pane.
  assert.deepEqual(S.planePoint('axial', 0.3, 0, 0), [1, 1, 0.3], 'axial: R at the left, A at the top');
  assert.deepEqual(S.planePoint('coronal', 0.3, 0, 0), [1, 0.3, 1], 'coronal: R at the left, S at the top');
  assert.deepEqual(S.planePoint('sagittal', 0.3, 0, 0), [0.3, 0, 1], 'sagittal: P at the left, S at the top');
  assert.deepEqual(S.EDGES.axial, { left: 'R', right: 'L', top: 'A', bottom: 'P' });
  for (const axis of S.AXES) {
    const p = S.planePoint(axis, 0.7, 0.25, 0.6);
    assert.equal(p[S.NORMAL[axis]], 0.7);
    const { u, v } = S.imagePoint(axis, p);
    close(u, 0.25);
    close(v, 0.6);
  }
  // Out of range and NaN are clamped (the server refuses them).
  assert.deepEqual(S.planePoint('axial', 2, -1, NaN), [1, 0.5, 1]);
});

test('a click in one pane moves the crosshair in the other two', () => {
  const c = [0.5, 0.5, 0.5];
  const { crosshair, changed } = S.clickCrosshair('axial', c, 0.25, 0.75);
  assert.deepEqual(crosshair, [0.75, 0.25, 0.5], 'x = 1 − u, y = 1 − v, z kept');
  assert.deepEqual(changed, ['coronal', 'sagittal']);
  assert.equal(S.positionOf('coronal', crosshair), 0.25);
  assert.equal(S.positionOf('sagittal', crosshair), 0.75);
  assert.equal(S.positionOf('axial', crosshair), 0.5, 'the clicked pane keeps its slice');
  // The crosshair is drawn where it is in each pane.
  for (const axis of S.AXES) {
    const { u, v } = S.imagePoint(axis, crosshair);
    const back = S.planePoint(axis, S.positionOf(axis, crosshair), u, v);
    back.forEach((x, i) => close(x, crosshair[i]));
  }
  // A click that moves only one line changes only that pane.
  const again = S.clickCrosshair('sagittal', crosshair, 0.25, 0.5);
  assert.deepEqual(again.crosshair, [0.75, 0.25, 0.5]);
  assert.deepEqual(again.changed, []);
  const z = S.clickCrosshair('sagittal', crosshair, 0.25, 0.0);
  assert.deepEqual(z.changed, ['axial']);
});

test('stepping through slices lands on voxel centres and stays inside', () => {
  const dims = [4, 8, 10];
  const c = [0.5, 0.5, 0.5];
  assert.deepEqual(S.stepCrosshair('axial', c, dims, 1), [0.5, 0.5, 6.5 / 10]);
  assert.deepEqual(S.stepCrosshair('axial', c, dims, -100), [0.5, 0.5, 0.5 / 10]);
  assert.deepEqual(S.stepCrosshair('sagittal', c, dims, 100), [3.5 / 4, 0.5, 0.5]);
  assert.deepEqual(S.sliceIndex('coronal', [0, 1, 0], dims), { index: 7, count: 8 });
  assert.deepEqual(S.sliceIndex('axial', [0, 0, 0], dims), { index: 0, count: 10 });
});

test('pane sizes keep the plane aspect and the frame limit', () => {
  const vol = { dims: [10, 20, 30], spacing: [1, 0.5, 2], bounds_min: [0, 0, 0], bounds_max: [10, 10, 60] };
  assert.deepEqual(S.planeSizeMm(vol, 'axial'), [10, 10]);
  assert.deepEqual(S.planeSizeMm(vol, 'sagittal'), [10, 60]);
  assert.deepEqual(S.planeSizeMm({ dims: [10, 20, 30], spacing: [1, 0.5, 2] }, 'coronal'), [10, 60]);
  assert.deepEqual(S.planeSizeMm({ bounds: { min: [0, 0, 0], max: [4, 6, 8] } }, 'coronal'), [4, 8]);
  const p = S.paneSize([10, 60], 200, 150, 2);
  close(p.cssH, 150);
  close(p.cssW, 25);
  assert.deepEqual([p.width, p.height], [50, 300]);
  const wide = S.paneSize([100, 10], 200, 150, 1, 64);
  assert.deepEqual([wide.width, wide.height], [64, 20]);
});

test('messages and the readout', () => {
  assert.deepEqual(S.sliceMsg('axial', 0.5, 10, 20), { type: 'slice', axis: 'axial', position: 0.5, width: 10, height: 20, id: 'axial' });
  assert.deepEqual(S.probeMsg([0.1, 2, -1], 7), { type: 'probe', point: [0.1, 1, 0], id: 7 });
  const r = S.readoutEntries({
    values: [
      { name: 'CT', value: 40.23456, unit: 'HU', labels: false, label: null },
      { name: 'MRI', value: 0.5, unit: null, labels: false },
      { name: 'labels', value: 2, unit: null, labels: true, label: 2, label_name: 'lesion' },
      { name: 'atlas', value: 3.0, labels: true, label: 3, label_name: null },
    ],
  });
  assert.deepEqual(r.map((e) => e.text), ['40.23 HU', '0.5', '2 · lesion', 'label 3']);
  assert.deepEqual(S.readoutEntries(null), []);
  assert.equal(S.formatValue(-1000), '-1000');
  assert.equal(S.formatValue(NaN), '–');
  assert.equal(S.sliceHeader({ kind: 'view', axis: 'axial' }), null);
  assert.equal(S.sliceHeader({ kind: 'slice', axis: 'up' }), null);
  assert.deepEqual(S.sliceHeader({ kind: 'slice', axis: 'axial', position: 0.5, index: 3, count: 8, size_mm: [1, 2], scene_seq: 4 }), {
    axis: 'axial', position: 0.5, index: 3, count: 8, sizeMm: [1, 2], sceneSeq: 4,
  });
});
