//! Sweeps queued on the PTU link and the blended turns between them, on fake hardware: the
//! head does not stop between lines, each line is flown at its speed, the chain takes the sum
//! of its lines and turns, and a turn that does not fit is replaced by a stop.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    missing_docs
)]

mod fake;

use apache_firmware::trajectory::blend_duration;
use apache_protocol::ptu::{KeepOut, NackCode, PanTilt, PtuCommand, StateFlags};
use fake::{homed, step, FakeController};

fn queue(from: (i32, i32), to: (i32, i32), v: u32) -> PtuCommand {
    PtuCommand::QueueSweep {
        from: PanTilt::new(from.0, from.1),
        to: PanTilt::new(to.0, to.1),
        velocity: v,
    }
}

/// What one run of a chain looked like, period by period.
#[derive(Default)]
struct Flight {
    /// Per period: in a segment, in a turn, reference speed (norm), reference velocity.
    samples: Vec<(bool, bool, f32, [f32; 2])>,
}

impl Flight {
    fn fly(c: &mut FakeController, max_ms: u32) -> Self {
        let mut f = Flight::default();
        for i in 0..max_ms {
            step(c, i);
            let s = c.state().flags;
            let r = c.reference();
            let v = [r[0].vel, r[1].vel];
            f.samples.push((
                s.has(StateFlags::IN_SEGMENT),
                s.has(StateFlags::TURN),
                (v[0] * v[0] + v[1] * v[1]).sqrt(),
                v,
            ));
            if !s.has(StateFlags::MOVING) && i > 10 {
                break;
            }
        }
        f
    }

    /// Number of segments flown (rising edges of `IN_SEGMENT`).
    fn segments(&self) -> usize {
        self.samples
            .windows(2)
            .filter(|w| !w[0].0 && w[1].0)
            .count()
    }

    /// Periods from the first segment's start to the last one's end.
    fn span(&self) -> (usize, usize) {
        let first = self.samples.iter().position(|s| s.0).unwrap();
        let last = self.samples.iter().rposition(|s| s.0).unwrap();
        (first, last)
    }
}

#[test]
fn queued_lines_turn_without_stopping_and_take_the_sum_of_their_parts() {
    let mut c = homed();
    // A boustrophedon of four 20° lines 1° apart at 10°/s.
    let lines = [
        ((0, 0), (20_000, 0)),
        ((20_000, 1_000), (0, 1_000)),
        ((0, 2_000), (20_000, 2_000)),
        ((20_000, 3_000), (0, 3_000)),
    ];
    for (a, b) in lines {
        assert_eq!(c.command(queue(a, b, 10_000)), Ok(()), "{a:?}");
    }
    let f = Flight::fly(&mut c, 30_000);
    assert_eq!(f.segments(), 4, "every line flown as its own segment");
    let (first, last) = f.span();
    // From the first line's start to the last line's end the head never stops.
    let slowest = f.samples[first..=last]
        .iter()
        .map(|s| s.2)
        .fold(f32::INFINITY, f32::min);
    assert!(
        slowest > 0.5,
        "the head stopped between lines: {slowest} °/s"
    );
    // On the lines, the speed is the line's (the flag describes the sample a period
    // behind the reference: at a line's ends one period of acceleration, 0.12 °/s, shows).
    for s in &f.samples[first..=last] {
        if s.0 {
            assert!((s.2 - 10.0).abs() < 0.13, "segment speed {}", s.2);
        }
    }
    let cruising = f.samples[first..=last]
        .iter()
        .filter(|s| s.0 && (s.2 - 10.0).abs() < 1e-3)
        .count();
    assert!(cruising > 7_900, "{cruising} periods at the line speed");
    assert!(f.samples.iter().any(|s| s.1), "turns are flagged");
    // Four lines of 2 s and three turns: pan reverses (10 → −10 °/s), tilt steps 1°, each
    // as fast as the acceleration limit allows (the tilt's bang-bang binds here).
    let turn = blend_duration(&[(0.0, 10.0, -10.0), (1.0, 0.0, 0.0)], 120.0).unwrap();
    let tilt_step = 2.0 * (1.0f32 / 120.0).sqrt();
    assert!(
        (turn - tilt_step.max(2.0 * 10.0 / 120.0)).abs() < 1e-4,
        "{turn}"
    );
    let expected = 4.0 * 2.0 + 3.0 * turn;
    let flown = (last - first + 1) as f32 * 1e-3;
    assert!(
        (flown - expected).abs() < 0.003,
        "flown {flown} s, expected {expected} s"
    );
    // The head ends at rest after the last line's ramp-out.
    let here = c.reference_deg();
    assert!((here[0] - (0.0 - 100.0 / 240.0)).abs() < 0.01, "{here:?}");
    assert!((here[1] - 3.0).abs() < 0.01);
}

#[test]
fn the_queue_is_bounded_and_a_stop_forgets_it() {
    let mut c = homed();
    assert_eq!(c.command(queue((0, 0), (10_000, 0), 10_000)), Ok(()));
    let mut accepted = 0;
    let mut refused = None;
    for k in 1..40 {
        let y = k * 1_000;
        let (a, b) = if k % 2 == 1 {
            ((10_000, y), (0, y))
        } else {
            ((0, y), (10_000, y))
        };
        match c.command(queue(a, b, 10_000)) {
            Ok(()) => accepted += 1,
            Err(e) => {
                refused = Some(e);
                break;
            }
        }
    }
    assert_eq!(refused, Some(NackCode::Busy));
    assert!((4..=16).contains(&accepted), "{accepted}");
    // Each queued sweep is checked like a single one: outside the soft limits is refused.
    let mut c = homed();
    assert_eq!(c.command(queue((0, 0), (10_000, 0), 10_000)), Ok(()));
    assert_eq!(
        c.command(queue((10_000, 1_000), (10_000, 80_000), 10_000)),
        Err(NackCode::OutOfLimits)
    );
    assert_eq!(
        c.command(queue((10_000, 1_000), (0, 1_000), 10_000)),
        Ok(())
    );
    for i in 0..300 {
        step(&mut c, i);
    }
    c.command(PtuCommand::Stop).unwrap();
    let f = Flight::fly(&mut c, 5_000);
    assert_eq!(f.segments(), 0, "nothing of the queue flies after a stop");
    assert!(!c.state().flags.has(StateFlags::MOVING));
}

#[test]
fn a_turn_that_does_not_fit_becomes_a_stop() {
    // The second line is 10° up: the tilt step binds, the pan reversal is slower and
    // overshoots further than the ramp-out, past the soft limit at 170°.
    let mut c = homed();
    assert_eq!(c.command(queue((150_000, 0), (169_000, 0), 10_000)), Ok(()));
    assert_eq!(
        c.command(queue((169_000, 10_000), (150_000, 10_000), 10_000)),
        Ok(())
    );
    let f = Flight::fly(&mut c, 60_000);
    assert_eq!(f.segments(), 2);
    let (first, last) = f.span();
    assert!(!f.samples.iter().any(|s| s.1), "no turn was blended");
    let slowest = f.samples[first..=last]
        .iter()
        .map(|s| s.2)
        .fold(f32::INFINITY, f32::min);
    assert!(slowest < 1e-3, "stopped between the lines");

    // A keep-out box in the turn's way: the same.
    let mut c = homed();
    c.command(PtuCommand::SetKeepOut {
        slot: 0,
        area: Some(KeepOut {
            min: PanTilt::new(20_200, 0),
            max: PanTilt::new(25_000, 1_000),
        }),
    })
    .unwrap();
    // The ramp-out (0.42°) stops short of the box; the turn's reversal reaches into it.
    assert_eq!(
        c.command(queue((0, -1_000), (19_700, -1_000), 10_000)),
        Ok(())
    );
    assert_eq!(
        c.command(queue((19_700, 2_000), (0, 2_000), 10_000)),
        Ok(())
    );
    let f = Flight::fly(&mut c, 60_000);
    assert_eq!(f.segments(), 2);
    assert!(!f.samples.iter().any(|s| s.1), "no turn into the box");
}
