// Small DOM helpers shared by the panels: element builder, icons, toasts, form rows.

/** el('div', {class: 'x', onclick: fn}, child, 'text', ...) */
export function el(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === undefined || v === null || v === false) continue;
    if (k.startsWith('on') && typeof v === 'function') e.addEventListener(k.slice(2), v);
    else if (k === 'class') e.className = v;
    else if (k === 'dataset') Object.assign(e.dataset, v);
    else if (k === 'style' && typeof v === 'object') Object.assign(e.style, v);
    else if (k in e && typeof v !== 'string') e[k] = v;
    else e.setAttribute(k, v === true ? '' : String(v));
  }
  for (const c of children.flat()) {
    if (c === null || c === undefined || c === false) continue;
    e.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
  return e;
}

const PATHS = {
  reset: 'M3 12a9 9 0 1 0 3-6.7M3 4v5h5',
  undo: 'M9 14L4 9l5-5M4 9h10a6 6 0 0 1 0 12h-3',
  redo: 'M15 14l5-5-5-5M20 9H10a6 6 0 0 0 0 12h3',
  camera: 'M4 8h3l2-3h6l2 3h3v11H4zM12 17a4 4 0 1 0 0-8 4 4 0 0 0 0 8z',
  help: 'M12 22a10 10 0 1 0 0-20 10 10 0 0 0 0 20zM9.1 9a3 3 0 0 1 5.8 1c0 2-3 3-3 3M12 17h.01',
  sliders: 'M4 21v-7M4 10V3M12 21v-9M12 8V3M20 21v-5M20 12V3M1 14h6M9 8h6M17 16h6',
  plus: 'M12 5v14M5 12h14',
  trash: 'M3 6h18M8 6V4h8v2M19 6l-1 14H6L5 6',
  eye: 'M1 12s4-7 11-7 11 7 11 7-4 7-11 7S1 12 1 12zM12 15a3 3 0 1 0 0-6 3 3 0 0 0 0 6z',
  download: 'M12 3v12M7 10l5 5 5-5M5 21h14',
  upload: 'M12 21V9M7 14l5-5 5 5M5 3h14',
  close: 'M6 6l12 12M18 6L6 18',
  bulb: 'M9 18h6M10 22h4M12 2a7 7 0 0 0-4 12.7V17h8v-2.3A7 7 0 0 0 12 2z',
  link: 'M10 13a5 5 0 0 0 7 0l3-3a5 5 0 0 0-7-7l-1 1M14 11a5 5 0 0 0-7 0l-3 3a5 5 0 0 0 7 7l1-1',
};

/** An inline SVG icon. */
export function icon(name, size = 18) {
  const ns = 'http://www.w3.org/2000/svg';
  const svg = document.createElementNS(ns, 'svg');
  svg.setAttribute('viewBox', '0 0 24 24');
  svg.setAttribute('width', size);
  svg.setAttribute('height', size);
  svg.setAttribute('aria-hidden', 'true');
  svg.setAttribute('class', 'icon');
  const p = document.createElementNS(ns, 'path');
  p.setAttribute('d', PATHS[name] || '');
  svg.append(p);
  return svg;
}

let toastBox = null;

/** Shows a message for a while. kind: 'error' | 'info' | 'ok'. Same-key toasts replace each other. */
export function toast(message, { kind = 'info', title = null, timeoutMs = 6000, key = null } = {}) {
  toastBox ||= document.getElementById('toasts');
  if (!toastBox) return;
  if (key) toastBox.querySelector(`[data-key="${CSS.escape(key)}"]`)?.remove();
  const t = el(
    'div',
    { class: `toast toast-${kind}`, role: kind === 'error' ? 'alert' : 'status', dataset: key ? { key } : {} },
    el('div', { class: 'toast-body' }, title ? el('strong', {}, title) : null, el('span', {}, message)),
    el('button', { class: 'icon-btn toast-close', title: 'Dismiss', 'aria-label': 'Dismiss', onclick: () => t.remove() }, icon('close', 14)),
  );
  toastBox.append(t);
  while (toastBox.children.length > 4) toastBox.firstElementChild.remove();
  if (timeoutMs) setTimeout(() => t.remove(), timeoutMs);
  return t;
}

/** A labelled range input with a live value read-out. */
export function rangeRow({ label, min, max, step, value, format = (v) => String(v), oninput, id }) {
  const out = el('output', { class: 'value' }, format(value));
  const input = el('input', { type: 'range', min, max, step, value, id });
  input.addEventListener('input', () => {
    out.textContent = format(+input.value);
    oninput?.(+input.value, { interactive: true });
  });
  input.addEventListener('change', () => oninput?.(+input.value, { interactive: false }));
  const row = el('label', { class: 'row' }, el('span', { class: 'label' }, label), input, out);
  row.set = (v) => {
    input.value = v;
    out.textContent = format(+input.value);
  };
  row.input = input;
  return row;
}

/** A labelled select. options: [[value, text], ...]. */
export function selectRow({ label, options, value, onchange, id }) {
  const s = el('select', { id }, options.map(([v, t]) => el('option', { value: v }, t)));
  s.value = String(value);
  s.addEventListener('change', () => onchange?.(s.value));
  const row = el('label', { class: 'row' }, el('span', { class: 'label' }, label), s);
  row.set = (v) => (s.value = String(v));
  row.input = s;
  return row;
}

/** Canvas backing store matched to its CSS size and the device pixel ratio; returns the ratio. */
export function fitCanvas(canvas) {
  const dpr = Math.min(window.devicePixelRatio || 1, 3);
  const w = Math.max(1, Math.round(canvas.clientWidth * dpr));
  const h = Math.max(1, Math.round(canvas.clientHeight * dpr));
  if (canvas.width !== w || canvas.height !== h) {
    canvas.width = w;
    canvas.height = h;
  }
  return dpr;
}
