//! The service's one error type. Every REST handler returns `Result<_, ApiError>`; the one
//! [`IntoResponse`] impl below maps each variant to a status code and a JSON body
//! `{"error": {"code": "...", "message": "..."}}`. The WebSocket protocol reuses the same
//! `code` strings in its `{"type": "error"}` messages, so a client handles both alike.

use axum::Json;
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};

#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    /// Malformed request: bad JSON, a missing field, a wrong type.
    #[error("{0}")]
    BadRequest(String),
    /// Well-formed but out of range: NaN, a negative size, an unknown algorithm.
    #[error("{field}: {message}")]
    Invalid { field: String, message: String },
    /// A frame larger than the server's limit.
    #[error("frame {width}x{height} exceeds the limit of {max_edge}x{max_edge} pixels")]
    FrameTooLarge { width: u64, height: u64, max_edge: u32 },
    #[error("request body exceeds the limit of {limit} bytes")]
    PayloadTooLarge { limit: usize },
    #[error("missing or invalid token")]
    Unauthorized,
    #[error("{0}")]
    Forbidden(String),
    #[error("{what} `{id}` not found")]
    NotFound { what: &'static str, id: String },
    #[error("{0}")]
    Conflict(String),
    /// Too many sessions, a full render queue: retry later.
    #[error("{0}")]
    Overloaded(String),
    /// The token's frame quota has no room for this frame (`service::quota`): 429 with
    /// `Retry-After`.
    #[error("{message}")]
    Quota { message: String, retry_after_secs: u64 },
    #[error("request timed out after {secs} s")]
    Timeout { secs: u64 },
    /// The server cannot do this at all in its configuration (no data directory, shutting down).
    #[error("{0}")]
    Unavailable(String),
    /// The renderer failed on valid input.
    #[error("render failed: {0}")]
    Render(String),
    #[error("internal error: {0}")]
    Internal(String),
}

impl ApiError {
    pub fn invalid(field: impl Into<String>, message: impl Into<String>) -> Self {
        ApiError::Invalid { field: field.into(), message: message.into() }
    }

    pub fn not_found(what: &'static str, id: impl Into<String>) -> Self {
        ApiError::NotFound { what, id: id.into() }
    }

    /// The machine-readable code, shared with the WebSocket protocol's error messages.
    pub fn code(&self) -> &'static str {
        match self {
            ApiError::BadRequest(_) => "bad_request",
            ApiError::Invalid { .. } => "invalid",
            ApiError::FrameTooLarge { .. } => "frame_too_large",
            ApiError::PayloadTooLarge { .. } => "payload_too_large",
            ApiError::Unauthorized => "unauthorized",
            ApiError::Forbidden(_) => "forbidden",
            ApiError::NotFound { what: "volume", .. } => "volume_not_found",
            ApiError::NotFound { what: "job", .. } => "job_not_found",
            ApiError::NotFound { .. } => "not_found",
            ApiError::Conflict(_) => "conflict",
            ApiError::Overloaded(_) => "overloaded",
            ApiError::Quota { .. } => "quota",
            ApiError::Timeout { .. } => "timeout",
            ApiError::Unavailable(_) => "unavailable",
            ApiError::Render(_) => "render_failed",
            ApiError::Internal(_) => "internal",
        }
    }

    pub fn status(&self) -> StatusCode {
        match self {
            ApiError::BadRequest(_) | ApiError::Invalid { .. } | ApiError::FrameTooLarge { .. } => {
                StatusCode::BAD_REQUEST
            }
            ApiError::PayloadTooLarge { .. } => StatusCode::PAYLOAD_TOO_LARGE,
            ApiError::Unauthorized => StatusCode::UNAUTHORIZED,
            ApiError::Forbidden(_) => StatusCode::FORBIDDEN,
            ApiError::NotFound { .. } => StatusCode::NOT_FOUND,
            ApiError::Conflict(_) => StatusCode::CONFLICT,
            ApiError::Quota { .. } => StatusCode::TOO_MANY_REQUESTS,
            ApiError::Overloaded(_) | ApiError::Timeout { .. } | ApiError::Unavailable(_) => {
                StatusCode::SERVICE_UNAVAILABLE
            }
            ApiError::Render(_) | ApiError::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }

    /// The JSON body of the REST response.
    pub fn body(&self) -> serde_json::Value {
        serde_json::json!({ "error": { "code": self.code(), "message": self.to_string() } })
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let status = self.status();
        if status.is_server_error() && status != StatusCode::SERVICE_UNAVAILABLE {
            tracing::error!(code = self.code(), "{self}");
        } else {
            tracing::debug!(code = self.code(), status = status.as_u16(), "{self}");
        }
        let mut resp = (status, Json(self.body())).into_response();
        match self {
            ApiError::Unauthorized => {
                resp.headers_mut()
                    .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer realm=\"mmvi\""));
            }
            ApiError::Overloaded(_) | ApiError::Timeout { .. } => {
                resp.headers_mut().insert(header::RETRY_AFTER, HeaderValue::from_static("1"));
            }
            ApiError::Quota { retry_after_secs, .. } => {
                resp.headers_mut().insert(header::RETRY_AFTER, HeaderValue::from(retry_after_secs));
            }
            _ => {}
        }
        resp
    }
}

pub type ApiResult<T> = Result<T, ApiError>;
