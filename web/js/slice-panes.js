// The three slice panes beside the 3D view (axial, coronal, sagittal): each asks the server
// for its slice over the session (`slice` messages, answered by frames with kind "slice"),
// draws it with the crosshair, and moves the crosshair on a click or drag (the other two
// panes follow); the mouse wheel steps through the pane's own slices. The readout under the
// panes shows every modality's value under the cursor (or at the crosshair), from `probe`
// messages. The maths is in slices.js.

import * as S from './slices.js';

/** Least time between two batches of slice requests, and between two probes (ms). */
const SLICE_INTERVAL_MS = 66;
const PROBE_INTERVAL_MS = 80;

export class SlicePanes {
  /**
   * `root`: the element holding `[data-axis]` panes (each with a canvas and a caption) and
   * `[data-readout]`. `send(msg)` sends a message over the session (false when it is not
   * ready).
   */
  constructor(root, { send }) {
    this.root = root;
    this.send = send;
    this.volume = null;
    this.crosshair = [0.5, 0.5, 0.5];
    this.open = false;
    this.panes = {};
    for (const axis of S.AXES) {
      const el = root.querySelector(`[data-axis="${axis}"]`);
      const canvas = el.querySelector('canvas');
      this.panes[axis] = { axis, el, canvas, ctx: canvas.getContext('2d'), caption: el.querySelector('[data-caption]'), image: null, want: null, header: null, drawSeq: 0 };
      this._attach(this.panes[axis]);
    }
    this.readoutEl = root.querySelector('[data-readout]');
    this.dirty = new Set();
    this.timer = null;
    this.lastSlices = 0;
    this.probeTimer = null;
    this.lastProbe = 0;
    this.probeWanted = null; // {point, source: 'cursor' | 'crosshair'}
    this.probeSeq = 0;
    // What tests and the console read: the last probe answered, and where it was asked.
    this.readout = null;
    this.tfsKey = null;
    // Slices and probes the server refused ({code, message, id}), and whether it has none.
    this.errors = [];
    this.unsupported = false;
    // A pane whose box changes size (the window, the readout growing) asks again.
    const resized = new ResizeObserver((entries) => {
      for (const e of entries) {
        const axis = e.target.closest('[data-axis]')?.dataset.axis;
        if (S.isAxis(axis)) this.dirty.add(axis);
      }
      this._schedule();
    });
    for (const pane of Object.values(this.panes)) resized.observe(pane.el.querySelector('.slice-box') || pane.el);
  }

  /** A new volume (or the same after a reconnect): crosshair at the centre unless kept. */
  setVolume(volume, { keepCrosshair = false } = {}) {
    const same = this.volume && volume && this.volume.id === volume.id;
    this.volume = volume;
    if (!(same && keepCrosshair)) this.crosshair = [0.5, 0.5, 0.5];
    this.requestAll();
    this.probe(this.crosshair, 'crosshair');
  }

  setOpen(open) {
    this.open = open && !this.unsupported;
    if (this.open) {
      this.requestAll();
      this.probe(this.crosshair, 'crosshair');
    }
  }

  /** The scene sent: slices again when its transfer functions changed. */
  sceneSent(scene) {
    const key = JSON.stringify(scene?.transfer_functions ?? null);
    if (key === this.tfsKey) return;
    this.tfsKey = key;
    this.requestAll();
  }

  /** Every pane again, even where nothing it asks for changed (a new session, new transfer functions). */
  requestAll() {
    this.force = new Set(S.AXES);
    for (const a of S.AXES) this.dirty.add(a);
    this._schedule();
  }

  setCrosshair(p, changed = S.AXES) {
    this.crosshair = p.slice();
    for (const a of changed) this.dirty.add(a);
    for (const pane of Object.values(this.panes)) this._draw(pane);
    this._schedule();
    this.probe(this.crosshair, 'crosshair');
  }

  _schedule() {
    if (this.timer || !this.open || !this.volume) return;
    const wait = Math.max(0, SLICE_INTERVAL_MS - (performance.now() - this.lastSlices));
    this.timer = setTimeout(() => {
      this.timer = null;
      this._flush();
    }, wait);
  }

  _flush() {
    if (!this.open || !this.volume) return;
    const dpr = Math.min(2, window.devicePixelRatio || 1);
    const maxEdge = this.volume.limits?.max_frame_edge || 4096;
    for (const axis of [...this.dirty]) {
      const pane = this.panes[axis];
      const box = pane.el.querySelector('.slice-box') || pane.el;
      const size = S.paneSize(S.planeSizeMm(this.volume, axis), box.clientWidth, box.clientHeight, dpr, Math.min(1024, maxEdge));
      pane.canvas.style.width = `${size.cssW}px`;
      pane.canvas.style.height = `${size.cssH}px`;
      const msg = S.sliceMsg(axis, S.positionOf(axis, this.crosshair), size.width, size.height);
      const same = pane.want && pane.want.position === msg.position && pane.want.width === msg.width && pane.want.height === msg.height && !this.force?.has(axis);
      if (same) {
        this.dirty.delete(axis);
        continue;
      }
      if (!this.send(msg)) return; // sent in full when the session is ready again
      this.force?.delete(axis);
      pane.want = msg;
      this.dirty.delete(axis);
    }
    this.lastSlices = performance.now();
  }

  /** A slice frame from the server. */
  async onFrame(frame) {
    const h = S.sliceHeader(frame.header);
    if (!h) return;
    const pane = this.panes[h.axis];
    const seq = ++pane.drawSeq;
    let bitmap;
    try {
      bitmap = await createImageBitmap(new Blob([frame.image], { type: frame.mime || 'image/png' }));
    } catch {
      return;
    }
    if (seq !== pane.drawSeq) return; // a newer one arrived meanwhile
    pane.image?.close?.();
    pane.image = bitmap;
    pane.header = { ...h, width: frame.header.width, height: frame.header.height };
    pane.el.dataset.position = String(h.position);
    pane.el.dataset.ready = 'true';
    this._draw(pane);
  }

  _draw(pane) {
    const { canvas, ctx } = pane;
    if (!pane.image) return;
    if (canvas.width !== pane.image.width || canvas.height !== pane.image.height) {
      canvas.width = pane.image.width;
      canvas.height = pane.image.height;
    }
    ctx.drawImage(pane.image, 0, 0);
    const { u, v } = S.imagePoint(pane.axis, this.crosshair);
    const x = Math.round(u * canvas.width) + 0.5;
    const y = Math.round(v * canvas.height) + 0.5;
    ctx.save();
    ctx.strokeStyle = 'rgba(255, 214, 90, 0.85)';
    ctx.lineWidth = Math.max(1, Math.round(canvas.width / 300));
    ctx.setLineDash([4, 3]);
    ctx.beginPath();
    ctx.moveTo(x, 0);
    ctx.lineTo(x, canvas.height);
    ctx.moveTo(0, y);
    ctx.lineTo(canvas.width, y);
    ctx.stroke();
    ctx.restore();
    if (pane.caption) {
      const { index, count } = S.sliceIndex(pane.axis, this.crosshair, this.volume?.dims);
      pane.caption.textContent = `${pane.axis[0].toUpperCase()}${pane.axis.slice(1)} · ${index + 1}/${count}`;
    }
  }

  /** The pane's image point (u, v) under a pointer event, or null outside the image. */
  _uv(pane, e) {
    const r = pane.canvas.getBoundingClientRect();
    if (r.width <= 0 || r.height <= 0) return null;
    const u = (e.clientX - r.left) / r.width;
    const v = (e.clientY - r.top) / r.height;
    if (u < 0 || u > 1 || v < 0 || v > 1) return null;
    return { u, v };
  }

  _attach(pane) {
    const c = pane.canvas;
    let dragging = false;
    const move = (e) => {
      const uv = this._uv(pane, e);
      if (!uv) return;
      const { crosshair, changed } = S.clickCrosshair(pane.axis, this.crosshair, uv.u, uv.v);
      this.setCrosshair(crosshair, changed);
    };
    c.addEventListener('pointerdown', (e) => {
      if (e.button !== 0) return;
      dragging = true;
      c.setPointerCapture?.(e.pointerId);
      move(e);
      e.preventDefault();
    });
    c.addEventListener('pointermove', (e) => {
      if (dragging) {
        move(e);
        return;
      }
      const uv = this._uv(pane, e);
      if (uv) this.probe(S.planePoint(pane.axis, S.positionOf(pane.axis, this.crosshair), uv.u, uv.v), 'cursor');
    });
    const end = () => {
      dragging = false;
    };
    c.addEventListener('pointerup', end);
    c.addEventListener('pointercancel', end);
    c.addEventListener('pointerleave', () => {
      if (!dragging) this.probe(this.crosshair, 'crosshair');
    });
    c.addEventListener(
      'wheel',
      (e) => {
        e.preventDefault();
        const steps = Math.sign(e.deltaY) * (e.shiftKey ? 5 : 1);
        if (!steps) return;
        this.setCrosshair(S.stepCrosshair(pane.axis, this.crosshair, this.volume?.dims, -steps), [pane.axis]);
      },
      { passive: false },
    );
    // Keyboard: the pane is focusable; arrows move the crosshair in its plane, Page Up/Down
    // step through its slices.
    c.tabIndex = 0;
    c.addEventListener('keydown', (e) => {
      const n = this.volume?.dims || [1, 1, 1];
      let next = null;
      if (e.key === 'PageUp' || e.key === 'PageDown') next = S.stepCrosshair(pane.axis, this.crosshair, n, e.key === 'PageUp' ? 1 : -1);
      else if (e.key.startsWith('Arrow')) {
        const { u, v } = S.imagePoint(pane.axis, this.crosshair);
        const step = (e.shiftKey ? 10 : 1) / Math.max(...n);
        const du = e.key === 'ArrowLeft' ? -step : e.key === 'ArrowRight' ? step : 0;
        const dv = e.key === 'ArrowUp' ? -step : e.key === 'ArrowDown' ? step : 0;
        next = S.clickCrosshair(pane.axis, this.crosshair, u + du, v + dv).crosshair;
      }
      if (!next) return;
      e.preventDefault();
      e.stopPropagation();
      this.setCrosshair(next);
    });
  }

  /** Asks for the values at box fractions `p` (throttled: the newest point wins). */
  probe(p, source) {
    this.probeWanted = { point: p.slice(), source };
    if (this.probeTimer || !this.open || !this.volume) return;
    const wait = Math.max(0, PROBE_INTERVAL_MS - (performance.now() - this.lastProbe));
    this.probeTimer = setTimeout(() => {
      this.probeTimer = null;
      const w = this.probeWanted;
      if (!w) return;
      const id = ++this.probeSeq;
      if (this.send(S.probeMsg(w.point, id))) {
        this.lastProbe = performance.now();
        this.pendingProbe = { id, ...w };
        this.probeWanted = null;
      }
    }, wait);
  }

  /** A `probe` answer. */
  onProbe(m) {
    if (!this.pendingProbe || m.id !== this.pendingProbe.id) return;
    const entries = S.readoutEntries(m);
    this.readout = { point: m.point, world: m.world, voxel: m.voxel, source: this.pendingProbe.source, values: m.values, entries };
    const el = this.readoutEl;
    if (!el) return;
    el.replaceChildren();
    const where = document.createElement('p');
    where.className = 'slice-where';
    const mm = Array.isArray(m.world) ? m.world.map((x) => S.formatValue(Math.round(x * 10) / 10)).join(', ') : '';
    where.textContent = `${this.readout.source === 'cursor' ? 'Under the cursor' : 'At the crosshair'} · ${mm} mm`;
    el.append(where);
    const dl = document.createElement('dl');
    for (const e of entries) {
      const dt = document.createElement('dt');
      dt.textContent = e.name;
      const dd = document.createElement('dd');
      dd.textContent = e.text;
      dd.dataset.modality = e.name;
      dl.append(dt, dd);
    }
    el.append(dl);
    el.dataset.point = JSON.stringify(m.point);
  }
}
