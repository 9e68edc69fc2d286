import { test } from 'node:test';
import assert from 'node:assert/strict';
import { decodeHash, defaultState, encodeHash, hashChange } from '../js/scene.js';

// The link's state transitions (share-link.js reacts to them on `hashchange`).

test('the hash the page wrote itself is no change', () => {
  const h = encodeHash('demo', defaultState());
  assert.equal(hashChange(`#${h}`, h, 'demo'), null);
  assert.equal(hashChange(h, h, 'demo'), null, 'with or without #');
});

test("a link of another volume opens that volume, with the link's state pending", () => {
  const s = { ...defaultState(), algorithm: 'standard' };
  const h = encodeHash('brain', s);
  const c = hashChange(`#${h}`, 'something-else', 'demo');
  assert.equal(c.open, 'brain');
  assert.equal(c.apply, undefined);
  assert.deepEqual(c.decoded, decodeHash(h));
  assert.equal(c.decoded.algorithm, 'standard');
});

test("a link of the open volume (or naming none) is applied to it", () => {
  const s = defaultState();
  s.camera.azimuth_deg = 123;
  const h = encodeHash('demo', s);
  const c = hashChange(`#${h}`, null, 'demo');
  assert.equal(c.open, undefined);
  assert.equal(c.apply.volume, 'demo');
  assert.equal(c.apply.scene.camera.azimuth_deg, 123);
  const none = hashChange(`#${encodeHash(null, s)}`, null, 'demo');
  assert.equal(none.apply.volume, null, 'no volume named: the open one');
});

test('an empty or damaged hash is applied as nothing in particular, never throws', () => {
  const c = hashChange('', 'x', 'demo');
  assert.deepEqual(c.apply, decodeHash(''));
  const d = hashChange('#s=%%%not-base64', null, 'demo');
  assert.equal(d.apply.scene, null);
});
