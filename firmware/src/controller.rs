//! The two-axis servo controller: command handling, trajectory execution, feedback,
//! safety supervision, homing and telemetry, advanced by [`Controller::step`].
//!
//! The parts live apart: the links (serial and CAN polling, replies, telemetry) in the
//! `links` submodule, per-axis state and the servo loop in `axis`, the homing phases in
//! `homing` and the move and sweep planning in `plan`; this module sequences them.

use apache_protocol::can::{CanFrame, Reassembler};
use apache_protocol::ptu::{
    FaultCode, KeepOut, Limits, NackCode, PtuCommand, PtuState, StateFlags, AXES, KEEP_OUT_SLOTS,
};
use embedded_hal::digital::InputPin;
use embedded_io::{Read, ReadReady, Write, WriteReady};
use libm::fabsf;

use crate::axis::{AxisMotion, AxisState};
use crate::config::{axis_limits, mdeg, pan_tilt, umdeg, Config, ConfigError};
use crate::homing::{self, HomePhase};
use crate::hw::{AxisIo, CanBus, Hardware};
use crate::keepout::{at, Zone};
use crate::link::LinkStats;
use crate::plan::{self, Plan};
use crate::trajectory::{ramp_step, Reference};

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
/// (active low), a non-blocking serial port and a [`CanBus`]. Call [`Controller::step`]
/// from a fixed-rate timer (1 kHz by default); nothing in it reads a clock, blocks or
/// allocates, and no input (bytes, frames, switch states) can make it panic.
pub struct Controller<PAN, TILT, ESTOP, SER, CAN> {
    cfg: Config,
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
    /// A controller with a validated `config` driving `hw`; the motors start enabled and
    /// holding, unhomed.
    pub fn new(
        config: Config,
        hw: Hardware<PAN, TILT, ESTOP, SER, CAN>,
    ) -> Result<Self, ConfigError> {
        config.validate()?;
        let [pan, tilt] = config.axes;
        let mut c = Self {
            cfg: config,
            hw,
            limits: config.limits,
            max_vel: umdeg(config.limits.max_vel),
            max_acc: umdeg(config.limits.max_acc),
            axes: [AxisState::new(pan), AxisState::new(tilt)],
            mode: Mode::Run,
            homed: false,
            fault: FaultCode::None,
            estop_latched: false,
            estop_cmd: false,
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
            telemetry_hz: config.telemetry_hz.min(MAX_TELEMETRY_HZ),
            telemetry_acc_us: 0,
            serial: SerialState::new(),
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
        let moving =
            self.axes.iter().any(|a| !a.idle()) || self.pending.is_some() || self.next.is_some();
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

    // ----- commands ----------------------------------------------------------------------

    fn handle(&mut self, cmd: PtuCommand) -> Result<(), NackCode> {
        self.stats.commands = self.stats.commands.saturating_add(1);
        // Only the open session's heartbeats feed the watchdog: a frame from anyone else
        // (a GetState, a stray command) proves nothing about the controller.
        match cmd {
            PtuCommand::Heartbeat { session } => {
                match self.session {
                    None => self.session = Some(session),
                    Some(s) if s == session => {}
                    Some(_) => return Err(NackCode::NoSession),
                }
                self.since_command_us = 0;
                self.watchdog_tripped = false;
                Ok(())
            }
            PtuCommand::GetState => Ok(()),
            PtuCommand::EStop => {
                self.estop_cmd = true;
                self.controlled_stop();
                Ok(())
            }
            PtuCommand::ClearEStop => {
                self.estop_cmd = false;
                Ok(())
            }
            PtuCommand::SetKeepOut { slot, area } => {
                let slot = self
                    .keep_out
                    .get_mut(usize::from(slot))
                    .ok_or(NackCode::InvalidArgument)?;
                if let Some(k) = area {
                    if k.min.pan >= k.max.pan || k.min.tilt >= k.max.tilt {
                        return Err(NackCode::InvalidArgument);
                    }
                }
                // The plans in flight were checked against the old boxes.
                let moving = self.axes.iter().any(|a| !a.idle())
                    || self.pending.is_some()
                    || self.next.is_some();
                if moving {
                    return Err(NackCode::Busy);
                }
                *slot = area;
                Ok(())
            }
            PtuCommand::SetTelemetryRate { hz } => {
                if hz > MAX_TELEMETRY_HZ {
                    return Err(NackCode::InvalidArgument);
                }
                self.telemetry_hz = hz;
                self.telemetry_acc_us = 0;
                Ok(())
            }
            PtuCommand::ClearFault => {
                if self.estop_pressed() {
                    return Err(NackCode::FaultActive);
                }
                // Without a fault there is nothing to clear: the motion goes on untouched
                // (snapping a moving reference onto the measurement would orphan a sweep's
                // pass, which then flew from the wrong place).
                if self.fault != FaultCode::None || self.estop_latched {
                    self.fault = FaultCode::None;
                    self.estop_latched = false;
                    self.abandon_motion();
                    for ax in &mut self.axes {
                        ax.reset_to_measured();
                    }
                }
                Ok(())
            }
            PtuCommand::Stop => {
                self.controlled_stop();
                Ok(())
            }
            PtuCommand::Home => {
                self.motion_allowed(false)?;
                if matches!(self.mode, Mode::Homing(_)) {
                    return Err(NackCode::Busy);
                }
                // Brakes first if moving, so the seek always starts from rest.
                self.begin(cmd);
                Ok(())
            }
            PtuCommand::SetLimits(l) => {
                self.cfg.check_limits(&l).map_err(|e| match e {
                    // Wider or faster than the build-time envelope: refused whole.
                    ConfigError::Envelope => NackCode::OutOfLimits,
                    _ => NackCode::InvalidArgument,
                })?;
                if self.axes.iter().any(|a| !a.idle()) || self.pending.is_some() {
                    return Err(NackCode::Busy);
                }
                // Homed, the axes stay where they are; not homed, they will come to rest at
                // their home positions: either must lie inside the new limits.
                let homed = self.homed;
                let inside = self.axes.iter().enumerate().all(|(i, a)| {
                    let (lo, hi) = axis_limits(&l, i);
                    let pos = if homed {
                        a.reference.pos
                    } else {
                        a.cfg.homing.home_position_deg
                    };
                    pos >= lo && pos <= hi
                });
                if !inside {
                    return Err(NackCode::OutOfLimits);
                }
                self.limits = l;
                self.max_vel = umdeg(l.max_vel);
                self.max_acc = umdeg(l.max_acc);
                Ok(())
            }
            PtuCommand::Velocity { pan, tilt } => {
                self.motion_allowed(true)?;
                let v = self.max_vel;
                let acc = self.max_acc;
                self.abandon_motion();
                self.guard_stop = false;
                for (ax, rate) in self.axes.iter_mut().zip([pan, tilt]) {
                    ax.motion = AxisMotion::Ramp {
                        target: mdeg(rate).clamp(-v, v),
                        acc,
                    };
                }
                Ok(())
            }
            PtuCommand::MoveTo {
                max_vel, max_acc, ..
            } => {
                self.motion_allowed(true)?;
                if max_vel == 0 || max_acc == 0 {
                    return Err(NackCode::InvalidArgument);
                }
                self.check_path(cmd, self.rest_position())?;
                self.begin(cmd);
                Ok(())
            }
            PtuCommand::Sweep { .. } => {
                self.motion_allowed(true)?;
                // Validate now (the Ack promises the whole sweep fits); plan when at rest.
                self.check_path(cmd, self.rest_position())?;
                self.begin(cmd);
                Ok(())
            }
        }
    }

    fn estop_pressed(&mut self) -> bool {
        // Active low; an unreadable input counts as pressed.
        self.hw.estop.is_low().unwrap_or(true)
    }

    fn motion_allowed(&self, need_homed: bool) -> Result<(), NackCode> {
        if self.estop_cmd {
            return Err(NackCode::EStopLatched);
        }
        if self.fault != FaultCode::None || self.estop_latched {
            return Err(NackCode::FaultActive);
        }
        // Motion needs a live controller: one whose heartbeats would stop it if it died.
        if self.cfg.watchdog_ms > 0 && self.session.is_none() {
            return Err(NackCode::NoSession);
        }
        if matches!(self.mode, Mode::Homing(_)) {
            return Err(NackCode::Busy);
        }
        if need_homed && !self.homed {
            return Err(NackCode::NotHomed);
        }
        Ok(())
    }

    /// Starts a motion command now if the axes are at rest, else brakes first.
    fn begin(&mut self, cmd: PtuCommand) {
        // Callers checked `motion_allowed`: no homing to abandon, and `pending` is set below.
        self.abandon_motion();
        self.guard_stop = false;
        if self.axes.iter().all(|a| a.idle()) {
            self.pending = None;
            self.start(cmd);
        } else {
            self.brake();
            self.pending = Some(cmd);
        }
    }

    /// Where the references come to rest if they brake now (see [`Self::brake`]).
    fn rest_position(&self) -> [f32; AXES] {
        let [p, t] = &self.axes;
        let vmax = fabsf(p.reference.vel).max(fabsf(t.reference.vel));
        let half_t = vmax / (2.0 * self.cfg.stop_decel);
        [
            p.reference.pos + p.reference.vel * half_t,
            t.reference.pos + t.reference.vel * half_t,
        ]
    }

    /// The keep-out zones in force.
    fn zones(&self) -> impl Iterator<Item = Zone> + '_ {
        self.keep_out.iter().flatten().filter_map(Zone::new)
    }

    /// How far past a point on its path the guard's braking check reaches at most, per
    /// axis, degrees: a step at top speed plus the stop from it.
    fn guard_reach(&self) -> f32 {
        let dt = (self.last_dt_us.max(1000)) as f32 * 1e-6;
        self.max_vel * (dt + self.max_vel / (2.0 * self.cfg.stop_decel))
    }

    /// Checks a `MoveTo` or `Sweep` starting at rest at `from` against the soft limits and
    /// the keep-out boxes (a box the head starts inside is ignored, so it can leave it).
    fn check_path(&self, cmd: PtuCommand, from: [f32; AXES]) -> Result<(), NackCode> {
        let zones = || self.zones().filter(|z| !z.contains(from));
        match cmd {
            PtuCommand::MoveTo { target, sync, .. } => {
                if !self.limits.contains(target) {
                    return Err(NackCode::OutOfLimits);
                }
                let to = [mdeg(target.pan), mdeg(target.tilt)];
                // A synchronised move is a straight line. Unsynchronised, each axis runs its
                // own profile: the path is only known to stay in the rectangle of its ends,
                // grown by what the guard looks ahead so the guard never brakes it.
                let m = self.guard_reach();
                let crosses = zones().any(|z| {
                    if sync {
                        z.meets_segment(from, to)
                    } else {
                        z.meets_rect(from, to, m)
                    }
                });
                if crosses {
                    return Err(NackCode::KeepOut);
                }
                Ok(())
            }
            PtuCommand::Sweep {
                from: a,
                to: b,
                velocity,
            } => {
                let (_, pass) = plan::sweep(a, b, velocity, from, &self.limits)?;
                let ends = |p: &plan::Plan, t: f32| {
                    let [pa, pt] = p.axes;
                    let sample = |ax: Option<crate::trajectory::ScaledProfile>, i: usize| {
                        ax.map_or(at(from, i), |s| s.sample(t).pos)
                    };
                    [sample(pa, 0), sample(pt, 1)]
                };
                let p0 = ends(&pass, 0.0);
                let p3 = ends(&pass, f32::MAX);
                if zones().any(|z| z.meets_segment(from, p0) || z.meets_segment(p0, p3)) {
                    return Err(NackCode::KeepOut);
                }
                Ok(())
            }
            _ => Ok(()),
        }
    }

    /// Brakes both axes to rest at `stop_decel` along the current direction of motion:
    /// the faster axis at `stop_decel`, the other in proportion, so both stop together and
    /// the head stops on the line it was moving along (never off it, towards a box).
    fn brake(&mut self) {
        let [p, t] = &self.axes;
        let vmax = fabsf(p.reference.vel).max(fabsf(t.reference.vel));
        let d = self.cfg.stop_decel;
        for ax in &mut self.axes {
            let acc = if vmax > 0.0 {
                (d * fabsf(ax.reference.vel) / vmax).max(1e-3)
            } else {
                d
            };
            ax.motion = AxisMotion::Ramp { target: 0.0, acc };
        }
    }

    /// Plans `cmd` from the current (resting) references and starts it.
    fn start(&mut self, cmd: PtuCommand) {
        let from = self.reference_deg();
        // A command accepted while moving was checked against the predicted rest position;
        // check again from the actual one (dropped, the head holding, if it now fails).
        if self.check_path(cmd, from).is_err() {
            return;
        }
        let plan = match cmd {
            PtuCommand::MoveTo {
                target,
                max_vel,
                max_acc,
                sync,
            } => {
                let v = umdeg(max_vel).min(self.max_vel);
                let a = umdeg(max_acc).min(self.max_acc);
                let to = [mdeg(target.pan), mdeg(target.tilt)];
                plan::rest_to_rest(from, to, v, a, sync)
            }
            PtuCommand::Sweep {
                from: a,
                to: b,
                velocity,
            } => match plan::sweep(a, b, velocity, from, &self.limits) {
                Ok((approach, pass)) => {
                    self.next = Some(pass);
                    Some(approach)
                }
                Err(_) => None,
            },
            PtuCommand::Home => {
                self.start_homing();
                None
            }
            _ => None,
        };
        if let Some(p) = plan {
            self.run_plan(p);
        }
    }

    fn run_plan(&mut self, plan: Plan) {
        self.plan_us = 0;
        self.segment = plan.segment;
        for (ax, p) in self.axes.iter_mut().zip(plan.axes) {
            ax.motion = match p {
                Some(mut p) => {
                    // Start exactly where the reference is, so chained plans never jump.
                    p.start = ax.reference.pos;
                    AxisMotion::Profile { p, t_us: 0 }
                }
                None => AxisMotion::Hold,
            };
        }
    }

    /// Forgets every motion still to come (a command waiting for the axes to brake, a
    /// sweep's pass, the segment window) and an unfinished homing, which leaves the axes
    /// unhomed. The one place that knows what "abandon motion" clears; what the axes do
    /// now (brake, hold, a new ramp) is the caller's.
    fn abandon_motion(&mut self) {
        self.pending = None;
        self.next = None;
        self.segment = None;
        if matches!(self.mode, Mode::Homing(_)) {
            self.mode = Mode::Run;
            self.homed = false;
        }
    }

    /// Brakes both axes to rest at `stop_decel`, abandoning any motion.
    fn controlled_stop(&mut self) {
        self.abandon_motion();
        self.brake();
    }

    fn start_homing(&mut self) {
        self.abandon_motion();
        self.homed = false;
        let mut phases = [HomePhase::Done; AXES];
        for (ax, ph) in self.axes.iter_mut().zip(phases.iter_mut()) {
            *ph = homing::start(ax);
        }
        self.mode = Mode::Homing(phases);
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
            }
        }
        if self.homed && !homing && self.guard(before, dt) {
            return;
        }
        if all_done {
            if let Some(cmd) = self.pending.take() {
                self.start(cmd);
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
