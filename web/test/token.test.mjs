import { test } from 'node:test';
import assert from 'node:assert/strict';
import { TOKEN_KEY, TokenStore, tokenPromptText } from '../js/token.js';

/** A fake Storage (the part the viewer uses). */
function fakeStorage(init = {}) {
  const m = new Map(Object.entries(init));
  return {
    getItem: (k) => (m.has(k) ? m.get(k) : null),
    setItem: (k, v) => m.set(k, String(v)),
    removeItem: (k) => m.delete(k),
    map: m,
  };
}
const throwing = () => {
  throw new Error('SecurityError: storage is disabled');
};

test('the token of ?token= wins over the kept ones', () => {
  const t = new TokenStore({ query: 'q', session: () => fakeStorage({ [TOKEN_KEY]: 's' }), local: () => fakeStorage({ [TOKEN_KEY]: 'l' }) });
  assert.equal(t.token, 'q');
});

test("this tab's token comes before the remembered one, which comes before none", () => {
  const local = fakeStorage({ [TOKEN_KEY]: 'l' });
  assert.equal(new TokenStore({ session: () => fakeStorage({ [TOKEN_KEY]: 's' }), local: () => local }).token, 's');
  assert.equal(new TokenStore({ session: () => fakeStorage(), local: () => local }).token, 'l');
  assert.equal(new TokenStore({ session: () => fakeStorage(), local: () => fakeStorage() }).token, null);
  assert.equal(new TokenStore().token, null, 'no storage at all');
});

test('a token entered is kept for the tab, and on the device only when remembered', () => {
  const session = fakeStorage();
  const local = fakeStorage({ [TOKEN_KEY]: 'old' });
  const t = new TokenStore({ session: () => session, local: () => local });
  t.set('new', true);
  assert.equal(t.token, 'new');
  assert.equal(session.getItem(TOKEN_KEY), 'new');
  assert.equal(local.getItem(TOKEN_KEY), 'new');
  t.set('other', false);
  assert.equal(session.getItem(TOKEN_KEY), 'other');
  assert.equal(local.getItem(TOKEN_KEY), null, 'not remembered: the device forgets the old one');
  assert.equal(new TokenStore({ session: () => fakeStorage(), local: () => local }).token, null, 'a new tab has none');
});

test('storage that throws (private mode) leaves the token for this page only', () => {
  const t = new TokenStore({ session: throwing, local: throwing });
  assert.equal(t.token, null);
  t.set('secret', true);
  assert.equal(t.token, 'secret');
  const setThrows = { getItem: () => null, setItem: throwing, removeItem: throwing };
  const u = new TokenStore({ session: () => setThrows, local: () => setThrows });
  u.set('x', false);
  assert.equal(u.token, 'x');
});

test('the headers carry the token as a bearer token, none without one', () => {
  const t = new TokenStore();
  assert.deepEqual(t.headers(), {});
  t.set('abc', false);
  assert.deepEqual(t.headers(), { Authorization: 'Bearer abc' });
});

test('the prompt says whether a token was refused or one is needed', () => {
  assert.equal(tokenPromptText(null), 'This server needs an access token.');
  assert.equal(tokenPromptText(null, 'token required'), 'This server needs an access token (token required).');
  assert.equal(tokenPromptText('t'), 'The server refused the token. Enter another one.');
  assert.equal(tokenPromptText('t', 'expired'), 'The server refused the token: expired Enter another one.');
});
