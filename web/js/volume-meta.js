// The open volume's metadata as the viewer keeps it, without a DOM: what `ready` said merged
// with the REST details, and what the server's scene takes (learned from the full scene in
// `ready`).

/** Merges metadata from the REST details `b` into what `ready` said (`a`); both normalized. */
export function mergeVolume(a, b) {
  if (!b) return a;
  const byName = new Map(b.modalities.map((m) => [m.name, m]));
  const modalities = (a.modalities.length ? a.modalities : b.modalities).map((m) => {
    const o = byName.get(m.name) || {};
    return { ...m, range: m.range || o.range || null, unit: m.unit || o.unit || '', histogram: m.histogram || o.histogram || null, labels: m.labels || o.labels || false, labelNames: m.labelNames || o.labelNames || null };
  });
  return { ...b, ...a, modalities, algorithms: a.algorithms || b.algorithms, defaultScene: a.defaultScene || b.defaultScene, dims: a.dims || b.dims, spacing: a.spacing || b.spacing, bounds: a.bounds || b.bounds };
}

/**
 * What the server's scene takes, from the full scene it sends in `ready`: `pan` (its camera
 * has `target`; assumed when it sends no camera) and `qualityKeys` (the quality fields it
 * has; null = not known, send all).
 */
export function sceneCaps(schema) {
  const cam = schema?.camera;
  const q = schema?.quality;
  return {
    pan: !cam || typeof cam !== 'object' || 'target' in cam,
    qualityKeys: q && typeof q === 'object' ? new Set(Object.keys(q)) : null,
  };
}

/** Whether a volume's `ready` lacks what the panels need (modalities, their histograms). */
export const needsDetails = (meta) => !meta.modalities.length || meta.modalities.some((m) => !m.histogram);
