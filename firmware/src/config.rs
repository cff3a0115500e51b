//! Controller configuration: per-axis gains, encoder scaling, homing, safety thresholds and
//! the link settings. Everything is plain data with a [`Default`] tuned for the Apache PTU
//! (and for `hil-sim`'s plant, which models it).

use core::fmt;

use apache_protocol::ptu::{Limits, PanTilt, AXES};

/// Feedback and feedforward gains of one axis. The output is a signed duty in `-1..=1`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gains {
    /// Proportional gain, duty per degree of position error.
    pub kp: f32,
    /// Integral gain, duty per degree-second.
    pub ki: f32,
    /// Derivative gain on the velocity error, duty per degree/s.
    pub kd: f32,
    /// Velocity feedforward, duty per degree/s of reference velocity.
    pub kff_vel: f32,
    /// Acceleration feedforward, duty per degree/s² of reference acceleration.
    pub kff_acc: f32,
    /// Coulomb-friction feedforward, duty added in the direction of the reference velocity.
    pub kff_friction: f32,
    /// Largest magnitude of the integral term (anti-windup clamp), duty.
    pub i_limit: f32,
    /// Output saturation, duty (at most 1).
    pub duty_limit: f32,
}

impl Default for Gains {
    fn default() -> Self {
        // Tuned on hil-sim's default plant: 60°/s at ~70 % duty, 5 ms mechanical time constant.
        Self {
            kp: 0.9,
            ki: 12.0,
            kd: 0.0,
            // Inverse plant: duty = (ω·(N²·Kt·Ke/R + b) + Tc) / (N·Kt·V/R) per axis.
            kff_vel: 0.0111,
            kff_acc: 4.6e-5,
            kff_friction: 0.033,
            i_limit: 0.2,
            duty_limit: 0.95,
        }
    }
}

/// Homing parameters of one axis.
///
/// The home switch is a half-moon flag: active on the positive side of the home position,
/// inactive on the negative side, so its state alone says which way home lies. Homing seeks
/// the edge fast, backs off to the negative side, re-approaches slowly in the positive
/// direction and latches the encoder count at the edge as [`HomingConfig::home_position_deg`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HomingConfig {
    /// Speed of the fast edge seek, degrees per second.
    pub seek_vel: f32,
    /// Distance to back off from the edge before the slow approach, degrees.
    pub back_off_deg: f32,
    /// Speed of the slow re-approach that latches the edge, degrees per second.
    pub approach_vel: f32,
    /// Acceleration of the homing moves, degrees per second squared.
    pub acc: f32,
    /// Longest travel of one seek before homing fails, degrees.
    pub max_travel_deg: f32,
    /// Axis position assigned to the latched edge, degrees.
    pub home_position_deg: f32,
}

impl Default for HomingConfig {
    fn default() -> Self {
        Self {
            seek_vel: 40.0,
            back_off_deg: 1.5,
            approach_vel: 2.0,
            acc: 200.0,
            max_travel_deg: 370.0,
            home_position_deg: 0.0,
        }
    }
}

/// Configuration of one axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisConfig {
    /// Encoder counts per degree of axis motion (after the gearbox, quadrature included).
    pub counts_per_deg: f32,
    /// Invert the encoder sign (counts fall as the axis angle rises).
    pub invert_encoder: bool,
    /// Invert the motor direction output.
    pub invert_motor: bool,
    /// Feedback gains.
    pub gains: Gains,
    /// Homing parameters.
    pub homing: HomingConfig,
    /// Lowest angle the mechanics allow; soft limits must lie above it, degrees.
    pub mech_min_deg: f32,
    /// Highest angle the mechanics allow; soft limits must lie below it, degrees.
    pub mech_max_deg: f32,
}

impl AxisConfig {
    /// The default pan axis: ±175° mechanical range.
    pub fn pan() -> Self {
        Self {
            counts_per_deg: 1000.0,
            invert_encoder: false,
            invert_motor: false,
            gains: Gains::default(),
            homing: HomingConfig::default(),
            mech_min_deg: -175.0,
            mech_max_deg: 175.0,
        }
    }

    /// The default tilt axis: ±65° mechanical range.
    pub fn tilt() -> Self {
        let pan = Self::pan();
        // Lighter than pan: less acceleration feedforward.
        let gains = Gains {
            kff_acc: 3.2e-5,
            ..pan.gains
        };
        Self {
            mech_min_deg: -65.0,
            mech_max_deg: 65.0,
            gains,
            ..pan
        }
    }
}

/// Configuration of the whole controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Config {
    /// Pan (index 0) and tilt (index 1).
    pub axes: [AxisConfig; AXES],
    /// The envelope fixed at build (flash) time: the widest soft limits and the highest
    /// speed and acceleration the firmware ever allows. No link message widens it;
    /// `SetLimits` may only narrow within it.
    pub envelope: Limits,
    /// Soft and motion limits at start-up, within `envelope` (the host may narrow them
    /// with `SetLimits`).
    pub limits: Limits,
    /// Deceleration of controlled stops (`Stop`, watchdog, pre-empted moves), degrees/s².
    pub stop_decel: f32,
    /// Host watchdog timeout, milliseconds (0 disables the watchdog).
    pub watchdog_ms: u32,
    /// `State` telemetry rate at start-up, Hz (0 = only on `GetState`).
    pub telemetry_hz: u16,
    /// CAN node id of this PTU.
    pub node_id: u8,
    /// Following error that faults the axis, degrees.
    pub following_error_deg: f32,
    /// Duty magnitude above which the stall detector watches the encoder.
    pub stall_duty: f32,
    /// Time the encoder may stay still while driven above `stall_duty`, milliseconds.
    pub stall_ms: u32,
    /// Encoder motion (counts) that proves the axis is not stalled.
    pub stall_counts: u32,
    /// Position error below which a finished move reports `AT_TARGET`, degrees.
    pub at_target_deg: f32,
    /// The PTU link's shared key, provisioned at build (flash) time. With a key, every
    /// serial frame must be signed by the host (`PTU_HOST_LINK_ID`) and newer than the
    /// last accepted one, and CAN carries only stops and `GetState`; without one, the
    /// links are open to any writer (today's behaviour).
    pub link_key: Option<LinkKey>,
    /// Shortest time between two writes of the signed link's replay floor to the
    /// non-volatile store, milliseconds (flash wear; frames accepted in the last interval
    /// before a reset may be accepted once more after it).
    pub nv_persist_ms: u32,
}

/// The PTU link's 32-byte shared key as the firmware holds it (plain bytes, so
/// [`Config`] stays `Copy`); `Debug` does not print it.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct LinkKey(pub [u8; 32]);

impl fmt::Debug for LinkKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("LinkKey(<redacted>)")
    }
}

impl Default for Config {
    fn default() -> Self {
        Self {
            axes: [AxisConfig::pan(), AxisConfig::tilt()],
            envelope: Limits::default(),
            limits: Limits::default(),
            stop_decel: 1000.0,
            watchdog_ms: 250,
            telemetry_hz: 100,
            node_id: 1,
            following_error_deg: 1.0,
            stall_duty: 0.5,
            stall_ms: 100,
            stall_counts: 20,
            at_target_deg: 0.01,
            link_key: None,
            nv_persist_ms: 1000,
        }
    }
}

/// Why a [`Config`] (or the limits of a `SetLimits` command) was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum ConfigError {
    /// Encoder scaling is zero, negative or not finite.
    CountsPerDeg,
    /// A gain, speed or threshold is negative or not finite.
    Parameter,
    /// The soft limits are empty or lie outside the mechanical range.
    Limits,
    /// The limits are wider (or faster) than the build-time envelope.
    Envelope,
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ConfigError::CountsPerDeg => f.write_str("encoder counts per degree must be positive"),
            ConfigError::Parameter => f.write_str("a gain, speed or threshold is invalid"),
            ConfigError::Limits => f.write_str("soft limits empty or outside the mechanical range"),
            ConfigError::Envelope => f.write_str("limits wider than the build-time envelope"),
        }
    }
}

impl core::error::Error for ConfigError {}

fn finite_nonneg(x: f32) -> bool {
    x.is_finite() && x >= 0.0
}

fn finite_pos(x: f32) -> bool {
    x.is_finite() && x > 0.0
}

impl Config {
    /// Checks every parameter; the controller only runs with a valid configuration.
    pub fn validate(&self) -> Result<(), ConfigError> {
        for ax in &self.axes {
            if !finite_pos(ax.counts_per_deg) {
                return Err(ConfigError::CountsPerDeg);
            }
            let g = &ax.gains;
            let h = &ax.homing;
            let ok = [
                g.kp,
                g.ki,
                g.kd,
                g.kff_vel,
                g.kff_acc,
                g.kff_friction,
                g.i_limit,
            ]
            .into_iter()
            .all(finite_nonneg)
                && finite_pos(g.duty_limit)
                && g.duty_limit <= 1.0
                && [h.seek_vel, h.approach_vel, h.acc, h.max_travel_deg]
                    .into_iter()
                    .all(finite_pos)
                && finite_nonneg(h.back_off_deg)
                && h.home_position_deg.is_finite()
                && ax.mech_min_deg.is_finite()
                && ax.mech_max_deg.is_finite()
                && ax.mech_min_deg < ax.mech_max_deg;
            if !ok {
                return Err(ConfigError::Parameter);
            }
        }
        let ok = finite_pos(self.stop_decel)
            && finite_pos(self.following_error_deg)
            && finite_pos(self.stall_duty)
            && finite_pos(self.at_target_deg);
        if !ok {
            return Err(ConfigError::Parameter);
        }
        self.check_mechanical(&self.envelope)?;
        // The keep-out guard brakes at `stop_decel`; it must out-brake every planned move.
        if umdeg(self.envelope.max_acc) > self.stop_decel {
            return Err(ConfigError::Parameter);
        }
        self.check_limits(&self.limits)
    }

    /// Checks that `limits` are non-empty, inside the mechanical range, have non-zero
    /// motion limits and lie within the build-time envelope.
    pub fn check_limits(&self, limits: &Limits) -> Result<(), ConfigError> {
        self.check_mechanical(limits)?;
        let e = &self.envelope;
        let within = limits.min.pan >= e.min.pan
            && limits.min.tilt >= e.min.tilt
            && limits.max.pan <= e.max.pan
            && limits.max.tilt <= e.max.tilt
            && limits.max_vel <= e.max_vel
            && limits.max_acc <= e.max_acc;
        if within {
            Ok(())
        } else {
            Err(ConfigError::Envelope)
        }
    }

    /// Checks that `limits` are non-empty, inside the mechanical range and have non-zero
    /// motion limits.
    fn check_mechanical(&self, limits: &Limits) -> Result<(), ConfigError> {
        let [pan, tilt] = &self.axes;
        let inside = |lo: i32, hi: i32, ax: &AxisConfig| {
            let (lo, hi) = (mdeg(lo), mdeg(hi));
            lo < hi && lo >= ax.mech_min_deg && hi <= ax.mech_max_deg
        };
        if inside(limits.min.pan, limits.max.pan, pan)
            && inside(limits.min.tilt, limits.max.tilt, tilt)
            && limits.max_vel > 0
            && limits.max_acc > 0
        {
            Ok(())
        } else {
            Err(ConfigError::Limits)
        }
    }
}

/// Millidegrees to degrees.
pub(crate) fn mdeg(v: i32) -> f32 {
    v as f32 * 1e-3
}

/// Unsigned millidegrees to degrees.
pub(crate) fn umdeg(v: u32) -> f32 {
    v as f32 * 1e-3
}

/// Degrees to millidegrees, rounded and saturated (`as` saturates; NaN becomes 0).
pub(crate) fn to_mdeg(deg: f32) -> i32 {
    let x = deg * 1000.0;
    (if x >= 0.0 { x + 0.5 } else { x - 0.5 }) as i32
}

/// The soft limits of axis `i` in degrees, `(min, max)`.
pub(crate) fn axis_limits(l: &Limits, i: usize) -> (f32, f32) {
    (mdeg(l.min.axis(i)), mdeg(l.max.axis(i)))
}

/// Pairs from per-axis millidegrees.
pub(crate) fn pan_tilt(v: [f32; AXES]) -> PanTilt {
    let [p, t] = v;
    PanTilt::new(to_mdeg(p), to_mdeg(t))
}
