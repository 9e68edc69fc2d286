//! The `mmvi` command line. One file per subcommand; `source.rs` holds the data-set options
//! that several subcommands share.

use clap::{Parser, Subcommand};

pub mod bench;
pub mod demo;
pub mod info;
pub mod render;
pub mod serve;
pub mod source;
pub mod transform;

#[derive(Debug, Parser)]
#[command(
    name = "mmvi",
    version,
    about = "Multimodal volume illumination: read, cluster, render and serve co-registered volumes"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Describe volumes: modalities, dims, spacing, types, ranges, the reference grid.
    Info(info::InfoArgs),
    /// The procedural demo phantom (`--export DIR` writes it as NRRD files plus a manifest).
    Demo(demo::DemoArgs),
    /// Stage 1: cluster the modalities into an ID volume + cluster table (.mmvi).
    Transform(transform::TransformArgs),
    /// Render one image.
    Render(render::RenderArgs),
    /// Benchmark renderers over a camera orbit.
    Bench(bench::BenchArgs),
    /// Run the HTTP/WebSocket service.
    Serve(serve::ServeArgs),
}

/// Exit code for bad input and failed commands.
pub const EXIT_FAILURE: u8 = 2;

/// Parses the command line, runs the command, prints errors. Returns the exit code.
pub fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Info(a) => info::run(a),
        Command::Demo(a) => demo::run(a),
        Command::Transform(a) => transform::run(a),
        Command::Render(a) => render::run(a),
        Command::Bench(a) => bench::run(a),
        Command::Serve(a) => serve::run(a),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("mmvi: error: {e:#}");
            std::process::ExitCode::from(EXIT_FAILURE)
        }
    }
}
