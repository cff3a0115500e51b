//! End-to-end tests across processes and pseudo-terminals, in one test binary (each links
//! the whole stack): the demo, the simulator + daemon + client over real PTYs (an inspection,
//! faults and a `kill -9`, malformed requests, the signed link), and the client against the daemon in this
//! process. The harness is the crate's library, [`apache_tests`].

mod bad_numbers;
mod control_socket;
mod demo;
mod depth_camera;
mod estop_kill9;
mod faults_and_restart;
mod in_process;
mod malformed_requests;
mod ptu_safety;
mod pty_inspection;
mod sane_plans;
mod signed_link;

use std::path::PathBuf;
use std::sync::{Mutex, MutexGuard};

/// A fresh scratch directory for one test, under `target/tmp/e2e/`.
fn scratch(test: &str) -> PathBuf {
    apache_tests::scratch(concat!(env!("CARGO_TARGET_TMPDIR"), "/e2e"), test)
}

/// Held for the whole of each test: the tests run one at a time, as they did as separate
/// binaries. Several run simulators against the wall clock (`--realtime`, fault schedules
/// in seconds), which a CPU-heavy neighbour (the demo) would slow down.
fn one_at_a_time() -> MutexGuard<'static, ()> {
    static ONE: Mutex<()> = Mutex::new(());
    // A failed test poisons the lock; the next one need not fail for it.
    ONE.lock().unwrap_or_else(|e| e.into_inner())
}
