//! Cost of one control step: both axes (trajectory + feedback + supervision), link polling
//! of serial and CAN, and the amortised 100 Hz telemetry, on fake hardware.
#![allow(missing_docs, clippy::unwrap_used, clippy::expect_used)]

#[path = "../tests/fake/mod.rs"]
mod fake;

use apache_protocol::ptu::{PanTilt, PtuCommand};
use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;

fn step(c: &mut Criterion) {
    let (mut ctl, _) = fake::controller(3.0, -2.0);
    ctl.command(PtuCommand::Home).unwrap();
    for _ in 0..10_000 {
        fake::tick(&mut ctl);
        ctl.command(PtuCommand::Heartbeat { session: 1 }).unwrap();
        if ctl.homed() {
            break;
        }
    }
    assert!(ctl.homed());
    // Make the serial link active so telemetry is encoded at 100 Hz during the benchmark.
    ctl.hardware_mut().serial.rx.extend([0u8]);
    let sweep = PtuCommand::Sweep {
        from: PanTilt::from_deg(-150.0, -20.0).unwrap(),
        to: PanTilt::from_deg(150.0, 20.0).unwrap(),
        velocity: 5_000,
    };
    ctl.command(sweep).unwrap();
    ctl.command(PtuCommand::SetTelemetryRate { hz: 100 })
        .unwrap();
    push_heartbeat(&mut ctl);
    for _ in 0..2000 {
        fake::tick(&mut ctl);
    }
    let mut n = 0u32;
    let mut forward = false;
    c.bench_function("controller_step_sweep_with_telemetry", |b| {
        b.iter(|| {
            n = n.wrapping_add(1);
            if n.is_multiple_of(100) {
                ctl.command(PtuCommand::Heartbeat { session: 1 }).unwrap();
                ctl.hardware_mut().serial.tx.clear();
            }
            if n.is_multiple_of(50_000) {
                // Keep the axes moving: sweep back and forth (a sweep takes ~60 s).
                forward = !forward;
                let (a, b) = (
                    PanTilt::from_deg(-150.0, -20.0).unwrap(),
                    PanTilt::from_deg(150.0, 20.0).unwrap(),
                );
                let (from, to) = if forward { (a, b) } else { (b, a) };
                ctl.command(PtuCommand::Sweep {
                    from,
                    to,
                    velocity: 5_000,
                })
                .unwrap();
            }
            ctl.step(black_box(1e-3));
            // The fake plant: two multiply-adds, negligible next to the step.
            let hw = ctl.hardware_mut();
            hw.pan.integrate(1e-3);
            hw.tilt.integrate(1e-3);
        })
    });
    assert_eq!(
        ctl.fault(),
        apache_protocol::ptu::FaultCode::None,
        "benchmark ran faulted"
    );
}

fn push_heartbeat(ctl: &mut fake::FakeController) {
    let mut buf = [0u8; apache_protocol::frame::MAX_PTU_FRAME];
    let k =
        apache_protocol::frame::encode(1, &PtuCommand::Heartbeat { session: 1 }, &mut buf).unwrap();
    ctl.hardware_mut().serial.rx.extend(&buf[..k]);
}

criterion_group!(benches, step);
criterion_main!(benches);
