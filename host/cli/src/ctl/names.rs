//! The names `apache-ctl` prints for the protocol's codes (in tables and in `--json`).
//!
//! Kept together so that they can give way to the protocol's own names in one place.

use apache_protocol::planner::{HeadFault, HeadState, JobState};

/// The name of a daemon state.
pub fn state_name(s: HeadState) -> &'static str {
    match s {
        HeadState::Idle => "idle",
        HeadState::Homing => "homing",
        HeadState::DepthScan => "depth_scan",
        HeadState::Planning => "planning",
        HeadState::GasScan => "gas_scan",
        HeadState::Paused => "paused",
        HeadState::Fault => "fault",
        HeadState::EStop => "estop",
    }
}

/// The name of a job state.
pub fn job_state_name(s: JobState) -> &'static str {
    match s {
        JobState::Running => "running",
        JobState::Resumable => "resumable",
        JobState::Done => "done",
        JobState::Aborted => "aborted",
        JobState::Failed => "failed",
    }
}

/// The names of the faults set in a `Status::faults` bit set, lowest bit first; bits
/// without a name are `fault_<code>`.
pub fn fault_names(bits: u32) -> Vec<String> {
    (1..=32u8)
        .map(HeadFault::from_u8)
        .filter(|f| bits & f.bit() != 0)
        .map(|f| match f {
            HeadFault::PtuLost => "ptu_lost".to_owned(),
            HeadFault::PtuFault => "ptu_fault".to_owned(),
            HeadFault::RmldLost => "rmld_lost".to_owned(),
            HeadFault::LrfLost => "lrf_lost".to_owned(),
            HeadFault::Journal => "journal".to_owned(),
            other => format!("fault_{}", other.to_u8()),
        })
        .collect()
}
