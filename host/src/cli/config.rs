//! `apache-head config` (being written).

/// Arguments of `apache-head config`.
#[derive(clap::Args, Debug)]
pub struct Args {}

/// Runs `apache-head config`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("apache-head config: not yet implemented in this build")
}
