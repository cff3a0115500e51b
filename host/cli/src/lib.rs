//! The Apache gas-inspection head's command-line tools, shared by the crate's three binaries:
//! `apache-head` (the daemon and its offline tools, [`cli`]), `apache-ctl` (the planner's
//! client, [`ctl`]) and `hil-sim` (the simulated head behind pseudo-terminals).
//!
//! This is the only crate of the workspace with clap, anyhow and tracing-subscriber: the
//! libraries report typed errors and emit `tracing` events; the binaries decide how to show
//! them.

pub mod args;
pub mod cli;
pub mod ctl;

/// Logs go to stderr (stdout carries JSON for scripts); `RUST_LOG` selects the level, and
/// `default` (an `EnvFilter` directive such as `"warn"`) applies when it is unset or invalid.
pub fn init_tracing(default: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
}
