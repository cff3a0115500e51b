//! Job products in `<data_dir>/jobs/<job_id>/`: report.json, readings.jsonl, gas.png and, for
//! risk jobs, risk.png, cloud.ply and plan.json.

use std::io::Write;
use std::path::Path;

use serde::Serialize;

use apache_analysis::planning::{GasImage, Reading, RegionSummary, RiskPlan, Window};

pub(crate) use apache_client::report::{Report, ReportLeak, ReportRegion, ReportWindow};

/// The report's view of a planned region.
pub(crate) fn region(r: &RegionSummary) -> ReportRegion {
    ReportRegion {
        risk: r.risk.name().to_owned(),
        spacing_deg: r.spacing_deg,
        velocity_deg_s: r.velocity_deg_s,
        area_deg2: r.area_deg2,
        cells: r.cells,
    }
}

/// The report's view of a window.
pub(crate) fn window(w: &Window) -> ReportWindow {
    ReportWindow {
        pan_deg: w.pan_deg,
        tilt_deg: w.tilt_deg,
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
    if let Err(e) =
        apache_analysis::planning::render::write_gas_image_png(&dir.join("gas.png"), gas)
    {
        errors.push(format!("gas.png: {e}"));
    }
    if let Some(rp) = risk {
        if let Err(e) =
            apache_analysis::planning::render::write_risk_map_png(&dir.join("risk.png"), rp)
        {
            errors.push(format!("risk.png: {e}"));
        }
        if let Err(e) =
            apache_analysis::planning::ply::write_labelled_ply(&dir.join("cloud.ply"), rp)
        {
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
