//! Job products in `<data_dir>/jobs/<job_id>/`: report.json, readings.jsonl, gas.png and, for
//! risk jobs, risk.png, cloud.ply and plan.json.

use std::io::Write;
use std::path::Path;

use serde::Serialize;

use crate::planning::{GasImage, Reading, RegionSummary, RiskPlan, Window};

/// One leak in report.json (world-frame position).
#[derive(Debug, Clone, Serialize)]
pub(crate) struct ReportLeak {
    pub pan_deg: f64,
    pub tilt_deg: f64,
    pub position_m: Option<[f64; 3]>,
    pub peak_ppm_m: f64,
}

/// One region in report.json.
#[derive(Debug, Clone, Serialize)]
pub(crate) struct ReportRegion {
    pub risk: &'static str,
    pub spacing_deg: f64,
    pub velocity_deg_s: f64,
    pub area_deg2: f64,
    pub cells: usize,
}

impl From<&RegionSummary> for ReportRegion {
    fn from(r: &RegionSummary) -> Self {
        Self {
            risk: r.risk.name(),
            spacing_deg: r.spacing_deg,
            velocity_deg_s: r.velocity_deg_s,
            area_deg2: r.area_deg2,
            cells: r.cells,
        }
    }
}

/// The window in report.json.
#[derive(Debug, Clone, Serialize)]
pub(crate) struct ReportWindow {
    pub pan_deg: [f64; 2],
    pub tilt_deg: [f64; 2],
}

/// report.json (keys fixed by the daemon/demo contract; extra keys are free).
#[derive(Debug, Clone, Serialize)]
pub(crate) struct Report {
    pub job_id: u32,
    pub strategy: &'static str,
    pub state: String,
    pub scan_time_s: f64,
    pub depth_scan_time_s: f64,
    pub planned_time_s: f64,
    pub samples: usize,
    pub leaks: Vec<ReportLeak>,
    pub regions: Vec<ReportRegion>,
    pub window: ReportWindow,
    pub faults: Vec<String>,
    /// Segments flown / planned.
    pub segments_done: usize,
    /// Segments in the (refined) plan.
    pub segments_total: usize,
    /// Confirm jobs: whether a leak was confirmed.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub confirmed: Option<bool>,
    /// Confirm jobs: the highest excess column seen, ppm·m.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub peak_ppm_m: Option<f64>,
    /// Confirm jobs: the centre asked for.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub center_deg: Option<[f64; 2]>,
}

impl Report {
    pub fn window(w: &Window) -> ReportWindow {
        ReportWindow {
            pan_deg: w.pan_deg,
            tilt_deg: w.tilt_deg,
        }
    }
}

#[derive(Serialize)]
struct ReadingLine {
    index: usize,
    time_s: f64,
    pan_deg: f64,
    tilt_deg: f64,
    ppm_m: f64,
}

/// Writes `bytes` to `path` atomically (temp file + rename), so a crash never leaves a torn
/// report behind.
fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let tmp = path.with_extension("tmp");
    {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
    }
    std::fs::rename(tmp, path)
}

/// Writes every product; errors are collected as fault strings (a missing picture must not
/// lose the report).
pub(crate) fn write_all(
    dir: &Path,
    report: &Report,
    readings: &[Reading],
    gas: &GasImage,
    risk: Option<&RiskPlan>,
) -> Vec<String> {
    let mut errors = Vec::new();
    let mut lines = Vec::with_capacity(readings.len() * 80);
    for (index, r) in readings.iter().enumerate() {
        let l = ReadingLine {
            index,
            time_s: r.time_s,
            pan_deg: r.pan_deg,
            tilt_deg: r.tilt_deg,
            ppm_m: r.ppm_m,
        };
        if serde_json::to_writer(&mut lines, &l).is_ok() {
            lines.push(b'\n');
        }
    }
    if let Err(e) = write_atomic(&dir.join("readings.jsonl"), &lines) {
        errors.push(format!("readings.jsonl: {e}"));
    }
    if let Err(e) = crate::planning::render::write_gas_image_png(&dir.join("gas.png"), gas) {
        errors.push(format!("gas.png: {e}"));
    }
    if let Some(rp) = risk {
        if let Err(e) = crate::planning::render::write_risk_map_png(&dir.join("risk.png"), rp) {
            errors.push(format!("risk.png: {e}"));
        }
        if let Err(e) = crate::planning::ply::write_labelled_ply(&dir.join("cloud.ply"), rp) {
            errors.push(format!("cloud.ply: {e}"));
        }
        match serde_json::to_vec_pretty(&rp.plan) {
            Ok(b) => {
                if let Err(e) = write_atomic(&dir.join("plan.json"), &b) {
                    errors.push(format!("plan.json: {e}"));
                }
            }
            Err(e) => errors.push(format!("plan.json: {e}")),
        }
    }
    let mut report = report.clone();
    report.faults.extend(errors.iter().cloned());
    match serde_json::to_vec_pretty(&report) {
        Ok(b) => {
            if let Err(e) = write_atomic(&dir.join("report.json"), &b) {
                errors.push(format!("report.json: {e}"));
            }
        }
        Err(e) => errors.push(format!("report.json: {e}")),
    }
    errors
}
