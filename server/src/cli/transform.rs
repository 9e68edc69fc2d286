//! `mmvi transform`.

use clap::Args;

#[derive(Debug, Args)]
pub struct TransformArgs {}

pub fn run(_args: TransformArgs) -> anyhow::Result<()> {
    anyhow::bail!("`mmvi transform` is not implemented yet")
}
