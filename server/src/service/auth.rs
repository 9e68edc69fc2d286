//! Tokens, roles and per-volume access for a shared lab server.
//!
//! The tokens file is TOML:
//!
//! ```toml
//! [[tokens]]
//! name = "alice"              # shown in logs and job records
//! token = "a-long-random-string"
//! role = "editor"             # viewer | editor | admin
//! volumes = ["demo", "ch2"]   # optional: the volumes this token may see (default: all)
//! frame_quota_per_minute = 1e13  # optional: this token's frame quota (`quota.rs`); 0: none
//! ```
//!
//! `viewer` may list, view and render; `editor` may also upload; `admin` may also delete
//! volumes and cancel anyone's jobs. Without a tokens file there is no authentication and
//! every request acts as an anonymous admin; the server then refuses a non-loopback listen
//! address unless `--insecure` is given (see `mod.rs`).
//!
//! HTTP clients send `Authorization: Bearer TOKEN` (or `?token=TOKEN`, for links and the
//! WebSocket upgrade of browsers, which cannot set headers); WebSocket clients may also send
//! the token in their `hello` message.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use axum::extract::FromRequestParts;
use axum::http::HeaderMap;
use axum::http::request::Parts;
use serde::{Deserialize, Serialize};

use super::AppState;
use super::error::ApiError;

#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    Viewer,
    Editor,
    Admin,
}

impl Role {
    pub fn name(self) -> &'static str {
        match self {
            Role::Viewer => "viewer",
            Role::Editor => "editor",
            Role::Admin => "admin",
        }
    }
}

/// Who is asking.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Principal {
    pub name: String,
    pub role: Role,
    /// None: every volume.
    pub volumes: Option<BTreeSet<String>>,
    /// The token's own frame quota per minute ([`super::quota`]); None: the server's default.
    #[serde(skip)]
    pub frame_quota_per_minute: Option<f64>,
}

impl Principal {
    pub fn anonymous_admin() -> Principal {
        Principal { name: "anonymous".into(), role: Role::Admin, volumes: None, frame_quota_per_minute: None }
    }

    pub fn require(&self, role: Role) -> Result<(), ApiError> {
        if self.role >= role {
            Ok(())
        } else {
            Err(ApiError::Forbidden(format!(
                "role `{}` may not do this (needs `{}`)",
                self.role.name(),
                role.name()
            )))
        }
    }

    pub fn can_access(&self, volume: &str) -> bool {
        self.volumes.as_ref().is_none_or(|v| v.contains(volume) || v.contains("*"))
    }

    /// Not-found rather than forbidden for volumes outside the access list, so that a token
    /// does not learn which volumes exist.
    pub fn require_volume(&self, volume: &str) -> Result<(), ApiError> {
        if self.can_access(volume) { Ok(()) } else { Err(ApiError::not_found("volume", volume)) }
    }
}

/// A handler argument `who: Principal` authenticates the request (`Authorization: Bearer`,
/// else `?token=`), rejecting it with [`ApiError::Unauthorized`].
impl FromRequestParts<AppState> for Principal {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &AppState) -> Result<Self, ApiError> {
        state.auth.authenticate_request(&parts.headers, parts.uri.query())
    }
}

/// An authenticated principal with at least the role `editor`: a handler argument
/// `Editor(who)` rejects other requests with [`ApiError::Unauthorized`] or
/// [`ApiError::Forbidden`].
pub struct Editor(pub Principal);

/// An authenticated principal with the role `admin` (see [`Editor`]).
pub struct Admin(pub Principal);

impl FromRequestParts<AppState> for Editor {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &AppState) -> Result<Self, ApiError> {
        let who = Principal::from_request_parts(parts, state).await?;
        who.require(Role::Editor)?;
        Ok(Editor(who))
    }
}

impl FromRequestParts<AppState> for Admin {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &AppState) -> Result<Self, ApiError> {
        let who = Principal::from_request_parts(parts, state).await?;
        who.require(Role::Admin)?;
        Ok(Admin(who))
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct TokensFile {
    #[serde(default)]
    tokens: Vec<TokenEntry>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct TokenEntry {
    name: String,
    token: String,
    role: Role,
    #[serde(default)]
    volumes: Option<Vec<String>>,
    #[serde(default)]
    frame_quota_per_minute: Option<f64>,
}

#[derive(Debug, thiserror::Error)]
pub enum AuthError {
    // The cause is in the message, not a `source`, so that `{:#}` chains do not repeat it.
    #[error("tokens file {}: {error}", path.display())]
    Read { path: PathBuf, error: std::io::Error },
    #[error("tokens file {}: {message}", path.display())]
    Parse { path: PathBuf, message: String },
}

/// Minimum token length: shorter ones are guessable.
pub const MIN_TOKEN_LEN: usize = 12;

/// The token table, or none (authentication off).
#[derive(Debug, Default)]
pub struct Auth {
    tokens: Option<Vec<(String, Principal)>>,
}

impl Auth {
    /// No authentication: everyone is an anonymous admin.
    pub fn disabled() -> Auth {
        Auth { tokens: None }
    }

    pub fn enabled(&self) -> bool {
        self.tokens.is_some()
    }

    pub fn from_file(path: &Path) -> Result<Auth, AuthError> {
        let text =
            std::fs::read_to_string(path).map_err(|error| AuthError::Read { path: path.into(), error })?;
        Self::from_toml(&text, path)
    }

    pub fn from_toml(text: &str, path: &Path) -> Result<Auth, AuthError> {
        let perr = |message: String| AuthError::Parse { path: path.into(), message };
        let file: TokensFile = toml::from_str(text).map_err(|e| perr(e.to_string()))?;
        let mut out: Vec<(String, Principal)> = Vec::new();
        for (i, t) in file.tokens.into_iter().enumerate() {
            if t.token.len() < MIN_TOKEN_LEN {
                return Err(perr(format!(
                    "tokens[{i}] ({}): token is shorter than {MIN_TOKEN_LEN} characters",
                    t.name
                )));
            }
            // Jobs belong to a token's name: two tokens with one name would see each other's.
            if out.iter().any(|(_, p)| p.name == t.name) {
                return Err(perr(format!(
                    "tokens[{i}]: the name `{}` appears twice; names must be unique",
                    t.name
                )));
            }
            if out.iter().any(|(tok, _)| *tok == t.token) {
                return Err(perr(format!("tokens[{i}] ({}): the same token appears twice", t.name)));
            }
            if let Some(q) = t.frame_quota_per_minute
                && !(q.is_finite() && q >= 0.0)
            {
                return Err(perr(format!(
                    "tokens[{i}] ({}): frame_quota_per_minute {q} must be a number ≥ 0 (0: no quota)",
                    t.name
                )));
            }
            let volumes = t.volumes.map(|v| v.into_iter().collect());
            let frame_quota_per_minute = t.frame_quota_per_minute;
            out.push((t.token, Principal { name: t.name, role: t.role, volumes, frame_quota_per_minute }));
        }
        if out.is_empty() {
            return Err(perr("no [[tokens]] entries: nobody could use the server".into()));
        }
        Ok(Auth { tokens: Some(out) })
    }

    /// The principal of `token`; with authentication off, the anonymous admin.
    pub fn authenticate(&self, token: Option<&str>) -> Result<Principal, ApiError> {
        let Some(table) = &self.tokens else { return Ok(Principal::anonymous_admin()) };
        let token = token.ok_or(ApiError::Unauthorized)?;
        // Compare against every entry in constant time per entry, so timing does not reveal
        // how much of a token matched.
        let mut found = None;
        for (t, p) in table {
            if constant_time_eq(t.as_bytes(), token.as_bytes()) {
                found = Some(p);
            }
        }
        found.cloned().ok_or(ApiError::Unauthorized)
    }

    /// Authenticates an HTTP request: `Authorization: Bearer`, else `?token=`.
    pub fn authenticate_request(
        &self,
        headers: &HeaderMap,
        query: Option<&str>,
    ) -> Result<Principal, ApiError> {
        self.authenticate(request_token(headers, query).as_deref())
    }
}

/// The token an HTTP request carries, if any.
pub fn request_token(headers: &HeaderMap, query: Option<&str>) -> Option<String> {
    if let Some(v) = headers.get(axum::http::header::AUTHORIZATION).and_then(|v| v.to_str().ok()) {
        let v = v.trim();
        if let Some(t) = v.strip_prefix("Bearer ").or_else(|| v.strip_prefix("bearer ")) {
            return Some(t.trim().to_string());
        }
    }
    query_param(query?, "token")
}

/// One parameter of a URL query string, percent-decoded.
pub fn query_param(query: &str, name: &str) -> Option<String> {
    query.split('&').find_map(|kv| {
        let (k, v) = kv.split_once('=').unwrap_or((kv, ""));
        (k == name).then(|| percent_decode(v))
    })
}

fn percent_decode(s: &str) -> String {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        let hex = if b[i] == b'%' && i + 3 <= b.len() {
            std::str::from_utf8(&b[i + 1..i + 3]).ok().and_then(|h| u8::from_str_radix(h, 16).ok())
        } else {
            None
        };
        match (b[i], hex) {
            (_, Some(v)) => {
                out.push(v);
                i += 3;
            }
            (b'+', None) => {
                out.push(b' ');
                i += 1;
            }
            (c, None) => {
                out.push(c);
                i += 1;
            }
        }
    }
    String::from_utf8_lossy(&out).into_owned()
}

fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    if a.len() != b.len() {
        return false;
    }
    a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

#[cfg(test)]
mod tests {
    use super::*;

    const FILE: &str = r#"
[[tokens]]
name = "v"
token = "viewer-token-123"
role = "viewer"
volumes = ["demo"]

[[tokens]]
name = "e"
token = "editor-token-123"
role = "editor"
"#;

    #[test]
    fn roles_and_access_lists() {
        let auth = Auth::from_toml(FILE, Path::new("t.toml")).unwrap();
        assert!(auth.enabled());
        let v = auth.authenticate(Some("viewer-token-123")).unwrap();
        assert_eq!(v.role, Role::Viewer);
        assert!(v.require(Role::Viewer).is_ok());
        assert!(matches!(v.require(Role::Editor), Err(ApiError::Forbidden(_))));
        assert!(v.can_access("demo") && !v.can_access("ch2"));
        let e = auth.authenticate(Some("editor-token-123")).unwrap();
        assert!(e.require(Role::Editor).is_ok() && e.require(Role::Admin).is_err());
        assert!(e.can_access("anything"));
        assert!(matches!(auth.authenticate(None), Err(ApiError::Unauthorized)));
        assert!(matches!(auth.authenticate(Some("viewer-token-12")), Err(ApiError::Unauthorized)));
        assert!(matches!(auth.authenticate(Some("")), Err(ApiError::Unauthorized)));
    }

    #[test]
    fn disabled_auth_is_anonymous_admin() {
        let p = Auth::disabled().authenticate(None).unwrap();
        assert_eq!(p.role, Role::Admin);
    }

    #[test]
    fn bad_files_are_refused() {
        let short = "[[tokens]]\nname='a'\ntoken='short'\nrole='viewer'\n";
        assert!(Auth::from_toml(short, Path::new("t")).unwrap_err().to_string().contains("shorter"));
        let role = "[[tokens]]\nname='a'\ntoken='long-enough-token'\nrole='god'\n";
        assert!(Auth::from_toml(role, Path::new("t")).is_err());
        assert!(Auth::from_toml("", Path::new("t")).unwrap_err().to_string().contains("no [[tokens]]"));
        let twice = "[[tokens]]\nname='a'\ntoken='long-enough-token-1'\nrole='viewer'\n\
                     [[tokens]]\nname='a'\ntoken='long-enough-token-2'\nrole='editor'\n";
        assert!(Auth::from_toml(twice, Path::new("t")).unwrap_err().to_string().contains("appears twice"));
        let quota =
            "[[tokens]]\nname='a'\ntoken='long-enough-token'\nrole='viewer'\nframe_quota_per_minute=-1\n";
        assert!(
            Auth::from_toml(quota, Path::new("t"))
                .unwrap_err()
                .to_string()
                .contains("frame_quota_per_minute")
        );
        let ok =
            "[[tokens]]\nname='a'\ntoken='long-enough-token'\nrole='viewer'\nframe_quota_per_minute=1e9\n";
        let p = Auth::from_toml(ok, Path::new("t")).unwrap().authenticate(Some("long-enough-token")).unwrap();
        assert_eq!(p.frame_quota_per_minute, Some(1e9));
    }

    #[test]
    fn tokens_from_headers_and_query() {
        let mut h = HeaderMap::new();
        assert_eq!(request_token(&h, Some("a=1&token=x%2By")), Some("x+y".into()));
        h.insert(axum::http::header::AUTHORIZATION, "Bearer abc".parse().unwrap());
        assert_eq!(request_token(&h, Some("token=zzz")), Some("abc".into()));
        assert_eq!(query_param("x=%zz", "x"), Some("%zz".into()));
        assert_eq!(query_param("x=%4", "x"), Some("%4".into()));
    }
}
