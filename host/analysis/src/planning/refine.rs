//! Adaptive refinement: a significant excess in a coarsely scanned (medium/low) region
//! triggers a local fine raster at the high-risk spacing, once per location. Significance is
//! statistical ([`super::detect::OnlineDetector`]): a weak excess of a few σ triggers, so a
//! plume that only grazes a coarse line is looked at closely; the fine raster's readings then
//! confirm it (a leak in the report) or clear it. The fine raster spans where the source can
//! be given the line it was seen on ([`Refiner::half_width_deg`]), so a medium line's excess
//! costs a smaller raster than a low line's.

use super::detect::OnlineDetector;
use super::{path, DepthGrid, PlannerConfig, PtuLimits, Reading, Risk, RiskPlan, Segment, Window};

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
    region_id: usize,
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
        Self::for_window(cfg, &window, depth, limits, risk_plan.plan.regions.len())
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
            region_id,
        }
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

    /// Handles one reading taken while scanning a region of level `current_risk`; returns the
    /// fine raster to fly now (ending with a slew back to the reading's position so the
    /// interrupted sweep can resume), or nothing.
    pub fn on_reading(&mut self, r: &Reading, current_risk: Risk) -> Vec<Segment> {
        if !(r.pan_deg.is_finite() && r.tilt_deg.is_finite() && r.ppm_m.is_finite()) {
            return Vec::new();
        }
        let verdict = self.detector.observe(r);
        if !verdict.alarm || !matches!(current_risk, Risk::Medium | Risk::Low) {
            return Vec::new();
        }
        let here = [r.pan_deg, r.tilt_deg];
        if self.flown.iter().any(|w| w.contains(here, 1e-9)) {
            return Vec::new();
        }
        let Some(hi) = self.cfg.level(Risk::High) else {
            return Vec::new();
        };
        let half = self.half_width_deg(current_risk);
        let local = Window {
            pan_deg: [
                (here[0] - half).max(self.window.pan_deg[0]),
                (here[0] + half).min(self.window.pan_deg[1]),
            ],
            tilt_deg: [
                (here[1] - half).max(self.window.tilt_deg[0]),
                (here[1] + half).min(self.window.tilt_deg[1]),
            ],
        };
        let Ok(plan) = path::plan_raster(&local, &hi, &self.limits) else {
            return Vec::new();
        };
        self.done.push(here);
        self.flown.push(local);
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
}
