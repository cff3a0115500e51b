//! `apache-ctl status`: state, pose, faults and current job.

use apache_client::PlannerClient;
use apache_protocol::units::mdeg_to_deg;
use serde::Serialize;

use super::names::fault_names;
use super::print_json;

/// `status --json`.
#[derive(Debug, Serialize)]
struct StatusJson {
    state: &'static str,
    pan_deg: f64,
    tilt_deg: f64,
    homed: bool,
    faults: Vec<String>,
    job: Option<u32>,
}

/// Runs `apache-ctl status`.
pub async fn run(client: &PlannerClient, json: bool) -> anyhow::Result<u8> {
    let s = client.status().await?;
    let out = StatusJson {
        state: s.state.as_str(),
        pan_deg: mdeg_to_deg(s.pose.pan),
        tilt_deg: mdeg_to_deg(s.pose.tilt),
        homed: s.homed,
        faults: fault_names(s.faults),
        job: s.job,
    };
    if json {
        print_json(&out)?;
        return Ok(0);
    }
    let job = out.job.map_or("-".to_owned(), |j| j.to_string());
    let faults = if out.faults.is_empty() {
        "none".to_owned()
    } else {
        out.faults.join(", ")
    };
    println!("state   {}", out.state);
    println!(
        "pose    pan {:8.3}°  tilt {:8.3}°",
        out.pan_deg, out.tilt_deg
    );
    println!("homed   {}", if out.homed { "yes" } else { "no" });
    println!("faults  {faults}");
    println!("job     {job}");
    Ok(0)
}
