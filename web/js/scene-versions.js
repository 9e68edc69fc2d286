// What the server accepted, without a DOM. The server numbers the scene and resize messages
// it accepts (frame header `scene_seq`) and refuses an invalid scene, keeping the one before.
// The page remembers the state of every version it sent; a frame showing version q means the
// state sent as q is the server's scene: only such a state goes into the URL, and a refusal
// brings it back. `v` is the viewer's state object (`window.mmvi`): `sentSeq`, `sentStates`
// (scene_seq -> state) and `accepted`.

/** How many versions sent and not yet shown are remembered. */
export const SENT_KEEP = 64;

/** Version `seq` went out showing `state` (null: a resize, the scene of the version before). */
export function noteSent(v, seq, state, keep = SENT_KEEP) {
  const prev = [...v.sentStates.values()].at(-1) ?? v.accepted;
  const snap = state ? structuredClone(state) : prev;
  if (!snap) return;
  v.sentStates.set(seq, snap);
  if (v.sentStates.size > keep) v.sentStates.delete(v.sentStates.keys().next().value);
}

/**
 * A frame with `header` arrived: the versions it shows are accepted (and forgotten as sent).
 * True when the accepted state changed (the link is then written again).
 */
export function acceptFrame(v, header) {
  const q = header?.scene_seq;
  let best = null;
  for (const [k, st] of v.sentStates) {
    if (Number.isFinite(q) && k > q) break;
    best = st;
    v.sentStates.delete(k);
  }
  if (best && best !== v.accepted) {
    v.accepted = best;
    return true;
  }
  return false;
}

/** The server refused the last scene sent: it got no version, and nothing sent is pending. */
export function dropRefused(v) {
  v.sentSeq = Math.max(1, v.sentSeq - 1);
  v.sentStates.clear();
}
