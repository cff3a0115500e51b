//! The job's report: the gas image from every reading, the leaks it finds (announced as
//! `LeakFound`, placed in 3-D from the depth grid when there is one, marked when a refinement
//! found them), the coverage of the plan flown, and the products written by
//! [`crate::report`] (plus the coverage picture).

use apache_analysis::planning::{self, coverage, DepthGrid, LevelParams, Plan, Risk, RiskPlan};
use apache_client::report::ReportCoverage;
use apache_protocol::planner::Event;
use apache_protocol::ptu::PanTilt;
use apache_protocol::units::{m_to_mm, ppm_m_to_wire};

use super::{blocking, Job};
use crate::journal::JobKind;
use crate::record::Item;
use crate::report::{self, ReportInputs};

impl Job {
    /// Where the head stood for this job (the configuration's `[head]` for a job journaled
    /// by an older daemon).
    fn head(&self) -> crate::config::HeadGeometry {
        self.spec.head.unwrap_or(self.inner.cfg.head)
    }

    pub(super) async fn report(&mut self, rp: Option<&RiskPlan>, state: &str) {
        let depth = self
            .grid
            .clone()
            .or_else(|| self.beam_depth.clone())
            .or_else(|| {
                rp.map(|_| DepthGrid::for_window(&self.spec.window, self.spec.depth_step_deg))
            });
        if self.grid.is_none() {
            // A raster or confirm job's cloud is the LRF's ranges along its gas scan.
            if let Some(g) = self.beam_depth.as_ref() {
                self.record(Item::Cloud {
                    grid: Box::new(g.clone()),
                    risk: None,
                });
            }
        }
        let flown = self.flown_plan(rp);
        let coverage: Vec<ReportCoverage> = flown
            .as_ref()
            .map(|p| coverage::coverage(p, depth.as_ref(), &self.spec.planner))
            .unwrap_or_default()
            .into_iter()
            .map(report::coverage)
            .collect();
        let mut faults = self.faults.clone();
        if let Some(n) = self
            .recorder
            .as_ref()
            .map(|r| r.dropped())
            .filter(|&n| n > 0)
        {
            faults.push(format!(
                "recording: {n} message(s) dropped (the writer fell behind)"
            ));
        }
        let inputs = ReportInputs {
            job_id: self.id(),
            strategy: self.spec.kind.strategy().to_owned(),
            state: state.to_string(),
            scan_time_s: self.scan_time(),
            depth_scan_time_s: self.depth_time_s,
            planned_time_s: self.planned_time_s,
            regions: rp
                .map(|rp| rp.plan.regions.iter().map(report::region).collect())
                .unwrap_or_default(),
            faults,
            segments_done: self.segments_done,
            segments_total: self.segments_total,
            confirm_center_deg: match self.spec.kind {
                JobKind::Confirm { center } => Some(center),
                _ => None,
            },
            window: self.spec.window,
            planner: self.spec.planner.clone(),
            head: self.head(),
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
            refined_deg: self
                .refiner
                .as_ref()
                .map(|r| r.refined().to_vec())
                .unwrap_or_default(),
            coverage,
            fallback: self.fallback.clone(),
            triangulation: None,
        };
        let readings = self.readings.clone();
        let recorded_depth = depth.clone();
        let (mut inputs, gas, mut report) = blocking(move || {
            let (gas, report) = report::build(&inputs, &readings, depth.as_ref());
            (inputs, gas, report)
        });
        let tri = self.inner.cfg.triangulation;
        if tri.enabled && !report.leaks.is_empty() {
            // The other jobs' views are read once, here, and recorded with the inputs: a
            // replay triangulates with the same ones without the data directory.
            let (jobs, id, head) = (self.inner.cfg.data_dir.join("jobs"), self.id(), self.head());
            let mut views = blocking(move || report::earlier_views(&jobs, id));
            views.retain(|v| report::baseline_m(&v.head, &head) >= tri.min_baseline_m);
            inputs.triangulation = Some(report::TriangulationInputs { config: tri, views });
            report.triangulated = report::triangulated_with(&inputs, &report);
        }
        // What the replay needs: the report above is built from exactly these values.
        if let Some(rec) = self.recorder.as_ref() {
            rec.send_final(Item::Depth(recorded_depth));
            rec.send_final(Item::Outcome(Box::new(inputs)));
        }
        for l in &report.leaks {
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
        if let Some(rec) = self.recorder.as_ref() {
            rec.send_final(Item::Leaks {
                leaks: gas.leaks().to_vec(),
                image: Box::new(gas.clone()),
            });
        }
        let n_leaks = report.leaks.len() as u16;
        self.inner.update_job(self.id(), |j| j.leaks = n_leaks);
        let dir = self.inner.job_dir(self.id());
        let mut errors = report::write_all(&dir, &report, &self.readings, &self.head(), &gas, rp);
        if let Some(plan) = flown {
            let (w, cfg) = (self.spec.window, self.spec.planner.clone());
            let path = dir.join("coverage.png");
            if let Err(e) = blocking(move || coverage::write_coverage_png(&path, &plan, &w, &cfg)) {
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
