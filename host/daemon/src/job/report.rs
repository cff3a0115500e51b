//! The job's report: the gas image from every reading, the leaks it finds (announced as
//! `LeakFound`, placed in 3-D from the depth grid when there is one) and the products written
//! by [`crate::report`].

use apache_analysis::planning::{DepthGrid, RiskPlan};
use apache_protocol::planner::Event;
use apache_protocol::ptu::PanTilt;
use apache_protocol::units::{m_to_mm, ppm_m_to_wire};

use super::{blocking, Job};
use crate::journal::JobKind;
use crate::record::Item;
use crate::report::{self, ReportInputs};

impl Job {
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
            head: self.inner.cfg.head,
        };
        // What the replay needs, recorded before the report is built from the same values.
        if let Some(rec) = self.recorder.as_ref() {
            rec.send_final(Item::Depth(depth.clone()));
            rec.send_final(Item::Outcome(Box::new(inputs.clone())));
        }
        let readings = self.readings.clone();
        let (gas, report) = blocking(move || report::build(&inputs, &readings, depth.as_ref()));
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
        let errors = report::write_all(
            &self.inner.job_dir(self.id()),
            &report,
            &self.readings,
            &self.inner.cfg.head,
            &gas,
            rp,
        );
        for e in errors {
            tracing::warn!(error = %e, "report file not written");
        }
    }
}
