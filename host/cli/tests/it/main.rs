//! The `apache-head` tools end to end: `plan` on recorded clouds, the thermal chain on
//! rendered scenes and its confirming gas scan, in one test binary.

mod demo_snapshot;
mod fusion_cli;
mod fusion_leak;
mod plan_cli;
mod thermal_confirm;
