//! `apache-ctl jobs | resume | abort`: the daemon's job list and job control.

use anyhow::Context;
use apache_client::PlannerClient;
use apache_protocol::planner::JobSummary;
use serde::Serialize;

use super::{ok, print_json, wait};

/// One job as `--json` shows it.
#[derive(Debug, Clone, Serialize)]
pub struct JobJson {
    /// The job.
    pub job_id: u32,
    /// Its state's name.
    pub state: &'static str,
    /// Gas readings taken so far.
    pub readings: u32,
    /// Leaks found so far.
    pub leaks: u16,
}

impl From<&JobSummary> for JobJson {
    fn from(j: &JobSummary) -> Self {
        Self {
            job_id: j.job_id,
            state: j.state.as_str(),
            readings: j.readings,
            leaks: j.leaks,
        }
    }
}

/// `jobs --json`.
#[derive(Debug, Serialize)]
struct JobsJson {
    jobs: Vec<JobJson>,
}

/// Arguments of `apache-ctl resume`.
#[derive(clap::Args, Debug)]
pub struct ResumeArgs {
    /// The job.
    pub job: u32,
    /// Return once the daemon accepted.
    #[arg(long)]
    pub no_wait: bool,
}

/// Arguments of `apache-ctl abort`.
#[derive(clap::Args, Debug)]
pub struct AbortArgs {
    /// The job.
    pub job: u32,
}

/// Runs `apache-ctl jobs`.
pub async fn list(client: &PlannerClient, json: bool) -> anyhow::Result<u8> {
    let jobs = client.list_jobs().await?;
    if json {
        print_json(&JobsJson {
            jobs: jobs.iter().map(JobJson::from).collect(),
        })?;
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
                j.state.as_str(),
                j.readings,
                j.leaks
            );
        }
    }
    Ok(0)
}

/// Runs `apache-ctl resume`.
pub async fn resume(client: &PlannerClient, args: ResumeArgs, json: bool) -> anyhow::Result<u8> {
    let events = client.subscribe();
    client.resume(args.job).await?;
    wait::finish_job(client, args.job, events, args.no_wait, json).await
}

/// Runs `apache-ctl abort`.
pub async fn abort(client: &PlannerClient, args: AbortArgs, json: bool) -> anyhow::Result<u8> {
    client.abort(args.job).await?;
    ok(json, "aborted")
}

/// One above the highest job id the daemon lists (1 when it lists none).
pub async fn next_job_id(client: &PlannerClient) -> anyhow::Result<u32> {
    let jobs = client.list_jobs().await?;
    let max = jobs.iter().map(|j| j.job_id).max().unwrap_or(0);
    max.checked_add(1)
        .context("the daemon lists job id u32::MAX; pass --job")
}
