//! PTU link: the messages between the host daemon and the PTU firmware.
//!
//! The host sends [`PtuCommand`]s; the firmware answers every command with a [`PtuReply::Ack`]
//! or a typed [`PtuReply::Nack`] that names the sequence number of the command's frame, and
//! sends [`PtuReply::State`] telemetry at the configured rate. Over serial the messages travel
//! in [`crate::frame`] frames; over CAN they use the mapping in [`crate::can`].
//!
//! Units: angles in millidegrees (`i32`), rates in millidegrees per second, accelerations in
//! millidegrees per second squared, time in microseconds since the firmware started
//! (see [`crate::units`]). Axis 0 is pan, axis 1 is tilt.
//!
//! Nothing in this module panics: codes unknown on the wire decode to `Unknown(u8)` variants
//! and encode back to the same byte.

use postcard::experimental::max_size::MaxSize;
use serde::{Deserialize, Serialize};

/// Number of axes of the PTU (pan, tilt).
pub const AXES: usize = 2;

/// A pan/tilt pair of millidegree angles.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, MaxSize)]
pub struct PanTilt {
    /// Pan angle, millidegrees (positive = left, towards +y).
    pub pan: i32,
    /// Tilt angle, millidegrees (positive = up).
    pub tilt: i32,
}

impl PanTilt {
    /// A pair from two millidegree values.
    pub const fn new(pan: i32, tilt: i32) -> Self {
        Self { pan, tilt }
    }

    /// A pair from degrees, rounded to millidegrees; NaN, infinities and angles beyond the
    /// `i32` millidegree range are refused.
    pub fn from_deg(pan_deg: f64, tilt_deg: f64) -> Result<Self, crate::units::UnitError> {
        Ok(Self {
            pan: crate::units::deg_to_mdeg(pan_deg)?,
            tilt: crate::units::deg_to_mdeg(tilt_deg)?,
        })
    }

    /// The pair in degrees, `(pan, tilt)`.
    pub fn to_deg(self) -> (f64, f64) {
        (
            crate::units::mdeg_to_deg(self.pan),
            crate::units::mdeg_to_deg(self.tilt),
        )
    }

    /// The value of axis `i` (0 = pan, anything else = tilt).
    pub const fn axis(self, i: usize) -> i32 {
        if i == 0 {
            self.pan
        } else {
            self.tilt
        }
    }
}

/// Soft limits and motion limits of both axes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
pub struct Limits {
    /// Lowest allowed angle per axis, millidegrees.
    pub min: PanTilt,
    /// Highest allowed angle per axis, millidegrees.
    pub max: PanTilt,
    /// Highest allowed speed of either axis, millidegrees per second.
    pub max_vel: u32,
    /// Highest allowed acceleration of either axis, millidegrees per second squared.
    pub max_acc: u32,
}

impl Default for Limits {
    /// The PTU's factory limits: pan ±170°, tilt −60°..+60°, 60°/s, 120°/s².
    fn default() -> Self {
        Self {
            min: PanTilt::new(-170_000, -60_000),
            max: PanTilt::new(170_000, 60_000),
            max_vel: 60_000,
            max_acc: 120_000,
        }
    }
}

impl Limits {
    /// Whether `p` lies within the soft limits on both axes (inclusive).
    pub const fn contains(&self, p: PanTilt) -> bool {
        p.pan >= self.min.pan
            && p.pan <= self.max.pan
            && p.tilt >= self.min.tilt
            && p.tilt <= self.max.tilt
    }
}

/// Number of keep-out slots of the firmware ([`PtuCommand::SetKeepOut`]).
pub const KEEP_OUT_SLOTS: usize = 4;

/// A keep-out box in joint space: the head's reference never enters its interior.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
pub struct KeepOut {
    /// Lowest corner (pan, tilt), millidegrees.
    pub min: PanTilt,
    /// Highest corner (pan, tilt), millidegrees.
    pub max: PanTilt,
}

impl KeepOut {
    /// Whether `p` lies strictly inside the box (its edges are allowed).
    pub const fn contains(&self, p: PanTilt) -> bool {
        p.pan > self.min.pan
            && p.pan < self.max.pan
            && p.tilt > self.min.tilt
            && p.tilt < self.max.tilt
    }
}

/// A command from the host to the PTU firmware.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
pub enum PtuCommand {
    /// Point-to-point move of both axes; with `sync` both axes arrive at the same time.
    MoveTo {
        /// Target angles.
        target: PanTilt,
        /// Speed limit per axis, millidegrees per second (clamped to the configured limit).
        max_vel: u32,
        /// Acceleration limit per axis, millidegrees per second squared (clamped likewise).
        max_acc: u32,
        /// Synchronise the axes so both arrive together.
        sync: bool,
    },
    /// A constant-velocity straight segment from `from` to `to` (the primitive of a scan
    /// line). The firmware ramps up before `from` and down after `to`, so the whole segment is
    /// flown at `velocity`; the ramps must themselves stay inside the soft limits.
    Sweep {
        /// Start of the constant-velocity part.
        from: PanTilt,
        /// End of the constant-velocity part.
        to: PanTilt,
        /// Angular speed along the segment, millidegrees per second.
        velocity: u32,
    },
    /// Constant velocity per axis until the next command (jogging); stops at the soft limits.
    Velocity {
        /// Pan rate, millidegrees per second.
        pan: i32,
        /// Tilt rate, millidegrees per second.
        tilt: i32,
    },
    /// Controlled stop of both axes at the configured deceleration.
    Stop,
    /// Run the homing sequence (seek home switch, back off, index).
    Home,
    /// Narrow the soft and motion limits within the envelope fixed in the firmware's
    /// build configuration; a request wider than the envelope is refused (`OutOfLimits`).
    SetLimits(Limits),
    /// Clear a latched fault, including a released E-stop input (refused while the cause is
    /// still present); never clears the latch of an [`PtuCommand::EStop`] command.
    ClearFault,
    /// Feeds the host watchdog of controller session `session`: the first heartbeat after
    /// power-up or after the watchdog tripped opens the session; later heartbeats with
    /// another id are refused (`NoSession`) and feed nothing.
    Heartbeat {
        /// Session id the controller picked at start.
        session: u32,
    },
    /// Ask for one `State` reply now.
    GetState,
    /// Set the `State` telemetry rate in Hz (0 = only on `GetState`).
    SetTelemetryRate {
        /// Telemetry rate, Hz.
        hz: u16,
    },
    /// Set (`Some`) or clear (`None`) keep-out slot `slot` (`0..KEEP_OUT_SLOTS`); refused
    /// while moving (`Busy`).
    SetKeepOut {
        /// Slot index.
        slot: u8,
        /// The box, or `None` to clear the slot.
        area: Option<KeepOut>,
    },
    /// Latch the E-stop: brake both axes at once and refuse motion (`EStopLatched`) until
    /// [`PtuCommand::ClearEStop`]; reported as `StateFlags::ESTOP`.
    EStop,
    /// Clear the latch of [`PtuCommand::EStop`] (the only command that does).
    ClearEStop,
    /// A [`PtuCommand::Sweep`] flown after the sweeps already accepted instead of replacing
    /// them: the firmware keeps a small queue and joins the end of each line to the start
    /// of the next with a blended turn (both axes at once, within the acceleration limit),
    /// so the head does not stop between lines. Each queued sweep passes the checks of a
    /// single one (soft limits with its ramps, keep-outs on the way from the previous line's
    /// ramp-out point); a turn that does not fit the limits or meets a keep-out is replaced
    /// by a stop at the previous line's ramp-out and an approach from rest. With no sweep in
    /// flight it is a `Sweep`; with the queue full it is refused (`Busy`).
    QueueSweep {
        /// Start of the constant-velocity part.
        from: PanTilt,
        /// End of the constant-velocity part.
        to: PanTilt,
        /// Angular speed along the segment, millidegrees per second.
        velocity: u32,
    },
}

enum_with_unknown! {
    /// Why the firmware refused a command.
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    #[non_exhaustive]
    pub enum NackCode {
        /// A target or the planned profile would leave the soft limits.
        OutOfLimits = 1 => "out_of_limits",
        /// Motion other than homing is refused until the axes are homed.
        NotHomed = 2 => "not_homed",
        /// A fault or E-stop is latched; send `ClearFault` first.
        FaultActive = 3 => "fault_active",
        /// The frame could not be decoded (bad CRC, COBS or payload).
        BadFrame = 4 => "bad_frame",
        /// A parameter is invalid (zero velocity, limits outside the mechanical range, ...).
        InvalidArgument = 5 => "invalid_argument",
        /// The command cannot be executed in the current state (e.g. homing in progress).
        Busy = 6 => "busy",
        /// The E-stop latch is set; send `ClearEStop` first.
        EStopLatched = 7 => "estop_latched",
        /// No controller session feeds the watchdog (or a heartbeat named another one).
        NoSession = 8 => "no_session",
        /// The path of the move or sweep crosses a keep-out box.
        KeepOut = 9 => "keep_out",
        /// A key is provisioned and the frame is unsigned, forged or replayed (or came on a
        /// link that cannot be signed, e.g. CAN, and is not a stop): it was not run.
        Unauthenticated = 10 => "unauthenticated",
    }
}

/// Link id the host (daemon) signs PTU-link frames with; the firmware accepts no other.
/// Distinct from the planner link's ids, so a frame signed for one link never passes on
/// the other even where both share a key.
pub const PTU_HOST_LINK_ID: u8 = 0x10;

/// Link id the firmware signs its PTU-link frames (replies, telemetry) with.
pub const PTU_FIRMWARE_LINK_ID: u8 = 0x11;

enum_with_unknown! {
    /// The latched fault of the PTU, if any.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
    #[non_exhaustive]
    pub enum FaultCode {
        /// No fault.
        #[default]
        None = 0 => "none",
        /// Pan following error above the threshold; motor disabled.
        FollowingErrorPan = 1 => "following_error_pan",
        /// Tilt following error above the threshold; motor disabled.
        FollowingErrorTilt = 2 => "following_error_tilt",
        /// Pan encoder fault or stall (driven but not moving).
        StallPan = 3 => "stall_pan",
        /// Tilt encoder fault or stall.
        StallTilt = 4 => "stall_tilt",
        /// A hard end-of-travel switch was hit on pan.
        LimitSwitchPan = 5 => "limit_switch_pan",
        /// A hard end-of-travel switch was hit on tilt.
        LimitSwitchTilt = 6 => "limit_switch_tilt",
        /// The E-stop input was asserted (latched).
        EStop = 7 => "estop",
        /// Homing failed (home switch not found within the travel).
        HomingFailed = 8 => "homing_failed",
    }
}

/// Status flags of the PTU, a bit set on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, MaxSize)]
pub struct StateFlags(pub u16);

impl StateFlags {
    /// Both axes are homed; positions are valid.
    pub const HOMED: u16 = 1 << 0;
    /// A trajectory is being executed.
    pub const MOVING: u16 = 1 << 1;
    /// The last commanded target was reached and the axes have settled.
    pub const AT_TARGET: u16 = 1 << 2;
    /// A soft limit or end-of-travel switch is active.
    pub const LIMIT: u16 = 1 << 3;
    /// A fault is latched (see the fault code).
    pub const FAULT: u16 = 1 << 4;
    /// The E-stop is latched: by the E-stop input or by an `EStop` command.
    pub const ESTOP: u16 = 1 << 5;
    /// The host watchdog expired (no heartbeat); the axes were stopped.
    pub const WATCHDOG: u16 = 1 << 6;
    /// Homing is in progress.
    pub const HOMING: u16 = 1 << 7;
    /// A sweep's constant-velocity segment is being flown right now.
    pub const IN_SEGMENT: u16 = 1 << 8;
    /// The keep-out guard braked the head at the edge of a keep-out box.
    pub const KEEP_OUT: u16 = 1 << 9;
    /// A blended turn between two queued sweeps is being flown right now.
    pub const TURN: u16 = 1 << 10;

    /// Whether every bit of `mask` is set.
    pub const fn has(self, mask: u16) -> bool {
        self.0 & mask == mask
    }

    /// The flags with `mask` set or cleared.
    pub const fn with(self, mask: u16, on: bool) -> Self {
        if on {
            Self(self.0 | mask)
        } else {
            Self(self.0 & !mask)
        }
    }
}

/// Telemetry: the state of the PTU at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, MaxSize)]
pub struct PtuState {
    /// Firmware time of the sample, microseconds since start (wraps after ~71 minutes).
    pub time_us: u32,
    /// Measured position, millidegrees.
    pub position: PanTilt,
    /// Measured velocity, millidegrees per second.
    pub velocity: PanTilt,
    /// Status flags.
    pub flags: StateFlags,
    /// The latched fault, `FaultCode::None` if there is none.
    pub fault: FaultCode,
}

/// A message from the PTU firmware to the host.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
pub enum PtuReply {
    /// The command in the frame with sequence number `seq` was accepted.
    Ack {
        /// Sequence number of the command's frame.
        seq: u16,
    },
    /// The command in the frame with sequence number `seq` was refused.
    Nack {
        /// Sequence number of the command's frame.
        seq: u16,
        /// Why.
        code: NackCode,
    },
    /// Telemetry.
    State(PtuState),
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::fmt::Write as _;

    /// What `Display` prints (no_std: no `to_string`).
    fn shown(d: impl core::fmt::Display) -> heapless::String<32> {
        let mut s = heapless::String::new();
        write!(s, "{d}").unwrap();
        s
    }

    #[test]
    fn codes_round_trip_and_have_stable_names() {
        for c in 0..=u8::MAX {
            assert_eq!(u8::from(NackCode::from(c)), c);
            assert_eq!(u8::from(FaultCode::from(c)), c);
            let known = !matches!(FaultCode::from(c), FaultCode::Unknown(_));
            assert_eq!(known, c <= 8, "{c}");
            assert_eq!(FaultCode::from(c).as_str() == "unknown", !known);
        }
        assert_eq!(FaultCode::default().as_str(), "none");
        assert_eq!(FaultCode::EStop.as_str(), "estop");
        assert_eq!(shown(FaultCode::FollowingErrorTilt), "following_error_tilt");
        assert_eq!(NackCode::NotHomed.as_str(), "not_homed");
        assert_eq!(shown(NackCode::Unknown(0x70)), "unknown(0x70)");
        assert_eq!(NackCode::from(7), NackCode::EStopLatched);
    }
}
