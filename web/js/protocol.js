// The wire protocol (docs/protocol.md): message builders, the binary frame format, and the
// one place that reads the server's volume metadata. Everything that depends on field names
// chosen by the service lives here, so that a change there is a change in one module.
//
// DOM-free: the node unit tests and the mock server import it.

export const PROTOCOL_VERSION = 1;

// ---- client -> server ----------------------------------------------------------------
/**
 * `hello`; `size` ({width, height}) lets the first frame come at the right size, and
 * `algorithm` makes the first frame come from that renderer (without it the server picks its
 * default, so a link naming `standard` would first render a `deferred` frame).
 */
export const helloMsg = (volume, token, size = null, algorithm = null) => {
  const m = { type: 'hello', protocol: PROTOCOL_VERSION, volume };
  if (token) m.token = token;
  if (size) {
    m.width = size.width;
    m.height = size.height;
  }
  if (typeof algorithm === 'string' && algorithm) m.algorithm = algorithm;
  return m;
};
export const sceneMsg = (scene, algorithm) => {
  const m = { type: 'scene', scene };
  if (algorithm) m.algorithm = algorithm;
  return m;
};
export const resizeMsg = (width, height) => ({ type: 'resize', width, height });
export const stillMsg = () => ({ type: 'still' });

// ---- binary frames -------------------------------------------------------------------
// u32 little-endian N, N bytes of JSON header, then the image bytes.

/** Splits a binary frame message into {header, image (Uint8Array), mime}. Throws on junk. */
export function parseFrame(buffer) {
  const bytes = buffer instanceof Uint8Array ? buffer : new Uint8Array(buffer);
  if (bytes.byteLength < 4) throw new Error('frame too short');
  const view = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
  const n = view.getUint32(0, true);
  if (n > bytes.byteLength - 4) throw new Error(`frame header length ${n} exceeds the message`);
  const header = JSON.parse(new TextDecoder().decode(bytes.subarray(4, 4 + n)));
  if (!header || typeof header !== 'object') throw new Error('frame header is not an object');
  const image = bytes.subarray(4 + n);
  const format = String(header.format || sniffFormat(image)).toLowerCase();
  return { header: { ...header, format }, image, mime: format === 'png' ? 'image/png' : 'image/jpeg' };
}

/** Builds a binary frame (used by the mock server and the tests). */
export function encodeFrame(header, image) {
  const h = new TextEncoder().encode(JSON.stringify(header));
  const out = new Uint8Array(4 + h.byteLength + image.byteLength);
  new DataView(out.buffer).setUint32(0, h.byteLength, true);
  out.set(h, 4);
  out.set(image, 4 + h.byteLength);
  return out;
}

/** "png" or "jpeg" from the magic bytes. */
export function sniffFormat(image) {
  if (image[0] === 0x89 && image[1] === 0x50 && image[2] === 0x4e && image[3] === 0x47) return 'png';
  return 'jpeg';
}

// ---- frame quality and progressive refinement -------------------------------------------
// While the user interacts the server renders within a frame-time budget: frames may be
// smaller than the window and of a coarser quality level; after the user stops it sends finer
// frames (`refining: true`) ending with the full still (`still: true`, `refining: false`).
// Servers before this contract send neither `quality` nor `refining`.

const num = (x) => (typeof x === 'number' && Number.isFinite(x) ? x : null);

/**
 * The frame header's `quality` object, checked: {level, levels, scale, step_voxels, layers,
 * light_oversampling, gradient_shading, budget_ms, predicted_ms} with null for what is missing
 * or not a number; null when the header has no usable `quality` (an older server). `scale`
 * (image size ÷ the window size asked for) is kept only in (0, 4].
 */
export function frameQuality(header) {
  const q = header?.quality;
  if (!q || typeof q !== 'object' || Array.isArray(q)) return null;
  const out = {};
  for (const k of ['level', 'levels', 'scale', 'step_voxels', 'layers', 'light_oversampling', 'gradient_shading', 'budget_ms', 'predicted_ms']) out[k] = num(q[k]);
  if (out.level !== null) out.level = Math.max(0, Math.round(out.level));
  if (out.levels !== null) out.levels = Math.max(1, Math.round(out.levels));
  if (out.level !== null && out.levels !== null && out.level >= out.levels) out.level = out.levels - 1;
  if (out.scale !== null && !(out.scale > 0 && out.scale <= 4)) out.scale = null;
  return out;
}

/**
 * What the "refining" indicator shows for a frame: {visible, text, level, levels}. Visible on
 * frames of a refinement (`refining: true`, never on a still), with the level counted from 1
 * ("refining 2/4"); hidden on the full still, on interactive frames and on frames of servers
 * that send no refinement.
 */
export function refinementIndicator(header) {
  const q = frameQuality(header);
  const level = q?.level ?? null;
  const levels = q?.levels ?? null;
  const visible = header?.refining === true && header?.still !== true;
  let text = '';
  if (visible) text = level !== null && levels !== null ? `refining ${level + 1}/${levels}` : 'refining';
  return { visible, text, level, levels };
}

/**
 * The size to draw a frame at: the window size the client asked for when the header says the
 * image is a scaled one (`quality.scale`), else the image's own size. `current` ({w, h}, the
 * canvas now) is kept when it is within 2 px, so rounding does not resize the canvas (which
 * clears it) on every frame.
 */
export function drawSize(header, current = null) {
  const w0 = num(header?.width);
  const h0 = num(header?.height);
  if (!(w0 > 0 && h0 > 0)) return current;
  const s = frameQuality(header)?.scale ?? null;
  let w = w0;
  let h = h0;
  if (s !== null && s !== 1) {
    w = Math.max(1, Math.round(w0 / s));
    h = Math.max(1, Math.round(h0 / s));
  }
  if (current && Math.abs(current.w - w) <= 2 && Math.abs(current.h - h) <= 2) return current;
  return { w, h };
}

// ---- server -> client text messages ------------------------------------------------------

/** Parses a text message; returns an object with at least `type`. */
export function parseMessage(text) {
  let m;
  try {
    m = JSON.parse(text);
  } catch {
    return { type: 'invalid', text };
  }
  if (!m || typeof m !== 'object' || typeof m.type !== 'string') return { type: 'invalid', text };
  return m;
}

/** Error codes (or words in them) that mean "a token is needed or the token is wrong". */
const AUTH_WORDS = ['unauthorized', 'unauthenticated', 'auth', 'token', 'forbidden'];

/** Whether an error message from the server asks for a (different) token. */
export function isAuthError(m) {
  const code = String(m?.code || '').toLowerCase();
  return AUTH_WORDS.some((w) => code.includes(w));
}

/**
 * WebSocket close codes that by themselves mean "the token was refused". Not 1008 (policy
 * violation): the service closes with it after `unauthorized` but also after `hello_timeout`,
 * so a refused token is recognised by the `unauthorized` error that comes first.
 */
export const AUTH_CLOSE_CODES = new Set([4001, 4003, 4401, 4403]);

/** Close codes after which reconnecting cannot help: the server does not speak our protocol. */
export const FATAL_CLOSE_CODES = new Set([1002]);

/** A human-readable sentence for an error message from the server. */
export function describeError(m) {
  const code = m?.code ? String(m.code) : 'error';
  const text = m?.message ? String(m.message) : 'The server reported an error.';
  return { code, text };
}

// ---- volume metadata -----------------------------------------------------------------

/** Histogram counts from the shapes a server might use: [..], {counts}, {bins}. */
function histogramOf(h) {
  if (!h) return null;
  if (Array.isArray(h)) return { counts: h.map(Number) };
  const counts = h.counts || h.bins || h.values;
  if (!Array.isArray(counts)) return null;
  const out = { counts: counts.map(Number) };
  if (Array.isArray(h.range)) out.range = h.range.map(Number);
  else if (Number.isFinite(h.min) && Number.isFinite(h.max)) out.range = [h.min, h.max];
  return out;
}

// `window` first: it is what normalized 0 and 1 mean in real units (value_range is the data's
// own min/max, which may be wider).
function rangeOf(m) {
  for (const k of ['window', 'raw_range', 'range', 'value_range']) {
    const r = m[k];
    if (Array.isArray(r) && r.length === 2 && r.every((x) => Number.isFinite(+x))) return r.map(Number);
    if (r && Number.isFinite(+r.min) && Number.isFinite(+r.max)) return [+r.min, +r.max];
  }
  if (Number.isFinite(+m.min) && Number.isFinite(+m.max)) return [+m.min, +m.max];
  return null;
}

/** Three finite numbers, or null. */
const vec3 = (a) => (Array.isArray(a) && a.length === 3 && a.every((x) => Number.isFinite(+x)) ? a.map(Number) : null);

/** `label_names` as {value: name} with integer keys and non-empty names, or null. */
function labelNamesOf(n) {
  if (!n || typeof n !== 'object' || Array.isArray(n)) return null;
  const out = {};
  for (const [k, v] of Object.entries(n)) if (Number.isInteger(Number(k)) && typeof v === 'string' && v.trim()) out[String(Number(k))] = v.trim();
  return Object.keys(out).length ? out : null;
}

/** One modality entry: {name, range, unit, labels, histogram}. */
export function normalizeModality(m, i) {
  if (typeof m === 'string') return { name: m, range: null, unit: '', labels: false, histogram: null, labelNames: null };
  const name = String(m?.name ?? m?.id ?? `modality ${i + 1}`);
  return {
    name,
    range: rangeOf(m || {}),
    unit: String(m?.unit ?? m?.units ?? ''),
    labels: Boolean(m?.labels ?? m?.is_labels ?? m?.kind === 'labels'),
    histogram: histogramOf(m?.histogram),
    // A label modality's names (label value -> name), when the server has a lookup table.
    labelNames: labelNamesOf(m?.label_names),
  };
}

/**
 * Volume metadata, from a `ready` message or `GET /api/volumes/{id}`:
 * {id, name, modalities[], dims, algorithms[], defaultAlgorithm, defaultScene, protocol,
 *  renderer, limits}. The service's `ready` is {protocol, volume: {id, name, modalities:
 * [{name, unit, labels, window, value_range, histogram: {bins, counts}}], ...}, scene,
 * algorithm, algorithms, renderer, limits, ...}; `GET /api/volumes/{id}` is the volume object
 * with `default_scene`.
 */
export function normalizeVolume(meta) {
  const v = meta?.volume && typeof meta.volume === 'object' ? { ...meta, ...meta.volume } : meta || {};
  const mods = Array.isArray(v.modalities) ? v.modalities : [];
  const modalities = mods.map(normalizeModality);
  // Histograms may come separately, keyed by modality name.
  if (v.histograms && typeof v.histograms === 'object') {
    for (const m of modalities) {
      const h = Array.isArray(v.histograms) ? v.histograms[modalities.indexOf(m)] : v.histograms[m.name];
      if (!m.histogram) m.histogram = histogramOf(h);
    }
  }
  const id = String(v.id ?? (typeof v.volume === 'string' ? v.volume : undefined) ?? v.name ?? '');
  const algorithms = Array.isArray(v.algorithms) ? v.algorithms.map(String) : null;
  return {
    id,
    name: String(v.name ?? v.title ?? id),
    modalities,
    dims: Array.isArray(v.dims) ? v.dims : Array.isArray(v.shape) ? v.shape : null,
    spacing: vec3(v.spacing),
    // The world box (RAS+ mm): sets the scale bar (distances in the scene are in its half diagonals).
    bounds: vec3(v.bounds_min) && vec3(v.bounds_max) ? { min: vec3(v.bounds_min), max: vec3(v.bounds_max) } : null,
    algorithms,
    defaultAlgorithm: typeof v.algorithm === 'string' ? v.algorithm : typeof v.default_algorithm === 'string' ? v.default_algorithm : null,
    defaultScene: v.scene && typeof v.scene === 'object' ? v.scene : v.default_scene && typeof v.default_scene === 'object' ? v.default_scene : null,
    protocol: Number.isFinite(+v.protocol) ? +v.protocol : null,
    renderer: typeof v.renderer === 'string' ? v.renderer : null,
    limits: v.limits && typeof v.limits === 'object' ? { ...v.limits } : {},
  };
}

/** `GET /api/volumes` as [{id, name, modalities: [names]}] from an array or {volumes: [...]}. */
export function normalizeVolumeList(json) {
  const list = Array.isArray(json) ? json : Array.isArray(json?.volumes) ? json.volumes : [];
  return list.map((v) => {
    if (typeof v === 'string') return { id: v, name: v, modalities: [] };
    const n = normalizeVolume(v);
    return { id: n.id, name: n.name, modalities: n.modalities.map((m) => m.name) };
  });
}

/**
 * Whether the server rendered with fewer visibility layers than the scene asks for:
 * {from, to} (e.g. 31 → 15), or null. From normalized stats of a still (interactive frames
 * may use fewer on purpose to keep within the frame-time budget).
 */
export function layersLowered(stats) {
  const used = stats?.layers_used;
  const asked = stats?.layers_requested;
  if (stats?.still === false) return null;
  if (!Number.isFinite(used) || !Number.isFinite(asked) || used >= asked) return null;
  return { from: asked, to: used };
}

/**
 * Frame statistics from a `stats` message, whatever subset the server sends: its numbers and
 * strings, plus, from `renderer.deferred` (docs/deferred.md), `light_rays` ("N cast · M
 * skipped"), `passes` ("visibility 9.1 · light[0] 25.3 …", ms), `frame_gpu_bytes`,
 * `layers_used` and `layers_requested`. These are null for a frame of another algorithm, so
 * that they do not linger.
 */
export function normalizeStats(m) {
  const out = {};
  for (const [k, v] of Object.entries(m || {})) {
    if (k !== 'type' && (typeof v === 'number' || typeof v === 'string')) out[k] = v;
  }
  if (typeof m?.still === 'boolean') out.still = m.still;
  const r = m && typeof m.renderer === 'object' && m.renderer !== null ? m.renderer : null;
  if (r) {
    const d = typeof r.deferred === 'object' && r.deferred !== null ? r.deferred : null;
    const cast = num(d?.light_rays_cast);
    const skipped = num(d?.light_rays_skipped);
    out.light_rays = cast !== null && skipped !== null ? `${cast} cast · ${skipped} skipped` : null;
    const passes = Array.isArray(d?.passes)
      ? d.passes.filter((p) => p && typeof p.pass === 'string' && num(p.ms) !== null).map((p) => `${p.pass} ${p.ms.toFixed(1)}`)
      : [];
    out.passes = passes.length ? passes.join(' · ') : null;
    out.frame_gpu_bytes = num(d?.frame_gpu_bytes);
    // The layers the frame used and the scene's: the server lowers them where a frame would
    // not fit the adapter's buffers (docs/deferred.md, Memory).
    out.layers_used = num(d?.layers);
    out.layers_requested = num(d?.layers_requested);
  }
  return out;
}
