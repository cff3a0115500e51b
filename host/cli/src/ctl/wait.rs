//! Waiting for a started job: a progress bar on a terminal, then its summary and report.

use std::io::IsTerminal;
use std::time::Duration;

use anyhow::Context;
use apache_client::{ClientError, PlannerClient, Report};
use apache_protocol::planner::{Event, HeadState, JobState};
use apache_protocol::units::{mdeg_to_deg, wire_to_ppm_m};
use serde::Serialize;

use super::jobs::JobJson;

use super::{print_json, report};

/// The job id and how a foreground command waits for it (`inspect`, `confirm`).
#[derive(clap::Args, Debug)]
pub struct JobWait {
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

/// A finished job as `--json` shows it: its summary and its report (`null` when the job
/// ended without one, or it could not be fetched).
#[derive(Debug, Serialize)]
struct FinishedJson {
    #[serde(flatten)]
    job: JobJson,
    report: Option<Report>,
}

/// `--no-wait`: the job started.
#[derive(Debug, Serialize)]
struct StartedJson {
    job_id: u32,
    state: &'static str,
}

/// The exit code of a wait ended by Ctrl-C (128 + SIGINT, as shells report it).
pub const INTERRUPTED: u8 = 130;

/// Runs `wait` (a foreground wait for a job); Ctrl-C stops the head's motion (a `Stop`:
/// the running job pauses and stays resumable) before exiting with [`INTERRUPTED`], unless
/// `detach`, where Ctrl-C only ends the client as it always did and the job keeps moving.
pub async fn stop_on_interrupt(
    client: &PlannerClient,
    detach: bool,
    wait: impl std::future::Future<Output = anyhow::Result<u8>>,
) -> anyhow::Result<u8> {
    if detach {
        return wait.await;
    }
    tokio::select! {
        r = wait => r,
        r = tokio::signal::ctrl_c() => {
            r.context("listening for Ctrl-C")?;
            client.stop().await.context("Ctrl-C: stopping the head")?;
            eprintln!(
                "apache-ctl: interrupted: motion stopped, the job is paused \
                 (apache-ctl resume JOB to go on, abort JOB to end it)"
            );
            Ok(INTERRUPTED)
        }
    }
}

/// Waits for the job (progress bar on a terminal), then prints its summary and report.
/// Exit code 0 when the job is done, 1 otherwise (`incomplete` included).
pub async fn finish_job(
    client: &PlannerClient,
    job: u32,
    mut events: tokio::sync::broadcast::Receiver<Event>,
    no_wait: bool,
    json: bool,
) -> anyhow::Result<u8> {
    if no_wait {
        if json {
            print_json(&StartedJson {
                job_id: job,
                state: "running",
            })?;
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
                phase.as_str()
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
    let report = if matches!(
        summary.state,
        JobState::Done | JobState::Failed | JobState::Incomplete
    ) {
        report::fetch(client, job).await.ok()
    } else {
        None
    };
    if json {
        print_json(&FinishedJson {
            job: JobJson::from(&summary),
            report,
        })?;
    } else {
        println!(
            "job {} {}: {} readings, {} leaks",
            summary.job_id,
            summary.state.as_str(),
            summary.readings,
            summary.leaks
        );
        if let Some(r) = &report {
            report::print(r);
        }
    }
    Ok(if summary.state == JobState::Done {
        0
    } else {
        1
    })
}
