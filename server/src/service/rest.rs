//! REST handlers (documented in `docs/api.md` and `/api/openapi.json`). JSON bodies are
//! parsed by [`super::request`], not by axum's `Json` extractor, so that every bad request
//! gets the service's JSON error naming the field; the caller is a handler argument (the
//! [`Principal`], [`Editor`] and [`Admin`] extractors of `auth.rs`).

use std::sync::Arc;

use axum::Json;
use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::extract::{Multipart, Path, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde_json::{Value, json};
use tokio::io::AsyncWriteExt;

use super::AppState;
use super::auth::{Admin, Editor, Principal};
use super::backend::BackendError;
use super::encode::{self, Format};
use super::error::{ApiError, ApiResult};
use super::jobs::{UploadInput, check_manifest_paths, safe_file_name};
use super::metrics;
use super::request::{
    RenderRequest, algorithm, check_frame_cost, frame_edges, parse_body, prepare_scene, volume_id,
};
use super::volumes::valid_id;

pub async fn health(State(state): State<AppState>) -> Response {
    let info = state.render.info();
    let alive = state.render.is_alive();
    let status = match (state.is_shutting_down(), alive) {
        (true, _) => "shutting_down",
        (false, false) => "render_thread_stopped",
        (false, true) => "ok",
    };
    let body = json!({
        "status": status,
        "version": env!("CARGO_PKG_VERSION"),
        "renderer": info.name,
        "backend": info.backend,
        "adapter": info.adapter,
        "backend_reason": info.reason,
        "algorithms": info.algorithms,
        "default_algorithm": info.default_algorithm,
        "sessions": state.sessions.load(std::sync::atomic::Ordering::Relaxed),
        "max_sessions": state.config.max_sessions,
        "render_queue_depth": state.render.queue_depth(),
        "auth": state.auth.enabled(),
        "uploads": state.config.data_dir.is_some(),
        "uptime_secs": state.started.elapsed().as_secs(),
        "protocol": super::ws::PROTOCOL_VERSION,
        "interactive_budget_ms": state.config.interactive_budget_ms,
    });
    let code = if status == "ok" { StatusCode::OK } else { StatusCode::SERVICE_UNAVAILABLE };
    (code, Json(body)).into_response()
}

pub async fn metrics(State(state): State<AppState>) -> Response {
    metrics::set(&state.metrics.sessions, state.sessions.load(std::sync::atomic::Ordering::Relaxed) as u64);
    (
        [(header::CONTENT_TYPE, HeaderValue::from_static("text/plain; version=0.0.4; charset=utf-8"))],
        state.metrics.render(),
    )
        .into_response()
}

pub async fn list_volumes(State(state): State<AppState>, who: Principal) -> ApiResult<Json<Value>> {
    let reg = state.registry.clone();
    let list = tokio::task::spawn_blocking(move || reg.list())
        .await
        .map_err(|e| ApiError::Internal(e.to_string()))?;
    let list: Vec<_> = list.into_iter().filter(|v| who.can_access(&v.id)).collect();
    Ok(Json(json!({ "volumes": list })))
}

pub async fn get_volume(
    State(state): State<AppState>,
    Path(id): Path<String>,
    who: Principal,
) -> ApiResult<Json<Value>> {
    who.require_volume(&id)?;
    let v = state.registry.get(&id).await?;
    let mut meta = serde_json::to_value(&*v.meta).map_err(|e| ApiError::Internal(e.to_string()))?;
    meta["default_scene"] = state.render.scene_model().default_scene(&v.meta);
    let info = state.render.info();
    meta["algorithms"] = json!(info.algorithms);
    meta["default_algorithm"] = json!(info.default_algorithm);
    Ok(Json(meta))
}

pub async fn delete_volume(
    State(state): State<AppState>,
    Path(id): Path<String>,
    Admin(who): Admin,
) -> ApiResult<Json<Value>> {
    who.require_volume(&id)?;
    if !valid_id(&id) || !state.registry.exists(&id) {
        return Err(ApiError::not_found("volume", id));
    }
    if let Some(key) = state.registry.delete(&id)? {
        state.render.evict(key);
    }
    tracing::info!(volume = id, by = who.name, "volume deleted");
    Ok(Json(json!({ "deleted": id })))
}

pub async fn get_job(
    State(state): State<AppState>,
    Path(id): Path<String>,
    who: Principal,
) -> ApiResult<Json<Value>> {
    Ok(Json(json!(state.jobs.get(&id, &who)?)))
}

pub async fn cancel_job(
    State(state): State<AppState>,
    Path(id): Path<String>,
    Editor(who): Editor,
) -> ApiResult<Json<Value>> {
    Ok(Json(json!(state.jobs.cancel(&id, &who)?)))
}

pub async fn method_not_allowed() -> ApiError {
    ApiError::BadRequest("method not allowed on this path".into())
}

/// `POST /api/render`: scene in, image out.
pub async fn render(
    State(state): State<AppState>,
    who: Principal,
    body: Result<Bytes, BytesRejection>,
) -> ApiResult<Response> {
    let req: RenderRequest = parse_body(body, state.config.max_body_bytes)?;
    let id = volume_id(req.volume)?;
    who.require_volume(&id)?;
    let (width, height) = frame_edges(req.width, req.height, state.config.max_frame_edge)?;
    let format = req.format.map_or(Format::Png, |f| f.0);
    let quality = req.quality.map_or(90, |q| q.0);
    let algorithm = algorithm(&state, req.algorithm.map(Value::String).as_ref())?;
    let volume = state.registry.get(&id).await?;
    let scene = prepare_scene(&**state.render.scene_model(), &volume.meta, None, req.scene.as_ref())?;
    check_frame_cost(&state, &scene, &volume.meta, width, height, &algorithm)?;
    super::quota::charge_frame(&state, &who, &scene, &volume.meta, (width, height), &algorithm)
        .map_err(|e| e.to_api_error())?;
    // The render is cut at the request timeout (the timeout layer answers `timeout` then).
    let secs = state.config.request_timeout_secs;
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(secs);
    let done = state
        .render
        .render_once(
            volume,
            Arc::new(scene),
            algorithm.clone(),
            (width, height),
            state.config.max_render_queue,
            Some(deadline),
        )
        .await?;
    let out = done.result.map_err(|e| match e {
        BackendError::Cancelled(_) if state.is_shutting_down() => {
            ApiError::Unavailable("the server is shutting down".into())
        }
        BackendError::Cancelled(_) => ApiError::Timeout { secs },
        e => ApiError::Render(e.to_string()),
    })?;
    // The renderer's counters (the deferred renderer's per-pass figures included), compact.
    let stats = serde_json::to_string(&out.stats).unwrap_or_default();
    let (bytes, encode_time) =
        tokio::task::spawn_blocking(move || encode::encode(&out.image, format, quality))
            .await
            .map_err(|e| ApiError::Internal(e.to_string()))?
            .map_err(|e| ApiError::Internal(e.to_string()))?;
    metrics::inc(&state.metrics.frames_rest_total);
    match format {
        Format::Jpeg => state.metrics.encode_jpeg_seconds.observe(encode_time),
        Format::Png => state.metrics.encode_png_seconds.observe(encode_time),
    }
    let ms = |d: std::time::Duration| format!("{:.3}", d.as_secs_f64() * 1e3);
    let mut resp = (StatusCode::OK, bytes).into_response();
    let h = resp.headers_mut();
    h.insert(header::CONTENT_TYPE, HeaderValue::from_static(format.mime()));
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
    for (name, value) in [
        ("x-mmvi-render-ms", ms(done.render_time)),
        ("x-mmvi-encode-ms", ms(encode_time)),
        ("x-mmvi-queue-ms", ms(done.queue_time)),
        ("x-mmvi-algorithm", algorithm),
        ("x-mmvi-backend", state.render.info().backend.clone()),
        ("x-mmvi-stats", stats),
    ] {
        if let Ok(v) = HeaderValue::from_str(&value) {
            h.insert(name, v);
        }
    }
    Ok(resp)
}

fn multipart_error(e: axum::extract::multipart::MultipartError, limit: usize) -> ApiError {
    if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
        ApiError::PayloadTooLarge { limit }
    } else {
        ApiError::BadRequest(format!("upload: {}", e.body_text()))
    }
}

/// Largest manifest accepted.
const MAX_MANIFEST_BYTES: usize = 1 << 20;

/// A text field of a form, read chunk by chunk and refused as soon as it passes `limit`
/// bytes (`Field::text` would buffer it up to the whole upload limit).
async fn bounded_field(
    field: &mut axum::extract::multipart::Field<'_>,
    name: &str,
    limit: usize,
    body_limit: usize,
) -> ApiResult<Vec<u8>> {
    let mut out = Vec::new();
    while let Some(chunk) = field.chunk().await.map_err(|e| multipart_error(e, body_limit))? {
        if out.len() + chunk.len() > limit {
            return Err(ApiError::invalid(name.to_string(), format!("larger than {limit} bytes")));
        }
        out.extend_from_slice(&chunk);
    }
    Ok(out)
}

fn field_text(name: &str, b: Vec<u8>) -> ApiResult<String> {
    String::from_utf8(b).map_err(|_| ApiError::invalid(name.to_string(), "not UTF-8 text"))
}

/// Most clusters an upload may ask for.
const MAX_UPLOAD_CLUSTERS: usize = 1 << 24;

/// `POST /api/volumes`: a multipart form with `id` (the new volume's id), optionally
/// `manifest` (TOML, as text or a file, naming the files) and `clusters`, and the files (any
/// other field name, each with a file name; without a manifest each file is one modality).
/// Streams the files into a job's work folder and starts the transform job: 202 with the
/// job's status.
pub async fn upload(
    State(state): State<AppState>,
    Editor(who): Editor,
    multipart: Result<Multipart, axum::extract::multipart::MultipartRejection>,
) -> ApiResult<Response> {
    let mut multipart = multipart.map_err(|r| ApiError::BadRequest(format!("upload: {}", r.body_text())))?;
    let limit = state.config.max_upload_bytes;
    let field_limit = state.config.max_field_bytes;
    let max_files = state.config.max_upload_files;
    let (job_id, work) = state.jobs.begin()?;
    let input_dir = work.input_dir();
    let mut id: Option<String> = None;
    let mut manifest: Option<String> = None;
    let mut clusters: Option<usize> = None;
    let mut files: Vec<String> = Vec::new();
    while let Some(mut field) = multipart.next_field().await.map_err(|e| multipart_error(e, limit))? {
        let name = field.name().unwrap_or_default().to_string();
        match name.as_str() {
            "id" => {
                let t = field_text("id", bounded_field(&mut field, "id", field_limit, limit).await?)?;
                id = Some(t.trim().to_string());
            }
            "clusters" => {
                let t =
                    field_text("clusters", bounded_field(&mut field, "clusters", field_limit, limit).await?)?;
                match t.trim().parse::<usize>() {
                    Ok(k @ 1..=MAX_UPLOAD_CLUSTERS) => clusters = Some(k),
                    _ => {
                        return Err(ApiError::invalid(
                            "clusters",
                            format!("`{}` is not an integer in 1..={MAX_UPLOAD_CLUSTERS}", t.trim()),
                        ));
                    }
                }
            }
            "manifest" => {
                let b = bounded_field(&mut field, "manifest", MAX_MANIFEST_BYTES, limit).await?;
                manifest = Some(field_text("manifest", b)?);
            }
            _ => {
                let Some(fname) = field.file_name().map(str::to_string) else {
                    return Err(ApiError::invalid(name, "unknown form field (files need a file name)"));
                };
                let safe = safe_file_name(&fname).ok_or_else(|| {
                    ApiError::invalid(
                        "file",
                        format!("`{fname}`: file names are plain names of A-Z a-z 0-9 _ - ."),
                    )
                })?;
                if files.len() >= max_files {
                    return Err(ApiError::invalid(
                        "files",
                        format!("more than {max_files} files in one upload"),
                    ));
                }
                if safe == "manifest.toml" || files.contains(&safe) {
                    return Err(ApiError::invalid("file", format!("`{safe}` appears twice or is reserved")));
                }
                let path = input_dir.join(&safe);
                let mut f = tokio::fs::File::create(&path)
                    .await
                    .map_err(|e| ApiError::Internal(format!("creating {}: {e}", path.display())))?;
                while let Some(chunk) = field.chunk().await.map_err(|e| multipart_error(e, limit))? {
                    f.write_all(&chunk)
                        .await
                        .map_err(|e| ApiError::Internal(format!("writing upload: {e}")))?;
                }
                f.sync_all().await.map_err(|e| ApiError::Internal(format!("writing upload: {e}")))?;
                files.push(safe);
            }
        }
    }
    let id = id.ok_or_else(|| ApiError::invalid("id", "missing (the new volume's id)"))?;
    if !valid_id(&id) {
        return Err(ApiError::invalid(
            "id",
            format!("`{id}`: 1-64 characters of A-Z a-z 0-9 _ - ., starting with a letter or digit"),
        ));
    }
    if !who.can_access(&id) {
        return Err(ApiError::Forbidden(format!(
            "this token may not create volume `{id}` (not in its volume list)"
        )));
    }
    if files.is_empty() {
        return Err(ApiError::invalid("files", "no files uploaded"));
    }
    let manifest_path = match &manifest {
        Some(text) => {
            check_manifest_paths(text, &files).map_err(|m| ApiError::invalid("manifest", m))?;
            let p = input_dir.join("manifest.toml");
            tokio::fs::write(&p, text)
                .await
                .map_err(|e| ApiError::Internal(format!("writing manifest: {e}")))?;
            Some(p)
        }
        None => None,
    };
    let reservation = state.jobs.reserve(&id)?;
    let input = UploadInput {
        id: id.clone(),
        dir: input_dir.clone(),
        manifest: manifest_path,
        files: files.iter().map(|f| input_dir.join(f)).collect(),
        clusters,
    };
    let status = state.jobs.start(job_id.clone(), &who, input, work, reservation);
    tracing::info!(job = job_id, volume = id, by = who.name, files = files.len(), "upload job started");
    let url = format!("/api/jobs/{job_id}");
    let mut resp = (StatusCode::ACCEPTED, Json(json!({ "job": status, "url": url }))).into_response();
    if let Ok(v) = HeaderValue::from_str(&url) {
        resp.headers_mut().insert(header::LOCATION, v);
    }
    Ok(resp)
}
