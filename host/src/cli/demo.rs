//! `apache-head demo`: the whole inspection of a scene, raster vs. risk-based, in simulated time.
//!
//! Everything runs in this process on one current-thread tokio runtime with the clock paused:
//! the `apache_hil_sim` world (the real PTU firmware on the simulated plant, the LRF and the
//! RMLD) behind in-memory byte streams that carry exactly the bytes of the serial ports, the
//! daemon on top of them, and a [`PlannerClient`] over an in-memory planner link. With the
//! clock paused, tokio jumps straight to the next timer whenever every task waits, so a
//! multi-minute inspection takes seconds of wall time and the result does not depend on the
//! machine's load.
//!
//! The two runs use fresh worlds with the same seed, so both start from the same state. The
//! comparison (the JSON of `../shared/CONTRACTS.md` or a table) is built from the two jobs'
//! `report.json`, fetched over the planner link like any planner would.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use apache_hil_sim::scene::Scene;
use apache_host::client::PlannerClient;
use apache_host::daemon::{Daemon, DaemonConfig};
use apache_host::devices::Devices;
use apache_host::planning::Risk;
use apache_protocol::planner::{
    InspectionRequest, JobState, LineParams, ReportPart, RiskParams, Strategy, Window,
};
use apache_protocol::units::deg_to_umdeg;
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use tracing::Instrument;

/// Arguments of `apache-head demo`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Scene file (TOML), or `paper-lab` for the built-in reference scene.
    #[arg(long, default_value = "paper-lab")]
    pub scene: String,
    /// Directory receiving raster/, risk/ (pictures, plan and reports) and demo.json.
    #[arg(long, default_value = "out")]
    pub out: PathBuf,
    /// Print exactly one JSON object on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Seed of the simulated world (noise); both runs use it.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Grid step of the risk run's LRF depth scan, degrees. Default: the high-risk line
    /// spacing (1° by default), so the risk map is as fine as the finest scan it selects.
    #[arg(long)]
    pub depth_resolution: Option<f64>,
}

/// Simulated time a job may take before the demo gives up (a stuck job, not a slow machine:
/// under the paused clock this costs no wall time).
const JOB_LIMIT: Duration = Duration::from_secs(4 * 3600);

/// Files copied from a job's directory into `--out`, when the job wrote them.
const PRODUCTS: [&str; 6] = [
    "gas.png",
    "risk.png",
    "cloud.ply",
    "plan.json",
    "report.json",
    "readings.jsonl",
];

/// One leak of a report (the keys of the report and of the demo JSON).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LeakOut {
    /// Pan of the peak, degrees.
    pub pan_deg: f64,
    /// Tilt of the peak, degrees.
    pub tilt_deg: f64,
    /// World position, m, where the depth is known.
    pub position_m: Option<[f64; 3]>,
    /// Peak column above background, ppm·m.
    pub peak_ppm_m: f64,
}

/// One risk region of a report.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RegionOut {
    /// "high", "medium" or "low".
    pub risk: String,
    /// Line spacing, degrees.
    pub spacing_deg: f64,
    /// Sweep velocity, degrees per second.
    pub velocity_deg_s: f64,
    /// Area, square degrees.
    pub area_deg2: f64,
}

/// The part of a job's `report.json` the demo reads (other keys are ignored).
#[derive(Debug, Clone, Deserialize)]
pub struct Report {
    /// The job.
    pub job_id: u32,
    /// "raster" or "risk".
    pub strategy: String,
    /// "done" when the job completed.
    pub state: String,
    /// Gas scan time, simulated seconds.
    pub scan_time_s: f64,
    /// Depth scan time, simulated seconds (0 for raster).
    #[serde(default)]
    pub depth_scan_time_s: f64,
    /// RMLD readings taken.
    pub samples: u64,
    /// Leaks found.
    #[serde(default)]
    pub leaks: Vec<LeakOut>,
    /// Risk regions (risk jobs).
    #[serde(default)]
    pub regions: Vec<RegionOut>,
}

/// Runs `apache-head demo`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let scene = if args.scene == "paper-lab" {
        Scene::paper_lab()
    } else {
        Scene::load(&args.scene).with_context(|| format!("cannot load scene {}", args.scene))?
    };
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let wall = Instant::now();
    let raster = run_on_fresh_runtime(&scene, Kind::Raster, &args)?;
    let risk = run_on_fresh_runtime(&scene, Kind::Risk, &args)?;
    let wall_s = wall.elapsed().as_secs_f64();

    let doc = demo_json(&scene, &raster, &risk, args.seed, wall_s);
    let path = args.out.join("demo.json");
    std::fs::write(&path, serde_json::to_string_pretty(&doc)? + "\n")
        .with_context(|| format!("cannot write {}", path.display()))?;
    if args.json {
        println!("{doc}");
    } else {
        print!(
            "{}",
            table(&scene, &raster, &risk, args.seed, wall_s, &args.out)
        );
    }
    Ok(())
}

/// Which strategy a run uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Raster,
    Risk,
}

impl Kind {
    fn name(self) -> &'static str {
        match self {
            Kind::Raster => "raster",
            Kind::Risk => "risk",
        }
    }
}

/// Runs one job on its own current-thread runtime with the clock paused. Dropping the
/// runtime afterwards cancels whatever the daemon left running (device tasks reopening the
/// closed in-memory ports), so nothing of one run leaks into the next.
fn run_on_fresh_runtime(scene: &Scene, kind: Kind, args: &Args) -> anyhow::Result<Report> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .start_paused(true)
        .build()
        .context("cannot start the tokio runtime")?;
    let span = tracing::info_span!("demo", strategy = kind.name());
    rt.block_on(run_job(scene, kind, args).instrument(span))
}

/// One inspection against a fresh simulated world; returns the job's report.
async fn run_job(scene: &Scene, kind: Kind, args: &Args) -> anyhow::Result<Report> {
    let name = kind.name();
    let data_dir = args.out.join("daemon").join(name);
    if data_dir.exists() {
        // A previous run's journal would make the daemon resume old jobs and refuse job id 1.
        std::fs::remove_dir_all(&data_dir)
            .with_context(|| format!("cannot clear {}", data_dir.display()))?;
    }
    let cfg = daemon_config(scene, data_dir.clone());

    let world_cfg = apache_hil_sim::world::WorldConfig {
        seed: args.seed,
        ..Default::default()
    };
    let world = apache_hil_sim::world::World::new(scene.clone(), world_cfg);
    // The world is not `Send` (the firmware's simulated peripherals share `Rc` state), so
    // its loop runs on this thread, polled alongside the job; the daemon's tasks are spawned.
    let (sim, runner) = apache_hil_sim::ports::in_memory(world, Default::default());
    let job = inspect(
        scene,
        kind,
        cfg,
        args.depth_resolution,
        sim.ptu,
        sim.lrf,
        sim.rmld,
    );
    let (report, bytes, job_id) = tokio::select! {
        r = job => r?,
        _ = runner.run() => bail!("the simulation stopped during the {name} run"),
    };
    drop(sim.control);

    let dest = args.out.join(name);
    copy_products(&data_dir.join("jobs").join(job_id.to_string()), &dest)?;
    // The report fetched over the link is authoritative even if the job dir lacks one.
    std::fs::write(dest.join("report.json"), &bytes)
        .with_context(|| format!("cannot write {}", dest.join("report.json").display()))?;
    Ok(report)
}

/// Starts the daemon on the simulator's streams, runs one job through a planner client and
/// returns its parsed report, the report's bytes and the job id.
async fn inspect(
    scene: &Scene,
    kind: Kind,
    cfg: DaemonConfig,
    depth_resolution_deg: Option<f64>,
    ptu: tokio::io::DuplexStream,
    lrf: tokio::io::DuplexStream,
    rmld: tokio::io::DuplexStream,
) -> anyhow::Result<(Report, Vec<u8>, u32)> {
    let name = kind.name();
    let devices = Devices::from_streams(ptu, lrf, rmld, &cfg);
    let high = cfg
        .planner
        .level(Risk::High)
        .context("the planner has no high-risk scan parameters")?;
    let daemon = Daemon::start(cfg, devices)
        .await
        .context("cannot start the daemon")?;
    let (ours, theirs) = tokio::io::duplex(1 << 16);
    let link = daemon.serve_planner(theirs);
    // Generous: under the paused clock a slow answer costs no wall time, and the daemon may
    // be busy planning when a request arrives.
    let client = PlannerClient::with_timeout(ours, Duration::from_secs(60));
    wait_ready(&client)
        .await
        .with_context(|| format!("the head did not become ready for the {name} run"))?;

    let strategy = match kind {
        Kind::Raster => Strategy::Raster(LineParams {
            spacing: deg_to_umdeg(high.spacing_deg),
            velocity: deg_to_umdeg(high.velocity_deg_s),
        }),
        Kind::Risk => Strategy::RiskBased(RiskParams {
            adaptive: true,
            ..RiskParams::default()
        }),
    };
    let w = &scene.inspection;
    let req = InspectionRequest {
        job_id: 1,
        window: Window {
            min: apache_host::client::pan_tilt(w.pan_deg[0], w.tilt_deg[0]),
            max: apache_host::client::pan_tilt(w.pan_deg[1], w.tilt_deg[1]),
        },
        strategy,
        depth_resolution: deg_to_umdeg(depth_resolution_deg.unwrap_or(high.spacing_deg)),
    };
    let job = client
        .inspect(req)
        .await
        .with_context(|| format!("the daemon did not start the {name} job"))?;
    tracing::info!(job, "{name} job started");
    let summary =
        tokio::time::timeout(JOB_LIMIT, client.wait_job_done(job, Duration::from_secs(1)))
            .await
            .with_context(|| {
                format!("the {name} job did not finish within {JOB_LIMIT:?} simulated")
            })?
            .with_context(|| format!("lost the {name} job"))?;
    let bytes = client
        .fetch_report(job, ReportPart::Json)
        .await
        .with_context(|| format!("cannot fetch the {name} report"))?;
    if summary.state != JobState::Done {
        let why = serde_json::from_slice::<Value>(&bytes)
            .ok()
            .and_then(|v| v.get("error").or(v.get("faults")).map(|e| e.to_string()))
            .unwrap_or_default();
        bail!("the {name} job ended {:?} {why}", summary.state);
    }
    let report: Report = serde_json::from_slice(&bytes)
        .with_context(|| format!("the {name} report is not the expected JSON"))?;
    if report.job_id != job || report.state != "done" {
        bail!(
            "the {name} report is of job {} in state {:?}, expected job {job} done",
            report.job_id,
            report.state
        );
    }
    drop(client);
    link.abort();
    daemon.shutdown().await;
    Ok((report, bytes, job))
}

/// Waits (simulated time) until the daemon has heard from every device, as a planner would
/// before starting a job; a job started earlier would only pause at once.
async fn wait_ready(client: &PlannerClient) -> anyhow::Result<()> {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(30);
    loop {
        let status = client.status().await?;
        if status.faults == 0 {
            return Ok(());
        }
        if tokio::time::Instant::now() >= deadline {
            bail!(
                "device faults still active after 30 s: {:#x}",
                status.faults
            );
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// The daemon's configuration for a scene: the head where the scene has it, the scene's
/// ambient methane, everything else at its defaults.
fn daemon_config(scene: &Scene, data_dir: PathBuf) -> DaemonConfig {
    let mut cfg = DaemonConfig {
        data_dir,
        ..DaemonConfig::default()
    };
    let p = scene.head.position;
    cfg.head.position_m = [p.x, p.y, p.z];
    cfg.head.yaw_deg = scene.head.yaw_deg;
    cfg.planner.ambient_ppm = scene.inspection.ambient_ppm;
    // Crash durability is not under test here, and each fsync costs real milliseconds that
    // the paused clock cannot skip: sync the journal rarely.
    cfg.journal_batch = 1000;
    cfg
}

fn copy_products(from: &Path, to: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(to).with_context(|| format!("cannot create {}", to.display()))?;
    for f in PRODUCTS {
        let src = from.join(f);
        if src.exists() {
            std::fs::copy(&src, to.join(f))
                .with_context(|| format!("cannot copy {}", src.display()))?;
        }
    }
    Ok(())
}

/// Distance from a world position to the nearest gas volume's centre, m.
fn nearest_gas_m(scene: &Scene, p: [f64; 3]) -> Option<f64> {
    scene
        .gas
        .iter()
        .map(|g| {
            let c = g.center();
            ((c.x - p[0]).powi(2) + (c.y - p[1]).powi(2) + (c.z - p[2]).powi(2)).sqrt()
        })
        .min_by(f64::total_cmp)
}

fn leaks_json(scene: &Scene, leaks: &[LeakOut]) -> Vec<Value> {
    leaks
        .iter()
        .map(|l| {
            json!({
                "pan_deg": l.pan_deg,
                "tilt_deg": l.tilt_deg,
                "position_m": l.position_m,
                "peak_ppm_m": l.peak_ppm_m,
                // Extension: the ground-truth error of the localisation.
                "nearest_gas_m": l.position_m.and_then(|p| nearest_gas_m(scene, p)),
            })
        })
        .collect()
}

/// `100 · (1 − a / b)`, or 0 when `b` is not positive.
fn reduction_pct(a: f64, b: f64) -> f64 {
    if b > 0.0 {
        100.0 * (1.0 - a / b)
    } else {
        0.0
    }
}

/// The demo's JSON object (CONTRACTS.md, plus the `seed`, `wall_time_s` and `nearest_gas_m`
/// extensions).
fn demo_json(scene: &Scene, raster: &Report, risk: &Report, seed: u64, wall_s: f64) -> Value {
    let regions: Vec<Value> = risk
        .regions
        .iter()
        .map(|r| {
            json!({
                "risk": r.risk,
                "spacing_deg": r.spacing_deg,
                "velocity_deg_s": r.velocity_deg_s,
                "area_deg2": r.area_deg2,
            })
        })
        .collect();
    json!({
        "scene": scene.name,
        "raster": {
            "scan_time_s": raster.scan_time_s,
            "samples": raster.samples,
            "leaks": leaks_json(scene, &raster.leaks),
        },
        "risk": {
            "scan_time_s": risk.scan_time_s,
            "depth_scan_time_s": risk.depth_scan_time_s,
            "samples": risk.samples,
            "leaks": leaks_json(scene, &risk.leaks),
            "regions": regions,
        },
        "reduction_pct": reduction_pct(risk.scan_time_s, raster.scan_time_s),
        "reduction_incl_depth_pct":
            reduction_pct(risk.scan_time_s + risk.depth_scan_time_s, raster.scan_time_s),
        "seed": seed,
        "wall_time_s": wall_s,
    })
}

/// The readable comparison.
fn table(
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
            let rs: Vec<&RegionOut> = risk.regions.iter().filter(|r| r.risk == level).collect();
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

#[cfg(test)]
mod tests {
    use super::*;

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
        let v = demo_json(&scene, &r, &r, 1, 0.0);
        for key in [
            "scene",
            "raster",
            "risk",
            "reduction_pct",
            "reduction_incl_depth_pct",
        ] {
            assert!(v.get(key).is_some(), "{key}");
        }
        assert!(v["risk"]["leaks"][0]["position_m"].is_null());
        assert_eq!(v["risk"]["regions"][0]["risk"], "high");
        assert!(
            (v["reduction_incl_depth_pct"].as_f64().unwrap() + 100.0 * 2.0 / 10.5).abs() < 1e-9
        );
    }
}
