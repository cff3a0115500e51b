//! Time-stamped PTU telemetry, so a reading can be tagged with the pose at its own time.
//!
//! Samples are stamped with the host's `tokio::time::Instant` at which the firmware took them
//! (its microsecond clock mapped onto host time by [`super::DeviceClock`]; simulated time
//! under a paused clock); [`TelemetryRing::pose_at`] interpolates linearly between the two samples
//! around an instant and extrapolates a little past the newest one with its velocity.

use std::collections::VecDeque;
use std::time::Duration;

use apache_protocol::ptu::PtuState;
use tokio::time::Instant;

/// How far past the newest sample a pose may be extrapolated.
const MAX_EXTRAPOLATION: Duration = Duration::from_millis(100);

/// A bounded ring of time-stamped PTU states.
#[derive(Debug, Clone)]
pub struct TelemetryRing {
    samples: VecDeque<(Instant, PtuState)>,
    capacity: usize,
}

impl TelemetryRing {
    /// An empty ring holding at most `capacity` samples (at least 2).
    pub fn new(capacity: usize) -> Self {
        Self {
            samples: VecDeque::with_capacity(capacity.max(2)),
            capacity: capacity.max(2),
        }
    }

    /// Appends a sample; the oldest one falls out when full. Out-of-order stamps are dropped.
    pub fn push(&mut self, at: Instant, s: PtuState) {
        if self.samples.back().is_some_and(|(t, _)| *t > at) {
            return;
        }
        if self.samples.len() == self.capacity {
            self.samples.pop_front();
        }
        self.samples.push_back((at, s));
    }

    /// The newest sample.
    pub fn latest(&self) -> Option<(Instant, PtuState)> {
        self.samples.back().copied()
    }

    /// Number of samples held.
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    /// Whether the ring is empty.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// The pose `[pan, tilt]` in degrees at `t`, interpolated between the samples around it;
    /// `None` when `t` is older than the ring or too far past its newest sample.
    pub fn pose_at(&self, t: Instant) -> Option<[f64; 2]> {
        let (last_t, last) = *self.samples.back()?;
        if t >= last_t {
            let dt = t - last_t;
            if dt > MAX_EXTRAPOLATION {
                return None;
            }
            let (p, tl) = last.position.to_deg();
            let (vp, vt) = last.velocity.to_deg();
            let s = dt.as_secs_f64();
            return Some([p + vp * s, tl + vt * s]);
        }
        // First sample strictly after t.
        let idx = self.samples.partition_point(|(st, _)| *st <= t);
        if idx == 0 {
            return None;
        }
        let (t0, s0) = self.samples[idx - 1];
        let (t1, s1) = self.samples[idx];
        let span = (t1 - t0).as_secs_f64();
        let f = if span > 0.0 {
            (t - t0).as_secs_f64() / span
        } else {
            0.0
        };
        let (p0, q0) = s0.position.to_deg();
        let (p1, q1) = s1.position.to_deg();
        Some([p0 + (p1 - p0) * f, q0 + (q1 - q0) * f])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use apache_protocol::ptu::PanTilt;

    fn st(pan: i32, vel: i32) -> PtuState {
        PtuState {
            position: PanTilt::new(pan, 0),
            velocity: PanTilt::new(vel, 0),
            ..Default::default()
        }
    }

    #[tokio::test(start_paused = true)]
    async fn interpolates_and_extrapolates() {
        let t0 = Instant::now();
        let mut r = TelemetryRing::new(4);
        assert_eq!(r.pose_at(t0), None);
        r.push(t0, st(0, 10_000));
        r.push(t0 + Duration::from_millis(100), st(1000, 10_000));
        let p = r.pose_at(t0 + Duration::from_millis(25)).unwrap();
        assert!((p[0] - 0.25).abs() < 1e-9);
        let p = r.pose_at(t0 + Duration::from_millis(150)).unwrap();
        assert!((p[0] - 1.5).abs() < 1e-9);
        assert_eq!(r.pose_at(t0 + Duration::from_millis(300)), None);
        for i in 2..6 {
            r.push(t0 + Duration::from_millis(100 * i), st(1000 * i as i32, 0));
        }
        assert_eq!(r.len(), 4);
        assert_eq!(r.pose_at(t0), None, "fell out of the ring");
    }
}
