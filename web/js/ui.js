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
  layers: 'M3 3h8v8H3zM13 3h8v8h-8zM3 13h8v8H3zM13 13h8v8h-8z',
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

// ---- toasts: one region, one message at a time --------------------------------------------
// The newest message shows; one it displaces waits (its time paused) and comes back when the
// newer one goes, so messages never stack over the view. A message with the same key
// replaces the one before, shown or waiting. "+2 more" says how many wait.
let toastBox = null;
let shown = null; // {el, key, remaining, since, timer}
const waiting = []; // displaced messages, oldest first
const MAX_WAITING = 5;

function showToast(item) {
  shown = item;
  item.since = performance.now();
  if (item.remaining > 0) item.timer = setTimeout(() => closeToast(item), item.remaining);
  renderToasts();
}

function renderToasts() {
  toastBox.replaceChildren(...(shown ? [shown.el] : []));
  if (shown && waiting.length) toastBox.append(el('div', { class: 'toast-more', 'aria-hidden': 'true' }, `+${waiting.length} more`));
}

function closeToast(item) {
  clearTimeout(item.timer);
  const i = waiting.indexOf(item);
  if (i >= 0) waiting.splice(i, 1);
  if (shown !== item) {
    renderToasts(); // the "+N more" count
    return;
  }
  shown = null;
  const next = waiting.pop();
  if (next) showToast(next);
  else renderToasts();
}

/** Removes every message, shown or waiting. */
export function clearToasts() {
  for (const t of [shown, ...waiting]) if (t) clearTimeout(t.timer);
  waiting.length = 0;
  shown = null;
  if (toastBox) renderToasts();
}

/** Removes the message with this key, shown or waiting. */
export function dismissToast(key) {
  const item = [shown, ...waiting].find((t) => t && t.key === key);
  if (item) closeToast(item);
}

/**
 * Shows a message (kind: 'error' | 'warn' | 'info' | 'ok') for `timeoutMs` (0: until
 * dismissed) of the time it is on screen. Same-key messages replace each other.
 */
export function toast(message, { kind = 'info', title = null, timeoutMs = 6000, key = null } = {}) {
  toastBox ||= document.getElementById('toasts');
  if (!toastBox) return;
  if (key) dismissToast(key);
  const item = { key, remaining: timeoutMs || 0, timer: null, since: 0 };
  const t = el(
    'div',
    { class: `toast toast-${kind}`, role: kind === 'error' ? 'alert' : 'status', dataset: key ? { key } : {} },
    el('div', { class: 'toast-body' }, title ? el('strong', {}, title) : null, el('span', {}, message)),
    el('button', { class: 'icon-btn toast-close', title: 'Dismiss', 'aria-label': 'Dismiss', onclick: () => closeToast(item) }, icon('close', 14)),
  );
  item.el = t;
  if (shown) {
    // Pause the one on screen; it comes back after this one.
    clearTimeout(shown.timer);
    if (shown.remaining > 0) shown.remaining = Math.max(1500, shown.remaining - (performance.now() - shown.since));
    waiting.push(shown);
    while (waiting.length > MAX_WAITING) waiting.shift();
  }
  showToast(item);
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
