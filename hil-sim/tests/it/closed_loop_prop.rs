//! Property test on the firmware in the loop: no sequence of commands, interleavings and
//! garbage drives the commanded or the actual position outside the soft limits, and nothing
//! panics.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use apache_hil_sim::ptu::{SimPtu, SimPtuConfig};
use apache_protocol::can::{encode_command, CanFrame};
use apache_protocol::frame::{encode, MAX_PTU_FRAME};
use apache_protocol::ptu::{FaultCode, Limits, PanTilt, PtuCommand};
use proptest::prelude::*;

#[derive(Debug, Clone)]
enum Op {
    Cmd(PtuCommand),
    /// The same command over CAN.
    Can(PtuCommand),
    /// An arbitrary CAN frame addressed to the PTU (node 1).
    CanGarbage(u8, Vec<u8>),
    /// Raw bytes on the serial link (noise, partial frames).
    Garbage(Vec<u8>),
    /// An intact frame with an arbitrary payload.
    BadPayload(Vec<u8>),
    /// Let simulated time pass, milliseconds.
    Wait(u32),
}

fn pan_tilt() -> impl Strategy<Value = PanTilt> {
    // Well beyond the soft limits on purpose.
    (-200_000i32..200_000, -90_000i32..90_000).prop_map(|(p, t)| PanTilt::new(p, t))
}

fn command() -> impl Strategy<Value = PtuCommand> {
    prop_oneof![
        (pan_tilt(), 0u32..100_000, 0u32..300_000, any::<bool>()).prop_map(
            |(target, max_vel, max_acc, sync)| PtuCommand::MoveTo {
                target,
                max_vel,
                max_acc,
                sync
            }
        ),
        (pan_tilt(), pan_tilt(), 0u32..70_000).prop_map(|(from, to, velocity)| PtuCommand::Sweep {
            from,
            to,
            velocity
        }),
        (-100_000i32..100_000, -100_000i32..100_000)
            .prop_map(|(pan, tilt)| PtuCommand::Velocity { pan, tilt }),
        Just(PtuCommand::Stop),
        Just(PtuCommand::ClearFault),
        Just(PtuCommand::GetState),
        Just(PtuCommand::EStop),
        Just(PtuCommand::ClearEStop),
        any::<u32>().prop_map(|session| PtuCommand::Heartbeat { session }),
        (0u16..2000).prop_map(|hz| PtuCommand::SetTelemetryRate { hz }),
        (pan_tilt(), pan_tilt(), 0u32..100_000, 0u32..300_000).prop_map(
            |(min, max, max_vel, max_acc)| PtuCommand::SetLimits(Limits {
                min,
                max,
                max_vel,
                max_acc
            })
        ),
    ]
}

fn op() -> impl Strategy<Value = Op> {
    prop_oneof![
        6 => command().prop_map(Op::Cmd),
        2 => command().prop_map(Op::Can),
        1 => Just(Op::Cmd(PtuCommand::Home)),
        1 => (0u8..16, proptest::collection::vec(any::<u8>(), 0..9)).prop_map(|(f, d)| Op::CanGarbage(f, d)),
        1 => proptest::collection::vec(any::<u8>(), 0..80).prop_map(Op::Garbage),
        1 => proptest::collection::vec(any::<u8>(), 0..40).prop_map(Op::BadPayload),
        4 => (0u32..600).prop_map(Op::Wait),
    ]
}

/// Tracking tolerance of the actual axis around a soft limit it is commanded onto, degrees.
const TOL: f64 = 0.01;

fn check(ptu: &SimPtu) -> Result<(), TestCaseError> {
    let ctl = ptu.controller();
    if !ctl.homed() {
        return Ok(());
    }
    let l = *ctl.limits();
    let (p, t) = ptu.pose_deg();
    let r = ctl.reference_deg();
    let lim = |i: usize| {
        (
            f64::from(l.min.axis(i)) / 1000.0,
            f64::from(l.max.axis(i)) / 1000.0,
        )
    };
    for (i, (actual, reference)) in [(p, r[0]), (t, r[1])].into_iter().enumerate() {
        let (lo, hi) = lim(i);
        let reference = f64::from(reference);
        prop_assert!(
            reference >= lo - 1e-3 && reference <= hi + 1e-3,
            "axis {i} reference {reference} outside {lo}..{hi}"
        );
        prop_assert!(
            actual >= lo - TOL && actual <= hi + TOL,
            "axis {i} actual {actual} outside {lo}..{hi}"
        );
    }
    prop_assert_eq!(
        ctl.fault(),
        FaultCode::None,
        "commands alone must not fault the PTU"
    );
    Ok(())
}

fn run(ptu: &mut SimPtu, ms: u32, seq: &mut u16) -> Result<(), TestCaseError> {
    let mut sink = Vec::new();
    let mut can_sink = Vec::new();
    for i in 0..ms {
        if i % 100 == 0 {
            send(ptu, seq, &PtuCommand::Heartbeat { session: 1 });
        }
        ptu.step(1e-3);
        sink.clear();
        ptu.drain_tx(&mut sink);
        can_sink.clear();
        ptu.drain_can_tx(&mut can_sink);
        check(ptu)?;
    }
    Ok(())
}

fn send<T: serde::Serialize>(ptu: &mut SimPtu, seq: &mut u16, msg: &T) {
    *seq = seq.wrapping_add(1);
    let mut buf = [0u8; MAX_PTU_FRAME + 64];
    if let Ok(n) = encode(*seq, msg, &mut buf) {
        ptu.push_rx(&buf[..n]);
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn commands_never_leave_the_soft_limits(ops in proptest::collection::vec(op(), 1..24)) {
        let mut ptu = SimPtu::new(SimPtuConfig::default());
        let mut seq = 0u16;
        send(&mut ptu, &mut seq, &PtuCommand::Heartbeat { session: 1 });
        send(&mut ptu, &mut seq, &PtuCommand::Home);
        run(&mut ptu, 2500, &mut seq)?;
        prop_assert!(ptu.controller().homed());
        for op in ops {
            match op {
                Op::Cmd(c) => send(&mut ptu, &mut seq, &c),
                Op::Can(c) => {
                    seq = seq.wrapping_add(1);
                    // Commands outside the 24-bit CAN ranges cannot be encoded; skip those.
                    if let Ok(frames) = encode_command(1, seq, &c) {
                        for f in frames {
                            ptu.push_can_rx(f);
                        }
                    }
                }
                Op::CanGarbage(function, data) => {
                    if let Some(f) = CanFrame::from_parts(CanFrame::make_id(function, 1), &data) {
                        ptu.push_can_rx(f);
                    }
                }
                Op::Garbage(b) => ptu.push_rx(&b),
                Op::BadPayload(b) => send(&mut ptu, &mut seq, &b.as_slice()),
                Op::Wait(ms) => run(&mut ptu, ms, &mut seq)?,
            }
            run(&mut ptu, 1, &mut seq)?;
        }
        // And let whatever was commanded last play out.
        run(&mut ptu, 3000, &mut seq)?;
    }
}
