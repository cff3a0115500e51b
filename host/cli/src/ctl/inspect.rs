//! `apache-ctl inspect`: run an inspection job and wait for its report.

use apache_analysis::planning::PlannerConfig;
use apache_client::{pan_tilt, validate, ClientError, PlannerClient};
use apache_protocol::planner::{InspectionRequest, LineParams, RiskParams, Strategy, Window};
use clap::ValueEnum;

use crate::args;

use super::jobs::next_job_id;
use super::wait;

/// Arguments of `apache-ctl inspect`.
#[derive(clap::Args, Debug)]
pub struct InspectArgs {
    /// Scan strategy.
    #[arg(long, value_enum, default_value_t = StrategyArg::Risk)]
    pub strategy: StrategyArg,
    /// Window PAN0,PAN1,TILT0,TILT1 in degrees.
    #[arg(long, value_parser = args::window, default_value = "-25,25,-25,25", allow_hyphen_values = true)]
    pub window: [f64; 4],
    /// Line spacing, degrees (raster; high-risk regions for risk). Default: the planner's.
    #[arg(long, value_parser = args::positive)]
    pub spacing: Option<f64>,
    /// Sweep velocity, degrees per second (raster; high-risk regions for risk).
    #[arg(long, value_parser = args::positive)]
    pub velocity: Option<f64>,
    /// Grid step of the depth scan, degrees (default: the daemon's).
    #[arg(long, value_parser = args::positive)]
    pub depth_resolution: Option<f64>,
    /// The job id and how to wait for it.
    #[command(flatten)]
    pub wait: wait::JobWait,
}

/// `--strategy`.
#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum StrategyArg {
    /// Plain boustrophedon raster.
    Raster,
    /// Depth scan, risk regions, regional rasters.
    Risk,
}

/// The strategy the arguments ask for: unset line parameters take the planner's high-risk
/// defaults; a risk job without any keeps the daemon's own.
fn strategy(args: &InspectArgs) -> Result<Strategy, ClientError> {
    let given = args.spacing.is_some() || args.velocity.is_some();
    let d = PlannerConfig::default().high;
    let line = LineParams {
        spacing: validate::positive_rate("spacing", args.spacing.unwrap_or(d.spacing_deg))?,
        velocity: validate::positive_rate("velocity", args.velocity.unwrap_or(d.velocity_deg_s))?,
    };
    Ok(match args.strategy {
        StrategyArg::Raster => Strategy::Raster(line),
        StrategyArg::Risk => Strategy::RiskBased(RiskParams {
            high: given.then_some(line),
            adaptive: true,
            ..RiskParams::default()
        }),
    })
}

/// Runs `apache-ctl inspect`.
pub async fn run(client: &PlannerClient, args: InspectArgs, json: bool) -> anyhow::Result<u8> {
    let [p0, p1, t0, t1] = args.window;
    let job_id = match args.wait.job {
        Some(j) => j,
        None => next_job_id(client).await?,
    };
    let req = InspectionRequest {
        job_id,
        window: Window {
            min: pan_tilt(p0, t0)?,
            max: pan_tilt(p1, t1)?,
        },
        strategy: strategy(&args)?,
        // 0 on the wire asks for the daemon's depth resolution.
        depth_resolution: match args.depth_resolution {
            Some(d) => validate::positive_rate("depth resolution", d)?,
            None => 0,
        },
    };
    let events = client.subscribe();
    let job = client.inspect(req).await?;
    let finish = wait::finish_job(client, job, events, args.wait.no_wait, json);
    wait::stop_on_interrupt(client, args.wait.detach, finish).await
}
