//! Cross-site and DNS-rebinding checks, one middleware on every route:
//!
//! - **`Host`** must name this server: the listen address, `localhost` or a loopback address
//!   (any port), any IP address when listening on all interfaces, or a name in
//!   `allowed_hosts` (`*` accepts any). A DNS-rebinding page reaches the server under its own
//!   name, which is none of these, and gets 421 `misdirected`.
//! - **`Origin`**, on a WebSocket upgrade and on every state-changing request (anything but
//!   GET, HEAD, OPTIONS), must be the server's own origin (its authority equal to `Host`), or
//!   listed in `allowed_origins` or `cors_origins` (`*` in `allowed_origins` accepts any). A
//!   request without `Origin` (curl, scripts, the Python client) passes: browsers always send
//!   it on these requests, and the check is against pages in a browser. Refused: 403
//!   `forbidden_origin`.

use std::net::IpAddr;

use axum::extract::{Request, State};
use axum::http::{HeaderMap, Method, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use super::AppState;
use super::config::ServiceConfig;

/// Why a request was refused.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum OriginError {
    /// `Host` names another server (DNS rebinding) or is missing/unreadable.
    Host(String),
    /// `Origin` is another site's.
    Origin(String),
}

impl IntoResponse for OriginError {
    fn into_response(self) -> Response {
        let (status, code, message) = match self {
            OriginError::Host(h) => (
                StatusCode::MISDIRECTED_REQUEST,
                "misdirected",
                format!("Host `{h}` is not a name of this server (add it to allowed_hosts)"),
            ),
            OriginError::Origin(o) => (
                StatusCode::FORBIDDEN,
                "forbidden_origin",
                format!("Origin `{o}` may not use this server (add it to allowed_origins)"),
            ),
        };
        tracing::debug!(code, "{message}");
        (status, axum::Json(serde_json::json!({"error": {"code": code, "message": message}}))).into_response()
    }
}

/// Splits `host[:port]` (IPv6 in brackets) into the host, lower-cased, without brackets.
fn host_part(authority: &str) -> String {
    let a = authority.trim();
    let h = if let Some(rest) = a.strip_prefix('[') {
        rest.split(']').next().unwrap_or("")
    } else {
        a.rsplit_once(':').filter(|(_, p)| p.chars().all(|c| c.is_ascii_digit())).map(|(h, _)| h).unwrap_or(a)
    };
    h.trim_end_matches('.').to_ascii_lowercase()
}

/// Whether `host` (the `Host` header's value) names this server under `cfg`.
pub fn host_allowed(cfg: &ServiceConfig, host: &str) -> bool {
    let h = host_part(host);
    if h.is_empty() {
        return false;
    }
    if h == "localhost" || h.ends_with(".localhost") {
        return true;
    }
    if let Ok(ip) = h.parse::<IpAddr>() {
        return ip.is_loopback() || ip == cfg.listen.ip() || cfg.listen.ip().is_unspecified();
    }
    cfg.allowed_hosts.iter().any(|a| a == "*" || host_part(a) == h)
}

/// Whether `origin` (the `Origin` header's value) may drive the server reached as `host`.
pub fn origin_allowed(cfg: &ServiceConfig, origin: &str, host: Option<&str>) -> bool {
    let o = origin.trim().trim_end_matches('/');
    let listed =
        |list: &[String]| list.iter().any(|a| a == "*" || a.trim_end_matches('/').eq_ignore_ascii_case(o));
    if listed(&cfg.allowed_origins) || listed(&cfg.cors_origins) {
        return true;
    }
    let Some(authority) = o.strip_prefix("http://").or_else(|| o.strip_prefix("https://")) else {
        return false; // `null` (sandboxed frames, files) and other schemes
    };
    host.is_some_and(|h| h.trim().eq_ignore_ascii_case(authority))
}

/// The checks of one request (pure, for tests and fuzzing).
pub fn check(cfg: &ServiceConfig, method: &Method, headers: &HeaderMap) -> Result<(), OriginError> {
    let host = headers.get(header::HOST).map(|v| v.to_str().map(str::to_string));
    let host = match host {
        Some(Ok(h)) => Some(h),
        Some(Err(_)) => return Err(OriginError::Host("(not text)".into())),
        // HTTP/1.0 without Host: nothing to rebind to.
        None => None,
    };
    if let Some(h) = &host
        && !host_allowed(cfg, h)
    {
        return Err(OriginError::Host(h.chars().take(100).collect()));
    }
    let upgrade = headers.get(header::UPGRADE).is_some();
    let changes_state = !matches!(*method, Method::GET | Method::HEAD | Method::OPTIONS);
    if upgrade || changes_state {
        if let Some(o) = headers.get(header::ORIGIN) {
            let o = o.to_str().unwrap_or("(not text)");
            if !origin_allowed(cfg, o, host.as_deref()) {
                return Err(OriginError::Origin(o.chars().take(100).collect()));
            }
        }
    }
    Ok(())
}

/// The middleware.
pub async fn guard(State(state): State<AppState>, req: Request, next: Next) -> Response {
    match check(&state.config, req.method(), req.headers()) {
        Ok(()) => next.run(req).await,
        Err(e) => {
            super::metrics::inc(&state.metrics.requests_refused_origin_total);
            e.into_response()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> ServiceConfig {
        ServiceConfig { listen: "127.0.0.1:8080".parse().unwrap(), ..ServiceConfig::default() }
    }

    fn headers(pairs: &[(&'static str, &str)]) -> HeaderMap {
        let mut h = HeaderMap::new();
        for (k, v) in pairs {
            h.insert(*k, v.parse().unwrap());
        }
        h
    }

    #[test]
    fn hosts() {
        let c = cfg();
        for ok in ["127.0.0.1:8080", "localhost:8080", "LOCALHOST", "[::1]:8080", "127.0.0.2"] {
            assert!(host_allowed(&c, ok), "{ok}");
        }
        for bad in ["evil.example", "evil.example:8080", "10.0.0.1:8080", "", "mmvi.lab"] {
            assert!(!host_allowed(&c, bad), "{bad}");
        }
        let c = ServiceConfig { allowed_hosts: vec!["mmvi.lab".into()], ..cfg() };
        assert!(host_allowed(&c, "mmvi.lab:443") && host_allowed(&c, "MMVI.lab."));
        let c = ServiceConfig { listen: "0.0.0.0:8080".parse().unwrap(), ..cfg() };
        assert!(host_allowed(&c, "10.0.0.1:8080") && !host_allowed(&c, "evil.example"));
    }

    #[test]
    fn origins() {
        let c = cfg();
        let get = Method::GET;
        let post = Method::POST;
        let ok = |m: &Method, h: &[(&'static str, &str)]| check(&c, m, &headers(h)).is_ok();
        assert!(ok(&get, &[("host", "127.0.0.1:8080"), ("origin", "http://evil.example")]), "plain GET");
        assert!(!ok(
            &get,
            &[("host", "127.0.0.1:8080"), ("origin", "http://evil.example"), ("upgrade", "websocket")]
        ));
        assert!(ok(
            &get,
            &[("host", "127.0.0.1:8080"), ("origin", "http://127.0.0.1:8080"), ("upgrade", "websocket")]
        ));
        assert!(!ok(&post, &[("host", "127.0.0.1:8080"), ("origin", "null")]));
        assert!(ok(&post, &[("host", "127.0.0.1:8080")]), "no Origin: not a browser");
        assert!(!ok(&post, &[("host", "127.0.0.1:8080"), ("origin", "http://127.0.0.1:9999")]));
        assert!(!ok(&get, &[("host", "evil.example:8080")]));
        let c = ServiceConfig { allowed_origins: vec!["https://viewer.lab".into()], ..cfg() };
        assert!(
            check(&c, &post, &headers(&[("host", "localhost"), ("origin", "https://viewer.lab/")])).is_ok()
        );
    }
}

/// Fuzzing of the header checks: any `Host`/`Origin`/`Upgrade` bytes, any method, never a
/// panic, and a foreign origin on an upgrade is never let through.
#[cfg(test)]
mod fuzz {
    use proptest::prelude::*;

    use super::*;

    /// Cases per property (CI runs them all; `docs/operations.md` records the count).
    pub const CASES: u32 = 2048;

    fn header_value() -> impl Strategy<Value = String> {
        prop_oneof![
            "\\PC{0,40}",
            "(http|https|ftp|null|)(://)?[a-z0-9.:\\[\\]-]{0,30}",
            "[a-zA-Z0-9.:\\[\\]]{0,30}",
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: CASES, ..ProptestConfig::default() })]
        #[test]
        fn header_checks_never_panic(
            host in proptest::option::of(header_value()),
            origin in proptest::option::of(header_value()),
            upgrade in any::<bool>(),
            method in prop_oneof![Just(Method::GET), Just(Method::POST), Just(Method::DELETE), Just(Method::OPTIONS)],
        ) {
            let cfg = ServiceConfig { listen: "127.0.0.1:8080".parse().unwrap(), ..ServiceConfig::default() };
            let mut h = HeaderMap::new();
            if let Some(v) = host.as_deref().and_then(|v| v.parse().ok()) {
                h.insert(header::HOST, v);
            }
            if let Some(v) = origin.as_deref().and_then(|v| v.parse().ok()) {
                h.insert(header::ORIGIN, v);
            }
            if upgrade {
                h.insert(header::UPGRADE, "websocket".parse().unwrap());
            }
            let r = check(&cfg, &method, &h);
            if r.is_ok() && upgrade && let (Some(o), Some(host)) = (h.get(header::ORIGIN), h.get(header::HOST)) {
                let o = o.to_str().unwrap().trim().trim_end_matches('/');
                let own = [format!("http://{}", host.to_str().unwrap().trim()), format!("https://{}", host.to_str().unwrap().trim())];
                prop_assert!(own.iter().any(|x| x.eq_ignore_ascii_case(o)), "let through: {o} on {host:?}");
            }
        }
    }
}
