//! `apache-firmware`: the no_std two-axis servo controller of the Apache head's pan-tilt unit.
//!
//! The [`Controller`] runs the PTU link of [`apache_protocol::ptu`] (COBS frames on a serial
//! port, or the CAN mapping of [`apache_protocol::can`]), plans trapezoidal, synchronised and
//! constant-velocity sweep trajectories, closes a PID loop with velocity and acceleration
//! feedforward on each axis, and supervises soft limits, end-of-travel switches, following
//! error, stalls, the E-stop and the host watchdog. No allocator, no clock, no panics on
//! input: time comes in as the `dt` of [`Controller::step`].
//!
//! # Wiring a board
//!
//! A board support crate builds one [`AxisHw`] per axis from its HAL's embedded-hal 1.0
//! peripherals (a PWM channel implementing `SetDutyCycle`, direction and enable
//! `OutputPin`s, a timer in encoder mode wrapped in an [`Encoder`], and the home and
//! end-of-travel `InputPin`s), adds the E-stop input, a UART implementing
//! `embedded_io::{Read, ReadReady, Write, WriteReady}` (or [`NoSerial`]) and a CAN queue
//! implementing [`CanBus`] (or [`NoCan`]), and calls [`Controller::step`] from a 1 kHz timer
//! interrupt:
//!
//! ```ignore
//! // In the board crate (HAL types are the board's own):
//! let pan = AxisHw::new(tim1_ch1, pan_dir, pan_en, QeiCounter(tim2), pan_home, pan_lim_n, pan_lim_p);
//! let tilt = AxisHw::new(tim1_ch2, tilt_dir, tilt_en, QeiCounter(tim3), tilt_home, tilt_lim_n, tilt_lim_p);
//! let hw = Hardware { pan, tilt, estop, serial: uart2, can: CanQueue::new(fdcan1) };
//! let mut ctl = Controller::new(Config::default(), hw)?;
//! // 1 kHz timer interrupt (the controller lives in a critical-section Mutex or RTIC resource):
//! ctl.step(0.001);
//! ```
//!
//! The same wiring with stand-in peripherals, runnable on the host:
//!
//! ```
//! use apache_firmware::{AxisInputs, AxisIo, Config, Controller, Hardware, NoCan, NoSerial};
//! use apache_protocol::ptu::{NackCode, PtuCommand};
//!
//! /// An axis that never moves (a board would read its timers and pins here).
//! struct Still;
//! impl AxisIo for Still {
//!     fn read(&mut self) -> AxisInputs { AxisInputs::default() }
//!     fn drive(&mut self, _duty: f32, _enabled: bool) {}
//! }
//! /// E-stop released: the pin reads high.
//! struct Released;
//! impl embedded_hal::digital::ErrorType for Released { type Error = core::convert::Infallible; }
//! impl embedded_hal::digital::InputPin for Released {
//!     fn is_high(&mut self) -> Result<bool, Self::Error> { Ok(true) }
//!     fn is_low(&mut self) -> Result<bool, Self::Error> { Ok(false) }
//! }
//!
//! let hw = Hardware { pan: Still, tilt: Still, estop: Released, serial: NoSerial, can: NoCan };
//! let mut ctl = Controller::new(Config::default(), hw).unwrap();
//! ctl.step(0.001);
//! // No motion without a controller session feeding the watchdog, nor before homing.
//! assert_eq!(ctl.command(PtuCommand::Velocity { pan: 1000, tilt: 0 }), Err(NackCode::NoSession));
//! ctl.command(PtuCommand::Heartbeat { session: 7 }).unwrap();
//! assert_eq!(ctl.command(PtuCommand::Velocity { pan: 1000, tilt: 0 }), Err(NackCode::NotHomed));
//! let _hw = ctl.release();
//! ```
//!
//! Switch inputs of [`AxisHw`] are active high and the E-stop active low; a board with
//! other polarities wraps its pins or implements [`AxisIo`] directly. `embedded_io`'s
//! `Read`/`Write` are blocking by contract, so the controller only calls them after
//! `ReadReady`/`WriteReady` report that they will not block; outgoing frames wait in a
//! 512-byte ring and a full ring drops whole frames (counted in [`LinkStats`]).
//!
//! # Link behaviour
//!
//! - Every command gets an `Ack` or a typed `Nack` on the link it came from; an intact frame
//!   whose payload is not a command gets `Nack(BadFrame)`; frames with a bad CRC or COBS are
//!   dropped and counted.
//! - Only heartbeats of the open controller session feed the host watchdog (default
//!   250 ms) and clear its flag: the first `Heartbeat { session }` after power-up or after
//!   the watchdog tripped opens the session, a heartbeat with another id is
//!   `Nack(NoSession)`, and no other frame (not even `GetState`) feeds it. When it expires
//!   the axes make a controlled stop, `WATCHDOG` is set and the session closes. Motion
//!   commands need an open session (`NoSession` otherwise), so nothing moves the head
//!   unless a live controller would be stopped by its death.
//! - `State` telemetry goes out at the configured rate (default 100 Hz) on each link that
//!   has received at least one valid frame; its `time_us` is the instant the inputs were
//!   sampled.
//! - The watchdog also runs during homing: a host that stops talking mid-homing gets a
//!   controlled stop and unhomed axes.
//!
//! # Homing
//!
//! The home switch is a half-moon flag (active on the positive side). `Home` seeks its edge
//! at `seek_vel`, backs off to the negative side, re-approaches at `approach_vel` and latches
//! the encoder at the edge as the home position (the flag edge plays the role of the index
//! pulse; an encoder index channel, where fitted, would refine it). Motion other than
//! homing is refused with `NotHomed` until then. A stall fault unhomes the axes (counts may
//! have been lost); the other faults keep the position.
//!
//! # Safety owned by the device
//!
//! - [`Config::envelope`] is fixed at build (flash) time: the widest soft limits and the
//!   highest speed and acceleration. `SetLimits` can only narrow within it; a request that
//!   is wider anywhere is refused whole with `OutOfLimits` and the limits stay as they
//!   were.
//! - `EStop` latches: the axes brake at `stop_decel` and hold, every motion command
//!   (`MoveTo`, `Sweep`, `Velocity`, `Home`) is `EStopLatched`, `ESTOP` is set in the
//!   telemetry, and only `ClearEStop` clears it (not `ClearFault`, not a new session, not
//!   a reset): the latch is kept in the board's [`NvStore`] ([`Controller::with_store`]),
//!   so after a reset the controller starts latched (and unhomed). The E-stop input, the
//!   hardware loop, is latched again at the first step if it is still pressed.
//! - With a link key ([`Config::link_key`]) the serial link runs only frames the host
//!   signed (HMAC-SHA256, counters above the last accepted one, whose floor the store keeps
//!   across resets); anything else is `Unauthenticated` and counted, and CAN carries only
//!   stops and `GetState`.
//! - Keep-out boxes (`SetKeepOut`, [`apache_protocol::ptu::KEEP_OUT_SLOTS`] slots): a
//!   synchronised move or a sweep (approach, ramps and segment) whose straight path
//!   enters a box is `KeepOut`; an unsynchronised move is refused if the rectangle of its
//!   ends, grown by the guard's reach, meets a box. A box the head starts inside is
//!   ignored, so it can be driven out. At run time a guard looks one period ahead and
//!   brakes (straight, at `stop_decel`) when stopping from there would enter a box or
//!   pass a soft limit, so the reference stops at a box's edge whatever the host sent
//!   (`KEEP_OUT` is set until the next motion command).
//! - Controlled stops (`Stop`, watchdog, `EStop`, pre-empted moves, the guard) brake along
//!   the line of motion: the faster axis at `stop_decel`, the other in proportion.
//!
//! # Commands in detail
//!
//! - `MoveTo` with `sync` moves on a straight line in joint space (one trapezoid scaled
//!   per axis); without it each axis runs its own trapezoid. Speed and acceleration are
//!   clamped to the limits; zero is `InvalidArgument`; a target outside the soft limits is
//!   `OutOfLimits`.
//! - `Sweep` approaches the start of its ramp-in, then flies one trapezoid whose cruise
//!   phase is exactly `from`..`to` (`IN_SEGMENT` is set during it). `velocity` is the speed
//!   along the segment (Euclidean in pan/tilt); the ramps use the largest acceleration that
//!   keeps every axis within `max_acc`. Ramps leaving the soft limits are `OutOfLimits`; a
//!   speed above what the axes allow, zero speed or `from == to` are `InvalidArgument`.
//! - A motion command that arrives while moving is acknowledged at once, then the axes
//!   brake at `stop_decel` and the new motion starts from rest; `Velocity` blends directly.
//! - `SetLimits` is `Busy` while moving and `OutOfLimits` if the axes would end up outside
//!   the new limits (before homing: if a home position lies outside them) or the limits
//!   are wider than the envelope. `SetKeepOut` is `Busy` while moving.
//! - `ClearFault` clears a latched fault (and a released E-stop input) and leaves the
//!   motion alone when there is none. Homing ends with
//!   the reference inside the soft limits even when the home position is on one of them.
#![no_std]
#![deny(missing_docs)]
#![cfg_attr(
    not(test),
    deny(
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::panic,
        clippy::indexing_slicing,
        clippy::arithmetic_side_effects
    )
)]

mod axis;
pub mod config;
pub mod controller;
mod homing;
pub mod hw;
mod keepout;
pub mod link;
pub mod nv;
mod plan;
pub mod trajectory;

pub use config::LinkKey;
pub use config::{AxisConfig, Config, ConfigError, Gains, HomingConfig};
pub use controller::{Controller, NoCan};
pub use hw::{AxisHw, AxisInputs, AxisIo, CanBus, Encoder, Hardware, NoSerial, QueueSerial};
pub use link::{Link, LinkStats};
pub use nv::{NoStore, NvState, NvStore, RamStore};
pub use trajectory::{Reference, Trapezoid};
