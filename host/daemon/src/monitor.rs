//! The device monitor: a background task that pushes the soft limits to the PTU whenever
//! its link comes up, latches PTU faults and E-stops into the state machine (pausing the
//! running job), and reports devices that are lost or silent.

use std::sync::Weak;
use std::time::Duration;

use apache_analysis::planning::PtuLimits;
use apache_protocol::planner::{HeadFault, HeadState};
use apache_protocol::ptu::{Limits, PanTilt, PtuCommand, StateFlags};
use apache_protocol::units::{deg_to_mdeg, deg_to_umdeg};

use crate::devices::{Devices, LinkState, PtuError};
use crate::state::Inner;

/// How long devices may take to come up before their absence is reported.
const STARTUP_GRACE: Duration = Duration::from_secs(2);

/// The soft limits as the PTU takes them; `None` for limits with no wire form (the
/// configuration's validation refuses those before the daemon starts).
pub(crate) fn wire_limits(limits: &PtuLimits) -> Option<Limits> {
    let a = |d: f64| deg_to_mdeg(d).ok();
    let r = |d: f64| deg_to_umdeg(d).ok();
    Some(Limits {
        min: PanTilt::new(a(limits.pan_deg[0])?, a(limits.tilt_deg[0])?),
        max: PanTilt::new(a(limits.pan_deg[1])?, a(limits.tilt_deg[1])?),
        max_vel: r(limits.max_vel_deg_s)?,
        max_acc: r(limits.max_acc_deg_s2)?,
    })
}

/// Runs until the daemon is gone (it holds only a weak reference).
pub(crate) async fn run(inner: Weak<Inner>, devices: Devices, limits: PtuLimits) {
    let wire = wire_limits(&limits);
    if wire.is_none() {
        tracing::error!("soft limits have no wire form; the PTU keeps its own");
    }
    let mut limits_sent = false;
    let mut tick = tokio::time::interval(Duration::from_millis(50));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut last_ptu_fault = false;
    let started = tokio::time::Instant::now();
    loop {
        tick.tick().await;
        let Some(inner) = inner.upgrade() else { return };
        let ptu_up = devices.ptu.link_state() == LinkState::Up;
        // Devices get a moment to come up before their absence counts as a fault.
        if started.elapsed() > STARTUP_GRACE {
            inner.fault(HeadFault::PtuLost, !ptu_up, "PTU link lost");
            inner.fault(
                HeadFault::RmldLost,
                devices.rmld.link_state() != LinkState::Up,
                "RMLD silent or lost",
            );
            inner.fault(
                HeadFault::LrfLost,
                devices.lrf.link_state() != LinkState::Up,
                "LRF silent or lost",
            );
        }
        if !ptu_up {
            limits_sent = false;
            continue;
        }
        if let (false, Some(wire)) = (limits_sent, wire) {
            match devices.ptu.command(PtuCommand::SetLimits(wire)).await {
                Ok(()) => limits_sent = true,
                Err(PtuError::Nack(c)) => {
                    // Busy while moving, OutOfLimits outside the new box: retried later.
                    tracing::debug!(?c, "SetLimits refused; will retry");
                }
                Err(_) => {}
            }
        }
        if let Some((_, s)) = devices.ptu.latest() {
            let estop = s.flags.has(StateFlags::ESTOP);
            let fault = s.flags.has(StateFlags::FAULT);
            if (estop || fault) && !last_ptu_fault {
                inner.fault(
                    HeadFault::PtuFault,
                    true,
                    &format!("PTU fault {:?}", s.fault),
                );
                inner.pause_job();
                inner.set_state(if estop {
                    HeadState::EStop
                } else {
                    HeadState::Fault
                });
            }
            last_ptu_fault = estop || fault;
        }
    }
}
