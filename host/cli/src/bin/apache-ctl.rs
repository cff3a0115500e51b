//! `apache-ctl`: the mission planner's client of the head daemon, for people and scripts.
//!
//! Talks the planner link over a serial port (`--port`, e.g. the PTY `apache-head run
//! --planner-serial pty` printed) or TCP (`--tcp`). Readable tables by default, one JSON
//! object per command with `--json`. Exit codes: 0 success, 1 the job failed or was aborted,
//! 2 the link failed (cannot open, closed, timeout), 3 the daemon refused the request (Nack).

use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{bail, Context};
use apache_client::{pan_tilt, ClientError, PlannerClient};
use apache_protocol::planner::{
    ConfirmRequest, Event, HeadFault, HeadState, InspectionRequest, JobState, JobSummary,
    LineParams, ReportPart, RiskParams, Strategy, Window,
};
use apache_protocol::units::{deg_to_umdeg, mdeg_to_deg, wire_to_ppm_m};
use clap::{Parser, Subcommand, ValueEnum};
use serde_json::{json, Value};

/// Client of the Apache head daemon's planner link.
#[derive(Parser, Debug)]
#[command(name = "apache-ctl", version)]
struct Cli {
    /// Serial port of the planner link (e.g. the PTY printed by `apache-head run`).
    #[arg(long, required_unless_present = "tcp", conflicts_with = "tcp")]
    port: Option<PathBuf>,
    /// Baud rate of the serial port.
    #[arg(long, default_value_t = 115_200)]
    baud: u32,
    /// TCP address of the planner link instead of a serial port (development).
    #[arg(long)]
    tcp: Option<String>,
    /// Print one JSON object on stdout instead of tables.
    #[arg(long, global = true)]
    json: bool,
    /// Request timeout, seconds.
    #[arg(long, default_value_t = 5.0)]
    timeout: f64,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
#[command(allow_negative_numbers = true)]
enum Command {
    /// State, pose, faults and current job.
    Status,
    /// Home the PTU.
    Home,
    /// Point the head.
    #[command(allow_negative_numbers = true)]
    Goto {
        /// Pan, degrees (positive = left).
        pan: f64,
        /// Tilt, degrees (positive = up).
        tilt: f64,
        /// Speed, degrees per second (default: full speed).
        #[arg(long, default_value_t = 0.0)]
        speed: f64,
    },
    /// Run an inspection job and wait for its report.
    Inspect(InspectArgs),
    /// Run a confirming gas scan around a suspected leak.
    #[command(allow_negative_numbers = true)]
    Confirm {
        /// Pan of the suspected leak, degrees.
        #[arg(required_unless_present = "candidates", conflicts_with = "candidates")]
        pan: Option<f64>,
        /// Tilt of the suspected leak, degrees.
        #[arg(required_unless_present = "candidates")]
        tilt: Option<f64>,
        /// Candidates file (`apache-head project --candidates`, or a demo's
        /// thermal/candidates.json): one confirm job per candidate, in order.
        #[arg(long)]
        candidates: Option<PathBuf>,
        /// Half-width of the scanned window, degrees (default: the daemon's).
        #[arg(long, default_value_t = 0.0)]
        radius: f64,
        /// Job id (default: one above the highest the daemon lists).
        #[arg(long)]
        job: Option<u32>,
        /// Return once the job started.
        #[arg(long)]
        no_wait: bool,
    },
    /// Fetch a job's report (and its pictures with --out).
    Report {
        /// The job.
        job: u32,
        /// Directory receiving report.json, gas.png and (risk jobs) risk.png.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// List the daemon's jobs.
    Jobs,
    /// Controlled stop of all motion (pauses a running job).
    Stop,
    /// Emergency stop.
    Estop,
    /// Leave the emergency stop.
    Clear,
    /// Resume a paused or interrupted job and wait for it.
    Resume {
        /// The job.
        job: u32,
        /// Return once the daemon accepted.
        #[arg(long)]
        no_wait: bool,
    },
    /// Abort a job.
    Abort {
        /// The job.
        job: u32,
    },
}

#[derive(clap::Args, Debug)]
struct InspectArgs {
    /// Scan strategy.
    #[arg(long, value_enum, default_value_t = StrategyArg::Risk)]
    strategy: StrategyArg,
    /// Window PAN0,PAN1,TILT0,TILT1 in degrees.
    #[arg(long, value_parser = parse_window, default_value = "-25,25,-25,25", allow_hyphen_values = true)]
    window: [f64; 4],
    /// Line spacing, degrees (raster; high-risk regions for risk). Default: the planner's.
    #[arg(long)]
    spacing: Option<f64>,
    /// Sweep velocity, degrees per second (raster; high-risk regions for risk).
    #[arg(long)]
    velocity: Option<f64>,
    /// Grid step of the depth scan, degrees (default: the daemon's).
    #[arg(long, default_value_t = 0.0)]
    depth_resolution: f64,
    /// Job id (default: one above the highest the daemon lists).
    #[arg(long)]
    job: Option<u32>,
    /// Return once the job started.
    #[arg(long)]
    no_wait: bool,
}

#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
enum StrategyArg {
    /// Plain boustrophedon raster.
    Raster,
    /// Depth scan, risk regions, regional rasters.
    Risk,
}

fn parse_window(s: &str) -> Result<[f64; 4], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| format!("window must be PAN0,PAN1,TILT0,TILT1 in degrees: {e}"))?;
    let [p0, p1, t0, t1] = v[..] else {
        return Err("window must be four numbers: PAN0,PAN1,TILT0,TILT1".into());
    };
    if !(p0 < p1 && t0 < t1) {
        return Err("window needs PAN0 < PAN1 and TILT0 < TILT1".into());
    }
    Ok([p0, p1, t0, t1])
}

/// How the process ends; maps errors to the documented exit codes.
fn exit_code(e: &anyhow::Error) -> u8 {
    match e.downcast_ref::<ClientError>() {
        Some(ClientError::Nack { .. }) => 3,
        Some(ClientError::Unexpected { .. } | ClientError::UnknownJob(_)) => 1,
        Some(_) => 2,
        None if e.downcast_ref::<LinkOpenError>().is_some() => 2,
        None => 1,
    }
}

#[derive(Debug, thiserror::Error)]
#[error("{0}")]
struct LinkOpenError(String);

fn main() -> ExitCode {
    let cli = Cli::parse();
    apache_host::init_tracing("warn");
    let rt = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("apache-ctl: cannot start the runtime: {e}");
            return ExitCode::from(1);
        }
    };
    let json = cli.json;
    match rt.block_on(run(cli)) {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            let (msg, nack) = match e.downcast_ref::<ClientError>() {
                Some(ClientError::Nack { code, detail }) => (
                    format!("the daemon refused: {code:?}: {detail}"),
                    Some(format!("{code:?}")),
                ),
                _ => (format!("{e:#}"), None),
            };
            eprintln!("apache-ctl: {msg}");
            if json {
                // Scripts get the failure on stdout too, as the one JSON object.
                print_json(&json!({ "error": msg, "nack": nack, "exit_code": exit_code(&e) }));
            }
            ExitCode::from(exit_code(&e))
        }
    }
}

async fn connect(cli: &Cli) -> anyhow::Result<PlannerClient> {
    let timeout = Duration::try_from_secs_f64(cli.timeout)
        .ok()
        .filter(|t| !t.is_zero())
        .context("--timeout must be a positive number of seconds")?;
    if let Some(addr) = &cli.tcp {
        let s = tokio::net::TcpStream::connect(addr)
            .await
            .map_err(|e| LinkOpenError(format!("cannot connect to {addr}: {e}")))?;
        return Ok(PlannerClient::with_timeout(s, timeout));
    }
    let Some(port) = &cli.port else {
        bail!("give --port PATH or --tcp ADDR");
    };
    let path = port.to_string_lossy().into_owned();
    let s = tokio_serial::SerialStream::open(&tokio_serial::new(&path, cli.baud))
        .map_err(|e| LinkOpenError(format!("cannot open {path}: {e}")))?;
    Ok(PlannerClient::with_timeout(s, timeout))
}

async fn run(cli: Cli) -> anyhow::Result<u8> {
    let client = connect(&cli).await?;
    let json = cli.json;
    match cli.command {
        Command::Status => {
            let s = client.status().await?;
            let faults = fault_names(s.faults);
            if json {
                print_json(&json!({
                    "state": state_name(s.state),
                    "pan_deg": mdeg_to_deg(s.pose.pan),
                    "tilt_deg": mdeg_to_deg(s.pose.tilt),
                    "homed": s.homed,
                    "faults": faults,
                    "job": s.job,
                }));
            } else {
                let job = s.job.map_or("-".to_owned(), |j| j.to_string());
                let faults = if faults.is_empty() {
                    "none".to_owned()
                } else {
                    faults.join(", ")
                };
                println!("state   {}", state_name(s.state));
                println!(
                    "pose    pan {:8.3}°  tilt {:8.3}°",
                    mdeg_to_deg(s.pose.pan),
                    mdeg_to_deg(s.pose.tilt)
                );
                println!("homed   {}", if s.homed { "yes" } else { "no" });
                println!("faults  {faults}");
                println!("job     {job}");
            }
            Ok(0)
        }
        Command::Home => {
            client.home().await?;
            ok(json, "homing")
        }
        Command::Goto { pan, tilt, speed } => {
            client.goto(pan, tilt, speed).await?;
            ok(json, "moving")
        }
        Command::Stop => {
            client.stop().await?;
            ok(json, "stopped")
        }
        Command::Estop => {
            client.estop().await?;
            ok(json, "emergency stop latched")
        }
        Command::Clear => {
            client.clear_estop().await?;
            ok(json, "emergency stop cleared")
        }
        Command::Abort { job } => {
            client.abort(job).await?;
            ok(json, "aborted")
        }
        Command::Jobs => {
            let jobs = client.list_jobs().await?;
            if json {
                let list: Vec<Value> = jobs.iter().map(job_json).collect();
                print_json(&json!({ "jobs": list }));
            } else if jobs.is_empty() {
                println!("no jobs");
            } else {
                println!(
                    "{:>8}  {:<10} {:>9} {:>6}",
                    "job", "state", "readings", "leaks"
                );
                for j in &jobs {
                    println!(
                        "{:>8}  {:<10} {:>9} {:>6}",
                        j.job_id,
                        job_state_name(j.state),
                        j.readings,
                        j.leaks
                    );
                }
            }
            Ok(0)
        }
        Command::Inspect(args) => {
            let spacing = args.spacing.map(deg_to_umdeg);
            let velocity = args.velocity.map(deg_to_umdeg);
            let strategy = match args.strategy {
                StrategyArg::Raster => {
                    let d = apache_analysis::planning::PlannerConfig::default().high;
                    Strategy::Raster(LineParams {
                        spacing: spacing.unwrap_or(deg_to_umdeg(d.spacing_deg)),
                        velocity: velocity.unwrap_or(deg_to_umdeg(d.velocity_deg_s)),
                    })
                }
                StrategyArg::Risk => {
                    let high = match (spacing, velocity) {
                        (None, None) => None,
                        (s, v) => {
                            let d = apache_analysis::planning::PlannerConfig::default().high;
                            Some(LineParams {
                                spacing: s.unwrap_or(deg_to_umdeg(d.spacing_deg)),
                                velocity: v.unwrap_or(deg_to_umdeg(d.velocity_deg_s)),
                            })
                        }
                    };
                    Strategy::RiskBased(RiskParams {
                        high,
                        adaptive: true,
                        ..RiskParams::default()
                    })
                }
            };
            let [p0, p1, t0, t1] = args.window;
            let job_id = match args.job {
                Some(j) => j,
                None => next_job_id(&client).await?,
            };
            let req = InspectionRequest {
                job_id,
                window: Window {
                    min: pan_tilt(p0, t0),
                    max: pan_tilt(p1, t1),
                },
                strategy,
                depth_resolution: deg_to_umdeg(args.depth_resolution),
            };
            let events = client.subscribe();
            let job = client.inspect(req).await?;
            finish_job(&client, job, events, args.no_wait, json).await
        }
        Command::Confirm {
            pan,
            tilt,
            candidates,
            radius,
            job,
            no_wait,
        } => {
            if let Some(path) = candidates {
                if no_wait {
                    bail!("--candidates runs the jobs one after another; it cannot --no-wait");
                }
                let list = read_candidates(&path)?;
                return confirm_candidates(&client, &list, radius, job, json).await;
            }
            let (Some(pan), Some(tilt)) = (pan, tilt) else {
                bail!("give PAN TILT or --candidates FILE");
            };
            let job_id = match job {
                Some(j) => j,
                None => next_job_id(&client).await?,
            };
            let events = client.subscribe();
            let job = client
                .confirm(confirm_request(job_id, pan, tilt, radius))
                .await?;
            finish_job(&client, job, events, no_wait, json).await
        }
        Command::Resume { job, no_wait } => {
            let events = client.subscribe();
            client.resume(job).await?;
            finish_job(&client, job, events, no_wait, json).await
        }
        Command::Report { job, out } => {
            let report = fetch_report_json(&client, job).await?;
            if let Some(dir) = &out {
                save_report(&client, job, &report, dir).await?;
            }
            if json {
                print_json(&report);
            } else {
                print_report(&report);
                if let Some(dir) = &out {
                    println!("saved to {}", dir.display());
                }
            }
            Ok(0)
        }
    }
}

/// A confirm job around `pan`/`tilt` (degrees) of half-width `radius` (degrees, 0 = the
/// daemon's default).
fn confirm_request(job_id: u32, pan: f64, tilt: f64, radius: f64) -> ConfirmRequest {
    ConfirmRequest {
        job_id,
        center: pan_tilt(pan, tilt),
        radius: deg_to_umdeg(radius),
    }
}

/// Head-frame pan/tilt (degrees) of every candidate in a candidates file: an object with a
/// `candidates` array (or a demo.json, whose `thermal.candidates` is used), or a bare array.
fn read_candidates(path: &std::path::Path) -> anyhow::Result<Vec<[f64; 2]>> {
    let file = apache_client::CandidatesFile::read(path)?;
    Ok(file
        .candidates
        .iter()
        .map(|c| [c.pan_deg, c.tilt_deg])
        .collect())
}

/// One confirm job per candidate, each waited for; prints whether each was confirmed.
/// Exit code 0 when every job completed (confirmed or not), 1 when one did not.
async fn confirm_candidates(
    client: &PlannerClient,
    list: &[[f64; 2]],
    radius: f64,
    first_job: Option<u32>,
    json: bool,
) -> anyhow::Result<u8> {
    let rows = run_confirms(client, list, radius, first_job).await?;
    if json {
        print_json(&json!({ "candidates": rows }));
    } else if rows.is_empty() {
        println!("no candidates in the file: nothing to confirm");
    } else {
        println!(
            "{:>8} {:>9} {:>9} {:<8} {:>9} {:>11}",
            "job", "pan °", "tilt °", "state", "confirmed", "peak ppm·m"
        );
        for r in &rows {
            let f = |k: &str| r[k].as_f64().unwrap_or(f64::NAN);
            println!(
                "{:>8} {:>9.2} {:>9.2} {:<8} {:>9} {:>11.0}",
                r["job_id"],
                f("pan_deg"),
                f("tilt_deg"),
                r["state"].as_str().unwrap_or("?"),
                if r["confirmed"] == true { "yes" } else { "no" },
                f("peak_ppm_m")
            );
        }
    }
    Ok(if rows.iter().all(|r| r["state"] == "done") {
        0
    } else {
        1
    })
}

/// Runs the confirm jobs in order; one JSON row per candidate.
async fn run_confirms(
    client: &PlannerClient,
    list: &[[f64; 2]],
    radius: f64,
    first_job: Option<u32>,
) -> anyhow::Result<Vec<Value>> {
    let mut job_id = match first_job {
        Some(j) => j,
        None => next_job_id(client).await?,
    };
    let mut rows = Vec::new();
    for &[pan, tilt] in list {
        let job = client
            .confirm(confirm_request(job_id, pan, tilt, radius))
            .await?;
        let summary = client
            .wait_job_done(job, Duration::from_millis(500))
            .await?;
        let report = fetch_report_json(client, job).await.ok();
        let done = summary.state == JobState::Done;
        let r = report.as_ref();
        let confirmed = done
            && r.and_then(|r| r.get("confirmed"))
                .and_then(Value::as_bool)
                .unwrap_or(false);
        let peak = r
            .and_then(|r| r.get("peak_ppm_m"))
            .and_then(Value::as_f64)
            .unwrap_or(0.0);
        rows.push(json!({
            "job_id": job,
            "pan_deg": pan,
            "tilt_deg": tilt,
            "state": job_state_name(summary.state),
            "confirmed": confirmed,
            "peak_ppm_m": peak,
        }));
        job_id = job_id
            .checked_add(1)
            .context("job ids exhausted; pass a lower --job")?;
    }
    Ok(rows)
}

fn ok(json: bool, what: &str) -> anyhow::Result<u8> {
    if json {
        print_json(&json!({ "ok": true }));
    } else {
        println!("{what}");
    }
    Ok(0)
}

fn print_json(v: &Value) {
    println!("{v}");
}

async fn next_job_id(client: &PlannerClient) -> anyhow::Result<u32> {
    let jobs = client.list_jobs().await?;
    let max = jobs.iter().map(|j| j.job_id).max().unwrap_or(0);
    max.checked_add(1)
        .context("the daemon lists job id u32::MAX; pass --job")
}

/// Waits for the job (progress bar on a terminal), then prints its summary and report.
async fn finish_job(
    client: &PlannerClient,
    job: u32,
    mut events: tokio::sync::broadcast::Receiver<Event>,
    no_wait: bool,
    json: bool,
) -> anyhow::Result<u8> {
    if no_wait {
        if json {
            print_json(&json!({ "job_id": job, "state": "running" }));
        } else {
            println!("job {job} started");
        }
        return Ok(0);
    }
    let bar = (!json && std::io::stderr().is_terminal()).then(|| {
        let bar = indicatif::ProgressBar::new(1);
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{spinner} job {prefix} {msg:<28} [{bar:30}] {pos}/{len} ({elapsed})",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
            .progress_chars("=> "),
        );
        bar.set_prefix(job.to_string());
        bar.enable_steady_tick(Duration::from_millis(200));
        bar
    });
    let watch = async {
        let (mut readings, mut leaks) = (0u64, 0u64);
        let mut phase = HeadState::Idle;
        loop {
            let Ok(ev) = events.recv().await else {
                // Lagged or closed: the poll in wait_job_done decides; keep the bar alive.
                if !client.is_open() {
                    return;
                }
                continue;
            };
            let Some(bar) = &bar else { continue };
            match ev {
                Event::Progress {
                    job_id,
                    phase: p,
                    done,
                    total,
                } if job_id == job => {
                    phase = p;
                    bar.set_length(u64::from(total.max(1)));
                    bar.set_position(u64::from(done));
                }
                Event::GasReading { job_id, .. } if job_id == job => readings += 1,
                Event::LeakFound {
                    job_id,
                    pose,
                    peak_ppm_m_x10,
                    ..
                } if job_id == job => {
                    leaks += 1;
                    bar.println(format!(
                        "leak at pan {:.2}° tilt {:.2}°, {:.0} ppm·m",
                        mdeg_to_deg(pose.pan),
                        mdeg_to_deg(pose.tilt),
                        wire_to_ppm_m(peak_ppm_m_x10)
                    ));
                }
                Event::Fault { code, detail } => {
                    bar.println(format!("fault {code:?}: {detail}"));
                }
                _ => {}
            }
            bar.set_message(format!(
                "{} {readings} readings {leaks} leaks",
                state_name(phase)
            ));
        }
    };
    let summary = tokio::select! {
        r = client.wait_job_done(job, Duration::from_millis(500)) => r?,
        _ = watch => return Err(ClientError::Closed.into()),
    };
    if let Some(bar) = &bar {
        bar.finish_and_clear();
    }
    let report = if summary.state == JobState::Done || summary.state == JobState::Failed {
        fetch_report_json(client, job).await.ok()
    } else {
        None
    };
    if json {
        let mut v = job_json(&summary);
        v["report"] = report.clone().unwrap_or(Value::Null);
        print_json(&v);
    } else {
        println!(
            "job {} {}: {} readings, {} leaks",
            summary.job_id,
            job_state_name(summary.state),
            summary.readings,
            summary.leaks
        );
        if let Some(r) = &report {
            print_report(r);
        }
    }
    Ok(if summary.state == JobState::Done {
        0
    } else {
        1
    })
}

async fn fetch_report_json(client: &PlannerClient, job: u32) -> anyhow::Result<Value> {
    let bytes = client.fetch_report(job, ReportPart::Json).await?;
    serde_json::from_slice(&bytes).with_context(|| format!("report of job {job} is not JSON"))
}

async fn save_report(
    client: &PlannerClient,
    job: u32,
    report: &Value,
    dir: &std::path::Path,
) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let text = serde_json::to_string_pretty(report)?;
    std::fs::write(dir.join("report.json"), text)
        .with_context(|| format!("cannot write {}", dir.join("report.json").display()))?;
    for (part, name) in [
        (ReportPart::GasImage, "gas.png"),
        (ReportPart::RiskMap, "risk.png"),
    ] {
        match client.fetch_report(job, part).await {
            Ok(bytes) => std::fs::write(dir.join(name), bytes)
                .with_context(|| format!("cannot write {}", dir.join(name).display()))?,
            // Raster jobs have no risk map; the daemon says so with a Nack.
            Err(ClientError::Nack { .. }) => {}
            Err(e) => return Err(e.into()),
        }
    }
    Ok(())
}

fn print_report(r: &Value) {
    let f = |k: &str| r.get(k).and_then(Value::as_f64);
    let s = |k: &str| r.get(k).and_then(Value::as_str).unwrap_or("?");
    println!(
        "strategy {}   state {}   samples {}",
        s("strategy"),
        s("state"),
        r.get("samples").and_then(Value::as_u64).unwrap_or(0)
    );
    if let Some(t) = f("scan_time_s") {
        print!("gas scan {t:.1} s");
        match f("depth_scan_time_s") {
            Some(d) if d > 0.0 => println!("   depth scan {d:.1} s"),
            _ => println!(),
        }
    }
    let leaks = r
        .get("leaks")
        .and_then(Value::as_array)
        .cloned()
        .unwrap_or_default();
    if leaks.is_empty() {
        println!("no leaks found");
        return;
    }
    println!(
        "{:>4} {:>9} {:>9} {:>11}  position (world, m)",
        "leak", "pan °", "tilt °", "peak ppm·m"
    );
    for (i, l) in leaks.iter().enumerate() {
        let g = |k: &str| l.get(k).and_then(Value::as_f64).unwrap_or(f64::NAN);
        let pos = match l.get("position_m").and_then(Value::as_array) {
            Some(p) => {
                let c: Vec<String> = p
                    .iter()
                    .map(|x| format!("{:.2}", x.as_f64().unwrap_or(f64::NAN)))
                    .collect();
                format!("({})", c.join(", "))
            }
            None => "unknown".to_owned(),
        };
        println!(
            "{:>4} {:>9.2} {:>9.2} {:>11.0}  {pos}",
            i + 1,
            g("pan_deg"),
            g("tilt_deg"),
            g("peak_ppm_m")
        );
    }
}

fn job_json(j: &JobSummary) -> Value {
    json!({
        "job_id": j.job_id,
        "state": job_state_name(j.state),
        "readings": j.readings,
        "leaks": j.leaks,
    })
}

fn state_name(s: HeadState) -> &'static str {
    match s {
        HeadState::Idle => "idle",
        HeadState::Homing => "homing",
        HeadState::DepthScan => "depth_scan",
        HeadState::Planning => "planning",
        HeadState::GasScan => "gas_scan",
        HeadState::Paused => "paused",
        HeadState::Fault => "fault",
        HeadState::EStop => "estop",
    }
}

fn job_state_name(s: JobState) -> &'static str {
    match s {
        JobState::Running => "running",
        JobState::Resumable => "resumable",
        JobState::Done => "done",
        JobState::Aborted => "aborted",
        JobState::Failed => "failed",
    }
}

fn fault_names(bits: u32) -> Vec<String> {
    (1..=32u8)
        .map(HeadFault::from_u8)
        .filter(|f| bits & f.bit() != 0)
        .map(|f| match f {
            HeadFault::PtuLost => "ptu_lost".to_owned(),
            HeadFault::PtuFault => "ptu_fault".to_owned(),
            HeadFault::RmldLost => "rmld_lost".to_owned(),
            HeadFault::LrfLost => "lrf_lost".to_owned(),
            HeadFault::Journal => "journal".to_owned(),
            other => format!("fault_{}", other.to_u8()),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn write(name: &str, text: &str) -> PathBuf {
        let p = std::env::temp_dir().join(format!("apache-ctl-{name}-{}.json", std::process::id()));
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn candidates_files_in_every_accepted_shape() {
        let project = write(
            "project",
            r#"{"frame": "head", "candidates": [{"pan_deg": -2.5, "tilt_deg": -4.0, "delta_k": 3.0}]}"#,
        );
        assert_eq!(read_candidates(&project).unwrap(), vec![[-2.5, -4.0]]);
        let demo = write(
            "demo",
            r#"{"scene": "x", "thermal": {"candidates": [{"pan_deg": 1, "tilt_deg": 2}, {"pan_deg": 3, "tilt_deg": 4}]}}"#,
        );
        assert_eq!(
            read_candidates(&demo).unwrap(),
            vec![[1.0, 2.0], [3.0, 4.0]]
        );
        let bare = write("bare", r#"[]"#);
        assert!(read_candidates(&bare).unwrap().is_empty());
        for (name, text) in [
            ("nokey", r#"{"leaks": []}"#),
            ("notilt", r#"{"candidates": [{"pan_deg": 1}]}"#),
            ("nojson", "pan 1 tilt 2"),
        ] {
            let p = write(name, text);
            assert!(read_candidates(&p).is_err(), "{name}");
            std::fs::remove_file(p).ok();
        }
        for p in [project, demo, bare] {
            std::fs::remove_file(p).ok();
        }
        assert!(read_candidates(Path::new("/nonexistent/c.json")).is_err());
    }

    /// The paper-lab cell (seen at pan 5.57°, tilt −2.57°) is confirmed, an empty stretch of
    /// wall is not; against the in-process simulator and daemon, in paused time.
    #[test]
    fn confirms_the_cell_and_not_the_bare_wall() {
        use apache_daemon::devices::Devices;
        use apache_daemon::{Daemon, DaemonConfig};

        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .start_paused(true)
            .build()
            .unwrap();
        let dir = std::env::temp_dir().join(format!("apache-ctl-confirm-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let rows = rt.block_on(async {
            let scene = apache_hil_sim::scene::Scene::paper_lab();
            let mut cfg = DaemonConfig {
                data_dir: dir.clone(),
                ..DaemonConfig::default()
            };
            cfg.head.position_m = [0.0, 0.0, 1.0];
            cfg.journal_batch = 1000;
            let world = apache_hil_sim::world::World::new(scene, Default::default());
            let (sim, runner) = apache_hil_sim::ports::in_memory(world, Default::default());
            let jobs = async {
                let devices = Devices::from_streams(sim.ptu, sim.lrf, sim.rmld, &cfg);
                let daemon = Daemon::start(cfg, devices).await.unwrap();
                let (ours, theirs) = tokio::io::duplex(1 << 16);
                let link = daemon.serve_planner(theirs);
                let client = PlannerClient::with_timeout(ours, Duration::from_secs(60));
                while client.status().await.unwrap().faults != 0 {
                    tokio::time::sleep(Duration::from_millis(50)).await;
                }
                let rows = run_confirms(&client, &[[5.57, -2.57], [-12.0, 15.0]], 0.0, None)
                    .await
                    .unwrap();
                link.abort();
                daemon.shutdown().await;
                rows
            };
            tokio::select! {
                r = jobs => r,
                _ = runner.run() => panic!("the simulation stopped"),
            }
        });
        std::fs::remove_dir_all(&dir).ok();
        assert_eq!(rows.len(), 2, "{rows:?}");
        assert_eq!(rows[0]["job_id"], 1);
        assert_eq!(rows[1]["job_id"], 2);
        assert!(rows.iter().all(|r| r["state"] == "done"), "{rows:?}");
        assert_eq!(rows[0]["confirmed"], true, "{rows:?}");
        assert!(rows[0]["peak_ppm_m"].as_f64().unwrap() > 500.0, "{rows:?}");
        assert_eq!(rows[1]["confirmed"], false, "{rows:?}");
    }

    #[test]
    fn confirm_takes_positional_angles_or_a_file() {
        let c = Cli::try_parse_from(["apache-ctl", "--tcp", "x", "confirm", "-3.5", "2"]).unwrap();
        assert!(matches!(
            c.command,
            Command::Confirm { pan: Some(p), tilt: Some(t), candidates: None, .. } if p == -3.5 && t == 2.0
        ));
        let c = Cli::try_parse_from([
            "apache-ctl",
            "--tcp",
            "x",
            "confirm",
            "--candidates",
            "c.json",
        ])
        .unwrap();
        assert!(matches!(
            c.command,
            Command::Confirm {
                pan: None,
                candidates: Some(_),
                ..
            }
        ));
        assert!(Cli::try_parse_from(["apache-ctl", "--tcp", "x", "confirm"]).is_err());
        assert!(Cli::try_parse_from([
            "apache-ctl",
            "--tcp",
            "x",
            "confirm",
            "1",
            "2",
            "--candidates",
            "c"
        ])
        .is_err());
    }
}
