import { test } from 'node:test';
import assert from 'node:assert/strict';
import { Connection } from '../js/connection.js';
import { encodeFrame } from '../js/protocol.js';

/** A WebSocket stand-in: records what is sent, lets the test play the server. */
class FakeWS {
  static all = [];
  constructor(url) {
    this.url = url;
    this.sent = [];
    this.readyState = 0;
    this.bufferedAmount = 0;
    FakeWS.all.push(this);
  }
  send(s) {
    this.sent.push(JSON.parse(s));
  }
  close(code = 1000, reason = '') {
    this.readyState = 3;
    queueMicrotask(() => this.onclose?.({ code: code === 1000 ? 1005 : code, reason }));
  }
  // --- the server's side
  open() {
    this.readyState = 1;
    this.onopen?.();
  }
  text(obj) {
    this.onmessage?.({ data: JSON.stringify(obj) });
  }
  binary(u8) {
    this.onmessage?.({ data: u8.buffer });
  }
  drop(code = 1006, reason = '') {
    this.readyState = 3;
    this.onclose?.({ code, reason });
  }
}

const tick = (ms = 0) => new Promise((r) => setTimeout(r, ms));

function connect(opts = {}) {
  FakeWS.all = [];
  const c = new Connection('ws://x/ws', { WebSocketImpl: FakeWS, helloSize: () => ({ width: 64, height: 32 }), ...opts });
  const states = [];
  const events = [];
  c.addEventListener('state', (e) => states.push(e.detail));
  for (const t of ['ready', 'frame', 'stats', 'error', 'message']) c.addEventListener(t, (e) => events.push([t, e.detail]));
  return { c, states, events };
}

test('hello with token and size, ready, frames, stats', () => {
  const { c, states, events } = connect({ token: 'tok' });
  c.open('demo');
  const ws = FakeWS.all[0];
  ws.open();
  assert.deepEqual(ws.sent[0], { type: 'hello', protocol: 1, volume: 'demo', token: 'tok', width: 64, height: 32 });
  assert.equal(c.send({ type: 'scene', scene: {} }), false, 'nothing is sent before ready');
  ws.text({ type: 'ready', volume: { id: 'demo' } });
  assert.equal(c.state, 'ready');
  assert.equal(c.send({ type: 'still' }), true);
  assert.deepEqual(ws.sent[1], { type: 'still' });
  ws.binary(encodeFrame({ frame: 1, format: 'png', still: true, scene_seq: 1 }, Uint8Array.from([0x89, 0x50, 0x4e, 0x47])));
  ws.text({ type: 'stats', frame: 1 });
  ws.text({ type: 'surprise' });
  assert.deepEqual(states.map((s) => s.state), ['connecting', 'waiting', 'ready']);
  assert.deepEqual(events.map(([t]) => t), ['ready', 'frame', 'stats', 'message']);
  const frame = events[1][1];
  assert.equal(frame.header.frame, 1);
  assert.equal(frame.mime, 'image/png');
  assert.equal(frame.bytes, frame.image.byteLength + 4 + JSON.stringify({ frame: 1, format: 'png', still: true, scene_seq: 1 }).length);
  c.close();
});

test('a dropped socket reconnects with backoff, and says hello again', async () => {
  const { c, states } = connect();
  c.open('demo');
  FakeWS.all[0].open();
  FakeWS.all[0].text({ type: 'ready' });
  FakeWS.all[0].drop(1006);
  const r = states.at(-1);
  assert.equal(r.state, 'reconnecting');
  assert.ok(r.retryInMs >= 400 && r.retryInMs <= 600, `first retry after about 500 ms: ${r.retryInMs}`);
  c.retryNow(); // the Retry button
  assert.equal(FakeWS.all.length, 2);
  FakeWS.all[1].open();
  assert.equal(FakeWS.all[1].sent[0].type, 'hello');
  c.close();
});

test('an unauthorized error stops retrying and asks for a token; a new token reconnects', async () => {
  const { c, states, events } = connect();
  c.open('demo');
  const ws = FakeWS.all[0];
  ws.open();
  ws.text({ type: 'error', code: 'unauthorized', message: 'this server needs a token' });
  ws.drop(1008, 'unauthorized');
  await tick();
  assert.equal(states.at(-1).state, 'auth');
  assert.equal(events.at(-1)[1].code, 'unauthorized');
  await tick(700);
  assert.equal(FakeWS.all.length, 1, 'no retry with the refused token');
  c.setToken('good');
  FakeWS.all[1].open();
  assert.equal(FakeWS.all[1].sent[0].token, 'good');
  c.close();
});

test('1008 after another error (hello_timeout) is not mistaken for a token problem', () => {
  const { c, states } = connect();
  c.open('demo');
  FakeWS.all[0].open();
  FakeWS.all[0].text({ type: 'error', code: 'hello_timeout', message: 'no hello within 30 s' });
  FakeWS.all[0].drop(1008, 'no hello');
  assert.equal(states.at(-1).state, 'reconnecting');
  c.close();
});

test('unsupported protocol (1002) does not retry', () => {
  const { c, states } = connect();
  c.open('demo');
  FakeWS.all[0].open();
  FakeWS.all[0].drop(1002, 'unsupported protocol');
  assert.equal(states.at(-1).state, 'offline');
  assert.match(states.at(-1).reason, /unsupported protocol/);
  c.close();
});

test('opening another volume replaces the socket without a retry delay', () => {
  const { c } = connect();
  c.open('demo');
  FakeWS.all[0].open();
  c.open('cells');
  assert.equal(FakeWS.all.length, 2);
  assert.equal(FakeWS.all[0].onclose, null, 'the old socket is detached');
  FakeWS.all[1].open();
  assert.equal(FakeWS.all[1].sent[0].volume, 'cells');
  c.close();
});

test('a junk binary message is reported, not thrown', () => {
  const { c, events } = connect();
  c.open('demo');
  FakeWS.all[0].open();
  FakeWS.all[0].binary(Uint8Array.from([1, 2]));
  assert.equal(events.at(-1)[0], 'error');
  assert.equal(events.at(-1)[1].code, 'bad_frame');
  c.close();
});

test('hello carries the algorithm; a server without it is asked again with its default', () => {
  let algorithm = 'standard';
  const { c, events } = connect({ helloAlgorithm: () => algorithm });
  c.open('demo');
  const ws = FakeWS.all[0];
  ws.open();
  assert.equal(ws.sent[0].algorithm, 'standard');
  ws.text({ type: 'ready', volume: { id: 'demo' } });
  assert.equal(c.state, 'ready');
  // Another connection, to a server that does not offer the algorithm.
  algorithm = 'deferred';
  c.retryNow();
  const ws2 = FakeWS.all[1];
  ws2.open();
  assert.equal(ws2.sent[0].algorithm, 'deferred');
  ws2.text({ type: 'error', code: 'invalid', message: 'algorithm: "deferred" is not one of standard, reference' });
  assert.equal(ws2.sent.length, 2, 'a second hello');
  assert.equal('algorithm' in ws2.sent[1], false, 'without the algorithm');
  assert.ok(events.some(([t, d]) => t === 'message' && d.type === 'algorithm_refused' && d.algorithm === 'deferred'));
  assert.ok(!events.some(([t, d]) => t === 'error' && /deferred/.test(d.message)), 'not shown as an error');
  ws2.text({ type: 'ready', volume: { id: 'demo' } });
  assert.equal(c.state, 'ready');
  // Refused again without an algorithm: a real error, no loop.
  c.retryNow();
  const ws3 = FakeWS.all[2];
  algorithm = null;
  ws3.open();
  assert.equal('algorithm' in ws3.sent[0], false);
  ws3.text({ type: 'error', code: 'invalid', message: 'algorithm: nope' });
  assert.equal(ws3.sent.length, 1);
  assert.ok(events.some(([t, d]) => t === 'error' && d.message === 'algorithm: nope'));
});
