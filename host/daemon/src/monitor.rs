//! The device monitor: a background task that pushes the soft limits and the keep-out boxes
//! to the PTU whenever its link comes up, latches PTU faults and E-stops into the state
//! machine (pausing the running job), and reports devices that are lost or silent.
//!
//! The PTU's E-stop latch lives in the firmware and survives a daemon restart: a daemon
//! that starts (or reconnects) and sees `ESTOP` in the telemetry goes to `EStop` and
//! refuses motion until the operator clears it.

use std::sync::Weak;
use std::time::Duration;

use apache_analysis::planning::PtuLimits;
use apache_protocol::planner::{HeadFault, HeadState};
use apache_protocol::ptu::{self, Limits, PanTilt, PtuCommand, StateFlags, KEEP_OUT_SLOTS};
use apache_protocol::units::{deg_to_mdeg, deg_to_umdeg};

use crate::config::KeepOut;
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

/// The keep-out boxes as the PTU takes them, one per slot (`None` clears a slot); boxes
/// beyond the PTU's slots are left to the daemon's own checks.
fn wire_keep_out(boxes: &[KeepOut]) -> [Option<ptu::KeepOut>; KEEP_OUT_SLOTS] {
    if boxes.len() > KEEP_OUT_SLOTS {
        tracing::warn!(
            boxes = boxes.len(),
            slots = KEEP_OUT_SLOTS,
            "more keep-out boxes than PTU slots; the rest are enforced by the daemon only"
        );
    }
    let mut out = [None; KEEP_OUT_SLOTS];
    let a = |d: f64| deg_to_mdeg(d).ok();
    for (slot, k) in out.iter_mut().zip(boxes) {
        *slot = (|| {
            Some(ptu::KeepOut {
                min: PanTilt::new(a(k.pan_deg[0])?, a(k.tilt_deg[0])?),
                max: PanTilt::new(a(k.pan_deg[1])?, a(k.tilt_deg[1])?),
            })
        })();
        if slot.is_none() {
            tracing::error!(
                ?k,
                "keep-out box has no wire form; enforced by the daemon only"
            );
        }
    }
    out
}

/// Pushes the limits and the configured keep-out boxes; whether the PTU took all of them.
/// Unused slots are left alone (the firmware starts with none, and a box an earlier
/// configuration left is only more restrictive, gone at the PTU's next reset): clearing
/// them at every link-up would shift the start of everything after it.
async fn push_config(
    devices: &Devices,
    limits: Limits,
    boxes: &[Option<ptu::KeepOut>; KEEP_OUT_SLOTS],
) -> bool {
    let mut cmds = vec![PtuCommand::SetLimits(limits)];
    for (slot, area) in (0u8..).zip(boxes).filter(|(_, a)| a.is_some()) {
        cmds.push(PtuCommand::SetKeepOut { slot, area: *area });
    }
    for cmd in cmds {
        match devices.ptu.command(cmd).await {
            Ok(()) => {}
            Err(PtuError::Nack(c)) => {
                // Busy while moving, OutOfLimits outside the new box: retried later.
                tracing::debug!(?cmd, ?c, "PTU refused its configuration; will retry");
                return false;
            }
            Err(_) => return false,
        }
    }
    true
}

/// Runs until the daemon is gone (it holds only a weak reference).
pub(crate) async fn run(inner: Weak<Inner>, devices: Devices, limits: PtuLimits) {
    let wire = wire_limits(&limits);
    if wire.is_none() {
        tracing::error!("soft limits have no wire form; the PTU keeps its own");
    }
    let boxes = match inner.upgrade() {
        Some(i) => wire_keep_out(&i.cfg.keep_out),
        None => return,
    };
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
            limits_sent = push_config(&devices, wire, &boxes).await;
        }
        if let Some((_, s)) = devices.ptu.latest() {
            let estop = s.flags.has(StateFlags::ESTOP);
            let fault = s.flags.has(StateFlags::FAULT);
            if (estop || fault) && !last_ptu_fault {
                let detail = if fault {
                    format!("PTU fault {}", s.fault)
                } else {
                    "PTU E-stop latched".to_string()
                };
                inner.fault(HeadFault::PtuFault, true, &detail);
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
