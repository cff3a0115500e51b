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
    /// Where the head stands for this job, X,Y,Z,YAW_DEG: the world position of the PTU
    /// axes in metres and the world heading of pan = 0 in degrees (a robot's inspection
    /// point). Default: the daemon's configured `[head]`. Leaks seen from two poses at
    /// least `triangulation.min_baseline_m` apart are triangulated in the report.
    #[arg(long, value_name = "X,Y,Z,YAW_DEG", value_parser = args::head_pose, allow_hyphen_values = true)]
    pub head_pose: Option<[f64; 4]>,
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
    let head = args
        .head_pose
        .map(|[x, y, z, yaw]| validate::head_pose([x, y, z], yaw))
        .transpose()?;
    let events = client.subscribe();
    let job = client.inspect_at(req, head).await?;
    let finish = wait::finish_job(client, job, events, args.wait.no_wait, json);
    wait::stop_on_interrupt(client, args.wait.detach, finish).await
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::super::{Cli, Command};

    fn inspect(args: &[&str]) -> Result<super::InspectArgs, clap::Error> {
        let full = ["apache-ctl", "--tcp", "127.0.0.1:9", "inspect"];
        let cli = Cli::try_parse_from(full.iter().chain(args))?;
        match cli.command {
            Command::Inspect(a) => Ok(a),
            other => panic!("not inspect: {other:?}"),
        }
    }

    #[test]
    fn head_pose_parses_as_metres_and_degrees() {
        let a = inspect(&["--head-pose", "0,-2,1,40"]).unwrap();
        assert_eq!(a.head_pose, Some([0.0, -2.0, 1.0, 40.0]));
        let a = inspect(&["--head-pose=-1.5,2.25,0.8,-90", "--strategy", "raster"]).unwrap();
        assert_eq!(a.head_pose, Some([-1.5, 2.25, 0.8, -90.0]));
        assert_eq!(inspect(&[]).unwrap().head_pose, None);
    }

    #[test]
    fn bad_head_poses_are_refused_by_the_parser() {
        for bad in [
            "nan,0,1,0",
            "0,0,inf,0",
            "0,0,1",
            "0,0,1,0,5",
            "20000,0,1,0",
            "0,0,1,400",
            "x,0,1,0",
        ] {
            let e = inspect(&["--head-pose", bad]).unwrap_err();
            assert_eq!(
                e.kind(),
                clap::error::ErrorKind::ValueValidation,
                "{bad}: {e}"
            );
        }
    }
}
