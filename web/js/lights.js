// The lights panel (add, remove, directional/point, colour, intensity, a sphere gizmo to
// drag the direction) and the markers that show where the lights are in the view.
//
// The gizmo is the unit sphere seen from the current camera, lit by the light: dragging on
// it puts the light in that direction, on the side facing the viewer; with "behind" (or
// Shift held) the light goes to the far side, behind the volume.

import { anglesFromDir, cameraBasis, dirFromAngles, directionToGizmo, dot, edgeMarker, gizmoToDirection, ndcToPixels, project } from './orbit.js';
import { defaultLight } from './scene.js';
import { hexToLinear, linearToHex, linearToSrgb } from './tf.js';
import { el, fitCanvas, icon, rangeRow, selectRow } from './ui.js';

export const MAX_LIGHTS = 8;

const cssColor = (rgb, a = 1) => {
  const [r, g, b] = rgb.map((c) => Math.round(linearToSrgb(Math.min(1, c)) * 255));
  return `rgba(${r},${g},${b},${a})`;
};

/** Where a light is drawn: a point light at its position, a directional one outside the volume. */
export function lightPosition(light) {
  const d = dirFromAngles(light.azimuth_deg, light.elevation_deg);
  const r = light.type === 'point' ? light.distance : 1.35;
  return d.map((x) => x * r);
}

export class LightsPanel {
  /**
   * @param list element that holds the light cards
   * @param get () => state
   * @param onChange (lights, {interactive}) => void
   */
  constructor(list, get, onChange) {
    this.list = list;
    this.get = get;
    this.onChange = onChange;
    this.cards = [];
  }

  add() {
    const lights = this.get().lights;
    if (lights.length >= MAX_LIGHTS) return false;
    const l = defaultLight(lights.length);
    // A new light comes from the viewer's upper right, so that it visibly changes the view.
    const cam = this.get().camera;
    const dir = gizmoToDirection(cam, 0.55, 0.45);
    Object.assign(l, anglesFromDir(dir));
    this.onChange([...lights, l], { interactive: false });
    this.render();
    return true;
  }

  remove(i) {
    const lights = this.get().lights.filter((_, j) => j !== i);
    this.onChange(lights, { interactive: false });
    this.render();
  }

  _update(i, patch, interactive) {
    const lights = this.get().lights.map((l, j) => (j === i ? { ...l, ...patch } : l));
    this.onChange(lights, { interactive });
    this.cards[i]?.refresh();
  }

  render() {
    const lights = this.get().lights;
    this.list.replaceChildren();
    this.cards = lights.map((_, i) => this._card(i));
    if (!lights.length) this.list.append(el('p', { class: 'empty' }, 'No lights: only the ambient term lights the volume.'));
    this.cards.forEach((c) => this.list.append(c.root));
    this.drawGizmos();
  }

  drawGizmos() {
    for (const c of this.cards) c.draw();
  }

  _card(i) {
    const light = () => this.get().lights[i];
    const l = light();
    const colour = el('input', {
      type: 'color',
      class: 'swatch',
      value: linearToHex(l.color),
      title: 'Light colour',
      'aria-label': `Colour of light ${i + 1}`,
    });
    colour.addEventListener('input', () => this._update(i, { color: hexToLinear(colour.value) }, true));
    colour.addEventListener('change', () => this._update(i, { color: hexToLinear(colour.value) }, false));

    const type = el(
      'select',
      { class: 'light-type', 'aria-label': `Type of light ${i + 1}` },
      el('option', { value: 'directional' }, 'Directional'),
      el('option', { value: 'point' }, 'Point'),
    );
    type.value = l.type;
    type.addEventListener('change', () => {
      this._update(i, { type: type.value }, false);
      distance.hidden = type.value !== 'point';
    });

    const intensity = rangeRow({
      label: 'Intensity',
      min: 0,
      max: 5,
      step: 0.05,
      value: l.intensity,
      format: (v) => v.toFixed(2),
      oninput: (v, o) => this._update(i, { intensity: v }, o.interactive),
    });
    const azimuth = rangeRow({
      label: 'Azimuth',
      min: -180,
      max: 180,
      step: 1,
      value: Math.round(l.azimuth_deg),
      format: (v) => `${Math.round(v)}°`,
      oninput: (v, o) => this._update(i, { azimuth_deg: v }, o.interactive),
    });
    const elevation = rangeRow({
      label: 'Elevation',
      min: -90,
      max: 90,
      step: 1,
      value: Math.round(l.elevation_deg),
      format: (v) => `${Math.round(v)}°`,
      oninput: (v, o) => this._update(i, { elevation_deg: v }, o.interactive),
    });
    const distance = rangeRow({
      label: 'Distance',
      min: 1.1,
      max: 10,
      step: 0.1,
      value: l.distance,
      format: (v) => `${v.toFixed(1)} r`,
      oninput: (v, o) => this._update(i, { distance: v }, o.interactive),
    });
    distance.hidden = l.type !== 'point';

    const gizmo = el('canvas', {
      class: 'gizmo',
      title: 'Drag to set the direction the light comes from (Shift: from behind)',
      'aria-label': `Direction of light ${i + 1}`,
    });
    const behind = el('input', { type: 'checkbox' });
    const behindRow = el('label', { class: 'behind', title: 'Put the light behind the volume, as seen from the camera' }, behind, 'behind');

    const setFromGizmo = (e, interactive) => {
      const r = gizmo.getBoundingClientRect();
      const R = Math.min(r.width, r.height) / 2 - 4;
      const x = (e.clientX - r.left - r.width / 2) / R;
      const y = -(e.clientY - r.top - r.height / 2) / R;
      const back = behind.checked !== e.shiftKey;
      const a = anglesFromDir(gizmoToDirection(this.get().camera, x, y, back));
      this._update(i, { azimuth_deg: a.azimuth_deg, elevation_deg: a.elevation_deg }, interactive);
    };
    let dragging = null;
    gizmo.addEventListener('pointerdown', (e) => {
      dragging = e.pointerId;
      gizmo.setPointerCapture(e.pointerId);
      setFromGizmo(e, true);
      e.preventDefault();
    });
    gizmo.addEventListener('pointermove', (e) => dragging === e.pointerId && setFromGizmo(e, true));
    const end = (e) => {
      if (dragging !== e.pointerId) return;
      dragging = null;
      setFromGizmo(e, false);
    };
    gizmo.addEventListener('pointerup', end);
    gizmo.addEventListener('pointercancel', () => (dragging = null));
    behind.addEventListener('change', () => {
      // Mirror the light through the image plane: same place on the disc, other side.
      const cam = this.get().camera;
      const cur = light();
      const g = directionToGizmo(cam, dirFromAngles(cur.azimuth_deg, cur.elevation_deg));
      const a = anglesFromDir(gizmoToDirection(cam, g.x, g.y, behind.checked));
      this._update(i, { azimuth_deg: a.azimuth_deg, elevation_deg: a.elevation_deg }, false);
    });

    const title = el('span', { class: 'light-title' }, `Light ${i + 1}`);
    const root = el(
      'div',
      { class: 'light-card', dataset: { index: i } },
      el(
        'div',
        { class: 'light-head' },
        colour,
        title,
        type,
        el('button', { class: 'icon-btn small', title: 'Remove this light', 'aria-label': `Remove light ${i + 1}`, onclick: () => this.remove(i) }, icon('trash', 14)),
      ),
      el('div', { class: 'light-body' }, el('div', { class: 'gizmo-box' }, gizmo, behindRow), el('div', { class: 'light-controls' }, intensity, azimuth, elevation, distance)),
    );

    const draw = () => {
      const cur = light();
      if (cur) drawGizmo(gizmo, this.get().camera, cur, behind);
    };
    new ResizeObserver(draw).observe(gizmo);
    return {
      root,
      draw,
      refresh: () => {
        const cur = light();
        if (!cur) return;
        colour.value = linearToHex(cur.color);
        azimuth.set(Math.round(cur.azimuth_deg));
        elevation.set(Math.round(cur.elevation_deg));
        intensity.set(cur.intensity);
        distance.set(cur.distance);
        draw();
      },
    };
  }
}

/** The gizmo: a sphere lit by the light, seen from the camera, with a handle at the light. */
function drawGizmo(canvas, cam, light, behindBox) {
  if (!canvas.isConnected || !canvas.clientWidth) return;
  const dpr = fitCanvas(canvas);
  const ctx = canvas.getContext('2d');
  const W = canvas.width;
  const H = canvas.height;
  const R = Math.min(W, H) / 2 - 4 * dpr;
  const cx = W / 2;
  const cy = H / 2;
  const dir = dirFromAngles(light.azimuth_deg, light.elevation_deg);
  const g = directionToGizmo(cam, dir);
  const { forward } = cameraBasis(cam);
  const lz = -dot(dir, forward); // towards the viewer
  const img = ctx.createImageData(W, H);
  const col = light.color.map((c) => Math.min(1, c));
  for (let py = 0; py < H; py++) {
    for (let px = 0; px < W; px++) {
      const x = (px + 0.5 - cx) / R;
      const y = -(py + 0.5 - cy) / R;
      const r2 = x * x + y * y;
      if (r2 > 1) continue;
      const z = Math.sqrt(1 - r2);
      const lambert = Math.max(0, x * g.x + y * g.y + z * lz);
      const k = (o) => Math.round(linearToSrgb(Math.min(1, 0.035 + 0.75 * lambert * o)) * 255);
      const i = (py * W + px) * 4;
      img.data[i] = k(col[0]);
      img.data[i + 1] = k(col[1]);
      img.data[i + 2] = k(col[2]);
      // Soft edge.
      img.data[i + 3] = Math.round(255 * Math.min(1, (1 - Math.sqrt(r2)) * R * 0.8));
    }
  }
  ctx.putImageData(img, 0, 0);
  ctx.strokeStyle = 'rgba(255,255,255,0.18)';
  ctx.lineWidth = dpr;
  ctx.beginPath();
  ctx.arc(cx, cy, R, 0, Math.PI * 2);
  ctx.stroke();
  // Equator and meridian of the view, as guides.
  ctx.strokeStyle = 'rgba(255,255,255,0.08)';
  ctx.beginPath();
  ctx.moveTo(cx - R, cy);
  ctx.lineTo(cx + R, cy);
  ctx.moveTo(cx, cy - R);
  ctx.lineTo(cx, cy + R);
  ctx.stroke();
  const hx = cx + g.x * R;
  const hy = cy - g.y * R;
  ctx.beginPath();
  ctx.arc(hx, hy, 5 * dpr, 0, Math.PI * 2);
  ctx.lineWidth = 2 * dpr;
  ctx.strokeStyle = g.back ? '#ffb454' : '#ffffff';
  if (!g.back) {
    ctx.fillStyle = cssColor(col);
    ctx.fill();
  }
  ctx.stroke();
  if (behindBox) behindBox.checked = g.back;
}

/** How far from the view's edge a marker stays (CSS px): a disc is drawn whole, an arrow fits. */
export const MARKER_MARGIN = 16;

/**
 * Draws the light markers over the view (the "show lights" toggle): the bounding sphere as
 * a dashed circle, each light in the view as a coloured disc with its number (a directional
 * light with a short arrow towards the centre), and each light outside the view (or behind
 * the camera) as an arrow on the view's edge, pointing towards it, coloured like it and
 * numbered. Returns where each light went: [{light, inside, x, y, angle?}] in CSS pixels
 * ([] when hidden).
 */
export function drawLightMarkers(canvas, state, show) {
  const dpr = fitCanvas(canvas);
  const ctx = canvas.getContext('2d');
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  if (!show) return [];
  const marks = [];
  const w = canvas.clientWidth;
  const h = canvas.clientHeight;
  const aspect = w / h;
  const cam = state.camera;
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  const toPx = (p) => {
    const n = project(cam, p, aspect);
    return n.depth > 0.05 ? ndcToPixels(n, w, h) : null;
  };
  // The bounding sphere's outline (approximately: its projected radius at the centre's depth).
  const c = toPx([0, 0, 0]);
  const { right } = cameraBasis(cam);
  const edge = toPx(right);
  if (c && edge) {
    ctx.setLineDash([4, 5]);
    ctx.strokeStyle = 'rgba(255,255,255,0.22)';
    ctx.lineWidth = 1;
    ctx.beginPath();
    ctx.arc(c[0], c[1], Math.hypot(edge[0] - c[0], edge[1] - c[1]), 0, Math.PI * 2);
    ctx.stroke();
    ctx.setLineDash([]);
  }
  const label = (text, x, y) => {
    ctx.fillStyle = '#0b0e13';
    ctx.font = 'bold 11px system-ui, sans-serif';
    ctx.textAlign = 'center';
    ctx.textBaseline = 'middle';
    ctx.fillText(text, x, y + 0.5);
  };
  state.lights.forEach((l, i) => {
    const pos = lightPosition(l);
    const col = cssColor(l.color);
    const m = edgeMarker(cam, pos, w, h, MARKER_MARGIN);
    marks.push({ light: i, ...m });
    if (!m.inside) {
      drawEdgeArrow(ctx, m, col);
      label(String(i + 1), m.x - Math.cos(m.angle) * 3, m.y - Math.sin(m.angle) * 3);
      return;
    }
    const p = [m.x, m.y];
    if (l.type === 'directional' && c) {
      const tip = toPx(pos.map((x) => x * 0.8));
      if (tip) {
        ctx.strokeStyle = col;
        ctx.lineWidth = 2;
        ctx.beginPath();
        ctx.moveTo(p[0], p[1]);
        ctx.lineTo(tip[0], tip[1]);
        ctx.stroke();
      }
    }
    ctx.beginPath();
    ctx.arc(p[0], p[1], 9, 0, Math.PI * 2);
    ctx.fillStyle = col;
    ctx.fill();
    ctx.lineWidth = 2;
    ctx.strokeStyle = 'rgba(10,12,16,0.85)';
    ctx.stroke();
    label(String(i + 1), p[0], p[1]);
  });
  return marks;
}

/** An arrow head at an edge marker {x, y, angle}, its tip pointing along `angle`. */
function drawEdgeArrow(ctx, m, colour) {
  const len = 26;
  const half = 11;
  const ux = Math.cos(m.angle);
  const uy = Math.sin(m.angle);
  // The tip sits at the edge point moved outwards so that the head stays inside the margin.
  const tx = m.x + ux * (MARKER_MARGIN - 4);
  const ty = m.y + uy * (MARKER_MARGIN - 4);
  const bx = tx - ux * len;
  const by = ty - uy * len;
  ctx.beginPath();
  ctx.moveTo(tx, ty);
  ctx.lineTo(bx - uy * half, by + ux * half);
  ctx.lineTo(bx + uy * half, by - ux * half);
  ctx.closePath();
  ctx.fillStyle = colour;
  ctx.fill();
  ctx.lineWidth = 2;
  ctx.strokeStyle = 'rgba(10,12,16,0.85)';
  ctx.stroke();
}
