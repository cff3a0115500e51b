//! `apache-head config`: print the default configuration, or check a file.

use std::path::PathBuf;

use anyhow::Context;
use apache_daemon::DaemonConfig;

/// Arguments of `apache-head config`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Print the default configuration (TOML).
    #[arg(long)]
    pub default: bool,
    /// Check this configuration file and print it with every default filled in.
    #[arg(long, value_name = "FILE")]
    pub check: Option<PathBuf>,
}

/// Runs `apache-head config`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let cfg = match (&args.check, args.default) {
        (Some(path), _) => {
            DaemonConfig::load(path).with_context(|| format!("checking {}", path.display()))?
        }
        (None, _) => DaemonConfig::default(),
    };
    print!("{}", cfg.to_toml());
    Ok(())
}
