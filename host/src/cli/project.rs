//! `apache-head project` (being written).

/// Arguments of `apache-head project`.
#[derive(clap::Args, Debug)]
pub struct Args {}

/// Runs `apache-head project`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("apache-head project: not yet implemented in this build")
}
