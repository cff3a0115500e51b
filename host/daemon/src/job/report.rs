//! The job's report: the gas image from every reading, the leaks it finds (announced as
//! `LeakFound`, placed in 3-D from the depth grid when there is one) and the products written
//! by [`crate::report`].

use apache_analysis::planning::{DepthGrid, GasImage, RiskPlan};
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
        let gas = blocking(move || GasImage::build(&readings, &window, &cfg, depth.as_ref()));
        let head = self.inner.cfg.head;
        let leaks: Vec<ReportLeak> = gas
            .leaks()
            .iter()
            .map(|l| ReportLeak {
                pan_deg: l.pan_deg,
                tilt_deg: l.tilt_deg,
                position_m: l.position_m.map(|p| head.to_world(p)),
                peak_ppm_m: l.peak_ppm_m,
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
            segments_done: self.segments_done,
            segments_total: self.segments_total,
            confirmed: confirm.map(|_| n_leaks > 0),
            peak_ppm_m: confirm.map(|_| peak),
            center_deg: confirm,
        };
        let errors = report::write_all(
            &self.inner.job_dir(self.id()),
            &report,
            &self.readings,
            &gas,
            rp,
        );
        for e in errors {
            tracing::warn!(error = %e, "report file not written");
        }
    }
}
