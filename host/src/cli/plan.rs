//! `apache-head plan` (being written).

/// Arguments of `apache-head plan`.
#[derive(clap::Args, Debug)]
pub struct Args {}

/// Runs `apache-head plan`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("apache-head plan: not yet implemented in this build")
}
