//! The browser viewer (`web/`), embedded into the binary with rust-embed and served at `/`.
//! In debug builds rust-embed reads the folder at run time, so the viewer can be edited
//! without rebuilding; release builds carry the files inside the binary.

use axum::http::{HeaderValue, StatusCode, Uri, header};
use axum::response::{Html, IntoResponse, Response};

use super::error::ApiError;

// Everything under web/ is embedded (rust-embed's include/exclude filters need a crate that
// is not available here), so web/ must hold only what the browser loads: keep node_modules
// and test tooling outside it.
#[derive(rust_embed::Embed)]
#[folder = "../web/"]
struct WebAssets;

/// Shown while `web/` has no `index.html` yet.
const PLACEHOLDER: &str = r#"<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>mmvi</title></head>
<body style="font-family: sans-serif; max-width: 40em; margin: 3em auto">
<h1>mmvi</h1>
<p>The service is running; the browser viewer is not built into this binary yet.</p>
<p>See <a href="/api/health">/api/health</a>, <a href="/api/volumes">/api/volumes</a>,
<a href="/api/openapi.json">/api/openapi.json</a> and <a href="/metrics">/metrics</a>;
the WebSocket protocol is at <code>/ws</code> (docs/protocol.md).</p>
</body></html>
"#;

fn mime(path: &str) -> &'static str {
    match path.rsplit('.').next().unwrap_or("") {
        "html" => "text/html; charset=utf-8",
        "js" | "mjs" => "text/javascript; charset=utf-8",
        "css" => "text/css; charset=utf-8",
        "json" => "application/json",
        "svg" => "image/svg+xml",
        "png" => "image/png",
        "jpg" | "jpeg" => "image/jpeg",
        "ico" => "image/x-icon",
        "wasm" => "application/wasm",
        "woff2" => "font/woff2",
        "txt" | "md" => "text/plain; charset=utf-8",
        _ => "application/octet-stream",
    }
}

fn asset(path: &str) -> Option<Response> {
    let file = WebAssets::get(path)?;
    let mut resp = (StatusCode::OK, file.data.into_owned()).into_response();
    resp.headers_mut().insert(header::CONTENT_TYPE, HeaderValue::from_static(mime(path)));
    resp.headers_mut().insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
    Some(resp)
}

/// `GET /`: the viewer's `index.html`, or a placeholder page.
pub async fn index() -> Response {
    asset("index.html").unwrap_or_else(|| Html(PLACEHOLDER).into_response())
}

/// Everything that no route matched: a viewer file, else a JSON 404.
pub async fn fallback(uri: Uri) -> Response {
    let path = uri.path().trim_start_matches('/');
    if !path.starts_with("api/") && !path.split('/').any(|s| s == "..") {
        if let Some(r) = asset(path) {
            return r;
        }
    }
    ApiError::not_found("path", uri.path()).into_response()
}
