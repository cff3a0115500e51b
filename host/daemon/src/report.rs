//! Job products in `<data_dir>/jobs/<job_id>/`: report.json, readings.jsonl with its header
//! readings.meta.json, gas.png and, for risk jobs, risk.png, cloud.ply and plan.json.
//!
//! The report is built by [`build`] from [`ReportInputs`], the readings and the depth grid
//! alone, so a replayed recording (see [`crate::record`]) rebuilds the same one.

use std::io::Write;
use std::path::Path;

use serde::{Deserialize, Serialize};

use apache_analysis::planning::coverage::RegionCoverage;
use apache_analysis::planning::{
    ply, render, DepthGrid, GasImage, Leak, PlannerConfig, Reading, RegionSummary, RiskPlan, Window,
};

pub use apache_client::report::{
    Report, ReportCoverage, ReportDepth, ReportHead, ReportLeak, ReportRefinement, ReportRegion,
    ReportTriangulated, ReportWindow,
};

use apache_analysis::planning::triangulate::{self, Ray, TriangulationLimits};

use crate::config::{HeadGeometry, TriangulationConfig};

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

/// The report's view of a leak of the gas image: its head-frame position turned into the
/// world frame of `head`. The one place the analysis' `Leak` becomes the client's
/// `ReportLeak` (the client crate does not depend on the analysis).
pub(crate) fn leak(l: &Leak, head: &HeadGeometry, from_refinement: bool) -> ReportLeak {
    ReportLeak {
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
        from_refinement,
    }
}

/// The report's view of a region's coverage (the one place `RegionCoverage` becomes
/// `ReportCoverage`).
pub(crate) fn coverage(c: RegionCoverage) -> ReportCoverage {
    ReportCoverage {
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
    }
}

impl From<HeadGeometry> for ReportHead {
    fn from(h: HeadGeometry) -> Self {
        Self {
            position_m: h.position_m,
            yaw_deg: h.yaw_deg,
        }
    }
}

impl From<ReportHead> for HeadGeometry {
    fn from(h: ReportHead) -> Self {
        Self {
            position_m: h.position_m,
            yaw_deg: h.yaw_deg,
        }
    }
}

/// The report's view of a window.
pub(crate) fn window(w: &Window) -> ReportWindow {
    ReportWindow {
        pan_deg: w.pan_deg,
        tilt_deg: w.tilt_deg,
    }
}

/// Everything a job's report is built from besides its readings and depth grid: what the job
/// was and how it went. Recorded as the `/apache/outcome` message, so a replay rebuilds the
/// report from the recording alone.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReportInputs {
    /// The job.
    pub job_id: u32,
    /// `"raster"`, `"risk"` or `"confirm"`.
    pub strategy: String,
    /// How the job ended (`"done"`, `"incomplete"`, `"aborted"`, `"failed"`).
    pub state: String,
    /// Gas scan time, s.
    pub scan_time_s: f64,
    /// Depth scan time, s.
    pub depth_scan_time_s: f64,
    /// The plan's estimated time, s.
    pub planned_time_s: f64,
    /// Risk regions of the plan (risk jobs).
    pub regions: Vec<ReportRegion>,
    /// Faults met during the job.
    pub faults: Vec<String>,
    /// Segments flown.
    pub segments_done: usize,
    /// Segments in the (refined) plan.
    pub segments_total: usize,
    /// Confirm jobs: the centre asked for, `[pan, tilt]` degrees.
    pub confirm_center_deg: Option<[f64; 2]>,
    /// The window inspected.
    pub window: Window,
    /// Planner settings of the job (background, thresholds, footprint).
    pub planner: PlannerConfig,
    /// Where the head sits (leak positions are given in the world frame).
    pub head: HeadGeometry,
    /// How the depth map was made (risk jobs).
    #[serde(default)]
    pub depth: Option<ReportDepth>,
    /// Centres of the fine rasters flown around significant excesses, `[pan, tilt]` degrees.
    #[serde(default)]
    pub refined_deg: Vec<[f64; 2]>,
    /// Coverage of the plan flown, per region.
    #[serde(default)]
    pub coverage: Vec<ReportCoverage>,
    /// Why a risk job flew the raster instead of its risk plan, if it did.
    #[serde(default)]
    pub fallback: Option<String>,
    /// The earlier jobs' views the leaks were triangulated with, and the settings (`None`:
    /// triangulation off, no leak, or a recording of an older daemon).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub triangulation: Option<TriangulationInputs>,
}

/// What the triangulation of a job's leaks used besides the job itself: recorded with the
/// other inputs, so a replay rebuilds `triangulated` from the recording alone.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TriangulationInputs {
    /// The `[triangulation]` settings in force.
    pub config: TriangulationConfig,
    /// The earlier finished jobs' leaks seen from head positions far enough away.
    pub views: Vec<View>,
}

/// The gas image of `readings` and the report: leaks from the image, placed in 3-D through
/// `depth` and turned into the world frame. The one function the daemon and the replay use.
pub fn build(
    inputs: &ReportInputs,
    readings: &[Reading],
    depth: Option<&DepthGrid>,
) -> (GasImage, Report) {
    let gas = GasImage::build(readings, &inputs.window, &inputs.planner, depth);
    let head = inputs.head;
    // A fine raster covers ±refine_radius around its centre; a leak inside it (with a beam
    // width of slack) was found or confirmed by it.
    let reach =
        inputs.planner.refine_radius_deg.max(0.0) + inputs.planner.beam_full_angle_deg.max(0.0);
    let inside = |l: &apache_analysis::planning::Leak, c: &[f64; 2]| {
        (l.pan_deg - c[0]).abs() <= reach && (l.tilt_deg - c[1]).abs() <= reach
    };
    let leaks: Vec<ReportLeak> = gas
        .leaks()
        .iter()
        .map(|l| leak(l, &head, inputs.refined_deg.iter().any(|c| inside(l, c))))
        .collect();
    let refinements: Vec<ReportRefinement> = inputs
        .refined_deg
        .iter()
        .map(|c| ReportRefinement {
            center_deg: *c,
            confirmed: gas.leaks().iter().any(|l| inside(l, c)),
        })
        .collect();
    let confirm = inputs.confirm_center_deg;
    let peak = leaks
        .iter()
        .map(|l| l.peak_ppm_m)
        .fold(gas.max_excess(), f64::max);
    let mut report = Report {
        job_id: inputs.job_id,
        strategy: inputs.strategy.clone(),
        state: inputs.state.clone(),
        scan_time_s: inputs.scan_time_s,
        depth_scan_time_s: inputs.depth_scan_time_s,
        depth: inputs.depth.clone(),
        planned_time_s: inputs.planned_time_s,
        samples: readings.len(),
        regions: inputs.regions.clone(),
        confirmed: confirm.map(|_| !leaks.is_empty()),
        peak_ppm_m: confirm.map(|_| peak),
        leaks,
        window: window(&inputs.window),
        head: Some(head.into()),
        faults: inputs.faults.clone(),
        coverage: inputs.coverage.clone(),
        refinements,
        triangulated: Vec::new(),
        segments_done: inputs.segments_done,
        segments_total: inputs.segments_total,
        center_deg: confirm,
        fallback: inputs.fallback.clone(),
    };
    report.triangulated = triangulated_with(inputs, &report);
    (gas, report)
}

/// The leaks of `report` triangulated with the views recorded in `inputs` (none without).
pub fn triangulated_with(inputs: &ReportInputs, report: &Report) -> Vec<ReportTriangulated> {
    match &inputs.triangulation {
        Some(t) => triangulated(report, &inputs.head, &t.views, &t.config),
        None => Vec::new(),
    }
}

/// What an earlier job saw from its head pose: the leaks of its report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct View {
    /// The job.
    pub job_id: u32,
    /// Where the head stood (from its readings.meta.json).
    pub head: HeadGeometry,
    /// Its leaks.
    pub leaks: Vec<ReportLeak>,
}

/// The views of the finished jobs (`done` or `incomplete`) with leaks in `<data_dir>/jobs/`
/// other than `except`, in job id order. The head pose is the report's `head`, or for
/// reports of older daemons the `head` of readings.meta.json; a job with neither, or whose
/// report cannot be read, is left out (it may be running).
pub fn earlier_views(jobs_dir: &Path, except: u32) -> Vec<View> {
    let Ok(entries) = std::fs::read_dir(jobs_dir) else {
        return Vec::new();
    };
    let mut views: Vec<View> = entries
        .filter_map(Result::ok)
        .filter_map(|e| {
            let dir = e.path();
            let report = Report::from_json(&std::fs::read(dir.join("report.json")).ok()?).ok()?;
            let head = match report.head {
                Some(h) => h.into(),
                None => {
                    let meta: serde_json::Value = serde_json::from_slice(
                        &std::fs::read(dir.join("readings.meta.json")).ok()?,
                    )
                    .ok()?;
                    serde_json::from_value(meta.get("head")?.clone()).ok()?
                }
            };
            let finished = report.state == "done" || report.state == "incomplete";
            (finished && report.job_id != except && !report.leaks.is_empty()).then_some(View {
                job_id: report.job_id,
                head,
                leaks: report.leaks,
            })
        })
        .collect();
    views.sort_by_key(|v| v.job_id);
    views
}

/// Distance between two head positions, m (views closer than `min_baseline_m` are one).
pub fn baseline_m(a: &HeadGeometry, b: &HeadGeometry) -> f64 {
    let (p, q) = (a.position_m, b.position_m);
    ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
}

/// The beam of `leak` seen from `head`, in the world frame.
fn ray(head: &HeadGeometry, leak: &ReportLeak, cfg: &TriangulationConfig) -> Ray {
    let sigma = if leak.uncertainty_deg.is_finite() {
        leak.uncertainty_deg.max(cfg.min_uncertainty_deg)
    } else {
        cfg.min_uncertainty_deg
    };
    Ray {
        // The gas lies between the head and the first return.
        max_range_m: leak.range_m.map(|r| r[1]),
        ..Ray::from_pan_tilt(
            head.position_m,
            head.yaw_deg,
            leak.pan_deg,
            leak.tilt_deg,
            sigma,
        )
    }
}

/// Leaks of `report` (seen from `head`) triangulated with the leaks of `earlier` jobs seen
/// from head poses at least `min_baseline_m` away: from each such job the leak whose beam
/// passes closest to this one (within a plume's size) is taken, and all the beams found are
/// triangulated together. Leaks no other view matches are left out.
pub fn triangulated(
    report: &Report,
    head: &HeadGeometry,
    earlier: &[View],
    cfg: &TriangulationConfig,
) -> Vec<ReportTriangulated> {
    if !cfg.enabled {
        return Vec::new();
    }
    let limits = TriangulationLimits {
        min_angle_deg: cfg.min_angle_deg,
        max_miss_m: cfg.max_miss_m,
    };
    let others: Vec<&View> = earlier
        .iter()
        .filter(|v| v.job_id != report.job_id && baseline_m(&v.head, head) >= cfg.min_baseline_m)
        .collect();
    let mut out = Vec::new();
    for (i, leak) in report.leaks.iter().enumerate() {
        let mine = ray(head, leak, cfg);
        let mut rays = vec![mine];
        let mut jobs = vec![report.job_id];
        let mut best_pair = None;
        for v in &others {
            let best = v
                .leaks
                .iter()
                .filter_map(|l| {
                    let r = ray(&v.head, l, cfg);
                    triangulate::triangulate(&[mine, r], &limits)
                        .ok()
                        .map(|t| (r, t))
                })
                .min_by(|a, b| a.1.miss_m.total_cmp(&b.1.miss_m));
            if let Some((r, t)) = best {
                rays.push(r);
                jobs.push(v.job_id);
                best_pair.get_or_insert((t, v.job_id));
            }
        }
        // All the views together; should they disagree, the first pair that matched.
        let found = match triangulate::triangulate(&rays, &limits) {
            Ok(t) => Some((t, jobs)),
            Err(_) => best_pair.map(|(t, j)| (t, vec![report.job_id, j])),
        };
        if let Some((t, jobs)) = found {
            out.push(ReportTriangulated {
                leak: i,
                position_m: t.position_m,
                sigma_m: t.sigma_m,
                jobs,
                miss_m: t.miss_m,
                angle_deg: t.angle_deg,
                baseline_m: t.baseline_m,
            });
        }
    }
    out
}

/// One line of readings.jsonl.
#[derive(Serialize)]
struct ReadingLine {
    index: usize,
    time_s: f64,
    pan_deg: f64,
    tilt_deg: f64,
    range_m: Option<f64>,
    ppm_m: f64,
    rmld_status: u8,
    reflection_pct: u8,
}

/// Version tag of readings.meta.json.
pub(crate) const READINGS_FORMAT: &str = "apache-readings/2";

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

/// The header of readings.jsonl (readings.meta.json) as pretty JSON: units, frames and the
/// head's pose.
fn readings_meta(
    report: &Report,
    readings: usize,
    head: &HeadGeometry,
) -> serde_json::Result<Vec<u8>> {
    let meta = serde_json::json!({
        "format": READINGS_FORMAT,
        "job_id": report.job_id,
        "readings": readings,
        "frames": {
            "head": "origin at the pan/tilt axes; x at pan = tilt = 0, z up; pan positive \
                     towards +y, tilt positive up",
            "world": "the head frame turned by head.yaw_deg about z, then moved to \
                      head.position_m",
        },
        "units": {
            "index": "reading number, 0, 1, 2, ...",
            "time_s": "s since the job's gas scan began",
            "pan_deg": "degrees, head frame",
            "tilt_deg": "degrees, head frame",
            "range_m": "m along the beam (co-aligned LRF); null without a return",
            "ppm_m": "ppm·m, path-integrated methane, background included",
            "rmld_status": "RMLD status bits of the sample: 0x01 no reading, 0x02 over range, \
                            0x04 warming up, 0x08 fault",
            "reflection_pct": "percent, RMLD return signal",
        },
        "head": head,
        "window": report.window,
    });
    serde_json::to_vec_pretty(&meta)
}

/// Writes every product; errors are collected as fault strings (a missing picture must not
/// lose the report).
pub fn write_all(
    dir: &Path,
    report: &Report,
    readings: &[Reading],
    head: &HeadGeometry,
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
    let mut lines = Vec::with_capacity(readings.len() * 120);
    for (index, r) in readings.iter().enumerate() {
        let l = ReadingLine {
            index,
            time_s: r.time_s,
            pan_deg: r.pan_deg,
            tilt_deg: r.tilt_deg,
            range_m: r.range_m,
            ppm_m: r.ppm_m,
            rmld_status: r.rmld_status,
            reflection_pct: r.reflection_pct,
        };
        if serde_json::to_writer(&mut lines, &l).is_ok() {
            lines.push(b'\n');
        }
    }
    // The header first: a reader that finds readings.jsonl finds its units beside it.
    note(
        &mut errors,
        "readings.meta.json",
        readings_meta(report, readings.len(), head)
            .map_err(std::io::Error::from)
            .and_then(|b| write_atomic(&dir.join("readings.meta.json"), &b)),
    );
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A leak seen from `head` towards world point `p`.
    fn leak_towards(head: &HeadGeometry, p: [f64; 3]) -> ReportLeak {
        let d = [
            p[0] - head.position_m[0],
            p[1] - head.position_m[1],
            p[2] - head.position_m[2],
        ];
        ReportLeak {
            pan_deg: d[1].atan2(d[0]).to_degrees() - head.yaw_deg,
            tilt_deg: d[2].atan2(d[0].hypot(d[1])).to_degrees(),
            position_m: None,
            peak_ppm_m: 500.0,
            integrated_ppm_m_deg2: 0.0,
            significance_sigma: 50.0,
            readings: 10,
            uncertainty_deg: 0.2,
            range_m: Some([0.5, 8.0]),
            position_sigma_m: None,
            ambiguous: true,
            from_refinement: false,
        }
    }

    fn report_with(job_id: u32, leaks: Vec<ReportLeak>) -> Report {
        let text = format!(
            r#"{{"job_id": {job_id}, "strategy": "raster", "state": "done", "scan_time_s": 1,
            "samples": 1, "window": {{"pan_deg": [-1, 1], "tilt_deg": [-1, 1]}}}}"#
        );
        let mut r = Report::from_json(text.as_bytes()).unwrap();
        r.leaks = leaks;
        r
    }

    #[test]
    fn leaks_are_paired_with_the_matching_leak_of_another_pose_only() {
        let (a, b) = (
            HeadGeometry {
                position_m: [0.0, 0.0, 1.0],
                yaw_deg: 0.0,
            },
            HeadGeometry {
                position_m: [0.0, -3.0, 1.0],
                yaw_deg: 30.0,
            },
        );
        let (src, other) = ([5.0, 0.5, 1.2], [5.0, -2.5, 0.3]);
        // The earlier job from B saw both sources; this one from A sees the first and a third
        // that B never saw.
        let earlier = vec![
            View {
                job_id: 1,
                head: b,
                leaks: vec![leak_towards(&b, other), leak_towards(&b, src)],
            },
            // Same pose as this job: not a second view.
            View {
                job_id: 2,
                head: a,
                leaks: vec![leak_towards(&a, src)],
            },
        ];
        let now = report_with(
            3,
            vec![leak_towards(&a, [4.0, 3.0, 2.0]), leak_towards(&a, src)],
        );
        let cfg = TriangulationConfig::default();
        let t = triangulated(&now, &a, &earlier, &cfg);
        assert_eq!(t.len(), 1, "{t:?}");
        assert_eq!((t[0].leak, t[0].jobs.clone()), (1, vec![3, 1]));
        let err = (0..3)
            .map(|k| (t[0].position_m[k] - src[k]).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(err < 1e-6, "{t:?}");
        assert!((t[0].baseline_m - 3.0).abs() < 1e-9);
        let off = TriangulationConfig {
            enabled: false,
            ..cfg
        };
        assert!(triangulated(&now, &a, &earlier, &off).is_empty());
    }
}
