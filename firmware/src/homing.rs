//! Homing of one axis against its half-moon home flag: seek the edge, brake, back off to
//! the negative side, re-approach slowly and latch the encoder at the edge.
//!
//! The controller owns the sequence (mode, fault on failure, the homed flag); this module
//! moves one axis through its phases, one control period at a time.

use apache_protocol::ptu::{Limits, AXES};
use libm::fabsf;

use crate::axis::{AxisMotion, AxisState};
use crate::config::axis_limits;
use crate::trajectory::{ScaledProfile, Trapezoid};

/// Phase of one axis's homing sequence.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum HomePhase {
    /// Fast seek of the switch edge in direction `dir` (±1), starting from `start`.
    Seek { dir: f32, start: f32, initial: bool },
    /// Braking after the edge was found at `edge`.
    Brake { edge: f32 },
    /// Backing off to the negative side of the edge.
    BackOff,
    /// Slow approach in the positive direction, starting from `start`.
    Approach { start: f32 },
    /// Edge latched; braking to a stop.
    Latched,
    /// This axis is done.
    Done,
}

/// Homing of an axis failed: switch not found within the travel, a limit hit, or the flag
/// where it cannot be.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct HomingFailed;

/// Starts homing `ax`: the seek towards the flag edge, and its first phase.
pub(crate) fn start(ax: &mut AxisState) -> HomePhase {
    let on = ax.inputs.home;
    // Half-moon flag: active on the positive side, so seek negative when active.
    let dir = if on { -1.0 } else { 1.0 };
    let h = ax.cfg.homing;
    ax.motion = AxisMotion::Ramp {
        target: dir * h.seek_vel,
        acc: h.acc,
    };
    HomePhase::Seek {
        dir,
        start: ax.pos,
        initial: on,
    }
}

/// Advances the homing of `ax` by one control period (after its inputs were sampled).
pub(crate) fn step(ax: &mut AxisState, ph: &mut HomePhase) -> Result<(), HomingFailed> {
    let h = ax.cfg.homing;
    match *ph {
        HomePhase::Seek {
            dir,
            start,
            initial,
        } => {
            if ax.inputs.home != initial {
                *ph = HomePhase::Brake { edge: ax.pos };
                ax.motion = AxisMotion::Ramp {
                    target: 0.0,
                    acc: h.acc,
                };
            } else if fabsf(ax.pos - start) > h.max_travel_deg
                || (dir > 0.0 && ax.inputs.limit_pos)
                || (dir < 0.0 && ax.inputs.limit_neg)
            {
                return Err(HomingFailed);
            }
        }
        HomePhase::Brake { edge } => {
            if ax.reference.vel == 0.0 {
                let target = edge - h.back_off_deg;
                let d = target - ax.reference.pos;
                let profile = Trapezoid::new(fabsf(d), h.seek_vel, h.acc).ok_or(HomingFailed)?;
                let p = ScaledProfile {
                    start: ax.reference.pos,
                    scale: if d >= 0.0 { 1.0 } else { -1.0 },
                    profile,
                };
                ax.motion = AxisMotion::Profile { p, t_us: 0 };
                *ph = HomePhase::BackOff;
            }
        }
        HomePhase::BackOff => {
            if matches!(ax.motion, AxisMotion::Hold) {
                if ax.inputs.home {
                    return Err(HomingFailed);
                }
                *ph = HomePhase::Approach { start: ax.pos };
                ax.motion = AxisMotion::Ramp {
                    target: h.approach_vel,
                    acc: h.acc,
                };
            }
        }
        HomePhase::Approach { start } => {
            if ax.inputs.home {
                // Latch: this count is the home position. Shift the reference with the
                // frame so the servo sees no jump.
                let home_counts = (h.home_position_deg * ax.cfg.counts_per_deg) as i32;
                let new_zero = ax.counts.wrapping_sub(home_counts);
                let shift = new_zero.wrapping_sub(ax.zero_counts) as f32 / ax.cfg.counts_per_deg;
                ax.zero_counts = new_zero;
                ax.pos -= shift;
                ax.reference.pos -= shift;
                ax.motion = AxisMotion::Ramp {
                    target: 0.0,
                    acc: h.acc,
                };
                *ph = HomePhase::Latched;
            } else if fabsf(ax.pos - start) > 4.0 * h.back_off_deg + 1.0 {
                return Err(HomingFailed);
            }
        }
        HomePhase::Latched => {
            if ax.reference.vel == 0.0 {
                ax.motion = AxisMotion::Hold;
                *ph = HomePhase::Done;
            }
        }
        HomePhase::Done => {}
    }
    Ok(())
}

/// Ends a successful homing: every reference inside the soft `limits`.
pub(crate) fn finish(axes: &mut [AxisState; AXES], limits: &Limits) {
    // Braking after the latch carries an axis past its home position by
    // approach_vel² / 2·acc (hundredths of a degree); with the home position on a soft
    // limit (allowed) that is outside it. The reference steps back onto the limit, a step
    // the servo takes in a few milliseconds.
    for (i, ax) in axes.iter_mut().enumerate() {
        let (lo, hi) = axis_limits(limits, i);
        if lo <= hi {
            ax.reference.pos = ax.reference.pos.clamp(lo, hi);
        }
    }
}
