//! The device's own safety: the build-time envelope, the E-stop latch, the session-bound
//! watchdog and the keep-out boxes, on fake hardware.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    missing_docs
)]

mod fake;

use apache_protocol::ptu::{KeepOut, Limits, NackCode, PanTilt, PtuCommand, StateFlags};
use fake::{homed, run, tick, FakeController, SESSION};

fn move_to(pan: i32, tilt: i32) -> PtuCommand {
    PtuCommand::MoveTo {
        target: PanTilt::new(pan, tilt),
        max_vel: 60_000,
        max_acc: 120_000,
        sync: true,
    }
}

#[test]
fn set_limits_only_narrows_within_the_envelope() {
    let mut c = homed();
    let envelope = c.config().envelope;
    let foreign = Limits {
        max_vel: 1_000_000,
        max_acc: 100_000_000,
        ..envelope
    };
    assert_eq!(
        c.command(PtuCommand::SetLimits(foreign)),
        Err(NackCode::OutOfLimits)
    );
    assert_eq!(*c.limits(), envelope, "a refused request changes nothing");
    let wider = Limits {
        max: PanTilt::new(envelope.max.pan + 1, envelope.max.tilt),
        ..envelope
    };
    assert_eq!(
        c.command(PtuCommand::SetLimits(wider)),
        Err(NackCode::OutOfLimits)
    );
    let narrow = Limits {
        max_vel: 20_000,
        ..envelope
    };
    assert_eq!(c.command(PtuCommand::SetLimits(narrow)), Ok(()));
    // A move asking for more than the limit runs at the limit.
    c.command(move_to(40_000, 0)).unwrap();
    let mut peak = 0.0f32;
    for _ in 0..3000 {
        run(&mut c, 1);
        peak = peak.max(c.reference()[0].vel.abs());
    }
    assert!(peak <= 20.0 + 1e-3, "peak {peak} °/s");
    assert!((c.position_deg()[0] - 40.0).abs() < 0.05);
}

#[test]
fn estop_command_latches_until_clear_estop() {
    let mut c = homed();
    c.command(PtuCommand::Velocity {
        pan: 30_000,
        tilt: 0,
    })
    .unwrap();
    run(&mut c, 300);
    assert_eq!(c.command(PtuCommand::EStop), Ok(()));
    run(&mut c, 200);
    let s = c.state();
    assert!(s.flags.has(StateFlags::ESTOP), "{s:?}");
    assert!(!s.flags.has(StateFlags::MOVING), "braked: {s:?}");
    assert!(c.hardware().pan.enabled, "braked and holding, not coasting");
    let here = c.reference_deg();
    for cmd in [
        move_to(0, 0),
        PtuCommand::Velocity { pan: 1000, tilt: 0 },
        PtuCommand::Home,
        PtuCommand::Sweep {
            from: PanTilt::new(0, 0),
            to: PanTilt::new(10_000, 0),
            velocity: 10_000,
        },
    ] {
        assert_eq!(c.command(cmd), Err(NackCode::EStopLatched), "{cmd:?}");
    }
    // ClearFault is not the way out; the latch survives any time without a controller.
    assert_eq!(c.command(PtuCommand::ClearFault), Ok(()));
    for _ in 0..1000 {
        tick(&mut c);
    }
    assert!(c.state().flags.has(StateFlags::ESTOP));
    assert_eq!(c.reference_deg(), here, "no motion while latched");
    run(&mut c, 1);
    assert_eq!(c.command(PtuCommand::ClearEStop), Ok(()));
    assert!(!c.state().flags.has(StateFlags::ESTOP));
    assert_eq!(c.command(move_to(0, 0)), Ok(()));
}

#[test]
fn only_the_session_heartbeat_feeds_the_watchdog() {
    let mut c = homed();
    c.command(PtuCommand::Velocity {
        pan: 20_000,
        tilt: 0,
    })
    .unwrap();
    // Telemetry requests and a foreign heartbeat do not keep the head moving.
    let mut ms = 0;
    while !c.state().flags.has(StateFlags::WATCHDOG) {
        if ms % 20 == 0 {
            assert_eq!(c.command(PtuCommand::GetState), Ok(()));
            assert_eq!(
                c.command(PtuCommand::Heartbeat { session: 99 }),
                Err(NackCode::NoSession)
            );
        }
        tick(&mut c);
        ms += 1;
        assert!(ms <= 300, "watchdog never tripped");
    }
    assert!(ms >= 250, "tripped after {ms} ms");
    for _ in 0..150 {
        tick(&mut c);
    }
    let s = c.state();
    assert!(s.flags.has(StateFlags::WATCHDOG), "{s:?}");
    assert!(!s.flags.has(StateFlags::MOVING), "{s:?}");
    assert_eq!(c.session(), None, "the trip closes the session");
    // No motion until a controller opens a session; the first heartbeat does.
    assert_eq!(
        c.command(PtuCommand::Velocity { pan: 1000, tilt: 0 }),
        Err(NackCode::NoSession)
    );
    assert_eq!(c.command(PtuCommand::Heartbeat { session: 99 }), Ok(()));
    assert_eq!(c.session(), Some(99));
    assert!(!c.state().flags.has(StateFlags::WATCHDOG));
    assert_eq!(
        c.command(PtuCommand::Heartbeat { session: SESSION }),
        Err(NackCode::NoSession)
    );
    assert_eq!(
        c.command(PtuCommand::Velocity { pan: 1000, tilt: 0 }),
        Ok(())
    );
}

fn keep_out(c: &mut FakeController) {
    let area = KeepOut {
        min: PanTilt::new(10_000, -5_000),
        max: PanTilt::new(20_000, 5_000),
    };
    assert_eq!(
        c.command(PtuCommand::SetKeepOut {
            slot: 9,
            area: Some(area)
        }),
        Err(NackCode::InvalidArgument)
    );
    c.command(PtuCommand::SetKeepOut {
        slot: 1,
        area: Some(area),
    })
    .unwrap();
}

#[test]
fn moves_and_sweeps_across_a_keep_out_are_refused() {
    let mut c = homed();
    keep_out(&mut c);
    assert_eq!(c.command(move_to(30_000, 0)), Err(NackCode::KeepOut));
    let sweep = |from: (i32, i32), to: (i32, i32)| PtuCommand::Sweep {
        from: PanTilt::new(from.0, from.1),
        to: PanTilt::new(to.0, to.1),
        velocity: 20_000,
    };
    assert_eq!(
        c.command(sweep((0, 0), (30_000, 0))),
        Err(NackCode::KeepOut)
    );
    // The ramp-out of a sweep that ends short of the box would enter it.
    assert_eq!(c.command(sweep((0, 0), (9_000, 0))), Err(NackCode::KeepOut));
    // Around it: fine.
    assert_eq!(c.command(move_to(0, 10_000)), Ok(()));
    run(&mut c, 1500);
    assert_eq!(c.command(move_to(30_000, 10_000)), Ok(()));
    run(&mut c, 1500);
    assert!((c.position_deg()[0] - 30.0).abs() < 0.05);
    // Clearing the slot lifts the ban.
    c.command(PtuCommand::SetKeepOut {
        slot: 1,
        area: None,
    })
    .unwrap();
    assert_eq!(c.command(move_to(0, 0)), Ok(()));
}

#[test]
fn a_jog_into_a_keep_out_stops_at_its_edge() {
    let mut c = homed();
    keep_out(&mut c);
    // The host is wrong: it jogs straight at the box.
    c.command(PtuCommand::Velocity {
        pan: 60_000,
        tilt: 0,
    })
    .unwrap();
    let mut max_pan = f32::MIN;
    for _ in 0..1500 {
        run(&mut c, 1);
        max_pan = max_pan.max(c.reference_deg()[0]);
    }
    assert!(max_pan <= 10.0, "reference entered the box: {max_pan}");
    assert!(
        max_pan > 9.9,
        "stopped at the edge, not short of it: {max_pan}"
    );
    assert!(c.position_deg()[0] <= 10.01, "{:?}", c.position_deg());
    let s = c.state();
    assert!(s.flags.has(StateFlags::KEEP_OUT) && !s.flags.has(StateFlags::MOVING));
    // Moving away is allowed.
    assert_eq!(c.command(move_to(0, 0)), Ok(()));
    assert!(!c.state().flags.has(StateFlags::KEEP_OUT));
}
