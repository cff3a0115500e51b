//! One module per `apache-head` subcommand.

pub mod config;
pub mod demo;
pub mod plan;
pub mod project;
pub mod register;
pub mod run;

/// Logs go to stderr (stdout carries JSON for scripts); `RUST_LOG` selects the level.
pub fn init_tracing() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
}
