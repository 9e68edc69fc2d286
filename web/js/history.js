// Undo/redo over the viewer's state: every scene change (camera, lights, transfer functions,
// shading, quality, algorithm) is undoable. Changes that follow each other closely (a drag,
// a slider being moved) are one step: a new step starts after `gapMs` without a change or
// when `record` is asked for one (`{step: true}`, a click rather than a drag).
//
// DOM-free: node tests drive it with explicit times.

export class History {
  constructor({ limit = 100, gapMs = 600 } = {}) {
    this.limit = limit;
    this.gapMs = gapMs;
    this.past = []; // states before each step, oldest first
    this.future = []; // states undone, the next redo last
    this.current = null; // the state now
    this.lastAt = -Infinity;
  }

  /** Forgets everything; `state` is the starting point (a new volume). */
  reset(state) {
    this.past = [];
    this.future = [];
    this.current = state ? structuredClone(state) : null;
    this.lastAt = -Infinity;
  }

  /**
   * The state changed to `state` at time `t` (ms). `step: true` starts a new step; `merge:
   * true` joins the step in progress however long ago it began (the moves of one drag, which
   * `step` began), so that one drag is one step.
   */
  record(state, t, { step = false, merge = false } = {}) {
    const next = structuredClone(state);
    if (this.current === null) {
      this.current = next;
      this.lastAt = t;
      return;
    }
    if (sameState(this.current, next)) return;
    const join = merge && !step && this.past.length && !this.future.length;
    if (!join && (step || t - this.lastAt > this.gapMs || !this.past.length || this.future.length)) {
      this.past.push(this.current);
      if (this.past.length > this.limit) this.past.shift();
    }
    this.future = [];
    this.current = next;
    this.lastAt = t;
  }

  /** Replaces the current state without a step (the server refused it; the accepted one is back). */
  replace(state) {
    this.current = structuredClone(state);
  }

  get canUndo() {
    return this.past.length > 0;
  }

  get canRedo() {
    return this.future.length > 0;
  }

  /** The state before the last step (a copy), or null. */
  undo() {
    if (!this.past.length) return null;
    this.future.push(this.current);
    this.current = this.past.pop();
    this.lastAt = -Infinity;
    return structuredClone(this.current);
  }

  /** The state the last undo left (a copy), or null. */
  redo() {
    if (!this.future.length) return null;
    this.past.push(this.current);
    this.current = this.future.pop();
    this.lastAt = -Infinity;
    return structuredClone(this.current);
  }
}

function sameState(a, b) {
  return JSON.stringify(a) === JSON.stringify(b);
}

/** What a key press with Ctrl or ⌘ does to the history (Ctrl+Z, Ctrl+Shift+Z, Ctrl+Y): 'undo', 'redo' or null. */
export function undoKey(e) {
  const k = e.key.toLowerCase();
  if (k !== 'z' && k !== 'y') return null;
  return k === 'y' || e.shiftKey ? 'redo' : 'undo';
}
