//! `apache-ctl report`: fetch a job's `report.json` (and its pictures with `--out`), and the
//! readable form of a report that every waiting command prints.

use std::path::{Path, PathBuf};

use anyhow::Context;
use apache_client::{ClientError, PlannerClient, Report};
use apache_protocol::planner::ReportPart;

use super::{json_value, print_json};

/// Arguments of `apache-ctl report`.
#[derive(clap::Args, Debug)]
pub struct ReportArgs {
    /// The job.
    pub job: u32,
    /// Directory receiving report.json, gas.png and (risk jobs) risk.png.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Runs `apache-ctl report`.
pub async fn run(client: &PlannerClient, args: ReportArgs, json: bool) -> anyhow::Result<u8> {
    let report = fetch(client, args.job).await?;
    if let Some(dir) = &args.out {
        save(client, args.job, &report, dir).await?;
    }
    if json {
        print_json(&report)?;
    } else {
        print(&report);
        if let Some(dir) = &args.out {
            println!("saved to {}", dir.display());
        }
    }
    Ok(0)
}

/// Fetches and parses a job's `report.json`.
pub async fn fetch(client: &PlannerClient, job: u32) -> anyhow::Result<Report> {
    let bytes = client.fetch_report(job, ReportPart::Json).await?;
    Report::from_json(&bytes).with_context(|| format!("report of job {job} is not a report.json"))
}

/// Writes the report and the job's pictures into `dir`.
async fn save(client: &PlannerClient, job: u32, report: &Report, dir: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let text = serde_json::to_string_pretty(&json_value(report)?)?;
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

/// Prints a report as a table.
pub fn print(r: &Report) {
    println!(
        "strategy {}   state {}   samples {}",
        r.strategy, r.state, r.samples
    );
    print!("gas scan {:.1} s", r.scan_time_s);
    if r.depth_scan_time_s > 0.0 {
        println!("   depth scan {:.1} s", r.depth_scan_time_s);
    } else {
        println!();
    }
    if r.leaks.is_empty() {
        println!("no leaks found");
        return;
    }
    println!(
        "{:>4} {:>9} {:>9} {:>11}  position (world, m)",
        "leak", "pan °", "tilt °", "peak ppm·m"
    );
    for (i, l) in r.leaks.iter().enumerate() {
        let pos = match l.position_m {
            Some([x, y, z]) => format!("({x:.2}, {y:.2}, {z:.2})"),
            None => "unknown".to_owned(),
        };
        println!(
            "{:>4} {:>9.2} {:>9.2} {:>11.0}  {pos}",
            i + 1,
            l.pan_deg,
            l.tilt_deg,
            l.peak_ppm_m
        );
    }
}
