//! The service: an axum app that keeps the volumes and one render thread, streams frames to
//! browsers over WebSocket and answers REST requests. docs/architecture.md; the protocol is in
//! `docs/protocol.md`, the REST API in `docs/api.md`.
//!
//! - [`config`]: settings and their sources (file < environment < flags);
//! - [`auth`]: tokens, roles, per-volume access;
//! - [`volumes`]: the registry (data directory, lazy loading, host-memory LRU);
//! - [`render_thread`]: the one owner of the renderer, its round-robin scheduler, preemption
//!   and GPU LRU; [`budget`]: the interactive frame-time budget and its learned cost model;
//! - [`backend`]: the trait the render thread drives, and a CPU test backend;
//! - [`gpu_backend`]: the GPU renderer behind that trait (the default);
//! - [`ws`]: WebSocket sessions; [`rest`]: REST handlers; [`jobs`]: upload jobs;
//! - [`request`]: checks of what clients ask for (both), the typed REST bodies;
//! - [`slice`]: slice views and probes (REST and WebSocket), cut on the CPU;
//! - [`origin`]: `Host` and `Origin` checks (DNS rebinding, cross-site use);
//! - [`warm`]: the warm-up `mmvi serve` runs at start (pipelines, residency, first costs);
//! - [`encode`], [`metrics`], [`error`], [`hash`], [`web`] (the embedded viewer), [`openapi`].
//!
//! [`app`] builds the router from an [`AppState`]; [`Server`] binds it, and shuts everything
//! down in order (sessions, HTTP, jobs, render thread).

pub mod auth;
pub mod backend;
pub mod budget;
pub mod config;
pub mod cpu_backend;
pub mod encode;
pub mod error;
pub mod frame_cost;
pub mod gpu_backend;
pub mod hash;
pub mod jobs;
pub mod listener;
pub mod metrics;
pub mod openapi;
pub mod origin;
pub mod quota;
pub mod render_thread;
pub mod request;
pub mod rest;
pub mod scene_model;
pub mod slice;
pub mod unzip;
pub mod volumes;
pub mod warm;
pub mod web;
pub mod ws;

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::AtomicUsize;
use std::time::{Duration, Instant};

use axum::Router;
use axum::error_handling::HandleErrorLayer;
use axum::extract::DefaultBodyLimit;
use axum::routing::{get, post};
use tokio::sync::watch;
use tower::ServiceBuilder;

use self::auth::Auth;
use self::backend::BackendFactory;
use self::config::ServiceConfig;
use self::error::ApiError;
use self::jobs::{Jobs, Pipeline};
use self::metrics::Metrics;
use self::render_thread::RenderHandle;
use self::volumes::Registry;
use crate::volume::ResampledVolume;

#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    #[error(transparent)]
    Config(#[from] config::ConfigError),
    #[error(transparent)]
    Auth(#[from] auth::AuthError),
    #[error(transparent)]
    Backend(#[from] backend::BackendError),
    // Causes are in the messages, not `source`s, so that `{:#}` chains do not repeat them.
    #[error("cannot listen on {addr}: {error}")]
    Bind { addr: SocketAddr, error: std::io::Error },
    #[error(
        "refusing to listen on {0} without a tokens file: anyone on the network could use the server. \
         Give --tokens FILE, listen on a loopback address, or pass --insecure"
    )]
    Insecure(SocketAddr),
    #[error("data directory {}: {message}", path.display())]
    DataDir { path: std::path::PathBuf, message: String },
}

/// Everything the handlers share.
pub struct Inner {
    pub config: ServiceConfig,
    pub auth: Auth,
    pub registry: Arc<Registry>,
    pub jobs: Arc<Jobs>,
    pub render: RenderHandle,
    /// What frames cost on this adapter, learned by sessions (`budget.rs`).
    pub costs: Arc<budget::CostModel>,
    /// The frames each token was served in the last minute, against its quota.
    pub quotas: quota::FrameQuotas,
    pub metrics: Arc<Metrics>,
    /// Open WebSocket sessions.
    pub sessions: AtomicUsize,
    pub started: Instant,
    shutdown_tx: watch::Sender<bool>,
}

#[derive(Clone)]
pub struct AppState(pub Arc<Inner>);

impl std::ops::Deref for AppState {
    type Target = Inner;
    fn deref(&self) -> &Inner {
        &self.0
    }
}

/// What the service is built from besides its configuration.
#[derive(Default)]
pub struct Options {
    /// The renderer; default: [`backend::default_factory`].
    pub backend: Option<BackendFactory>,
    /// The upload pipeline; default: [`jobs::TransformPipeline`].
    pub pipeline: Option<Arc<dyn Pipeline>>,
    /// Volumes served from memory, besides the demo and the data directory.
    pub memory_volumes: Vec<(String, ResampledVolume)>,
}

impl AppState {
    /// Loads the tokens, scans the data directory, starts the render thread.
    pub fn new(config: ServiceConfig, options: Options) -> Result<AppState, ServiceError> {
        config.validate()?;
        check_listen_security(&config, config.tokens_file.is_some())?;
        let auth = match &config.tokens_file {
            Some(p) => Auth::from_file(p)?,
            None => Auth::disabled(),
        };
        if let Some(d) = &config.data_dir {
            if !d.is_dir() {
                return Err(ServiceError::DataDir { path: d.clone(), message: "not a directory".into() });
            }
            // Uploads write here: find out now rather than at the first upload.
            let probe = d.join(format!(".write-probe-{}", std::process::id()));
            std::fs::write(&probe, b"").and_then(|_| std::fs::remove_file(&probe)).map_err(|e| {
                ServiceError::DataDir { path: d.clone(), message: format!("not writable: {e}") }
            })?;
        }
        let metrics = Arc::new(Metrics::default());
        let registry = Arc::new(
            Registry::new(
                config.data_dir.clone(),
                config.serves_demo().then_some(config.demo_size),
                options.memory_volumes,
                config.max_voxels,
                config.cpu_cache_bytes(),
            )
            .with_max_load_bytes(config.max_load_bytes()),
        );
        let pipeline = options.pipeline.unwrap_or_else(|| {
            Arc::new(jobs::TransformPipeline {
                max_voxels: config.max_voxels,
                max_load_bytes: config.max_load_bytes(),
                device: match config.backend {
                    crate::render::backend::BackendChoice::Auto => crate::transform::ClusterDevice::Auto,
                    crate::render::backend::BackendChoice::Gpu => crate::transform::ClusterDevice::Gpu,
                    crate::render::backend::BackendChoice::Cpu => crate::transform::ClusterDevice::Cpu,
                },
            })
        });
        let job_limits = jobs::JobLimits {
            max_concurrent: config.max_jobs,
            max_queued: config.max_queued_jobs,
            time_limit: Duration::from_secs(config.job_timeout_secs),
            stale_after: Duration::from_secs(
                config.job_timeout_secs.saturating_add(config.upload_timeout_secs).saturating_add(600),
            ),
        };
        let jobs = Arc::new(Jobs::new(registry.clone(), pipeline, metrics.clone(), job_limits));
        let factory = options.backend.unwrap_or_else(|| backend::factory_for(config.backend));
        let render = RenderHandle::start(factory, metrics.clone(), config.gpu_budget_bytes())?;
        let (shutdown_tx, _) = watch::channel(false);
        let quotas = quota::FrameQuotas::new(config.frame_quota_per_minute);
        Ok(AppState(Arc::new(Inner {
            config,
            auth,
            registry,
            jobs,
            render,
            costs: Arc::new(budget::CostModel::default()),
            quotas,
            metrics,
            sessions: AtomicUsize::new(0),
            started: Instant::now(),
            shutdown_tx,
        })))
    }

    /// Resolves when shutdown has begun.
    pub fn shutdown_signal(&self) -> watch::Receiver<bool> {
        self.shutdown_tx.subscribe()
    }

    pub fn is_shutting_down(&self) -> bool {
        *self.shutdown_tx.borrow()
    }

    fn begin_shutdown(&self) {
        self.shutdown_tx.send_replace(true);
        // Renders in flight stop at their next slice; nothing new is rendered.
        self.render.begin_shutdown();
    }
}

/// A tower timeout on every route of `router`, answered with the service's JSON 503.
fn with_timeout(router: Router<AppState>, secs: u64) -> Router<AppState> {
    router.layer(
        ServiceBuilder::new()
            .layer(HandleErrorLayer::new(move |e: tower::BoxError| {
                std::future::ready(if e.is::<tower::timeout::error::Elapsed>() {
                    ApiError::Timeout { secs }
                } else {
                    ApiError::Internal(e.to_string())
                })
            }))
            .layer(tower::timeout::TimeoutLayer::new(Duration::from_secs(secs))),
    )
}

/// The router. Kept apart from `main` so tests drive the same app over a real socket.
pub fn app(state: AppState) -> Router {
    let cfg = &state.config;
    let api = Router::new()
        .route("/api/health", get(rest::health))
        .route("/api/volumes", get(rest::list_volumes))
        .route("/api/volumes/{id}", get(rest::get_volume).delete(rest::delete_volume))
        .route("/api/jobs/{id}", get(rest::get_job).delete(rest::cancel_job))
        .route("/api/render", post(rest::render))
        .route("/api/slice", post(slice::rest_slice))
        .route("/api/volumes/{id}/probe", get(slice::rest_probe))
        .route("/api/openapi.json", get(openapi::handler))
        .route("/metrics", get(rest::metrics))
        .layer(DefaultBodyLimit::max(cfg.max_body_bytes));
    let api = with_timeout(api, cfg.request_timeout_secs);
    let uploads = Router::new()
        .route("/api/volumes", post(rest::upload))
        .layer(DefaultBodyLimit::max(cfg.max_upload_bytes));
    let uploads = with_timeout(uploads, cfg.upload_timeout_secs);
    let mut router = Router::new()
        .merge(api)
        .merge(uploads)
        .route("/ws", get(ws::handler))
        .route("/", get(web::index))
        .fallback(web::fallback)
        .method_not_allowed_fallback(rest::method_not_allowed);
    if !cfg.cors_origins.is_empty() {
        let origins: Vec<_> = cfg.cors_origins.iter().filter_map(|o| o.parse().ok()).collect();
        router = router.layer(
            tower_http::cors::CorsLayer::new()
                .allow_origin(origins)
                .allow_methods(tower_http::cors::Any)
                .allow_headers(tower_http::cors::Any),
        );
    }
    router
        .layer(axum::middleware::from_fn_with_state(state.clone(), origin::guard))
        .layer(tower_http::trace::TraceLayer::new_for_http())
        .with_state(state)
}

/// Refuses an open server on a non-loopback address unless `insecure`.
pub fn check_listen_security(config: &ServiceConfig, auth_enabled: bool) -> Result<(), ServiceError> {
    if !auth_enabled && !config.listen.ip().is_loopback() && !config.insecure {
        return Err(ServiceError::Insecure(config.listen));
    }
    Ok(())
}

/// A running server.
pub struct Server {
    addr: SocketAddr,
    state: AppState,
    task: tokio::task::JoinHandle<std::io::Result<()>>,
}

impl Server {
    /// Binds `state.config.listen` (port 0 picks a free port) and starts serving.
    pub async fn start(state: AppState) -> Result<Server, ServiceError> {
        check_listen_security(&state.config, state.auth.enabled())?;
        let addr = state.config.listen;
        let listener =
            tokio::net::TcpListener::bind(addr).await.map_err(|error| ServiceError::Bind { addr, error })?;
        let addr = listener.local_addr().map_err(|error| ServiceError::Bind { addr, error })?;
        let router = app(state.clone());
        let limits = listener::ConnLimits {
            header_read_timeout: Duration::from_secs(state.config.header_read_timeout_secs),
            max_connections: state.config.max_connections,
        };
        let stop = state.shutdown_signal();
        let task = tokio::spawn(listener::serve(listener, router, limits, stop));
        tracing::info!(
            %addr,
            renderer = %state.render.info().name,
            auth = state.auth.enabled(),
            data_dir = ?state.config.data_dir,
            "mmvi serving"
        );
        Ok(Server { addr, state, task })
    }

    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    pub fn state(&self) -> &AppState {
        &self.state
    }

    /// Graceful shutdown: sessions are told and closed, HTTP requests in flight finish, upload
    /// jobs finish within the grace period or are cancelled (their temporary files removed),
    /// then the render thread stops.
    pub async fn shutdown(self) {
        tracing::info!("shutting down");
        self.state.begin_shutdown();
        let grace = Duration::from_secs(self.state.config.shutdown_grace_secs);
        match tokio::time::timeout(grace + Duration::from_secs(5), self.task).await {
            Ok(Ok(Err(e))) => tracing::warn!("server: {e}"),
            Err(_) => tracing::warn!("connections still open after the grace period; closing"),
            _ => {}
        }
        self.state.jobs.shutdown(grace).await;
        let render = self.state.render.clone();
        let _ = tokio::task::spawn_blocking(move || render.shutdown()).await;
        tracing::info!("stopped");
    }

    /// Serves until `signal` resolves, then shuts down.
    pub async fn run_until(self, signal: impl std::future::Future<Output = ()>) {
        signal.await;
        self.shutdown().await;
    }
}
