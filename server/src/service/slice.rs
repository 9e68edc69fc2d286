//! Slice views and probes (`docs/api.md`, `docs/protocol.md`): `POST /api/slice` (a PNG),
//! `GET /api/volumes/{id}/probe` (JSON), and the WebSocket `slice` and `probe` messages.
//!
//! Slices are cut on the CPU from the volume's resampled modalities (`render/slice.rs`), on
//! blocking threads, never on the render thread, so they do not wait behind 3D frames and need
//! no GPU. At most [`MAX_SLICES_AT_ONCE`] slices are computed at once across the server. A
//! WebSocket session keeps one pending slice per axis: a request that arrives while another
//! of the same axis waits replaces it (the newest wins, as with scene updates), so dragging a
//! crosshair yields few slices and the last one shows the last position.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use axum::Json;
use axum::body::Bytes;
use axum::extract::rejection::{BytesRejection, QueryRejection};
use axum::extract::ws::Message;
use axum::extract::{Path, Query, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde_json::{Map, Value, json};
use tokio::sync::{Semaphore, mpsc};

use super::AppState;
use super::auth::Principal;
use super::encode::{self, Format};
use super::error::{ApiError, ApiResult};
use super::request::{
    AXIS_MISSING, FRACTION_MISSING, SliceBody, axis, fraction, frame_edges, frame_size, parse_body,
    prepare_scene, volume_id,
};
use super::volumes::VolumeData;
use crate::render::Scene;
use crate::render::slice::{self, Axis};

/// Slices computed at once, server-wide (each uses every core through rayon).
pub const MAX_SLICES_AT_ONCE: usize = 2;

/// Longest `id` string a client may attach to a WebSocket slice or probe.
pub const MAX_ID_CHARS: usize = 64;

fn permits() -> &'static Semaphore {
    static PERMITS: std::sync::OnceLock<Semaphore> = std::sync::OnceLock::new();
    PERMITS.get_or_init(|| Semaphore::new(MAX_SLICES_AT_ONCE))
}

/// A checked slice request.
#[derive(Clone, Debug, PartialEq)]
pub struct SliceRequest {
    pub axis: Axis,
    /// Fraction 0..1 of the world box along the axis.
    pub position: f64,
    pub width: u32,
    pub height: u32,
}

/// Parses `axis`, `position`, `width` and `height` of a slice request.
pub fn parse_slice(req: &Map<String, Value>, max_edge: u32) -> ApiResult<SliceRequest> {
    let axis = axis(req.get("axis"))?;
    let position = fraction(req.get("position"), "position")?;
    let null = Value::Null;
    let (width, height) =
        frame_size(req.get("width").unwrap_or(&null), req.get("height").unwrap_or(&null), max_edge)?;
    Ok(SliceRequest { axis, position, width, height })
}

/// A probe point `[x, y, z]`: three fractions of the world box.
pub fn parse_point(v: Option<&Value>) -> ApiResult<[f64; 3]> {
    let a = match v {
        Some(Value::Array(a)) if a.len() == 3 => a,
        None | Some(Value::Null) => {
            return Err(ApiError::invalid("point", "missing ([x, y, z], fractions 0..1)"));
        }
        Some(_) => return Err(ApiError::invalid("point", "must be [x, y, z], three fractions 0..1")),
    };
    let mut p = [0.0; 3];
    for (i, (out, name)) in p.iter_mut().zip(["x", "y", "z"]).enumerate() {
        *out = fraction(a.get(i), &format!("point.{name}"))?;
    }
    Ok(p)
}

/// A client's `id` for a WebSocket request: a string of at most [`MAX_ID_CHARS`] characters
/// or an integer, echoed in the answer.
fn client_id(v: Option<&Value>) -> ApiResult<Value> {
    match v {
        None => Ok(Value::Null),
        Some(Value::Null) => Ok(Value::Null),
        Some(Value::String(s)) if s.chars().count() <= MAX_ID_CHARS => Ok(Value::String(s.clone())),
        Some(Value::Number(n)) if n.is_i64() || n.is_u64() => Ok(Value::Number(n.clone())),
        Some(_) => Err(ApiError::invalid(
            "id",
            format!("must be an integer or a string of at most {MAX_ID_CHARS} characters"),
        )),
    }
}

/// A rendered slice: the PNG and the header that describes it.
pub struct SliceImage {
    pub png: Vec<u8>,
    pub header: Value,
}

/// Renders and encodes a slice of `volume` with the transfer functions of `scene` (a scene
/// that passed validation). Blocking.
pub fn render_png(volume: &VolumeData, scene: &Value, req: &SliceRequest) -> ApiResult<SliceImage> {
    let t0 = Instant::now();
    let scene = Scene::from_value(scene).map_err(|e| ApiError::invalid("scene", e.to_string()))?;
    let rv = &volume.resampled;
    let names: Vec<String> = rv.channels.iter().map(|c| c.name.clone()).collect();
    let labels: Vec<bool> = rv.channels.iter().map(|c| c.labels).collect();
    let tfs = scene
        .resolve_transfer_functions(&names, &labels)
        .map_err(|e| ApiError::invalid("scene", e.to_string()))?;
    let img = slice::render_slice(rv, &tfs, req.axis, req.position, req.width, req.height);
    let render_time = t0.elapsed();
    let (png, encode_time) =
        encode::encode(&img, Format::Png, 0).map_err(|e| ApiError::Internal(e.to_string()))?;
    let n = rv.grid.dims[req.axis.normal()];
    let [left, right, top, bottom] = req.axis.edge_letters();
    let ms = |d: Duration| (d.as_secs_f64() * 1e6).round() / 1e3;
    let header = json!({
        "kind": "slice",
        "axis": req.axis.name(),
        "position": req.position,
        "index": ((req.position * n as f64).floor().max(0.0) as usize).min(n - 1),
        "count": n,
        "width": req.width,
        "height": req.height,
        "format": "png",
        "size_mm": slice::plane_size_mm(&rv.grid, req.axis),
        "edges": { "left": left, "right": right, "top": top, "bottom": bottom },
        "render_ms": ms(render_time),
        "encode_ms": ms(encode_time),
    });
    Ok(SliceImage { png, header })
}

/// Renders on a blocking thread, under the server-wide limit.
async fn render_blocking(
    volume: Arc<VolumeData>,
    scene: Arc<Value>,
    req: SliceRequest,
) -> ApiResult<SliceImage> {
    let _permit = permits().acquire().await.map_err(|e| ApiError::Internal(e.to_string()))?;
    tokio::task::spawn_blocking(move || render_png(&volume, &scene, &req))
        .await
        .map_err(|e| ApiError::Internal(format!("slice task failed: {e}")))?
}

/// The probe answer: every modality's value at box fractions `p`, with units and label names.
pub fn probe_json(volume: &VolumeData, p: [f64; 3]) -> Value {
    let rv = &volume.resampled;
    let values: Vec<Value> = slice::probe(rv, p)
        .into_iter()
        .zip(&volume.meta.modalities)
        .map(|(v, m)| {
            let name = v.label.and_then(|l| m.label_names.as_ref()?.get(&l).cloned());
            let mut o = serde_json::to_value(&v).unwrap_or(Value::Null);
            o["label_name"] = json!(name);
            o
        })
        .collect();
    json!({
        "volume": volume.meta.id,
        "point": p,
        "world": slice::world_of_fraction(&rv.grid, p),
        "voxel": slice::voxel_of_fraction(&rv.grid, p),
        "values": values,
    })
}

// --- REST ------------------------------------------------------------------------------------

/// `POST /api/slice`: `{volume, axis, position, width, height, scene}` in, PNG out.
pub async fn rest_slice(
    State(state): State<AppState>,
    who: Principal,
    body: Result<Bytes, BytesRejection>,
) -> ApiResult<Response> {
    let req: SliceBody = parse_body(body, state.config.max_body_bytes)?;
    let id = volume_id(req.volume)?;
    who.require_volume(&id)?;
    let axis = req.axis.ok_or_else(|| ApiError::invalid("axis", AXIS_MISSING))?.0;
    let position = req.position.ok_or_else(|| ApiError::invalid("position", FRACTION_MISSING))?.0;
    let (width, height) = frame_edges(req.width, req.height, state.config.max_frame_edge)?;
    let slice_req = SliceRequest { axis, position, width, height };
    let volume = state.registry.get(&id).await?;
    let scene = prepare_scene(&**state.render.scene_model(), &volume.meta, None, req.scene.as_ref())?;
    let out = render_blocking(volume, Arc::new(scene), slice_req).await?;
    let mut resp = (StatusCode::OK, out.png).into_response();
    let h = resp.headers_mut();
    h.insert(header::CONTENT_TYPE, HeaderValue::from_static("image/png"));
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
    if let Ok(v) = HeaderValue::from_str(&out.header.to_string()) {
        h.insert("x-mmvi-slice", v);
    }
    if let Some(ms) = out.header["render_ms"].as_f64()
        && let Ok(v) = HeaderValue::from_str(&format!("{ms:.3}"))
    {
        h.insert("x-mmvi-render-ms", v);
    }
    Ok(resp)
}

/// `GET /api/volumes/{id}/probe?x=..&y=..&z=..` (fractions 0..1 of the world box).
pub async fn rest_probe(
    State(state): State<AppState>,
    Path(id): Path<String>,
    query: Result<Query<std::collections::HashMap<String, String>>, QueryRejection>,
    who: Principal,
) -> ApiResult<Json<Value>> {
    who.require_volume(&id)?;
    let Query(query) = query.map_err(|r| ApiError::BadRequest(format!("query: {}", r.body_text())))?;
    for k in query.keys() {
        if !["x", "y", "z", "token"].contains(&k.as_str()) {
            let k: String = k.chars().take(32).collect();
            return Err(ApiError::invalid(k, "unknown query parameter (x, y, z)"));
        }
    }
    let mut p = [0.0; 3];
    for (out, name) in p.iter_mut().zip(["x", "y", "z"]) {
        let s = query
            .get(name)
            .ok_or_else(|| ApiError::invalid(name, "missing (a fraction 0..1 of the world box)"))?;
        let f: f64 = s.trim().parse().map_err(|_| {
            let s: String = s.chars().take(32).collect();
            ApiError::invalid(name, format!("`{s}` is not a number"))
        })?;
        if !(f.is_finite() && (0.0..=1.0).contains(&f)) {
            return Err(ApiError::invalid(
                name,
                format!("{f} is not in [0, 1] (a fraction of the world box)"),
            ));
        }
        *out = f;
    }
    let volume = state.registry.get(&id).await?;
    Ok(Json(probe_json(&volume, p)))
}

// --- WebSocket -------------------------------------------------------------------------------

/// A slice a session asked for.
struct Job {
    volume: Arc<VolumeData>,
    scene: Arc<Value>,
    scene_seq: u64,
    req: SliceRequest,
    id: Value,
}

#[derive(Default)]
struct Pending {
    /// The newest request per axis not yet started.
    jobs: [Option<Job>; 3],
    /// A worker runs for the axis.
    running: [bool; 3],
}

/// A session's slices: one pending request per axis, newest wins; answered as binary frames
/// through the session's outgoing queue.
#[derive(Default)]
pub struct SliceQueue {
    pending: Arc<Mutex<Pending>>,
}

impl SliceQueue {
    /// `{"type": "slice", axis, position, width, height, id}` of a session showing `volume`
    /// with `scene` (version `scene_seq`): checked now (errors are the caller's to send),
    /// rendered soon, the frame sent through `out`.
    pub fn on_message(
        &self,
        v: &Value,
        max_edge: u32,
        volume: Arc<VolumeData>,
        scene: Arc<Value>,
        scene_seq: u64,
        out: &mpsc::Sender<Message>,
    ) -> ApiResult<()> {
        let m = v.as_object().ok_or_else(|| ApiError::BadRequest("a message is a JSON object".into()))?;
        let id = client_id(m.get("id"))?;
        let req = parse_slice(m, max_edge)?;
        let a = req.axis.index();
        let mut p = self.pending.lock().unwrap_or_else(|e| e.into_inner());
        p.jobs[a] = Some(Job { volume, scene, scene_seq, req, id });
        if !p.running[a] {
            p.running[a] = true;
            tokio::spawn(worker(self.pending.clone(), a, out.clone()));
        }
        Ok(())
    }
}

impl Drop for SliceQueue {
    /// The session ended: nothing pending is rendered.
    fn drop(&mut self) {
        let mut p = self.pending.lock().unwrap_or_else(|e| e.into_inner());
        p.jobs = Default::default();
    }
}

async fn worker(pending: Arc<Mutex<Pending>>, axis: usize, out: mpsc::Sender<Message>) {
    loop {
        let job = {
            let mut p = pending.lock().unwrap_or_else(|e| e.into_inner());
            match p.jobs[axis].take() {
                Some(j) => j,
                None => {
                    p.running[axis] = false;
                    return;
                }
            }
        };
        let msg = match render_blocking(job.volume, job.scene, job.req).await {
            Ok(mut img) => {
                img.header["id"] = job.id;
                img.header["scene_seq"] = json!(job.scene_seq);
                let header = img.header.to_string();
                let mut msg = Vec::with_capacity(4 + header.len() + img.png.len());
                msg.extend_from_slice(&(header.len() as u32).to_le_bytes());
                msg.extend_from_slice(header.as_bytes());
                msg.extend_from_slice(&img.png);
                Message::Binary(Bytes::from(msg))
            }
            Err(e) => {
                let m = json!({ "type": "error", "code": e.code(), "message": e.to_string(), "id": job.id });
                Message::Text(m.to_string().into())
            }
        };
        // Waits while the client is behind: newer requests meanwhile replace the pending one.
        if out.send(msg).await.is_err() {
            let mut p = pending.lock().unwrap_or_else(|e| e.into_inner());
            p.jobs[axis] = None;
            p.running[axis] = false;
            return;
        }
    }
}

/// `{"type": "probe", point: [x, y, z], id}`: the `probe` answer message.
pub fn on_probe_message(v: &Value, volume: &VolumeData) -> ApiResult<Value> {
    let id = client_id(v.get("id"))?;
    let p = parse_point(v.get("point"))?;
    let mut answer = probe_json(volume, p);
    answer["type"] = json!("probe");
    answer["id"] = id;
    Ok(answer)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obj(v: Value) -> Map<String, Value> {
        v.as_object().unwrap().clone()
    }

    #[test]
    fn slice_requests_are_checked_field_by_field() {
        let ok = parse_slice(&obj(json!({"axis": "coronal", "position": 0.25, "width": 8, "height": 4})), 64)
            .unwrap();
        assert_eq!(ok, SliceRequest { axis: Axis::Coronal, position: 0.25, width: 8, height: 4 });
        for (bad, field) in [
            (json!({"position": 0.5, "width": 8, "height": 8}), "axis"),
            (json!({"axis": "oblique", "position": 0.5, "width": 8, "height": 8}), "axis"),
            (json!({"axis": 3, "position": 0.5, "width": 8, "height": 8}), "axis"),
            (json!({"axis": "axial", "width": 8, "height": 8}), "position"),
            (json!({"axis": "axial", "position": 1.5, "width": 8, "height": 8}), "position"),
            (json!({"axis": "axial", "position": -0.1, "width": 8, "height": 8}), "position"),
            (json!({"axis": "axial", "position": "0.5", "width": 8, "height": 8}), "position"),
            (json!({"axis": "axial", "position": 0.5, "width": 0, "height": 8}), "width"),
            (json!({"axis": "axial", "position": 0.5, "width": 8}), "height"),
        ] {
            match parse_slice(&obj(bad.clone()), 64) {
                Err(ApiError::Invalid { field: f, .. }) => assert_eq!(f, field, "{bad}"),
                other => panic!("{bad}: {other:?}"),
            }
        }
        let big = parse_slice(&obj(json!({"axis": "axial", "position": 0.5, "width": 65, "height": 8})), 64);
        assert!(matches!(big, Err(ApiError::FrameTooLarge { .. })), "{big:?}");
    }

    #[test]
    fn probe_points_and_ids_are_checked() {
        assert_eq!(parse_point(Some(&json!([0, 0.5, 1]))).unwrap(), [0.0, 0.5, 1.0]);
        for bad in [json!([0.5, 0.5]), json!([0.5, 0.5, 2]), json!("x"), json!([0.5, null, 0.5])] {
            assert!(matches!(parse_point(Some(&bad)), Err(ApiError::Invalid { .. })), "{bad}");
        }
        assert!(parse_point(None).is_err());
        assert_eq!(client_id(Some(&json!("axial-3"))).unwrap(), json!("axial-3"));
        assert_eq!(client_id(Some(&json!(7))).unwrap(), json!(7));
        assert!(client_id(Some(&json!(1.5))).is_err());
        assert!(client_id(Some(&json!("x".repeat(65)))).is_err());
        assert!(client_id(Some(&json!({"a": 1}))).is_err());
    }
}
