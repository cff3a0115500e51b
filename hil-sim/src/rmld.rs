//! The simulated TDLAS remote methane leak detector, speaking [`apache_protocol::rmld`].
//!
//! A reading is the column density (ppm·m) from the head to the first surface hit, averaged
//! over the beam footprint (a cone of `cone_full_angle_deg`, sampled by a centre ray and
//! `cone_rings` rings of 6, 12, ... rays, Gaussian-weighted) and over the beam's motion
//! during the sub-reading interval (`blur_samples` poses evenly spaced across it), plus the
//! ambient background (integrated to the hit), plus noise of σ = `noise_abs_ppm_m` +
//! `noise_rel` × reading. Sweeping fast therefore smears a plume over neighbouring surfaces
//! and weakens its peak, as on the real device.
//!
//! A ray counts only if it hits a surface within `max_range_m`; a blur sample needs at least
//! half the footprint weight on surfaces. A sub-reading without any valid blur sample is
//! invalid: when every sub-reading of a line is invalid the list is empty and the status is
//! NO_READING; when only some are, they read `0.0` and NO_READING is set as well.
//!
//! Like [`crate::lrf::Lrf`], the device takes the pose with the time in [`Rmld::step`] and is
//! independent of the PTU.

use apache_protocol::rmld::{
    LineBuffer, RmldCommand, RmldReading, RmldSentence, RmldStatus, MAX_LINE, MAX_SUB_READINGS,
};
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::lrf::PoseTrack;
use crate::scene::{Scene, DEFAULT_MAX_RANGE_M};

/// Configuration of the simulated RMLD.
#[derive(Debug, Clone, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct RmldConfig {
    /// Native line rate, Hz.
    pub rate_hz: f64,
    /// Sub-readings per line (1..=10), evenly spaced over the line interval.
    pub sub_readings: usize,
    /// Full angle of the beam footprint cone, degrees.
    pub cone_full_angle_deg: f64,
    /// Rings of rays around the centre ray (ring k has 6k rays); 0 = centre ray only.
    pub cone_rings: usize,
    /// Poses sampled across each sub-reading interval (motion blur).
    pub blur_samples: usize,
    /// Constant part of the noise σ, ppm·m.
    pub noise_abs_ppm_m: f64,
    /// Proportional part of the noise σ (fraction of the reading).
    pub noise_rel: f64,
    /// No reflection beyond this range, m.
    pub max_range_m: f64,
    /// Top of the measuring range, ppm·m (above: clamped, OVER_RANGE).
    pub max_ppm_m: f64,
    /// Reflection (0..100) below which the return is too weak for a reading.
    pub min_reflection: u8,
    /// Laser warm-up after power-on, s (readings carry WARMING_UP until then).
    pub warmup_s: f64,
    /// Stream from power-on without waiting for `$RMLD,START`.
    pub autostart: bool,
}

impl Default for RmldConfig {
    fn default() -> Self {
        RmldConfig {
            rate_hz: 10.0,
            sub_readings: 1,
            cone_full_angle_deg: 1.05,
            cone_rings: 2,
            blur_samples: 5,
            noise_abs_ppm_m: 2.0,
            noise_rel: 0.02,
            max_range_m: DEFAULT_MAX_RANGE_M,
            max_ppm_m: 99_999.0,
            min_reflection: 3,
            warmup_s: 0.0,
            autostart: false,
        }
    }
}

/// One footprint ray: angular offset from the centre (rad), azimuth around it (rad), weight.
#[derive(Debug, Clone, Copy)]
struct ConeRay {
    off: f64,
    az: f64,
    weight: f64,
}

/// Noise-free column of one footprint at one pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Footprint {
    /// Weighted mean column of the rays that hit (ppm·m), `None` without a valid return.
    pub column_ppm_m: Option<f64>,
    /// Return strength, 0..100.
    pub reflection: f64,
}

/// Accumulator of one sub-reading.
#[derive(Debug, Clone, Copy, Default)]
struct Acc {
    sum: f64,
    n_valid: u32,
    refl: f64,
    n: u32,
}

/// The simulated RMLD.
#[derive(Debug, Clone)]
pub struct Rmld {
    cfg: RmldConfig,
    cone: Vec<ConeRay>,
    rng: ChaCha8Rng,
    seq: u32,
    streaming: bool,
    read_pending: bool,
    silent: bool,
    fault: bool,
    track: PoseTrack,
    /// Index of the next blur instant (global, `(b + ½) · sub_interval / blur_samples`).
    next_b: u64,
    acc: Acc,
    subs: Vec<Option<f64>>,
    refl: Vec<f64>,
    rx: LineBuffer<MAX_LINE>,
    tx: Vec<u8>,
}

impl Rmld {
    /// A device with the given configuration and noise seed; out-of-range settings are
    /// clamped to usable values (1..=10 sub-readings, at least one blur sample, at most 8
    /// cone rings) or fall back to the defaults (non-positive rate, range or cone angle).
    pub fn new(mut cfg: RmldConfig, seed: u64) -> Self {
        cfg.sub_readings = cfg.sub_readings.clamp(1, MAX_SUB_READINGS);
        cfg.blur_samples = cfg.blur_samples.max(1);
        let defaults = RmldConfig::default();
        if !(cfg.rate_hz.is_finite() && cfg.rate_hz > 0.0) {
            cfg.rate_hz = defaults.rate_hz;
        }
        if !(cfg.max_range_m.is_finite() && cfg.max_range_m > 0.0) {
            cfg.max_range_m = defaults.max_range_m;
        }
        if !(cfg.cone_full_angle_deg.is_finite() && cfg.cone_full_angle_deg >= 0.0) {
            cfg.cone_full_angle_deg = defaults.cone_full_angle_deg;
        }
        cfg.cone_rings = cfg.cone_rings.min(8);
        let cone = cone_rays(cfg.cone_full_angle_deg.to_radians() / 2.0, cfg.cone_rings);
        let streaming = cfg.autostart;
        Rmld {
            subs: Vec::with_capacity(cfg.sub_readings),
            refl: Vec::with_capacity(cfg.sub_readings),
            cfg,
            cone,
            rng: ChaCha8Rng::seed_from_u64(seed),
            seq: 0,
            streaming,
            read_pending: false,
            silent: false,
            fault: false,
            track: PoseTrack::default(),
            next_b: 0,
            acc: Acc::default(),
            rx: LineBuffer::new(),
            tx: Vec::with_capacity(512),
        }
    }

    /// The configuration (after clamping).
    pub fn config(&self) -> &RmldConfig {
        &self.cfg
    }

    /// Whether the device streams at its native rate.
    pub fn is_streaming(&self) -> bool {
        self.streaming
    }

    /// Stops (or resumes) answering: lines are computed but not sent (a hung device).
    pub fn set_silent(&mut self, on: bool) {
        self.silent = on;
    }

    /// Sets or clears the device-fault state (lines then carry FAULT and no values).
    pub fn set_fault(&mut self, on: bool) {
        self.fault = on;
    }

    /// Bytes from the host; complete command lines take effect immediately.
    pub fn push_rx(&mut self, bytes: &[u8]) {
        for &b in bytes {
            match self.rx.push(b) {
                Some(Ok(line)) => match RmldSentence::parse(line) {
                    Ok(RmldSentence::Command(c)) => {
                        tracing::debug!(command = ?c, "rmld command");
                        match c {
                            RmldCommand::Start => self.streaming = true,
                            RmldCommand::Stop => self.streaming = false,
                            RmldCommand::Read => self.read_pending = true,
                        }
                    }
                    Ok(RmldSentence::Reading(_)) => {
                        tracing::debug!("rmld: ignoring a reading sent to the device")
                    }
                    Err(e) => tracing::debug!(error = %e, "rmld: bad command line"),
                },
                Some(Err(e)) => tracing::debug!(error = %e, "rmld: bad command line"),
                None => {}
            }
        }
    }

    /// Moves the bytes the device has written into `out`.
    pub fn drain_tx(&mut self, out: &mut Vec<u8>) {
        out.append(&mut self.tx);
    }

    fn sub_interval(&self) -> f64 {
        1.0 / (self.cfg.rate_hz * self.cfg.sub_readings as f64)
    }

    /// Advances to time `t_s`, where the head's actual pose is `(pan_deg, tilt_deg)`.
    pub fn step(&mut self, t_s: f64, pan_deg: f64, tilt_deg: f64, scene: &Scene) {
        self.track.push(t_s, pan_deg, tilt_deg);
        let blur = self.cfg.blur_samples as u64;
        let dt_blur = self.sub_interval() / blur as f64;
        loop {
            let b = self.next_b;
            // The sub-interval containing blur instant b ends at ((b / blur) + 1) · sub.
            let tb = (b as f64 + 0.5) * dt_blur;
            if tb > t_s + 1e-12 {
                break;
            }
            self.next_b += 1;
            // Idle devices skip the ray casting: nobody will see the result.
            if self.streaming || self.read_pending {
                let (pan, tilt) = self.track.at(tb).unwrap_or((pan_deg, tilt_deg));
                let fp = self.footprint(pan, tilt, scene);
                self.acc.n += 1;
                self.acc.refl += fp.reflection;
                if let Some(c) = fp.column_ppm_m {
                    self.acc.sum += c;
                    self.acc.n_valid += 1;
                }
            }
            if (b + 1).is_multiple_of(blur) {
                self.finish_sub(t_s);
            }
        }
    }

    fn finish_sub(&mut self, t_s: f64) {
        let acc = std::mem::take(&mut self.acc);
        self.subs
            .push((acc.n_valid > 0).then(|| acc.sum / f64::from(acc.n_valid)));
        self.refl.push(if acc.n > 0 {
            acc.refl / f64::from(acc.n)
        } else {
            0.0
        });
        if self.subs.len() < self.cfg.sub_readings {
            return;
        }
        let want = self.streaming || self.read_pending;
        self.read_pending = false;
        if want && !self.silent {
            let line = self.reading(t_s);
            if let Ok(s) = line.format::<MAX_LINE>() {
                self.tx.extend_from_slice(s.as_bytes());
            }
        }
        self.subs.clear();
        self.refl.clear();
    }

    /// Builds the line from the finished sub-readings (noise added here), advancing `seq`.
    fn reading(&mut self, t_s: f64) -> RmldReading {
        let seq = self.seq;
        self.seq = self.seq.wrapping_add(1);
        let mut r = RmldReading {
            seq,
            ..RmldReading::default()
        };
        if self.fault {
            r.status = RmldStatus(RmldStatus::FAULT);
            return r;
        }
        if t_s < self.cfg.warmup_s {
            r.status = RmldStatus(RmldStatus::WARMING_UP);
            return r;
        }
        let refl = self.refl.iter().sum::<f64>() / self.refl.len().max(1) as f64;
        r.reflection = refl.round().clamp(0.0, 100.0) as u8;
        if self.subs.iter().all(Option::is_none) {
            r.status = RmldStatus(RmldStatus::NO_READING);
            return r;
        }
        let mut status = 0;
        for i in 0..self.subs.len() {
            let tenths = match self.subs[i] {
                Some(c) => {
                    let z: f64 = StandardNormal.sample(&mut self.rng);
                    let sigma = self.cfg.noise_abs_ppm_m + self.cfg.noise_rel * c;
                    let mut v = (c + z * sigma).max(0.0);
                    if v > self.cfg.max_ppm_m {
                        v = self.cfg.max_ppm_m;
                        status |= RmldStatus::OVER_RANGE;
                    }
                    (v * 10.0).round() as i32
                }
                None => {
                    status |= RmldStatus::NO_READING;
                    0
                }
            };
            // Capacity is MAX_SUB_READINGS and sub_readings is clamped to it.
            let _ = r.ppm_m.push(tenths);
        }
        r.status = RmldStatus(status);
        r
    }

    /// Noise-free footprint-averaged column and reflection at one pose.
    pub fn footprint(&self, pan_deg: f64, tilt_deg: f64, scene: &Scene) -> Footprint {
        let d = scene.beam_dir(pan_deg, tilt_deg);
        // Orthonormal frame around the beam; the world z axis fixes the roll (any is fine for
        // a circular footprint, but it must not depend on the pose history).
        let e1 = d
            .cross(&Vector3::z())
            .try_normalize(1e-9)
            .unwrap_or_else(Vector3::y);
        let e2 = d.cross(&e1);
        let origin = scene.head.position;
        let (mut w_all, mut w_hit, mut col, mut refl) = (0.0, 0.0, 0.0, 0.0);
        for ray in &self.cone {
            let (so, co) = ray.off.sin_cos();
            let (sa, ca) = ray.az.sin_cos();
            let dir = d * co + (e1 * ca + e2 * sa) * so;
            w_all += ray.weight;
            let Some(hit) = scene
                .cast(origin, dir)
                .filter(|h| h.range_m <= self.cfg.max_range_m)
            else {
                continue;
            };
            w_hit += ray.weight;
            col += ray.weight * scene.column_ppm_m(origin, dir, hit.range_m);
            let strength = hit.cos_incidence(&dir).sqrt()
                * (1.0 - hit.range_m / self.cfg.max_range_m).max(0.0);
            refl += ray.weight * 100.0 * strength;
        }
        let reflection = if w_all > 0.0 { refl / w_all } else { 0.0 };
        let valid =
            w_hit >= 0.5 * w_all && w_hit > 0.0 && reflection >= f64::from(self.cfg.min_reflection);
        Footprint {
            column_ppm_m: valid.then(|| col / w_hit),
            reflection,
        }
    }
}

/// Centre ray plus `rings` rings (ring k at k/rings of the half angle, 6k rays), weighted by
/// a Gaussian beam profile with its 1/e² radius at the cone's edge and by the ring's area.
fn cone_rays(half_angle: f64, rings: usize) -> Vec<ConeRay> {
    let mut rays = vec![ConeRay {
        off: 0.0,
        az: 0.0,
        weight: 1.0,
    }];
    for k in 1..=rings {
        let frac = k as f64 / rings as f64;
        let n = 6 * k;
        // Each ray of ring k stands for an annulus share of area ∝ k (the centre for ~1/4).
        let w = (-2.0 * frac * frac).exp() * 4.0 * k as f64 / n as f64;
        for j in 0..n {
            let az = (j as f64 + 0.5 * (k % 2) as f64) * std::f64::consts::TAU / n as f64;
            rays.push(ConeRay {
                off: frac * half_angle,
                az,
                weight: w,
            });
        }
    }
    rays
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scene(gas: &str) -> Scene {
        Scene::from_toml_str(
            &format!(
                "name = \"r\"\n[head]\nposition = [0.0, 0.0, 0.0]\n[inspection]\npan_deg = [-10.0, 10.0]\ntilt_deg = [-10.0, 10.0]\nambient_ppm = 2.0\n\
                 [[plane]]\ncenter = [5.0, 0.0, 0.0]\nnormal = [-1.0, 0.0, 0.0]\nup = [0.0, 0.0, 1.0]\nsize = [6.0, 6.0]\n{gas}"
            ),
            "r.toml",
        )
        .unwrap()
    }

    fn lines(r: &mut Rmld) -> Vec<RmldReading> {
        let mut out = Vec::new();
        r.drain_tx(&mut out);
        out.split(|&b| b == b'\n')
            .filter(|l| !l.is_empty())
            .map(|l| RmldReading::parse(l).unwrap())
            .collect()
    }

    fn run(r: &mut Rmld, s: &Scene, from_ms: u32, to_ms: u32, pose: impl Fn(f64) -> (f64, f64)) {
        for ms in from_ms..=to_ms {
            let t = f64::from(ms) / 1000.0;
            let (p, q) = pose(t);
            r.step(t, p, q, s);
        }
    }

    #[test]
    fn ambient_only_reading_at_native_rate() {
        let s = scene("");
        let mut r = Rmld::new(
            RmldConfig {
                autostart: true,
                ..RmldConfig::default()
            },
            3,
        );
        run(&mut r, &s, 1, 10_000, |_| (0.0, 0.0));
        let l = lines(&mut r);
        assert_eq!(l.len(), 100);
        let vals: Vec<f64> = l.iter().map(|x| x.values_ppm_m().next().unwrap()).collect();
        let mean = vals.iter().sum::<f64>() / vals.len() as f64;
        // 2 ppm · ~5 m (the cone's outer rays are a hair longer), noise σ ≈ 2.2.
        assert!((mean - 10.0).abs() < 0.6, "{mean}");
        let sd = (vals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / 99.0).sqrt();
        assert!(sd > 1.6 && sd < 2.9, "{sd}");
        assert!(l.iter().all(|x| x.status.is_valid() && x.reflection > 50));
    }

    #[test]
    fn no_surface_no_reading() {
        let s = scene("");
        let mut r = Rmld::new(RmldConfig::default(), 3);
        r.push_rx(RmldCommand::Read.format::<MAX_LINE>().unwrap().as_bytes());
        run(&mut r, &s, 1, 300, |_| (60.0, 0.0));
        let l = lines(&mut r);
        assert_eq!(l.len(), 1, "READ answers once");
        assert!(l[0].status.has(RmldStatus::NO_READING));
        assert!(l[0].ppm_m.is_empty());
    }

    #[test]
    fn sweeping_fast_smears_a_small_cell() {
        let s = scene(
            "[[gas]]\nkind = \"sphere\"\ncenter = [3.0, 0.0, 0.0]\nradius = 0.05\nppm = 10000.0\n",
        );
        let quiet = RmldConfig {
            noise_abs_ppm_m: 0.0,
            noise_rel: 0.0,
            autostart: true,
            ..RmldConfig::default()
        };
        // Parked on the cell: the footprint (radius 2.7 cm at 3 m) lies inside the cell.
        let mut r = Rmld::new(quiet.clone(), 1);
        run(&mut r, &s, 1, 1000, |_| (0.0, 0.0));
        let parked = lines(&mut r).last().unwrap().values_ppm_m().next().unwrap();
        assert!(parked > 850.0 && parked < 1010.0, "{parked}");
        // Sweeping at 40°/s through the cell, centred on a sample interval: peak much lower.
        let mut r = Rmld::new(quiet, 1);
        run(&mut r, &s, 1, 2000, |t| (40.0 * (t - 1.05), 0.0));
        let peak = lines(&mut r)
            .iter()
            .filter_map(|x| x.values_ppm_m().next())
            .fold(0.0, f64::max);
        assert!(peak < 0.5 * parked, "{peak} vs {parked}");
        assert!(peak > 50.0, "{peak}");
    }

    #[test]
    fn sub_readings_mode_and_determinism() {
        let s = scene("");
        let cfg = RmldConfig {
            rate_hz: 2.0,
            sub_readings: 5,
            ..RmldConfig::default()
        };
        let go = |seed| {
            let mut r = Rmld::new(cfg.clone(), seed);
            r.push_rx(b"garbage\r\n$RMLD,START*00\r\n");
            r.push_rx(RmldCommand::Start.format::<MAX_LINE>().unwrap().as_bytes());
            run(&mut r, &s, 1, 2000, |_| (0.0, 0.0));
            lines(&mut r)
        };
        let a = go(9);
        assert_eq!(a.len(), 4);
        assert!(a.iter().all(|x| x.ppm_m.len() == 5));
        assert_eq!(a, go(9));
        assert_ne!(a, go(10));
    }

    #[test]
    fn silent_and_fault() {
        let s = scene("");
        let mut r = Rmld::new(
            RmldConfig {
                autostart: true,
                ..RmldConfig::default()
            },
            1,
        );
        r.set_silent(true);
        run(&mut r, &s, 1, 500, |_| (0.0, 0.0));
        assert!(lines(&mut r).is_empty());
        r.set_silent(false);
        r.set_fault(true);
        run(&mut r, &s, 501, 600, |_| (0.0, 0.0));
        let l = lines(&mut r);
        assert_eq!(l.len(), 1);
        assert!(l[0].status.has(RmldStatus::FAULT));
    }
}
