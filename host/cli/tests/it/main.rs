//! The crate's binaries end to end: `apache-head plan` on recorded clouds, the thermal chain
//! on rendered scenes and its confirming gas scan, and the `hil-sim` simulator's command
//! line, in one test binary.

mod bad_args;
mod demo_snapshot;
mod doc_links;
mod fusion_cli;
mod fusion_leak;
mod hil_sim_cli;
mod plan_cli;
mod replay_cli;
mod thermal_confirm;

/// A fresh scratch directory for one test, under `target/tmp/it/`.
fn scratch(test: &str) -> std::path::PathBuf {
    apache_tests::scratch(concat!(env!("CARGO_TARGET_TMPDIR"), "/it"), test)
}
