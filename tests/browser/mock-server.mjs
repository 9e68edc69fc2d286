// A stand-in for `mmvi serve --demo` that speaks the viewer's protocol (docs/protocol.md) and
// serves web/, so that the page can be developed and its browser test run without a GPU
// build. Frames come from a tiny analytic "renderer" (three spheres with per-modality values,
// classified by the scene's transfer functions, lit by its lights, with hard shadows): any
// change to the camera, the lights, a transfer function or the clip changes the image (a
// sphere whose centre the clip cuts away is not drawn: a coarse stand-in for clipping).
//
//   node tests/browser/mock-server.mjs [--listen 127.0.0.1:8099] [--token SECRET]
//
// It prints "listening on http://HOST:PORT" once ready.

import { readFileSync } from 'node:fs';
import { readFile } from 'node:fs/promises';
import http from 'node:http';
import path from 'node:path';
import { fileURLToPath } from 'node:url';
import zlib from 'node:zlib';
import { WebSocketServer } from 'ws';
import { validateClip } from '../../web/js/clip.js';
import { cameraBasis, dirFromAngles } from '../../web/js/orbit.js';
import { encodeFrame } from '../../web/js/protocol.js';
import { evaluate, linearToSrgb } from '../../web/js/tf.js';

const here = path.dirname(fileURLToPath(import.meta.url));
const WEB = path.resolve(here, '../../web');

const args = process.argv.slice(2);
const opt = (name, dflt) => {
  const i = args.indexOf(name);
  return i >= 0 ? args[i + 1] : dflt;
};
const [HOST, PORT] = opt('--listen', '127.0.0.1:8099').split(':');
const TOKEN = opt('--token', null);

// ---- the "volumes" -------------------------------------------------------------------------
function histogram(seed, peaks) {
  return Array.from({ length: 128 }, (_, i) => {
    const v = i / 127;
    let c = 40000 * Math.exp(-((v - 0.02) ** 2) / 0.0004) + 30 * (1 + Math.sin(seed + i));
    for (const [m, s, a] of peaks) c += a * Math.exp(-((v - m) ** 2) / (2 * s * s));
    return Math.round(c);
  });
}

const VOLUMES = {
  demo: {
    id: 'demo',
    name: 'demo phantom',
    dims: [128, 128, 128],
    modalities: [
      { name: 'CT', unit: 'HU', labels: false, window: [-1000, 2000], value_range: [-1000, 2000], source_type: 'f32', histogram: { bins: 128, counts: histogram(1, [[0.3, 0.03, 900], [0.55, 0.02, 500], [0.8, 0.03, 1200]]) } },
      { name: 'MRI', unit: null, labels: false, window: [0, 4095], value_range: [0, 4095], source_type: 'f32', histogram: { bins: 128, counts: histogram(2, [[0.3, 0.04, 700], [0.6, 0.03, 800], [0.9, 0.02, 400]]) } },
    ],
    spheres: [
      { c: [0, 0, 0], r: 0.55, v: { CT: 0.8, MRI: 0.3 } },
      { c: [0.45, 0.3, 0.25], r: 0.3, v: { CT: 0.3, MRI: 0.9 } },
      { c: [-0.4, -0.35, -0.2], r: 0.28, v: { CT: 0.55, MRI: 0.6 } },
    ],
  },
  cells: {
    id: 'cells',
    name: 'cells (2 channels)',
    dims: [256, 256, 64],
    modalities: [
      { name: 'nuclei', unit: 'counts', labels: false, window: [0, 65535], value_range: [0, 65535], source_type: 'f32', histogram: { bins: 128, counts: histogram(3, [[0.7, 0.05, 600]]) } },
      { name: 'membrane', unit: 'counts', labels: false, window: [0, 65535], value_range: [0, 65535], source_type: 'f32', histogram: { bins: 128, counts: histogram(4, [[0.45, 0.05, 900]]) } },
      { name: 'cells', unit: null, labels: true, window: [0, 5], value_range: [0, 5], source_type: 'u8', histogram: { bins: 128, counts: Array.from({ length: 128 }, (_, i) => (i % 25 === 0 ? [90000, 900, 700, 500, 800, 300][i / 25] : 0)) } },
    ],
    spheres: [
      { c: [-0.3, 0, 0], r: 0.35, v: { nuclei: 0.75, membrane: 0.2, cells: 0.2 } },
      { c: [0.35, 0.1, 0.1], r: 0.4, v: { nuclei: 0.1, membrane: 0.5, cells: 0.6 } },
    ],
  },
};

const publicVolume = (v) => ({ id: v.id, name: v.name, source: 'builtin', dims: v.dims, modalities: v.modalities });
const ALGORITHMS = ['deferred', 'standard', 'reference'];
/** Frame scale per quality level, coarsest first; the last level is the full still. */
const LEVEL_SCALES = [0.125, 0.25, 0.5, 1];
const BUDGET_MS = 60;
const STILL_DELAY_MS = 250;

// ---- PNG ------------------------------------------------------------------------------------------
const CRC = new Uint32Array(256).map((_, n) => {
  let c = n;
  for (let k = 0; k < 8; k++) c = c & 1 ? 0xedb88320 ^ (c >>> 1) : c >>> 1;
  return c >>> 0;
});
function crc32(buf) {
  let c = 0xffffffff;
  for (const b of buf) c = CRC[(c ^ b) & 255] ^ (c >>> 8);
  return (c ^ 0xffffffff) >>> 0;
}
function chunk(type, data) {
  const out = Buffer.alloc(12 + data.length);
  out.writeUInt32BE(data.length, 0);
  out.write(type, 4, 'ascii');
  data.copy(out, 8);
  out.writeUInt32BE(crc32(out.subarray(4, 8 + data.length)), 8 + data.length);
  return out;
}
export function encodePng(rgb, w, h) {
  const raw = Buffer.alloc((w * 3 + 1) * h);
  for (let y = 0; y < h; y++) {
    raw[y * (w * 3 + 1)] = 0;
    rgb.copy(raw, y * (w * 3 + 1) + 1, y * w * 3, (y + 1) * w * 3);
  }
  const ihdr = Buffer.alloc(13);
  ihdr.writeUInt32BE(w, 0);
  ihdr.writeUInt32BE(h, 4);
  ihdr[8] = 8; // bit depth
  ihdr[9] = 2; // RGB
  return Buffer.concat([
    Buffer.from([0x89, 0x50, 0x4e, 0x47, 0x0d, 0x0a, 0x1a, 0x0a]),
    chunk('IHDR', ihdr),
    chunk('IDAT', zlib.deflateSync(raw, { level: 1 })),
    chunk('IEND', Buffer.alloc(0)),
  ]);
}

// ---- the renderer -----------------------------------------------------------------------------
function classify(volume, scene, sphere) {
  let keep = 1;
  let cr = 0;
  let cg = 0;
  let cb = 0;
  let asum = 0;
  for (const m of volume.modalities) {
    const tf = scene.transfer_functions?.[m.name];
    const pts = tf?.points || [[0, 0, 0, 0, 0], [1, 1, 1, 1, 0.3]];
    const [r, g, b, a] = evaluate(pts, sphere.v[m.name] ?? 0);
    keep *= 1 - a;
    cr += a * r;
    cg += a * g;
    cb += a * b;
    asum += a;
  }
  const alpha = 1 - keep;
  return asum > 0 ? { alpha, color: [cr / asum, cg / asum, cb / asum] } : { alpha: 0, color: [0, 0, 0] };
}

/**
 * Whether the clip keeps point `c` (radii, centre at 0): its fraction of the box is
 * c · R / e + 0.5 (e the box's extent, R half its diagonal; the mock's voxels are cubes).
 */
function keptByClip(volume, clip, c) {
  if (!clip) return true;
  const e = volume.dims;
  const r = Math.hypot(...e) / 2;
  const f = c.map((x, i) => (x * r) / e[i] + 0.5);
  const box = clip.box || [[0, 0, 0], [1, 1, 1]];
  if (f.some((x, i) => x < box[0][i] || x > box[1][i])) return false;
  return (clip.planes || []).every((q) => q.normal.reduce((sum, n, i) => sum + n * (f[i] - 0.5), 0) <= q.offset);
}

function render(volume, scene, w, h) {
  const cam = { ...scene.camera, target: scene.camera.target || [0, 0, 0] };
  const { eye, forward: F, right: R, up: U } = cameraBasis(cam);
  const fov = cam.fov_y_deg;
  const tanH = Math.tan(((fov > 0 ? fov : 30) * Math.PI) / 360);
  const aspect = w / h;
  const bg = scene.background || [0, 0, 0];
  const ambient = scene.ambient ?? 0.15;
  const lights = (scene.lights || []).map((l) => {
    const dir = dirFromAngles(l.azimuth_deg, l.elevation_deg);
    const dist = l.distance || 3;
    return { point: l.type === 'point', dir, pos: dir.map((x) => x * dist), k: l.intensity ?? 1, color: l.color || [1, 1, 1] };
  });
  const spheres = volume.spheres.map((s) => ({ ...s, ...classify(volume, scene, s) })).filter((s) => s.alpha > 0 && keptByClip(volume, scene.clip, s.c));
  // Shadows only depend on the hit point and light: test the other spheres with this helper.
  const occluded = (px, py, pz, lx, ly, lz, self) => {
    let t = 1;
    for (const q of spheres) {
      if (q === self) continue;
      const ox = px - q.c[0];
      const oy = py - q.c[1];
      const oz = pz - q.c[2];
      const b = ox * lx + oy * ly + oz * lz;
      const c = ox * ox + oy * oy + oz * oz - q.r * q.r;
      const disc = b * b - c;
      if (disc >= 0 && -b + Math.sqrt(disc) > 1e-4) t *= 1 - Math.min(0.85, q.alpha * 4);
    }
    return t;
  };
  const lut = new Uint8Array(4097);
  for (let i = 0; i <= 4096; i++) lut[i] = Math.round(linearToSrgb(i / 4096) * 255);
  const enc = (x) => lut[Math.max(0, Math.min(4096, Math.round(x * 4096)))];
  const out = Buffer.alloc(w * h * 3);
  for (let py = 0; py < h; py++) {
    const sy = 1 - ((py + 0.5) / h) * 2;
    for (let px = 0; px < w; px++) {
      const sx = ((px + 0.5) / w) * 2 - 1;
      let ox, oy, oz, dx, dy, dz;
      if (fov > 0) {
        ox = eye[0];
        oy = eye[1];
        oz = eye[2];
        const a = sx * tanH * aspect;
        const b = sy * tanH;
        dx = F[0] + R[0] * a + U[0] * b;
        dy = F[1] + R[1] * a + U[1] * b;
        dz = F[2] + R[2] * a + U[2] * b;
        const l = Math.hypot(dx, dy, dz);
        dx /= l;
        dy /= l;
        dz /= l;
      } else {
        ox = eye[0] + R[0] * sx * aspect + U[0] * sy;
        oy = eye[1] + R[1] * sx * aspect + U[1] * sy;
        oz = eye[2] + R[2] * sx * aspect + U[2] * sy;
        [dx, dy, dz] = F;
      }
      let best = null;
      let bt = Infinity;
      let bchord = 0;
      for (const s of spheres) {
        const cx = ox - s.c[0];
        const cy = oy - s.c[1];
        const cz = oz - s.c[2];
        const b = cx * dx + cy * dy + cz * dz;
        const c = cx * cx + cy * cy + cz * cz - s.r * s.r;
        const disc = b * b - c;
        if (disc < 0) continue;
        const q = Math.sqrt(disc);
        const t1 = -b + q;
        if (t1 < 1e-4) continue;
        const t0 = Math.max(-b - q, 0);
        if (t0 < bt) {
          bt = t0;
          bchord = t1 - t0;
          best = s;
        }
      }
      let r = bg[0];
      let g = bg[1];
      let bl = bg[2];
      if (best) {
        const hx = ox + dx * bt;
        const hy = oy + dy * bt;
        const hz = oz + dz * bt;
        const nx = (hx - best.c[0]) / best.r;
        const ny = (hy - best.c[1]) / best.r;
        const nz = (hz - best.c[2]) / best.r;
        let lr = ambient;
        let lg = ambient;
        let lb = ambient;
        for (const l of lights) {
          let Lx = l.dir[0];
          let Ly = l.dir[1];
          let Lz = l.dir[2];
          if (l.point) {
            Lx = l.pos[0] - hx;
            Ly = l.pos[1] - hy;
            Lz = l.pos[2] - hz;
            const ll = Math.hypot(Lx, Ly, Lz);
            Lx /= ll;
            Ly /= ll;
            Lz /= ll;
          }
          const ndl = nx * Lx + ny * Ly + nz * Lz;
          if (ndl <= 0) continue;
          const k = ndl * l.k * occluded(hx, hy, hz, Lx, Ly, Lz, best);
          lr += k * l.color[0];
          lg += k * l.color[1];
          lb += k * l.color[2];
        }
        const a = 1 - Math.pow(1 - Math.min(best.alpha, 0.999), bchord * 32);
        r = a * best.color[0] * lr + (1 - a) * r;
        g = a * best.color[1] * lg + (1 - a) * g;
        bl = a * best.color[2] * lb + (1 - a) * bl;
      }
      const i = (py * w + px) * 3;
      out[i] = enc(r);
      out[i + 1] = enc(g);
      out[i + 2] = enc(bl);
    }
  }
  return out;
}

// ---- scenes -----------------------------------------------------------------------------------
// The documented scene, docs/scene.json (the example of docs/scene.md; its camera is the
// renderer's default, pan target included), without its transfer functions: like the real
// server, the mock gives each volume its own. Read at start, so the mock never speaks a
// scene the documentation does not.
const { transfer_functions: _docTfs, ...DEFAULT_SCENE } = JSON.parse(
  readFileSync(path.resolve(here, '../../docs/scene.json'), 'utf8'),
);

/** Merges a partial scene: objects field by field, arrays and values replaced. */
function merge(base, patch) {
  if (!patch || typeof patch !== 'object' || Array.isArray(patch)) return patch;
  const out = { ...(base && typeof base === 'object' && !Array.isArray(base) ? base : {}) };
  for (const [k, v] of Object.entries(patch)) out[k] = k === 'transfer_functions' ? { ...(out[k] || {}), ...v } : merge(out[k], v);
  return out;
}

function checkScene(scene, volume) {
  // Like the service: a transfer function of a modality the volume lacks is refused.
  const names = new Set((volume?.modalities || []).map((m) => m.name));
  for (const name of Object.keys(scene.transfer_functions || {})) {
    if (volume && !names.has(name)) return `scene.transfer_functions.${name}: the volume has no modality ${JSON.stringify(name)}`;
  }
  const bad = [];
  const walk = (x, where) => {
    if (typeof x === 'number' && !Number.isFinite(x)) bad.push(where);
    else if (x && typeof x === 'object') for (const [k, v] of Object.entries(x)) walk(v, `${where}.${k}`);
  };
  walk(scene, 'scene');
  if (bad.length) return `not a finite number: ${bad[0]}`;
  const d = scene.camera?.distance;
  if (d !== undefined && !(d > 0)) return 'scene.camera.distance must be > 0';
  // clip as docs/scene.md states it (the viewer's copy of the server's rules); null removes it.
  if (scene.clip !== undefined && scene.clip !== null) {
    const problem = validateClip(scene.clip);
    if (problem) return `scene.${problem.field}: ${problem.message}`;
  }
  // camera.target as docs/scene.md states it: [x, y, z] in radii, at most 10 from the centre.
  const t = scene.camera?.target;
  if (t !== undefined && !(Array.isArray(t) && t.length === 3 && Math.hypot(...t) <= 10)) {
    return 'scene.camera.target must be [x, y, z], at most 10 radii from the centre';
  }
  return null;
}

// ---- sessions -------------------------------------------------------------------------------------
let sessions = 0;

function session(ws) {
  sessions += 1;
  const s = { seq: 0, volume: null, scene: structuredClone(DEFAULT_SCENE), algorithm: 'deferred', w: 640, h: 400, frame: 0, dirty: false, still: false, refine: null, msPerPixel: null, idle: null, busy: false };
  const send = (m) => ws.readyState === 1 && ws.send(JSON.stringify(m));
  const error = (code, message) => send({ type: 'error', code, message });

  // Progressive refinement as the service does it (docs/protocol.md): an interactive frame
  // at the coarsest level that fits the frame-time budget (learned from the frames rendered),
  // then, after STILL_DELAY_MS of quiet, the finer levels (`refining: true`) up to the full
  // still. A newer scene cancels the refinement.
  function frame(level, seq) {
    const last = LEVEL_SCALES.length - 1;
    const scale = LEVEL_SCALES[level];
    const w = Math.max(8, Math.round(s.w * scale));
    const h = Math.max(8, Math.round(s.h * scale));
    const t0 = performance.now();
    const rgb = render(s.volume, s.scene, w, h);
    const t1 = performance.now();
    const png = encodePng(rgb, w, h);
    const t2 = performance.now();
    const perPixel = (t2 - t0) / (w * h);
    s.msPerPixel = s.msPerPixel === null ? perPixel : 0.7 * s.msPerPixel + 0.3 * perPixel;
    s.frame += 1;
    const still = level === last;
    const header = {
      frame: s.frame,
      format: 'png',
      width: w,
      height: h,
      render_ms: +(t1 - t0).toFixed(2),
      encode_ms: +(t2 - t1).toFixed(2),
      still,
      refining: s.refine !== null && !still,
      scene_seq: seq,
      algorithm: s.algorithm,
      quality: { level, levels: LEVEL_SCALES.length, scale, step_voxels: 0.5 / scale, layers: 31, light_oversampling: 1, gradient_shading: 0.6, budget_ms: BUDGET_MS, predicted_ms: +(perPixel * w * h).toFixed(2) },
    };
    ws.send(encodeFrame(header, png));
  }

  /** The finest level whose predicted time fits the budget (never the still's). */
  function budgetLevel() {
    if (s.msPerPixel === null) return 0;
    let level = 0;
    for (let l = 0; l < LEVEL_SCALES.length - 1; l++) if (s.msPerPixel * s.w * s.h * LEVEL_SCALES[l] ** 2 <= BUDGET_MS) level = l;
    return level;
  }

  function pump() {
    if (s.busy || !s.volume || ws.readyState !== 1) return;
    if (!s.dirty && !s.still && s.refine === null) return;
    s.busy = true;
    setImmediate(() => {
      const last = LEVEL_SCALES.length - 1;
      let level;
      if (s.dirty) {
        // Interaction: a budget frame; the refinement starts again after the quiet time.
        s.dirty = false;
        s.refine = null;
        level = budgetLevel();
        clearTimeout(s.idle);
        s.idle = setTimeout(() => {
          s.refine = Math.min(last, level + 1);
          pump();
        }, STILL_DELAY_MS);
      } else if (s.still) {
        s.still = false;
        s.refine = null;
        level = last;
      } else {
        level = s.refine;
      }
      try {
        frame(level, s.seq);
      } finally {
        s.busy = false;
      }
      if (s.refine !== null) s.refine = level >= last ? null : level + 1;
      setTimeout(pump, 0);
    });
  }

  // Like lavapipe's buffer limit (docs/deferred.md, Memory): 31 layers fit up to about 735².
  const stats = setInterval(() => {
    const asked = s.scene.quality?.layers ?? 31;
    const deferred = s.algorithm === 'deferred' ? { layers: s.w * s.h > 735 * 735 ? Math.min(asked, 15) : asked, layers_requested: asked } : undefined;
    send({ type: 'stats', frame: s.frame, still: s.refine === null && !s.dirty, algorithm: s.algorithm, queue_depth: s.dirty ? 1 : 0, frames_sent: s.frame, frames_dropped: 0, renderer: { name: 'mock', algorithm: s.algorithm, deferred } });
  }, 1000);

  ws.on('message', (data, isBinary) => {
    if (isBinary) return error('bad_message', 'binary messages are not part of the protocol');
    let m;
    try {
      m = JSON.parse(data.toString());
    } catch (e) {
      return error('bad_json', `malformed JSON: ${e.message}`);
    }
    switch (m.type) {
      case 'hello': {
        if (TOKEN && m.token !== TOKEN) {
          error('unauthorized', m.token ? 'the token is not valid' : 'this server needs a token');
          return ws.close(4401, 'unauthorized');
        }
        if (m.protocol !== undefined && m.protocol !== 1) {
          error('unsupported_protocol', `this server speaks protocol 1, the client asked for ${m.protocol}`);
          return ws.close(1002, 'unsupported protocol');
        }
        const v = VOLUMES[m.volume];
        if (!v) return error('volume_not_found', `volume ${JSON.stringify(m.volume)} not found`);
        if (m.algorithm !== undefined && !ALGORITHMS.includes(m.algorithm)) return error('invalid', `unknown algorithm ${m.algorithm}`);
        s.algorithm = m.algorithm || 'deferred';
        if (Number.isInteger(m.width) && Number.isInteger(m.height) && m.width <= 4096 && m.height <= 4096) {
          s.w = m.width;
          s.h = m.height;
        }
        s.volume = v;
        s.seq = 1;
        s.scene = structuredClone(DEFAULT_SCENE);
        // The shape of the service's ready (server/src/service/ws.rs).
        send({
          type: 'ready',
          protocol: 1,
          session: sessions,
          volume: publicVolume(v),
          scene: s.scene,
          algorithm: s.algorithm,
          algorithms: ALGORITHMS,
          renderer: 'mock (CPU)',
          width: s.w,
          height: s.h,
          still_delay_ms: STILL_DELAY_MS,
          interactive_budget_ms: BUDGET_MS,
          limits: { max_frame_edge: 4096, max_message_bytes: 65536, max_messages_per_sec: 120, message_burst: 240 },
        });
        // A quick preview within the budget first, then the refinement up to the still.
        s.dirty = true;
        return pump();
      }
      case 'resize': {
        const { width, height } = m;
        if (!Number.isInteger(width) || !Number.isInteger(height) || width < 1 || height < 1) return error('bad_size', 'width and height must be positive integers');
        if (width > 4096 || height > 4096) return error('frame_too_large', `${width}×${height} is larger than 4096×4096`);
        s.w = width;
        s.h = height;
        s.seq += 1;
        s.dirty = true;
        return pump();
      }
      case 'scene': {
        const problem = checkScene(m.scene || {}, s.volume);
        if (problem) return error('invalid', problem);
        if (m.algorithm !== undefined && !ALGORITHMS.includes(m.algorithm)) return error('bad_algorithm', `unknown algorithm ${m.algorithm}`);
        s.scene = merge(s.scene, m.scene || {});
        if (m.algorithm) s.algorithm = m.algorithm;
        s.seq += 1;
        s.dirty = true;
        return pump();
      }
      case 'still':
        s.still = true;
        return pump();
      default:
        return error('unknown_type', `unknown message type ${JSON.stringify(m.type)}`);
    }
  });
  ws.on('close', () => {
    sessions -= 1;
    clearInterval(stats);
    clearTimeout(s.idle);
  });
}

// ---- http -------------------------------------------------------------------------------------------
const MIME = { '.html': 'text/html; charset=utf-8', '.js': 'text/javascript; charset=utf-8', '.css': 'text/css; charset=utf-8', '.json': 'application/json', '.png': 'image/png', '.svg': 'image/svg+xml' };

function json(res, status, body) {
  res.writeHead(status, { 'content-type': 'application/json' });
  res.end(JSON.stringify(body));
}

const server = http.createServer(async (req, res) => {
  const url = new URL(req.url, 'http://x');
  const p = decodeURIComponent(url.pathname);
  if (p.startsWith('/api/')) {
    if (TOKEN && req.headers.authorization !== `Bearer ${TOKEN}`) return json(res, 401, { code: 'unauthorized', message: 'this server needs a token' });
    if (p === '/api/health') return json(res, 200, { status: 'ok' });
    // The shapes of server/src/service/rest.rs.
    if (p === '/api/volumes') return json(res, 200, { volumes: Object.values(VOLUMES).map((v) => ({ id: v.id, source: 'builtin', loaded: true, disk_bytes: 0, modalities: v.modalities.map((m) => m.name) })) });
    const m = /^\/api\/volumes\/([^/]+)$/.exec(p);
    if (m && VOLUMES[m[1]]) return json(res, 200, { ...publicVolume(VOLUMES[m[1]]), default_scene: DEFAULT_SCENE });
    return json(res, 404, { code: 'not_found', message: `no such resource: ${p}` });
  }
  const file = path.resolve(WEB, '.' + (p === '/' ? '/index.html' : p));
  if (!file.startsWith(WEB + path.sep)) return json(res, 404, { code: 'not_found', message: p });
  try {
    const body = await readFile(file);
    res.writeHead(200, { 'content-type': MIME[path.extname(file)] || 'application/octet-stream', 'cache-control': 'no-store' });
    res.end(body);
  } catch {
    json(res, 404, { code: 'not_found', message: p });
  }
});

const wss = new WebSocketServer({ noServer: true, maxPayload: 1 << 20 });
server.on('upgrade', (req, socket, head) => {
  if (new URL(req.url, 'http://x').pathname !== '/ws') return socket.destroy();
  wss.handleUpgrade(req, socket, head, (ws) => session(ws));
});

server.listen(+PORT, HOST, () => {
  const a = server.address();
  console.log(`listening on http://${a.address}:${a.port}`);
});

for (const sig of ['SIGINT', 'SIGTERM']) process.on(sig, () => server.close(() => process.exit(0)) && setTimeout(() => process.exit(0), 500));
