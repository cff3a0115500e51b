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
//!
//! A third stage follows (docs/thermal.md): hil-sim renders the RGB-D and thermal views of the
//! scene at the inspection centre, the depth is mapped onto the thermal image, the pixels are
//! labelled by the planning segmentation, cold spots on pipes become "leak suspected"
//! candidates, and each candidate gets a confirming gas scan (`confirm` job) on a fresh world,
//! as a mission planner would order it. Its results are the optional `thermal` key of the JSON.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use apache_analysis::planning::Risk;
use apache_client::report::{Report, ReportLeak, ReportRegion};
use apache_client::PlannerClient;
use apache_daemon::devices::Devices;
use apache_daemon::{Daemon, DaemonConfig, DaemonHandle};
use apache_hil_sim::scene::Scene;
use apache_protocol::planner::{
    InspectionRequest, JobState, LineParams, ReportPart, RiskParams, Strategy, Window,
};
use apache_protocol::units::deg_to_umdeg;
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
    let thermal = thermal::run(&scene, &args)?;
    let wall_s = wall.elapsed().as_secs_f64();

    let mut doc = demo_json(&scene, &raster, &risk, args.seed, wall_s);
    doc["thermal"] = thermal::json(&scene, &thermal);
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
        print!("{}", thermal::table(&scene, &thermal, &args.out));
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

/// A fresh simulated world behind in-memory ports and a daemon configuration whose data
/// directory `out/daemon/<name>` starts empty.
fn fresh_setup(
    scene: &Scene,
    args: &Args,
    name: &str,
) -> anyhow::Result<(
    DaemonConfig,
    apache_hil_sim::ports::SimHandles,
    apache_hil_sim::ports::SimRunner<tokio::io::DuplexStream>,
)> {
    let data_dir = args.out.join("daemon").join(name);
    if data_dir.exists() {
        // A previous run's journal would make the daemon resume old jobs and refuse job id 1.
        std::fs::remove_dir_all(&data_dir)
            .with_context(|| format!("cannot clear {}", data_dir.display()))?;
    }
    let cfg = daemon_config(scene, data_dir);
    let world_cfg = apache_hil_sim::world::WorldConfig {
        seed: args.seed,
        ..Default::default()
    };
    let world = apache_hil_sim::world::World::new(scene.clone(), world_cfg);
    // The world is not `Send` (the firmware's simulated peripherals share `Rc` state), so
    // its loop runs on the caller's thread, polled alongside the job; the daemon's tasks
    // are spawned.
    let (sim, runner) = apache_hil_sim::ports::in_memory(world, Default::default());
    Ok((cfg, sim, runner))
}

/// One inspection against a fresh simulated world; returns the job's report.
async fn run_job(scene: &Scene, kind: Kind, args: &Args) -> anyhow::Result<Report> {
    let name = kind.name();
    let (cfg, sim, runner) = fresh_setup(scene, args, name)?;
    let data_dir = cfg.data_dir.clone();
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
    let high = cfg
        .planner
        .level(Risk::High)
        .context("the planner has no high-risk scan parameters")?;
    let (daemon, link, client) = start_daemon(cfg, ptu, lrf, rmld, name).await?;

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
            min: apache_client::pan_tilt(w.pan_deg[0], w.tilt_deg[0]),
            max: apache_client::pan_tilt(w.pan_deg[1], w.tilt_deg[1]),
        },
        strategy,
        depth_resolution: deg_to_umdeg(depth_resolution_deg.unwrap_or(high.spacing_deg)),
    };
    let job = client
        .inspect(req)
        .await
        .with_context(|| format!("the daemon did not start the {name} job"))?;
    tracing::info!(job, "{name} job started");
    let bytes = finish_job(&client, job, name).await?;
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

/// Starts the daemon on the simulator's streams and a planner client on an in-memory link,
/// and waits until the head is ready.
async fn start_daemon(
    cfg: DaemonConfig,
    ptu: tokio::io::DuplexStream,
    lrf: tokio::io::DuplexStream,
    rmld: tokio::io::DuplexStream,
    name: &str,
) -> anyhow::Result<(DaemonHandle, tokio::task::JoinHandle<()>, PlannerClient)> {
    let devices = Devices::from_streams(ptu, lrf, rmld, &cfg);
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
    Ok((daemon, link, client))
}

/// Waits (simulated time) for a started job to end and returns its `report.json` bytes;
/// an error unless the job is done.
async fn finish_job(client: &PlannerClient, job: u32, name: &str) -> anyhow::Result<Vec<u8>> {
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
    Ok(bytes)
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

fn leaks_json(scene: &Scene, leaks: &[ReportLeak]) -> Vec<Value> {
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

/// The thermal stage: render, map, label by segmentation, detect, confirm (docs/thermal.md).
mod thermal {
    use std::path::Path;

    use anyhow::{bail, Context};
    use apache_analysis::fusion::calib::{load_camera, load_extrinsics};
    use apache_analysis::fusion::images::{ironbow, load_depth_png, load_thermal, save_rgb_png};
    use apache_analysis::fusion::labels::{labels_from_points, SegmentLabelOptions};
    use apache_analysis::fusion::leak::{
        detect_leaks_detailed, LeakDetection, LeakInput, LeakOptions, LABEL_PIPE, LABEL_PLANE,
    };
    use apache_analysis::fusion::mapping::{DepthToThermal, MappingOptions};
    use apache_analysis::fusion::LeakCandidate;
    use apache_hil_sim::render::{render_scene, RenderConfig};
    use apache_hil_sim::scene::Scene;
    use apache_protocol::planner::ConfirmRequest;
    use serde_json::{json, Value};
    use tracing::Instrument;

    use super::{daemon_config, finish_job, nearest_gas_m, start_daemon, Args};

    /// One candidate with the outcome of its confirming scan.
    #[derive(Debug, Clone)]
    pub struct Confirmed {
        /// The thermal candidate (head frame).
        pub candidate: LeakCandidate,
        /// World position of the cold spot, m.
        pub position_m: [f64; 3],
        /// Index of the rendered view it was found in.
        pub view: usize,
        /// The confirm job's id.
        pub job_id: u32,
        /// Whether the confirming gas scan found gas there.
        pub confirmed: bool,
        /// Largest column above background in the confirming scan, ppm·m.
        pub peak_ppm_m: f64,
        /// Gas scan time of the confirm job, simulated s.
        pub scan_time_s: f64,
    }

    /// What the thermal stage found.
    #[derive(Debug, Clone, Default)]
    pub struct Thermal {
        /// Candidates in the order of their confirm jobs (coldest first per view).
        pub candidates: Vec<Confirmed>,
        /// Views rendered.
        pub views: usize,
        /// Depth pixels labelled pipe by the segmentation, over all views.
        pub pipe_px: usize,
    }

    impl Thermal {
        /// Total gas scan time of the confirm jobs, simulated s.
        pub fn confirm_scan_time_s(&self) -> f64 {
            self.candidates.iter().map(|c| c.scan_time_s).sum()
        }
    }

    /// Runs the stage; pictures go to `--out`/thermal.
    pub fn run(scene: &Scene, args: &Args) -> anyhow::Result<Thermal> {
        let _span = tracing::info_span!("demo", strategy = "thermal").entered();
        let dir = args.out.join("thermal");
        let cfg = RenderConfig {
            seed: args.seed,
            ..RenderConfig::default()
        };
        let out = render_scene(scene, &dir, &cfg)
            .with_context(|| format!("cannot render the scene into {}", dir.display()))?;
        let dc = load_camera(&out.depth_camera).context("reading the rendered depth camera")?;
        let tc = load_camera(&out.thermal_camera).context("reading the rendered thermal camera")?;
        let t = load_extrinsics(&out.extrinsics).context("reading the rendered extrinsics")?;
        let mapper = DepthToThermal::new(&dc, &tc, &t, MappingOptions::default())
            .context("preparing the depth -> thermal mapping")?;
        let head = daemon_config(scene, dir.clone()).head;
        let mut found: Vec<(usize, LeakCandidate)> = Vec::new();
        let mut result = Thermal {
            views: out.views.len(),
            ..Thermal::default()
        };
        for (vi, view) in out.views.iter().enumerate() {
            let depth = load_depth_png(&view.depth).context("reading the rendered depth")?;
            let thermal =
                load_thermal(&view.thermal).context("reading the rendered thermal image")?;
            let m = mapper
                .map(&depth, &thermal)
                .context("mapping depth onto thermal")?;
            let (labels, summary) = labels_from_points(
                m.width,
                m.height,
                &m.point_d,
                &view.t_head_depth,
                &SegmentLabelOptions::default(),
            )
            .context("segmenting the depth view")?;
            result.pipe_px += labels.iter().filter(|&&l| l == LABEL_PIPE).count();
            tracing::info!(view = vi, ?summary, "segmentation labels");
            let opts = LeakOptions {
                camera_pose_head: view.t_head_depth,
                ..LeakOptions::default()
            };
            let det = detect_leaks_detailed(&LeakInput::from_mapping(&m, &labels), &opts)
                .context("thermal leak indication")?;
            let stem = format!("view{vi}");
            let mut overlay = m.overlay_rgb(&depth);
            mark(&mut overlay, m.width, m.height, &det);
            save_rgb_png(
                &dir.join(format!("{stem}_overlay.png")),
                m.width,
                m.height,
                overlay,
            )?;
            save_rgb_png(
                &dir.join(format!("{stem}_segmentation.png")),
                m.width,
                m.height,
                label_rgb(&labels),
            )?;
            save_rgb_png(
                &dir.join(format!("{stem}_thermal_ironbow.png")),
                thermal.width,
                thermal.height,
                ironbow_rgb(&thermal.data),
            )?;
            found.extend(det.into_iter().map(|d| (vi, d.candidate)));
        }
        let cands: Vec<LeakCandidate> = found.iter().map(|(_, c)| c.clone()).collect();
        let path = dir.join("candidates.json");
        std::fs::write(
            &path,
            serde_json::to_string_pretty(&super::super::project::candidates_file(&cands))? + "\n",
        )
        .with_context(|| format!("cannot write {}", path.display()))?;
        if found.is_empty() {
            return Ok(result);
        }
        let reports = confirm_on_fresh_runtime(scene, args, &cands)?;
        for (((view, candidate), report), job_id) in found.into_iter().zip(reports).zip(1u32..) {
            result.candidates.push(Confirmed {
                position_m: head.to_world(candidate.position_head_m),
                candidate,
                view,
                job_id,
                confirmed: report.confirmed.unwrap_or(false),
                peak_ppm_m: report.peak_ppm_m.unwrap_or(0.0),
                scan_time_s: report.scan_time_s,
            });
        }
        Ok(result)
    }

    /// One confirm job per candidate, in order, on one fresh world and daemon (paused clock).
    fn confirm_on_fresh_runtime(
        scene: &Scene,
        args: &Args,
        cands: &[LeakCandidate],
    ) -> anyhow::Result<Vec<apache_client::Report>> {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .start_paused(true)
            .build()
            .context("cannot start the tokio runtime")?;
        let span = tracing::info_span!("demo", strategy = "confirm");
        rt.block_on(confirm_all(scene, args, cands).instrument(span))
    }

    async fn confirm_all(
        scene: &Scene,
        args: &Args,
        cands: &[LeakCandidate],
    ) -> anyhow::Result<Vec<apache_client::Report>> {
        let (cfg, sim, runner) = super::fresh_setup(scene, args, "thermal")?;
        let data_dir = cfg.data_dir.clone();
        let jobs = async {
            let (daemon, link, client) =
                start_daemon(cfg, sim.ptu, sim.lrf, sim.rmld, "confirm").await?;
            let mut reports = Vec::new();
            for (c, job_id) in cands.iter().zip(1u32..) {
                let name = format!("confirm {job_id}");
                let job = client
                    .confirm(ConfirmRequest {
                        job_id,
                        center: apache_client::pan_tilt(c.pan_deg, c.tilt_deg),
                        // 0: the daemon's configured confirm radius.
                        radius: 0,
                    })
                    .await
                    .with_context(|| format!("the daemon did not start the {name} job"))?;
                let bytes = finish_job(&client, job, &name).await?;
                let report = apache_client::Report::from_json(&bytes)
                    .with_context(|| format!("the {name} report is not a report"))?;
                let dest = args.out.join("thermal").join(format!("confirm{job_id}"));
                super::copy_products(&data_dir.join("jobs").join(job.to_string()), &dest)?;
                std::fs::write(dest.join("report.json"), &bytes)
                    .with_context(|| format!("cannot write {}", dest.display()))?;
                reports.push(report);
            }
            drop(client);
            link.abort();
            daemon.shutdown().await;
            anyhow::Ok(reports)
        };
        let reports = tokio::select! {
            r = jobs => r?,
            _ = runner.run() => bail!("the simulation stopped during the confirm runs"),
        };
        drop(sim.control);
        Ok(reports)
    }

    /// White crosses at the candidates' centroids, so the overlay shows what was found.
    fn mark(rgb: &mut [u8], width: u32, height: u32, det: &[LeakDetection]) {
        let (w, h) = (width as i64, height as i64);
        for d in det {
            let (cu, cv) = (
                d.centroid_px[0].round() as i64,
                d.centroid_px[1].round() as i64,
            );
            for k in -10i64..=10 {
                for (u, v) in [(cu + k, cv), (cu, cv + k)] {
                    if (0..w).contains(&u) && (0..h).contains(&v) {
                        let i = 3 * (v * w + u) as usize;
                        if let Some(px) = rgb.get_mut(i..i + 3) {
                            px.copy_from_slice(&[255, 255, 255]);
                        }
                    }
                }
            }
        }
    }

    /// Segmentation labels as colours: pipes yellow, planes grey, nothing black.
    fn label_rgb(labels: &[u8]) -> Vec<u8> {
        labels
            .iter()
            .flat_map(|&l| match l {
                LABEL_PIPE => [230, 190, 40],
                LABEL_PLANE => [140, 140, 140],
                _ => [0, 0, 0],
            })
            .collect()
    }

    /// A thermal image in the ironbow palette, scaled to its 1-99 % range.
    fn ironbow_rgb(temp_c: &[f32]) -> Vec<u8> {
        let (lo, hi) = apache_analysis::fusion::images::quantile_range(temp_c, 0.01, 0.99)
            .unwrap_or((0.0, 1.0));
        let span = (hi - lo).max(1e-3);
        temp_c
            .iter()
            .flat_map(|&t| ironbow(((t - lo) / span).clamp(0.0, 1.0)))
            .collect()
    }

    /// The optional `thermal` key of the demo JSON.
    pub fn json(scene: &Scene, t: &Thermal) -> Value {
        let cands: Vec<Value> = t
            .candidates
            .iter()
            .map(|c| {
                json!({
                    "pan_deg": c.candidate.pan_deg,
                    "tilt_deg": c.candidate.tilt_deg,
                    "position_m": c.position_m,
                    "delta_k": c.candidate.delta_k,
                    "area_px": c.candidate.area_px,
                    "view": c.view,
                    "job_id": c.job_id,
                    "confirmed": c.confirmed,
                    "peak_ppm_m": c.peak_ppm_m,
                    "scan_time_s": c.scan_time_s,
                    "nearest_gas_m": nearest_gas_m(scene, c.position_m),
                })
            })
            .collect();
        json!({
            "label_source": "segmentation",
            "views": t.views,
            "pipe_px": t.pipe_px,
            "candidates": cands,
            "confirm_scan_time_s": t.confirm_scan_time_s(),
        })
    }

    /// The table's thermal section.
    pub fn table(scene: &Scene, t: &Thermal, out: &Path) -> String {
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
            let v = json(&scene, &t);
            assert_eq!(v["candidates"][0]["confirmed"], true);
            let d = v["candidates"][0]["nearest_gas_m"].as_f64().unwrap();
            // The paper-lab cell is at (4.1, 0.4, 0.815).
            assert!((d - (0.05f64.powi(2) + 0.015f64.powi(2)).sqrt()).abs() < 1e-9);
            assert!((v["confirm_scan_time_s"].as_f64().unwrap() - 12.5).abs() < 1e-12);
            let s = table(&scene, &t, Path::new("out"));
            assert!(s.contains("yes") && s.contains("1700"), "{s}");
            let empty = table(&scene, &Thermal::default(), Path::new("out"));
            assert!(empty.contains("nothing to confirm"), "{empty}");
        }
    }
}
