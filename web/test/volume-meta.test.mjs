import { test } from 'node:test';
import assert from 'node:assert/strict';
import { mergeVolume, needsDetails, sceneCaps } from '../js/volume-meta.js';

test("the REST details fill in what ready did not say, ready's values win", () => {
  const ready = { id: 'demo', name: 'Demo', modalities: [{ name: 'CT', range: null, unit: '', histogram: null }], algorithms: ['standard'], defaultScene: null, dims: [64, 64, 64] };
  const details = {
    id: 'demo',
    name: 'Demo volume',
    modalities: [{ name: 'CT', range: [-1000, 2000], unit: 'HU', histogram: [1, 2], labels: false, labelNames: null }],
    algorithms: ['standard', 'deferred'],
    defaultScene: { camera: {} },
    dims: [32, 32, 32],
    spacing: [1, 1, 1],
  };
  const m = mergeVolume(ready, details);
  assert.equal(m.name, 'Demo', "ready's name");
  assert.deepEqual(m.modalities[0].range, [-1000, 2000]);
  assert.equal(m.modalities[0].unit, 'HU');
  assert.deepEqual(m.modalities[0].histogram, [1, 2]);
  assert.deepEqual(m.algorithms, ['standard'], "ready's algorithms");
  assert.deepEqual(m.defaultScene, { camera: {} }, 'the default scene from the details');
  assert.deepEqual(m.dims, [64, 64, 64]);
  assert.deepEqual(m.spacing, [1, 1, 1]);
  assert.equal(mergeVolume(ready, null), ready, 'no details: ready as it was');
  assert.deepEqual(mergeVolume({ ...ready, modalities: [] }, details).modalities.map((x) => x.name), ['CT'], "the details' modalities when ready has none");
});

test("what the server's scene takes, from ready's full scene", () => {
  assert.deepEqual(sceneCaps(null), { pan: true, qualityKeys: null }, 'nothing known: pan, send every quality field');
  assert.equal(sceneCaps({ camera: { distance: 3 } }).pan, false, 'a camera without target: no pan');
  assert.equal(sceneCaps({ camera: { target: [0, 0, 0] } }).pan, true);
  assert.deepEqual([...sceneCaps({ quality: { layers: 8, step_voxels: 1 } }).qualityKeys], ['layers', 'step_voxels']);
});

test('details are fetched while modalities or their histograms are missing', () => {
  assert.equal(needsDetails({ modalities: [] }), true);
  assert.equal(needsDetails({ modalities: [{ histogram: [1] }, { histogram: null }] }), true);
  assert.equal(needsDetails({ modalities: [{ histogram: [1] }] }), false);
});
