//! Checking what clients ask for, for REST and WebSocket alike: frame sizes, algorithms,
//! scenes (a patch merged onto a base, validated), frame costs, slice axes and positions.
//!
//! The JSON bodies of `POST /api/render` and `POST /api/slice` are parsed into typed
//! requests: each envelope is a `deny_unknown_fields` struct whose fields check their own
//! JSON value with the same checks (and the same words) as the WebSocket messages, so an error
//! names its field: `{"code": "invalid", "message": "width: 0 is not a positive integer"}`.
//! Fields are optional in the struct (`null` is the same as absent) and required ones are
//! checked after parsing, in the order the handlers need them. The scene stays a JSON value:
//! it is a patch merged onto the volume's default scene, then validated as a whole.

use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::http::StatusCode;
use serde::Deserialize;
use serde::de::{DeserializeOwned, Deserializer, Error as _};
use serde_json::Value;

use super::AppState;
use super::backend::SceneModel;
use super::encode::Format;
use super::error::{ApiError, ApiResult};
use super::volumes::VolumeMeta;
use crate::render::slice::Axis;

/// Parses a JSON body (already limited in size by `DefaultBodyLimit`).
pub fn parse_json(body: Result<Bytes, BytesRejection>, limit: usize) -> ApiResult<Value> {
    let body = body.map_err(|r| {
        if r.status() == StatusCode::PAYLOAD_TOO_LARGE {
            ApiError::PayloadTooLarge { limit }
        } else {
            ApiError::BadRequest(format!("reading the body: {}", r.body_text()))
        }
    })?;
    serde_json::from_slice(&body).map_err(|e| ApiError::BadRequest(format!("malformed JSON: {e}")))
}

/// A JSON object body parsed into `T`; errors name the field (`ApiError::Invalid`).
pub fn parse_body<T: DeserializeOwned>(body: Result<Bytes, BytesRejection>, limit: usize) -> ApiResult<T> {
    let value = parse_json(body, limit)?;
    if !value.is_object() {
        return Err(ApiError::BadRequest("the body must be a JSON object".into()));
    }
    serde_path_to_error::deserialize(value).map_err(|e| {
        let field = e.path().to_string();
        let message = e.into_inner().to_string();
        if field == "." {
            ApiError::BadRequest(message)
        } else if message.starts_with("unknown field `") {
            // serde's message lists every known field; the field's name is enough.
            ApiError::invalid(field, "unknown field")
        } else {
            ApiError::invalid(field, message)
        }
    })
}

/// The body of `POST /api/render` (`docs/api.md`).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RenderRequest {
    pub volume: Option<VolumeId>,
    /// A partial scene merged onto the volume's default scene.
    pub scene: Option<Value>,
    pub algorithm: Option<String>,
    pub width: Option<Edge>,
    pub height: Option<Edge>,
    pub format: Option<ImageFormat>,
    pub quality: Option<Quality>,
}

/// The body of `POST /api/slice` (`docs/api.md`).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SliceBody {
    pub volume: Option<VolumeId>,
    pub axis: Option<AxisName>,
    pub position: Option<Fraction>,
    pub width: Option<Edge>,
    pub height: Option<Edge>,
    /// A partial scene merged onto the volume's default scene (its transfer functions colour
    /// the slice).
    pub scene: Option<Value>,
}

/// The `volume` field, required: the volume's id.
pub fn volume_id(v: Option<VolumeId>) -> ApiResult<String> {
    v.map(|v| v.0).ok_or_else(|| ApiError::invalid("volume", VolumeId::EXPECTED))
}

/// `width` and `height`, required, at most `max_edge` each.
pub fn frame_edges(width: Option<Edge>, height: Option<Edge>, max_edge: u32) -> ApiResult<(u32, u32)> {
    let w = width.ok_or_else(|| ApiError::invalid("width", "missing"))?.0;
    let h = height.ok_or_else(|| ApiError::invalid("height", "missing"))?.0;
    if w > max_edge as u64 || h > max_edge as u64 {
        return Err(ApiError::FrameTooLarge { width: w, height: h, max_edge });
    }
    Ok((w as u32, h as u32))
}

/// One frame edge, `field`: a positive integer.
pub fn positive_int(v: &Value, field: &str) -> ApiResult<u64> {
    match v {
        Value::Number(n) => match n.as_u64() {
            Some(x) if x >= 1 => Ok(x),
            _ => Err(ApiError::invalid(field, format!("{n} is not a positive integer"))),
        },
        Value::Null => Err(ApiError::invalid(field, "missing")),
        _ => Err(ApiError::invalid(field, "must be a positive integer")),
    }
}

pub const AXIS_MISSING: &str = "missing (axial, coronal or sagittal)";
pub const FRACTION_MISSING: &str = "missing (a fraction 0..1 of the world box)";

/// A slice axis: `"axial"`, `"coronal"` or `"sagittal"`.
pub fn axis(v: Option<&Value>) -> ApiResult<Axis> {
    match v {
        Some(Value::String(s)) => Axis::parse(s).ok_or_else(|| {
            let s: String = s.chars().take(32).collect();
            ApiError::invalid("axis", format!("`{s}` is not axial, coronal or sagittal"))
        }),
        None | Some(Value::Null) => Err(ApiError::invalid("axis", AXIS_MISSING)),
        Some(_) => Err(ApiError::invalid("axis", "must be \"axial\", \"coronal\" or \"sagittal\"")),
    }
}

/// A fraction of the world box: a finite number in [0, 1].
pub fn fraction(v: Option<&Value>, field: &str) -> ApiResult<f64> {
    match v {
        None | Some(Value::Null) => Err(ApiError::invalid(field, FRACTION_MISSING)),
        Some(Value::Number(n)) => match n.as_f64() {
            Some(f) if f.is_finite() && (0.0..=1.0).contains(&f) => Ok(f),
            _ => Err(ApiError::invalid(field, format!("{n} is not in [0, 1] (a fraction of the world box)"))),
        },
        Some(other) => Err(ApiError::invalid(field, format!("{other} is not a number in [0, 1]"))),
    }
}

/// A frame size from two JSON values: integers in 1..=max_edge.
pub fn frame_size(w: &Value, h: &Value, max_edge: u32) -> ApiResult<(u32, u32)> {
    let (w, h) = (positive_int(w, "width")?, positive_int(h, "height")?);
    if w > max_edge as u64 || h > max_edge as u64 {
        return Err(ApiError::FrameTooLarge { width: w, height: h, max_edge });
    }
    Ok((w as u32, h as u32))
}

/// `base` (or the volume's default scene) with `patch` merged in, validated.
pub fn prepare_scene(
    model: &dyn SceneModel,
    meta: &VolumeMeta,
    base: Option<&Value>,
    patch: Option<&Value>,
) -> ApiResult<Value> {
    let base = match base {
        Some(b) => b.clone(),
        None => model.default_scene(meta),
    };
    let merged = match patch {
        Some(p) if !p.is_null() => {
            if !p.is_object() {
                return Err(ApiError::invalid("scene", "must be an object"));
            }
            model.merge(&base, p)
        }
        _ => base,
    };
    model.validate(&merged, meta).map_err(|e| {
        let field = if e.field == "scene" { e.field } else { format!("scene.{}", e.field) };
        ApiError::invalid(field, e.message)
    })
}

/// Refuses a frame over the server's cost budget ([`super::frame_cost`]).
pub fn check_frame_cost(
    state: &AppState,
    scene: &Value,
    meta: &VolumeMeta,
    width: u32,
    height: u32,
    algorithm: &str,
) -> ApiResult<()> {
    let input = super::frame_cost::input_from_scene(scene, meta.dims, width, height, algorithm);
    super::frame_cost::check(&input, state.config.max_frame_cost)
}

/// An algorithm name: given and known, or the backend's default.
pub fn algorithm(state: &AppState, v: Option<&Value>) -> ApiResult<String> {
    let info = state.render.info();
    match v {
        None | Some(Value::Null) => Ok(info.default_algorithm.clone()),
        Some(Value::String(s)) if info.algorithms.iter().any(|a| a == s) => Ok(s.clone()),
        Some(other) => Err(ApiError::invalid(
            "algorithm",
            format!("{other} is not one of {}", info.algorithms.join(", ")),
        )),
    }
}

/// Deserializes a field through `check` of its JSON value; the message of the check's error
/// becomes the field's (the path names the field).
fn checked<'de, D: Deserializer<'de>, T>(
    d: D,
    check: impl FnOnce(&Value) -> ApiResult<T>,
) -> Result<T, D::Error> {
    let v = Value::deserialize(d)?;
    check(&v).map_err(|e| match e {
        ApiError::Invalid { message, .. } => D::Error::custom(message),
        other => D::Error::custom(other),
    })
}

/// A volume id: a string (whether such a volume exists is the registry's to say).
#[derive(Debug)]
pub struct VolumeId(pub String);

impl VolumeId {
    const EXPECTED: &str = "missing (a volume id string)";
}

impl<'de> Deserialize<'de> for VolumeId {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        checked(d, |v| match v {
            Value::String(s) => Ok(VolumeId(s.clone())),
            _ => Err(ApiError::invalid("volume", VolumeId::EXPECTED)),
        })
    }
}

/// A frame edge in pixels: a positive integer (the server's limit is checked with both
/// edges, by [`frame_edges`]).
#[derive(Debug)]
pub struct Edge(pub u64);

impl<'de> Deserialize<'de> for Edge {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        checked(d, |v| positive_int(v, "edge").map(Edge))
    }
}

/// `"png"`, `"jpeg"` or `"jpg"`.
#[derive(Debug)]
pub struct ImageFormat(pub Format);

impl<'de> Deserialize<'de> for ImageFormat {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        checked(d, |v| match v {
            Value::String(s) if s == "png" => Ok(ImageFormat(Format::Png)),
            Value::String(s) if s == "jpeg" || s == "jpg" => Ok(ImageFormat(Format::Jpeg)),
            other => Err(ApiError::invalid("format", format!("{other} is not \"png\" or \"jpeg\""))),
        })
    }
}

/// JPEG quality: an integer in 1..=100.
#[derive(Debug)]
pub struct Quality(pub u8);

impl<'de> Deserialize<'de> for Quality {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        checked(d, |v| match v.as_u64() {
            Some(q @ 1..=100) => Ok(Quality(q as u8)),
            _ => Err(ApiError::invalid("quality", format!("{v} is not an integer in 1..=100"))),
        })
    }
}

/// A slice axis: `"axial"`, `"coronal"` or `"sagittal"`.
#[derive(Debug)]
pub struct AxisName(pub Axis);

impl<'de> Deserialize<'de> for AxisName {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        checked(d, |v| axis(Some(v)).map(AxisName))
    }
}

/// A fraction of the world box: a finite number in [0, 1].
#[derive(Debug)]
pub struct Fraction(pub f64);

impl<'de> Deserialize<'de> for Fraction {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        checked(d, |v| fraction(Some(v), "position").map(Fraction))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn render(v: Value) -> ApiResult<RenderRequest> {
        parse_body(Ok(Bytes::from(v.to_string())), 1 << 20)
    }

    fn field_of(r: ApiResult<RenderRequest>) -> (String, String) {
        match r {
            Err(ApiError::Invalid { field, message }) => (field, message),
            other => panic!("not an invalid field: {other:?}"),
        }
    }

    #[test]
    fn service_request_render_body_is_typed_and_errors_name_the_field() {
        let ok = render(json!({"volume": "demo", "width": 8, "height": 4, "format": "jpg", "quality": 70,
                               "algorithm": "reference", "scene": {"camera": {"fov_y_deg": 25}}}))
        .unwrap();
        assert_eq!(volume_id(ok.volume).unwrap(), "demo");
        assert_eq!(frame_edges(ok.width, ok.height, 64).unwrap(), (8, 4));
        assert_eq!((ok.format.unwrap().0, ok.quality.unwrap().0), (Format::Jpeg, 70));
        assert_eq!(ok.scene.unwrap()["camera"]["fov_y_deg"], 25);
        // `null` is absent.
        let nulls = render(json!({"volume": null, "width": 8, "height": null, "format": null})).unwrap();
        assert!(nulls.volume.is_none() && nulls.height.is_none() && nulls.format.is_none());
        assert_eq!(frame_edges(nulls.width, nulls.height, 64).unwrap_err().to_string(), "height: missing");
        for (body, field, message) in [
            (json!({"colour": "red"}), "colour", "unknown field"),
            (json!({"width": 0}), "width", "0 is not a positive integer"),
            (json!({"width": 12.5}), "width", "12.5 is not a positive integer"),
            (json!({"height": "8"}), "height", "must be a positive integer"),
            (json!({"format": "gif"}), "format", "\"gif\" is not \"png\" or \"jpeg\""),
            (json!({"quality": 101}), "quality", "101 is not an integer in 1..=100"),
            (json!({"volume": 7}), "volume", "missing (a volume id string)"),
        ] {
            assert_eq!(field_of(render(body.clone())), (field.into(), message.into()), "{body}");
        }
        assert_eq!(
            volume_id(render(json!({"width": 8})).unwrap().volume).unwrap_err().to_string(),
            "volume: missing (a volume id string)"
        );
        let big = render(json!({"width": 65, "height": 8})).unwrap();
        assert!(matches!(frame_edges(big.width, big.height, 64), Err(ApiError::FrameTooLarge { .. })));
        for raw in [&b"[]"[..], b"\"x\"", b"{"] {
            let r: ApiResult<RenderRequest> = parse_body(Ok(Bytes::from_static(raw)), 1 << 20);
            assert!(matches!(r, Err(ApiError::BadRequest(_))), "{r:?}");
        }
    }

    #[test]
    fn service_request_slice_body_checks_axis_and_position() {
        let slice = |v: Value| parse_body::<SliceBody>(Ok(Bytes::from(v.to_string())), 1 << 20);
        let ok = slice(json!({"volume": "v", "axis": "coronal", "position": 0.25, "width": 8, "height": 4}))
            .unwrap();
        assert_eq!((ok.axis.unwrap().0, ok.position.unwrap().0), (Axis::Coronal, 0.25));
        for (body, field) in [
            (json!({"axis": "oblique"}), "axis"),
            (json!({"axis": 3}), "axis"),
            (json!({"position": 1.5}), "position"),
            (json!({"position": "0.5"}), "position"),
            (json!({"algorithm": "reference"}), "algorithm"),
        ] {
            match slice(body.clone()) {
                Err(ApiError::Invalid { field: f, .. }) => assert_eq!(f, field, "{body}"),
                other => panic!("{body}: {other:?}"),
            }
        }
    }
}
