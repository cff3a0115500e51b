//! The simulated laser range finder: a single beam, co-aligned with the RMLD, ray cast at the
//! head's actual pose at every native sample instant, speaking [`apache_protocol::lrf`].
//!
//! The device is independent of where the pose comes from: [`Lrf::step`] takes the time and
//! the pose at that time, and interpolates linearly between consecutive calls, so it can be
//! driven by the simulated PTU, by a test setting poses by hand, or by a recorded trajectory.
//!
//! Model: range = first hit of the centre ray within `max_range_m` plus Gaussian noise
//! (σ `noise_sigma_m`), rounded to millimetres. Signal strength falls with range and with the
//! angle of incidence; below `weak_signal` the WEAK bit is set. No hit within range (or
//! through a window into nothing) gives an empty range and the NO_RETURN bit.

use apache_protocol::lrf::{LineBuffer, LrfCommand, LrfReading, LrfSentence, LrfStatus, MAX_LINE};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::scene::{Scene, DEFAULT_MAX_RANGE_M};

/// Configuration of the simulated LRF.
#[derive(Debug, Clone, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct LrfConfig {
    /// Native measurement rate in continuous mode, Hz.
    pub rate_hz: f64,
    /// Standard deviation of the range noise, m.
    pub noise_sigma_m: f64,
    /// No return beyond this range, m.
    pub max_range_m: f64,
    /// Signal strength (0..999) below which the WEAK bit is set.
    pub weak_signal: u16,
    /// Start in continuous mode without waiting for `$LRF,C`.
    pub autostart: bool,
}

impl Default for LrfConfig {
    fn default() -> Self {
        LrfConfig {
            rate_hz: 100.0,
            noise_sigma_m: 0.005,
            max_range_m: DEFAULT_MAX_RANGE_M,
            weak_signal: 20,
            autostart: false,
        }
    }
}

/// The head pose over time, for devices that sample between simulation steps.
///
/// Keeps the last two `(t, pan, tilt)` samples and interpolates linearly between them.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PoseTrack {
    prev: Option<(f64, f64, f64)>,
    last: Option<(f64, f64, f64)>,
}

impl PoseTrack {
    /// Records the pose at time `t_s` (non-decreasing).
    pub fn push(&mut self, t_s: f64, pan_deg: f64, tilt_deg: f64) {
        self.prev = self.last;
        self.last = Some((t_s, pan_deg, tilt_deg));
    }

    /// The pose at `t_s`, interpolated between the last two samples (held outside them).
    pub fn at(&self, t_s: f64) -> Option<(f64, f64)> {
        let (t1, p1, q1) = self.last?;
        let Some((t0, p0, q0)) = self.prev else {
            return Some((p1, q1));
        };
        if t1 <= t0 || t_s >= t1 {
            return Some((p1, q1));
        }
        if t_s <= t0 {
            return Some((p0, q0));
        }
        let f = (t_s - t0) / (t1 - t0);
        Some((p0 + f * (p1 - p0), q0 + f * (q1 - q0)))
    }
}

/// The simulated laser range finder.
#[derive(Debug, Clone)]
pub struct Lrf {
    cfg: LrfConfig,
    rng: ChaCha8Rng,
    seq: u32,
    continuous: bool,
    single_pending: bool,
    /// Index of the next native sample instant, `k / rate_hz`.
    next_k: u64,
    track: PoseTrack,
    rx: LineBuffer<MAX_LINE>,
    tx: Vec<u8>,
    fault: bool,
}

impl Lrf {
    /// A device with the given configuration and noise seed; a non-positive or non-finite
    /// rate or range falls back to the default.
    pub fn new(mut cfg: LrfConfig, seed: u64) -> Self {
        let defaults = LrfConfig::default();
        if !(cfg.rate_hz.is_finite() && cfg.rate_hz > 0.0) {
            cfg.rate_hz = defaults.rate_hz;
        }
        if !(cfg.max_range_m.is_finite() && cfg.max_range_m > 0.0) {
            cfg.max_range_m = defaults.max_range_m;
        }
        if !(cfg.noise_sigma_m.is_finite() && cfg.noise_sigma_m >= 0.0) {
            cfg.noise_sigma_m = defaults.noise_sigma_m;
        }
        let continuous = cfg.autostart;
        Lrf {
            cfg,
            rng: ChaCha8Rng::seed_from_u64(seed),
            seq: 0,
            continuous,
            single_pending: false,
            next_k: 1,
            track: PoseTrack::default(),
            rx: LineBuffer::new(),
            tx: Vec::with_capacity(256),
            fault: false,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &LrfConfig {
        &self.cfg
    }

    /// Whether the device is measuring continuously.
    pub fn is_continuous(&self) -> bool {
        self.continuous
    }

    /// Sets or clears the device-fault state (readings then carry the FAULT bit, no range).
    pub fn set_fault(&mut self, on: bool) {
        self.fault = on;
    }

    /// Bytes from the host; complete command lines take effect immediately.
    pub fn push_rx(&mut self, bytes: &[u8]) {
        for &b in bytes {
            match self.rx.push(b) {
                Some(Ok(line)) => match LrfSentence::parse(line) {
                    Ok(LrfSentence::Command(c)) => {
                        tracing::debug!(command = ?c, "lrf command");
                        match c {
                            LrfCommand::Continuous => self.continuous = true,
                            LrfCommand::Stop => self.continuous = false,
                            LrfCommand::Single => self.single_pending = true,
                        }
                    }
                    Ok(LrfSentence::Reading(_)) => {
                        tracing::debug!("lrf: ignoring a reading sent to the device")
                    }
                    Err(e) => tracing::debug!(error = %e, "lrf: bad command line"),
                },
                Some(Err(e)) => tracing::debug!(error = %e, "lrf: bad command line"),
                None => {}
            }
        }
    }

    /// Moves the bytes the device has written into `out`.
    pub fn drain_tx(&mut self, out: &mut Vec<u8>) {
        out.append(&mut self.tx);
    }

    /// Advances to time `t_s`, where the head's actual pose is `(pan_deg, tilt_deg)`; takes
    /// the measurements whose sample instants have passed.
    pub fn step(&mut self, t_s: f64, pan_deg: f64, tilt_deg: f64, scene: &Scene) {
        self.track.push(t_s, pan_deg, tilt_deg);
        let period = 1.0 / self.cfg.rate_hz;
        // Instants are computed from an integer index so they do not drift over long runs.
        while self.next_k as f64 * period <= t_s + 1e-12 {
            let ts = self.next_k as f64 * period;
            self.next_k += 1;
            if !(self.continuous || self.single_pending) {
                continue;
            }
            self.single_pending = false;
            let (pan, tilt) = self.track.at(ts).unwrap_or((pan_deg, tilt_deg));
            let reading = self.measure(pan, tilt, scene);
            if let Ok(line) = reading.format::<MAX_LINE>() {
                self.tx.extend_from_slice(line.as_bytes());
            }
        }
    }

    /// One measurement at the given pose (noise included), advancing the sequence number.
    pub fn measure(&mut self, pan_deg: f64, tilt_deg: f64, scene: &Scene) -> LrfReading {
        let seq = self.seq;
        self.seq = self.seq.wrapping_add(1);
        if self.fault {
            return LrfReading {
                seq,
                range_mm: None,
                signal: 0,
                status: LrfStatus(LrfStatus::FAULT),
            };
        }
        let dir = scene.beam_dir(pan_deg, tilt_deg);
        let hit = scene
            .cast(scene.head.position, dir)
            .filter(|h| h.range_m <= self.cfg.max_range_m);
        let Some(hit) = hit else {
            return LrfReading {
                seq,
                range_mm: None,
                signal: 0,
                status: LrfStatus(LrfStatus::NO_RETURN),
            };
        };
        let noise: f64 = StandardNormal.sample(&mut self.rng);
        let range = (hit.range_m + noise * self.cfg.noise_sigma_m).max(0.0);
        // Lambertian-ish return: weaker at grazing incidence and towards the range limit.
        let strength = hit.cos_incidence(&dir).sqrt()
            * (1.0 - hit.range_m / self.cfg.max_range_m).max(0.0).sqrt();
        let signal = (strength * 999.0).round().clamp(0.0, 999.0) as u16;
        let status = if signal < self.cfg.weak_signal {
            LrfStatus::WEAK
        } else {
            0
        };
        LrfReading {
            seq,
            range_mm: Some((range * 1000.0).round() as u32),
            signal,
            status: LrfStatus(status),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn wall_scene() -> Scene {
        Scene::from_toml_str(
            "name = \"w\"\n[head]\nposition = [0.0, 0.0, 0.0]\n[inspection]\npan_deg = [-10.0, 10.0]\ntilt_deg = [-10.0, 10.0]\n\
             [[plane]]\ncenter = [4.0, 0.0, 0.0]\nnormal = [-1.0, 0.0, 0.0]\nup = [0.0, 0.0, 1.0]\nsize = [2.0, 2.0]\n",
            "w.toml",
        )
        .unwrap()
    }

    fn lines(lrf: &mut Lrf) -> Vec<LrfReading> {
        let mut out = Vec::new();
        lrf.drain_tx(&mut out);
        out.split(|&b| b == b'\n')
            .filter(|l| !l.is_empty())
            .map(|l| LrfReading::parse(l).unwrap())
            .collect()
    }

    fn cmd(lrf: &mut Lrf, c: LrfCommand) {
        lrf.push_rx(c.format::<MAX_LINE>().unwrap().as_bytes());
    }

    #[test]
    fn continuous_at_native_rate_with_noise() {
        let scene = wall_scene();
        let mut lrf = Lrf::new(LrfConfig::default(), 1);
        lrf.step(0.5, 0.0, 0.0, &scene);
        assert!(lines(&mut lrf).is_empty(), "silent until commanded");
        cmd(&mut lrf, LrfCommand::Continuous);
        for ms in 501..=1500 {
            lrf.step(f64::from(ms) / 1000.0, 0.0, 0.0, &scene);
        }
        let r = lines(&mut lrf);
        assert_eq!(r.len(), 100);
        assert!(r.windows(2).all(|w| w[1].seq == w[0].seq + 1));
        let ranges: Vec<f64> = r.iter().map(|x| x.valid_range_m().unwrap()).collect();
        let mean = ranges.iter().sum::<f64>() / 100.0;
        let sd = (ranges.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / 99.0).sqrt();
        assert!((mean - 4.0).abs() < 0.002, "{mean}");
        assert!(sd > 0.003 && sd < 0.007, "{sd}");
    }

    #[test]
    fn single_stop_and_no_return() {
        let scene = wall_scene();
        let mut lrf = Lrf::new(LrfConfig::default(), 2);
        cmd(&mut lrf, LrfCommand::Single);
        lrf.step(0.05, 30.0, 0.0, &scene); // off the 2 m wall: nothing in range
        let r = lines(&mut lrf);
        assert_eq!(r.len(), 1);
        assert_eq!(r[0].range_mm, None);
        assert!(r[0].status.has(LrfStatus::NO_RETURN));
        cmd(&mut lrf, LrfCommand::Continuous);
        lrf.step(0.1, 0.0, 0.0, &scene);
        cmd(&mut lrf, LrfCommand::Stop);
        lrf.step(0.2, 0.0, 0.0, &scene);
        assert_eq!(lines(&mut lrf).len(), 5);
    }

    #[test]
    fn nonsense_rates_fall_back_to_defaults() {
        let cfg = LrfConfig {
            rate_hz: -5.0,
            max_range_m: f64::NAN,
            ..LrfConfig::default()
        };
        let lrf = Lrf::new(cfg, 0);
        assert_eq!(lrf.config(), &LrfConfig::default());
    }

    #[test]
    fn pose_is_interpolated_between_steps() {
        let mut t = PoseTrack::default();
        assert_eq!(t.at(0.0), None);
        t.push(0.0, 0.0, 0.0);
        t.push(1.0, 10.0, -2.0);
        assert_eq!(t.at(0.25), Some((2.5, -0.5)));
        assert_eq!(t.at(2.0), Some((10.0, -2.0)));
    }

    #[test]
    fn same_seed_same_readings() {
        let scene = wall_scene();
        let run = |seed| {
            let mut l = Lrf::new(
                LrfConfig {
                    autostart: true,
                    ..LrfConfig::default()
                },
                seed,
            );
            l.step(0.3, 1.0, 1.0, &scene);
            lines(&mut l)
        };
        assert_eq!(run(5), run(5));
        assert_ne!(run(5), run(6));
    }
}
