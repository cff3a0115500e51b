//! `apache-head demo` (being written).

/// Arguments of `apache-head demo`.
#[derive(clap::Args, Debug)]
pub struct Args {}

/// Runs `apache-head demo`.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("apache-head demo: not yet implemented in this build")
}
