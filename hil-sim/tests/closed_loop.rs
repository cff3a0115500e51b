//! Closed-loop tests: the real firmware on the simulated plant, driven through real frames
//! (serial COBS frames and CAN), as the host daemon drives it.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use apache_hil_sim::ptu::{SimPtu, SimPtuConfig};
use apache_protocol::can::{encode_command, CanMessage, Reassembler};
use apache_protocol::frame::{encode, Decoder, MAX_PTU_FRAME};
use apache_protocol::ptu::{
    FaultCode, NackCode, PanTilt, PtuCommand, PtuReply, PtuState, StateFlags,
};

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
}

impl Host {
    fn new(cfg: SimPtuConfig) -> Self {
        Self {
            ptu: SimPtu::new(cfg),
            seq: 0,
            dec: Decoder::new(),
            replies: Vec::new(),
            states: Vec::new(),
            heartbeat: true,
            since_hb: 0.0,
            rx: Vec::new(),
        }
    }

    fn send(&mut self, cmd: PtuCommand) -> u16 {
        self.seq = self.seq.wrapping_add(1);
        let mut buf = [0u8; MAX_PTU_FRAME];
        let n = encode(self.seq, &cmd, &mut buf).unwrap();
        self.ptu.push_rx(&buf[..n]);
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
                self.send(PtuCommand::Heartbeat);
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
            target: PanTilt::from_deg(pan, tilt),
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
    let mut h = Host::new(SimPtuConfig::default());
    assert_eq!(h.move_to(10.0, 0.0), Err(NackCode::NotHomed));
    assert_eq!(h.call(PtuCommand::Velocity { pan: 1000, tilt: 0 }), Err(NackCode::NotHomed));
    let t = h.home();
    eprintln!("homing took {t:.2} s");
    assert!(t < 5.0, "homing took {t} s");
    // Home is the flag edge at 0° of the plant, latched within a few encoder counts.
    let (p, t) = h.ptu.pose_deg();
    let s = h.last_state();
    let fw = s.position.to_deg();
    assert!((p - fw.0).abs() < 0.01 && (t - fw.1).abs() < 0.01, "{p} {t} vs {fw:?}");
    assert!(p.abs() < 0.05 && t.abs() < 0.05, "{p} {t}");
    assert_eq!(h.move_to(10.0, 5.0), Ok(()));
    h.wait_idle(3.0);
    let (p, t) = h.ptu.pose_deg();
    assert!((p - 10.0).abs() < 0.01 && (t - 5.0).abs() < 0.01);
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
    let (from, to) = (PanTilt::from_deg(-20.0, 5.0), PanTilt::from_deg(25.0, 5.0));
    let cmd = PtuCommand::Sweep { from, to, velocity: (vel_deg_s * 1000.0) as u32 };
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
        if p >= -20.0 && p <= 25.0 && s.flags.has(StateFlags::IN_SEGMENT) {
            in_segment_ms += 1;
            let r = h.ptu.controller().reference_deg();
            let err = (p - f64::from(r[0])).abs().max((t - f64::from(r[1])).abs());
            worst = worst.max(err);
            let (v, _) = h.ptu.velocity_deg_s();
            assert!((v - vel_deg_s).abs() < 0.05 * vel_deg_s + 0.5, "speed {v} at {p}");
        }
        if in_segment_ms > 0 && !s.flags.has(StateFlags::MOVING) {
            done = true;
            break;
        }
    }
    assert!(done, "sweep finished");
    let expect_ms = 45.0 / vel_deg_s * 1000.0;
    assert!((f64::from(in_segment_ms) - expect_ms).abs() < 0.05 * expect_ms + 20.0, "{in_segment_ms} ms in segment");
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
