//! `apache-head register` (being written).

/// Arguments of `apache-head register`.
#[derive(clap::Args, Debug)]
pub struct Args {}

/// Runs `apache-head register`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("apache-head register: not yet implemented in this build")
}
