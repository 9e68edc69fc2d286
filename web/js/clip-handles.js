// The crop box over the 3D view: its wireframe (and where each clip plane cuts it), projected
// with the camera maths the light markers and the orientation marker use (orbit.js), and a
// handle at each of its 6 face centres. Dragging a handle moves that face along its axis (the
// drag projected onto the axis's direction on screen; clip.js `dragFace`), with the mouse or a
// finger (pointer events). A press anywhere else is left to the orbit controls: the handles
// listen before them (capture phase) and take only presses on a handle.

import { BOX_EDGES, boxCorners, clipsNothing, dragFace, faceHandle, FACES, hitFace, planePolygon, toPixels } from './clip.js';
import { fitCanvas } from './ui.js';

/** The axes' colours, as the orientation triad: x (R) red, y (A) green, z (S) blue. */
const AXIS_COLOURS = ['#ff6b6b', '#3fcf8e', '#4da3ff'];
const HANDLE_RADIUS_PX = 7;
/** How near a press must be to a handle to take it: more for a finger. */
const HIT_RADIUS_PX = { mouse: 12, pen: 14, touch: 22 };

export class ClipHandles {
  /**
   * @param viewport the element the orbit controls listen on
   * @param canvas an overlay canvas over the view (no pointer events of its own)
   * @param get () => {camera, clip, extent}
   * @param visible () => whether the box and its handles are shown
   * @param onDrag (box, {first, last}) => void: each move of a drag (first: its first move;
   *   last: the release, with the final box)
   */
  constructor(viewport, canvas, { get, visible, onDrag }) {
    this.viewport = viewport;
    this.canvas = canvas;
    this.get = get;
    this.visible = visible;
    this.onDrag = onDrag;
    this.drag = null; // {pointerId, face, x0, y0, box, camera, moved}
    this.hover = null;
    this.shown = false;
    viewport.addEventListener('pointerdown', (e) => this._down(e), { capture: true });
    viewport.addEventListener('pointermove', (e) => this._move(e), { capture: true });
    viewport.addEventListener('pointerup', (e) => this._up(e), { capture: true });
    viewport.addEventListener('pointercancel', (e) => this._up(e), { capture: true });
  }

  _size() {
    return { w: this.viewport.clientWidth || 1, h: this.viewport.clientHeight || 1 };
  }

  _point(e) {
    const r = this.viewport.getBoundingClientRect();
    return { x: e.clientX - r.left, y: e.clientY - r.top };
  }

  /** The handles as drawn: [{axis, side, x, y}] in CSS px of the view (for the tests). */
  handles() {
    if (!this.shown) return [];
    const { camera, clip, extent } = this.get();
    const { w, h } = this._size();
    return FACES.map((f) => ({ ...f, ...faceHandle(camera, clip.box, f.axis, f.side, extent, w, h) })).filter((f) => f.grabbable);
  }

  _hit(e) {
    if (!this.shown) return null;
    const { camera, clip, extent } = this.get();
    const { w, h } = this._size();
    const p = this._point(e);
    return hitFace(camera, clip.box, extent, w, h, p.x, p.y, HIT_RADIUS_PX[e.pointerType] ?? HIT_RADIUS_PX.mouse);
  }

  _down(e) {
    if (this.drag || (e.button !== undefined && e.button !== 0) || e.shiftKey) return;
    const face = this._hit(e);
    if (!face) return; // the orbit controls take it
    e.stopImmediatePropagation();
    e.preventDefault();
    this.viewport.setPointerCapture?.(e.pointerId);
    // As an orbit drag does: the view takes the focus, so Ctrl+Z undoes the drag right away.
    if (document.activeElement !== this.viewport) this.viewport.focus({ preventScroll: true });
    const { camera, clip } = this.get();
    const p = this._point(e);
    this.drag = { pointerId: e.pointerId, face, x0: p.x, y0: p.y, box: clip.box.map((c) => c.slice()), camera: structuredClone(camera), moved: false };
    this.viewport.classList.add('dragging-handle');
    this.draw();
  }

  _move(e) {
    const d = this.drag;
    if (!d) {
      if (e.pointerType === 'mouse' && !e.buttons) {
        const over = this._hit(e);
        const key = over ? `${over.axis}${over.side}` : null;
        if (key !== this.hover) {
          this.hover = key;
          this.viewport.classList.toggle('over-handle', Boolean(over));
          this.draw();
        }
      }
      return;
    }
    if (e.pointerId !== d.pointerId) return;
    e.stopImmediatePropagation();
    e.preventDefault();
    const box = this._boxAt(e);
    if (JSON.stringify(box) === JSON.stringify(this.get().clip.box)) return;
    this.onDrag(box, { first: !d.moved, last: false });
    d.moved = true;
  }

  _boxAt(e) {
    const d = this.drag;
    const p = this._point(e);
    const { extent } = this.get();
    const { w, h } = this._size();
    return dragFace({ cam: d.camera, box: d.box, axis: d.face.axis, side: d.face.side, extent, width: w, height: h, dx: p.x - d.x0, dy: p.y - d.y0 });
  }

  _up(e) {
    const d = this.drag;
    if (!d || e.pointerId !== d.pointerId) return;
    e.stopImmediatePropagation();
    this.drag = null;
    this.viewport.classList.remove('dragging-handle');
    if (d.moved) this.onDrag(this.get().clip.box, { first: false, last: true });
    this.draw();
  }

  /** Draws the box, the planes' outlines and the handles (or clears the overlay when hidden). */
  draw() {
    const c = this.canvas;
    const dpr = fitCanvas(c);
    const ctx = c.getContext('2d');
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.clearRect(0, 0, c.width, c.height);
    this.shown = Boolean(this.visible());
    if (!this.shown) {
      if (this.drag) this.drag = null;
      return;
    }
    const { camera, clip, extent } = this.get();
    const { w, h } = this._size();
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    const px = (f) => toPixels(camera, f, extent, w, h);
    const outline = (box, style, dash, width) => {
      const corners = boxCorners(box).map(px);
      ctx.setLineDash(dash);
      ctx.strokeStyle = style;
      ctx.lineWidth = width;
      ctx.beginPath();
      for (const [i, j] of BOX_EDGES) {
        if (!corners[i] || !corners[j]) continue;
        ctx.moveTo(...corners[i]);
        ctx.lineTo(...corners[j]);
      }
      ctx.stroke();
      ctx.setLineDash([]);
    };
    // The whole volume box, faint, when the crop box is smaller.
    if (!clipsNothing({ box: clip.box, planes: [] })) outline([[0, 0, 0], [1, 1, 1]], 'rgba(255,255,255,0.25)', [3, 4], 1);
    outline(clip.box, 'rgba(255,207,112,0.9)', [], 1.5);
    // Where each plane cuts the crop box.
    ctx.strokeStyle = 'rgba(255,255,255,0.85)';
    ctx.fillStyle = 'rgba(255,255,255,0.06)';
    ctx.lineWidth = 1.5;
    for (const q of clip.planes) {
      const poly = planePolygon(clip.box, q).map(px);
      if (poly.length < 3 || poly.some((p) => !p)) continue;
      ctx.setLineDash([6, 4]);
      ctx.beginPath();
      ctx.moveTo(...poly[0]);
      for (const p of poly.slice(1)) ctx.lineTo(...p);
      ctx.closePath();
      ctx.fill();
      ctx.stroke();
      ctx.setLineDash([]);
    }
    for (const f of FACES) {
      const hd = faceHandle(camera, clip.box, f.axis, f.side, extent, w, h);
      if (!hd?.grabbable) continue;
      const active = (this.drag && this.drag.face.axis === f.axis && this.drag.face.side === f.side) || this.hover === `${f.axis}${f.side}`;
      ctx.beginPath();
      ctx.arc(hd.x, hd.y, HANDLE_RADIUS_PX + (active ? 2 : 0), 0, Math.PI * 2);
      ctx.fillStyle = AXIS_COLOURS[f.axis];
      ctx.fill();
      ctx.lineWidth = 2;
      ctx.strokeStyle = active ? '#ffffff' : '#0b0e13';
      ctx.stroke();
      // A max face's handle is filled, a min face's has a dark centre: the two ends of an axis differ.
      if (f.side === 0) {
        ctx.beginPath();
        ctx.arc(hd.x, hd.y, 2.5, 0, Math.PI * 2);
        ctx.fillStyle = '#0b0e13';
        ctx.fill();
      }
    }
  }
}
