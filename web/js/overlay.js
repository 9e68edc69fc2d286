// Frame statistics: fps, latency (scene sent -> frame shown), render/encode ms, bytes, and
// the quality level the server chose for the last frame.
//
// fps counts the frames actually received: over the last `windowMs` when at least two came in
// it, else from the gap between the last two frames (a slow server sending one frame every 3 s
// shows 0.3 fps, not 0). Only when no frame has come for a while (several of those gaps, at
// least IDLE_MS) is the stream idle: `fps` is then null and the overlay says "idle".
//
// `FrameStats` is pure (times are passed in) so the node tests can drive it; `StatsOverlay`
// renders it into an element.

import { frameQuality } from './protocol.js';

/** Least quiet time before a stream counts as idle. */
export const IDLE_MS = 1500;
/** Frame times kept, whatever the window. */
const KEEP_FRAMES = 120;

export class FrameStats {
  constructor(windowMs = 2000) {
    this.windowMs = windowMs;
    this.frames = []; // {t, bytes}
    this.pendingSince = null;
    this.sendTimes = new Map(); // scene_seq -> time sent
    this.shownSeq = 0;
    this.latencyMs = null;
    this.last = null;
    this.server = {};
    this.total = 0;
  }

  /** A new session: scene versions start again. */
  reset() {
    this.sendTimes.clear();
    this.shownSeq = 0;
    this.pendingSince = null;
  }

  /**
   * A scene or resize message went out at time t as scene version `seq` (null for a still
   * request, which makes no new version).
   */
  sent(t, seq = null) {
    if (this.pendingSince === null) this.pendingSince = t;
    if (seq !== null) {
      this.sendTimes.set(seq, t);
      if (this.sendTimes.size > 256) this.sendTimes.delete(this.sendTimes.keys().next().value);
    }
  }

  /** A frame arrived at time t. */
  frame(t, header, bytes) {
    this.frames.push({ t, bytes });
    while (this.frames.length > KEEP_FRAMES) this.frames.shift();
    const seq = header?.scene_seq;
    if (Number.isFinite(seq)) {
      // Latency of the newest scene version this frame shows, the first time one shows it.
      if (seq > this.shownSeq && this.sendTimes.has(seq)) this.latencyMs = t - this.sendTimes.get(seq);
      if (seq > this.shownSeq) this.shownSeq = seq;
      for (const k of this.sendTimes.keys()) if (k <= seq) this.sendTimes.delete(k);
      this.pendingSince = null;
    } else if (this.pendingSince !== null) {
      this.latencyMs = t - this.pendingSince;
      this.pendingSince = null;
    }
    this.last = { ...header, bytes };
    this.total += 1;
  }

  /** A stats message from the server. */
  serverStats(s) {
    this.server = { ...this.server, ...s };
  }

  /** {fps, idle}: fps from the frames received (null before two frames, and when idle). */
  rate(now) {
    const f = this.frames;
    if (f.length < 2) return { fps: null, idle: f.length === 0 || now - f[0].t > IDLE_MS };
    const last = f[f.length - 1].t;
    const gap = last - f[f.length - 2].t;
    if (now - last > Math.max(IDLE_MS, 3 * gap)) return { fps: null, idle: true };
    let first = f.length - 1;
    while (first > 0 && f[first - 1].t >= now - this.windowMs) first -= 1;
    const n = f.length - 1 - first;
    let fps;
    if (n >= 1 && last > f[first].t) fps = (n * 1000) / (last - f[first].t);
    else fps = gap > 0 ? 1000 / gap : null;
    return { fps, idle: false };
  }

  summary(now) {
    const { fps, idle } = this.rate(now);
    const l = this.last || {};
    return {
      fps,
      idle,
      quality: frameQuality(l),
      refining: l.refining === true,
      latencyMs: this.latencyMs,
      renderMs: Number.isFinite(l.render_ms) ? l.render_ms : null,
      encodeMs: Number.isFinite(l.encode_ms) ? l.encode_ms : null,
      bytes: Number.isFinite(l.bytes) ? l.bytes : null,
      width: l.width ?? null,
      height: l.height ?? null,
      format: l.format ?? null,
      still: Boolean(l.still),
      frame: l.frame ?? null,
      total: this.total,
    };
  }
}

/**
 * The fps cell: a rate while frames arrive, "idle" when they stopped, "–" before any. Slow
 * rates keep two significant digits (0.012, not "0.0": a refinement step on a slow adapter
 * can take a minute).
 */
export function fpsText(s) {
  if (Number.isFinite(s.fps) && s.fps > 0) {
    if (s.fps >= 10) return s.fps.toFixed(0);
    if (s.fps >= 0.1) return s.fps.toFixed(1);
    return s.fps.toPrecision(2);
  }
  return s.idle && s.total > 0 ? 'idle' : '–';
}

/** The quality cell: "level 2/4 · 50 % · refining" from a frame's checked `quality`. */
export function qualityText(q, refining = false) {
  const parts = [];
  if (q.level !== null && q.levels !== null) parts.push(`level ${q.level + 1}/${q.levels}`);
  if (q.scale !== null) parts.push(`${Math.round(q.scale * 100)} %`);
  if (refining) parts.push('refining');
  return parts.join(' · ') || '–';
}

export function formatBytes(n) {
  if (n === null || n === undefined) return '–';
  if (n < 1024) return `${n} B`;
  if (n < 1024 * 1024) return `${(n / 1024).toFixed(1)} KiB`;
  return `${(n / 1024 / 1024).toFixed(2)} MiB`;
}

const ms = (x) => (x === null || x === undefined ? '–' : `${x < 10 ? x.toFixed(1) : Math.round(x)} ms`);

/** Rows shown in the overlay, as [label, text]. */
export function overlayRows(s, server = {}) {
  const rows = [
    ['fps', fpsText(s)],
    ['latency', ms(s.latencyMs)],
    ['render', ms(s.renderMs)],
    ['encode', ms(s.encodeMs)],
    ['frame', formatBytes(s.bytes)],
    ['size', s.width ? `${s.width}×${s.height} ${s.format || ''}${s.still ? ' · still' : ''}` : '–'],
  ];
  if (s.quality) rows.push(['quality', qualityText(s.quality, s.refining)]);
  const names = {
    renderer: 'renderer',
    adapter: 'adapter',
    queue_depth: 'queue',
    queue: 'queue',
    queue_ms: 'queued',
    frames_dropped: 'dropped',
    sessions: 'sessions',
    algorithm: 'algorithm',
    light_rays: 'light rays',
    passes: 'passes (ms)',
    frame_gpu_bytes: 'GPU frame',
    interactive_budget_ms: 'budget',
  };
  const seen = new Set();
  for (const [k, label] of Object.entries(names)) {
    if (server[k] === undefined || server[k] === null || seen.has(label)) continue;
    seen.add(label);
    const v = server[k];
    rows.push([label, k === 'queue_ms' || k === 'interactive_budget_ms' ? ms(+v) : k === 'frame_gpu_bytes' ? formatBytes(+v) : String(v)]);
  }
  return rows;
}

export class StatsOverlay {
  constructor(el, stats) {
    this.el = el;
    this.stats = stats;
    this.timer = null;
  }

  start() {
    const tick = () => {
      this.render();
      this.timer = setTimeout(tick, 500);
    };
    tick();
  }

  render() {
    const rows = overlayRows(this.stats.summary(performance.now()), this.stats.server);
    // Rebuild only the text so that the element stays cheap to update.
    if (!this.cells || this.cells.length !== rows.length) {
      this.el.replaceChildren();
      this.cells = rows.map(([label]) => {
        const dt = document.createElement('dt');
        dt.textContent = label;
        const dd = document.createElement('dd');
        this.el.append(dt, dd);
        return { dt, dd };
      });
    }
    rows.forEach(([label, text], i) => {
      this.cells[i].dt.textContent = label;
      this.cells[i].dd.textContent = text;
    });
  }
}
