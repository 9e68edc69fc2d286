// The WebSocket session: hello, ready, frames, reconnect with backoff, and the token.
//
// Events (a Connection is an EventTarget):
//   'state'   detail: {state, attempt, retryInMs, reason}
//             state is one of connecting | waiting | ready | reconnecting | auth | offline
//   'ready'   detail: the server's ready message
//   'frame'   detail: {header, image, mime, bytes}: a frame of the 3D view
//   'slice'   detail: {header, image, mime, bytes}: a slice frame (header.kind "slice")
//   'stats'   detail: the stats message
//   'error'   detail: an error message from the server {code, message}
//   'message' detail: any other text message

import { AUTH_CLOSE_CODES, FATAL_CLOSE_CODES, helloMsg, isAuthError, parseFrame, parseMessage } from './protocol.js';

/** Delay before reconnect attempt `attempt` (0-based): exponential, capped, with jitter. */
export function backoffDelay(attempt, { baseMs = 500, maxMs = 10_000, jitter = 0.2, random = Math.random } = {}) {
  const d = Math.min(maxMs, baseMs * 2 ** Math.max(0, attempt));
  return Math.round(d * (1 - jitter + 2 * jitter * random()));
}

/** ws:// or wss:// URL of the socket next to the page. */
export function socketUrl(location, path = 'ws') {
  const u = new URL(path, location.href);
  u.protocol = u.protocol === 'https:' ? 'wss:' : 'ws:';
  u.hash = '';
  u.search = '';
  return u.toString();
}

export class Connection extends EventTarget {
  /**
   * `helloSize()` and `helloAlgorithm()` are asked at every hello: the frame size and the
   * algorithm the first frame should have (null: the server's default).
   */
  constructor(url, { token = null, WebSocketImpl = globalThis.WebSocket, helloSize = () => null, helloAlgorithm = () => null } = {}) {
    super();
    this.url = url;
    this.token = token;
    this.volume = null;
    this.ws = null;
    this.state = 'offline';
    this.attempt = 0;
    this.retryTimer = null;
    this.WebSocketImpl = WebSocketImpl;
    this.gotReady = false;
    this.helloSize = helloSize;
    this.helloAlgorithm = helloAlgorithm;
    this.helloSentAlgorithm = null;
  }

  _hello(ws, algorithm) {
    this.helloSentAlgorithm = algorithm || null;
    ws.send(JSON.stringify(helloMsg(this.volume, this.token, this.helloSize(), algorithm)));
  }

  _setState(state, extra = {}) {
    this.state = state;
    this.dispatchEvent(new CustomEvent('state', { detail: { state, attempt: this.attempt, ...extra } }));
  }

  _emit(type, detail) {
    this.dispatchEvent(new CustomEvent(type, { detail }));
  }

  /** Connects to `volume` (closing any session open to another one). */
  open(volume) {
    this.volume = volume;
    this.attempt = 0;
    this._connect();
  }

  /** Sets a new token and reconnects with it. */
  setToken(token) {
    this.token = token || null;
    this.attempt = 0;
    this._connect();
  }

  /** Reconnects now (the "retry" button). */
  retryNow() {
    this.attempt = 0;
    this._connect();
  }

  _drop() {
    clearTimeout(this.retryTimer);
    this.retryTimer = null;
    if (this.ws) {
      const ws = this.ws;
      this.ws = null;
      ws.onopen = ws.onmessage = ws.onclose = ws.onerror = null;
      try {
        ws.close(1000, 'switching');
      } catch {
        // already closed
      }
    }
  }

  _connect() {
    this._drop();
    this.gotReady = false;
    this._setState('connecting');
    let ws;
    try {
      ws = new this.WebSocketImpl(this.url);
    } catch (e) {
      this._scheduleRetry(String(e.message || e));
      return;
    }
    ws.binaryType = 'arraybuffer';
    this.ws = ws;
    this.authFailed = false;
    ws.onopen = () => {
      this._setState('waiting');
      this._hello(ws, this.helloAlgorithm());
    };
    ws.onmessage = (ev) => this._onMessage(ev);
    ws.onerror = () => {
      // onclose follows with the details.
    };
    ws.onclose = (ev) => {
      if (this.ws !== ws) return;
      this.ws = null;
      if (this.authFailed || AUTH_CLOSE_CODES.has(ev.code)) {
        this._setState('auth', { reason: ev.reason || this.authReason || 'The server needs a valid token.' });
        return;
      }
      if (FATAL_CLOSE_CODES.has(ev.code)) {
        this._setState('offline', { reason: ev.reason || 'the server does not speak this viewer’s protocol' });
        return;
      }
      this._scheduleRetry(ev.reason || (ev.code === 1006 ? 'connection lost' : `closed (${ev.code})`));
    };
  }

  _scheduleRetry(reason) {
    const delay = backoffDelay(this.attempt);
    this.attempt += 1;
    this._setState('reconnecting', { retryInMs: delay, retryAt: Date.now() + delay, reason });
    clearTimeout(this.retryTimer);
    this.retryTimer = setTimeout(() => this._connect(), delay);
  }

  _onMessage(ev) {
    if (typeof ev.data !== 'string') {
      let frame;
      try {
        frame = parseFrame(ev.data);
      } catch (e) {
        this._emit('error', { code: 'bad_frame', message: `Could not read a frame from the server: ${e.message}` });
        return;
      }
      frame.bytes = ev.data.byteLength;
      this._emit(frame.header.kind === 'slice' ? 'slice' : 'frame', frame);
      return;
    }
    const m = parseMessage(ev.data);
    switch (m.type) {
      case 'ready':
        this.gotReady = true;
        this.attempt = 0;
        this._setState('ready');
        this._emit('ready', m);
        break;
      case 'stats':
        this._emit('stats', m);
        break;
      case 'error':
        if (!this.gotReady && this.helloSentAlgorithm && /algorithm/i.test(`${m.code} ${m.message}`) && this.ws?.readyState === 1) {
          // A server that does not offer the algorithm asked for: hello again with its default
          // (the page then picks one the server offers).
          const refused = this.helloSentAlgorithm;
          this._hello(this.ws, null);
          this._emit('message', { type: 'algorithm_refused', algorithm: refused, message: m.message });
          break;
        }
        if (isAuthError(m) && !this.gotReady) {
          // The session cannot go on without another token: stop retrying.
          this.authFailed = true;
          this.authReason = m.message;
          try {
            this.ws?.close(1000, 'token refused');
          } catch {
            // closing anyway
          }
        }
        this._emit('error', m);
        break;
      default:
        this._emit('message', m);
    }
  }

  /** Sends a JSON message if the session is ready; returns whether it was sent. */
  send(msg) {
    if (!this.ws || this.state !== 'ready' || this.ws.readyState !== 1) return false;
    this.ws.send(JSON.stringify(msg));
    return true;
  }

  /** Bytes queued in the socket and not yet sent. */
  get buffered() {
    return this.ws ? this.ws.bufferedAmount : 0;
  }

  close() {
    this._drop();
    this._setState('offline');
  }
}
