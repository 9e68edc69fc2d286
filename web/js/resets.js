// The volume's defaults and the resets: the view (top bar, R), the transfer functions, the
// whole scene (the algorithm stays). Each is an undo step of its own.

import { app } from './app.js';
import { viewAspect } from './frame-view.js';
import { defaultCamera, fitDistance } from './orbit.js';
import { rows, syncPanels } from './panels.js';
import { applyScene, defaultState, tfsForModalities } from './scene.js';
import { changed } from './undo.js';

/** The volume's default transfer functions (the server's suggestion, else presets). */
export function defaultTfs() {
  return tfsForModalities(app.volume?.modalities || [], {}, app.volume?.defaultScene?.transfer_functions || {});
}

export function resetTfs() {
  app.state = { ...app.state, tfs: defaultTfs() };
  syncPanels();
  changed({ step: true });
}

/** The volume's default scene as a state (the algorithm stays the current one). */
export function defaultSceneState() {
  let s = { ...defaultState(), algorithm: app.state.algorithm };
  if (app.volume?.defaultScene) {
    try {
      s = applyScene(s, app.volume.defaultScene);
    } catch {
      // a server default that is not a scene: ours
    }
  }
  s.camera.distance = fitDistance(s.camera.distance, viewAspect());
  s.tfs = defaultTfs();
  if (!app.caps.pan) s.camera.target = [0, 0, 0];
  return s;
}

/** Everything of the scene back to the volume's default (the algorithm stays). */
export function resetScene() {
  app.state = defaultSceneState();
  syncPanels();
  changed({ camera: true, lights: true, step: true });
}

/** The camera back to the volume's default view. */
export function resetView() {
  const d = app.volume?.defaultScene?.camera;
  let cam = defaultCamera();
  if (d) {
    try {
      cam = applyScene({ ...defaultState(), camera: cam }, { camera: d }).camera;
    } catch {
      // keep ours
    }
  }
  cam.distance = fitDistance(cam.distance, viewAspect());
  rows.fov.set(cam.fov_y_deg);
  app.state.camera = cam;
  changed({ camera: true, step: true });
}
