//! Device time onto host time: a sample is stamped at the instant its device counter says it
//! was taken, not at the instant the host happened to read it.
//!
//! Arrival stamps carry every delay between the device and the driver task: a USB-serial
//! adapter's latency timer (16 ms by default on FTDI parts), a kernel that hands over a
//! buffer of lines at once, a loaded host whose tokio worker runs late, a simulator that
//! catches up in a burst. A reading stamped late is tagged with the pose the head had later:
//! at 40 °/s, 80 ms of delay puts a reading 3.2° from where it was taken. Every device here
//! counts its samples (the LRF's and RMLD's sequence numbers at their native rate, the PTU
//! firmware's microsecond clock), so [`DeviceClock`] maps device time onto host time with the
//! smallest `arrival − device time` offset seen over a sliding window: the least delayed
//! sample fixes the offset, late ones are stamped at their device time (the last second's
//! smallest, when no sample of that second came as early: a counter slower than configured
//! then errs by its drift over a second, not over the window). The window is short
//! enough that crystal drift (tens of ppm) stays far below a millisecond, long enough to span
//! a stall of the host.
//!
//! When the counters and the arrivals disagree (a device restarted and counts from zero, its
//! counter wrapped or jumped, it runs at another rate than configured) the clock starts over
//! from the next arrival, and falls back to arrival stamps when the rate is wrong. One case
//! it cannot tell from a burst at once: a counter that pauses (a device that neither samples
//! nor counts while silent) for less than `MAX_LAG` stamps the samples after the pause early
//! by the pause until the last second's minimum takes over (at most `RECENT`); a longer
//! pause starts the clock over.

use std::collections::VecDeque;
use std::time::Duration;

use tokio::time::Instant;

/// How long the smallest offset is remembered.
pub const WINDOW: Duration = Duration::from_secs(4);

/// The recent stretch whose smallest offset must agree with the window's (see `DRIFT`).
const RECENT: Duration = Duration::from_secs(1);

/// When the smallest offset of the last `RECENT` exceeds the window's by more than this, no
/// sample of that second arrived as early as the window's best: the counter runs slower
/// than configured (or the host stalled throughout), and the recent minimum is used, so a
/// wrong rate costs at most its drift over one second, not over the window.
const DRIFT: Duration = Duration::from_millis(50);

/// A sample this much later than its mapped time means the mapping is off: start over.
const MAX_LAG: Duration = Duration::from_secs(1);

/// A counter jump longer than this (device time) starts over (a restart or a long silence).
const MAX_GAP: Duration = Duration::from_secs(10);

/// Device time after which the rate is checked.
const RATE_CHECK_AFTER: Duration = Duration::from_secs(5);

/// Relative rate error above which the configured rate counts as wrong.
const MAX_RATE_ERROR: f64 = 0.02;

/// Samples in a row repeating the counter after which it counts as unusable.
const MAX_REPEATS: u32 = 3;

/// Start-overs forced by a lagging counter, in a row, after which it counts as unusable.
const MAX_STRIKES: u32 = 3;

/// Maps one device's sample counter onto host time (see the module docs).
#[derive(Debug, Clone)]
pub struct DeviceClock {
    /// One count of the device counter, ns.
    tick_ns: u64,
    /// Mask of the raw counter (it wraps at `2^bits`).
    mask: u64,
    /// The current epoch; `None` before the first sample and after a start-over.
    epoch: Option<Epoch>,
    /// Start-overs forced by a lagging counter, each within `MAX_GAP` of its epoch's start.
    strikes: u32,
    /// Samples in a row that repeated the previous counter.
    repeats: u32,
    /// The counter was found unusable (wrong rate, stuck): arrival stamps from now on.
    unusable: bool,
    /// Start-overs so far (for logs and tests).
    restarts: u64,
}

#[derive(Debug, Clone)]
struct Epoch {
    /// Host instant all offsets are measured from (the epoch's first arrival).
    origin: Instant,
    /// The raw counter at the previous sample.
    last_raw: u64,
    /// Counts since the epoch's first sample.
    counts: u64,
    /// `(device ns since the epoch, arrival − device ns)`, increasing offsets (a monotone
    /// queue: its front is the window's minimum).
    mins: VecDeque<(u64, i64)>,
    /// The same over the last `RECENT`.
    recent: VecDeque<(u64, i64)>,
    /// The window minimum once the first window had passed (the rate check's reference).
    first_min: Option<i64>,
}

/// Nanoseconds as a signed count (saturating).
fn ns(d: Duration) -> i64 {
    i64::try_from(d.as_nanos()).unwrap_or(i64::MAX)
}

/// Nanoseconds as an unsigned count (saturating).
fn ns_u(d: Duration) -> u64 {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
}

/// Pushes `(device_ns, offset)` into the monotone queue `q` of the last `span` ns of device
/// time and returns the queue's minimum offset.
fn sliding_min(q: &mut VecDeque<(u64, i64)>, device_ns: u64, offset: i64, span: u64) -> i64 {
    while q.back().is_some_and(|&(_, o)| o >= offset) {
        q.pop_back();
    }
    q.push_back((device_ns, offset));
    while q
        .front()
        .is_some_and(|&(d, _)| device_ns.saturating_sub(d) > span)
    {
        q.pop_front();
    }
    q.front().map_or(offset, |&(_, o)| o)
}

impl DeviceClock {
    /// A clock whose counter advances one count per `tick` and wraps at `2^bits`.
    pub fn new(tick: Duration, bits: u32) -> Self {
        let bits = bits.clamp(1, 64);
        Self {
            tick_ns: ns_u(tick).max(1),
            mask: if bits == 64 {
                u64::MAX
            } else {
                (1u64 << bits) - 1
            },
            epoch: None,
            strikes: 0,
            repeats: 0,
            unusable: false,
            restarts: 0,
        }
    }

    /// A clock counting samples at `rate_hz` with a 32-bit sequence number.
    pub fn for_rate(rate_hz: f64) -> Self {
        Self::new(Duration::from_secs_f64(1.0 / rate_hz.clamp(0.01, 1e6)), 32)
    }

    /// Whether the counter was found unusable (a wrong rate, a stuck counter): samples are
    /// stamped on arrival since.
    pub fn unusable(&self) -> bool {
        self.unusable
    }

    /// How many times the clock started over.
    pub fn restarts(&self) -> u64 {
        self.restarts
    }

    /// The host instant at which the sample with raw counter `raw` that arrived at `arrived`
    /// was taken (never after `arrived`).
    pub fn stamp(&mut self, raw: u64, arrived: Instant) -> Instant {
        if self.unusable {
            return arrived;
        }
        let raw = raw & self.mask;
        let max_gap = ns_u(MAX_GAP) / self.tick_ns;
        let Some(e) = self.epoch.as_mut().filter(|e| {
            // Backwards (a restart) or a long jump: the counter no longer continues.
            raw.wrapping_sub(e.last_raw) & self.mask <= max_gap
        }) else {
            if self.epoch.is_some() {
                self.restarts = self.restarts.saturating_add(1);
            }
            self.epoch = Some(Epoch {
                origin: arrived,
                last_raw: raw,
                counts: 0,
                mins: VecDeque::from([(0, 0)]),
                recent: VecDeque::from([(0, 0)]),
                first_min: None,
            });
            return arrived;
        };
        let step = raw.wrapping_sub(e.last_raw) & self.mask;
        // A line sent twice repeats its counter; a device that does not count at all (a
        // constant sequence number) repeats it every time: give it up at once.
        self.repeats = if step == 0 {
            self.repeats.saturating_add(1)
        } else {
            0
        };
        if self.repeats >= MAX_REPEATS {
            tracing::warn!("the device's counter does not advance: stamping samples on arrival");
            self.unusable = true;
            return arrived;
        }
        e.last_raw = raw;
        e.counts = e.counts.saturating_add(step);
        let device_ns = e.counts.saturating_mul(self.tick_ns);
        let arrival_ns = ns(arrived.saturating_duration_since(e.origin));
        let offset = arrival_ns.saturating_sub(i64::try_from(device_ns).unwrap_or(i64::MAX));
        let window = ns_u(WINDOW);
        let recent = ns_u(RECENT);
        let window_min = sliding_min(&mut e.mins, device_ns, offset, window);
        let recent_min = sliding_min(&mut e.recent, device_ns, offset, recent);
        let min = if recent_min.saturating_sub(window_min) > ns(DRIFT) {
            recent_min
        } else {
            window_min
        };
        // The rate check: with the right rate the window minimum stays put (drift aside);
        // with a wrong one it walks by the rate error times the device time.
        if device_ns >= window && e.first_min.is_none() {
            e.first_min = Some(min);
        }
        let span = device_ns.saturating_sub(window);
        let walk = e
            .first_min
            .map_or(0, |f| min.saturating_sub(f).unsigned_abs());
        if span >= ns_u(RATE_CHECK_AFTER) && walk as f64 > MAX_RATE_ERROR * span as f64 {
            tracing::warn!(
                rate_error = walk as f64 / span as f64,
                "the device's counter and the host clock disagree (is the configured rate \
                 right?): stamping samples on arrival"
            );
            self.unusable = true;
            return arrived;
        }
        if span >= ns_u(MAX_GAP) {
            // This epoch has held long enough: earlier strikes were passing stalls.
            self.strikes = 0;
        }
        let lag = offset.saturating_sub(min);
        if lag > ns(MAX_LAG) {
            // No sample in the window was as early as this one's counter says: the counter
            // stuck or the device ran slow. Start over; in a row, give the counter up.
            self.strikes = self.strikes.saturating_add(1);
            self.restarts = self.restarts.saturating_add(1);
            self.epoch = None;
            if self.strikes >= MAX_STRIKES {
                tracing::warn!(
                    "the device's counter does not follow its samples: stamping them on arrival"
                );
                self.unusable = true;
                return arrived;
            }
            return self.stamp(raw, arrived);
        }
        arrived
            .checked_sub(Duration::from_nanos(lag.unsigned_abs()))
            .unwrap_or(arrived)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: Duration = Duration::from_millis(1);

    #[tokio::test(start_paused = true)]
    async fn late_arrivals_are_stamped_at_their_counter() {
        let mut c = DeviceClock::for_rate(10.0);
        let t0 = Instant::now();
        // On time for a second, then a stall: samples 10..=13 arrive together 350 ms late.
        for k in 0..10u64 {
            let at = t0 + 100 * MS * k as u32 + 3 * MS;
            assert_eq!(c.stamp(k, at), at);
        }
        let burst = t0 + 1300 * MS + 350 * MS;
        for k in 10..=13u64 {
            let s = c.stamp(k, burst);
            assert_eq!(s, t0 + 100 * MS * k as u32 + 3 * MS, "sample {k}");
        }
        // Back on time.
        let at = t0 + 1403 * MS;
        assert_eq!(c.stamp(14, at), at);
        assert_eq!(c.restarts(), 0);
    }

    #[tokio::test(start_paused = true)]
    async fn a_restarted_counter_starts_over() {
        let mut c = DeviceClock::for_rate(10.0);
        let t0 = Instant::now();
        for k in 0..5u64 {
            c.stamp(100 + k, t0 + 100 * MS * k as u32);
        }
        // The device restarted: counts from 0 again; stamps are arrivals until it settles.
        let at = t0 + 2000 * MS;
        assert_eq!(c.stamp(0, at), at);
        assert_eq!(c.restarts(), 1);
        let late = t0 + 2150 * MS;
        assert_eq!(c.stamp(1, late), t0 + 2100 * MS);
    }

    #[tokio::test(start_paused = true)]
    async fn the_counter_wraps() {
        let mut c = DeviceClock::new(Duration::from_micros(1), 32);
        let t0 = Instant::now();
        let near = u64::from(u32::MAX) - 5_000;
        c.stamp(near, t0);
        // 10 ms later the 32-bit µs counter has wrapped.
        let raw = (near + 10_000) & u64::from(u32::MAX);
        assert_eq!(c.stamp(raw, t0 + 10 * MS + 2 * MS), t0 + 10 * MS);
        assert_eq!(c.restarts(), 0);
    }

    #[tokio::test(start_paused = true)]
    async fn a_wrong_rate_falls_back_to_arrivals() {
        // Configured 10 Hz, the device runs at 9 Hz: its counter falls behind the host.
        let mut c = DeviceClock::for_rate(10.0);
        let t0 = Instant::now();
        let period = Duration::from_secs_f64(1.0 / 9.0);
        let mut last = t0;
        for k in 0..200u64 {
            last = t0 + period * k as u32;
            c.stamp(k, last);
        }
        assert!(c.unusable());
        assert_eq!(c.stamp(200, last + period), last + period);
    }

    #[tokio::test(start_paused = true)]
    async fn a_slightly_slow_device_stays_within_its_drift() {
        // The device runs 1 % slow (below the check): stamps stay at or before arrivals,
        // early by at most the drift over the window.
        let mut c = DeviceClock::for_rate(100.0);
        let t0 = Instant::now();
        let period = Duration::from_secs_f64(0.01 * 1.01);
        for k in 0..2000u64 {
            let at = t0 + period * k as u32;
            let s = c.stamp(k, at);
            assert!(s <= at);
            assert!(at - s < 50 * MS, "sample {k}: {:?}", at - s);
        }
        assert!(!c.unusable());
    }

    #[tokio::test(start_paused = true)]
    async fn a_wrong_rate_costs_at_most_a_second_of_its_drift() {
        // Configured 10 Hz, the device runs 10 % slow: before the rate check gives the
        // counter up, stamps are early by at most its drift over a second (100 ms) and the
        // DRIFT tolerance (50 ms); over the whole window it would be 400 ms.
        let mut c = DeviceClock::for_rate(10.0);
        let t0 = Instant::now();
        let period = Duration::from_secs_f64(0.11);
        let mut worst = Duration::ZERO;
        for k in 0..60u32 {
            let at = t0 + period * k;
            worst = worst.max(at - c.stamp(u64::from(k), at));
        }
        assert!(worst <= Duration::from_millis(151), "{worst:?}");
    }

    #[tokio::test(start_paused = true)]
    async fn a_stuck_counter_is_given_up() {
        let mut c = DeviceClock::for_rate(10.0);
        let t0 = Instant::now();
        let mut worst = Duration::ZERO;
        for k in 0..100u32 {
            let at = t0 + 100 * MS * k;
            worst = worst.max(at - c.stamp(7, at));
        }
        assert!(c.unusable());
        // Given up at the third repeat: two samples stamped at the first one's time.
        assert!(worst <= Duration::from_millis(200), "{worst:?}");
        let at = t0 + 10_001 * MS;
        assert_eq!(c.stamp(7, at), at);
    }
}
