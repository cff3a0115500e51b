//! What the demo prints: the JSON object of docs/contracts.md ("`apache-head demo` JSON") as one
//! typed definition, [`DemoReport`], and the readable tables.
//!
//! Extensions to the contract: `seed`, `wall_time_s`, each leak's `nearest_gas_m` (the
//! ground-truth error of the localisation), the risk plan's `plan_efficiency` and
//! `lower_bound_s`, and the `thermal` stage.

use std::path::Path;

use apache_analysis::planning::{path, PtuLimits};
use apache_client::report::{Report, ReportLeak, ReportRegion};
use apache_hil_sim::scene::Scene;
use serde::{Deserialize, Serialize};

use super::thermal::Thermal;

/// The demo's JSON object.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoReport {
    /// The scene's name.
    pub scene: String,
    /// The plain raster run.
    pub raster: RasterRun,
    /// The risk-based run.
    pub risk: RiskRun,
    /// `100 · (1 − risk.scan_time_s / raster.scan_time_s)`.
    pub reduction_pct: f64,
    /// The same with `risk.depth_scan_time_s` added to the risk run.
    pub reduction_incl_depth_pct: f64,
    /// Seed of the simulated worlds.
    pub seed: u64,
    /// Wall time of the whole demo, s (machine-dependent).
    pub wall_time_s: f64,
    /// The thermal stage.
    pub thermal: ThermalRun,
}

/// The raster run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RasterRun {
    /// Gas scan: first motion to last reading, simulated s.
    pub scan_time_s: f64,
    /// RMLD readings taken.
    pub samples: usize,
    /// Leaks found.
    pub leaks: Vec<DemoLeak>,
}

/// The risk-based run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RiskRun {
    /// Gas scan: first motion to last reading, simulated s.
    pub scan_time_s: f64,
    /// The depth scan that the risk strategy needs first (camera frames and LRF rows),
    /// simulated s.
    pub depth_scan_time_s: f64,
    /// The same: the whole depth acquisition, simulated s.
    pub depth_time_s: f64,
    /// Where the depth map came from: `"camera"`, `"lrf"` or `"camera+lrf"`.
    pub depth_source: String,
    /// The depth camera's part of it (slews, settling, frames), simulated s.
    pub depth_camera_time_s: f64,
    /// The LRF's part of it (whole rows, or the spans the camera could not range), s.
    pub depth_lrf_time_s: f64,
    /// LRF rows swept for the depth map.
    pub depth_lrf_rows: usize,
    /// RMLD readings taken.
    pub samples: usize,
    /// Leaks found.
    pub leaks: Vec<DemoLeak>,
    /// The risk regions of the plan.
    pub regions: Vec<DemoRegion>,
    /// The plan's efficiency: time on the lines ÷ predicted time (0 without a plan).
    #[serde(default)]
    pub plan_efficiency: f64,
    /// Lower bound of the plan's time: line time plus the unavoidable turns at the PTU's
    /// limits, s (0 without a plan).
    #[serde(default)]
    pub lower_bound_s: f64,
}

/// One leak a run found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoLeak {
    /// Pan of the peak, degrees.
    pub pan_deg: f64,
    /// Tilt of the peak, degrees.
    pub tilt_deg: f64,
    /// World position, m; `null` where no depth is known.
    pub position_m: Option<[f64; 3]>,
    /// Peak column above background, ppm·m.
    pub peak_ppm_m: f64,
    /// Distance from the position to the nearest gas volume's centre, m (`null` without a
    /// position or without gas in the scene).
    pub nearest_gas_m: Option<f64>,
    /// Evidence of the source in σ of the noise model.
    #[serde(default)]
    pub significance_sigma: f64,
    /// No surface explains the source; its position along the beam is unknown.
    #[serde(default)]
    pub ambiguous: bool,
    /// Found by a fine raster flown around a significant excess on a coarse line.
    #[serde(default)]
    pub from_refinement: bool,
}

/// One risk region of the risk run's plan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoRegion {
    /// `"high"`, `"medium"` or `"low"`.
    pub risk: String,
    /// Line spacing, degrees.
    pub spacing_deg: f64,
    /// Sweep velocity, degrees per second.
    pub velocity_deg_s: f64,
    /// Area, square degrees.
    pub area_deg2: f64,
}

/// The thermal stage: cold spots on pipes and their confirming gas scans.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ThermalRun {
    /// Where the pipe labels came from: `"segmentation"`.
    pub label_source: String,
    /// Views rendered.
    pub views: usize,
    /// Depth pixels labelled pipe, over all views.
    pub pipe_px: usize,
    /// The candidates, in the order of their confirm jobs.
    pub candidates: Vec<ThermalCandidate>,
    /// Total gas scan time of the confirm jobs, simulated s.
    pub confirm_scan_time_s: f64,
}

/// One thermal candidate and its confirming scan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ThermalCandidate {
    /// Pan towards the cold spot, degrees (head frame).
    pub pan_deg: f64,
    /// Tilt towards the cold spot, degrees (head frame).
    pub tilt_deg: f64,
    /// World position of the cold spot, m.
    pub position_m: [f64; 3],
    /// Peak temperature deficit below the surrounding surface, K.
    pub delta_k: f64,
    /// Cold-spot area, depth pixels.
    pub area_px: usize,
    /// Index of the rendered view it was found in.
    pub view: usize,
    /// The confirm job.
    pub job_id: u32,
    /// Whether the confirming gas scan found gas there.
    pub confirmed: bool,
    /// Largest column above background in the confirming scan, ppm·m.
    pub peak_ppm_m: f64,
    /// Gas scan time of the confirm job, simulated s.
    pub scan_time_s: f64,
    /// Distance from the position to the nearest gas volume's centre, m.
    pub nearest_gas_m: Option<f64>,
}

impl DemoReport {
    /// The report of the two runs' reports and the thermal stage.
    pub fn new(
        scene: &Scene,
        raster: &Report,
        risk: &Report,
        thermal: &Thermal,
        seed: u64,
        wall_s: f64,
    ) -> Self {
        Self {
            scene: scene.name.clone(),
            raster: RasterRun {
                scan_time_s: raster.scan_time_s,
                samples: raster.samples,
                leaks: leaks(scene, &raster.leaks),
            },
            risk: RiskRun {
                scan_time_s: risk.scan_time_s,
                depth_scan_time_s: risk.depth_scan_time_s,
                depth_time_s: risk.depth_scan_time_s,
                depth_source: risk
                    .depth
                    .as_ref()
                    .map_or_else(|| "lrf".to_owned(), |d| d.source.clone()),
                depth_camera_time_s: risk.depth.as_ref().map_or(0.0, |d| d.camera_time_s),
                depth_lrf_time_s: risk
                    .depth
                    .as_ref()
                    .map_or(risk.depth_scan_time_s, |d| d.lrf_time_s),
                depth_lrf_rows: risk.depth.as_ref().map_or(0, |d| d.lrf_rows),
                samples: risk.samples,
                leaks: leaks(scene, &risk.leaks),
                regions: risk.regions.iter().map(DemoRegion::from).collect(),
                plan_efficiency: 0.0,
                lower_bound_s: 0.0,
            },
            reduction_pct: reduction_pct(risk.scan_time_s, raster.scan_time_s),
            reduction_incl_depth_pct: reduction_pct(
                risk.scan_time_s + risk.depth_scan_time_s,
                raster.scan_time_s,
            ),
            seed,
            wall_time_s: wall_s,
            thermal: ThermalRun::new(scene, thermal),
        }
    }
}

impl From<&ReportRegion> for DemoRegion {
    fn from(r: &ReportRegion) -> Self {
        Self {
            risk: r.risk.clone(),
            spacing_deg: r.spacing_deg,
            velocity_deg_s: r.velocity_deg_s,
            area_deg2: r.area_deg2,
        }
    }
}

impl ThermalRun {
    /// The JSON of the thermal stage's result.
    pub fn new(scene: &Scene, t: &Thermal) -> Self {
        Self {
            label_source: "segmentation".to_owned(),
            views: t.views,
            pipe_px: t.pipe_px,
            candidates: t
                .candidates
                .iter()
                .map(|c| ThermalCandidate {
                    pan_deg: c.candidate.pan_deg,
                    tilt_deg: c.candidate.tilt_deg,
                    position_m: c.position_m,
                    delta_k: c.candidate.delta_k,
                    area_px: c.candidate.area_px,
                    view: c.view,
                    job_id: c.job_id,
                    confirmed: c.confirmed,
                    peak_ppm_m: c.peak_ppm_m,
                    scan_time_s: c.scan_time_s,
                    nearest_gas_m: nearest_gas_m(scene, c.position_m),
                })
                .collect(),
            confirm_scan_time_s: t.confirm_scan_time_s(),
        }
    }
}

/// A run's leaks with their ground-truth errors.
fn leaks(scene: &Scene, leaks: &[ReportLeak]) -> Vec<DemoLeak> {
    leaks
        .iter()
        .map(|l| DemoLeak {
            pan_deg: l.pan_deg,
            tilt_deg: l.tilt_deg,
            position_m: l.position_m,
            peak_ppm_m: l.peak_ppm_m,
            nearest_gas_m: l.position_m.and_then(|p| nearest_gas_m(scene, p)),
            significance_sigma: l.significance_sigma,
            ambiguous: l.ambiguous,
            from_refinement: l.from_refinement,
        })
        .collect()
}

/// Distance from a world position to the nearest gas volume's centre, m.
pub fn nearest_gas_m(scene: &Scene, p: [f64; 3]) -> Option<f64> {
    scene
        .gas
        .iter()
        .map(|g| {
            let c = g.center();
            ((c.x - p[0]).powi(2) + (c.y - p[1]).powi(2) + (c.z - p[2]).powi(2)).sqrt()
        })
        .min_by(f64::total_cmp)
}

/// `100 · (1 − a / b)`, or 0 when `b` is not positive.
pub fn reduction_pct(a: f64, b: f64) -> f64 {
    if b > 0.0 {
        100.0 * (1.0 - a / b)
    } else {
        0.0
    }
}

/// The readable comparison.
pub fn table(
    scene: &Scene,
    raster: &Report,
    risk: &Report,
    seed: u64,
    wall_s: f64,
    out: &Path,
) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "apache-head demo: scene {} (seed {seed}), simulated time, {wall_s:.1} s wall\n",
        scene.name
    );
    let _ = writeln!(
        s,
        "{:<8} {:>12} {:>12} {:>9} {:>6}",
        "strategy", "gas scan", "depth scan", "samples", "leaks"
    );
    for r in [raster, risk] {
        let depth = if r.strategy == "raster" {
            "-".to_owned()
        } else {
            format!("{:.1} s", r.depth_scan_time_s)
        };
        let _ = writeln!(
            s,
            "{:<8} {:>12} {:>12} {:>9} {:>6}",
            r.strategy,
            format!("{:.1} s", r.scan_time_s),
            depth,
            r.samples,
            r.leaks.len()
        );
    }
    if let Some(d) = &risk.depth {
        let _ = writeln!(
            s,
            "\ndepth map of the risk run: {}; camera {:.1} s ({} pose(s), {} frames, {} cells), \
             LRF {:.1} s ({} row(s), {} cells)",
            d.source,
            d.camera_time_s,
            d.poses,
            d.frames,
            d.camera_cells,
            d.lrf_time_s,
            d.lrf_rows,
            d.lrf_cells
        );
    }
    let _ = writeln!(s, "\nleaks");
    let _ = writeln!(
        s,
        "{:<8} {:>8} {:>8} {:>11}  {:<24} {:>12}",
        "strategy", "pan °", "tilt °", "peak ppm·m", "position (world, m)", "to gas (m)"
    );
    for r in [raster, risk] {
        if r.leaks.is_empty() {
            let _ = writeln!(s, "{:<8} none found", r.strategy);
        }
        for l in &r.leaks {
            let (pos, err) = match l.position_m {
                Some(p) => (
                    format!("({:.2}, {:.2}, {:.2})", p[0], p[1], p[2]),
                    nearest_gas_m(scene, p).map_or("-".to_owned(), |d| format!("{d:.3}")),
                ),
                None => ("unknown".to_owned(), "-".to_owned()),
            };
            let _ = writeln!(
                s,
                "{:<8} {:>8.2} {:>8.2} {:>11.0}  {:<24} {:>12}",
                r.strategy, l.pan_deg, l.tilt_deg, l.peak_ppm_m, pos, err
            );
        }
    }
    if !risk.regions.is_empty() {
        // One line per level: the planner may split a level into many small regions.
        let _ = writeln!(s, "\nrisk regions (by level)");
        let _ = writeln!(
            s,
            "{:<8} {:>8} {:>10} {:>14} {:>11}",
            "risk", "regions", "spacing °", "velocity °/s", "area deg²"
        );
        for level in ["high", "medium", "low"] {
            let rs: Vec<&ReportRegion> = risk.regions.iter().filter(|r| r.risk == level).collect();
            let Some(first) = rs.first() else { continue };
            let area: f64 = rs.iter().map(|r| r.area_deg2).sum();
            let _ = writeln!(
                s,
                "{:<8} {:>8} {:>10.2} {:>14.1} {:>11.1}",
                level,
                rs.len(),
                first.spacing_deg,
                first.velocity_deg_s,
                area
            );
        }
    }
    let _ = writeln!(
        s,
        "\nscan time reduction: {:.1} % (gas scan), {:.1} % including the depth scan",
        reduction_pct(risk.scan_time_s, raster.scan_time_s),
        reduction_pct(
            risk.scan_time_s + risk.depth_scan_time_s,
            raster.scan_time_s
        )
    );
    let _ = writeln!(
        s,
        "pictures and reports: {}, {}",
        out.join("raster").display(),
        out.join("risk").display()
    );
    s
}

/// The risk plan's time, where it goes: per region the line time, the blended turns and
/// stops between its lines and the transfers into it, with the plan's efficiency and lower
/// bound (printed after [`table`]).
pub fn plan_table(plan: &apache_analysis::planning::Plan, limits: &PtuLimits) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "\nrisk plan: predicted {:.1} s, lines {:.1} s (efficiency {:.2}), lower bound {:.1} s \
         ({:.1} % above it)",
        plan.estimated_time_s,
        plan.line_time_s,
        plan.efficiency(),
        plan.lower_bound_s,
        if plan.lower_bound_s > 0.0 {
            100.0 * (plan.estimated_time_s / plan.lower_bound_s - 1.0)
        } else {
            0.0
        }
    );
    let _ = writeln!(
        s,
        "{:>6} {:<7} {:>6} {:>8} {:>6} {:>8} {:>6} {:>8} {:>10}",
        "region", "risk", "lines", "line s", "turns", "turn s", "stops", "stop s", "transfer s"
    );
    for r in path::time_breakdown(&plan.segments, plan.start, limits) {
        let risk = plan.regions.get(r.region).map_or("?", |g| g.risk.name());
        let _ = writeln!(
            s,
            "{:>6} {:<7} {:>6} {:>8.2} {:>6} {:>8.2} {:>6} {:>8.2} {:>10.2}",
            r.region, risk, r.lines, r.line_s, r.turns, r.turn_s, r.stops, r.stop_s, r.transfer_s
        );
    }
    s
}

/// The table's thermal section (printed after [`table`]).
pub fn thermal_table(scene: &Scene, t: &Thermal, out: &Path) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "\nthermal leak indication ({} view(s), pipes by segmentation), confirmed by gas scans",
        t.views
    );
    if t.candidates.is_empty() {
        let _ = writeln!(s, "no cold spot on a pipe: nothing to confirm");
    } else {
        let _ = writeln!(
            s,
            "{:>4} {:>8} {:>8} {:>7}  {:<24} {:>9} {:>11} {:>10}",
            "job",
            "pan °",
            "tilt °",
            "ΔT K",
            "position (world, m)",
            "confirmed",
            "peak ppm·m",
            "to gas (m)"
        );
        for c in &t.candidates {
            let p = c.position_m;
            let err = nearest_gas_m(scene, p).map_or("-".to_owned(), |d| format!("{d:.3}"));
            let _ = writeln!(
                s,
                "{:>4} {:>8.2} {:>8.2} {:>7.2}  {:<24} {:>9} {:>11.0} {:>10}",
                c.job_id,
                c.candidate.pan_deg,
                c.candidate.tilt_deg,
                c.candidate.delta_k,
                format!("({:.2}, {:.2}, {:.2})", p[0], p[1], p[2]),
                if c.confirmed { "yes" } else { "no" },
                c.peak_ppm_m,
                err
            );
        }
        let _ = writeln!(
            s,
            "confirming scans: {:.1} s simulated in total",
            t.confirm_scan_time_s()
        );
    }
    let _ = writeln!(s, "thermal pictures: {}", out.join("thermal").display());
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cli::demo::thermal::Confirmed;
    use apache_analysis::fusion::LeakCandidate;

    #[test]
    fn reduction_is_relative_to_raster() {
        assert!((reduction_pct(25.0, 100.0) - 75.0).abs() < 1e-12);
        assert_eq!(reduction_pct(1.0, 0.0), 0.0);
    }

    #[test]
    fn report_parses_with_extra_keys_and_null_position() {
        let text = r#"{"job_id": 1, "strategy": "risk", "state": "done", "scan_time_s": 10.5,
            "depth_scan_time_s": 2.0, "planned_time_s": 9.0, "samples": 105,
            "leaks": [{"pan_deg": 1.0, "tilt_deg": 2.0, "position_m": null, "peak_ppm_m": 900.0}],
            "regions": [{"risk": "high", "spacing_deg": 1.0, "velocity_deg_s": 10.0,
                         "area_deg2": 40.0, "cells": 160}],
            "window": {"pan_deg": [-1, 1], "tilt_deg": [-1, 1]}, "faults": []}"#;
        let r: Report = serde_json::from_str(text).unwrap();
        assert_eq!(r.samples, 105);
        assert!(r.leaks[0].position_m.is_none());
        let scene = Scene::paper_lab();
        let doc = DemoReport::new(&scene, &r, &r, &Thermal::default(), 1, 0.0);
        let v = serde_json::to_value(&doc).unwrap();
        for key in [
            "scene",
            "raster",
            "risk",
            "reduction_pct",
            "reduction_incl_depth_pct",
            "seed",
            "wall_time_s",
            "thermal",
        ] {
            assert!(v.get(key).is_some(), "{key}");
        }
        assert!(v["risk"]["leaks"][0]["position_m"].is_null());
        assert!(v["risk"]["leaks"][0]["nearest_gas_m"].is_null());
        assert_eq!(v["risk"]["regions"][0]["risk"], "high");
        assert!(v["risk"]["regions"][0].get("cells").is_none());
        assert!(v["raster"].get("regions").is_none());
        assert!((doc.reduction_incl_depth_pct + 100.0 * 2.0 / 10.5).abs() < 1e-9);
        let again: DemoReport = serde_json::from_value(v).unwrap();
        assert_eq!(again, doc);
    }

    #[test]
    fn json_and_table_of_a_confirmed_candidate() {
        let scene = Scene::paper_lab();
        let t = Thermal {
            candidates: vec![Confirmed {
                candidate: LeakCandidate {
                    position_head_m: [4.05, 0.4, -0.2],
                    pan_deg: 5.6,
                    tilt_deg: -2.8,
                    delta_k: 3.2,
                    area_px: 120,
                },
                position_m: [4.05, 0.4, 0.8],
                view: 0,
                job_id: 1,
                confirmed: true,
                peak_ppm_m: 1700.0,
                scan_time_s: 12.5,
            }],
            views: 1,
            pipe_px: 1000,
        };
        let th = ThermalRun::new(&scene, &t);
        assert_eq!(th.label_source, "segmentation");
        assert!(th.candidates[0].confirmed);
        let d = th.candidates[0].nearest_gas_m.unwrap();
        // The paper-lab cell is at (4.1, 0.4, 0.815).
        assert!((d - (0.05f64.powi(2) + 0.015f64.powi(2)).sqrt()).abs() < 1e-9);
        assert!((th.confirm_scan_time_s - 12.5).abs() < 1e-12);
        let v = serde_json::to_value(&th).unwrap();
        assert_eq!(v["candidates"][0]["confirmed"], true);
        assert_eq!(v["candidates"][0]["area_px"], 120);
        let s = thermal_table(&scene, &t, Path::new("out"));
        assert!(s.contains("yes") && s.contains("1700"), "{s}");
        let empty = thermal_table(&scene, &Thermal::default(), Path::new("out"));
        assert!(empty.contains("nothing to confirm"), "{empty}");
    }
}
