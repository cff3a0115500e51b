//! The two-axis servo controller: command handling, trajectory execution, feedback,
//! safety supervision, homing and telemetry, advanced by [`Controller::step`].
//!
//! The parts live apart: the links (serial and CAN polling, replies, telemetry) in the
//! `links` submodule, command handling (admission, path checks, braking, starting plans
//! and homing) in `commands`, per-axis state and the servo loop in `axis`, the homing phases in
//! `homing` and the move and sweep planning in `plan`; this module sequences them.

use apache_protocol::can::{CanFrame, Reassembler};
use apache_protocol::ptu::{
    FaultCode, KeepOut, Limits, NackCode, PtuCommand, PtuState, StateFlags, AXES, KEEP_OUT_SLOTS,
};
use embedded_hal::digital::InputPin;
use embedded_io::{Read, ReadReady, Write, WriteReady};
use libm::fabsf;

use crate::axis::{AxisMotion, AxisState};
use crate::config::{axis_limits, pan_tilt, umdeg, Config, ConfigError};
use crate::homing::{self, HomePhase};
use crate::hw::{AxisIo, CanBus, Hardware};
use crate::keepout::at;
use crate::link::LinkStats;
use crate::nv::{NoStore, Nv, NvState, NvStore};
use crate::plan::{Chain, Plan};
use crate::trajectory::{ramp_step, Reference};

mod commands;
mod links;

use links::SerialState;

/// Largest gap between a sweep's approach end and its pass start that still joins, degrees.
const PLAN_JOIN_TOL_DEG: f32 = 0.01;

/// Highest telemetry rate accepted, Hz (one `State` per control step at 1 kHz).
const MAX_TELEMETRY_HZ: u16 = 1000;

/// Top-level mode.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Mode {
    /// Normal operation (homed or not).
    Run,
    /// Homing in progress.
    Homing([HomePhase; AXES]),
}

/// The two-axis PTU servo controller.
///
/// Generic over the [`Hardware`] seam: two [`AxisIo`] axes, an E-stop [`InputPin`]
/// (active low), a non-blocking serial port and a [`CanBus`], and over the [`NvStore`]
/// that keeps the E-stop latch and the signed link's replay floor across resets
/// ([`NoStore`] unless built with [`Controller::with_store`]). Call [`Controller::step`]
/// from a fixed-rate timer (1 kHz by default); nothing in it reads a clock, blocks or
/// allocates, and no input (bytes, frames, switch states) can make it panic.
pub struct Controller<PAN, TILT, ESTOP, SER, CAN, NV = NoStore> {
    cfg: Config,
    /// The non-volatile record (E-stop latch, replay floor).
    nv: Nv<NV>,
    /// Time since the replay floor was last written, microseconds.
    nv_since_us: u32,
    hw: Hardware<PAN, TILT, ESTOP, SER, CAN>,
    limits: Limits,
    max_vel: f32,
    max_acc: f32,
    axes: [AxisState; AXES],
    mode: Mode,
    homed: bool,
    fault: FaultCode,
    /// The E-stop input was seen pressed (cleared with the fault by `ClearFault`).
    estop_latched: bool,
    /// An `EStop` command latched; only `ClearEStop` clears it.
    estop_cmd: bool,
    watchdog_tripped: bool,
    /// The controller session whose heartbeats feed the watchdog (`None`: none open).
    session: Option<u32>,
    /// Keep-out boxes, by slot.
    keep_out: [Option<KeepOut>; KEEP_OUT_SLOTS],
    /// The keep-out guard braked the head at a box's edge (until the next motion command).
    guard_stop: bool,
    since_command_us: u32,
    time_us: u64,
    /// Time of the last input sample (telemetry timestamps).
    sample_us: u64,
    /// Length of the last period, microseconds.
    last_dt_us: u32,
    /// Elapsed time of the current plan (for the sweep segment window).
    plan_us: u32,
    segment: Option<(f32, f32)>,
    /// The sweep's constant-velocity pass, started when its approach move ends.
    next: Option<Plan>,
    /// A motion command accepted while moving, started once the axes have braked.
    pending: Option<PtuCommand>,
    /// Sweeps queued behind the one in flight, blended into each other.
    chain: Chain,
    telemetry_hz: u16,
    telemetry_acc_us: u32,
    serial: SerialState,
    can_rx: Reassembler<1>,
    can_active: bool,
    stats: LinkStats,
    first_step: bool,
}

impl<PAN, TILT, ESTOP, SER, CAN> Controller<PAN, TILT, ESTOP, SER, CAN>
where
    PAN: AxisIo,
    TILT: AxisIo,
    ESTOP: InputPin,
    SER: Read + ReadReady + Write + WriteReady,
    CAN: CanBus<Frame = CanFrame>,
{
    /// A controller with a validated `config` driving `hw`, without non-volatile memory;
    /// the motors start enabled and holding, unhomed.
    pub fn new(
        config: Config,
        hw: Hardware<PAN, TILT, ESTOP, SER, CAN>,
    ) -> Result<Self, ConfigError> {
        Self::with_store(config, hw, NoStore)
    }
}

impl<PAN, TILT, ESTOP, SER, CAN, NV> Controller<PAN, TILT, ESTOP, SER, CAN, NV>
where
    PAN: AxisIo,
    TILT: AxisIo,
    ESTOP: InputPin,
    SER: Read + ReadReady + Write + WriteReady,
    CAN: CanBus<Frame = CanFrame>,
    NV: NvStore,
{
    /// A controller with a validated `config` driving `hw`, keeping its E-stop latch and
    /// replay floor in `store`: a latch set before a reset is set again (the head starts
    /// latched and says so in its telemetry), and signed frames at or below the stored
    /// floor are replays. The motors start enabled and holding, unhomed.
    pub fn with_store(
        config: Config,
        hw: Hardware<PAN, TILT, ESTOP, SER, CAN>,
        store: NV,
    ) -> Result<Self, ConfigError> {
        config.validate()?;
        let [pan, tilt] = config.axes;
        // A signing firmware reserves a block of counters in its boot write; it starts
        // signing above the block reserved before this start.
        let (nv, saved) = Nv::open(store, config.link_key.is_some());
        let mut c = Self {
            cfg: config,
            nv,
            nv_since_us: 0,
            hw,
            limits: config.limits,
            max_vel: umdeg(config.limits.max_vel),
            max_acc: umdeg(config.limits.max_acc),
            axes: [AxisState::new(pan), AxisState::new(tilt)],
            mode: Mode::Run,
            homed: false,
            fault: FaultCode::None,
            estop_latched: false,
            estop_cmd: saved.estop,
            watchdog_tripped: false,
            session: None,
            keep_out: [None; KEEP_OUT_SLOTS],
            guard_stop: false,
            since_command_us: 0,
            time_us: 0,
            sample_us: 0,
            last_dt_us: 0,
            plan_us: 0,
            segment: None,
            next: None,
            pending: None,
            chain: Chain::new(),
            telemetry_hz: config.telemetry_hz.min(MAX_TELEMETRY_HZ),
            telemetry_acc_us: 0,
            serial: SerialState::new(config.link_key, saved.floor, saved.tx_reserved),
            can_rx: Reassembler::new(),
            can_active: false,
            stats: LinkStats::default(),
            first_step: true,
        };
        c.sample_inputs();
        // The first sample only sets the position (no velocity from an unknown past).
        c.estimate(0.0);
        for ax in &mut c.axes {
            ax.reset_to_measured();
            ax.prev_inputs = ax.inputs;
        }
        Ok(c)
    }

    /// Stops driving the motors and gives the peripherals back.
    pub fn release(mut self) -> Hardware<PAN, TILT, ESTOP, SER, CAN> {
        self.hw.pan.drive(0.0, false);
        self.hw.tilt.drive(0.0, false);
        self.hw
    }

    /// Stops driving the motors and gives the peripherals and the store back (a simulated
    /// reset builds a new controller around the same store).
    pub fn into_parts(mut self) -> (Hardware<PAN, TILT, ESTOP, SER, CAN>, NV) {
        self.hw.pan.drive(0.0, false);
        self.hw.tilt.drive(0.0, false);
        (self.hw, self.nv.into_store())
    }

    /// The non-volatile store, for diagnostics.
    pub fn nv_store(&self) -> &NV {
        self.nv.store()
    }

    /// The state last written to (or read from) the non-volatile store.
    pub fn nv_state(&self) -> NvState {
        self.nv.saved
    }

    /// Failed reads and writes of the non-volatile store.
    pub fn nv_errors(&self) -> u32 {
        self.nv.errors
    }

    /// Whether a link key is provisioned (serial frames must be signed).
    pub fn link_signed(&self) -> bool {
        self.serial.auth.is_some()
    }

    /// Accepted and refused signed frames (`None` without a key).
    pub fn link_auth(&self) -> Option<apache_protocol::sign::VerifyStats> {
        self.serial.auth.as_ref().map(|v| v.stats())
    }

    /// The peripherals, for diagnostics (e.g. [`crate::AxisHw::output_errors`]).
    pub fn hardware(&self) -> &Hardware<PAN, TILT, ESTOP, SER, CAN> {
        &self.hw
    }

    /// The peripherals, mutably: for simulations that integrate a plant between steps.
    /// Driving the outputs from here fights the controller; don't, on a real board.
    pub fn hardware_mut(&mut self) -> &mut Hardware<PAN, TILT, ESTOP, SER, CAN> {
        &mut self.hw
    }

    /// The configuration the controller runs with.
    pub fn config(&self) -> &Config {
        &self.cfg
    }

    /// The soft and motion limits in force.
    pub fn limits(&self) -> &Limits {
        &self.limits
    }

    /// The keep-out boxes in force, by slot.
    pub fn keep_out(&self) -> &[Option<KeepOut>; KEEP_OUT_SLOTS] {
        &self.keep_out
    }

    /// Whether an `EStop` command is latched.
    pub fn estop_command_latched(&self) -> bool {
        self.estop_cmd
    }

    /// The open controller session, if any.
    pub fn session(&self) -> Option<u32> {
        self.session
    }

    /// Whether both axes are homed.
    pub fn homed(&self) -> bool {
        self.homed
    }

    /// The latched fault (`FaultCode::None` if there is none).
    pub fn fault(&self) -> FaultCode {
        self.fault
    }

    /// Link counters.
    pub fn stats(&self) -> &LinkStats {
        &self.stats
    }

    /// Commanded (reference) position per axis, degrees.
    pub fn reference_deg(&self) -> [f32; AXES] {
        let [p, t] = &self.axes;
        [p.reference.pos, t.reference.pos]
    }

    /// Full reference (position, velocity, acceleration) per axis.
    pub fn reference(&self) -> [Reference; AXES] {
        let [p, t] = &self.axes;
        [p.reference, t.reference]
    }

    /// Measured position per axis, degrees.
    pub fn position_deg(&self) -> [f32; AXES] {
        let [p, t] = &self.axes;
        [p.pos, t.pos]
    }

    /// Output duty per axis, `-1..=1`.
    pub fn duty(&self) -> [f32; AXES] {
        let [p, t] = &self.axes;
        [p.duty, t.duty]
    }

    /// Firmware time, microseconds since start (the sum of every `dt`); the references of
    /// [`Self::reference`] are for this instant, the next input sample.
    pub fn time_us(&self) -> u64 {
        self.time_us
    }

    /// The current telemetry sample.
    pub fn state(&self) -> PtuState {
        let [p, t] = &self.axes;
        PtuState {
            time_us: self.sample_us as u32,
            position: pan_tilt([p.pos, t.pos]),
            velocity: pan_tilt([p.vel, t.vel]),
            flags: self.flags(),
            fault: self.fault,
        }
    }

    fn flags(&self) -> StateFlags {
        let moving = self.axes.iter().any(|a| !a.idle())
            || self.pending.is_some()
            || self.next.is_some()
            || self.chain.busy();
        let turning = self
            .axes
            .iter()
            .any(|a| matches!(a.motion, AxisMotion::Turn { .. }));
        let homing = matches!(self.mode, Mode::Homing(_));
        let at_target = !moving
            && !homing
            && self.fault == FaultCode::None
            && self
                .axes
                .iter()
                .all(|a| fabsf(a.reference.pos - a.pos) < self.cfg.at_target_deg);
        let limit = self
            .axes
            .iter()
            .any(|a| a.at_soft_limit || a.inputs.limit_neg || a.inputs.limit_pos);
        let in_segment = match self.segment {
            Some((a, b)) => {
                // The references run one period ahead of the sample this state describes.
                let t = self.plan_us.saturating_sub(self.last_dt_us) as f32 * 1e-6;
                t >= a && t <= b && moving
            }
            None => false,
        };
        StateFlags::default()
            .with(StateFlags::HOMED, self.homed)
            .with(StateFlags::MOVING, moving)
            .with(StateFlags::AT_TARGET, at_target)
            .with(StateFlags::LIMIT, limit)
            .with(StateFlags::FAULT, self.fault != FaultCode::None)
            .with(StateFlags::ESTOP, self.estop_latched || self.estop_cmd)
            .with(StateFlags::WATCHDOG, self.watchdog_tripped)
            .with(StateFlags::HOMING, homing)
            .with(StateFlags::IN_SEGMENT, in_segment)
            .with(StateFlags::KEEP_OUT, self.guard_stop)
            .with(StateFlags::TURN, turning)
    }

    /// One control period of `dt_s` seconds: sample inputs, poll the links, supervise,
    /// advance the references, run the servo loops, drive the outputs, send telemetry.
    pub fn step(&mut self, dt_s: f32) {
        let dt = if dt_s.is_finite() {
            dt_s.clamp(0.0, 0.1)
        } else {
            0.0
        };
        let dt_us = (dt * 1e6 + 0.5) as u32;
        // Inputs are sampled at `time_us`; the references computed below are for the next
        // sample instant, `time_us + dt`, where the servo compares them with the encoders.
        self.sample_us = self.time_us;
        self.last_dt_us = dt_us;
        self.since_command_us = self.since_command_us.saturating_add(dt_us);
        self.plan_us = self.plan_us.saturating_add(dt_us);

        self.sample_inputs();
        self.estimate(dt);
        self.poll_serial();
        self.persist_floor(dt_us);
        self.poll_can();
        self.supervise(dt_us);
        if self.fault == FaultCode::None {
            self.servo(dt);
            self.advance(dt, dt_us);
        } else {
            for ax in &mut self.axes {
                ax.reset_to_measured();
            }
        }
        self.drive_outputs();
        self.telemetry(dt_us);
        self.flush_serial();
        for ax in &mut self.axes {
            ax.prev_inputs = ax.inputs;
        }
        self.time_us = self.time_us.wrapping_add(u64::from(dt_us));
    }

    /// Handles one command as if it came from a link, without sending a reply.
    pub fn command(&mut self, cmd: PtuCommand) -> Result<(), NackCode> {
        self.handle(cmd)
    }

    fn sample_inputs(&mut self) {
        let [p, t] = &mut self.axes;
        p.inputs = self.hw.pan.read();
        t.inputs = self.hw.tilt.read();
    }

    fn estimate(&mut self, dt: f32) {
        let first = core::mem::replace(&mut self.first_step, false);
        for ax in &mut self.axes {
            ax.estimate(dt, first);
        }
    }

    // ----- non-volatile state ------------------------------------------------------------

    /// Writes the E-stop latch now (with the replay floor reached so far): a reset right
    /// after an `EStop` must find it set.
    pub(super) fn persist_latch(&mut self) {
        let floor = self.serial.high_water().max(self.nv.saved.floor);
        if self.nv.saved.estop != self.estop_cmd || self.nv.saved.floor != floor {
            self.save_nv(floor, self.nv.saved.tx_reserved);
        }
    }

    /// Writes a record with the latch in force, `floor` and `tx_reserved`.
    fn save_nv(&mut self, floor: u64, tx_reserved: u64) {
        let boots = self.nv.saved.boots;
        self.nv.save(NvState {
            estop: self.estop_cmd,
            floor,
            boots,
            tx_reserved,
        });
        self.nv_since_us = 0;
    }

    /// Reserves the next [`crate::nv::TX_BLOCK`] signing counters when the firmware's own
    /// counter has used up half of its reservation (and at start): the record must name a
    /// counter above every one signed, so a reset never makes the firmware sign with a
    /// counter it used before. Without a key nothing is reserved.
    pub(super) fn reserve_tx_counters(&mut self) {
        let Some(next) = self.serial.next_tx_counter() else {
            return;
        };
        let reserved = self.nv.saved.tx_reserved;
        if next.saturating_add(crate::nv::TX_BLOCK / 2) > reserved {
            let floor = self.serial.high_water().max(self.nv.saved.floor);
            let want = next.saturating_add(crate::nv::TX_BLOCK).max(reserved);
            self.save_nv(floor, want);
        }
    }

    /// Writes the replay floor when it has advanced, at most once per `nv_persist_ms`.
    fn persist_floor(&mut self, dt_us: u32) {
        self.nv_since_us = self.nv_since_us.saturating_add(dt_us);
        let due = self.nv_since_us >= self.cfg.nv_persist_ms.saturating_mul(1000);
        if due && self.serial.high_water() > self.nv.saved.floor {
            self.persist_latch();
        }
    }

    // ----- supervision -------------------------------------------------------------------

    fn latch(&mut self, f: FaultCode) {
        if self.fault == FaultCode::None {
            self.fault = f;
        }
        self.abandon_motion();
        if matches!(f, FaultCode::StallPan | FaultCode::StallTilt) {
            // The encoder may have lost counts: the position can no longer be trusted.
            self.homed = false;
        }
        for ax in &mut self.axes {
            ax.reset_to_measured();
        }
    }

    fn supervise(&mut self, dt_us: u32) {
        if self.estop_pressed() {
            self.estop_latched = true;
            self.latch(FaultCode::EStop);
        }
        let fe = self.cfg.following_error_deg;
        let stall_duty = self.cfg.stall_duty;
        let stall_us = self.cfg.stall_ms.saturating_mul(1000);
        let stall_counts = self.cfg.stall_counts;
        let mut fault = None;
        for (i, ax) in self.axes.iter_mut().enumerate() {
            let pan = i == 0;
            let i_in = ax.inputs;
            let rising_pos = i_in.limit_pos && !ax.prev_inputs.limit_pos;
            let rising_neg = i_in.limit_neg && !ax.prev_inputs.limit_neg;
            // A switch trips on its edge, and again on any motion into it while active.
            if rising_pos
                || rising_neg
                || (i_in.limit_pos && ax.reference.vel > 0.0)
                || (i_in.limit_neg && ax.reference.vel < 0.0)
            {
                fault.get_or_insert(if pan {
                    FaultCode::LimitSwitchPan
                } else {
                    FaultCode::LimitSwitchTilt
                });
            }
            if self.fault == FaultCode::None && fabsf(ax.reference.pos - ax.pos) > fe {
                fault.get_or_insert(if pan {
                    FaultCode::FollowingErrorPan
                } else {
                    FaultCode::FollowingErrorTilt
                });
            }
            if fabsf(ax.duty) >= stall_duty {
                if ax.counts.wrapping_sub(ax.stall_anchor).unsigned_abs() >= stall_counts {
                    ax.stall_anchor = ax.counts;
                    ax.stall_us = 0;
                } else {
                    ax.stall_us = ax.stall_us.saturating_add(dt_us);
                    if ax.stall_us > stall_us {
                        fault.get_or_insert(if pan {
                            FaultCode::StallPan
                        } else {
                            FaultCode::StallTilt
                        });
                    }
                }
            } else {
                ax.stall_anchor = ax.counts;
                ax.stall_us = 0;
            }
        }
        if let Some(f) = fault {
            self.latch(f);
        }
        if self.cfg.watchdog_ms > 0
            && !self.watchdog_tripped
            && self.since_command_us > self.cfg.watchdog_ms.saturating_mul(1000)
        {
            self.watchdog_tripped = true;
            // The controller is gone: the next heartbeat, whoever sends it, opens a session.
            self.session = None;
            self.controlled_stop();
        }
    }

    // ----- references and homing ---------------------------------------------------------

    fn advance(&mut self, dt: f32, dt_us: u32) {
        if let Mode::Homing(phases) = self.mode {
            self.homing(phases);
        }
        let homing = matches!(self.mode, Mode::Homing(_));
        let before = self.reference();
        let mut all_done = true;
        for (i, ax) in self.axes.iter_mut().enumerate() {
            // Soft limits apply once the position means something.
            let (lo, hi) = if self.homed && !homing {
                axis_limits(&self.limits, i)
            } else {
                (f32::MIN, f32::MAX)
            };
            ax.at_soft_limit = false;
            match ax.motion {
                AxisMotion::Hold => {
                    ax.reference.vel = 0.0;
                    ax.reference.acc = 0.0;
                }
                AxisMotion::Profile { p, t_us } => {
                    let t_us = t_us.saturating_add(dt_us);
                    let t = t_us as f32 * 1e-6;
                    let mut r = p.sample(t);
                    // Belt and braces: the plan was checked, but never command past a limit.
                    r.pos = r.pos.clamp(lo, hi);
                    ax.reference = r;
                    if t >= p.profile.duration() {
                        ax.reference.vel = 0.0;
                        ax.reference.acc = 0.0;
                        ax.motion = AxisMotion::Hold;
                    } else {
                        ax.motion = AxisMotion::Profile { p, t_us };
                        all_done = false;
                    }
                }
                AxisMotion::Ramp { target, acc } => {
                    ax.at_soft_limit = ramp_step(&mut ax.reference, target, acc, lo, hi, dt);
                    if ax.reference.vel != 0.0 {
                        all_done = false;
                    }
                }
                AxisMotion::Turn { c, t_us } => {
                    // Held at its end (still moving) until `blend` starts the next pass.
                    let t_us = t_us.saturating_add(dt_us);
                    let mut r = c.sample(t_us as f32 * 1e-6);
                    r.pos = r.pos.clamp(lo, hi);
                    ax.reference = r;
                    ax.motion = AxisMotion::Turn { c, t_us };
                    all_done = false;
                }
            }
        }
        self.blend(dt_us);
        if self.homed && !homing && self.guard(before, dt) {
            return;
        }
        if all_done {
            if let Some(cmd) = self.pending.take() {
                self.start(cmd);
            } else if self.next.is_none() && self.chain.after_turn.is_none() {
                // A queued sweep whose turn could not be blended (or came too late to be)
                // flies from rest, checked again from here; with none, the chain is over.
                match self.chain.queue.pop_front() {
                    Some(q) => self.start(q.cmd),
                    None => self.chain.tail = None,
                }
            } else if let Some(plan) = self.next.take() {
                // A pass only flies from where its approach ended; anything else (the
                // approach cut short) would put the whole pass in the wrong place.
                let here = self.reference_deg();
                let fits = plan.axes.iter().enumerate().all(|(i, p)| {
                    p.is_none_or(|p| fabsf(p.start - at(here, i)) <= PLAN_JOIN_TOL_DEG)
                });
                if fits {
                    self.run_plan(plan);
                }
            }
        }
    }

    /// The keep-out guard, after the references advanced from `before`: if braking from
    /// the new references (one more period of motion, then the straight stop of
    /// [`Self::brake`]) would enter a keep-out box or leave the soft limits, the step is
    /// undone and the axes brake from `before`, whose own stop was checked clear one
    /// period ago. Whether it braked.
    fn guard(&mut self, before: [Reference; AXES], dt: f32) -> bool {
        let [p, t] = &self.axes;
        let (r0, r1) = (p.reference, t.reference);
        let vmax = fabsf(r0.vel).max(fabsf(r1.vel));
        let reach = dt + vmax / (2.0 * self.cfg.stop_decel);
        let from = [before[0].pos, before[1].pos];
        let stop = [r0.pos + r0.vel * reach, r1.pos + r1.vel * reach];
        let tol = crate::keepout::EDGE_TOL_DEG;
        // Per axis, with the axis's own stop: the ramps' limit caps keep a braking axis
        // inside its limits, so only a profile running past one needs the guard.
        let d = self.cfg.stop_decel;
        let outside_limits = [r0, r1].iter().enumerate().any(|(i, r)| {
            let (lo, hi) = axis_limits(&self.limits, i);
            let x = r.pos + r.vel * (dt + fabsf(r.vel) / (2.0 * d));
            (x > hi + tol && r.vel > 0.0) || (x < lo - tol && r.vel < 0.0)
        });
        let enters = self
            .zones()
            .any(|z| !z.contains(from) && z.meets_segment(from, stop));
        if !(enters || outside_limits) {
            return false;
        }
        self.abandon_motion();
        for (ax, r) in self.axes.iter_mut().zip(before) {
            ax.reference = r;
        }
        self.brake();
        for (i, ax) in self.axes.iter_mut().enumerate() {
            let (lo, hi) = axis_limits(&self.limits, i);
            if let AxisMotion::Ramp { target, acc } = ax.motion {
                ramp_step(&mut ax.reference, target, acc, lo, hi, dt);
            }
        }
        self.guard_stop |= enters;
        true
    }

    fn homing(&mut self, mut phases: [HomePhase; AXES]) {
        let mut failed = false;
        for (ax, ph) in self.axes.iter_mut().zip(phases.iter_mut()) {
            // Every axis advances, even after the other failed (the fault then stops both).
            failed |= homing::step(ax, ph).is_err();
        }
        if failed {
            self.latch(FaultCode::HomingFailed);
            return;
        }
        if phases.iter().all(|p| *p == HomePhase::Done) {
            homing::finish(&mut self.axes, &self.limits);
            self.mode = Mode::Run;
            self.homed = true;
        } else {
            self.mode = Mode::Homing(phases);
        }
    }

    // ----- feedback ----------------------------------------------------------------------

    fn servo(&mut self, dt: f32) {
        for ax in &mut self.axes {
            ax.servo(dt);
        }
    }

    fn drive_outputs(&mut self) {
        let enabled = self.fault == FaultCode::None;
        let [p, t] = &self.axes;
        let sign = |a: &AxisState| if a.cfg.invert_motor { -a.duty } else { a.duty };
        self.hw
            .pan
            .drive(if enabled { sign(p) } else { 0.0 }, enabled);
        self.hw
            .tilt
            .drive(if enabled { sign(t) } else { 0.0 }, enabled);
    }
}

/// A [`CanBus`] for boards without CAN: never receives, refuses nothing.
#[derive(Debug, Default, Clone, Copy)]
pub struct NoCan;

impl CanBus for NoCan {
    type Frame = CanFrame;
    fn receive(&mut self) -> Option<CanFrame> {
        None
    }
    fn transmit(&mut self, _frame: &CanFrame) -> bool {
        true
    }
}
