// The frames' bookkeeping, without a DOM: which decoded frame may still be drawn, the log of
// the frames drawn (`window.mmvi.frameLog`), the hash that tells frames apart, and the frame
// sizes asked for (the view's, a screenshot's) within the server's frame-edge limit.

/** How many frames `window.mmvi.frameLog` keeps. */
export const FRAME_LOG = 600;
/** The largest frame edge the viewer asks for unless the server names its own limit. */
export const MAX_FRAME_EDGE = 4096;

/** FNV-1a over the image bytes: tells distinct frames apart (tests, console). */
export function imageHash(bytes) {
  let h = 0x811c9dc5;
  for (let i = 0; i < bytes.length; i++) h = Math.imul(h ^ bytes[i], 0x01000193);
  return (h >>> 0).toString(16);
}

/**
 * Frames are decoded concurrently and may finish out of order: each gets a number when its
 * decoding starts, and one finishing after a newer one was drawn is dropped.
 */
export class DrawOrder {
  constructor() {
    this.decoded = 0;
    this.drawn = 0;
  }

  /** A frame starts decoding: its number. */
  begin() {
    return ++this.decoded;
  }

  /** Whether frame `seq` may be drawn now (no newer one is on screen); if so, it is. */
  draw(seq) {
    if (seq < this.drawn) return false;
    this.drawn = seq;
    return true;
  }
}

/** The frame log's entry of a frame drawn at time `t` whose image is `image` ({width, height}). */
export function frameLogEntry(header, image, hash, t) {
  return {
    t,
    frame: header.frame ?? null,
    still: header.still === true,
    refining: header.refining === true,
    scene_seq: header.scene_seq ?? null,
    algorithm: header.algorithm ?? null,
    level: header.quality?.level ?? null,
    width: image.width,
    height: image.height,
    hash,
  };
}

/** Appends `entry` to `log`, dropping the oldest beyond `max`. */
export function pushFrameLog(log, entry, max = FRAME_LOG) {
  log.push(entry);
  while (log.length > max) log.shift();
  return log;
}

/** The server's frame-edge limit for `volume` (its `limits.max_frame_edge`), else ours. */
export const frameEdge = (volume) => +volume?.limits?.max_frame_edge || MAX_FRAME_EDGE;

/** w × h scaled down (never up) so that neither edge passes `edge`, rounded, at least 16. */
export function fitEdge(w, h, edge) {
  const k = Math.min(1, edge / Math.max(w, h, 1));
  return { w: Math.max(16, Math.round(w * k)), h: Math.max(16, Math.round(h * k)) };
}

/**
 * A screenshot's pixels for a size choice (web/README.md, "Screenshots"): `view` (the view's
 * pixels `view.w` × `view.h`), `x0.5` / `x2` (scaled), `1920x1080` (fixed); within `edge`.
 */
export function shotPixels(choice, view, edge) {
  let { w, h } = view;
  const fixed = /^(\d+)x(\d+)$/.exec(choice);
  if (fixed) [w, h] = [+fixed[1], +fixed[2]];
  else if (/^x[\d.]+$/.test(choice)) {
    const k = +choice.slice(1);
    w *= k;
    h *= k;
  }
  return fitEdge(w, h, edge);
}
