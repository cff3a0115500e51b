//! The controller's command handling: admitting a command, checking a path against the
//! soft limits and the keep-out boxes, braking, and starting plans and homing.

use apache_protocol::can::CanFrame;
use apache_protocol::ptu::{FaultCode, NackCode, PtuCommand, AXES};
use embedded_hal::digital::InputPin;
use embedded_io::{Read, ReadReady, Write, WriteReady};
use libm::fabsf;

use super::{Controller, Mode, MAX_TELEMETRY_HZ};
use crate::axis::AxisMotion;
use crate::config::{axis_limits, mdeg, umdeg, ConfigError};
use crate::homing::{self, HomePhase};
use crate::hw::{AxisIo, CanBus};
use crate::keepout::{at, Zone};
use crate::nv::NvStore;
use crate::plan::{self, Plan};

impl<PAN, TILT, ESTOP, SER, CAN, NV> Controller<PAN, TILT, ESTOP, SER, CAN, NV>
where
    PAN: AxisIo,
    TILT: AxisIo,
    ESTOP: InputPin,
    SER: Read + ReadReady + Write + WriteReady,
    CAN: CanBus<Frame = CanFrame>,
    NV: NvStore,
{
    pub(super) fn handle(&mut self, cmd: PtuCommand) -> Result<(), NackCode> {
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
                self.persist_latch();
                Ok(())
            }
            PtuCommand::ClearEStop => {
                self.estop_cmd = false;
                self.persist_latch();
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
                    || self.next.is_some()
                    || self.chain.busy();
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
                if self.axes.iter().any(|a| !a.idle())
                    || self.pending.is_some()
                    || self.chain.busy()
                {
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
            PtuCommand::Sweep { from, to, velocity } => {
                self.motion_allowed(true)?;
                // Validate now (the Ack promises the whole sweep fits); plan when at rest.
                self.check_path(cmd, self.rest_position())?;
                let line = plan::line(from, to, velocity, &self.limits)?;
                self.begin(cmd);
                // Sweeps queued from now on are blended from this one.
                self.chain.tail = Some(line);
                Ok(())
            }
            PtuCommand::QueueSweep { from, to, velocity } => {
                let single = PtuCommand::Sweep { from, to, velocity };
                match self.chain.tail {
                    None => self.handle(single),
                    Some(prev) => {
                        self.motion_allowed(true)?;
                        self.queue_sweep(prev, single)
                    }
                }
            }
        }
    }

    pub(super) fn estop_pressed(&mut self) -> bool {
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

    /// Queues sweep `cmd` behind the chain whose last sweep is `prev`: it passes the checks
    /// of a single sweep flown from `prev`'s ramp-out point (where the head comes to rest
    /// if the turn is not blended), and the blended turn into it is kept only when it stays
    /// inside the soft limits and clear of every keep-out box.
    fn queue_sweep(&mut self, prev: plan::Line, cmd: PtuCommand) -> Result<(), NackCode> {
        let PtuCommand::Sweep { from, to, velocity } = cmd else {
            return Err(NackCode::InvalidArgument);
        };
        if self.chain.queue.is_full() {
            return Err(NackCode::Busy);
        }
        self.check_path(cmd, prev.p3)?;
        let line = plan::line(from, to, velocity, &self.limits)?;
        let turn = plan::turn(&prev, &line, &self.limits).filter(|t| {
            let (lo, hi) = t.bounds();
            !self
                .zones()
                .any(|z| !z.contains(prev.b) && z.meets_rect(lo, hi, 0.0))
        });
        self.chain
            .queue
            .push_back(plan::Queued { cmd, line, turn })
            .map_err(|_| NackCode::Busy)?;
        self.chain.tail = Some(line);
        Ok(())
    }

    /// Hands a pass over to the next queued sweep's blended turn when its cruise phase
    /// ended in this period, and a finished turn over to its pass (entered at its cruise
    /// start, so the line is flown exactly as a single sweep's). `dt_us` is the period; the
    /// references are for plan time `plan_us`. The time past each hand-over is carried
    /// into the next part, so a chain takes exactly the sum of its parts.
    pub(super) fn blend(&mut self, dt_us: u32) {
        if let Some((_, end)) = self.segment {
            let end_us = (end * 1e6) as u32;
            let crossed = self.plan_us.saturating_sub(dt_us) < end_us && self.plan_us >= end_us;
            let blended = self.chain.queue.front().is_some_and(|q| q.turn.is_some());
            if crossed && blended {
                if let Some(plan::Queued {
                    line,
                    turn: Some(turn),
                    ..
                }) = self.chain.queue.pop_front()
                {
                    let Ok(pass) = line.pass() else {
                        return;
                    };
                    let t_us = self.plan_us.saturating_sub(end_us);
                    let t = t_us as f32 * 1e-6;
                    for (ax, c) in self.axes.iter_mut().zip(turn.axes) {
                        ax.reference = c.sample(t);
                        ax.motion = AxisMotion::Turn { c, t_us };
                    }
                    self.segment = None;
                    self.chain.after_turn = Some(pass);
                }
            }
        }
        let ended = self.axes.iter().all(|a| match a.motion {
            AxisMotion::Turn { c, t_us } => t_us as f32 * 1e-6 >= c.duration(),
            _ => false,
        });
        if !ended {
            return;
        }
        let over_us = self.axes.iter().fold(0u32, |m, a| match a.motion {
            AxisMotion::Turn { c, t_us } => m.max(t_us.saturating_sub((c.duration() * 1e6) as u32)),
            _ => m,
        });
        match self.chain.after_turn.take() {
            Some(pass) => {
                let start = pass.segment.map_or(0.0, |(s, _)| s);
                let t_us = ((start * 1e6) as u32).saturating_add(over_us);
                self.run_plan_at(pass, t_us);
            }
            None => {
                for ax in &mut self.axes {
                    ax.reference.vel = 0.0;
                    ax.reference.acc = 0.0;
                    ax.motion = AxisMotion::Hold;
                }
            }
        }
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
    pub(super) fn zones(&self) -> impl Iterator<Item = Zone> + '_ {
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
            }
            | PtuCommand::QueueSweep {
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
    pub(super) fn brake(&mut self) {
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
    pub(super) fn start(&mut self, cmd: PtuCommand) {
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

    /// Starts `plan` at its own time `t_us` (a pass entered at its cruise phase after a
    /// turn), from its own start positions: the turn ended exactly where the plan is then.
    fn run_plan_at(&mut self, plan: Plan, t_us: u32) {
        self.plan_us = t_us;
        self.segment = plan.segment;
        let t = t_us as f32 * 1e-6;
        for (ax, p) in self.axes.iter_mut().zip(plan.axes) {
            match p {
                Some(p) => {
                    ax.reference = p.sample(t);
                    ax.motion = AxisMotion::Profile { p, t_us };
                }
                None => {
                    ax.reference.vel = 0.0;
                    ax.reference.acc = 0.0;
                    ax.motion = AxisMotion::Hold;
                }
            }
        }
    }

    pub(super) fn run_plan(&mut self, plan: Plan) {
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
    pub(super) fn abandon_motion(&mut self) {
        self.pending = None;
        self.next = None;
        self.segment = None;
        self.chain.clear();
        if matches!(self.mode, Mode::Homing(_)) {
            self.mode = Mode::Run;
            self.homed = false;
        }
    }

    /// Brakes both axes to rest at `stop_decel`, abandoning any motion.
    pub(super) fn controlled_stop(&mut self) {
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
}
