//! The two-axis servo controller: command handling, trajectory execution, feedback,
//! safety supervision, homing and telemetry, advanced by [`Controller::step`].

use apache_protocol::can::{encode_reply, CanFrame, CanMessage, Reassembler};
use apache_protocol::frame::{self, FrameDecoder, MAX_PTU_FRAME};
use apache_protocol::ptu::{
    FaultCode, Limits, NackCode, PtuCommand, PtuReply, PtuState, StateFlags, AXES,
};
use embedded_hal::digital::InputPin;
use embedded_io::{Read, ReadReady, Write, WriteReady};
use libm::{fabsf, sqrtf};

use crate::config::{axis_limits, mdeg, pan_tilt, umdeg, AxisConfig, Config, ConfigError};
use crate::hw::{AxisInputs, AxisIo, CanBus, Hardware};
use crate::link::{Link, LinkStats, TxRing};
use crate::trajectory::{ramp_step, Reference, ScaledProfile, Trapezoid};

/// Serial bytes read per control step at most (bounds the step's cost; 64 kB/s at 1 kHz).
const RX_BUDGET: usize = 64;
/// CAN frames taken per control step at most.
const CAN_BUDGET: usize = 8;
/// Highest telemetry rate accepted, Hz (one `State` per control step at 1 kHz).
const MAX_TELEMETRY_HZ: u16 = 1000;
/// Time constant of the velocity estimate's low-pass filter, seconds.
const VEL_FILTER_TAU: f32 = 0.003;

/// How one axis's reference moves.
#[derive(Debug, Clone, Copy, PartialEq)]
enum AxisMotion {
    /// Hold the reference position.
    Hold,
    /// Follow a planned profile; `t_us` is the time since it started.
    Profile { p: ScaledProfile, t_us: u32 },
    /// Velocity ramp towards `target` at `acc` (jog, stop, homing seeks).
    Ramp { target: f32, acc: f32 },
}

/// Phase of one axis's homing sequence.
#[derive(Debug, Clone, Copy, PartialEq)]
enum HomePhase {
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

/// A planned motion of both axes, started from the reference positions.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Plan {
    axes: [Option<ScaledProfile>; AXES],
    /// Constant-velocity window `(start, end)` in seconds of plan time (sweeps).
    segment: Option<(f32, f32)>,
}

/// Per-axis runtime state.
#[derive(Debug, Clone, Copy)]
struct AxisState {
    cfg: AxisConfig,
    reference: Reference,
    motion: AxisMotion,
    /// Encoder count (sign-corrected) that corresponds to 0°.
    zero_counts: i32,
    counts: i32,
    pos: f32,
    vel: f32,
    integral: f32,
    duty: f32,
    stall_anchor: i32,
    stall_us: u32,
    inputs: AxisInputs,
    prev_inputs: AxisInputs,
    /// A soft limit constrained this axis's ramp in the last step.
    at_soft_limit: bool,
}

impl AxisState {
    fn new(cfg: AxisConfig) -> Self {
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
    fn idle(&self) -> bool {
        self.reference.vel == 0.0 && !matches!(self.motion, AxisMotion::Profile { .. })
    }

    /// Snaps the reference onto the measurement (after a fault, before re-enabling).
    fn reset_to_measured(&mut self) {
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
}

/// Top-level mode.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Mode {
    /// Normal operation (homed or not).
    Run,
    /// Homing in progress.
    Homing([HomePhase; AXES]),
}

/// The serial link's receive and transmit state.
#[derive(Debug, Clone)]
struct SerialState {
    decoder: FrameDecoder<MAX_PTU_FRAME>,
    tx: TxRing,
    /// A valid frame has arrived: telemetry goes out on this link.
    active: bool,
    /// Sequence number of the next outgoing frame.
    tx_seq: u16,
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
    estop_latched: bool,
    watchdog_tripped: bool,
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
            watchdog_tripped: false,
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
            serial: SerialState {
                decoder: FrameDecoder::new(),
                tx: TxRing::new(),
                active: false,
                tx_seq: 0,
            },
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
            .with(StateFlags::ESTOP, self.estop_latched)
            .with(StateFlags::WATCHDOG, self.watchdog_tripped)
            .with(StateFlags::HOMING, homing)
            .with(StateFlags::IN_SEGMENT, in_segment)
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
        self.handle(Link::Local, 0, cmd)
    }

    fn sample_inputs(&mut self) {
        let [p, t] = &mut self.axes;
        p.inputs = self.hw.pan.read();
        t.inputs = self.hw.tilt.read();
    }

    fn estimate(&mut self, dt: f32) {
        let first = core::mem::replace(&mut self.first_step, false);
        for ax in &mut self.axes {
            let c = ax.signed_counts(ax.inputs.counts);
            let delta = c.wrapping_sub(ax.counts);
            ax.counts = c;
            ax.pos = ax.counts_to_deg(c);
            if first || dt <= 0.0 {
                continue;
            }
            let v_raw = delta as f32 / ax.cfg.counts_per_deg / dt;
            let alpha = dt / (VEL_FILTER_TAU + dt);
            ax.vel += alpha * (v_raw - ax.vel);
        }
    }

    // ----- links -------------------------------------------------------------------------

    fn poll_serial(&mut self) {
        let mut budget = RX_BUDGET;
        let mut buf = [0u8; RX_BUDGET];
        while budget > 0 {
            match self.hw.serial.read_ready() {
                Ok(true) => {}
                Ok(false) => break,
                Err(_) => {
                    self.stats.serial_io_errors = self.stats.serial_io_errors.saturating_add(1);
                    break;
                }
            }
            let chunk = buf.get_mut(..budget).unwrap_or(&mut []);
            let n = match self.hw.serial.read(chunk) {
                Ok(0) => break,
                Ok(n) => n.min(budget),
                Err(_) => {
                    self.stats.serial_io_errors = self.stats.serial_io_errors.saturating_add(1);
                    break;
                }
            };
            budget = budget.saturating_sub(n);
            for i in 0..n {
                let Some(&b) = buf.get(i) else { break };
                let got = match self.serial.decoder.push(b) {
                    None => continue,
                    Some(Ok(raw)) => Ok((raw.seq, frame::decode::<PtuCommand>(raw))),
                    Some(Err(e)) => Err(e),
                };
                match got {
                    Ok((seq, Ok((_, cmd)))) => {
                        self.serial.active = true;
                        let r = self.handle(Link::Serial, seq, cmd);
                        self.answer(Link::Serial, seq, r);
                        if r.is_ok() && cmd == PtuCommand::GetState {
                            self.send(Link::Serial, PtuReply::State(self.state()));
                        }
                    }
                    Ok((seq, Err(_))) => {
                        // Intact frame, but not a command we understand.
                        self.serial.active = true;
                        self.stats.serial_bad_payload =
                            self.stats.serial_bad_payload.saturating_add(1);
                        self.send(
                            Link::Serial,
                            PtuReply::Nack {
                                seq,
                                code: NackCode::BadFrame,
                            },
                        );
                    }
                    Err(_) => {
                        self.stats.serial_dropped = self.stats.serial_dropped.saturating_add(1);
                    }
                }
            }
        }
    }

    fn poll_can(&mut self) {
        for _ in 0..CAN_BUDGET {
            let Some(f) = self.hw.can.receive() else {
                break;
            };
            if f.node() != self.cfg.node_id {
                continue;
            }
            match self.can_rx.push(&f) {
                Ok(None) => {}
                Ok(Some(CanMessage::Command { node, seq, command }))
                    if node == self.cfg.node_id =>
                {
                    self.can_active = true;
                    let r = self.handle(Link::Can, seq, command);
                    self.answer(Link::Can, seq, r);
                    if r.is_ok() && command == PtuCommand::GetState {
                        self.send(Link::Can, PtuReply::State(self.state()));
                    }
                }
                Ok(Some(_)) => {
                    // Replies addressed to our id come from another talker; not for us.
                }
                Err(_) => {
                    self.stats.can_errors = self.stats.can_errors.saturating_add(1);
                    if let Some(seq) = can_first_frame_seq(&f) {
                        self.can_active = true;
                        self.send(
                            Link::Can,
                            PtuReply::Nack {
                                seq,
                                code: NackCode::BadFrame,
                            },
                        );
                    }
                }
            }
        }
    }

    fn answer(&mut self, link: Link, seq: u16, r: Result<(), NackCode>) {
        let reply = match r {
            Ok(()) => PtuReply::Ack { seq },
            Err(code) => PtuReply::Nack { seq, code },
        };
        self.send(link, reply);
    }

    fn send(&mut self, link: Link, reply: PtuReply) {
        match link {
            Link::Serial => {
                let mut buf = [0u8; MAX_PTU_FRAME];
                let seq = self.serial.tx_seq;
                self.serial.tx_seq = seq.wrapping_add(1);
                let ok = match frame::encode(seq, &reply, &mut buf) {
                    Ok(n) => buf.get(..n).is_some_and(|b| self.serial.tx.push_all(b)),
                    Err(_) => false,
                };
                if !ok {
                    self.stats.serial_tx_overruns = self.stats.serial_tx_overruns.saturating_add(1);
                }
            }
            Link::Can => match encode_reply(self.cfg.node_id, &reply) {
                Ok(frames) => {
                    for f in &frames {
                        if !self.hw.can.transmit(f) {
                            self.stats.can_tx_overruns =
                                self.stats.can_tx_overruns.saturating_add(1);
                            break;
                        }
                    }
                }
                Err(_) => self.stats.can_tx_overruns = self.stats.can_tx_overruns.saturating_add(1),
            },
            Link::Local => {}
        }
    }

    fn flush_serial(&mut self) {
        // Bounded: at most two chunks (the ring wraps once).
        for _ in 0..2 {
            if self.serial.tx.is_empty() {
                return;
            }
            match self.hw.serial.write_ready() {
                Ok(true) => {}
                Ok(false) => return,
                Err(_) => {
                    self.stats.serial_io_errors = self.stats.serial_io_errors.saturating_add(1);
                    return;
                }
            }
            match self.hw.serial.write(self.serial.tx.front_chunk()) {
                Ok(n) => self.serial.tx.consume(n),
                Err(_) => {
                    self.stats.serial_io_errors = self.stats.serial_io_errors.saturating_add(1);
                    return;
                }
            }
        }
    }

    fn telemetry(&mut self, dt_us: u32) {
        if self.telemetry_hz == 0 || !(self.serial.active || self.can_active) {
            self.telemetry_acc_us = 0;
            return;
        }
        let period = 1_000_000u32
            .checked_div(u32::from(self.telemetry_hz))
            .unwrap_or(u32::MAX);
        self.telemetry_acc_us = self.telemetry_acc_us.saturating_add(dt_us);
        if self.telemetry_acc_us < period {
            return;
        }
        // Keep the phase, but never queue a burst after a long gap.
        self.telemetry_acc_us = self.telemetry_acc_us.saturating_sub(period).min(period);
        let st = PtuReply::State(self.state());
        if self.serial.active {
            self.send(Link::Serial, st);
        }
        if self.can_active {
            self.send(Link::Can, st);
        }
    }

    // ----- commands ----------------------------------------------------------------------

    fn handle(&mut self, _link: Link, _seq: u16, cmd: PtuCommand) -> Result<(), NackCode> {
        self.stats.commands = self.stats.commands.saturating_add(1);
        // Any valid command proves the host alive: it feeds the watchdog and clears its flag.
        self.since_command_us = 0;
        self.watchdog_tripped = false;
        match cmd {
            PtuCommand::Heartbeat | PtuCommand::GetState => Ok(()),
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
                self.fault = FaultCode::None;
                self.estop_latched = false;
                for ax in &mut self.axes {
                    ax.reset_to_measured();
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
                self.cfg
                    .check_limits(&l)
                    .map_err(|_| NackCode::InvalidArgument)?;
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
                self.pending = None;
                self.next = None;
                self.segment = None;
                for (ax, rate) in self.axes.iter_mut().zip([pan, tilt]) {
                    ax.motion = AxisMotion::Ramp {
                        target: mdeg(rate).clamp(-v, v),
                        acc,
                    };
                }
                Ok(())
            }
            PtuCommand::MoveTo {
                target,
                max_vel,
                max_acc,
                ..
            } => {
                self.motion_allowed(true)?;
                if max_vel == 0 || max_acc == 0 {
                    return Err(NackCode::InvalidArgument);
                }
                if !self.limits.contains(target) {
                    return Err(NackCode::OutOfLimits);
                }
                self.begin(cmd);
                Ok(())
            }
            PtuCommand::Sweep { .. } => {
                self.motion_allowed(true)?;
                // Validate now (the Ack promises the whole sweep fits); plan when at rest.
                self.plan_sweep(cmd, [0.0; AXES]).map(|_| ())?;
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
        if self.fault != FaultCode::None || self.estop_latched {
            return Err(NackCode::FaultActive);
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
        self.next = None;
        self.segment = None;
        if self.axes.iter().all(|a| a.idle()) {
            self.pending = None;
            self.start(cmd);
        } else {
            let acc = self.cfg.stop_decel;
            for ax in &mut self.axes {
                ax.motion = AxisMotion::Ramp { target: 0.0, acc };
            }
            self.pending = Some(cmd);
        }
    }

    /// Plans `cmd` from the current (resting) references and starts it.
    fn start(&mut self, cmd: PtuCommand) {
        let from = self.reference_deg();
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
                plan_move(from, to, v, a, sync)
            }
            PtuCommand::Sweep { .. } => match self.plan_sweep(cmd, from) {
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

    /// Validates a sweep and plans its approach (from `from`) and its pass.
    fn plan_sweep(&self, cmd: PtuCommand, from: [f32; AXES]) -> Result<(Plan, Plan), NackCode> {
        let PtuCommand::Sweep {
            from: a,
            to: b,
            velocity,
        } = cmd
        else {
            return Err(NackCode::InvalidArgument);
        };
        if velocity == 0 {
            return Err(NackCode::InvalidArgument);
        }
        if !self.limits.contains(a) || !self.limits.contains(b) {
            return Err(NackCode::OutOfLimits);
        }
        let pa = [mdeg(a.pan), mdeg(a.tilt)];
        let pb = [mdeg(b.pan), mdeg(b.tilt)];
        let [dx, dy] = [pb[0] - pa[0], pb[1] - pa[1]];
        let len = sqrtf(dx * dx + dy * dy);
        if len <= 0.0 {
            return Err(NackCode::InvalidArgument);
        }
        let u = [dx / len, dy / len];
        let umax = fabsf(u[0]).max(fabsf(u[1]));
        let v = umdeg(velocity);
        // Path speed and acceleration such that no single axis exceeds its limits.
        if v * umax > self.max_vel * 1.0001 {
            return Err(NackCode::InvalidArgument);
        }
        let acc = self.max_acc / umax;
        let ramp = v * v / (2.0 * acc);
        let p0 = [pa[0] - u[0] * ramp, pa[1] - u[1] * ramp];
        let p3 = [pb[0] + u[0] * ramp, pb[1] + u[1] * ramp];
        // The box of soft limits is convex, so the straight ramps stay inside iff their
        // ends do; the approach runs between two inside points likewise.
        let inside = |p: [f32; AXES]| {
            p.iter().enumerate().all(|(i, &x)| {
                let (lo, hi) = axis_limits(&self.limits, i);
                x >= lo && x <= hi
            })
        };
        if !inside(p0) || !inside(p3) {
            return Err(NackCode::OutOfLimits);
        }
        let approach = plan_move(from, p0, self.max_vel, self.max_acc, true).unwrap_or(Plan {
            axes: [None, None],
            segment: None,
        });
        let prof = Trapezoid::new(len + 2.0 * ramp, v, acc).ok_or(NackCode::InvalidArgument)?;
        let window = (prof.cruise_start(), prof.cruise_end());
        let pass = Plan {
            axes: [
                Some(ScaledProfile {
                    start: p0[0],
                    scale: u[0],
                    profile: prof,
                }),
                Some(ScaledProfile {
                    start: p0[1],
                    scale: u[1],
                    profile: prof,
                }),
            ],
            segment: Some(window),
        };
        Ok((approach, pass))
    }

    fn controlled_stop(&mut self) {
        self.pending = None;
        self.next = None;
        self.segment = None;
        if matches!(self.mode, Mode::Homing(_)) {
            // Abandoned homing leaves the axes unhomed.
            self.mode = Mode::Run;
            self.homed = false;
        }
        let acc = self.cfg.stop_decel;
        for ax in &mut self.axes {
            ax.motion = AxisMotion::Ramp { target: 0.0, acc };
        }
    }

    fn start_homing(&mut self) {
        self.homed = false;
        self.pending = None;
        self.next = None;
        self.segment = None;
        let mut phases = [HomePhase::Done; AXES];
        for (ax, ph) in self.axes.iter_mut().zip(phases.iter_mut()) {
            let on = ax.inputs.home;
            // Half-moon flag: active on the positive side, so seek negative when active.
            let dir = if on { -1.0 } else { 1.0 };
            *ph = HomePhase::Seek {
                dir,
                start: ax.pos,
                initial: on,
            };
            let h = ax.cfg.homing;
            ax.motion = AxisMotion::Ramp {
                target: dir * h.seek_vel,
                acc: h.acc,
            };
        }
        self.mode = Mode::Homing(phases);
    }

    // ----- supervision -------------------------------------------------------------------

    fn latch(&mut self, f: FaultCode) {
        if self.fault == FaultCode::None {
            self.fault = f;
        }
        self.pending = None;
        self.next = None;
        self.segment = None;
        if matches!(self.mode, Mode::Homing(_)) {
            self.mode = Mode::Run;
            self.homed = false;
        }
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
            self.controlled_stop();
        }
    }

    // ----- references and homing ---------------------------------------------------------

    fn advance(&mut self, dt: f32, dt_us: u32) {
        if let Mode::Homing(phases) = self.mode {
            self.homing(phases);
        }
        let homing = matches!(self.mode, Mode::Homing(_));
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
        if all_done {
            if let Some(cmd) = self.pending.take() {
                self.start(cmd);
            } else if let Some(plan) = self.next.take() {
                self.run_plan(plan);
            }
        }
    }

    fn homing(&mut self, mut phases: [HomePhase; AXES]) {
        let mut failed = false;
        for (ax, ph) in self.axes.iter_mut().zip(phases.iter_mut()) {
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
                        failed = true;
                    }
                }
                HomePhase::Brake { edge } => {
                    if ax.reference.vel == 0.0 {
                        let target = edge - h.back_off_deg;
                        let d = target - ax.reference.pos;
                        match Trapezoid::new(fabsf(d), h.seek_vel, h.acc) {
                            Some(profile) => {
                                let p = ScaledProfile {
                                    start: ax.reference.pos,
                                    scale: if d >= 0.0 { 1.0 } else { -1.0 },
                                    profile,
                                };
                                ax.motion = AxisMotion::Profile { p, t_us: 0 };
                                *ph = HomePhase::BackOff;
                            }
                            None => failed = true,
                        }
                    }
                }
                HomePhase::BackOff => {
                    if matches!(ax.motion, AxisMotion::Hold) {
                        if ax.inputs.home {
                            failed = true;
                        } else {
                            *ph = HomePhase::Approach { start: ax.pos };
                            ax.motion = AxisMotion::Ramp {
                                target: h.approach_vel,
                                acc: h.acc,
                            };
                        }
                    }
                }
                HomePhase::Approach { start } => {
                    if ax.inputs.home {
                        // Latch: this count is the home position. Shift the reference with
                        // the frame so the servo sees no jump.
                        let home_counts = (h.home_position_deg * ax.cfg.counts_per_deg) as i32;
                        let new_zero = ax.counts.wrapping_sub(home_counts);
                        let shift =
                            new_zero.wrapping_sub(ax.zero_counts) as f32 / ax.cfg.counts_per_deg;
                        ax.zero_counts = new_zero;
                        ax.pos -= shift;
                        ax.reference.pos -= shift;
                        ax.motion = AxisMotion::Ramp {
                            target: 0.0,
                            acc: h.acc,
                        };
                        *ph = HomePhase::Latched;
                    } else if fabsf(ax.pos - start) > 4.0 * h.back_off_deg + 1.0 {
                        failed = true;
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
        }
        if failed {
            self.latch(FaultCode::HomingFailed);
            return;
        }
        if phases.iter().all(|p| *p == HomePhase::Done) {
            // Braking after the latch carries an axis past its home position by
            // approach_vel² / 2·acc (hundredths of a degree); with the home position on a
            // soft limit (allowed) that is outside it. The reference steps back onto the
            // limit, a step the servo takes in a few milliseconds.
            for (i, ax) in self.axes.iter_mut().enumerate() {
                let (lo, hi) = axis_limits(&self.limits, i);
                if lo <= hi {
                    ax.reference.pos = ax.reference.pos.clamp(lo, hi);
                }
            }
            self.mode = Mode::Run;
            self.homed = true;
        } else {
            self.mode = Mode::Homing(phases);
        }
    }

    // ----- feedback ----------------------------------------------------------------------

    fn servo(&mut self, dt: f32) {
        for ax in &mut self.axes {
            let g = ax.cfg.gains;
            let r = ax.reference;
            let e = r.pos - ax.pos;
            let friction = if r.vel > 0.0 {
                g.kff_friction
            } else if r.vel < 0.0 {
                -g.kff_friction
            } else {
                0.0
            };
            let ff = g.kff_vel * r.vel + g.kff_acc * r.acc + friction;
            let pd = g.kp * e + g.kd * (r.vel - ax.vel);
            let unsat = ff + pd + ax.integral;
            // Anti-windup: integrate only when the output is not saturated in the direction
            // the error pushes.
            let saturated = fabsf(unsat) >= g.duty_limit && (unsat > 0.0) == (e > 0.0);
            if !saturated {
                ax.integral = (ax.integral + g.ki * e * dt).clamp(-g.i_limit, g.i_limit);
            }
            ax.duty = (ff + pd + ax.integral).clamp(-g.duty_limit, g.duty_limit);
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

/// Plans a rest-to-rest move from `from` to `to`: one shared profile scaled per axis when
/// `sync` (a straight line, both arrive together), else one profile per axis.
fn plan_move(from: [f32; AXES], to: [f32; AXES], v: f32, a: f32, sync: bool) -> Option<Plan> {
    let d = [to[0] - from[0], to[1] - from[1]];
    let dmax = fabsf(d[0]).max(fabsf(d[1]));
    if dmax <= 0.0 {
        return Some(Plan {
            axes: [None, None],
            segment: None,
        });
    }
    let mut axes = [None, None];
    if sync {
        let profile = Trapezoid::new(dmax, v, a)?;
        for (slot, (&di, &f)) in axes.iter_mut().zip(d.iter().zip(from.iter())) {
            if di != 0.0 {
                *slot = Some(ScaledProfile {
                    start: f,
                    scale: di / dmax,
                    profile,
                });
            }
        }
    } else {
        for (slot, (&di, &f)) in axes.iter_mut().zip(d.iter().zip(from.iter())) {
            if di != 0.0 {
                let profile = Trapezoid::new(fabsf(di), v, a)?;
                *slot = Some(ScaledProfile {
                    start: f,
                    scale: if di > 0.0 { 1.0 } else { -1.0 },
                    profile,
                });
            }
        }
    }
    Some(Plan {
        axes,
        segment: None,
    })
}

/// The sequence number of a command's first CAN frame, so a malformed one can be Nacked.
fn can_first_frame_seq(f: &CanFrame) -> Option<u16> {
    use apache_protocol::can::function as fc;
    let first = matches!(
        f.function(),
        fc::STOP | fc::MOVE_A | fc::SWEEP_A | fc::VELOCITY | fc::LIMITS_A | fc::CONTROL
    );
    match f.payload() {
        [lo, hi, ..] if first => Some(u16::from_le_bytes([*lo, *hi])),
        _ => None,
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
