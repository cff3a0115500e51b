//! The motion gate: the one place every head motion passes on its way to the PTU.
//!
//! [`Motion`] holds the PTU handle and the [`Safety`] limits. Plans are made safe by
//! [`Motion::secure`] (soft limits and keep-outs: sweeps clipped, slews routed), slews flown
//! later are routed by [`Motion::route`], and every command that moves the head leaves
//! through [`Motion::home`], [`Motion::move_to`], [`Motion::sweep`] or
//! [`Motion::queue_sweep`]. A check added to
//! those methods (keep-outs at command time, the E-stop latch, a signed plan) therefore
//! covers every path below.
//!
//! Paths that move the head, and what they pass (every one of them uses the limits and
//! keep-outs of the configuration the daemon runs with now, not those a job started with):
//! - fresh jobs (risk, raster, confirm): the plan through `secure` from the current pose,
//!   journaled, then each segment flown with `route` + `move_to` / `sweep`;
//! - the depth scan of a risk job: its rows through `secure` (not journaled as a plan);
//! - resume: the part of the journaled plan not yet flown (splices included) through
//!   `secure` again from the pose the head is at, journaled as a splice; sweep length the
//!   current limits and keep-outs remove is work dropped, and the job ends `incomplete`;
//! - the remainder of an interrupted sweep: through `secure` before it is spliced in;
//! - refinement: the refiner's segments through `secure` from the last sample's pose; one
//!   that cannot be made safe is dropped and noted (the job ends `incomplete`);
//! - `GoTo`: the target through [`Safety::check_point`] and `route`, then `move_to` per leg;
//! - homing (the `Home` request, a job that finds the PTU unhomed): `home`. The firmware
//!   picks the path (each axis seeks its home flag); before homing the pose is not known, so
//!   no keep-out check can apply to it.
//!
//! On top of the plan checks, [`Motion::move_to`], [`Motion::sweep`] and
//! [`Motion::queue_sweep`] check each command as it leaves (target and straight leg for a
//! move; the whole sweep, ramps included, and the leg to its ramp-in, from the current pose
//! or, for a queued sweep, from the ramp-out of the sweep before it): a command that would
//! enter a keep-out or leave the limits is refused with [`MotionError::Unsafe`] and never
//! reaches the PTU, whatever the caller. The firmware checks a queued sweep the same way
//! and also the blended turn into it (soft limits, keep-outs), flying a stop instead of a
//! turn that does not fit.
//!
//! No command checks the daemon's E-stop latch itself: requests that move the head are
//! refused unless the head is `Idle`, a job pauses at its checkpoint before each segment and
//! within 50 ms while flying one, and `GoTo` and homing stop when their task is aborted.

use std::time::Duration;

use apache_analysis::planning::{path, PtuLimits, Segment};
use apache_protocol::ptu::{NackCode, PanTilt, PtuCommand, PtuState, StateFlags};
use apache_protocol::units::{deg_to_umdeg, UnitError};
use tokio::time::Instant;

use crate::devices::{Ptu, PtuError};
use crate::safety::{dist, Safety, SafetyError};

/// Why the gate did not pass a motion command on.
#[derive(Debug, thiserror::Error)]
pub(crate) enum MotionError {
    /// The PTU (or its link) failed the command.
    #[error(transparent)]
    Ptu(#[from] PtuError),
    /// The command would leave the limits or enter a keep-out; it was not sent.
    #[error("refused by the motion gate: {0}")]
    Unsafe(#[from] SafetyError),
}

/// How long homing may take before it counts as failed.
pub(crate) const HOMING_TIMEOUT: Duration = Duration::from_secs(180);

/// The pose `[pan, tilt]` of a telemetry sample, degrees.
pub(crate) fn pose_of(s: &PtuState) -> [f64; 2] {
    let (p, t) = s.position.to_deg();
    [p, t]
}

/// A value with no wire form (NaN, beyond the wire unit) is refused here, before the wire,
/// as the firmware would refuse an impossible target.
fn unrepresentable(e: UnitError) -> PtuError {
    tracing::warn!(error = %e, "motion value has no wire form; refused");
    PtuError::Nack(NackCode::OutOfLimits)
}

/// The PTU seen through the safety limits (cheap to clone: a handle and the limits).
#[derive(Clone)]
pub(crate) struct Motion {
    ptu: Ptu,
    safety: Safety,
}

impl Motion {
    /// The gate over `ptu` with `safety`'s limits and keep-outs.
    pub fn new(ptu: Ptu, safety: Safety) -> Self {
        Self { ptu, safety }
    }

    /// The limits and keep-out zones.
    pub fn safety(&self) -> &Safety {
        &self.safety
    }

    /// The soft limits and dynamics.
    pub fn limits(&self) -> &PtuLimits {
        &self.safety.limits
    }

    /// The PTU's speed limit on the wire, µ°/s (the configuration's validation checked that
    /// it fits; `u32::MAX` would only ever pass the firmware's own limit check).
    pub fn max_vel(&self) -> u32 {
        deg_to_umdeg(self.safety.limits.max_vel_deg_s).unwrap_or(u32::MAX)
    }

    /// The newest pose, degrees (`None` before the first telemetry).
    pub fn pose(&self) -> Option<[f64; 2]> {
        self.ptu.latest().map(|(_, s)| pose_of(&s))
    }

    /// The pose at host time `t`, interpolated from telemetry.
    pub fn pose_at(&self, t: Instant) -> Option<[f64; 2]> {
        self.ptu.pose_at(t)
    }

    /// Whether the newest telemetry says the PTU is homed.
    pub fn homed(&self) -> bool {
        self.ptu
            .latest()
            .is_some_and(|(_, s)| s.flags.has(StateFlags::HOMED))
    }

    /// Makes a plan safe from `start` (see [`Safety::secure_plan`]): the seam every planned
    /// motion passes before it is flown (the module docs list what bypasses it).
    pub fn secure(&self, segs: &[Segment], start: [f64; 2]) -> Result<Vec<Segment>, SafetyError> {
        self.safety.secure_plan(segs, start)
    }

    /// Waypoints of a slew from `from` to `to` around the keep-outs (see [`Safety::route`]).
    pub fn route(&self, from: [f64; 2], to: [f64; 2]) -> Result<Vec<[f64; 2]>, SafetyError> {
        self.safety.route(from, to)
    }

    /// Starts homing.
    pub async fn home(&self) -> Result<(), PtuError> {
        self.ptu.command(PtuCommand::Home).await
    }

    /// Checks a straight leg from the current pose to `p`: `p` inside the limits and out
    /// of every box, the leg crossing no box (a head already inside one may leave it).
    fn check_leg(&self, p: [f64; 2]) -> Result<(), SafetyError> {
        self.safety.check_point(p)?;
        match self.pose() {
            Some(here) if !self.safety.leg_clear(here, p) => {
                Err(SafetyError::InKeepOut(p[0], p[1]))
            }
            _ => Ok(()),
        }
    }

    /// Commands a synchronised move to `p` at up to `max_vel` µ°/s and the limit's
    /// acceleration, once the target and the straight leg there are checked.
    pub async fn move_to(&self, p: [f64; 2], max_vel: u32) -> Result<(), MotionError> {
        self.check_leg(p)?;
        let cmd = PtuCommand::MoveTo {
            target: PanTilt::from_deg(p[0], p[1]).map_err(unrepresentable)?,
            max_vel,
            max_acc: deg_to_umdeg(self.safety.limits.max_acc_deg_s2).map_err(unrepresentable)?,
            sync: true,
        };
        Ok(self.ptu.command(cmd).await?)
    }

    /// Commands a constant-velocity sweep `from`→`to` at `velocity_deg_s` (the firmware
    /// adds the ramps) once the whole flight, ramps and the leg to the ramp-in included, is
    /// checked.
    pub async fn sweep(
        &self,
        from: [f64; 2],
        to: [f64; 2],
        velocity_deg_s: f64,
    ) -> Result<(), MotionError> {
        let v = velocity_deg_s.min(self.safety.limits.max_vel_deg_s);
        let (ramp_in, ramp_out) = path::ramp_points(from, to, v, &self.safety.limits);
        self.check_leg(ramp_in)?;
        self.safety.check_point(ramp_out)?;
        if !self.safety.leg_clear(ramp_in, ramp_out) {
            return Err(SafetyError::InKeepOut(from[0], from[1]).into());
        }
        let cmd = PtuCommand::Sweep {
            from: PanTilt::from_deg(from[0], from[1]).map_err(unrepresentable)?,
            to: PanTilt::from_deg(to[0], to[1]).map_err(unrepresentable)?,
            velocity: deg_to_umdeg(velocity_deg_s).map_err(unrepresentable)?,
        };
        Ok(self.ptu.command(cmd).await?)
    }

    /// Queues a constant-velocity sweep `from`→`to` at `velocity_deg_s` behind the sweep in
    /// flight, whose ramp-out point is `after` (the PTU blends the two lines, or stops at
    /// `after` and approaches this one from rest): checked as a sweep flown from `after`,
    /// its ramps and the straight leg from `after` to its ramp-in included.
    pub async fn queue_sweep(
        &self,
        after: [f64; 2],
        from: [f64; 2],
        to: [f64; 2],
        velocity_deg_s: f64,
    ) -> Result<(), MotionError> {
        let v = velocity_deg_s.min(self.safety.limits.max_vel_deg_s);
        let (ramp_in, ramp_out) = path::ramp_points(from, to, v, &self.safety.limits);
        self.safety.check_point(ramp_in)?;
        self.safety.check_point(ramp_out)?;
        if !self.safety.leg_clear(after, ramp_in) || !self.safety.leg_clear(ramp_in, ramp_out) {
            return Err(SafetyError::InKeepOut(from[0], from[1]).into());
        }
        let cmd = PtuCommand::QueueSweep {
            from: PanTilt::from_deg(from[0], from[1]).map_err(unrepresentable)?,
            to: PanTilt::from_deg(to[0], to[1]).map_err(unrepresentable)?,
            velocity: deg_to_umdeg(v).map_err(unrepresentable)?,
        };
        Ok(self.ptu.command(cmd).await?)
    }

    /// Whether the newest telemetry says the PTU is moving.
    pub fn moving(&self) -> bool {
        self.ptu
            .latest()
            .is_some_and(|(_, s)| s.flags.has(StateFlags::MOVING))
    }

    /// Whether the newest telemetry says the PTU is in a blended turn between two sweeps.
    pub fn turning(&self) -> bool {
        self.ptu
            .latest()
            .is_some_and(|(_, s)| s.flags.has(StateFlags::TURN))
    }

    /// Waits until telemetry newer than `after` shows the head past the end `to` of the
    /// sweep from `from` (within `tol` degrees along it), or `timeout` passes.
    pub async fn wait_past(
        &self,
        after: Instant,
        timeout: Duration,
        from: [f64; 2],
        to: [f64; 2],
        tol: f64,
    ) -> Result<(), PtuError> {
        let len = dist(from, to).max(1e-9);
        let u = [(to[0] - from[0]) / len, (to[1] - from[1]) / len];
        self.ptu
            .wait_for(after, timeout, |s| {
                let p = pose_of(s);
                (p[0] - from[0]) * u[0] + (p[1] - from[1]) * u[1] >= len - tol
            })
            .await
            .map(|_| ())
    }

    /// Stops any motion (never refused by the gate).
    pub async fn stop(&self) -> Result<(), PtuError> {
        self.ptu.command(PtuCommand::Stop).await
    }

    /// Waits until telemetry newer than `after` shows the PTU at rest within `tol` degrees
    /// of `p`, or `timeout` passes ([`PtuError::Timeout`]).
    pub async fn wait_at(
        &self,
        after: Instant,
        timeout: Duration,
        p: [f64; 2],
        tol: f64,
    ) -> Result<(), PtuError> {
        self.ptu
            .wait_for(after, timeout, |s| {
                !s.flags.has(StateFlags::MOVING) && dist(pose_of(s), p) < tol
            })
            .await
            .map(|_| ())
    }

    /// Waits until the PTU reports homed and neither homing nor moving.
    pub async fn wait_homed(&self, timeout: Duration) -> Result<(), PtuError> {
        let t0 = Instant::now();
        self.ptu
            .wait_for(t0, timeout, |s| {
                s.flags.has(StateFlags::HOMED)
                    && !s.flags.has(StateFlags::HOMING)
                    && !s.flags.has(StateFlags::MOVING)
            })
            .await
            .map(|_| ())
    }
}
