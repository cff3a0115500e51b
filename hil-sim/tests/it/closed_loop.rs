//! Closed-loop tests: the real firmware on the simulated plant, driven through real frames
//! (serial COBS frames and CAN), as the host daemon drives it.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use apache_hil_sim::ptu::{SimPtu, SimPtuConfig};
use apache_protocol::can::{encode_command, CanMessage, Reassembler};
use apache_protocol::frame::{encode, Decoder, MAX_PTU_FRAME};
use apache_protocol::ptu::{
    FaultCode, KeepOut, Limits, NackCode, PanTilt, PtuCommand, PtuReply, PtuState, StateFlags,
};

/// The session id of the test host's heartbeats.
const SESSION: u32 = 1;

/// A minimal host: frames commands, feeds heartbeats, collects replies and telemetry.
struct Host {
    ptu: SimPtu,
    seq: u16,
    dec: Decoder<PtuReply, MAX_PTU_FRAME>,
    replies: Vec<PtuReply>,
    states: Vec<PtuState>,
    heartbeat: bool,
    since_hb: f64,
    rx: Vec<u8>,
    /// Simulated time of the last command sent (the watchdog's reference).
    last_sent_s: f64,
}

impl Host {
    fn new(cfg: SimPtuConfig) -> Self {
        let mut h = Self {
            ptu: SimPtu::new(cfg),
            seq: 0,
            dec: Decoder::new(),
            replies: Vec::new(),
            states: Vec::new(),
            heartbeat: true,
            since_hb: 0.0,
            rx: Vec::new(),
            last_sent_s: 0.0,
        };
        // Open the controller session at once, as the daemon does on link-up.
        h.send(PtuCommand::Heartbeat { session: SESSION });
        h
    }

    fn send(&mut self, cmd: PtuCommand) -> u16 {
        self.seq = self.seq.wrapping_add(1);
        let mut buf = [0u8; MAX_PTU_FRAME];
        let n = encode(self.seq, &cmd, &mut buf).unwrap();
        self.ptu.push_rx(&buf[..n]);
        self.last_sent_s = self.ptu.time_s();
        self.seq
    }

    /// Sends `cmd`, runs until its reply arrives (at most 50 ms) and returns it.
    fn call(&mut self, cmd: PtuCommand) -> Result<(), NackCode> {
        let seq = self.send(cmd);
        for _ in 0..50 {
            self.run_ms(1);
            let found = self.replies.iter().rev().find_map(|r| match *r {
                PtuReply::Ack { seq: s } if s == seq => Some(Ok(())),
                PtuReply::Nack { seq: s, code } if s == seq => Some(Err(code)),
                _ => None,
            });
            if let Some(r) = found {
                return r;
            }
        }
        panic!("no reply to {cmd:?}");
    }

    fn run_ms(&mut self, ms: u32) {
        for _ in 0..ms {
            self.tick(|_| {});
        }
    }

    /// Advances 1 ms, feeding heartbeats every 50 ms, and calls `f` with the PTU.
    fn tick(&mut self, mut f: impl FnMut(&SimPtu)) {
        if self.heartbeat {
            self.since_hb += 1e-3;
            if self.since_hb >= 0.05 {
                self.since_hb = 0.0;
                self.send(PtuCommand::Heartbeat { session: SESSION });
            }
        }
        self.ptu.step(1e-3);
        self.rx.clear();
        self.ptu.drain_tx(&mut self.rx);
        for &b in &self.rx {
            if let Some(Ok((_, r))) = self.dec.push(b) {
                match r {
                    PtuReply::State(s) => self.states.push(s),
                    r => self.replies.push(r),
                }
            }
        }
        f(&self.ptu);
    }

    fn last_state(&self) -> PtuState {
        *self.states.last().expect("telemetry")
    }

    fn home(&mut self) -> f64 {
        assert_eq!(self.call(PtuCommand::Home), Ok(()));
        let t0 = self.ptu.time_s();
        for _ in 0..10_000 {
            self.run_ms(10);
            let s = self.last_state();
            if s.flags.has(StateFlags::HOMED) && !s.flags.has(StateFlags::HOMING) {
                return self.ptu.time_s() - t0;
            }
            assert_eq!(s.fault, FaultCode::None);
        }
        panic!("homing did not finish");
    }

    fn move_to(&mut self, pan: f64, tilt: f64) -> Result<(), NackCode> {
        self.call(PtuCommand::MoveTo {
            target: PanTilt::from_deg(pan, tilt).unwrap(),
            max_vel: 60_000,
            max_acc: 120_000,
            sync: true,
        })
    }

    /// Runs until MOVING clears (at most `max_s`).
    fn wait_idle(&mut self, max_s: f64) {
        let t0 = self.ptu.time_s();
        self.run_ms(20);
        while self.ptu.time_s() - t0 < max_s {
            self.run_ms(5);
            if !self.last_state().flags.has(StateFlags::MOVING) {
                return;
            }
        }
        panic!("still moving after {max_s} s");
    }
}

fn homed_host() -> Host {
    let mut h = Host::new(SimPtuConfig::default());
    h.home();
    h
}

#[test]
fn motion_is_refused_until_homed_and_homing_takes_a_few_seconds() {
    // From the flag's active side (default pose) and from its inactive side.
    for (pan0, tilt0) in [(23.4, -7.9), (-41.0, 12.5)] {
        let mut cfg = SimPtuConfig::default();
        cfg.plant.axes[0].initial_deg = pan0;
        cfg.plant.axes[1].initial_deg = tilt0;
        let mut h = Host::new(cfg);
        assert_eq!(h.move_to(10.0, 0.0), Err(NackCode::NotHomed));
        assert_eq!(
            h.call(PtuCommand::Velocity { pan: 1000, tilt: 0 }),
            Err(NackCode::NotHomed)
        );
        let t = h.home();
        eprintln!("homing from ({pan0}, {tilt0}) took {t:.2} s");
        assert!(t < 5.0, "homing took {t} s");
        // Home is the flag edge at 0° of the plant, latched within a few encoder counts.
        let (p, t) = h.ptu.pose_deg();
        let s = h.last_state();
        let fw = s.position.to_deg();
        assert!(
            (p - fw.0).abs() < 0.01 && (t - fw.1).abs() < 0.01,
            "{p} {t} vs {fw:?}"
        );
        assert!(p.abs() < 0.05 && t.abs() < 0.05, "{p} {t}");
        assert_eq!(h.move_to(10.0, 5.0), Ok(()));
        h.wait_idle(3.0);
        let (p, t) = h.ptu.pose_deg();
        assert!((p - 10.0).abs() < 0.01 && (t - 5.0).abs() < 0.01);
    }
}

#[test]
fn thirty_degree_move_settles_without_overshoot() {
    let mut h = homed_host();
    assert_eq!(h.move_to(-15.0, -10.0), Ok(()));
    h.wait_idle(3.0);
    h.run_ms(300);
    let target = 15.0;
    let start = h.ptu.time_s();
    assert_eq!(h.move_to(target, 20.0), Ok(()));
    let mut overshoot: f64 = 0.0;
    let mut settled_at = None;
    let mut worst_after = 0.0f64;
    for _ in 0..3000 {
        h.tick(|_| {});
        let (p, t) = h.ptu.pose_deg();
        overshoot = overshoot.max(p - target).max(t - 20.0);
        let err = (p - target).abs().max((t - 20.0).abs());
        if err <= 0.01 {
            settled_at.get_or_insert(h.ptu.time_s() - start);
        } else if settled_at.is_some() {
            worst_after = worst_after.max(err);
            settled_at = None;
        }
    }
    let settled = settled_at.expect("settled within 0.01°");
    eprintln!("30° move: settled (0.01°) after {settled:.3} s, overshoot {overshoot:.4}°");
    assert!(overshoot < 0.05, "overshoot {overshoot}");
    // The trapezoid takes 1.0 s; settling must follow promptly.
    assert!(settled < 1.3, "settled after {settled}");
}

fn sweep_tracking(vel_deg_s: f64) -> f64 {
    let mut h = homed_host();
    let (from, to) = (
        PanTilt::from_deg(-20.0, 5.0).unwrap(),
        PanTilt::from_deg(25.0, 5.0).unwrap(),
    );
    let cmd = PtuCommand::Sweep {
        from,
        to,
        velocity: (vel_deg_s * 1000.0) as u32,
    };
    assert_eq!(h.call(cmd), Ok(()));
    let mut worst: f64 = 0.0;
    let mut in_segment_ms = 0;
    let mut done = false;
    for _ in 0..20_000 {
        h.tick(|_| {});
        let s = h.last_state();
        let (p, t) = h.ptu.pose_deg();
        // Over the segment the actual pan must be on the line at the commanded velocity:
        // compare the speed and the tilt line, and the position against the reference.
        if (-20.0..=25.0).contains(&p) && s.flags.has(StateFlags::IN_SEGMENT) {
            in_segment_ms += 1;
            // The firmware's reference is from its last tick; the plant is `lag` ahead.
            let lag = h.ptu.time_s() - h.ptu.controller().time_us() as f64 * 1e-6;
            let r = h.ptu.controller().reference();
            let ideal = |i: usize| f64::from(r[i].pos) + f64::from(r[i].vel) * lag;
            let err = (p - ideal(0)).abs().max((t - ideal(1)).abs());
            worst = worst.max(err);
            if std::env::var("DBG").is_ok() && in_segment_ms % 25 == 1 {
                eprintln!(
                    "{in_segment_ms} {p:.4} err {:.4} {:.4}",
                    p - ideal(0),
                    t - ideal(1)
                );
            }
            let (v, _) = h.ptu.velocity_deg_s();
            assert!(
                (v - vel_deg_s).abs() < 0.05 * vel_deg_s + 0.5,
                "speed {v} at {p}"
            );
        }
        if in_segment_ms > 0 && !s.flags.has(StateFlags::MOVING) {
            done = true;
            break;
        }
    }
    assert!(done, "sweep finished");
    let expect_ms = 45.0 / vel_deg_s * 1000.0;
    assert!(
        (f64::from(in_segment_ms) - expect_ms).abs() < 0.05 * expect_ms + 20.0,
        "{in_segment_ms} ms in segment"
    );
    worst
}

#[test]
fn sweeps_track_within_five_hundredths() {
    for v in [10.0, 20.0, 40.0] {
        let worst = sweep_tracking(v);
        eprintln!("sweep {v}°/s: worst tracking error {worst:.4}°");
        assert!(worst < 0.05, "sweep {v}: {worst}");
    }
}

#[test]
fn heartbeat_loss_stops_the_axes_within_100_ms_of_the_deadline() {
    let mut h = homed_host();
    assert_eq!(
        h.call(PtuCommand::Velocity {
            pan: 60_000,
            tilt: -30_000
        }),
        Ok(())
    );
    h.run_ms(1200);
    assert!(h.ptu.velocity_deg_s().0 > 59.0, "at speed");
    h.heartbeat = false;
    let deadline = h.last_sent_s + 0.250;
    let mut stopped_at = None;
    for _ in 0..1500 {
        h.tick(|_| {});
        let (vp, vt) = h.ptu.velocity_deg_s();
        // "Stopped": below 0.2°/s from then on (the integrator may later creep the axis by
        // a count or two against stiction, which is position holding, not motion).
        if vp.abs() < 0.2 && vt.abs() < 0.2 {
            stopped_at.get_or_insert(h.ptu.time_s());
        } else {
            stopped_at = None;
        }
    }
    let stopped = stopped_at.expect("stopped");
    eprintln!(
        "watchdog: stopped {:.1} ms after the deadline",
        (stopped - deadline) * 1e3
    );
    assert!(stopped > deadline, "stopped before the deadline");
    assert!(
        stopped - deadline < 0.100,
        "stopped {} s after the deadline",
        stopped - deadline
    );
    let s = h.last_state();
    assert!(s.flags.has(StateFlags::WATCHDOG) && s.fault == FaultCode::None);
    h.heartbeat = true;
    h.run_ms(100);
    assert!(!h.last_state().flags.has(StateFlags::WATCHDOG));
    // Still homed and able to move: the stop was controlled, not a fault.
    assert_eq!(h.move_to(0.0, 0.0), Ok(()));
}

#[test]
fn estop_is_latched_until_cleared_after_release() {
    let mut h = homed_host();
    assert_eq!(h.move_to(90.0, 0.0), Ok(()));
    h.run_ms(700);
    h.ptu.set_estop(true);
    h.run_ms(20);
    let s = h.last_state();
    assert!(s.flags.has(StateFlags::ESTOP) && s.flags.has(StateFlags::FAULT));
    assert_eq!(s.fault, FaultCode::EStop);
    assert!(h.ptu.plant().axes.iter().all(|a| !a.enabled), "bridges off");
    h.run_ms(1000);
    assert_eq!(h.ptu.velocity_deg_s(), (0.0, 0.0), "coasted to rest");
    assert_eq!(h.move_to(0.0, 0.0), Err(NackCode::FaultActive));
    assert_eq!(
        h.call(PtuCommand::ClearFault),
        Err(NackCode::FaultActive),
        "still pressed"
    );
    h.ptu.set_estop(false);
    h.run_ms(20);
    assert!(
        h.last_state().flags.has(StateFlags::ESTOP),
        "latched after release"
    );
    assert_eq!(h.call(PtuCommand::ClearFault), Ok(()));
    h.run_ms(20);
    let s = h.last_state();
    assert!(!s.flags.has(StateFlags::ESTOP) && !s.flags.has(StateFlags::FAULT));
    assert!(s.flags.has(StateFlags::HOMED));
    assert_eq!(h.move_to(0.0, 0.0), Ok(()));
    h.wait_idle(4.0);
    assert!(h.ptu.pose_deg().0.abs() < 0.01);
}

#[test]
fn end_of_travel_switch_stops_the_axis() {
    // Soft limits deliberately beyond the plant's 175° switch (mechanical range widened).
    let mut cfg = SimPtuConfig::default();
    cfg.firmware.axes[0].mech_min_deg = -180.0;
    cfg.firmware.axes[0].mech_max_deg = 180.0;
    cfg.limits.max.pan = 177_500;
    cfg.firmware.envelope.max.pan = 177_500;
    let mut h = Host::new(cfg);
    h.home();
    assert_eq!(h.move_to(177.0, 0.0), Ok(()));
    h.run_ms(4000);
    let s = h.last_state();
    assert_eq!(s.fault, FaultCode::LimitSwitchPan);
    assert!(s.flags.has(StateFlags::LIMIT));
    let (p, _) = h.ptu.pose_deg();
    assert!(
        (175.0..178.0).contains(&p),
        "stopped past the switch, before the hard stop: {p}"
    );
    assert_eq!(h.call(PtuCommand::ClearFault), Ok(()));
    // Driving further into the switch trips again; driving out of it works.
    assert_eq!(
        h.call(PtuCommand::Velocity {
            pan: 5_000,
            tilt: 0
        }),
        Ok(())
    );
    h.run_ms(50);
    assert_eq!(h.last_state().fault, FaultCode::LimitSwitchPan);
    assert_eq!(h.call(PtuCommand::ClearFault), Ok(()));
    assert_eq!(h.move_to(170.0, 0.0), Ok(()));
    h.wait_idle(3.0);
    assert!((h.ptu.pose_deg().0 - 170.0).abs() < 0.01);
    assert_eq!(h.last_state().fault, FaultCode::None);
}

#[test]
fn stall_and_encoder_failure_fault_and_disable_the_motor() {
    // Following-error threshold raised so the stall detector itself must catch it.
    let mut cfg = SimPtuConfig::default();
    cfg.firmware.following_error_deg = 30.0;
    let mut h = Host::new(cfg);
    h.home();
    h.ptu.set_stall(0, true);
    assert_eq!(h.move_to(30.0, 0.0), Ok(()));
    h.run_ms(600);
    assert_eq!(h.last_state().fault, FaultCode::StallPan);
    assert!(!h.ptu.plant().axes[0].enabled);
    assert!(
        !h.last_state().flags.has(StateFlags::HOMED),
        "position no longer trusted"
    );
    h.ptu.set_stall(0, false);
    assert_eq!(h.call(PtuCommand::ClearFault), Ok(()));
    assert_eq!(h.move_to(0.0, 0.0), Err(NackCode::NotHomed));
    h.home();

    // Frozen encoder on tilt with the default thresholds: the axis runs away from what the
    // firmware sees, and it must fault within a fraction of a second, well inside the range.
    let mut h = homed_host();
    h.ptu.set_encoder_fault(1, true);
    assert_eq!(h.move_to(0.0, 20.0), Ok(()));
    h.run_ms(1000);
    let s = h.last_state();
    assert!(
        matches!(
            s.fault,
            FaultCode::StallTilt | FaultCode::FollowingErrorTilt
        ),
        "{:?}",
        s.fault
    );
    assert!(!h.ptu.plant().axes[1].enabled);
    let (_, t) = h.ptu.pose_deg();
    assert!(t.abs() < 10.0, "tilt ran to {t}");
}

#[test]
fn bad_frames_are_nacked_or_dropped_and_counted() {
    let mut h = homed_host();
    // An intact frame whose payload is not a command: Nack(BadFrame) with its seq.
    let mut buf = [0u8; 64];
    let n = encode(4242, &[0xFFu8, 0xFF, 0xFF], &mut buf).unwrap();
    h.ptu.push_rx(&buf[..n]);
    h.run_ms(5);
    assert!(h.replies.contains(&PtuReply::Nack {
        seq: 4242,
        code: NackCode::BadFrame
    }));
    // A frame with a flipped bit: dropped silently, counted.
    let n = encode(4343, &PtuCommand::Stop, &mut buf).unwrap();
    buf[2] ^= 0x10;
    h.ptu.push_rx(&buf[..n]);
    h.run_ms(5);
    assert!(!h.replies.iter().any(|r| matches!(
        r,
        PtuReply::Ack { seq: 4343 } | PtuReply::Nack { seq: 4343, .. }
    )));
    assert_eq!(h.ptu.controller().stats().serial_dropped, 1);
    assert_eq!(h.ptu.controller().stats().serial_bad_payload, 1);
    // Typed Nacks for refused commands.
    assert_eq!(h.move_to(171.0, 0.0), Err(NackCode::OutOfLimits));
    let sweep = PtuCommand::Sweep {
        from: PanTilt::from_deg(150.0, 0.0).unwrap(),
        to: PanTilt::from_deg(169.0, 0.0).unwrap(),
        velocity: 40_000,
    };
    assert_eq!(
        h.call(sweep),
        Err(NackCode::OutOfLimits),
        "ramp-out would pass 170°"
    );
    let zero = PtuCommand::Sweep {
        from: PanTilt::from_deg(0.0, 0.0).unwrap(),
        to: PanTilt::from_deg(10.0, 0.0).unwrap(),
        velocity: 0,
    };
    assert_eq!(h.call(zero), Err(NackCode::InvalidArgument));
    assert_eq!(h.call(PtuCommand::Home), Ok(()));
    assert_eq!(h.call(PtuCommand::Home), Err(NackCode::Busy));
}

#[test]
fn can_link_carries_the_same_commands() {
    let mut ptu = SimPtu::new(SimPtuConfig::default());
    let node = 1;
    let mut rx: Reassembler<1> = Reassembler::new();
    let mut replies = Vec::new();
    let mut states = Vec::new();
    let mut seq = 0u16;
    let mut out = Vec::new();
    let mut send = |ptu: &mut SimPtu, cmd: PtuCommand| {
        seq += 1;
        for f in encode_command(node, seq, &cmd).unwrap() {
            ptu.push_can_rx(f);
        }
        seq
    };
    let mut run =
        |ptu: &mut SimPtu, ms: u32, replies: &mut Vec<PtuReply>, states: &mut Vec<PtuState>| {
            for _ in 0..ms {
                ptu.step(1e-3);
                out.clear();
                ptu.drain_can_tx(&mut out);
                for f in &out {
                    if let Ok(Some(CanMessage::Reply { reply, .. })) = rx.push(f) {
                        match reply {
                            PtuReply::State(s) => states.push(s),
                            r => replies.push(r),
                        }
                    }
                }
            }
        };
    send(&mut ptu, PtuCommand::Heartbeat { session: SESSION });
    let s_home = send(&mut ptu, PtuCommand::Home);
    run(&mut ptu, 10, &mut replies, &mut states);
    assert!(replies.contains(&PtuReply::Ack { seq: s_home }));
    for _ in 0..60 {
        send(&mut ptu, PtuCommand::Heartbeat { session: SESSION });
        run(&mut ptu, 50, &mut replies, &mut states);
    }
    let last = *states.last().unwrap();
    assert!(last.flags.has(StateFlags::HOMED), "{last:?}");
    // Telemetry at 100 Hz on CAN.
    assert!(
        (states.len() as i64 - 300).abs() < 5,
        "{} states",
        states.len()
    );
    let s_move = send(
        &mut ptu,
        PtuCommand::MoveTo {
            target: PanTilt::from_deg(-20.0, 10.0).unwrap(),
            max_vel: 60_000,
            max_acc: 120_000,
            sync: true,
        },
    );
    for _ in 0..40 {
        send(&mut ptu, PtuCommand::Heartbeat { session: SESSION });
        run(&mut ptu, 50, &mut replies, &mut states);
    }
    assert!(replies.contains(&PtuReply::Ack { seq: s_move }));
    let (p, t) = ptu.pose_deg();
    assert!(
        (p + 20.0).abs() < 0.01 && (t - 10.0).abs() < 0.01,
        "{p} {t}"
    );
    // Nothing went out on the serial link, which the host never used.
    let mut serial = Vec::new();
    ptu.drain_tx(&mut serial);
    assert!(serial.is_empty());
}

#[test]
fn identical_seeds_give_identical_runs() {
    let run = || {
        let mut h = homed_host();
        let cmd = PtuCommand::Sweep {
            from: PanTilt::from_deg(-10.0, 3.0).unwrap(),
            to: PanTilt::from_deg(10.0, -3.0).unwrap(),
            velocity: 20_000,
        };
        assert_eq!(h.call(cmd), Ok(()));
        h.run_ms(2000);
        (h.ptu.pose_deg(), h.ptu.velocity_deg_s(), h.states.len())
    };
    assert_eq!(run(), run());
}

/// Indicative speed of the firmware-in-the-loop PTU (run with `--release --ignored`; the
/// benchmark of record for the firmware step is `cargo bench -p apache-firmware`).
#[test]
#[ignore]
fn soak_fifteen_minutes_of_scanning() {
    let mut h = homed_host();
    let t0 = std::time::Instant::now();
    let sim0 = h.ptu.time_s();
    let mut forward = true;
    while h.ptu.time_s() - sim0 < 900.0 {
        let (a, b) = (
            PanTilt::from_deg(-25.0, -20.0).unwrap(),
            PanTilt::from_deg(25.0, 20.0).unwrap(),
        );
        let (from, to) = if forward { (a, b) } else { (b, a) };
        forward = !forward;
        assert_eq!(
            h.call(PtuCommand::Sweep {
                from,
                to,
                velocity: 20_000
            }),
            Ok(())
        );
        h.wait_idle(10.0);
        assert_eq!(h.last_state().fault, FaultCode::None);
    }
    let wall = t0.elapsed().as_secs_f64();
    let sim = h.ptu.time_s() - sim0;
    let substeps = sim * 10_000.0;
    eprintln!("{sim:.0} s simulated in {wall:.2} s wall: {:.0} ns per plant substep (incl. firmware and host framing)", wall / substeps * 1e9);
}

#[test]
fn jog_stops_at_the_soft_limit() {
    let mut h = homed_host();
    assert_eq!(
        h.call(PtuCommand::Velocity {
            pan: 90_000,
            tilt: -60_000
        }),
        Ok(())
    );
    let mut max_pan: f64 = 0.0;
    let mut min_tilt: f64 = 0.0;
    for _ in 0..4500 {
        h.tick(|_| {});
        let (p, t) = h.ptu.pose_deg();
        max_pan = max_pan.max(p);
        min_tilt = min_tilt.min(t);
    }
    eprintln!("jog: pan peaked at {max_pan:.4}°, tilt at {min_tilt:.4}°");
    assert!(max_pan <= 170.0 + 0.02 && min_tilt >= -60.0 - 0.02);
    let (p, t) = h.ptu.pose_deg();
    assert!(
        (p - 170.0).abs() < 0.02 && (t + 60.0).abs() < 0.02,
        "{p} {t}"
    );
    let s = h.last_state();
    assert!(s.flags.has(StateFlags::LIMIT) && s.fault == FaultCode::None);
    // Jogging back out works.
    assert_eq!(
        h.call(PtuCommand::Velocity {
            pan: -10_000,
            tilt: 0
        }),
        Ok(())
    );
    h.run_ms(500);
    assert!(h.ptu.pose_deg().0 < 168.0);
}

#[test]
fn sim_ptu_is_send() {
    fn assert_send<T: Send>() {}
    assert_send::<SimPtu>();
}

#[test]
fn a_foreign_set_limits_cannot_raise_the_speed_above_the_envelope() {
    let mut h = homed_host();
    let envelope = h.ptu.controller().config().envelope;
    let foreign = Limits {
        max_vel: 1_000_000,
        max_acc: 100_000_000,
        ..envelope
    };
    assert_eq!(
        h.call(PtuCommand::SetLimits(foreign)),
        Err(NackCode::OutOfLimits)
    );
    assert_eq!(*h.ptu.controller().limits(), envelope);
    // A jog asking for 1000°/s runs at the envelope's 60°/s.
    assert_eq!(
        h.call(PtuCommand::Velocity {
            pan: 1_000_000,
            tilt: 0
        }),
        Ok(())
    );
    let mut peak = 0.0f64;
    for _ in 0..1500 {
        h.tick(|p| peak = peak.max(p.velocity_deg_s().0.abs()));
    }
    let ceiling = f64::from(envelope.max_vel) / 1000.0;
    assert!(peak < ceiling * 1.02, "peak {peak} °/s above {ceiling}");
    assert!(peak > ceiling * 0.95, "ran at the ceiling: {peak}");
}

/// The property test's failing case, as a regression: a ClearFault right after a sweep
/// was accepted orphaned the sweep's pass, which then flew from home into the tilt limit
/// and the plant overshot it by 0.01°.
#[test]
fn clear_fault_during_a_sweep_approach_keeps_the_plant_inside_the_limits() {
    let mut h = homed_host();
    let sweep = PtuCommand::Sweep {
        from: PanTilt::new(0, -20_384),
        to: PanTilt::new(0, 24_647),
        velocity: 42_381,
    };
    h.seq = h.seq.wrapping_add(1);
    for f in encode_command(1, h.seq, &sweep).unwrap() {
        h.ptu.push_can_rx(f);
    }
    h.run_ms(1);
    h.send(PtuCommand::ClearFault);
    let mut max_tilt = f64::MIN;
    for _ in 0..4000 {
        h.tick(|p| max_tilt = max_tilt.max(p.pose_deg().1));
    }
    // The sweep ran as planned: up to its ramp-out end, far from the 60° limit.
    let ramp = 42.381f64.powi(2) / (2.0 * 120.0);
    assert!(
        (max_tilt - (24.647 + ramp)).abs() < 0.05,
        "max tilt {max_tilt}"
    );
    assert_eq!(h.last_state().fault, FaultCode::None);
}

#[test]
fn estop_command_brakes_and_refuses_motion_until_clear_estop() {
    let mut h = homed_host();
    assert_eq!(h.move_to(90.0, 0.0), Ok(()));
    h.run_ms(700);
    assert_eq!(h.call(PtuCommand::EStop), Ok(()));
    h.run_ms(300);
    let s = h.last_state();
    assert!(s.flags.has(StateFlags::ESTOP) && !s.flags.has(StateFlags::MOVING));
    assert_eq!(s.fault, FaultCode::None, "a latch, not a fault");
    let (vp, vt) = h.ptu.velocity_deg_s();
    assert!(vp.abs() < 0.2 && vt.abs() < 0.2, "braked: {vp} {vt}");
    let here = h.ptu.pose_deg();
    assert_eq!(h.move_to(0.0, 0.0), Err(NackCode::EStopLatched));
    assert_eq!(h.call(PtuCommand::ClearFault), Ok(()));
    // The controller goes away and comes back: still latched, still still.
    h.heartbeat = false;
    h.run_ms(1000);
    h.heartbeat = true;
    h.run_ms(100);
    assert!(h.last_state().flags.has(StateFlags::ESTOP));
    assert_eq!(h.move_to(0.0, 0.0), Err(NackCode::EStopLatched));
    let now = h.ptu.pose_deg();
    assert!((now.0 - here.0).abs() < 0.01 && (now.1 - here.1).abs() < 0.01);
    assert_eq!(h.call(PtuCommand::ClearEStop), Ok(()));
    h.run_ms(20);
    assert!(!h.last_state().flags.has(StateFlags::ESTOP));
    assert_eq!(h.move_to(0.0, 0.0), Ok(()));
    h.wait_idle(4.0);
    assert!(h.ptu.pose_deg().0.abs() < 0.01);
}

#[test]
fn a_foreign_heartbeat_or_get_state_does_not_feed_the_watchdog() {
    let mut h = homed_host();
    assert_eq!(
        h.call(PtuCommand::Velocity {
            pan: 30_000,
            tilt: 0
        }),
        Ok(())
    );
    h.heartbeat = false;
    for _ in 0..15 {
        h.send(PtuCommand::GetState);
        h.run_ms(20);
    }
    assert_eq!(
        h.call(PtuCommand::Heartbeat { session: 77 }),
        Ok(()),
        "the watchdog tripped, so the first heartbeat opens a new session"
    );
    let s = h.last_state();
    assert!(!s.flags.has(StateFlags::MOVING), "{s:?}");
    assert_eq!(h.ptu.controller().session(), Some(77));
    h.heartbeat = true;
    // Our old session is now the foreign one.
    assert_eq!(
        h.call(PtuCommand::Heartbeat { session: SESSION }),
        Err(NackCode::NoSession)
    );
}

#[test]
fn keep_out_is_enforced_on_the_plant() {
    let mut h = homed_host();
    let area = KeepOut {
        min: PanTilt::new(20_000, -10_000),
        max: PanTilt::new(40_000, 10_000),
    };
    assert_eq!(
        h.call(PtuCommand::SetKeepOut {
            slot: 0,
            area: Some(area)
        }),
        Ok(())
    );
    assert_eq!(h.move_to(60.0, 0.0), Err(NackCode::KeepOut));
    assert_eq!(
        h.call(PtuCommand::Sweep {
            from: PanTilt::new(0, 0),
            to: PanTilt::new(60_000, 5_000),
            velocity: 20_000,
        }),
        Err(NackCode::KeepOut)
    );
    // A wrong host jogs straight at it: the head stops at its edge.
    assert_eq!(
        h.call(PtuCommand::Velocity {
            pan: 60_000,
            tilt: 0
        }),
        Ok(())
    );
    let mut max_pan = f64::MIN;
    for _ in 0..2000 {
        h.tick(|p| max_pan = max_pan.max(p.pose_deg().0));
    }
    assert!(max_pan < 20.01, "entered the box: {max_pan}");
    assert!(max_pan > 19.9, "stopped short: {max_pan}");
    let s = h.last_state();
    assert!(s.flags.has(StateFlags::KEEP_OUT) && s.fault == FaultCode::None);
}
