//! `apache-head run` (being written).

/// Arguments of `apache-head run`.
#[derive(clap::Args, Debug)]
pub struct Args {}

/// Runs `apache-head run`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("apache-head run: not yet implemented in this build")
}
