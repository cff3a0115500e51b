//! The runtime state of one axis: its reference and how it moves, the measurement, and the
//! per-axis halves of the control period (velocity estimate and servo loop).

use libm::fabsf;

use crate::config::AxisConfig;
use crate::hw::AxisInputs;
use crate::trajectory::{Blend, Reference, ScaledProfile};

/// Time constant of the velocity estimate's low-pass filter, seconds.
const VEL_FILTER_TAU: f32 = 0.003;

/// How one axis's reference moves.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum AxisMotion {
    /// Hold the reference position.
    Hold,
    /// Follow a planned profile; `t_us` is the time since it started.
    Profile { p: ScaledProfile, t_us: u32 },
    /// Velocity ramp towards `target` at `acc` (jog, stop, homing seeks).
    Ramp { target: f32, acc: f32 },
    /// Follow a blended turn between two sweeps; `t_us` is the time since it started. It
    /// ends moving (at the next sweep's speed), so it holds its end until the next pass
    /// takes over.
    Turn { c: Blend, t_us: u32 },
}

/// Per-axis runtime state.
#[derive(Debug, Clone, Copy)]
pub(crate) struct AxisState {
    pub(crate) cfg: AxisConfig,
    pub(crate) reference: Reference,
    pub(crate) motion: AxisMotion,
    /// Encoder count (sign-corrected) that corresponds to 0°.
    pub(crate) zero_counts: i32,
    pub(crate) counts: i32,
    pub(crate) pos: f32,
    pub(crate) vel: f32,
    pub(crate) integral: f32,
    pub(crate) duty: f32,
    pub(crate) stall_anchor: i32,
    pub(crate) stall_us: u32,
    pub(crate) inputs: AxisInputs,
    pub(crate) prev_inputs: AxisInputs,
    /// A soft limit constrained this axis's ramp in the last step.
    pub(crate) at_soft_limit: bool,
}

impl AxisState {
    pub(crate) fn new(cfg: AxisConfig) -> Self {
        Self {
            cfg,
            reference: Reference::default(),
            motion: AxisMotion::Hold,
            zero_counts: 0,
            counts: 0,
            pos: 0.0,
            vel: 0.0,
            integral: 0.0,
            duty: 0.0,
            stall_anchor: 0,
            stall_us: 0,
            inputs: AxisInputs::default(),
            prev_inputs: AxisInputs::default(),
            at_soft_limit: false,
        }
    }

    /// Sign-corrected raw encoder count.
    fn signed_counts(&self, raw: i32) -> i32 {
        if self.cfg.invert_encoder {
            raw.wrapping_neg()
        } else {
            raw
        }
    }

    fn counts_to_deg(&self, c: i32) -> f32 {
        c.wrapping_sub(self.zero_counts) as f32 / self.cfg.counts_per_deg
    }

    /// Whether the reference is at rest with nothing planned.
    pub(crate) fn idle(&self) -> bool {
        self.reference.vel == 0.0
            && !matches!(
                self.motion,
                AxisMotion::Profile { .. } | AxisMotion::Turn { .. }
            )
    }

    /// Snaps the reference onto the measurement (after a fault, before re-enabling).
    pub(crate) fn reset_to_measured(&mut self) {
        self.reference = Reference {
            pos: self.pos,
            vel: 0.0,
            acc: 0.0,
        };
        self.motion = AxisMotion::Hold;
        self.integral = 0.0;
        self.duty = 0.0;
        self.stall_us = 0;
        self.stall_anchor = self.counts;
    }

    /// Position and filtered velocity from the sampled encoder count; `first` (or no elapsed
    /// time) only sets the position, as there is no velocity from an unknown past.
    pub(crate) fn estimate(&mut self, dt: f32, first: bool) {
        let c = self.signed_counts(self.inputs.counts);
        let delta = c.wrapping_sub(self.counts);
        self.counts = c;
        self.pos = self.counts_to_deg(c);
        if first || dt <= 0.0 {
            return;
        }
        let v_raw = delta as f32 / self.cfg.counts_per_deg / dt;
        let alpha = dt / (VEL_FILTER_TAU + dt);
        self.vel += alpha * (v_raw - self.vel);
    }

    /// One period of the PID loop with feedforward: sets `duty` from the reference.
    pub(crate) fn servo(&mut self, dt: f32) {
        let g = self.cfg.gains;
        let r = self.reference;
        let e = r.pos - self.pos;
        let friction = if r.vel > 0.0 {
            g.kff_friction
        } else if r.vel < 0.0 {
            -g.kff_friction
        } else {
            0.0
        };
        let ff = g.kff_vel * r.vel + g.kff_acc * r.acc + friction;
        let pd = g.kp * e + g.kd * (r.vel - self.vel);
        let unsat = ff + pd + self.integral;
        // Anti-windup: integrate only when the output is not saturated in the direction
        // the error pushes.
        let saturated = fabsf(unsat) >= g.duty_limit && (unsat > 0.0) == (e > 0.0);
        if !saturated {
            self.integral = (self.integral + g.ki * e * dt).clamp(-g.i_limit, g.i_limit);
        }
        self.duty = (ff + pd + self.integral).clamp(-g.duty_limit, g.duty_limit);
    }
}
