//! `mmvi serve`: the HTTP/WebSocket service.
//!
//! Settings come from defaults < a TOML file (`--config FILE` or `MMVI_CONFIG`) < `MMVI_*`
//! environment variables < these flags; see `service::config` and `docs/api.md`.
//! `--print-config` prints the resolved settings as JSON and exits.

use std::net::SocketAddr;
use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use crate::service::config::{ConfigLayer, ServiceConfig};
use crate::service::{AppState, Options, Server};

#[derive(Debug, Args)]
pub struct ServeArgs {
    /// Address to listen on [default: 127.0.0.1:8080].
    #[arg(long)]
    pub listen: Option<SocketAddr>,
    /// Folder of .mmvi files and manifests; uploads land here. Without it the demo phantom is
    /// served as volume `demo`.
    #[arg(long)]
    pub data_dir: Option<PathBuf>,
    /// Also serve the demo phantom as volume `demo` when a data directory is given.
    #[arg(long)]
    pub demo: bool,
    /// Edge length of the demo phantom in voxels.
    #[arg(long)]
    pub demo_size: Option<usize>,
    /// TOML file of tokens with roles (viewer, editor, admin) and optional volume lists.
    #[arg(long, value_name = "FILE")]
    pub tokens: Option<PathBuf>,
    /// TOML config file (also MMVI_CONFIG); environment variables and flags override it.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Allow a non-loopback listen address without a tokens file.
    #[arg(long)]
    pub insecure: bool,
    /// Idle time after the last update before the full-quality still.
    #[arg(long)]
    pub still_delay_ms: Option<u64>,
    /// Render time aimed at per interactive frame, ms (default 100; 0 = no budget): frames
    /// while the user interacts are made smaller and coarser until they fit.
    #[arg(long)]
    pub interactive_budget_ms: Option<u64>,
    /// Concurrent WebSocket sessions.
    #[arg(long)]
    pub max_sessions: Option<usize>,
    /// Renderer: auto (a hardware GPU, else the native CPU backend), gpu, cpu (also
    /// MMVI_BACKEND, config key `backend`).
    #[arg(long, value_parser = super::bench::parse_backend)]
    pub backend: Option<crate::render::backend::BackendChoice>,
    /// GPU memory for resident volumes, MiB (the CPU backend's memory counts against it too).
    #[arg(long)]
    pub gpu_budget_mib: Option<u64>,
    /// Origins besides the server's own allowed to open a WebSocket or send POST/DELETE
    /// (comma-separated, `*` for any).
    #[arg(long, value_delimiter = ',', value_name = "ORIGINS")]
    pub allowed_origins: Option<Vec<String>>,
    /// Host names accepted in the Host header besides the listen address, localhost and
    /// loopback addresses (comma-separated, `*` for any).
    #[arg(long, value_delimiter = ',', value_name = "HOSTS")]
    pub allowed_hosts: Option<Vec<String>>,
    /// Each token's frame quota: the estimated cost of the frames it is served per sliding
    /// minute, in the units of max_frame_cost (default 0 = no quota; a token's own
    /// `frame_quota_per_minute` in the tokens file overrides it).
    #[arg(long, value_name = "COST")]
    pub frame_quota_per_minute: Option<f64>,
    /// Print the resolved configuration as JSON and exit.
    #[arg(long)]
    pub print_config: bool,
}

impl ServeArgs {
    fn flags_layer(&self) -> ConfigLayer {
        ConfigLayer {
            listen: self.listen,
            data_dir: self.data_dir.clone(),
            demo: self.demo.then_some(true),
            demo_size: self.demo_size,
            tokens_file: self.tokens.clone(),
            insecure: self.insecure.then_some(true),
            still_delay_ms: self.still_delay_ms,
            interactive_budget_ms: self.interactive_budget_ms,
            max_sessions: self.max_sessions,
            backend: self.backend,
            gpu_budget_mib: self.gpu_budget_mib,
            allowed_origins: self.allowed_origins.clone(),
            allowed_hosts: self.allowed_hosts.clone(),
            frame_quota_per_minute: self.frame_quota_per_minute,
            ..Default::default()
        }
    }

    /// defaults < file < environment < flags.
    pub fn resolve(&self) -> anyhow::Result<ServiceConfig> {
        let file_path = self.config.clone().or_else(|| std::env::var_os("MMVI_CONFIG").map(PathBuf::from));
        let file = file_path.as_deref().map(ConfigLayer::from_file).transpose()?;
        let env = ConfigLayer::from_env(|k| std::env::var(k).ok())?;
        Ok(ServiceConfig::resolve(file, env, self.flags_layer())?)
    }
}

fn init_tracing() {
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info,tower_http=warn"));
    let _ = tracing_subscriber::fmt().with_env_filter(filter).with_target(false).try_init();
}

/// Ctrl-C or SIGTERM.
async fn stop_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => tracing::info!("Ctrl-C"),
        _ = term => tracing::info!("SIGTERM"),
    }
}

pub fn run(args: ServeArgs) -> anyhow::Result<()> {
    let config = args.resolve()?;
    if args.print_config {
        println!("{}", serde_json::to_string_pretty(&config)?);
        return Ok(());
    }
    init_tracing();
    let rt =
        tokio::runtime::Builder::new_multi_thread().enable_all().build().context("starting the runtime")?;
    rt.block_on(async move {
        let state = AppState::new(config, Options::default())?;
        let server = match Server::start(state.clone()).await {
            Ok(s) => s,
            Err(e) => {
                state.render.shutdown();
                return Err(e.into());
            }
        };
        // The line scripts and tests wait for.
        println!("mmvi: listening on http://{}", server.addr());
        if state.config.serves_demo() {
            // Load the demo, compile the pipelines and learn the first frame costs now, not
            // when the first user is waiting.
            tokio::spawn(crate::service::warm::warm_up(state.clone(), "demo"));
        }
        server.run_until(stop_signal()).await;
        anyhow::Ok(())
    })
}
