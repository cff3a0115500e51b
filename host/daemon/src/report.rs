//! Job products in `<data_dir>/jobs/<job_id>/`: report.json, readings.jsonl, gas.png and, for
//! risk jobs, risk.png, cloud.ply and plan.json.

use std::io::Write;
use std::path::Path;

use serde::Serialize;

use apache_analysis::planning::{ply, render, GasImage, Reading, RegionSummary, RiskPlan, Window};

pub(crate) use apache_client::report::{
    Report, ReportDepth, ReportLeak, ReportRegion, ReportWindow,
};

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

/// Writes `value` as pretty JSON to `path`, atomically.
fn write_json(path: &Path, value: &impl Serialize) -> std::io::Result<()> {
    write_atomic(path, &serde_json::to_vec_pretty(value)?)
}

/// Keeps the error of writing product `name`, if any, as a fault string.
fn note<E: std::fmt::Display>(errors: &mut Vec<String>, name: &str, r: Result<(), E>) {
    if let Err(e) = r {
        errors.push(format!("{name}: {e}"));
    }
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
    // Titles of the pictures: the daemon knows the job, not the scene.
    let ctx = render::PictureContext {
        scene: None,
        strategy: Some(report.strategy.clone()),
        job_id: Some(report.job_id),
        date: std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .ok()
            .map(|d| render::utc_date(d.as_secs())),
    };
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
    note(
        &mut errors,
        "readings.jsonl",
        write_atomic(&dir.join("readings.jsonl"), &lines),
    );
    note(
        &mut errors,
        "gas.png",
        render::write_gas_image_png(&dir.join("gas.png"), gas, &ctx),
    );
    if let Some(rp) = risk {
        note(
            &mut errors,
            "risk.png",
            render::write_risk_map_png(&dir.join("risk.png"), rp, &ctx),
        );
        note(
            &mut errors,
            "cloud.ply",
            ply::write_labelled_ply(&dir.join("cloud.ply"), rp),
        );
        note(
            &mut errors,
            "plan.json",
            write_json(&dir.join("plan.json"), &rp.plan),
        );
    }
    let mut report = report.clone();
    report.faults.extend(errors.iter().cloned());
    note(
        &mut errors,
        "report.json",
        write_json(&dir.join("report.json"), &report),
    );
    errors
}
