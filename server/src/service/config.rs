//! The service's configuration and where it comes from.
//!
//! Every setting has a default; a TOML file (`--config FILE` or `MMVI_CONFIG`) overrides the
//! defaults, environment variables (`MMVI_*`, listed in [`ENV_VARS`]) override the file, and
//! command-line flags override everything: **defaults < file < environment < flags**. Each
//! source is parsed into a [`ConfigLayer`] (all fields optional) and the layers are applied in
//! that order by [`ServiceConfig::resolve`]. The file uses the same keys as [`ServiceConfig`]'s
//! fields; unknown keys are an error, so a typo does not silently fall back to a default.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// Image format of full-quality stills.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StillFormat {
    Png,
    Jpeg,
}

impl std::str::FromStr for StillFormat {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.trim().to_ascii_lowercase().as_str() {
            "png" => Ok(StillFormat::Png),
            "jpeg" | "jpg" => Ok(StillFormat::Jpeg),
            other => Err(format!("`{other}` is not png or jpeg")),
        }
    }
}

/// The resolved configuration of `mmvi serve`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ServiceConfig {
    /// Address to listen on.
    pub listen: SocketAddr,
    /// Folder of `.mmvi` files and manifests; uploads land here. None: only the demo volume.
    pub data_dir: Option<PathBuf>,
    /// Serve the procedural phantom as volume `demo` (always on when there is no data dir).
    pub demo: bool,
    /// Edge length of the demo phantom in voxels.
    pub demo_size: usize,
    /// TOML file of tokens with roles (see `auth.rs`). None: no authentication.
    pub tokens_file: Option<PathBuf>,
    /// Allow listening on a non-loopback address without a tokens file.
    pub insecure: bool,
    /// Renderer: `auto` (a hardware GPU, else the CPU backend), `gpu`, `cpu`.
    pub backend: crate::render::backend::BackendChoice,
    /// GPU memory for resident volumes; least-recently-used volumes are evicted beyond it.
    pub gpu_budget_mib: u64,
    /// Host memory for loaded volumes (the CPU copies that GPU uploads are made from).
    pub cpu_cache_mib: u64,
    /// Voxel budget of the reference grid for manifests and uploads.
    pub max_voxels: u64,
    /// Concurrent WebSocket sessions.
    pub max_sessions: usize,
    /// Largest JSON request body (REST render, etc.).
    pub max_body_bytes: usize,
    /// Largest upload (`POST /api/volumes`, all files together).
    pub max_upload_bytes: usize,
    /// Timeout of a REST request (uploads have their own).
    pub request_timeout_secs: u64,
    /// Timeout of receiving an upload body.
    pub upload_timeout_secs: u64,
    /// Largest frame edge in pixels (width and height each).
    pub max_frame_edge: u32,
    /// Largest WebSocket text message from a client.
    pub max_message_bytes: usize,
    /// Sustained client messages per second and session (token bucket) ...
    pub max_messages_per_sec: f64,
    /// ... and the burst it allows.
    pub message_burst: u32,
    /// REST renders waiting for the render thread before new ones get 503.
    pub max_render_queue: usize,
    /// Idle time after the last update before the full-quality still is rendered.
    pub still_delay_ms: u64,
    /// Render time aimed at for each interactive frame (ms): the service picks the frame
    /// scale and quality that fit it on this adapter (`service::budget`). 0 turns the budget
    /// off (interactive frames at `interactive_scale`, full quality).
    pub interactive_budget_ms: u64,
    /// Largest resolution factor of interactive frames (0 < f ≤ 1); the budget picks below it.
    pub interactive_scale: f64,
    /// JPEG quality of interactive frames (1–100).
    pub interactive_quality: u8,
    /// Format of stills: `png` (lossless) or `jpeg`.
    pub still_format: StillFormat,
    /// JPEG quality of stills when `still_format = "jpeg"`.
    pub still_quality: u8,
    /// Concurrent upload/transform jobs.
    pub max_jobs: usize,
    /// On shutdown, how long running jobs may take to finish before they are cancelled.
    pub shutdown_grace_secs: u64,
    /// Origins allowed by CORS. Empty (the default): CORS is off, the browser's same-origin
    /// policy applies.
    pub cors_origins: Vec<String>,
    /// Origins (besides the server's own) allowed to open a WebSocket or send a
    /// state-changing request (`Origin` header); e.g. `https://viewer.lab.example`.
    pub allowed_origins: Vec<String>,
    /// Host names (besides the listen address, `localhost` and loopback addresses)
    /// accepted in the `Host` header, against DNS rebinding; `*` accepts any.
    pub allowed_hosts: Vec<String>,
    /// Host memory one load (upload, manifest) may take, estimated before reading, MiB.
    pub max_load_mib: u64,
    /// Time a WebSocket client has to send `hello` (its slot is taken only after).
    pub hello_timeout_secs: u64,
    /// Interval of WebSocket pings; a peer silent for two intervals is dropped.
    pub ping_interval_secs: u64,
    /// Time a client has to send a request's headers before the connection is closed.
    pub header_read_timeout_secs: u64,
    /// Open TCP connections; more wait in the kernel's backlog until one closes.
    pub max_connections: usize,
    /// Upload jobs queued or running; more are refused with 503.
    pub max_queued_jobs: usize,
    /// Time limit of one upload job (reading, transform, writing).
    pub job_timeout_secs: u64,
    /// Files in one upload.
    pub max_upload_files: usize,
    /// Largest text field of an upload (`id`, `manifest`, `clusters`).
    pub max_field_bytes: usize,
    /// Largest estimated cost of one frame (`service::frame_cost`); costlier frames are refused.
    pub max_frame_cost: f64,
    /// Each token's frame quota (`service::quota`): the estimated cost of the frames it is
    /// served in a sliding minute, in the units of `max_frame_cost`; a token's own
    /// `frame_quota_per_minute` in the tokens file overrides it. 0 (the default): no quota.
    pub frame_quota_per_minute: f64,
}

impl Default for ServiceConfig {
    fn default() -> Self {
        ServiceConfig {
            listen: SocketAddr::from(([127, 0, 0, 1], 8080)),
            data_dir: None,
            demo: false,
            demo_size: crate::volume::phantom::DEFAULT_DEMO_SIZE,
            tokens_file: None,
            insecure: false,
            backend: crate::render::backend::BackendChoice::Auto,
            gpu_budget_mib: 2048,
            cpu_cache_mib: 4096,
            max_voxels: crate::volume::resample::DEFAULT_MAX_VOXELS,
            max_sessions: 32,
            max_body_bytes: 1 << 20,
            max_upload_bytes: 2 << 30,
            request_timeout_secs: 60,
            upload_timeout_secs: 3600,
            max_frame_edge: 4096,
            max_message_bytes: 64 << 10,
            max_messages_per_sec: 120.0,
            message_burst: 240,
            max_render_queue: 64,
            still_delay_ms: 250,
            interactive_budget_ms: 100,
            interactive_scale: 0.5,
            interactive_quality: 80,
            still_format: StillFormat::Png,
            still_quality: 95,
            max_jobs: 1,
            shutdown_grace_secs: 10,
            cors_origins: Vec::new(),
            allowed_origins: Vec::new(),
            allowed_hosts: Vec::new(),
            max_load_mib: 8192,
            hello_timeout_secs: 5,
            ping_interval_secs: 15,
            header_read_timeout_secs: 10,
            max_connections: 1024,
            max_queued_jobs: 16,
            job_timeout_secs: 3600,
            max_upload_files: 32,
            max_field_bytes: 65536,
            max_frame_cost: super::frame_cost::DEFAULT_MAX_FRAME_COST,
            frame_quota_per_minute: 0.0,
        }
    }
}

/// One source of settings: every field optional. The file layer, the environment layer and
/// the flags layer all have this shape.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConfigLayer {
    pub listen: Option<SocketAddr>,
    pub data_dir: Option<PathBuf>,
    pub demo: Option<bool>,
    pub demo_size: Option<usize>,
    pub tokens_file: Option<PathBuf>,
    pub insecure: Option<bool>,
    pub backend: Option<crate::render::backend::BackendChoice>,
    pub gpu_budget_mib: Option<u64>,
    pub cpu_cache_mib: Option<u64>,
    pub max_voxels: Option<u64>,
    pub max_sessions: Option<usize>,
    pub max_body_bytes: Option<usize>,
    pub max_upload_bytes: Option<usize>,
    pub request_timeout_secs: Option<u64>,
    pub upload_timeout_secs: Option<u64>,
    pub max_frame_edge: Option<u32>,
    pub max_message_bytes: Option<usize>,
    pub max_messages_per_sec: Option<f64>,
    pub message_burst: Option<u32>,
    pub max_render_queue: Option<usize>,
    pub still_delay_ms: Option<u64>,
    pub interactive_budget_ms: Option<u64>,
    pub interactive_scale: Option<f64>,
    pub interactive_quality: Option<u8>,
    pub still_format: Option<StillFormat>,
    pub still_quality: Option<u8>,
    pub max_jobs: Option<usize>,
    pub shutdown_grace_secs: Option<u64>,
    pub cors_origins: Option<Vec<String>>,
    pub allowed_origins: Option<Vec<String>>,
    pub allowed_hosts: Option<Vec<String>>,
    pub max_load_mib: Option<u64>,
    pub hello_timeout_secs: Option<u64>,
    pub ping_interval_secs: Option<u64>,
    pub header_read_timeout_secs: Option<u64>,
    pub max_connections: Option<usize>,
    pub max_queued_jobs: Option<usize>,
    pub job_timeout_secs: Option<u64>,
    pub max_upload_files: Option<usize>,
    pub max_field_bytes: Option<usize>,
    pub max_frame_cost: Option<f64>,
    pub frame_quota_per_minute: Option<f64>,
}

/// The environment variables read by [`ConfigLayer::from_env`], with the field each sets.
/// `MMVI_CONFIG` (the config file) is read by the command line, not here.
pub const ENV_VARS: &[(&str, &str)] = &[
    ("MMVI_LISTEN", "listen"),
    ("MMVI_DATA_DIR", "data_dir"),
    ("MMVI_DEMO", "demo"),
    ("MMVI_DEMO_SIZE", "demo_size"),
    ("MMVI_TOKENS", "tokens_file"),
    ("MMVI_INSECURE", "insecure"),
    ("MMVI_BACKEND", "backend"),
    ("MMVI_GPU_BUDGET_MIB", "gpu_budget_mib"),
    ("MMVI_CPU_CACHE_MIB", "cpu_cache_mib"),
    ("MMVI_MAX_VOXELS", "max_voxels"),
    ("MMVI_MAX_SESSIONS", "max_sessions"),
    ("MMVI_MAX_BODY_BYTES", "max_body_bytes"),
    ("MMVI_MAX_UPLOAD_BYTES", "max_upload_bytes"),
    ("MMVI_REQUEST_TIMEOUT_SECS", "request_timeout_secs"),
    ("MMVI_UPLOAD_TIMEOUT_SECS", "upload_timeout_secs"),
    ("MMVI_MAX_FRAME_EDGE", "max_frame_edge"),
    ("MMVI_MAX_MESSAGE_BYTES", "max_message_bytes"),
    ("MMVI_MAX_MESSAGES_PER_SEC", "max_messages_per_sec"),
    ("MMVI_MESSAGE_BURST", "message_burst"),
    ("MMVI_MAX_RENDER_QUEUE", "max_render_queue"),
    ("MMVI_STILL_DELAY_MS", "still_delay_ms"),
    ("MMVI_INTERACTIVE_BUDGET_MS", "interactive_budget_ms"),
    ("MMVI_INTERACTIVE_SCALE", "interactive_scale"),
    ("MMVI_INTERACTIVE_QUALITY", "interactive_quality"),
    ("MMVI_STILL_FORMAT", "still_format"),
    ("MMVI_STILL_QUALITY", "still_quality"),
    ("MMVI_MAX_JOBS", "max_jobs"),
    ("MMVI_SHUTDOWN_GRACE_SECS", "shutdown_grace_secs"),
    ("MMVI_CORS_ORIGINS", "cors_origins"),
    ("MMVI_ALLOWED_ORIGINS", "allowed_origins"),
    ("MMVI_ALLOWED_HOSTS", "allowed_hosts"),
    ("MMVI_MAX_LOAD_MIB", "max_load_mib"),
    ("MMVI_HELLO_TIMEOUT_SECS", "hello_timeout_secs"),
    ("MMVI_PING_INTERVAL_SECS", "ping_interval_secs"),
    ("MMVI_HEADER_READ_TIMEOUT_SECS", "header_read_timeout_secs"),
    ("MMVI_MAX_CONNECTIONS", "max_connections"),
    ("MMVI_MAX_QUEUED_JOBS", "max_queued_jobs"),
    ("MMVI_JOB_TIMEOUT_SECS", "job_timeout_secs"),
    ("MMVI_MAX_UPLOAD_FILES", "max_upload_files"),
    ("MMVI_MAX_FIELD_BYTES", "max_field_bytes"),
    ("MMVI_MAX_FRAME_COST", "max_frame_cost"),
    ("MMVI_FRAME_QUOTA_PER_MINUTE", "frame_quota_per_minute"),
];

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    // The cause is in the message, not a `source`, so that `{:#}` chains do not repeat it.
    #[error("config file {}: {error}", path.display())]
    Read { path: PathBuf, error: std::io::Error },
    #[error("config file {}: {message}", path.display())]
    Parse { path: PathBuf, message: String },
    #[error("environment variable {var}={value:?}: {message}")]
    Env { var: String, value: String, message: String },
    #[error("setting `{field}`: {message}")]
    Invalid { field: &'static str, message: String },
}

fn parse_bool(s: &str) -> Result<bool, String> {
    match s.trim().to_ascii_lowercase().as_str() {
        "1" | "true" | "yes" | "on" => Ok(true),
        "0" | "false" | "no" | "off" | "" => Ok(false),
        other => Err(format!("`{other}` is not a boolean (true/false, 1/0, yes/no, on/off)")),
    }
}

fn parse_num<T: std::str::FromStr>(s: &str) -> Result<T, String>
where
    T::Err: std::fmt::Display,
{
    s.trim().parse::<T>().map_err(|e| e.to_string())
}

fn split_list(v: &str) -> Vec<String> {
    v.split(',').map(|s| s.trim().to_string()).filter(|s| !s.is_empty()).collect()
}

impl ConfigLayer {
    /// Parses a TOML config file.
    pub fn from_toml(text: &str, path: &Path) -> Result<ConfigLayer, ConfigError> {
        toml::from_str(text)
            .map_err(|e| ConfigError::Parse { path: path.to_path_buf(), message: e.to_string() })
    }

    /// Reads and parses a TOML config file.
    pub fn from_file(path: &Path) -> Result<ConfigLayer, ConfigError> {
        let text = std::fs::read_to_string(path)
            .map_err(|error| ConfigError::Read { path: path.to_path_buf(), error })?;
        Self::from_toml(&text, path)
    }

    /// Reads the `MMVI_*` variables through `lookup` (`std::env::var` in the binary, a map in
    /// tests). An empty value counts as unset, except for booleans where it means false.
    pub fn from_env(lookup: impl Fn(&str) -> Option<String>) -> Result<ConfigLayer, ConfigError> {
        let mut l = ConfigLayer::default();
        for &(var, field) in ENV_VARS {
            let Some(value) = lookup(var) else { continue };
            if value.trim().is_empty() && !matches!(field, "demo" | "insecure") {
                continue;
            }
            let err = |message: String| ConfigError::Env { var: var.into(), value: value.clone(), message };
            let v = value.as_str();
            match field {
                "listen" => l.listen = Some(parse_num(v).map_err(err)?),
                "data_dir" => l.data_dir = Some(PathBuf::from(v)),
                "demo" => l.demo = Some(parse_bool(v).map_err(err)?),
                "demo_size" => l.demo_size = Some(parse_num(v).map_err(err)?),
                "tokens_file" => l.tokens_file = Some(PathBuf::from(v)),
                "insecure" => l.insecure = Some(parse_bool(v).map_err(err)?),
                "backend" => l.backend = Some(v.parse().map_err(err)?),
                "gpu_budget_mib" => l.gpu_budget_mib = Some(parse_num(v).map_err(err)?),
                "cpu_cache_mib" => l.cpu_cache_mib = Some(parse_num(v).map_err(err)?),
                "max_voxels" => l.max_voxels = Some(parse_num(v).map_err(err)?),
                "max_sessions" => l.max_sessions = Some(parse_num(v).map_err(err)?),
                "max_body_bytes" => l.max_body_bytes = Some(parse_num(v).map_err(err)?),
                "max_upload_bytes" => l.max_upload_bytes = Some(parse_num(v).map_err(err)?),
                "request_timeout_secs" => l.request_timeout_secs = Some(parse_num(v).map_err(err)?),
                "upload_timeout_secs" => l.upload_timeout_secs = Some(parse_num(v).map_err(err)?),
                "max_frame_edge" => l.max_frame_edge = Some(parse_num(v).map_err(err)?),
                "max_message_bytes" => l.max_message_bytes = Some(parse_num(v).map_err(err)?),
                "max_messages_per_sec" => l.max_messages_per_sec = Some(parse_num(v).map_err(err)?),
                "message_burst" => l.message_burst = Some(parse_num(v).map_err(err)?),
                "max_render_queue" => l.max_render_queue = Some(parse_num(v).map_err(err)?),
                "still_delay_ms" => l.still_delay_ms = Some(parse_num(v).map_err(err)?),
                "interactive_budget_ms" => l.interactive_budget_ms = Some(parse_num(v).map_err(err)?),
                "interactive_scale" => l.interactive_scale = Some(parse_num(v).map_err(err)?),
                "interactive_quality" => l.interactive_quality = Some(parse_num(v).map_err(err)?),
                "still_format" => l.still_format = Some(v.parse().map_err(err)?),
                "still_quality" => l.still_quality = Some(parse_num(v).map_err(err)?),
                "max_jobs" => l.max_jobs = Some(parse_num(v).map_err(err)?),
                "shutdown_grace_secs" => l.shutdown_grace_secs = Some(parse_num(v).map_err(err)?),
                "cors_origins" => {
                    l.cors_origins =
                        Some(v.split(',').map(|s| s.trim().to_string()).filter(|s| !s.is_empty()).collect())
                }
                "allowed_origins" => l.allowed_origins = Some(split_list(v)),
                "allowed_hosts" => l.allowed_hosts = Some(split_list(v)),
                "max_load_mib" => l.max_load_mib = Some(parse_num(v).map_err(err)?),
                "hello_timeout_secs" => l.hello_timeout_secs = Some(parse_num(v).map_err(err)?),
                "ping_interval_secs" => l.ping_interval_secs = Some(parse_num(v).map_err(err)?),
                "header_read_timeout_secs" => l.header_read_timeout_secs = Some(parse_num(v).map_err(err)?),
                "max_connections" => l.max_connections = Some(parse_num(v).map_err(err)?),
                "max_queued_jobs" => l.max_queued_jobs = Some(parse_num(v).map_err(err)?),
                "job_timeout_secs" => l.job_timeout_secs = Some(parse_num(v).map_err(err)?),
                "max_upload_files" => l.max_upload_files = Some(parse_num(v).map_err(err)?),
                "max_field_bytes" => l.max_field_bytes = Some(parse_num(v).map_err(err)?),
                "max_frame_cost" => l.max_frame_cost = Some(parse_num(v).map_err(err)?),
                "frame_quota_per_minute" => l.frame_quota_per_minute = Some(parse_num(v).map_err(err)?),
                other => unreachable!("ENV_VARS names an unknown field {other}"),
            }
        }
        Ok(l)
    }

    /// Applies the fields this layer sets on top of `cfg`.
    pub fn apply(self, cfg: &mut ServiceConfig) {
        macro_rules! set {
            ($($f:ident),*) => { $( if let Some(v) = self.$f { cfg.$f = v; } )* };
        }
        set!(
            listen,
            demo,
            demo_size,
            insecure,
            backend,
            gpu_budget_mib,
            cpu_cache_mib,
            max_voxels,
            max_sessions,
            max_body_bytes,
            max_upload_bytes,
            request_timeout_secs,
            upload_timeout_secs,
            max_frame_edge,
            max_message_bytes,
            max_messages_per_sec,
            message_burst,
            max_render_queue,
            still_delay_ms,
            interactive_budget_ms,
            interactive_scale,
            interactive_quality,
            still_format,
            still_quality,
            max_jobs,
            shutdown_grace_secs,
            cors_origins,
            allowed_origins,
            allowed_hosts,
            max_load_mib,
            hello_timeout_secs,
            ping_interval_secs,
            header_read_timeout_secs,
            max_connections,
            max_queued_jobs,
            job_timeout_secs,
            max_upload_files,
            max_field_bytes,
            max_frame_cost,
            frame_quota_per_minute
        );
        if let Some(v) = self.data_dir {
            cfg.data_dir = Some(v);
        }
        if let Some(v) = self.tokens_file {
            cfg.tokens_file = Some(v);
        }
    }
}

impl ServiceConfig {
    /// defaults < file < environment < flags, then [`ServiceConfig::validate`].
    pub fn resolve(
        file: Option<ConfigLayer>,
        env: ConfigLayer,
        flags: ConfigLayer,
    ) -> Result<ServiceConfig, ConfigError> {
        let mut cfg = ServiceConfig::default();
        if let Some(f) = file {
            f.apply(&mut cfg);
        }
        env.apply(&mut cfg);
        flags.apply(&mut cfg);
        cfg.validate()?;
        Ok(cfg)
    }

    /// Checks ranges that would otherwise fail later and less clearly.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad =
            |field: &'static str, message: &str| Err(ConfigError::Invalid { field, message: message.into() });
        if !(2..=1024).contains(&self.demo_size) {
            return bad("demo_size", "must be in 2..=1024");
        }
        if self.max_sessions == 0 {
            return bad("max_sessions", "must be at least 1");
        }
        if !(16..=16384).contains(&self.max_frame_edge) {
            return bad("max_frame_edge", "must be in 16..=16384");
        }
        if self.max_message_bytes < 1024 {
            return bad("max_message_bytes", "must be at least 1024");
        }
        if !(self.max_messages_per_sec.is_finite() && self.max_messages_per_sec > 0.0) {
            return bad("max_messages_per_sec", "must be a positive number");
        }
        if self.message_burst == 0 {
            return bad("message_burst", "must be at least 1");
        }
        if self.interactive_budget_ms > 60_000 {
            return bad("interactive_budget_ms", "must be at most 60000 (0 turns the budget off)");
        }
        if !(self.interactive_scale.is_finite()
            && self.interactive_scale > 0.0
            && self.interactive_scale <= 1.0)
        {
            return bad("interactive_scale", "must be in (0, 1]");
        }
        for (field, q) in
            [("interactive_quality", self.interactive_quality), ("still_quality", self.still_quality)]
        {
            if !(1..=100).contains(&q) {
                return bad(field, "must be in 1..=100");
            }
        }
        if self.request_timeout_secs == 0 || self.upload_timeout_secs == 0 {
            return bad("request_timeout_secs", "timeouts must be at least 1 s");
        }
        if self.max_jobs == 0 {
            return bad("max_jobs", "must be at least 1");
        }
        if self.max_render_queue == 0 {
            return bad("max_render_queue", "must be at least 1");
        }
        for (field, v) in [
            ("hello_timeout_secs", self.hello_timeout_secs),
            ("ping_interval_secs", self.ping_interval_secs),
            ("header_read_timeout_secs", self.header_read_timeout_secs),
            ("job_timeout_secs", self.job_timeout_secs),
            ("max_load_mib", self.max_load_mib),
        ] {
            if v == 0 {
                return bad(field, "must be at least 1");
            }
        }
        for (field, v) in [
            ("max_connections", self.max_connections),
            ("max_queued_jobs", self.max_queued_jobs),
            ("max_upload_files", self.max_upload_files),
        ] {
            if v == 0 {
                return bad(field, "must be at least 1");
            }
        }
        if !(self.max_frame_cost.is_finite() && self.max_frame_cost > 0.0) {
            return bad("max_frame_cost", "must be a positive number");
        }
        if !(self.frame_quota_per_minute.is_finite() && self.frame_quota_per_minute >= 0.0) {
            return bad("frame_quota_per_minute", "must be a number ≥ 0 (0: no quota)");
        }
        if self.max_field_bytes < 64 {
            return bad("max_field_bytes", "must be at least 64");
        }
        for o in &self.allowed_origins {
            if o != "*" && !(o.starts_with("http://") || o.starts_with("https://")) {
                return bad("allowed_origins", &format!("`{o}` is not an origin like https://host:port"));
            }
        }
        for o in &self.cors_origins {
            if o.parse::<axum::http::HeaderValue>().is_err()
                || !(o.starts_with("http://") || o.starts_with("https://"))
            {
                return bad("cors_origins", &format!("`{o}` is not an origin like https://host:port"));
            }
        }
        Ok(())
    }

    pub fn gpu_budget_bytes(&self) -> u64 {
        self.gpu_budget_mib.saturating_mul(1 << 20)
    }

    pub fn max_load_bytes(&self) -> u64 {
        self.max_load_mib.saturating_mul(1 << 20)
    }

    pub fn cpu_cache_bytes(&self) -> u64 {
        self.cpu_cache_mib.saturating_mul(1 << 20)
    }

    /// True when the demo phantom is served: asked for, or there is no data directory.
    pub fn serves_demo(&self) -> bool {
        self.demo || self.data_dir.is_none()
    }
}

#[cfg(test)]
mod tests {
    use std::collections::HashMap;

    use super::*;

    fn env(pairs: &[(&str, &str)]) -> impl Fn(&str) -> Option<String> {
        let m: HashMap<String, String> = pairs.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
        move |k| m.get(k).cloned()
    }

    #[test]
    fn defaults_apply_without_any_source() {
        let cfg = ServiceConfig::resolve(None, ConfigLayer::default(), ConfigLayer::default()).unwrap();
        assert_eq!(cfg, ServiceConfig::default());
        assert!(cfg.serves_demo());
        assert_eq!(cfg.listen.to_string(), "127.0.0.1:8080");
    }

    #[test]
    fn precedence_is_file_then_env_then_flags() {
        let file = ConfigLayer::from_toml(
            "listen = \"127.0.0.1:1000\"\nmax_sessions = 3\nstill_delay_ms = 10\ndata_dir = \"/file\"\n",
            Path::new("x.toml"),
        )
        .unwrap();
        let env =
            ConfigLayer::from_env(env(&[("MMVI_LISTEN", "127.0.0.1:2000"), ("MMVI_STILL_DELAY_MS", "20")]))
                .unwrap();
        let flags = ConfigLayer { listen: Some("127.0.0.1:3000".parse().unwrap()), ..Default::default() };
        let cfg = ServiceConfig::resolve(Some(file.clone()), env.clone(), flags).unwrap();
        assert_eq!(cfg.listen.port(), 3000, "flags win over env and file");
        assert_eq!(cfg.still_delay_ms, 20, "env wins over file");
        assert_eq!(cfg.max_sessions, 3, "file wins over defaults");
        assert_eq!(cfg.data_dir.as_deref(), Some(Path::new("/file")));
        let cfg = ServiceConfig::resolve(Some(file), env, ConfigLayer::default()).unwrap();
        assert_eq!(cfg.listen.port(), 2000, "env wins over file");
    }

    #[test]
    fn env_parses_every_variable() {
        let pairs: Vec<(&str, &str)> = vec![
            ("MMVI_LISTEN", "0.0.0.0:9"),
            ("MMVI_DATA_DIR", "/d"),
            ("MMVI_DEMO", "yes"),
            ("MMVI_DEMO_SIZE", "32"),
            ("MMVI_TOKENS", "/t.toml"),
            ("MMVI_INSECURE", "1"),
            ("MMVI_GPU_BUDGET_MIB", "5"),
            ("MMVI_CPU_CACHE_MIB", "6"),
            ("MMVI_MAX_VOXELS", "1000"),
            ("MMVI_MAX_SESSIONS", "7"),
            ("MMVI_MAX_BODY_BYTES", "2048"),
            ("MMVI_MAX_UPLOAD_BYTES", "4096"),
            ("MMVI_REQUEST_TIMEOUT_SECS", "8"),
            ("MMVI_UPLOAD_TIMEOUT_SECS", "9"),
            ("MMVI_MAX_FRAME_EDGE", "1024"),
            ("MMVI_MAX_MESSAGE_BYTES", "2000"),
            ("MMVI_MAX_MESSAGES_PER_SEC", "12.5"),
            ("MMVI_MESSAGE_BURST", "13"),
            ("MMVI_MAX_RENDER_QUEUE", "14"),
            ("MMVI_STILL_DELAY_MS", "15"),
            ("MMVI_INTERACTIVE_BUDGET_MS", "70"),
            ("MMVI_INTERACTIVE_SCALE", "0.25"),
            ("MMVI_INTERACTIVE_QUALITY", "50"),
            ("MMVI_STILL_FORMAT", "jpeg"),
            ("MMVI_STILL_QUALITY", "90"),
            ("MMVI_MAX_JOBS", "2"),
            ("MMVI_SHUTDOWN_GRACE_SECS", "3"),
            ("MMVI_CORS_ORIGINS", "http://a, http://b"),
            ("MMVI_ALLOWED_ORIGINS", "http://x"),
            ("MMVI_ALLOWED_HOSTS", "http://x"),
            ("MMVI_MAX_LOAD_MIB", "77"),
            ("MMVI_HELLO_TIMEOUT_SECS", "77"),
            ("MMVI_PING_INTERVAL_SECS", "77"),
            ("MMVI_HEADER_READ_TIMEOUT_SECS", "77"),
            ("MMVI_MAX_CONNECTIONS", "77"),
            ("MMVI_MAX_QUEUED_JOBS", "77"),
            ("MMVI_JOB_TIMEOUT_SECS", "77"),
            ("MMVI_MAX_UPLOAD_FILES", "77"),
            ("MMVI_MAX_FIELD_BYTES", "77"),
            ("MMVI_MAX_FRAME_COST", "77"),
            ("MMVI_FRAME_QUOTA_PER_MINUTE", "1e12"),
            ("MMVI_BACKEND", "cpu"),
        ];
        assert_eq!(pairs.len(), ENV_VARS.len(), "the test names every variable");
        let l = ConfigLayer::from_env(env(&pairs)).unwrap();
        let cfg = ServiceConfig::resolve(None, l, ConfigLayer::default()).unwrap();
        assert_eq!(cfg.listen.to_string(), "0.0.0.0:9");
        assert_eq!(cfg.data_dir.as_deref(), Some(Path::new("/d")));
        assert!(cfg.demo && cfg.insecure);
        assert_eq!(cfg.demo_size, 32);
        assert_eq!(cfg.tokens_file.as_deref(), Some(Path::new("/t.toml")));
        assert_eq!((cfg.gpu_budget_mib, cfg.cpu_cache_mib, cfg.max_voxels), (5, 6, 1000));
        assert_eq!((cfg.max_sessions, cfg.max_body_bytes, cfg.max_upload_bytes), (7, 2048, 4096));
        assert_eq!((cfg.request_timeout_secs, cfg.upload_timeout_secs), (8, 9));
        assert_eq!((cfg.max_frame_edge, cfg.max_message_bytes), (1024, 2000));
        assert_eq!((cfg.max_messages_per_sec, cfg.message_burst, cfg.max_render_queue), (12.5, 13, 14));
        assert_eq!((cfg.still_delay_ms, cfg.interactive_scale, cfg.interactive_quality), (15, 0.25, 50));
        assert_eq!(cfg.interactive_budget_ms, 70);
        assert_eq!((cfg.still_format, cfg.still_quality), (StillFormat::Jpeg, 90));
        assert_eq!((cfg.max_jobs, cfg.shutdown_grace_secs), (2, 3));
        assert_eq!(cfg.cors_origins, vec!["http://a".to_string(), "http://b".to_string()]);
        assert_eq!(
            (cfg.allowed_origins.clone(), cfg.allowed_hosts.clone()),
            (vec!["http://x".to_string()], vec!["http://x".to_string()])
        );
        assert_eq!(
            (cfg.max_load_mib, cfg.hello_timeout_secs, cfg.ping_interval_secs, cfg.header_read_timeout_secs),
            (77, 77, 77, 77)
        );
        assert_eq!(
            (
                cfg.max_connections,
                cfg.max_queued_jobs,
                cfg.job_timeout_secs,
                cfg.max_upload_files,
                cfg.max_field_bytes
            ),
            (77, 77, 77, 77, 77)
        );
        assert_eq!(cfg.max_frame_cost, 77.0);
        assert_eq!(cfg.frame_quota_per_minute, 1e12);
        assert_eq!(cfg.backend, crate::render::backend::BackendChoice::Cpu);
    }

    #[test]
    fn bad_sources_are_errors_that_name_the_source() {
        let e = ConfigLayer::from_env(env(&[("MMVI_MAX_SESSIONS", "many")])).unwrap_err();
        assert!(e.to_string().contains("MMVI_MAX_SESSIONS"), "{e}");
        let e = ConfigLayer::from_toml("max_sesions = 3", Path::new("c.toml")).unwrap_err();
        assert!(e.to_string().contains("c.toml") && e.to_string().contains("max_sesions"), "{e}");
        let e = ConfigLayer::from_toml("listen = 5", Path::new("c.toml")).unwrap_err();
        assert!(e.to_string().contains("c.toml"), "{e}");
        let bad = ConfigLayer { interactive_scale: Some(0.0), ..Default::default() };
        let e = ServiceConfig::resolve(None, ConfigLayer::default(), bad).unwrap_err();
        assert!(e.to_string().contains("interactive_scale"), "{e}");
        let bad = ConfigLayer { frame_quota_per_minute: Some(-1.0), ..Default::default() };
        let e = ServiceConfig::resolve(None, ConfigLayer::default(), bad).unwrap_err();
        assert!(e.to_string().contains("frame_quota_per_minute"), "{e}");
        let bad = ConfigLayer { cors_origins: Some(vec!["not an origin".into()]), ..Default::default() };
        let e = ServiceConfig::resolve(None, ConfigLayer::default(), bad).unwrap_err();
        assert!(e.to_string().contains("cors_origins"), "{e}");
    }

    #[test]
    fn empty_env_values_are_unset() {
        let l = ConfigLayer::from_env(env(&[("MMVI_LISTEN", ""), ("MMVI_DEMO", "")])).unwrap();
        assert_eq!(l.listen, None);
        assert_eq!(l.demo, Some(false));
    }
}
