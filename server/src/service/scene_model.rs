//! The service's scene vocabulary: the renderer's `Scene` (`crate::render::scene`,
//! `docs/scene.md`), with the default scene a session starts with. Every backend uses it —
//! the GPU renderer and the CPU test backend alike — so a test double accepts exactly the
//! scenes production accepts.

use serde_json::Value;

use super::backend::{SceneError, SceneModel};
use super::volumes::{SourceKind, VolumeMeta};
use crate::render::scene::TransferFunction;
use crate::render::{RenderError, Scene};

/// The renderer's scene (`crate::render::Scene`, `docs/scene.md`) as the service's scene
/// vocabulary. The default scene names a transfer function for every modality, so that
/// viewers see (and edit) what is drawn.
pub struct RenderSceneModel;

/// The built-in demo's curated scene (`docs/demo-scene.json`): a translucent skull, the
/// vessel tree in red, the MRI-only lesion (from the label volume) in yellow, the ventricles
/// faintly blue, one warm-white key light (one light pass: lavapipe stays interactive), so that a first look at the
/// phantom shows its inner structures and their shadows rather than an opaque shell.
pub const DEMO_SCENE_JSON: &str = include_str!("../../../docs/demo-scene.json");

/// [`DEMO_SCENE_JSON`] for `volume` when it is the built-in phantom (its four modalities by
/// name), else None.
pub fn demo_scene(volume: &VolumeMeta) -> Option<Value> {
    let names: Vec<&str> = volume.modalities.iter().map(|m| m.name.as_str()).collect();
    if volume.source != SourceKind::Demo || names != ["CT", "MRI", "vessels", "labels"] {
        return None;
    }
    let scene = Scene::from_json_str(DEMO_SCENE_JSON).ok()?;
    Some(scene.to_value())
}

impl SceneModel for RenderSceneModel {
    fn default_scene(&self, volume: &VolumeMeta) -> Value {
        if let Some(scene) = demo_scene(volume) {
            return scene;
        }
        let names: Vec<String> = volume.modalities.iter().map(|m| m.name.clone()).collect();
        let labels: Vec<bool> = volume.modalities.iter().map(|m| m.labels).collect();
        let mut s = Scene::default();
        if let Ok(tfs) = s.resolve_transfer_functions(&names, &labels) {
            // Name every modality; the renderer's invisible defaults (label volumes) become
            // explicit zero-opacity functions, so an editor can turn them on.
            let tfs = names.iter().cloned().zip(tfs).enumerate().map(|(i, (n, tf))| {
                let tf = tf.unwrap_or_else(|| {
                    let mut t = TransferFunction::default_for(i);
                    t.points.iter_mut().for_each(|p| p[4] = 0.0);
                    t
                });
                (n, tf)
            });
            s.transfer_functions = Some(tfs.collect());
        }
        s.to_value()
    }

    fn validate(&self, value: &Value, volume: &VolumeMeta) -> Result<Value, SceneError> {
        let to_scene_error = |e: RenderError| match e {
            RenderError::Scene { field, message } if field.is_empty() => SceneError::new("scene", message),
            RenderError::Scene { field, message } => SceneError::new(field, message),
            other => SceneError::new("scene", other.to_string()),
        };
        let s = Scene::from_value(value).map_err(to_scene_error)?;
        let names: Vec<String> = volume.modalities.iter().map(|m| m.name.clone()).collect();
        s.check_modalities(&names).map_err(to_scene_error)?;
        Ok(s.to_value())
    }
}
