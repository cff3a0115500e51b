//! The job's report: the gas image from every reading, the leaks it finds (announced as
//! `LeakFound`, placed in 3-D from the depth grid when there is one, marked when a refinement
//! found them), the coverage of the plan flown, and the products written by
//! [`crate::report`] (plus the coverage picture).

use apache_analysis::planning::{
    self, coverage, DepthGrid, GasImage, LevelParams, Plan, Risk, RiskPlan,
};
use apache_client::report::{ReportCoverage, ReportRefinement};
use apache_protocol::planner::Event;
use apache_protocol::ptu::PanTilt;
use apache_protocol::units::{m_to_mm, ppm_m_to_wire};

use super::{blocking, Job};
use crate::journal::JobKind;
use crate::report::{self, Report, ReportLeak};

impl Job {
    pub(super) async fn report(&mut self, rp: Option<&RiskPlan>, state: &str) {
        let depth = self
            .grid
            .clone()
            .or_else(|| self.beam_depth.clone())
            .or_else(|| {
                rp.map(|_| DepthGrid::for_window(&self.spec.window, self.spec.depth_step_deg))
            });
        let cfg = self.spec.planner.clone();
        let window = self.spec.window;
        let readings = self.readings.clone();
        let depth_for_coverage = depth.clone();
        let gas = blocking(move || GasImage::build(&readings, &window, &cfg, depth.as_ref()));
        let head = self.inner.cfg.head;
        let refined: Vec<[f64; 2]> = self
            .refiner
            .as_ref()
            .map(|r| r.refined().to_vec())
            .unwrap_or_default();
        // A fine raster covers ±refine_radius around its centre; a leak inside it (with a
        // beam width of slack) was found or confirmed by it.
        let reach = self.spec.planner.refine_radius_deg.max(0.0)
            + self.spec.planner.beam_full_angle_deg.max(0.0);
        let inside = |l: &planning::Leak, c: &[f64; 2]| {
            (l.pan_deg - c[0]).abs() <= reach && (l.tilt_deg - c[1]).abs() <= reach
        };
        let leaks: Vec<ReportLeak> = gas
            .leaks()
            .iter()
            .map(|l| ReportLeak {
                pan_deg: l.pan_deg,
                tilt_deg: l.tilt_deg,
                position_m: l.position_m.map(|p| head.to_world(p)),
                peak_ppm_m: l.peak_ppm_m,
                integrated_ppm_m_deg2: l.integrated_ppm_m_deg2,
                significance_sigma: l.significance_sigma,
                readings: l.readings,
                uncertainty_deg: l.uncertainty_deg,
                range_m: l.range_m,
                position_sigma_m: l.position_sigma_m,
                ambiguous: l.ambiguous,
                from_refinement: refined.iter().any(|c| inside(l, c)),
            })
            .collect();
        let refinements: Vec<ReportRefinement> = refined
            .iter()
            .map(|c| ReportRefinement {
                center_deg: *c,
                confirmed: gas.leaks().iter().any(|l| inside(l, c)),
            })
            .collect();
        let flown = self.flown_plan(rp);
        let coverage: Vec<ReportCoverage> = flown
            .as_ref()
            .map(|p| coverage::coverage(p, depth_for_coverage.as_ref(), &self.spec.planner))
            .unwrap_or_default()
            .into_iter()
            .map(|c| ReportCoverage {
                region: c.region,
                risk: c.risk,
                spacing_deg: c.spacing_deg,
                sample_step_deg: c.sample_step_deg,
                beam_deg: c.beam_deg,
                gap_across_deg: c.gap_across_deg,
                gap_along_deg: c.gap_along_deg,
                min_plume_deg: c.min_plume_deg,
                range_m: c.range_m,
                min_plume_m: c.min_plume_m,
            })
            .collect();
        for l in &leaks {
            let (Ok(pose), Ok(peak_ppm_m_x10)) = (
                PanTilt::from_deg(l.pan_deg, l.tilt_deg),
                ppm_m_to_wire(l.peak_ppm_m),
            ) else {
                tracing::warn!("leak has no wire form; event skipped (it stays in the report)");
                continue;
            };
            // A position beyond ±2147 km (a ray nearly parallel to a surface) is left out.
            let position_mm = l.position_m.and_then(|p| {
                Some([
                    m_to_mm(p[0]).ok()?,
                    m_to_mm(p[1]).ok()?,
                    m_to_mm(p[2]).ok()?,
                ])
            });
            self.inner.event(Event::LeakFound {
                job_id: self.id(),
                pose,
                peak_ppm_m_x10,
                position_mm,
            });
        }
        let n_leaks = leaks.len() as u16;
        self.inner.update_job(self.id(), |j| j.leaks = n_leaks);
        let confirm = match self.spec.kind {
            JobKind::Confirm { center } => Some(center),
            _ => None,
        };
        let peak = leaks
            .iter()
            .map(|l| l.peak_ppm_m)
            .fold(gas.max_excess(), f64::max);
        let report = Report {
            job_id: self.id(),
            strategy: self.spec.kind.strategy().to_owned(),
            state: state.to_string(),
            scan_time_s: self.scan_time(),
            depth_scan_time_s: self.depth_time_s,
            depth: self.depth_parts.as_ref().map(|d| report::ReportDepth {
                source: d.source.clone(),
                camera_time_s: d.camera_time_s,
                lrf_time_s: d.lrf_time_s,
                poses: d.poses,
                frames: d.frames,
                camera_cells: d.camera_cells,
                lrf_rows: d.lrf_rows,
                lrf_cells: d.lrf_cells,
                gap_cells: d.gap_cells,
            }),
            planned_time_s: self.planned_time_s,
            samples: self.readings.len(),
            regions: rp
                .map(|rp| rp.plan.regions.iter().map(report::region).collect())
                .unwrap_or_default(),
            leaks,
            window: report::window(&self.spec.window),
            faults: self.faults.clone(),
            coverage,
            refinements,
            segments_done: self.segments_done,
            segments_total: self.segments_total,
            confirmed: confirm.map(|_| n_leaks > 0),
            peak_ppm_m: confirm.map(|_| peak),
            center_deg: confirm,
        };
        let dir = self.inner.job_dir(self.id());
        let mut errors = report::write_all(&dir, &report, &self.readings, &gas, rp);
        if let Some(plan) = &flown {
            let (w, cfg) = (self.spec.window, self.spec.planner.clone());
            let path = dir.join("coverage.png");
            if let Err(e) = blocking(move || coverage::write_coverage_png(&path, plan, &w, &cfg)) {
                errors.push(format!("coverage.png: {e}"));
            }
        }
        for e in errors {
            tracing::warn!(error = %e, "report file not written");
        }
    }

    /// The plan the job flew, before refinements (a raster or confirm job's plan is cheap to
    /// make again); `None` when it cannot be made.
    fn flown_plan(&self, rp: Option<&RiskPlan>) -> Option<Plan> {
        if let Some(rp) = rp {
            return Some(rp.plan.clone());
        }
        let p = match self.spec.kind {
            JobKind::Raster {
                spacing_deg,
                velocity_deg_s,
            } => LevelParams {
                spacing_deg,
                velocity_deg_s,
            },
            JobKind::Confirm { .. } => self.spec.planner.level(Risk::High)?,
            JobKind::Risk { .. } => return None,
        };
        planning::plan_raster(&self.spec.window, &p, self.motion.limits()).ok()
    }
}
