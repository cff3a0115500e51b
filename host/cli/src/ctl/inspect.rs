//! `apache-ctl inspect`: run an inspection job and wait for its report.

use apache_analysis::planning::PlannerConfig;
use apache_client::{pan_tilt, PlannerClient};
use apache_protocol::planner::{InspectionRequest, LineParams, RiskParams, Strategy, Window};
use apache_protocol::units::deg_to_umdeg;
use clap::ValueEnum;

use super::jobs::next_job_id;
use super::wait;

/// Arguments of `apache-ctl inspect`.
#[derive(clap::Args, Debug)]
pub struct InspectArgs {
    /// Scan strategy.
    #[arg(long, value_enum, default_value_t = StrategyArg::Risk)]
    pub strategy: StrategyArg,
    /// Window PAN0,PAN1,TILT0,TILT1 in degrees.
    #[arg(long, value_parser = parse_window, default_value = "-25,25,-25,25", allow_hyphen_values = true)]
    pub window: [f64; 4],
    /// Line spacing, degrees (raster; high-risk regions for risk). Default: the planner's.
    #[arg(long)]
    pub spacing: Option<f64>,
    /// Sweep velocity, degrees per second (raster; high-risk regions for risk).
    #[arg(long)]
    pub velocity: Option<f64>,
    /// Grid step of the depth scan, degrees (default: the daemon's).
    #[arg(long, default_value_t = 0.0)]
    pub depth_resolution: f64,
    /// Job id (default: one above the highest the daemon lists).
    #[arg(long)]
    pub job: Option<u32>,
    /// Return once the job started.
    #[arg(long)]
    pub no_wait: bool,
    /// Ctrl-C while waiting leaves the job running (by default it stops the motion and
    /// pauses the job before exiting).
    #[arg(long)]
    pub detach: bool,
}

/// `--strategy`.
#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum StrategyArg {
    /// Plain boustrophedon raster.
    Raster,
    /// Depth scan, risk regions, regional rasters.
    Risk,
}

/// Parses `--window PAN0,PAN1,TILT0,TILT1` (degrees).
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

/// The strategy the arguments ask for: unset line parameters take the planner's high-risk
/// defaults; a risk job without any keeps the daemon's own.
fn strategy(args: &InspectArgs) -> Strategy {
    let spacing = args.spacing.map(deg_to_umdeg);
    let velocity = args.velocity.map(deg_to_umdeg);
    let line = |s: Option<u32>, v: Option<u32>| {
        let d = PlannerConfig::default().high;
        LineParams {
            spacing: s.unwrap_or(deg_to_umdeg(d.spacing_deg)),
            velocity: v.unwrap_or(deg_to_umdeg(d.velocity_deg_s)),
        }
    };
    match args.strategy {
        StrategyArg::Raster => Strategy::Raster(line(spacing, velocity)),
        StrategyArg::Risk => {
            let high = match (spacing, velocity) {
                (None, None) => None,
                (s, v) => Some(line(s, v)),
            };
            Strategy::RiskBased(RiskParams {
                high,
                adaptive: true,
                ..RiskParams::default()
            })
        }
    }
}

/// Runs `apache-ctl inspect`.
pub async fn run(client: &PlannerClient, args: InspectArgs, json: bool) -> anyhow::Result<u8> {
    let [p0, p1, t0, t1] = args.window;
    let job_id = match args.job {
        Some(j) => j,
        None => next_job_id(client).await?,
    };
    let req = InspectionRequest {
        job_id,
        window: Window {
            min: pan_tilt(p0, t0),
            max: pan_tilt(p1, t1),
        },
        strategy: strategy(&args),
        depth_resolution: deg_to_umdeg(args.depth_resolution),
    };
    let events = client.subscribe();
    let job = client.inspect(req).await?;
    let finish = wait::finish_job(client, job, events, args.no_wait, json);
    wait::stop_on_interrupt(client, args.detach, finish).await
}
