//! The demo's inspection runs: a fresh simulated world behind in-memory ports, the daemon
//! on it and a planner client on an in-memory link, all on a current-thread runtime with the
//! clock paused; one job per run, its products copied into `--out`.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{bail, Context};
use apache_analysis::planning::Risk;
use apache_client::report::Report;
use apache_client::{validate, PlannerClient};
use apache_daemon::devices::Devices;
use apache_daemon::{Daemon, DaemonConfig, DaemonHandle};
use apache_hil_sim::scene::Scene;
use apache_protocol::planner::{
    InspectionRequest, JobState, LineParams, ReportPart, RiskParams, Strategy, Window,
};
use tracing::Instrument;

use super::Args;

/// Simulated time a job may take before the demo gives up (a stuck job, not a slow machine:
/// under the paused clock this costs no wall time).
const JOB_LIMIT: Duration = Duration::from_secs(4 * 3600);

/// Files copied from a job's directory into `--out`, when the job wrote them.
const PRODUCTS: [&str; 9] = [
    "coverage.png",
    "gas.png",
    "risk.png",
    "cloud.ply",
    "plan.json",
    "report.json",
    "readings.jsonl",
    "readings.meta.json",
    "recording.mcap",
];

/// Which strategy a run uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Kind {
    /// The plain boustrophedon raster.
    Raster,
    /// Depth scan, risk map, regional rasters.
    Risk,
}

impl Kind {
    /// The run's name: its output directory, its log span.
    pub(super) fn name(self) -> &'static str {
        match self {
            Kind::Raster => "raster",
            Kind::Risk => "risk",
        }
    }
}

/// Runs one job on its own current-thread runtime with the clock paused. Dropping the
/// runtime afterwards cancels whatever the daemon left running (device tasks reopening the
/// closed in-memory ports), so nothing of one run leaks into the next.
pub(super) fn run_on_fresh_runtime(
    scene: &Scene,
    kind: Kind,
    args: &Args,
) -> anyhow::Result<Report> {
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
pub(super) fn fresh_setup(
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
    let mut cfg = daemon_config(scene, data_dir);
    cfg.depth_source = args.depth_source();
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
        Streams {
            ptu: sim.ptu,
            lrf: sim.lrf,
            rmld: sim.rmld,
            depthcam: sim.depthcam,
        },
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

/// The simulator's device streams a run's daemon opens.
struct Streams {
    ptu: tokio::io::DuplexStream,
    lrf: tokio::io::DuplexStream,
    rmld: tokio::io::DuplexStream,
    depthcam: tokio::io::DuplexStream,
}

/// Starts the daemon on the simulator's streams, runs one job through a planner client and
/// returns its parsed report, the report's bytes and the job id.
async fn inspect(
    scene: &Scene,
    kind: Kind,
    cfg: DaemonConfig,
    depth_resolution_deg: Option<f64>,
    io: Streams,
) -> anyhow::Result<(Report, Vec<u8>, u32)> {
    let name = kind.name();
    let high = cfg
        .planner
        .level(Risk::High)
        .context("the planner has no high-risk scan parameters")?;
    let (daemon, link, client) =
        start_daemon(cfg, io.ptu, io.lrf, io.rmld, Some(io.depthcam), name).await?;

    let strategy = match kind {
        Kind::Raster => Strategy::Raster(LineParams {
            spacing: validate::positive_rate("spacing", high.spacing_deg)?,
            velocity: validate::positive_rate("velocity", high.velocity_deg_s)?,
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
            min: apache_client::pan_tilt(w.pan_deg[0], w.tilt_deg[0])?,
            max: apache_client::pan_tilt(w.pan_deg[1], w.tilt_deg[1])?,
        },
        strategy,
        depth_resolution: validate::positive_rate(
            "depth resolution",
            depth_resolution_deg.unwrap_or(high.spacing_deg),
        )?,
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

/// Starts the daemon on the simulator's streams (with the depth camera when `depthcam` is
/// given) and a planner client on an in-memory link, and waits until the head is ready.
pub(super) async fn start_daemon(
    cfg: DaemonConfig,
    ptu: tokio::io::DuplexStream,
    lrf: tokio::io::DuplexStream,
    rmld: tokio::io::DuplexStream,
    depthcam: Option<tokio::io::DuplexStream>,
    name: &str,
) -> anyhow::Result<(DaemonHandle, tokio::task::JoinHandle<()>, PlannerClient)> {
    let devices = match depthcam {
        Some(cam) => Devices::from_streams_with_camera(ptu, lrf, rmld, cam, &cfg),
        None => Devices::from_streams(ptu, lrf, rmld, &cfg),
    };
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
pub(super) async fn finish_job(
    client: &PlannerClient,
    job: u32,
    name: &str,
) -> anyhow::Result<Vec<u8>> {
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
        let why = Report::from_json(&bytes)
            .ok()
            .and_then(|r| serde_json::to_string(&r.faults).ok())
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
pub(super) fn daemon_config(scene: &Scene, data_dir: PathBuf) -> DaemonConfig {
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

/// Copies the job products that exist from a job directory into `to`.
pub(super) fn copy_products(from: &Path, to: &Path) -> anyhow::Result<()> {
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
