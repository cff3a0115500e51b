//! `hil-sim`: the simulated head (PTU with the real firmware, LRF, RMLD, depth camera)
//! behind real pseudo-terminals, or a probe of a scene's physics.
//!
//! ```text
//! hil-sim --scene FILE [--realtime] [--faults FILE] [--seed N] [--vcan IFACE]
//!         [--ptu-key-file FILE] [--pose-log FILE]
//!     prints {"ptu_serial": "...", "lrf_serial": "...", "rmld_serial": "...",
//!     "depthcam_serial": "..."} and runs until killed (the PTYs always run against the
//!     wall clock; --realtime additionally warns whenever the loop falls more than 5 ms
//!     behind it); SIGUSR1 resets the PTU's firmware (its non-volatile store is kept)
//! hil-sim --scene FILE --probe PAN TILT [--json]
//!     the noise-free centre ray at that pose: {"range_m": f|null, "hit": "...",
//!     "column_ppm_m": f}; the column runs to the first hit within 30 m, or to 30 m when
//!     nothing is hit, and includes the ambient background over that length
//! ```
//! `hil-sim --scene FILE --render DIR` renders the synthetic camera views (see
//! `apache_hil_sim::render`) into DIR and prints their paths as one JSON object.
//! `--scene paper-lab` is the built-in reference scene. Logs go to stderr (`RUST_LOG`).

use std::io::Write;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use apache_hil_sim::faults::FaultConfig;
use apache_hil_sim::ports::{self, PtyConfig};
use apache_hil_sim::scene::{Scene, DEFAULT_MAX_RANGE_M};
use apache_hil_sim::world::{World, WorldConfig};
use clap::Parser;

/// Command line of `hil-sim`.
#[derive(Debug, Parser)]
#[command(
    name = "hil-sim",
    version,
    about = "Hardware-in-the-loop simulator of the Apache head"
)]
struct Cli {
    /// Scene file (TOML), or `paper-lab` for the built-in reference scene.
    #[arg(long)]
    scene: String,
    /// Warn whenever the simulation falls more than 5 ms behind the wall clock.
    #[arg(long)]
    realtime: bool,
    /// Fault configuration (TOML, or JSON if the name ends in .json).
    #[arg(long)]
    faults: Option<PathBuf>,
    /// Master seed of every random stream (noise, plant, faults).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Probe the noise-free centre ray at PAN TILT (degrees) and exit.
    #[arg(long, num_args = 2, value_names = ["PAN", "TILT"], allow_negative_numbers = true, value_parser = apache_host::args::angle)]
    probe: Option<Vec<f64>>,
    /// Print the probe as one JSON object.
    #[arg(long)]
    json: bool,
    /// Render the synthetic camera views of the scene (depth, RGB, labels, thermal and
    /// calibration files) into DIR, print their paths as JSON and exit.
    #[arg(long, value_name = "DIR")]
    render: Option<PathBuf>,
    /// Also bridge the PTU's CAN bus to this SocketCAN interface (e.g. vcan0; Linux only).
    #[arg(long, value_name = "IFACE")]
    vcan: Option<String>,
    /// The PTU link's key (64 hex digits), provisioned into the simulated firmware: it then
    /// runs only frames the daemon signed with the same key (`ptu_link.key_file`).
    #[arg(long, value_name = "FILE")]
    ptu_key_file: Option<PathBuf>,
    /// Write the PTU's true pose to FILE at every simulated millisecond, one CSV line
    /// `time_s,pan_deg,tilt_deg` (flushed every 100 ms).
    #[arg(long, value_name = "FILE")]
    pose_log: Option<PathBuf>,
}

fn load_scene(arg: &str) -> Result<Scene> {
    if arg == "paper-lab" {
        return Ok(Scene::paper_lab());
    }
    Scene::load(arg).with_context(|| format!("loading scene {arg}"))
}

fn probe(scene: &Scene, pan: f64, tilt: f64, json: bool) -> Result<()> {
    if !(pan.is_finite() && tilt.is_finite()) {
        bail!("--probe needs finite angles");
    }
    let p = scene.probe(pan, tilt, DEFAULT_MAX_RANGE_M);
    let hit = p.hit.map_or("none", |h| h.kind.name());
    let mut out = std::io::stdout().lock();
    if json {
        let v = serde_json::json!({
            "range_m": p.hit.map(|h| h.range_m),
            "hit": hit,
            "column_ppm_m": p.column_ppm_m,
        });
        writeln!(out, "{v}")?;
    } else {
        match p.hit {
            Some(h) => writeln!(
                out,
                "pan {pan}° tilt {tilt}°: {hit} #{} at {:.4} m, column {:.2} ppm·m",
                h.object, h.range_m, p.column_ppm_m
            )?,
            None => writeln!(
                out,
                "pan {pan}° tilt {tilt}°: no surface within {DEFAULT_MAX_RANGE_M} m, column {:.2} ppm·m",
                p.column_ppm_m
            )?,
        }
    }
    out.flush()?;
    Ok(())
}

fn render(scene: &Scene, dir: &std::path::Path, seed: u64) -> Result<()> {
    use apache_hil_sim::render::{render_scene, RenderConfig};
    let cfg = RenderConfig {
        seed,
        ..RenderConfig::default()
    };
    let out = render_scene(scene, dir, &cfg)
        .with_context(|| format!("rendering into {}", dir.display()))?;
    let views: Vec<_> = out
        .views
        .iter()
        .map(|v| {
            serde_json::json!({
                "pan_deg": v.pose.pan_deg, "tilt_deg": v.pose.tilt_deg,
                "depth": v.depth, "rgb": v.rgb, "labels": v.labels,
                "thermal": v.thermal, "pose": v.pose_file,
            })
        })
        .collect();
    let v = serde_json::json!({
        "depth_camera": out.depth_camera,
        "thermal_camera": out.thermal_camera,
        "extrinsics": out.extrinsics,
        "views": views,
    });
    let mut stdout = std::io::stdout().lock();
    writeln!(stdout, "{v}")?;
    stdout.flush()?;
    Ok(())
}

fn run(scene: Scene, cli: &Cli) -> Result<()> {
    let faults = match &cli.faults {
        Some(path) => FaultConfig::load(path).context("loading the fault configuration")?,
        None => FaultConfig::default(),
    };
    let mut cfg = WorldConfig {
        seed: cli.seed,
        faults,
        ..WorldConfig::default()
    };
    if let Some(path) = &cli.ptu_key_file {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading the PTU key file {}", path.display()))?;
        let key = apache_protocol::sign::Key::from_hex(&text)
            .with_context(|| format!("PTU key file {}", path.display()))?;
        cfg.ptu.provision_key(&key);
    }
    let pose_log = match &cli.pose_log {
        Some(path) => Some(
            std::fs::File::create(path)
                .with_context(|| format!("creating the pose log {}", path.display()))?,
        ),
        None => None,
    };
    let world = World::try_new(scene, cfg).context("building the simulated world")?;
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting tokio")?;
    let warn_lag = cli.realtime.then(|| Duration::from_millis(5));
    let vcan = cli.vcan.clone();
    rt.block_on(async move {
        let (sim, mut runner) = ports::pty(
            world,
            PtyConfig {
                warn_lag,
                ..PtyConfig::default()
            },
        )
        .context("creating the pseudo-terminals")?;
        if let Some(f) = pose_log {
            runner = runner.with_pose_log(Box::new(f));
        }
        tokio::spawn(runner.run());
        let control = sim.control.clone();
        let mut usr1 =
            tokio::signal::unix::signal(tokio::signal::unix::SignalKind::user_defined1())
                .context("installing the SIGUSR1 handler")?;
        tokio::spawn(async move {
            while usr1.recv().await.is_some() {
                let n = control.with(|w| {
                    w.ptu.reset();
                    w.ptu.resets()
                });
                tracing::info!(resets = n, "PTU firmware reset (SIGUSR1)");
            }
        });
        let mut out = std::io::stdout().lock();
        writeln!(out, "{}", serde_json::to_string(&sim.paths)?)?;
        out.flush()?;
        drop(out);
        tracing::info!(paths = ?sim.paths, "simulator running");
        let bridge = async {
            match &vcan {
                Some(iface) => ports::bridge_socketcan(sim.can, iface)
                    .await
                    .map_err(anyhow::Error::from),
                // Keep the bus ends alive; nothing outside the process uses them.
                None => std::future::pending().await,
            }
        };
        tokio::select! {
            r = tokio::signal::ctrl_c() => r.context("waiting for Ctrl-C")?,
            r = bridge => r.context("CAN bridge")?,
        }
        tracing::info!(sim_s = sim.control.time_s(), "stopping");
        Ok(())
    })
}

fn main() -> Result<()> {
    // Errors only unless RUST_LOG says otherwise: the e2e harness and people running the
    // simulator by hand ask for more when they want it.
    apache_host::init_tracing("error");
    let cli = Cli::parse();
    let scene = load_scene(&cli.scene)?;
    if let Some(dir) = &cli.render {
        return render(&scene, dir, cli.seed);
    }
    match &cli.probe {
        Some(v) => match v.as_slice() {
            [pan, tilt] => probe(&scene, *pan, *tilt, cli.json),
            _ => bail!("--probe takes PAN and TILT"),
        },
        None => run(scene, &cli),
    }
}
