//! `apache-ctl confirm`: a confirming gas scan around a suspected leak, or one per
//! candidate of a thermal candidates file.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{bail, Context};
use apache_client::{pan_tilt, validate, CandidatesFile, ClientError, PlannerClient};
use apache_protocol::planner::{ConfirmRequest, HeadPose, JobState};
use serde::Serialize;

use crate::args;

use super::jobs::next_job_id;

use super::{print_json, report, wait};

/// Arguments of `apache-ctl confirm`.
#[derive(clap::Args, Debug)]
pub struct ConfirmArgs {
    /// Pan of the suspected leak, degrees.
    #[arg(
        required_unless_present = "candidates",
        conflicts_with = "candidates",
        value_parser = args::angle,
        allow_hyphen_values = true
    )]
    pub pan: Option<f64>,
    /// Tilt of the suspected leak, degrees.
    #[arg(
        required_unless_present = "candidates",
        value_parser = args::angle,
        allow_hyphen_values = true
    )]
    pub tilt: Option<f64>,
    /// Candidates file (`apache-head project --candidates`, or a demo's
    /// thermal/candidates.json): one confirm job per candidate, in order.
    #[arg(long)]
    pub candidates: Option<PathBuf>,
    /// Half-width of the scanned window, degrees, above zero (default: the daemon's).
    #[arg(long, value_parser = args::positive)]
    pub radius: Option<f64>,
    /// Where the head stands for the job(s), X,Y,Z,YAW_DEG: the world position of the PTU
    /// axes in metres and the world heading of pan = 0 in degrees (a robot's inspection
    /// point; every candidate of `--candidates` is confirmed from it). Default: the daemon's
    /// configured `[head]`. A leak confirmed from a pose at least
    /// `triangulation.min_baseline_m` from an earlier job's is triangulated in the report.
    #[arg(long, value_name = "X,Y,Z,YAW_DEG", value_parser = args::head_pose, allow_hyphen_values = true)]
    pub head_pose: Option<[f64; 4]>,
    /// The job id and how to wait for it.
    #[command(flatten)]
    pub wait: wait::JobWait,
}

/// The outcome of one candidate's confirm job.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ConfirmRow {
    /// The confirm job.
    pub job_id: u32,
    /// Pan of the candidate, degrees.
    pub pan_deg: f64,
    /// Tilt of the candidate, degrees.
    pub tilt_deg: f64,
    /// The job's final state's name.
    pub state: &'static str,
    /// Whether the job completed and confirmed gas there.
    pub confirmed: bool,
    /// Highest excess column of the scan, ppm·m (0 without a report).
    pub peak_ppm_m: f64,
}

/// `confirm --candidates --json`.
#[derive(Debug, Serialize)]
struct CandidatesJson<'a> {
    candidates: &'a [ConfirmRow],
}

/// Runs `apache-ctl confirm`.
pub async fn run(client: &PlannerClient, args: ConfirmArgs, json: bool) -> anyhow::Result<u8> {
    if let Some(path) = &args.candidates {
        if args.wait.no_wait {
            bail!("--candidates runs the jobs one after another; it cannot --no-wait");
        }
        let list = read_candidates(path)?;
        let head = head_pose(&args)?;
        let all = confirm_candidates(client, &list, radius(&args), head, args.wait.job, json);
        return wait::stop_on_interrupt(client, args.wait.detach, all).await;
    }
    let (Some(pan), Some(tilt)) = (args.pan, args.tilt) else {
        bail!("give PAN TILT or --candidates FILE");
    };
    let head = head_pose(&args)?;
    let job_id = match args.wait.job {
        Some(j) => j,
        None => next_job_id(client).await?,
    };
    let events = client.subscribe();
    let req = confirm_request(job_id, pan, tilt, radius(&args))?;
    let job = client.confirm_at(req, head).await?;
    let finish = wait::finish_job(client, job, events, args.wait.no_wait, json);
    wait::stop_on_interrupt(client, args.wait.detach, finish).await
}

/// `--radius`, or 0 for the daemon's default.
fn radius(args: &ConfirmArgs) -> f64 {
    args.radius.unwrap_or(0.0)
}

/// `--head-pose` as the wire carries it (`None`: the daemon's `[head]`, plain `StartConfirm`).
fn head_pose(args: &ConfirmArgs) -> Result<Option<HeadPose>, ClientError> {
    args.head_pose
        .map(|[x, y, z, yaw]| validate::head_pose([x, y, z], yaw))
        .transpose()
}

/// A confirm job around `pan`/`tilt` (degrees) of half-width `radius` (degrees, 0 = the
/// daemon's default); a candidate with a bad number is refused here.
fn confirm_request(
    job_id: u32,
    pan: f64,
    tilt: f64,
    radius: f64,
) -> Result<ConfirmRequest, ClientError> {
    Ok(ConfirmRequest {
        job_id,
        center: pan_tilt(pan, tilt)?,
        radius: validate::rate("radius", radius)?,
    })
}

/// Head-frame pan/tilt (degrees) of every candidate in a candidates file: an object with a
/// `candidates` array (or a demo.json, whose `thermal.candidates` is used), or a bare array.
fn read_candidates(path: &Path) -> anyhow::Result<Vec<[f64; 2]>> {
    let file = CandidatesFile::read(path)?;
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
    head: Option<HeadPose>,
    first_job: Option<u32>,
    json: bool,
) -> anyhow::Result<u8> {
    let rows = run_confirms(client, list, radius, head, first_job).await?;
    if json {
        print_json(&CandidatesJson { candidates: &rows })?;
    } else if rows.is_empty() {
        println!("no candidates in the file: nothing to confirm");
    } else {
        println!(
            "{:>8} {:>9} {:>9} {:<8} {:>9} {:>11}",
            "job", "pan °", "tilt °", "state", "confirmed", "peak ppm·m"
        );
        for r in &rows {
            println!(
                "{:>8} {:>9.2} {:>9.2} {:<8} {:>9} {:>11.0}",
                r.job_id,
                r.pan_deg,
                r.tilt_deg,
                r.state,
                if r.confirmed { "yes" } else { "no" },
                r.peak_ppm_m
            );
        }
    }
    let done = JobState::Done.as_str();
    Ok(if rows.iter().all(|r| r.state == done) {
        0
    } else {
        1
    })
}

/// Runs the confirm jobs in order, from `head` (or the daemon's `[head]`); one row per
/// candidate.
async fn run_confirms(
    client: &PlannerClient,
    list: &[[f64; 2]],
    radius: f64,
    head: Option<HeadPose>,
    first_job: Option<u32>,
) -> anyhow::Result<Vec<ConfirmRow>> {
    let mut job_id = match first_job {
        Some(j) => j,
        None => next_job_id(client).await?,
    };
    let mut rows = Vec::new();
    for &[pan, tilt] in list {
        let job = client
            .confirm_at(confirm_request(job_id, pan, tilt, radius)?, head)
            .await?;
        let summary = client
            .wait_job_done(job, Duration::from_millis(500))
            .await?;
        // A missing or unreadable report counts as "not confirmed", not as a failure of
        // the whole list: the row's state says what happened to the job.
        let report = report::fetch(client, job).await.ok();
        let done = summary.state == JobState::Done;
        let confirmed = done && report.as_ref().and_then(|r| r.confirmed).unwrap_or(false);
        let peak_ppm_m = report.as_ref().and_then(|r| r.peak_ppm_m).unwrap_or(0.0);
        rows.push(ConfirmRow {
            job_id: job,
            pan_deg: pan,
            tilt_deg: tilt,
            state: summary.state.as_str(),
            confirmed,
            peak_ppm_m,
        });
        job_id = job_id
            .checked_add(1)
            .context("job ids exhausted; pass a lower --job")?;
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    use clap::Parser;

    use super::super::{Cli, Command};

    fn confirm(args: &[&str]) -> Result<ConfirmArgs, clap::Error> {
        let full = ["apache-ctl", "--tcp", "127.0.0.1:9", "confirm"];
        let cli = Cli::try_parse_from(full.iter().chain(args))?;
        match cli.command {
            Command::Confirm(a) => Ok(a),
            other => panic!("not confirm: {other:?}"),
        }
    }

    #[test]
    fn head_pose_parses_as_metres_and_degrees() {
        let a = confirm(&["5.5", "-2.5", "--head-pose", "0,-2,1,40"]).unwrap();
        assert_eq!(a.head_pose, Some([0.0, -2.0, 1.0, 40.0]));
        assert_eq!(
            head_pose(&a).unwrap(),
            Some(HeadPose {
                position_mm: [0, -2_000, 1_000],
                yaw: 40_000
            })
        );
        let a = confirm(&["--candidates", "c.json", "--head-pose=-1.5,2.25,0.8,-90"]).unwrap();
        assert_eq!(a.head_pose, Some([-1.5, 2.25, 0.8, -90.0]));
        let a = confirm(&["1", "2"]).unwrap();
        assert_eq!(a.head_pose, None);
        assert_eq!(head_pose(&a).unwrap(), None);
    }

    #[test]
    fn bad_head_poses_are_refused_by_the_parser() {
        for bad in [
            "nan,0,1,0",
            "0,0,inf,0",
            "0,0,1",
            "0,0,1,0,5",
            "0,-1e5,1,0",
            "0,0,1,400",
        ] {
            let e = confirm(&["1", "2", "--head-pose", bad]).unwrap_err();
            assert_eq!(
                e.kind(),
                clap::error::ErrorKind::ValueValidation,
                "{bad}: {e}"
            );
        }
    }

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
                let rows = run_confirms(&client, &[[5.57, -2.57], [-12.0, 15.0]], 0.0, None, None)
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
        assert_eq!(rows[0].job_id, 1);
        assert_eq!(rows[1].job_id, 2);
        assert!(rows.iter().all(|r| r.state == "done"), "{rows:?}");
        assert!(rows[0].confirmed, "{rows:?}");
        assert!(rows[0].peak_ppm_m > 500.0, "{rows:?}");
        assert!(!rows[1].confirmed, "{rows:?}");
    }
}
