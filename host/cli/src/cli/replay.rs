//! `apache-head replay FILE.mcap --out DIR`: rebuilds a job's gas image, leaks and report
//! from its recording alone (the readings with their poses, the depth grid and the job's
//! settings it holds), with the function the daemon builds them with.

use std::path::PathBuf;

use anyhow::{bail, Context};
use apache_daemon::record::read::Recording;

/// Arguments of `apache-head replay`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// A job's recording (`<data_dir>/jobs/<id>/recording.mcap`, or the demo's
    /// `out/<strategy>/recording.mcap`).
    #[arg(value_name = "FILE.mcap")]
    pub file: PathBuf,
    /// Directory receiving report.json, gas.png, readings.jsonl and readings.meta.json.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Print the rebuilt report (JSON) on stdout instead of a summary line.
    #[arg(long)]
    pub json: bool,
}

/// Runs `apache-head replay`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let rec = Recording::read(&args.file)
        .with_context(|| format!("cannot read the recording {}", args.file.display()))?;
    let (gas, report) = rec
        .replay()
        .with_context(|| format!("cannot replay {}", args.file.display()))?;
    let head = rec
        .outcome
        .as_ref()
        .map(|o| o.head)
        .context("the recording has no outcome")?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let readings = rec.readings_in_order();
    let errors = apache_daemon::report::write_all(&args.out, &report, &readings, &head, &gas, None);
    if !errors.is_empty() {
        bail!("products not written: {}", errors.join("; "));
    }
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        println!(
            "job {} ({}, {}): {} readings, {} leak(s), peak {:.1} ppm·m; wrote {}",
            report.job_id,
            report.strategy,
            report.state,
            report.samples,
            report.leaks.len(),
            report
                .leaks
                .iter()
                .map(|l| l.peak_ppm_m)
                .fold(0.0, f64::max),
            args.out.display()
        );
    }
    Ok(())
}
