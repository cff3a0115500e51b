//! Adaptive refinement: a significant excess in a coarsely scanned (medium/low) region
//! triggers a local fine raster at the high-risk spacing, once per location. Significance is
//! statistical ([`super::detect::OnlineDetector`]): a weak excess of a few σ triggers, so a
//! plume that only grazes a coarse line is looked at closely; the fine raster's readings then
//! confirm it (a leak in the report) or clear it. The fine raster spans where the source can
//! be given the line it was seen on ([`Refiner::half_width_deg`]), so a medium line's excess
//! costs a smaller raster than a low line's.
//!
//! Only where needed: the part of that window the plan's high-risk lines already sample (they
//! fly the fine raster's own spacing and speed, before or after the trigger) or an earlier
//! fine raster sampled is cut off, so an excess beside a pipe refines only the strip the pipe's
//! lines do not reach, and a place an earlier refinement covers is not refined again.

use super::detect::OnlineDetector;
use super::{
    path, DepthGrid, LevelParams, PlannerConfig, PtuLimits, Reading, Risk, RiskPlan, Segment,
    Window,
};

/// Pure online refinement: feed readings, get the segments to insert now.
#[derive(Debug, Clone)]
pub struct Refiner {
    cfg: PlannerConfig,
    limits: PtuLimits,
    window: Window,
    detector: OnlineDetector,
    done: Vec<[f64; 2]>,
    /// The windows flown, for "once per place".
    flown: Vec<Window>,
    /// Lines sampled at the fine level's spacing and speed: the plan's high-risk sweeps and
    /// every fine raster's sweeps, `(from, to)` degrees.
    fine: Vec<([f64; 2], [f64; 2])>,
    /// The previous reading's pose, for the stretch of line the trigger integrated over.
    last: Option<([f64; 2], f64)>,
    /// The fine raster in flight, watched for the moment it has bounded its source.
    active: Option<Active>,
    /// Set when the fine raster in flight may stop: see [`Refiner::take_stop`].
    stop: bool,
    region_id: usize,
}

/// A fine raster being flown: its lines in flight order and what each has read.
#[derive(Debug, Clone)]
struct Active {
    lines: Vec<([f64; 2], [f64; 2])>,
    /// Distance between readings along its lines, degrees.
    step_deg: f64,
    /// Per line: a reading on it scored above the trigger's z.
    hot: Vec<bool>,
    /// Per line: a reading at its far end came (the line is flown).
    done: Vec<bool>,
}

impl Active {
    /// Notes a reading (`hot`: its own z passed the trigger's); true once the raster has
    /// bounded its source: its first line read background, a later one read the excess, and
    /// a whole line after the last hot one read background again, so the rest of the window
    /// lies beyond background on both sides.
    fn observe(&mut self, p: [f64; 2], hot: bool) -> bool {
        let near = self
            .lines
            .iter()
            .enumerate()
            .map(|(k, (a, b))| (k, dist_to_segment(p, *a, *b)))
            .filter(|&(_, d)| d <= 0.25)
            .min_by(|a, b| a.1.total_cmp(&b.1));
        let Some((k, _)) = near else {
            return false;
        };
        self.hot[k] |= hot;
        let to = self.lines[k].1;
        if (p[0] - to[0]).hypot(p[1] - to[1]) <= self.step_deg + 1e-6 {
            self.done[k] = true;
        }
        let Some(last_hot) = self.hot.iter().rposition(|&h| h) else {
            return false;
        };
        !self.hot[0]
            && self.done[0]
            && last_hot > 0
            && last_hot + 1 < self.lines.len()
            && self.done[last_hot + 1]
            && !self.hot[last_hot + 1]
            && self.done[..=last_hot + 1].iter().all(|&d| d)
    }
}

/// Sweeps of `segments` flown at the fine level (risk high, no coarser than `hi`).
fn fine_sweeps(segments: &[Segment], hi: Option<LevelParams>) -> Vec<([f64; 2], [f64; 2])> {
    let Some(hi) = hi else {
        return Vec::new();
    };
    let rate_ok = |v: f64| v <= hi.velocity_deg_s + 1e-9;
    segments
        .iter()
        .filter_map(|s| match *s {
            Segment::Sweep {
                from,
                to,
                velocity_deg_s,
                risk: Risk::High,
                ..
            } if rate_ok(velocity_deg_s) => Some((from, to)),
            _ => None,
        })
        .collect()
}

/// Distance from `p` to the segment `a`-`b` in pan/tilt degrees.
fn dist_to_segment(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let d = [b[0] - a[0], b[1] - a[1]];
    let len2 = d[0] * d[0] + d[1] * d[1];
    let f = if len2 > 0.0 {
        (((p[0] - a[0]) * d[0] + (p[1] - a[1]) * d[1]) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p[0] - a[0] - f * d[0]).hypot(p[1] - a[1] - f * d[1])
}

impl Refiner {
    /// A refiner for the window of `risk_plan` (its depth grid gives the background column
    /// `ambient × range`; pass `None` to use a running median of the readings instead).
    pub fn new(
        cfg: &PlannerConfig,
        risk_plan: &RiskPlan,
        depth: Option<&DepthGrid>,
        limits: &PtuLimits,
    ) -> Self {
        let m = &risk_plan.risk_map;
        let window = m.window();
        let mut rf = Self::for_window(cfg, &window, depth, limits, risk_plan.plan.regions.len());
        rf.fine = fine_sweeps(&risk_plan.plan.segments, cfg.level(Risk::High));
        rf
    }

    /// A refiner for an explicit window; refinement sweeps get region index `region_id`.
    pub fn for_window(
        cfg: &PlannerConfig,
        window: &Window,
        depth: Option<&DepthGrid>,
        limits: &PtuLimits,
        region_id: usize,
    ) -> Self {
        Refiner {
            cfg: cfg.clone(),
            limits: *limits,
            window: window.clipped_to(limits).unwrap_or(*window),
            detector: OnlineDetector::new(
                &cfg.detect,
                depth,
                cfg.beam_full_angle_deg,
                cfg.ambient_ppm,
                cfg.alarm_ppm_m,
            ),
            done: Vec::new(),
            flown: Vec::new(),
            fine: Vec::new(),
            last: None,
            active: None,
            stop: false,
            region_id,
        }
    }

    /// Ends the fine raster in flight early: the lines it will not fly no longer count as
    /// sampled (its window still counts as refined: an excess there is the same source's).
    fn stopped(&mut self) {
        let Some(a) = self.active.take() else {
            return;
        };
        self.stop = true;
        let start = self.fine.len().saturating_sub(a.lines.len());
        self.fine.truncate(start);
        self.fine.extend(
            a.lines
                .iter()
                .zip(&a.done)
                .filter(|(_, &d)| d)
                .map(|(l, _)| *l),
        );
    }

    /// Whether the fine raster in flight has bounded its source (its first line and a line
    /// past the excess read background, the lines between read the excess), so the rest of
    /// it need not be flown: the caller skips its remaining sweeps and flies the slew back.
    /// Reading it clears it.
    pub fn take_stop(&mut self) -> bool {
        std::mem::take(&mut self.stop)
    }

    /// Region index the refiner gives its fine rasters' sweeps.
    pub fn region(&self) -> usize {
        self.region_id
    }

    /// Locations already refined, `[pan, tilt]` degrees.
    pub fn refined(&self) -> &[[f64; 2]] {
        &self.done
    }

    /// Half-width of the fine raster around an excess seen on a line of level `risk`: where
    /// the source can be. Across the lines, the next line samples everything beyond half the
    /// spacing, so the source is within half a spacing plus a beam width (its tail reaches
    /// this line, its centre may be nearer the next); along the line, within half the
    /// distance the beam moves during one reading plus a beam width. Lines may run in either
    /// direction, so the larger of the two; capped by `refine_radius_deg`, at least one beam
    /// width. A medium line's excess (2° lines, 2° per reading) costs a 4° raster, a low
    /// line's (4°, 4°) the full 6°.
    pub fn half_width_deg(&self, risk: Risk) -> f64 {
        let cap = self.cfg.refine_radius_deg.max(0.0);
        let beam = self.cfg.beam_full_angle_deg.clamp(0.0, cap);
        let Some(l) = self.cfg.level(risk) else {
            return cap;
        };
        let rate = self.cfg.rmld_rate_hz.max(f64::MIN_POSITIVE);
        let across = l.spacing_deg / 2.0 + beam;
        let along = l.velocity_deg_s / rate / 2.0 + beam;
        across.max(along).clamp(beam, cap)
    }

    /// The part of `square` no fine line samples (the plan's high-risk sweeps, earlier fine
    /// rasters): the bounding box of the points of a half-spacing lattice over it farther
    /// than half a fine spacing from every fine line, grown by half a lattice step and kept
    /// inside `square`; `None` when fine lines sample all of it.
    fn uncovered(&self, square: &Window, hi: &LevelParams) -> Option<Window> {
        let step = (hi.spacing_deg / 2.0).max(0.05);
        let reach = hi.spacing_deg / 2.0 + 1e-6;
        let [p0, p1] = square.pan_deg;
        let [t0, t1] = square.tilt_deg;
        let np = ((p1 - p0) / step).ceil().clamp(0.0, 400.0) as usize;
        let nt = ((t1 - t0) / step).ceil().clamp(0.0, 400.0) as usize;
        let near: Vec<_> = self
            .fine
            .iter()
            .filter(|(a, b)| {
                let c = [(p0 + p1) / 2.0, (t0 + t1) / 2.0];
                let r = (p1 - p0).hypot(t1 - t0) / 2.0 + reach;
                dist_to_segment(c, *a, *b) <= r
            })
            .collect();
        let mut bbox: Option<[f64; 4]> = None;
        for i in 0..=nt {
            let t = (t0 + i as f64 * step).min(t1);
            for j in 0..=np {
                let p = (p0 + j as f64 * step).min(p1);
                if near
                    .iter()
                    .any(|(a, b)| dist_to_segment([p, t], *a, *b) <= reach)
                {
                    continue;
                }
                let b = bbox.get_or_insert([p, p, t, t]);
                *b = [b[0].min(p), b[1].max(p), b[2].min(t), b[3].max(t)];
            }
        }
        let h = step / 2.0;
        bbox.map(|b| Window {
            pan_deg: [(b[0] - h).max(p0), (b[1] + h).min(p1)],
            tilt_deg: [(b[2] - h).max(t0), (b[3] + h).min(t1)],
        })
    }

    /// Handles one reading taken while scanning a region of level `current_risk`; returns the
    /// fine raster to fly now (ending with a slew back to the reading's position so the
    /// interrupted sweep can resume), or nothing.
    pub fn on_reading(&mut self, r: &Reading, current_risk: Risk) -> Vec<Segment> {
        if !(r.pan_deg.is_finite() && r.tilt_deg.is_finite() && r.ppm_m.is_finite()) {
            return Vec::new();
        }
        let here = [r.pan_deg, r.tilt_deg];
        let prev = self.last.replace((here, r.time_s));
        let verdict = self.detector.observe(r);
        if current_risk == Risk::High {
            // A fine line (the raster in flight, or the plan's own): watch for the moment
            // the raster has bounded its source.
            let hot = verdict.score.z > self.cfg.detect.alarm_z();
            if let Some(a) = self.active.as_mut() {
                if a.observe(here, hot) {
                    self.stopped();
                }
            }
            return Vec::new();
        }
        if !verdict.alarm || !matches!(current_risk, Risk::Medium | Risk::Low) {
            return Vec::new();
        }
        if self.flown.iter().any(|w| w.contains(here, 1e-9)) {
            return Vec::new();
        }
        let Some(hi) = self.cfg.level(Risk::High) else {
            return Vec::new();
        };
        // The reading integrated the stretch from the previous pose to this one (the daemon
        // tags a reading at the end of its interval): centre the window there, so a source
        // that gave the excess as the beam entered the stretch is inside it too.
        let span = self.cfg.level(current_risk).map_or(0.0, |l| {
            l.velocity_deg_s / self.cfg.rmld_rate_hz.max(f64::MIN_POSITIVE)
        });
        let from = match prev {
            Some((p, t))
                if (r.time_s - t).abs() <= 0.5
                    && (p[0] - here[0]).hypot(p[1] - here[1]) <= span + 1e-6 =>
            {
                p
            }
            _ => here,
        };
        let center = [(from[0] + here[0]) / 2.0, (from[1] + here[1]) / 2.0];
        // The excess came from inside the footprint the beam swept. Where fine lines sample
        // all of it (a coarse line bridging over a pipe's region, say), they see the same
        // gas at the fine spacing, before or after this line: nothing to refine.
        let r_beam = self.cfg.beam_full_angle_deg.max(0.0) / 2.0;
        let footprint = Window {
            pan_deg: [from[0].min(here[0]) - r_beam, from[0].max(here[0]) + r_beam],
            tilt_deg: [from[1].min(here[1]) - r_beam, from[1].max(here[1]) + r_beam],
        };
        if self.uncovered(&footprint, &hi).is_none() {
            tracing::debug!(
                pan = here[0],
                tilt = here[1],
                "significant excess inside fine lines' coverage: no refinement"
            );
            return Vec::new();
        }
        let half = self.half_width_deg(current_risk);
        let square = Window {
            pan_deg: [
                (center[0] - half).max(self.window.pan_deg[0]),
                (center[0] + half).min(self.window.pan_deg[1]),
            ],
            tilt_deg: [
                (center[1] - half).max(self.window.tilt_deg[0]),
                (center[1] + half).min(self.window.tilt_deg[1]),
            ],
        };
        let Some(local) = self.uncovered(&square, &hi) else {
            tracing::debug!(
                pan = here[0],
                tilt = here[1],
                "significant excess where fine lines already sample: no refinement"
            );
            return Vec::new();
        };
        let Ok(plan) = path::plan_raster(&local, &hi, &self.limits) else {
            return Vec::new();
        };
        self.done.push(here);
        self.flown.push(local);
        let lines = fine_sweeps(&plan.segments, Some(hi));
        self.fine.extend(lines.iter().copied());
        let n = lines.len();
        self.active = Some(Active {
            lines,
            step_deg: hi.velocity_deg_s / self.cfg.rmld_rate_hz.max(f64::MIN_POSITIVE),
            hot: vec![false; n],
            done: vec![false; n],
        });
        self.stop = false;
        let mut segs: Vec<Segment> = plan
            .segments
            .into_iter()
            .map(|s| match s {
                Segment::Sweep {
                    from,
                    to,
                    velocity_deg_s,
                    ..
                } => Segment::Sweep {
                    from,
                    to,
                    velocity_deg_s,
                    risk: Risk::High,
                    region: self.region_id,
                },
                other => other,
            })
            .collect();
        segs.push(Segment::Slew {
            to: self.window.clamp(here),
        });
        tracing::info!(
            pan = here[0],
            tilt = here[1],
            ppm_m = r.ppm_m,
            z = verdict.score.z,
            neighbourhood_z = verdict.neighbourhood_z,
            "refining around a significant excess"
        );
        segs
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alarm_in_low_region_refines_once() {
        let cfg = PlannerConfig::default();
        let w = Window {
            pan_deg: [-20.0, 20.0],
            tilt_deg: [-10.0, 10.0],
        };
        let mut rf = Refiner::for_window(&cfg, &w, None, &PtuLimits::default(), 7);
        let quiet = Reading::at(0.0, 0.0, 0.0, 8.0);
        assert!(rf.on_reading(&quiet, Risk::Low).is_empty());
        let hot = Reading {
            ppm_m: 500.0,
            pan_deg: 5.0,
            ..quiet
        };
        assert!(
            rf.on_reading(&hot, Risk::High).is_empty(),
            "high is already fine"
        );
        let segs = rf.on_reading(&hot, Risk::Low);
        let sweeps: Vec<_> = segs
            .iter()
            .filter_map(|s| match s {
                Segment::Sweep { from, to, .. } => Some((*from, *to)),
                _ => None,
            })
            .collect();
        assert_eq!(sweeps.len(), 6, "6° square at 1° spacing");
        for (a, b) in sweeps {
            for p in [a, b] {
                assert!((p[0] - 5.0).abs() <= 3.0 + 1e-9 && p[1].abs() <= 3.0 + 1e-9);
            }
        }
        let again = Reading {
            pan_deg: 6.0,
            ..hot
        };
        assert!(
            rf.on_reading(&again, Risk::Low).is_empty(),
            "once per location"
        );
        assert_eq!(rf.refined().len(), 1);
    }

    #[test]
    fn the_fine_raster_covers_where_the_source_can_be() {
        let cfg = PlannerConfig::default();
        let w = Window {
            pan_deg: [-20.0, 20.0],
            tilt_deg: [-10.0, 10.0],
        };
        let rf = Refiner::for_window(&cfg, &w, None, &PtuLimits::default(), 0);
        // Low: 4° lines, 4° per reading: half of that plus a beam width, capped at 3°.
        assert!((rf.half_width_deg(Risk::Low) - 3.0).abs() < 1e-9);
        // Medium: 2° lines, 2° per reading: 1° + 1.05°.
        assert!((rf.half_width_deg(Risk::Medium) - 2.05).abs() < 1e-9);
        let mut rf = rf;
        let quiet = Reading::at(0.0, 0.0, 0.0, 8.0);
        assert!(rf.on_reading(&quiet, Risk::Medium).is_empty());
        let hot = Reading {
            ppm_m: 500.0,
            pan_deg: 5.0,
            ..quiet
        };
        let segs = rf.on_reading(&hot, Risk::Medium);
        let sweeps: Vec<_> = segs
            .iter()
            .filter_map(|s| match s {
                Segment::Sweep { from, to, .. } => Some((*from, *to)),
                _ => None,
            })
            .collect();
        assert!(!sweeps.is_empty());
        for (a, b) in &sweeps {
            for p in [a, b] {
                assert!((p[0] - 5.0).abs() <= 2.05 + 1e-9 && p[1].abs() <= 2.05 + 1e-9);
            }
        }
        // Smaller than the low level's 6° square.
        assert!(sweeps.len() < 6, "{sweeps:?}");
    }

    #[test]
    fn a_weak_but_significant_excess_on_a_coarse_line_refines() {
        // Background 1.9 ppm × 4.2 m ≈ 8 ppm·m, σ ≈ 2.2: 17.8 ppm·m is ~4.5 σ, far below the
        // old fixed 50 ppm·m.
        let cfg = PlannerConfig::default();
        let w = Window {
            pan_deg: [-20.0, 20.0],
            tilt_deg: [-10.0, 10.0],
        };
        let mut depth = DepthGrid::for_window(&w, 1.0);
        depth.ranges_m.iter_mut().for_each(|r| *r = Some(4.2));
        let mut rf = Refiner::for_window(&cfg, &w, Some(&depth), &PtuLimits::default(), 0);
        let wiggle = [0.3, -0.8, 1.1, -0.2, 0.6, -1.4, 0.1, 0.9, -0.5, 0.4];
        for (k, dz) in (0..10).zip(wiggle) {
            let quiet = Reading::at(
                k as f64 * 0.1,
                -20.0 + 4.0 * k as f64,
                2.0,
                1.9 * 4.2 + 2.2 * dz,
            );
            assert!(rf.on_reading(&quiet, Risk::Low).is_empty(), "{quiet:?}");
        }
        let weak = Reading::at(2.0, 18.0, 2.0, 17.8);
        assert!(!rf.on_reading(&weak, Risk::Low).is_empty());
        assert_eq!(rf.refined(), &[[18.0, 2.0]]);
    }

    fn sweeps_of(segs: &[Segment]) -> Vec<([f64; 2], [f64; 2])> {
        segs.iter()
            .filter_map(|s| match s {
                Segment::Sweep { from, to, .. } => Some((*from, *to)),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn fine_lines_of_the_plan_are_not_flown_again() {
        let cfg = PlannerConfig::default();
        let w = Window {
            pan_deg: [-20.0, 20.0],
            tilt_deg: [-10.0, 10.0],
        };
        let mut rf = Refiner::for_window(&cfg, &w, None, &PtuLimits::default(), 0);
        // A high-risk band (a pipe's region) at tilt 0..=5, 1° lines over pan -20..20.
        rf.fine = (0..=5)
            .map(|k| ([-20.0, k as f64], [20.0, k as f64]))
            .collect();
        // A gas-free reading first (far in time): without depth, the background is the
        // readings' median.
        let quiet = Reading::at(-10.0, -15.0, 0.0, 8.0);
        assert!(rf.on_reading(&quiet, Risk::Low).is_empty());
        let hot = Reading::at(0.0, 5.0, 0.0, 500.0);
        let segs = rf.on_reading(&hot, Risk::Low);
        let sweeps = sweeps_of(&segs);
        assert!(!sweeps.is_empty());
        // Only the strip below the band is flown: nothing above tilt 0 - half a spacing.
        for (a, b) in &sweeps {
            for p in [a, b] {
                assert!(p[1] <= -0.5 + 1e-9 && p[1] >= -3.0 - 1e-9, "{sweeps:?}");
            }
        }
        assert!(sweeps.len() < 6, "{sweeps:?}");
        // A low line bridging over the band: its excess in the band's middle flies nothing
        // (the band's lines sample all of the footprint), one past the band's edge does.
        let mut rf3 = Refiner::for_window(&cfg, &w, None, &PtuLimits::default(), 0);
        rf3.fine = rf.fine[..6].to_vec();
        assert!(rf3.on_reading(&quiet, Risk::Low).is_empty());
        assert!(rf3
            .on_reading(&Reading::at(10.0, 5.0, 2.5, 500.0), Risk::Low)
            .is_empty());
        assert!(rf3.refined().is_empty());
        assert!(!rf3
            .on_reading(&Reading::at(20.0, 5.0, 5.5, 500.0), Risk::Low)
            .is_empty());
        // An excess inside the band (already sampled at 1°) flies nothing.
        let mut rf2 = Refiner::for_window(&cfg, &w, None, &PtuLimits::default(), 0);
        rf2.fine = (-10..=10)
            .map(|k| ([-20.0, k as f64], [20.0, k as f64]))
            .collect();
        assert!(rf2.on_reading(&quiet, Risk::Low).is_empty());
        assert!(rf2.on_reading(&hot, Risk::Low).is_empty());
        assert!(rf2.refined().is_empty());
    }

    #[test]
    fn a_place_an_earlier_refinement_covers_is_not_flown_twice() {
        let cfg = PlannerConfig::default();
        let w = Window {
            pan_deg: [-20.0, 20.0],
            tilt_deg: [-10.0, 10.0],
        };
        let mut rf = Refiner::for_window(&cfg, &w, None, &PtuLimits::default(), 0);
        let quiet = Reading::at(-10.0, -15.0, 0.0, 8.0);
        assert!(rf.on_reading(&quiet, Risk::Low).is_empty());
        let first = Reading::at(0.0, 0.0, 0.0, 500.0);
        assert!(!rf.on_reading(&first, Risk::Low).is_empty());
        // The next low line, 4° up, excess above the first: only the part the first raster
        // did not sample is flown.
        let second = Reading::at(5.0, 0.0, 4.0, 500.0);
        let sweeps = sweeps_of(&rf.on_reading(&second, Risk::Low));
        assert!(!sweeps.is_empty());
        for (a, b) in &sweeps {
            for p in [a, b] {
                assert!(p[1] >= 3.5 - 1e-9, "{sweeps:?}");
            }
        }
        assert_eq!(rf.refined().len(), 2);
    }

    #[test]
    fn the_window_is_centred_on_the_stretch_the_reading_swept() {
        let cfg = PlannerConfig::default();
        let w = Window {
            pan_deg: [-20.0, 20.0],
            tilt_deg: [-10.0, 10.0],
        };
        let mut rf = Refiner::for_window(&cfg, &w, None, &PtuLimits::default(), 0);
        assert!(rf
            .on_reading(&Reading::at(0.0, 0.0, 0.0, 8.0), Risk::Low)
            .is_empty());
        // 4° further along the line, 0.1 s later: it integrated pan 0..4.
        let sweeps = sweeps_of(&rf.on_reading(&Reading::at(0.1, 4.0, 0.0, 500.0), Risk::Low));
        let lo = sweeps
            .iter()
            .flat_map(|(a, b)| [a[0], b[0]])
            .fold(f64::INFINITY, f64::min);
        let hi = sweeps
            .iter()
            .flat_map(|(a, b)| [a[0], b[0]])
            .fold(f64::NEG_INFINITY, f64::max);
        assert!(
            (lo + 1.0).abs() < 1e-6 && (hi - 5.0).abs() < 1e-6,
            "{lo} {hi}"
        );
    }

    #[test]
    fn a_fine_raster_stops_once_it_has_bounded_its_source() {
        let cfg = PlannerConfig::default();
        let w = Window {
            pan_deg: [-20.0, 20.0],
            tilt_deg: [-10.0, 10.0],
        };
        let mut depth = DepthGrid::for_window(&w, 1.0);
        depth.ranges_m.iter_mut().for_each(|r| *r = Some(4.0));
        let mut rf = Refiner::for_window(&cfg, &w, Some(&depth), &PtuLimits::default(), 0);
        let bg = 1.9 * 4.0;
        let mut t = 0.0;
        for k in 0..10 {
            let quiet = Reading::at(t, -20.0 + 4.0 * k as f64, 0.0, bg);
            t += 0.1;
            assert!(rf.on_reading(&quiet, Risk::Low).is_empty());
        }
        let lines = sweeps_of(&rf.on_reading(&Reading::at(t, 20.0, 0.0, 300.0), Risk::Low));
        assert!(lines.len() >= 5, "{lines:?}");
        // A source 1.2° into the raster from its first line: its first line reads
        // background, the next two the gas, the fourth background again.
        let first = lines[0].0;
        let across = |p: [f64; 2]| {
            let (a, b) = lines[0];
            let d = [b[0] - a[0], b[1] - a[1]];
            let n = d[0].hypot(d[1]);
            ((p[0] - first[0]) * -d[1] + (p[1] - first[1]) * d[0]).abs() / n
        };
        let mut stopped_at = None;
        'fly: for (k, (a, b)) in lines.iter().enumerate() {
            t += 1.0;
            let n = (b[0] - a[0]).hypot(b[1] - a[1]).ceil() as usize;
            for j in 1..=n {
                let f = j as f64 / n as f64;
                let p = [a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])];
                let gas = if (across(p) - 1.5).abs() < 0.9 && j == n / 2 {
                    200.0
                } else {
                    0.0
                };
                t += 0.1;
                assert!(rf
                    .on_reading(&Reading::at(t, p[0], p[1], bg + gas), Risk::High)
                    .is_empty());
                if rf.take_stop() {
                    stopped_at = Some((k, j == n));
                    break 'fly;
                }
            }
        }
        // At the end of the fourth line (its last reading, or the one before, within a
        // reading's travel of its end).
        assert_eq!(stopped_at.map(|s| s.0), Some(3), "{stopped_at:?}");
        assert!(!rf.take_stop(), "reading it clears it");
        // A raster whose first line reads the gas has not bounded it on that side.
        let mut rf2 = Refiner::for_window(&cfg, &w, Some(&depth), &PtuLimits::default(), 0);
        let lines = sweeps_of(&rf2.on_reading(&Reading::at(0.0, 0.0, 0.0, 300.0), Risk::Low));
        assert!(!lines.is_empty());
        for (k, (a, b)) in lines.iter().enumerate() {
            let gas = if k == 0 { 200.0 } else { 0.0 };
            for p in [*a, *b] {
                let _ = rf2.on_reading(
                    &Reading::at(1.0 + k as f64, p[0], p[1], bg + gas),
                    Risk::High,
                );
                assert!(!rf2.take_stop());
            }
        }
    }
}
