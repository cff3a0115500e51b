//! The controller on fake hardware (an ideal velocity-source axis): link handling, homing,
//! safety latches, and a property test that no byte or CAN frame stream panics it.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    missing_docs
)]

mod fake;

use apache_firmware::Link;
use apache_protocol::can::{encode_command, CanFrame, CanMessage, Reassembler};
use apache_protocol::frame::{encode, Decoder, MAX_PTU_FRAME};
use apache_protocol::ptu::{FaultCode, NackCode, PanTilt, PtuCommand, PtuReply, StateFlags};
use fake::{controller, tick, FakeController};
use proptest::prelude::*;

fn push_frame(c: &mut FakeController, seq: u16, cmd: &PtuCommand) {
    let mut buf = [0u8; MAX_PTU_FRAME];
    let n = encode(seq, cmd, &mut buf).unwrap();
    c.hardware_mut().serial.rx.extend(&buf[..n]);
}

fn replies(c: &mut FakeController) -> Vec<PtuReply> {
    let mut dec: Decoder<PtuReply, MAX_PTU_FRAME> = Decoder::new();
    let bytes = core::mem::take(&mut c.hardware_mut().serial.tx);
    bytes
        .iter()
        .filter_map(|&b| dec.push(b))
        .map(|r| r.unwrap().1)
        .collect()
}

fn home(c: &mut FakeController) {
    c.command(PtuCommand::Heartbeat { session: 1 }).unwrap();
    assert_eq!(c.command(PtuCommand::Home), Ok(()));
    for _ in 0..5000 {
        tick(c);
        c.command(PtuCommand::Heartbeat { session: 1 }).unwrap();
        if c.homed() {
            return;
        }
    }
    panic!("not homed, fault {:?}", c.fault());
}

#[test]
fn homing_latches_the_switch_edge_from_either_side() {
    for start in [12.0, -30.0] {
        let (mut c, _) = controller(start, 4.0);
        assert_eq!(
            c.command(PtuCommand::Velocity { pan: 1, tilt: 0 }),
            Err(NackCode::NoSession),
            "no motion before a controller session is open"
        );
        c.command(PtuCommand::Heartbeat { session: 1 }).unwrap();
        assert_eq!(
            c.command(PtuCommand::Velocity { pan: 1, tilt: 0 }),
            Err(NackCode::NotHomed)
        );
        home(&mut c);
        let hw = c.hardware();
        // The firmware's 0° is the switch edge, within a count and the approach's 1 ms.
        let pos = c.position_deg();
        assert!(
            (f64::from(pos[0]) - hw.pan.angle).abs() < 0.005,
            "{pos:?} vs {}",
            hw.pan.angle
        );
        assert!((f64::from(pos[1]) - hw.tilt.angle).abs() < 0.005);
        assert!(c.state().flags.has(StateFlags::HOMED));
    }
}

#[test]
fn serial_commands_are_acked_nacked_or_dropped() {
    let (mut c, _) = controller(5.0, 0.0);
    tick(&mut c);
    assert!(
        replies(&mut c).is_empty(),
        "no telemetry before the host speaks"
    );
    push_frame(&mut c, 6, &PtuCommand::Heartbeat { session: 1 });
    push_frame(
        &mut c,
        7,
        &PtuCommand::MoveTo {
            target: PanTilt::new(1000, 0),
            max_vel: 1000,
            max_acc: 1000,
            sync: true,
        },
    );
    push_frame(&mut c, 8, &PtuCommand::Heartbeat { session: 1 });
    tick(&mut c);
    let r = replies(&mut c);
    assert_eq!(
        r,
        vec![
            PtuReply::Ack { seq: 6 },
            PtuReply::Nack {
                seq: 7,
                code: NackCode::NotHomed
            },
            PtuReply::Ack { seq: 8 }
        ]
    );
    // Intact frame, junk payload.
    let mut buf = [0u8; 32];
    let n = encode(9, &[250u8, 1, 2], &mut buf).unwrap();
    c.hardware_mut().serial.rx.extend(&buf[..n]);
    // Corrupted frame.
    let n = encode(10, &PtuCommand::Stop, &mut buf).unwrap();
    buf[3] ^= 0x01;
    c.hardware_mut().serial.rx.extend(&buf[..n]);
    tick(&mut c);
    assert_eq!(
        replies(&mut c),
        vec![PtuReply::Nack {
            seq: 9,
            code: NackCode::BadFrame
        }]
    );
    assert_eq!(c.stats().serial_dropped, 1);
    assert_eq!(c.stats().serial_bad_payload, 1);
    // Telemetry at 100 Hz from now on, with a GetState answered at once.
    for _ in 0..100 {
        tick(&mut c);
    }
    let states = replies(&mut c)
        .iter()
        .filter(|r| matches!(r, PtuReply::State(_)))
        .count();
    assert_eq!(states, 10);
    push_frame(&mut c, 11, &PtuCommand::GetState);
    tick(&mut c);
    let r = replies(&mut c);
    assert_eq!(r[0], PtuReply::Ack { seq: 11 });
    assert!(matches!(r[1], PtuReply::State(_)));
}

#[test]
fn can_commands_are_answered_on_can() {
    let (mut c, _) = controller(5.0, 0.0);
    for f in encode_command(1, 3, &PtuCommand::Heartbeat { session: 1 }).unwrap() {
        c.hardware_mut().can.rx.push_back(f);
    }
    // Another node's command is not ours.
    for f in encode_command(2, 4, &PtuCommand::Heartbeat { session: 1 }).unwrap() {
        c.hardware_mut().can.rx.push_back(f);
    }
    tick(&mut c);
    let mut rx: Reassembler<1> = Reassembler::new();
    let got: Vec<_> = c
        .hardware_mut()
        .can
        .tx
        .drain(..)
        .filter_map(|f| rx.push(&f).ok().flatten())
        .collect();
    assert_eq!(
        got,
        vec![CanMessage::Reply {
            node: 1,
            reply: PtuReply::Ack { seq: 3 }
        }]
    );
    assert!(c.hardware().serial.tx.is_empty());
    let _ = Link::Can;
}

#[test]
fn estop_latches_and_watchdog_stops() {
    let (mut c, estop) = controller(5.0, 0.0);
    home(&mut c);
    assert_eq!(
        c.command(PtuCommand::Velocity {
            pan: 30_000,
            tilt: 0
        }),
        Ok(())
    );
    for _ in 0..300 {
        tick(&mut c);
    }
    assert!(
        c.state().flags.has(StateFlags::WATCHDOG),
        "no heartbeat for 300 ms"
    );
    for _ in 0..100 {
        tick(&mut c);
    }
    // Stopped (the servo may still be trimming the last hundredths of a degree).
    assert!(c.state().velocity.pan.abs() < 500, "{:?}", c.state());
    assert!(!c.state().flags.has(StateFlags::MOVING));
    assert_eq!(c.command(PtuCommand::Heartbeat { session: 1 }), Ok(()));
    assert!(!c.state().flags.has(StateFlags::WATCHDOG));

    estop.set(true);
    tick(&mut c);
    assert_eq!(c.fault(), FaultCode::EStop);
    assert!(!c.hardware().pan.enabled && !c.hardware().tilt.enabled);
    assert_eq!(
        c.command(PtuCommand::ClearFault),
        Err(NackCode::FaultActive)
    );
    estop.set(false);
    tick(&mut c);
    assert_eq!(c.fault(), FaultCode::EStop, "latched");
    assert_eq!(c.command(PtuCommand::ClearFault), Ok(()));
    tick(&mut c);
    assert_eq!(c.fault(), FaultCode::None);
    assert!(c.hardware().pan.enabled);
}

#[test]
fn invalid_steps_and_configs_are_harmless() {
    let (mut c, _) = controller(0.5, 0.0);
    for dt in [f32::NAN, -1.0, f32::INFINITY, 0.0, 1e9] {
        c.step(dt);
    }
    let mut cfg = apache_firmware::Config::default();
    cfg.axes[0].counts_per_deg = 0.0;
    assert_eq!(
        cfg.validate(),
        Err(apache_firmware::ConfigError::CountsPerDeg)
    );
    let mut cfg = apache_firmware::Config::default();
    cfg.limits.max.pan = 200_000;
    assert_eq!(cfg.validate(), Err(apache_firmware::ConfigError::Limits));
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn no_byte_or_frame_stream_panics(
        bytes in proptest::collection::vec(any::<u8>(), 0..600),
        frames in proptest::collection::vec((0u16..0x800, proptest::collection::vec(any::<u8>(), 0..9)), 0..40),
    ) {
        let (mut c, _) = controller(3.0, -2.0);
        home(&mut c);
        c.hardware_mut().serial.rx.extend(bytes);
        for (id, data) in frames {
            if let Some(f) = CanFrame::from_parts(id, &data) {
                c.hardware_mut().can.rx.push_back(f);
            }
        }
        for _ in 0..200 {
            tick(&mut c);
        }
        let r = c.reference_deg();
        prop_assert!(r[0].abs() <= 170.0 && r[1].abs() <= 60.0);
    }
}
