//! The scene: camera, lights, transfer functions, shading and quality, as one JSON shape for
//! the CLI, REST and WebSocket. `docs/scene.md` documents every field with an example.
//!
//! Every field has a default, so `{}` is a valid scene; unknown fields are refused. After
//! parsing, [`Scene::validate`] checks finite numbers and ranges and names the field that is
//! wrong; [`Scene::check_modalities`] checks transfer-function names against a volume.
//!
//! Conventions (docs/scene.md, "Frames and units"): world z up; azimuth from +x towards +y;
//! elevation towards +z; `distance` in bounding-sphere radii; the camera orbits the volume
//! centre moved by its pan `target` (in radii); point lights orbit the volume centre; a
//! directional light shines from its direction towards the centre; `fov_y_deg` 0 is
//! orthographic, with a view as high as the bounding sphere's diameter. Colours are linear.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::RenderError;
pub use super::clip::{Clip, ClipPlane, MAX_CLIP_PLANES};
pub use super::deferred::VisClassification;

/// The most lights a scene may hold (the size of the lights array in the frame uniform).
pub const MAX_LIGHTS: usize = 16;
/// The most control points of one transfer function.
pub const MAX_TF_POINTS: usize = 256;
/// Visibility layers the deferred renderer accepts (2^k − 1, k = 3..6).
pub const ALLOWED_LAYERS: [u32; 4] = [7, 15, 31, 63];

/// A whole scene. `Scene::default()` is what `{}` parses to.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Scene {
    pub camera: Camera,
    /// Light sources; absent = one white directional light, `[]` = no lights (ambient only).
    pub lights: Vec<Light>,
    /// Transfer functions keyed by modality name. Absent = a default for every modality;
    /// present = the modalities it does not name are invisible.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub transfer_functions: Option<BTreeMap<String, TransferFunction>>,
    /// Ambient term: the unshaded composite, scaled by this, is added to the lights.
    pub ambient: f32,
    /// Linear RGB behind the volume.
    pub background: [f32; 3],
    pub shading: Shading,
    pub quality: Quality,
    /// The crop box and clip planes (`render::clip`); left out of the JSON when it clips
    /// nothing.
    #[serde(skip_serializing_if = "Clip::is_none")]
    pub clip: Clip,
}

impl Default for Scene {
    fn default() -> Self {
        Scene {
            camera: Camera::default(),
            lights: vec![Light::default()],
            transfer_functions: None,
            ambient: 0.15,
            background: [0.0, 0.0, 0.0],
            shading: Shading::default(),
            quality: Quality::default(),
            clip: Clip::default(),
        }
    }
}

/// The most a pan target may be from the volume centre, in bounding-sphere radii.
pub const MAX_TARGET_RADII: f32 = 10.0;

/// The camera orbits its target: the volume centre moved by `target` (the pan).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Camera {
    /// Degrees from +x towards +y.
    pub azimuth_deg: f32,
    /// Degrees towards +z, in [−90, 90].
    pub elevation_deg: f32,
    /// Distance from the centre in bounding-sphere radii, in (0, 1000].
    pub distance: f32,
    /// Vertical field of view in degrees, in [0, 160]; 0 = orthographic.
    pub fov_y_deg: f32,
    /// The pan: the point the camera orbits and looks at, as an offset from the volume
    /// centre in world axes, in bounding-sphere radii; each component finite, its length at
    /// most [`MAX_TARGET_RADII`]. `[0, 0, 0]` (the default) looks at the centre.
    pub target: [f32; 3],
}

impl Default for Camera {
    fn default() -> Self {
        // 4 radii at 30° frames the whole bounding sphere (asin(1/4) = 14.5° < 15°).
        Camera { azimuth_deg: 30.0, elevation_deg: 20.0, distance: 4.0, fov_y_deg: 30.0, target: [0.0; 3] }
    }
}

/// Directional or point light.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum LightKind {
    /// Parallel light shining from (azimuth, elevation) towards the centre.
    #[default]
    Directional,
    /// Point light at (azimuth, elevation, distance) around the centre.
    Point,
}

/// One light. `distance` is used by point lights only.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Light {
    #[serde(rename = "type")]
    pub kind: LightKind,
    pub azimuth_deg: f32,
    pub elevation_deg: f32,
    /// Point lights: distance from the centre in bounding-sphere radii, in (0, 1000].
    pub distance: f32,
    /// Linear RGB, each in [0, 1].
    pub color: [f32; 3],
    /// In [0, 1000]. For point lights this is the intensity at the volume centre; it falls off
    /// with the inverse square of the distance to the light.
    pub intensity: f32,
}

impl Default for Light {
    fn default() -> Self {
        Light {
            kind: LightKind::Directional,
            azimuth_deg: -40.0,
            elevation_deg: 50.0,
            distance: 3.0,
            color: [1.0, 1.0, 1.0],
            intensity: 1.0,
        }
    }
}

/// A piecewise-linear RGBA transfer function over normalized intensity [0, 1].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TransferFunction {
    /// `[value, r, g, b, alpha]`, values non-decreasing in [0, 1]; colours linear in [0, 1];
    /// alpha = opacity of one step of one reference voxel, in [0, 1]. Outside the first and
    /// last value the end points' RGBA hold.
    pub points: Vec<[f32; 5]>,
}

impl TransferFunction {
    /// Evaluates the function at `v` (piecewise linear; a repeated value makes a step, the
    /// later point winning at the step itself).
    pub fn eval(&self, v: f32) -> [f32; 4] {
        let p = &self.points;
        let Some(first) = p.first() else { return [0.0; 4] };
        let rgba = |q: &[f32; 5]| [q[1], q[2], q[3], q[4]];
        if v < first[0] {
            return rgba(first);
        }
        let last = p[p.len() - 1];
        if v >= last[0] {
            return rgba(&last);
        }
        // The segment [a, b] with a.v <= v < b.v.
        let mut i = 0;
        while i + 1 < p.len() && p[i + 1][0] <= v {
            i += 1;
        }
        let (a, b) = (p[i], p[i + 1]);
        let w = (v - a[0]) / (b[0] - a[0]);
        std::array::from_fn(|c| a[c + 1] + w * (b[c + 1] - a[c + 1]))
    }

    /// The default transfer function of the `index`-th modality: invisible below 0.25, then
    /// a ramp to alpha 0.05 at 1.0, in a colour of a small palette (ivory, orange, blue,
    /// green, yellow, violet). Label modalities get none by default.
    pub fn default_for(index: usize) -> TransferFunction {
        const PALETTE: [[f32; 3]; 6] = [
            [0.95, 0.90, 0.80],
            [0.90, 0.35, 0.20],
            [0.25, 0.55, 0.95],
            [0.30, 0.85, 0.35],
            [0.85, 0.75, 0.20],
            [0.75, 0.35, 0.85],
        ];
        let [r, g, b] = PALETTE[index % PALETTE.len()];
        TransferFunction { points: vec![[0.0, r, g, b, 0.0], [0.25, r, g, b, 0.0], [1.0, r, g, b, 0.05]] }
    }
}

/// Shading model (paper §3.1): Henyey–Greenstein phase blended with gradient shading.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Shading {
    /// Henyey–Greenstein anisotropy in [−0.99, 0.99]; 0 = isotropic, > 0 forward scattering.
    pub phase_g: f32,
    /// Largest weight of gradient (surface-like) shading in [0, 1]; the weight grows with the
    /// relative gradient magnitude of the fused opacity. 0 = pure phase function.
    pub gradient_shading: f32,
}

impl Default for Shading {
    fn default() -> Self {
        Shading { phase_g: 0.0, gradient_shading: 0.5 }
    }
}

/// How light entry points are found by the deferred renderer (docs/deferred.md, stage 3).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum EntryPoints {
    /// Light rays start where they enter the volume and only attenuate up to the visible band.
    #[default]
    Exact,
    /// Light rays start at the nearest visible depth (the paper's rule; leaks light).
    Paper,
}

/// How the deferred renderer's light passes classify their samples (docs/deferred.md, stage 4).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum LightClassification {
    /// Pre-classified: one hardware-filtered fetch of the fused RGBA volume per sample and one
    /// of the gradient volume per splat (both built on the GPU when the transfer functions change).
    #[default]
    Pre,
    /// Post-classified: 8 neighbouring IDs, trilinear intensities, then the transfer functions
    /// (and a 6-sample gradient per splat), as the reference renderer does.
    Post,
}

/// Quality settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Quality {
    /// Ray-marching step in reference voxels (finest spacing), in [0.05, 16].
    pub step_voxels: f32,
    /// Deferred renderer: visibility layers per pixel, one of 7, 15, 31, 63.
    pub layers: u32,
    /// Deferred renderer: `exact` (default) or `paper` light entry points.
    pub entry_points: EntryPoints,
    /// Deferred renderer: light image resolution ÷ camera resolution, in [0.25, 4].
    pub light_oversampling: f32,
    /// Deferred renderer: `pre` (default) or `post` classification of the light samples.
    pub light_classification: LightClassification,
    /// Deferred renderer: `post` (default) or `pre` classification of the visibility pass's
    /// samples (the service's interactive frames take `pre`, the still the scene's).
    pub vis_classification: VisClassification,
}

/// `quality.light_oversampling` by default: light texels 1.25 × finer than a camera pixel at
/// the volume centre. Its error against 2 (the earlier default) is within 0.0004 NAE on the
/// six placements of the deferred tests, with about 42 % of the light samples (docs/deferred.md).
pub const DEFAULT_LIGHT_OVERSAMPLING: f32 = 1.25;

impl Default for Quality {
    fn default() -> Self {
        Quality {
            step_voxels: 0.5,
            layers: 31,
            entry_points: EntryPoints::Exact,
            light_oversampling: DEFAULT_LIGHT_OVERSAMPLING,
            light_classification: LightClassification::Pre,
            vis_classification: VisClassification::Post,
        }
    }
}

fn scene_err(field: impl Into<String>, message: impl Into<String>) -> RenderError {
    RenderError::Scene { field: field.into(), message: message.into() }
}

fn check_range(field: &str, v: f32, lo: f32, hi: f32) -> Result<(), RenderError> {
    if !v.is_finite() {
        return Err(scene_err(field, format!("must be a finite number, got {v}")));
    }
    if v < lo || v > hi {
        return Err(scene_err(field, format!("{v} is out of range [{lo}, {hi}]")));
    }
    Ok(())
}

fn check_open_lo(field: &str, v: f32, lo: f32, hi: f32) -> Result<(), RenderError> {
    check_range(field, v, lo, hi)?;
    if v <= lo {
        return Err(scene_err(field, format!("{v} must be greater than {lo} (and at most {hi})")));
    }
    Ok(())
}

fn check_rgb(field: &str, c: &[f32; 3]) -> Result<(), RenderError> {
    for (i, v) in c.iter().enumerate() {
        check_range(&format!("{field}[{i}]"), *v, 0.0, 1.0)?;
    }
    Ok(())
}

/// `value` with the members of every object in key order.
fn sorted_by_key(value: &Value) -> Value {
    match value {
        Value::Object(m) => {
            let mut keys: Vec<&String> = m.keys().collect();
            keys.sort();
            Value::Object(keys.into_iter().map(|k| (k.clone(), sorted_by_key(&m[k]))).collect())
        }
        Value::Array(a) => Value::Array(a.iter().map(sorted_by_key).collect()),
        other => other.clone(),
    }
}

impl Scene {
    /// Parses and validates a scene from JSON text. Errors name the field.
    pub fn from_json_str(text: &str) -> Result<Scene, RenderError> {
        let de = &mut serde_json::Deserializer::from_str(text);
        let scene: Scene = serde_path_to_error::deserialize(de).map_err(path_error)?;
        scene.validate()?;
        Ok(scene)
    }

    /// Parses and validates a scene from a JSON value. Members are read in key order, so
    /// that of two bad fields the error always names the same one (the Python client mirrors
    /// this): `serde_json` keeps insertion order where a dependency turns on its
    /// `preserve_order` feature, as `zarrs` does.
    pub fn from_value(value: &Value) -> Result<Scene, RenderError> {
        let value = sorted_by_key(value);
        let scene: Scene = serde_path_to_error::deserialize(&value).map_err(path_error)?;
        scene.validate()?;
        Ok(scene)
    }

    /// The scene as a JSON value (every field present except an absent `transfer_functions`).
    pub fn to_value(&self) -> Value {
        serde_json::to_value(self).unwrap_or(Value::Null)
    }

    /// This scene with a JSON merge patch (RFC 7386) applied, validated.
    pub fn merged(&self, patch: &Value) -> Result<Scene, RenderError> {
        Scene::from_value(&merge(self.to_value(), patch.clone()))
    }

    /// Checks finite numbers and ranges; the error names the field.
    pub fn validate(&self) -> Result<(), RenderError> {
        let c = &self.camera;
        check_range("camera.azimuth_deg", c.azimuth_deg, -36000.0, 36000.0)?;
        check_range("camera.elevation_deg", c.elevation_deg, -90.0, 90.0)?;
        check_open_lo("camera.distance", c.distance, 0.0, 1000.0)?;
        check_range("camera.fov_y_deg", c.fov_y_deg, 0.0, 160.0)?;
        for (i, &t) in c.target.iter().enumerate() {
            if !t.is_finite() {
                return Err(scene_err(
                    format!("camera.target[{i}]"),
                    format!("must be a finite number, got {t}"),
                ));
            }
        }
        let len = c.target.iter().map(|t| t * t).sum::<f32>().sqrt();
        if len > MAX_TARGET_RADII {
            return Err(scene_err(
                "camera.target",
                format!("{len} radii from the volume centre, at most {MAX_TARGET_RADII}"),
            ));
        }
        if self.lights.len() > MAX_LIGHTS {
            return Err(scene_err("lights", format!("{} lights, at most {MAX_LIGHTS}", self.lights.len())));
        }
        for (i, l) in self.lights.iter().enumerate() {
            let f = |name: &str| format!("lights[{i}].{name}");
            check_range(&f("azimuth_deg"), l.azimuth_deg, -36000.0, 36000.0)?;
            check_range(&f("elevation_deg"), l.elevation_deg, -90.0, 90.0)?;
            check_open_lo(&f("distance"), l.distance, 0.0, 1000.0)?;
            check_rgb(&f("color"), &l.color)?;
            check_range(&f("intensity"), l.intensity, 0.0, 1000.0)?;
        }
        if let Some(tfs) = &self.transfer_functions {
            for (name, tf) in tfs {
                let f = format!("transfer_functions.{name}.points");
                if tf.points.is_empty() {
                    return Err(scene_err(&f, "needs at least one point [value, r, g, b, alpha]"));
                }
                if tf.points.len() > MAX_TF_POINTS {
                    return Err(scene_err(
                        &f,
                        format!("{} points, at most {MAX_TF_POINTS}", tf.points.len()),
                    ));
                }
                let mut prev = f32::NEG_INFINITY;
                for (j, p) in tf.points.iter().enumerate() {
                    for (k, v) in p.iter().enumerate() {
                        check_range(&format!("{f}[{j}][{k}]"), *v, 0.0, 1.0)?;
                    }
                    if p[0] < prev {
                        return Err(scene_err(
                            format!("{f}[{j}][0]"),
                            format!("values must not decrease: {} after {prev}", p[0]),
                        ));
                    }
                    prev = p[0];
                }
            }
        }
        check_range("ambient", self.ambient, 0.0, 10.0)?;
        check_rgb("background", &self.background)?;
        check_range("shading.phase_g", self.shading.phase_g, -0.99, 0.99)?;
        check_range("shading.gradient_shading", self.shading.gradient_shading, 0.0, 1.0)?;
        let q = &self.quality;
        check_range("quality.step_voxels", q.step_voxels, 0.05, 16.0)?;
        if !ALLOWED_LAYERS.contains(&q.layers) {
            return Err(scene_err(
                "quality.layers",
                format!("{} is not one of {ALLOWED_LAYERS:?}", q.layers),
            ));
        }
        check_range("quality.light_oversampling", q.light_oversampling, 0.25, 4.0)?;
        self.clip.validate()
    }

    /// Checks that every transfer function names a modality of the volume.
    pub fn check_modalities(&self, modalities: &[String]) -> Result<(), RenderError> {
        if let Some(tfs) = &self.transfer_functions {
            for name in tfs.keys() {
                if !modalities.iter().any(|m| m == name) {
                    return Err(scene_err(
                        format!("transfer_functions.{name}"),
                        format!("unknown modality `{name}`; the volume has {modalities:?}"),
                    ));
                }
            }
        }
        Ok(())
    }

    /// The transfer function of each modality (in the volume's order): `None` = invisible.
    /// `labels[i]` marks label volumes, whose default is invisible (their values are class
    /// numbers, not intensities); a missing entry counts as `false`.
    pub fn resolve_transfer_functions(
        &self,
        modalities: &[String],
        labels: &[bool],
    ) -> Result<Vec<Option<TransferFunction>>, RenderError> {
        self.check_modalities(modalities)?;
        Ok(match &self.transfer_functions {
            None => (0..modalities.len())
                .map(|i| (!labels.get(i).copied().unwrap_or(false)).then(|| TransferFunction::default_for(i)))
                .collect(),
            Some(tfs) => modalities.iter().map(|m| tfs.get(m).cloned()).collect(),
        })
    }
}

fn path_error(e: serde_path_to_error::Error<serde_json::Error>) -> RenderError {
    let path = e.path().to_string();
    let field = if path == "." { String::new() } else { path };
    RenderError::Scene { field, message: e.into_inner().to_string() }
}

/// JSON merge patch (RFC 7386): objects merge key by key, `null` removes a key, anything
/// else (arrays included) replaces. Used for partial scene updates.
pub fn merge(base: Value, patch: Value) -> Value {
    match patch {
        Value::Object(p) => {
            let mut b = match base {
                Value::Object(b) => b,
                _ => serde_json::Map::new(),
            };
            for (k, v) in p {
                if v.is_null() {
                    b.remove(&k);
                } else {
                    let old = b.remove(&k).unwrap_or(Value::Null);
                    b.insert(k, merge(old, v));
                }
            }
            Value::Object(b)
        }
        other => other,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn of_two_bad_fields_a_merged_scene_names_the_first_by_key() {
        // `shading` comes before `ambient` in the scene's own order (and so in a merged value
        // where maps keep insertion order); the error names `ambient` either way.
        for patch in [
            json!({"shading": {"phase_g": "x"}, "ambient": "y"}),
            json!({"lights": [{"type": "point", "intensity": "x", "color": "red"}]}),
        ] {
            let e = Scene::default().merged(&patch).unwrap_err();
            let RenderError::Scene { field, .. } = &e else { panic!("{e}") };
            assert!(field == "ambient" || field == "lights[0].color", "{patch}: {e}");
        }
    }

    #[test]
    fn empty_object_is_default_scene() {
        let s = Scene::from_json_str("{}").unwrap();
        assert_eq!(s, Scene::default());
        assert_eq!(s.lights.len(), 1);
    }

    #[test]
    fn issue_example_parses() {
        let text = r#"{"camera": {"azimuth_deg": 30, "elevation_deg": 20, "distance": 2.5, "fov_y_deg": 30},
         "lights": [{"type": "directional", "azimuth_deg": -40, "elevation_deg": 50,
                     "color": [1, 1, 1], "intensity": 1.0},
                    {"type": "point", "azimuth_deg": 120, "elevation_deg": 10, "distance": 3.0,
                     "color": [1.0, 0.8, 0.6], "intensity": 2.0}],
         "transfer_functions": {"T1": {"points": [[0.0, 0, 0, 0, 0], [0.4, 0.9, 0.8, 0.7, 0.02], [1.0, 1, 1, 1, 0.6]]}},
         "ambient": 0.15, "background": [0, 0, 0],
         "shading": {"phase_g": 0.3, "gradient_shading": 0.6},
         "quality": {"step_voxels": 0.5}}"#;
        let s = Scene::from_json_str(text).unwrap();
        assert_eq!(s.lights.len(), 2);
        assert_eq!(s.lights[1].kind, LightKind::Point);
        assert_eq!(s.quality.layers, 31);
        assert_eq!(s.quality.entry_points, EntryPoints::Exact);
        assert_eq!(s.quality.light_classification, LightClassification::Pre);
        let post = Scene::from_json_str(r#"{"quality": {"light_classification": "post"}}"#).unwrap();
        assert_eq!(post.quality.light_classification, LightClassification::Post);
        assert_eq!(s.quality.vis_classification, VisClassification::Post);
        let pre = Scene::from_json_str(r#"{"quality": {"vis_classification": "pre"}}"#).unwrap();
        assert_eq!(pre.quality.vis_classification, VisClassification::Pre);
        let tfs = s.resolve_transfer_functions(&["T1".into(), "T2".into()], &[]).unwrap();
        assert!(tfs[0].is_some() && tfs[1].is_none());
        let d =
            Scene::default().resolve_transfer_functions(&["T1".into(), "L".into()], &[false, true]).unwrap();
        assert!(d[0].is_some() && d[1].is_none());
        assert!(tfs[0].is_some() && tfs[1].is_none());
    }

    fn err(text: &str) -> String {
        match Scene::from_json_str(text) {
            Ok(_) => panic!("accepted {text}"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn bad_scenes_name_the_field() {
        assert!(err(r#"{"camera": {"zoom": 2}}"#).contains("zoom"));
        assert!(err(r#"{"camera": {"fov_y_deg": 200}}"#).contains("camera.fov_y_deg"));
        assert!(err(r#"{"camera": {"distance": 0}}"#).contains("camera.distance"));
        assert!(err(r#"{"camera": {"distance": 1e999}}"#).contains("camera"));
        assert!(err(r#"{"camera": {"target": [11, 0, 0]}}"#).contains("camera.target"));
        assert!(err(r#"{"camera": {"target": [0, 1]}}"#).contains("camera"));
        assert!(err(r#"{"camera": {"target": [0, 1e999, 0]}}"#).contains("camera"));
        assert!(err(r#"{"camera": {"target": "centre"}}"#).contains("camera"));
        assert!(err(r#"{"lights": [{"type": "spot"}]}"#).contains("lights[0]"));
        assert!(err(r#"{"lights": [{"intensity": -1}]}"#).contains("lights[0].intensity"));
        assert!(err(r#"{"lights": [{"color": [1, 2, 0]}]}"#).contains("lights[0].color[1]"));
        assert!(err(r#"{"quality": {"layers": 30}}"#).contains("quality.layers"));
        assert!(
            err(r#"{"quality": {"light_classification": "both"}}"#).contains("quality.light_classification")
        );
        assert!(err(r#"{"quality": {"vis_classification": 1}}"#).contains("quality.vis_classification"));
        assert!(err(r#"{"quality": {"step_voxels": 0}}"#).contains("quality.step_voxels"));
        assert!(err(r#"{"quality": {"entry_points": "fast"}}"#).contains("quality.entry_points"));
        assert!(err(r#"{"shading": {"phase_g": 1}}"#).contains("shading.phase_g"));
        assert!(
            err(r#"{"transfer_functions": {"A": {"points": []}}}"#).contains("transfer_functions.A.points")
        );
        assert!(
            err(r#"{"transfer_functions": {"A": {"points": [[0.5,0,0,0,0],[0.2,0,0,0,0]]}}}"#)
                .contains("transfer_functions.A.points[1][0]")
        );
        assert!(
            err(r#"{"transfer_functions": {"A": {"points": [[0.5,0,0,0,2]]}}}"#).contains("points[0][4]")
        );
        assert!(err(r#"{"ambient": "x"}"#).contains("ambient"));
        assert!(err("[1, 2]").contains("scene"));
        assert!(err("{").contains("scene"));
    }

    #[test]
    fn nan_is_refused_when_built_in_code() {
        let mut s = Scene::default();
        s.camera.azimuth_deg = f32::NAN;
        let e = s.validate().unwrap_err().to_string();
        assert!(e.contains("camera.azimuth_deg") && e.contains("finite"), "{e}");
        let mut s = Scene::default();
        s.camera.target[2] = f32::INFINITY;
        let e = s.validate().unwrap_err().to_string();
        assert!(e.contains("camera.target[2]") && e.contains("finite"), "{e}");
    }

    #[test]
    fn camera_target_is_a_pan_in_radii() {
        let s = Scene::from_json_str(r#"{"camera": {"target": [0.5, -0.25, 1]}}"#).unwrap();
        assert_eq!(s.camera.target, [0.5, -0.25, 1.0]);
        assert_eq!(Scene::default().camera.target, [0.0; 3]);
        // Round trip through JSON and a merge patch that pans only.
        let back = Scene::from_value(&s.to_value()).unwrap();
        assert_eq!(back, s);
        let panned = Scene::default().merged(&json!({"camera": {"target": [0, 0, 2]}})).unwrap();
        assert_eq!(panned.camera.target, [0.0, 0.0, 2.0]);
        assert_eq!(panned.camera.distance, Scene::default().camera.distance);
        // The bound is on the length, inclusive.
        assert!(Scene::from_json_str(r#"{"camera": {"target": [6, 8, 0]}}"#).is_ok());
        assert!(Scene::from_json_str(r#"{"camera": {"target": [6, 8, 0.1]}}"#).is_err());
    }

    #[test]
    fn unknown_modality_is_refused() {
        let s =
            Scene::from_json_str(r#"{"transfer_functions": {"PET": {"points": [[0,1,1,1,0.1]]}}}"#).unwrap();
        let e = s.check_modalities(&["T1".into()]).unwrap_err().to_string();
        assert!(e.contains("PET") && e.contains("T1"), "{e}");
    }

    #[test]
    fn merge_patch_semantics() {
        let base = json!({"a": 1, "b": {"c": 2, "d": 3}, "e": [1, 2]});
        let patch = json!({"a": null, "b": {"c": 5}, "e": [9], "f": true});
        assert_eq!(merge(base, patch), json!({"b": {"c": 5, "d": 3}, "e": [9], "f": true}));
        assert_eq!(merge(json!({"a": 1}), json!(7)), json!(7));
        let s = Scene::default().merged(&json!({"camera": {"azimuth_deg": 90}})).unwrap();
        assert_eq!(s.camera.azimuth_deg, 90.0);
        assert_eq!(s.camera.distance, Scene::default().camera.distance);
        assert!(Scene::default().merged(&json!({"camera": {"distance": -1}})).is_err());
    }

    #[test]
    fn tf_eval_is_piecewise_linear_with_steps() {
        let tf = TransferFunction {
            points: vec![[0.2, 0.0, 0.0, 0.0, 0.0], [0.6, 1.0, 0.5, 0.0, 0.4], [0.6, 0.0, 0.0, 1.0, 1.0]],
        };
        assert_eq!(tf.eval(0.0), [0.0; 4]);
        let m = tf.eval(0.4);
        assert!((m[0] - 0.5).abs() < 1e-6 && (m[3] - 0.2).abs() < 1e-6);
        assert_eq!(tf.eval(0.6), [0.0, 0.0, 1.0, 1.0]);
        assert_eq!(tf.eval(0.9), [0.0, 0.0, 1.0, 1.0]);
    }

    /// The example of docs/scene.md is a valid scene.
    #[test]
    fn docs_example_parses() {
        let doc = include_str!("../../../docs/scene.md");
        let start = doc.find("```json\n").expect("a json block") + 8;
        let end = start + doc[start..].find("```").unwrap();
        let s = Scene::from_json_str(&doc[start..end]).unwrap();
        assert_eq!(s.lights.len(), 2);
        assert_eq!(s, Scene::from_json_str(include_str!("../../../docs/scene.json")).unwrap());
        s.check_modalities(&["CT".into(), "MRI".into(), "vessels".into(), "labels".into()]).unwrap();
    }

    #[test]
    fn round_trip_through_json() {
        let s = Scene::from_json_str(r#"{"lights": [], "quality": {"entry_points": "paper", "layers": 15}}"#)
            .unwrap();
        let back = Scene::from_value(&s.to_value()).unwrap();
        assert_eq!(s, back);
        assert!(back.lights.is_empty());
    }
}
