import { test } from 'node:test';
import assert from 'node:assert/strict';
import * as sc from '../js/scene.js';
import { presetPoints } from '../js/tf.js';

function sample() {
  const s = sc.defaultState();
  s.tfs = sc.tfsForModalities(['CT', 'MRI']);
  s.lights.push({ type: 'point', azimuth_deg: 120, elevation_deg: 10, distance: 3, color: [1, 0.8, 0.6], intensity: 2 });
  s.camera = { ...s.camera, azimuth_deg: -42.5, target: [0.1, 0, -0.2] };
  s.tfs.MRI.visible = false;
  s.algorithm = 'standard';
  return s;
}

test('buildScene has the scene JSON shape of docs/scene.md', () => {
  const scene = sc.buildScene(sample());
  assert.deepEqual(Object.keys(scene).sort(), ['ambient', 'background', 'camera', 'clip', 'lights', 'quality', 'shading', 'transfer_functions']);
  assert.equal(scene.clip, null, 'no clipping is sent as null (a merge patch removes an old clip)');
  assert.deepEqual(Object.keys(scene.camera).sort(), ['azimuth_deg', 'distance', 'elevation_deg', 'fov_y_deg', 'target']);
  assert.equal(scene.lights.length, 2);
  assert.equal(scene.lights[0].type, 'directional');
  assert.ok(!('distance' in scene.lights[0]), 'a directional light has no distance');
  assert.equal(scene.lights[1].distance, 3);
  assert.ok(scene.transfer_functions.CT.points.length >= 2);
  assert.ok(scene.transfer_functions.MRI.points.every((p) => p[4] === 0), 'hidden is sent transparent');
  for (const p of scene.transfer_functions.CT.points) assert.equal(p.length, 5);
  assert.equal(scene.quality.step_voxels, 0.5);
  assert.deepEqual(Object.keys(scene.quality).sort(), ['entry_points', 'layers', 'light_oversampling', 'step_voxels']);
  const only = sc.buildScene(sample(), { qualityKeys: new Set(['step_voxels']) });
  assert.deepEqual(only.quality, { step_voxels: 0.5 }, 'only the fields the server knows');
  JSON.stringify(scene); // serializable
});

test('buildScene leaves the pan target out when not panned or when the server has no pan', () => {
  const s = sample();
  assert.ok(!('target' in sc.buildScene(s, { pan: false }).camera));
  s.camera.target = [0, 0, 0];
  assert.ok(!('target' in sc.buildScene(s).camera));
});

test('hash round trip restores the state, hidden modalities included', () => {
  const s = sample();
  const hash = sc.encodeHash('demo', s);
  assert.ok(!hash.includes('{'), 'the scene is base64url, not raw JSON');
  const decoded = sc.decodeHash('#' + hash);
  assert.equal(decoded.volume, 'demo');
  assert.equal(decoded.algorithm, 'standard');
  assert.deepEqual(decoded.hidden, ['MRI']);
  const base = sc.defaultState();
  base.tfs = sc.tfsForModalities(['CT', 'MRI']);
  const r = sc.stateFromHash(base, decoded);
  assert.deepEqual(sc.buildScene(r), sc.buildScene(s));
  assert.equal(r.algorithm, 'standard');
  assert.equal(r.tfs.MRI.visible, false);
  // The hidden modality's own curve survived (it is not the all-zero one).
  assert.ok(r.tfs.MRI.points.some((p) => p[4] > 0));
  // Unicode modality names survive base64url.
  const u = sc.defaultState();
  u.tfs = { 'Fluo-ä/β': { points: presetPoints('magma'), visible: true } };
  const back = sc.stateFromHash(sc.defaultState(), sc.decodeHash(sc.encodeHash('x', u)));
  assert.ok(back.tfs['Fluo-ä/β']);
});

test('decodeHash tolerates empty and damaged hashes', () => {
  assert.deepEqual(sc.decodeHash(''), { volume: null, algorithm: null, scene: null, hidden: [], opacity: {} });
  const d = sc.decodeHash('#v=demo&a=bogus&s=%%%not-base64');
  assert.equal(d.volume, 'demo');
  assert.equal(d.algorithm, null);
  assert.equal(d.scene, null);
});

test('applyScene clamps and ignores bad values', () => {
  const s = sc.applyScene(sc.defaultState(), {
    camera: { azimuth_deg: 400, elevation_deg: 120, distance: -3, fov_y_deg: 'x' },
    lights: [{ type: 'laser', azimuth_deg: NaN, color: [2, -1, 0.5], intensity: 1e9 }],
    ambient: 7,
    quality: { layers: 33, light_oversampling: 2, step_voxels: 0 },
    transfer_functions: { CT: { points: [[0.5, 1, 1, 1, 0.5]] }, Bad: { points: 'no' } },
  });
  assert.equal(s.camera.azimuth_deg, 40);
  assert.equal(s.camera.elevation_deg, 89.5);
  assert.equal(s.camera.distance, 1.05);
  assert.equal(s.camera.fov_y_deg, 30);
  assert.equal(s.lights[0].type, 'directional');
  assert.deepEqual(s.lights[0].color, [1, 0, 0.5]);
  assert.equal(s.lights[0].intensity, 1e3);
  assert.equal(s.ambient, 7);
  assert.equal(s.quality.layers, 31);
  assert.equal(s.quality.light_oversampling, 2);
  assert.equal(s.quality.step_voxels, 0.05);
  assert.equal(s.tfs.CT.points.length, 3, 'end points added');
  assert.ok(!s.tfs.Bad);
  assert.throws(() => sc.applyScene(sc.defaultState(), [1, 2]), /JSON object/);
});

test('export is a bare scene; import reads it back, modalities it omits become hidden', () => {
  const s = sample();
  const doc = sc.exportDocument(s);
  assert.ok(!('MRI' in doc.transfer_functions));
  assert.deepEqual(Object.keys(doc).sort(), ['ambient', 'background', 'camera', 'lights', 'quality', 'shading', 'transfer_functions']);
  const base = sc.defaultState();
  base.tfs = sc.tfsForModalities(['CT', 'MRI']);
  const r = sc.importDocument(base, JSON.parse(JSON.stringify(doc)));
  assert.equal(r.tfs.MRI.visible, false);
  assert.deepEqual(sc.buildScene(r).camera, sc.buildScene(s).camera);
  assert.deepEqual(sc.buildScene(r).lights, sc.buildScene(s).lights);
  assert.throws(() => sc.importDocument(base, { hello: 1 }), /none of the scene fields/);
  assert.throws(() => sc.importDocument(base, 'x'), /not a scene/);
});

test('tfsForModalities keeps existing curves and gives new modalities presets', () => {
  const prev = { CT: { points: [[0, 1, 0, 0, 0], [1, 1, 0, 0, 1]], visible: false } };
  const t = sc.tfsForModalities([{ name: 'CT' }, { name: 'PET' }], prev);
  assert.deepEqual(t.CT.points, prev.CT.points);
  assert.equal(t.CT.visible, false);
  assert.ok(t.PET.points.length > 2 && t.PET.visible);
  const sug = sc.tfsForModalities(['PET'], {}, { PET: { points: [[0.2, 1, 1, 1, 0.1]] } });
  assert.equal(sug.PET.points.length, 3);
});

test('buildScene leaves transfer_functions out while no modality is known', () => {
  assert.ok(!('transfer_functions' in sc.buildScene(sc.defaultState())));
});

test('a label modality gets a label transfer function', () => {
  const t = sc.tfsForModalities([{ name: 'labels', labels: true, range: [0, 7] }, { name: 'huge', labels: true, range: [0, 1e6] }]);
  assert.equal(t.labels.points.length, 2 + 2 * 7);
  assert.ok(t.huge.points.length < 2 + 2 * 7, 'too many labels: a colour map');
});

test('a modality the server suggests at zero opacity starts hidden, with a usable curve', () => {
  const zero = { points: [[0, 1, 1, 1, 0], [1, 1, 1, 1, 0]] };
  const t = sc.tfsForModalities([{ name: 'labels', labels: true, range: [0, 7] }, { name: 'CT' }], {}, { labels: zero, CT: zero });
  assert.equal(t.labels.visible, false);
  assert.ok(t.labels.points.some((p) => p[4] > 0));
  assert.equal(t.CT.visible, false);
  // Hidden is sent as zero opacity, as the server had it.
  const s = sc.defaultState();
  s.tfs = t;
  assert.ok(sc.buildScene(s).transfer_functions.labels.points.every((p) => p[4] === 0));
});

test('pickAlgorithm: the server default first, a shared link wins, an unoffered one is replaced', () => {
  const meta = { algorithms: ['deferred', 'standard', 'reference'], defaultAlgorithm: 'deferred' };
  // First volume of the page: the server's default, whatever the state held.
  assert.equal(sc.pickAlgorithm('standard', meta, { first: true }), 'deferred');
  assert.equal(sc.pickAlgorithm('deferred', { ...meta, defaultAlgorithm: 'standard' }, { first: true }), 'standard');
  // A link that names an offered algorithm wins; one that is not offered does not.
  assert.equal(sc.pickAlgorithm('deferred', meta, { first: true, requested: 'reference' }), 'reference');
  const noDeferred = { algorithms: ['standard', 'reference'], defaultAlgorithm: 'standard' };
  assert.equal(sc.pickAlgorithm('deferred', noDeferred, { first: true, requested: 'deferred' }), 'standard');
  // Later volumes keep the user's choice while it is offered.
  assert.equal(sc.pickAlgorithm('reference', meta, { first: false }), 'reference');
  assert.equal(sc.pickAlgorithm('deferred', noDeferred, { first: false }), 'standard');
  // No default named: the first offered; nothing known: the current one.
  assert.equal(sc.pickAlgorithm('deferred', { algorithms: ['standard'] }, { first: true }), 'standard');
  assert.equal(sc.pickAlgorithm('deferred', {}, { first: true }), 'deferred');
  assert.equal(sc.pickAlgorithm('deferred', null, {}), 'deferred');
});

test('import skips transfer functions of modalities the volume lacks, and says which', () => {
  const base = sc.defaultState();
  base.tfs = sc.tfsForModalities(['CT', 'MRI']);
  const tf = { points: [[0, 1, 1, 1, 0], [0.5, 1, 0, 0, 0.4], [1, 1, 1, 1, 1]] };
  const skipped = [];
  const r = sc.importDocument(base, { camera: { azimuth_deg: 12 }, transfer_functions: { CT: tf, T1: tf } }, skipped);
  assert.deepEqual(skipped, ['T1']);
  assert.deepEqual(Object.keys(r.tfs).sort(), ['CT', 'MRI'], 'no editor, and nothing sent, for T1');
  assert.equal(r.tfs.CT.visible, true);
  assert.equal(r.tfs.MRI.visible, false, 'a known modality the scene leaves out is hidden, as on the server');
  assert.ok(!('T1' in sc.buildScene(r).transfer_functions), 'the scene sent names no unknown modality');
  assert.equal(r.camera.azimuth_deg, 12);
  // Only unknown modalities: the scene says nothing about this volume's, nothing is hidden.
  const only = [];
  const r2 = sc.importDocument(base, { lights: [], transfer_functions: { T1: tf, PET: tf } }, only);
  assert.deepEqual(only, ['T1', 'PET']);
  assert.equal(r2.tfs.CT.visible, true);
  assert.equal(r2.tfs.MRI.visible, true);
  assert.equal(r2.lights.length, 0);
});

test('splitModalities and a link naming an unknown modality', () => {
  const tf = { points: [[0, 1, 1, 1, 0], [1, 1, 1, 1, 1]] };
  const scene = { ambient: 0.2, transfer_functions: { CT: tf, T1: tf } };
  assert.deepEqual(sc.splitModalities(scene, ['CT']), { scene: { ambient: 0.2, transfer_functions: { CT: tf } }, unknown: ['T1'] });
  assert.equal(sc.splitModalities(scene, null).scene, scene, 'nothing known: all kept');
  assert.deepEqual(sc.splitModalities({ ambient: 1 }, ['CT']), { scene: { ambient: 1 }, unknown: [] });
  // A link written before this check (an unknown modality in the hash) restores without it.
  const base = sc.defaultState();
  base.tfs = sc.tfsForModalities(['CT']);
  const s = sc.stateFromHash(base, sc.decodeHash(`v=demo&a=standard&s=${Buffer.from(JSON.stringify(scene)).toString('base64url')}`));
  assert.deepEqual(Object.keys(s.tfs), ['CT']);
  assert.equal(s.algorithm, 'standard');
  assert.equal(s.ambient, 0.2);
});

test('the opacity slider scales the scene sent and survives the link', () => {
  const base = sc.defaultState();
  base.tfs = sc.tfsForModalities(['CT', 'MRI']);
  base.tfs.CT.points = [[0, 1, 1, 1, 0], [0.5, 1, 0, 0, 0.8], [1, 1, 1, 1, 1]];
  base.tfs.CT.opacity = 0.25;
  const scene = sc.buildScene(base);
  assert.deepEqual(scene.transfer_functions.CT.points.map((p) => p[4]), [0, 0.2, 0.25]);
  assert.deepEqual(scene.transfer_functions.MRI.points, sc.buildScene({ ...base, tfs: { MRI: base.tfs.MRI } }).transfer_functions.MRI.points, 'MRI unscaled');
  const hash = sc.encodeHash('demo', base);
  assert.match(hash, /o=CT%3A0\.25/);
  const fresh = sc.defaultState();
  fresh.tfs = sc.tfsForModalities(['CT', 'MRI']);
  const back = sc.stateFromHash(fresh, sc.decodeHash(hash));
  assert.equal(back.tfs.CT.opacity, 0.25);
  assert.deepEqual(back.tfs.CT.points, base.tfs.CT.points, 'the link keeps the curve unscaled');
  assert.equal(back.tfs.MRI.opacity, undefined);
  assert.deepEqual(sc.decodeHash('o=CT:2,MRI:x,:0.5').opacity, {}, 'out-of-range and broken entries are ignored');
  // tfsForModalities keeps the slider for a kept curve.
  assert.equal(sc.tfsForModalities(['CT'], base.tfs).CT.opacity, 0.25);
});
