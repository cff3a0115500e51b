//! Host side of the Apache gas-inspection head: device drivers, the daemon, risk-based scan
//! planning, gas imaging and thermal/visual/depth fusion.
//!
//! Pure computation (`planning`, `fusion`) is kept apart from I/O (`devices`, `daemon`) so it
//! can be tested and benchmarked alone.
pub mod client;
pub mod daemon;
pub mod devices;
pub mod fusion;
mod parallel;
pub mod planning;
