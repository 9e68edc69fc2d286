//! `GET /api/openapi.json`: the REST API as an OpenAPI 3.1 document, kept by hand beside the
//! handlers (`openapi.json` in this folder; `docs/api.md` is the prose version). A test checks
//! that it parses and names every route.

use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Response};

pub const OPENAPI_JSON: &str = include_str!("openapi.json");

pub async fn handler() -> Response {
    ([(header::CONTENT_TYPE, HeaderValue::from_static("application/json"))], OPENAPI_JSON).into_response()
}

#[cfg(test)]
mod tests {
    #[test]
    fn document_parses_and_names_every_route() {
        let v: serde_json::Value = serde_json::from_str(super::OPENAPI_JSON).expect("openapi.json is JSON");
        assert!(v["openapi"].as_str().unwrap().starts_with("3."));
        let paths = v["paths"].as_object().unwrap();
        for (p, methods) in [
            ("/api/health", &["get"][..]),
            ("/api/volumes", &["get", "post"]),
            ("/api/volumes/{id}", &["get", "delete"]),
            ("/api/jobs/{id}", &["get", "delete"]),
            ("/api/render", &["post"]),
            ("/api/slice", &["post"]),
            ("/api/volumes/{id}/probe", &["get"]),
            ("/api/openapi.json", &["get"]),
            ("/metrics", &["get"]),
            ("/ws", &["get"]),
        ] {
            for m in methods {
                assert!(paths.get(p).and_then(|x| x.get(*m)).is_some(), "{m} {p} missing from openapi.json");
            }
        }
    }
}
