//! Fault injection, a product feature in the spirit of smoltcp's `FaultInjector`: per port
//! and direction byte loss, bit flips, added latency and disconnect windows, plus scheduled
//! device faults (RMLD silent, PTU axis stall, encoder failure, E-stop). Seeded, so a run
//! with the same seed and configuration is identical.
//!
//! The configuration is a TOML or JSON file (`hil-sim --faults FILE`; `.json` means JSON):
//!
//! ```toml
//! seed = 7                                  # optional; defaults to the world's seed
//! [lrf]
//! loss_rate = 0.001                         # probability that a byte is dropped
//! bit_flip_rate = 0.0005                    # probability that a byte has one bit flipped
//! latency_ms = 5.0                          # added one-way delay
//! burst_ms = 16.0                           # bytes leave in bursts at multiples of 16 ms
//! disconnect = [{ from_s = 10.0, to_s = 12.0 }]   # bytes dropped both ways in [from, to)
//! [[rmld_silent]]                           # the RMLD stops answering
//! from_s = 20.0
//! to_s = 25.0
//! [depthcam]                               # the depth camera's link, as the others
//! disconnect = [{ from_s = 5.0, to_s = 6.0 }]
//! [[depthcam_fault]]                        # the camera answers with its FAULT bit set
//! from_s = 0.0                              # (no `to_s`: until the end of the run)
//! [[depthcam_silent]]                       # the camera stops answering
//! from_s = 40.0
//! to_s = 45.0
//! [[ptu_events]]
//! kind = "stall"                            # "stall" | "encoder" | "estop" | "reset"
//! axis = 0                                  # 0 = pan, 1 = tilt (stall, encoder)
//! from_s = 30.0
//! to_s = 31.0                               # optional: until the end of the run
//! ```
//!
//! ```
//! use apache_hil_sim::faults::FaultConfig;
//! let cfg = FaultConfig::from_toml_str("[rmld]\nloss_rate = 0.01\n", "f.toml").unwrap();
//! assert_eq!(cfg.rmld.loss_rate, 0.01);
//! ```

use std::collections::VecDeque;
use std::path::Path;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Why a fault configuration was rejected.
#[derive(Debug, thiserror::Error)]
pub enum FaultConfigError {
    /// The file could not be read.
    #[error("{file}: cannot read fault configuration: {source}")]
    Io {
        /// The file.
        file: String,
        /// The underlying error.
        source: std::io::Error,
    },
    /// Malformed TOML/JSON or an unknown key.
    #[error("{file}: {message}")]
    Parse {
        /// The file.
        file: String,
        /// What is wrong, with line information from the parser.
        message: String,
    },
    /// A value out of range.
    #[error("{file}: key `{key}`: {message}")]
    Invalid {
        /// The file.
        file: String,
        /// Path of the key.
        key: String,
        /// What is wrong.
        message: String,
    },
}

/// A time window `[from_s, to_s)` of simulated time.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Window {
    /// Start, s.
    pub from_s: f64,
    /// End (exclusive), s; absent = until the end of the run.
    #[serde(default = "forever")]
    pub to_s: f64,
}

fn forever() -> f64 {
    f64::INFINITY
}

impl Window {
    /// Whether `t_s` lies inside.
    pub fn contains(&self, t_s: f64) -> bool {
        t_s >= self.from_s && t_s < self.to_s
    }
}

/// Faults of one serial link (applied to both directions independently).
#[derive(Debug, Clone, Default, PartialEq, Deserialize, Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct LinkFaults {
    /// Probability that a byte is dropped.
    pub loss_rate: f64,
    /// Probability that a byte arrives with one random bit flipped.
    pub bit_flip_rate: f64,
    /// Added one-way latency, ms.
    pub latency_ms: f64,
    /// Bytes leave the link only at multiples of this period of simulated time, ms (0 =
    /// at once): what was held since the last release leaves together, as behind a
    /// USB-serial adapter's latency timer (16 ms on FTDI parts) or a host that reads its
    /// buffer late.
    pub burst_ms: f64,
    /// Windows in which the link is cut (bytes dropped both ways).
    pub disconnect: Vec<Window>,
}

impl LinkFaults {
    /// Whether the link passes bytes unchanged and immediately.
    pub fn is_clean(&self) -> bool {
        self.loss_rate <= 0.0
            && self.bit_flip_rate <= 0.0
            && self.latency_ms <= 0.0
            && self.burst_ms <= 0.0
            && self.disconnect.is_empty()
    }

    /// Whether the link is cut at `t_s`.
    pub fn disconnected(&self, t_s: f64) -> bool {
        self.disconnect.iter().any(|w| w.contains(t_s))
    }
}

/// Which PTU fault a [`PtuEvent`] switches on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PtuFaultKind {
    /// The axis is mechanically blocked.
    Stall,
    /// The axis's encoder output freezes.
    Encoder,
    /// The E-stop button is pressed.
    Estop,
    /// The firmware resets (power cycle of the controller board) at `from_s`; its
    /// non-volatile store is kept (`to_s` is not used).
    Reset,
}

/// A PTU fault over a time window.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct PtuEvent {
    /// The fault.
    pub kind: PtuFaultKind,
    /// Axis (0 = pan, 1 = tilt) for stall and encoder faults.
    #[serde(default)]
    pub axis: usize,
    /// Start, s.
    pub from_s: f64,
    /// End (exclusive), s; absent = until the end of the run.
    #[serde(default = "forever")]
    pub to_s: f64,
}

/// The whole fault configuration of a world.
#[derive(Debug, Clone, Default, PartialEq, Deserialize, Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct FaultConfig {
    /// Seed of the fault random streams; `None` = derived from the world's seed.
    pub seed: Option<u64>,
    /// The PTU's serial link (CAN frames share its loss rate and disconnect windows).
    pub ptu: LinkFaults,
    /// The LRF's serial link.
    pub lrf: LinkFaults,
    /// The RMLD's serial link.
    pub rmld: LinkFaults,
    /// Windows in which the RMLD stops answering.
    pub rmld_silent: Vec<Window>,
    /// The depth camera's link.
    pub depthcam: LinkFaults,
    /// Windows in which the depth camera reports a sensor fault (it answers every grab with
    /// the fault bit set and no depths).
    pub depthcam_fault: Vec<Window>,
    /// Windows in which the depth camera stops answering.
    pub depthcam_silent: Vec<Window>,
    /// Scheduled PTU faults.
    pub ptu_events: Vec<PtuEvent>,
}

impl FaultConfig {
    /// Parses and validates a TOML configuration; `file` appears in errors.
    pub fn from_toml_str(text: &str, file: &str) -> Result<Self, FaultConfigError> {
        let cfg: FaultConfig = toml::from_str(text).map_err(|e| FaultConfigError::Parse {
            file: file.to_string(),
            message: e.to_string(),
        })?;
        cfg.validate(file)?;
        Ok(cfg)
    }

    /// Parses and validates a JSON configuration; `file` appears in errors.
    pub fn from_json_str(text: &str, file: &str) -> Result<Self, FaultConfigError> {
        let cfg: FaultConfig = serde_json::from_str(text).map_err(|e| FaultConfigError::Parse {
            file: file.to_string(),
            message: e.to_string(),
        })?;
        cfg.validate(file)?;
        Ok(cfg)
    }

    /// Reads a file: JSON if its name ends in `.json`, TOML otherwise.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, FaultConfigError> {
        let path = path.as_ref();
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| FaultConfigError::Io {
            file: file.clone(),
            source,
        })?;
        if path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("json"))
        {
            Self::from_json_str(&text, &file)
        } else {
            Self::from_toml_str(&text, &file)
        }
    }

    fn validate(&self, file: &str) -> Result<(), FaultConfigError> {
        let bad = |key: String, message: &str| {
            Err(FaultConfigError::Invalid {
                file: file.to_string(),
                key,
                message: message.to_string(),
            })
        };
        let window_ok = |w: &Window| {
            w.from_s.is_finite() && w.from_s >= 0.0 && !w.to_s.is_nan() && w.to_s >= w.from_s
        };
        for (name, l) in [
            ("ptu", &self.ptu),
            ("lrf", &self.lrf),
            ("rmld", &self.rmld),
            ("depthcam", &self.depthcam),
        ] {
            for (k, v) in [
                ("loss_rate", l.loss_rate),
                ("bit_flip_rate", l.bit_flip_rate),
            ] {
                if !(0.0..=1.0).contains(&v) {
                    return bad(format!("{name}.{k}"), "must be a probability in 0..=1");
                }
            }
            for (k, v) in [("latency_ms", l.latency_ms), ("burst_ms", l.burst_ms)] {
                if !(v.is_finite() && v >= 0.0) {
                    return bad(format!("{name}.{k}"), "must be a non-negative number");
                }
            }
            if let Some(i) = l.disconnect.iter().position(|w| !window_ok(w)) {
                return bad(
                    format!("{name}.disconnect[{i}]"),
                    "needs 0 <= from_s <= to_s",
                );
            }
        }
        for (name, list) in [
            ("rmld_silent", &self.rmld_silent),
            ("depthcam_fault", &self.depthcam_fault),
            ("depthcam_silent", &self.depthcam_silent),
        ] {
            if let Some(i) = list.iter().position(|w| !window_ok(w)) {
                return bad(format!("{name}[{i}]"), "needs 0 <= from_s <= to_s");
            }
        }
        for (i, e) in self.ptu_events.iter().enumerate() {
            if !window_ok(&Window {
                from_s: e.from_s,
                to_s: e.to_s,
            }) {
                return bad(format!("ptu_events[{i}]"), "needs 0 <= from_s <= to_s");
            }
            if matches!(e.kind, PtuFaultKind::Stall | PtuFaultKind::Encoder) && e.axis > 1 {
                return bad(
                    format!("ptu_events[{i}].axis"),
                    "must be 0 (pan) or 1 (tilt)",
                );
            }
        }
        Ok(())
    }
}

/// One direction of one link: drops, corrupts and delays bytes.
#[derive(Debug, Clone)]
pub struct LinkInjector {
    cfg: LinkFaults,
    rng: ChaCha8Rng,
    delayed: VecDeque<(f64, u8)>,
    /// Bytes dropped so far (loss or disconnect).
    pub dropped: u64,
    /// Bytes corrupted so far.
    pub flipped: u64,
}

impl LinkInjector {
    /// An injector with the given faults and seed.
    pub fn new(cfg: LinkFaults, seed: u64) -> Self {
        LinkInjector {
            cfg,
            rng: ChaCha8Rng::seed_from_u64(seed),
            delayed: VecDeque::new(),
            dropped: 0,
            flipped: 0,
        }
    }

    /// The faults applied.
    pub fn faults(&self) -> &LinkFaults {
        &self.cfg
    }

    /// Replaces the faults (at run time, from the control handle).
    pub fn set_faults(&mut self, cfg: LinkFaults) {
        self.cfg = cfg;
    }

    /// Passes `bytes` entering the link at `t_s`; what leaves it now is appended to `out`
    /// (with latency, it leaves in a later [`LinkInjector::pass`] call).
    pub fn pass(&mut self, t_s: f64, bytes: &[u8], out: &mut Vec<u8>) {
        if self.cfg.is_clean() && self.delayed.is_empty() {
            out.extend_from_slice(bytes);
            return;
        }
        let cut = self.cfg.disconnected(t_s);
        let delay = self.cfg.latency_ms / 1000.0;
        let burst = self.cfg.burst_ms / 1000.0;
        let due = |t: f64| {
            let t = t + delay;
            if burst > 0.0 {
                (t / burst - 1e-9).ceil() * burst
            } else {
                t
            }
        };
        for &b in bytes {
            if cut || (self.cfg.loss_rate > 0.0 && self.rng.random_bool(self.cfg.loss_rate)) {
                self.dropped += 1;
                continue;
            }
            let mut b = b;
            if self.cfg.bit_flip_rate > 0.0 && self.rng.random_bool(self.cfg.bit_flip_rate) {
                b ^= 1 << self.rng.random_range(0..8);
                self.flipped += 1;
            }
            self.delayed.push_back((due(t_s), b));
        }
        while let Some(&(due, b)) = self.delayed.front() {
            if due > t_s + 1e-12 {
                break;
            }
            self.delayed.pop_front();
            if self.cfg.disconnected(t_s) {
                self.dropped += 1;
            } else {
                out.push(b);
            }
        }
    }
}

/// Calls `apply(fault(on))` for every window of `list` entered or left by `t_s`.
fn switch(
    list: &mut [(Window, bool)],
    t_s: f64,
    fault: fn(bool) -> DeviceFault,
    apply: &mut impl FnMut(DeviceFault),
) {
    for (w, on) in list.iter_mut() {
        let now = w.contains(t_s);
        if now != *on {
            *on = now;
            apply(fault(now));
        }
    }
}

/// Schedules the time-windowed device faults, switching them on transitions only (so faults
/// set by hand through the control handle are left alone in between).
#[derive(Debug, Clone, Default)]
pub struct DeviceFaultSchedule {
    rmld_silent: Vec<(Window, bool)>,
    depthcam_fault: Vec<(Window, bool)>,
    depthcam_silent: Vec<(Window, bool)>,
    ptu: Vec<(PtuEvent, bool)>,
}

/// What changed at a step, for the world to apply to its devices.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DeviceFault {
    /// RMLD silent on/off.
    RmldSilent(bool),
    /// Depth camera sensor fault on/off.
    DepthCamFault(bool),
    /// Depth camera silent on/off.
    DepthCamSilent(bool),
    /// PTU axis stall on/off.
    Stall(usize, bool),
    /// PTU encoder failure on/off.
    Encoder(usize, bool),
    /// E-stop pressed/released.
    Estop(bool),
    /// The PTU firmware resets.
    Reset,
}

impl DeviceFaultSchedule {
    /// The schedule of a configuration.
    pub fn new(cfg: &FaultConfig) -> Self {
        DeviceFaultSchedule {
            rmld_silent: cfg.rmld_silent.iter().map(|w| (*w, false)).collect(),
            depthcam_fault: cfg.depthcam_fault.iter().map(|w| (*w, false)).collect(),
            depthcam_silent: cfg.depthcam_silent.iter().map(|w| (*w, false)).collect(),
            ptu: cfg.ptu_events.iter().map(|e| (*e, false)).collect(),
        }
    }

    /// Whether there is nothing scheduled.
    pub fn is_empty(&self) -> bool {
        self.rmld_silent.is_empty()
            && self.depthcam_fault.is_empty()
            && self.depthcam_silent.is_empty()
            && self.ptu.is_empty()
    }

    /// Calls `apply` for every fault whose window was entered or left by time `t_s`.
    pub fn update(&mut self, t_s: f64, mut apply: impl FnMut(DeviceFault)) {
        switch(
            &mut self.rmld_silent,
            t_s,
            DeviceFault::RmldSilent,
            &mut apply,
        );
        switch(
            &mut self.depthcam_fault,
            t_s,
            DeviceFault::DepthCamFault,
            &mut apply,
        );
        switch(
            &mut self.depthcam_silent,
            t_s,
            DeviceFault::DepthCamSilent,
            &mut apply,
        );
        for (e, on) in &mut self.ptu {
            // A reset is an instant, not a window: once, when its time is reached.
            let now = match e.kind {
                PtuFaultKind::Reset => t_s >= e.from_s,
                _ => t_s >= e.from_s && t_s < e.to_s,
            };
            if now != *on {
                *on = now;
                apply(match e.kind {
                    PtuFaultKind::Stall => DeviceFault::Stall(e.axis, now),
                    PtuFaultKind::Encoder => DeviceFault::Encoder(e.axis, now),
                    PtuFaultKind::Estop => DeviceFault::Estop(now),
                    PtuFaultKind::Reset => DeviceFault::Reset,
                });
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_documented_example_and_json() {
        let text = "seed = 7\n[lrf]\nloss_rate = 0.001\nbit_flip_rate = 0.0005\nlatency_ms = 5.0\n\
                    disconnect = [{ from_s = 10.0, to_s = 12.0 }]\n[[rmld_silent]]\nfrom_s = 20.0\nto_s = 25.0\n\
                    [[ptu_events]]\nkind = \"stall\"\naxis = 0\nfrom_s = 30.0\nto_s = 31.0\n\
                    [[ptu_events]]\nkind = \"estop\"\nfrom_s = 40.0\n";
        let c = FaultConfig::from_toml_str(text, "f.toml").unwrap();
        assert_eq!(c.seed, Some(7));
        assert_eq!(c.ptu_events[1].to_s, f64::INFINITY);
        let j = FaultConfig::from_json_str(
            r#"{"rmld":{"loss_rate":0.5},"ptu_events":[{"kind":"encoder","axis":1,"from_s":1,"to_s":2}]}"#,
            "f.json",
        )
        .unwrap();
        assert_eq!(j.ptu_events[0].kind, PtuFaultKind::Encoder);
        assert!(FaultConfig::from_toml_str("[lrf]\nloss = 0.1\n", "f").is_err());
        let e = FaultConfig::from_toml_str("[lrf]\nloss_rate = 1.5\n", "f").unwrap_err();
        assert!(e.to_string().contains("lrf.loss_rate"), "{e}");
        let e = FaultConfig::from_toml_str(
            "[[ptu_events]]\nkind = \"stall\"\naxis = 2\nfrom_s = 1.0\n",
            "f",
        )
        .unwrap_err();
        assert!(e.to_string().contains("axis"), "{e}");
    }

    #[test]
    fn loss_flip_latency_disconnect() {
        let mut clean = LinkInjector::new(LinkFaults::default(), 1);
        let mut out = Vec::new();
        clean.pass(0.0, b"abc", &mut out);
        assert_eq!(out, b"abc");

        let data = vec![0x55u8; 100_000];
        let mut lossy = LinkInjector::new(
            LinkFaults {
                loss_rate: 0.1,
                bit_flip_rate: 0.01,
                ..Default::default()
            },
            2,
        );
        let mut out = Vec::new();
        lossy.pass(0.0, &data, &mut out);
        let lost = data.len() - out.len();
        assert!((9_000..11_000).contains(&lost), "{lost}");
        let flipped = out.iter().filter(|&&b| b != 0x55).count();
        assert!((700..1100).contains(&flipped), "{flipped}");
        assert!(out.iter().all(|b| (b ^ 0x55).count_ones() <= 1));

        let mut slow = LinkInjector::new(
            LinkFaults {
                latency_ms: 5.0,
                ..Default::default()
            },
            3,
        );
        let mut out = Vec::new();
        slow.pass(1.0, b"xy", &mut out);
        assert!(out.is_empty());
        slow.pass(1.004, b"", &mut out);
        assert!(out.is_empty());
        slow.pass(1.005, b"z", &mut out);
        assert_eq!(out, b"xy");

        let mut bursty = LinkInjector::new(
            LinkFaults {
                burst_ms: 16.0,
                ..Default::default()
            },
            5,
        );
        let mut out = Vec::new();
        bursty.pass(0.001, b"p", &mut out);
        bursty.pass(0.009, b"q", &mut out);
        bursty.pass(0.0155, b"", &mut out);
        assert!(out.is_empty());
        bursty.pass(0.016, b"r", &mut out);
        assert_eq!(out, b"pqr");

        let cut = LinkFaults {
            disconnect: vec![Window {
                from_s: 1.0,
                to_s: 2.0,
            }],
            ..Default::default()
        };
        let mut link = LinkInjector::new(cut, 4);
        let mut out = Vec::new();
        link.pass(0.5, b"a", &mut out);
        link.pass(1.5, b"b", &mut out);
        link.pass(2.0, b"c", &mut out);
        assert_eq!(out, b"ac");
        assert_eq!(link.dropped, 1);
    }

    #[test]
    fn schedule_fires_on_transitions() {
        let cfg = FaultConfig {
            rmld_silent: vec![Window {
                from_s: 1.0,
                to_s: 2.0,
            }],
            ptu_events: vec![PtuEvent {
                kind: PtuFaultKind::Stall,
                axis: 1,
                from_s: 1.5,
                to_s: f64::INFINITY,
            }],
            ..Default::default()
        };
        let mut s = DeviceFaultSchedule::new(&cfg);
        let mut seen = Vec::new();
        for t in [0.5, 1.0, 1.2, 1.5, 2.0, 3.0] {
            s.update(t, |f| seen.push((t, f)));
        }
        assert_eq!(
            seen,
            vec![
                (1.0, DeviceFault::RmldSilent(true)),
                (1.5, DeviceFault::Stall(1, true)),
                (2.0, DeviceFault::RmldSilent(false)),
            ]
        );
    }

    #[test]
    fn a_reset_fires_once_at_its_time() {
        let cfg = FaultConfig::from_toml_str(
            "[[ptu_events]]\nkind = \"reset\"\nfrom_s = 1.0\nto_s = 1.5\n",
            "f.toml",
        )
        .unwrap();
        let mut s = DeviceFaultSchedule::new(&cfg);
        let mut seen = Vec::new();
        for t in [0.5, 1.0, 1.2, 2.0, 3.0] {
            s.update(t, |f| seen.push((t, f)));
        }
        assert_eq!(seen, vec![(1.0, DeviceFault::Reset)]);
    }
}
