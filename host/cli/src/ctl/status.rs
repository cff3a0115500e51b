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
    /// The planner link's counters; absent from a daemon that does not report them.
    link: Option<LinkJson>,
    /// The counters of the frames from the PTU as the daemon checked them (the firmware's
    /// signatures); absent from a daemon that does not report them.
    ptu_link: Option<LinkJson>,
}

/// The counters of one link in `status --json`.
#[derive(Debug, Serialize)]
struct LinkJson {
    signed: bool,
    accepted: u32,
    unsigned: u32,
    bad_tag: u32,
    replayed: u32,
    refused_other: u32,
    bad_crc: u32,
    bad_frames: u32,
}

/// Runs `apache-ctl status`.
pub async fn run(client: &PlannerClient, json: bool) -> anyhow::Result<u8> {
    let s = client.status().await?;
    // A daemon without the request answers with a Nack; the status stands without it.
    let link = client.link_stats().await.ok().map(LinkJson::from);
    let ptu_link = client.ptu_link_stats().await.ok().map(LinkJson::from);
    let out = StatusJson {
        state: s.state.as_str(),
        pan_deg: mdeg_to_deg(s.pose.pan),
        tilt_deg: mdeg_to_deg(s.pose.tilt),
        homed: s.homed,
        faults: fault_names(s.faults),
        job: s.job,
        link,
        ptu_link,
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
    if let Some(l) = &out.link {
        println!("link    {}", l.line());
    }
    if let Some(l) = &out.ptu_link {
        println!("ptu     {}", l.line());
    }
    Ok(0)
}

impl From<apache_protocol::planner::LinkCounters> for LinkJson {
    fn from(c: apache_protocol::planner::LinkCounters) -> Self {
        Self {
            signed: c.signed,
            accepted: c.accepted,
            unsigned: c.unsigned,
            bad_tag: c.bad_tag,
            replayed: c.replayed,
            refused_other: c.refused_other,
            bad_crc: c.bad_crc,
            bad_frames: c.bad_frames,
        }
    }
}

impl LinkJson {
    /// The counters as one line of `status`.
    fn line(&self) -> String {
        format!(
            "{}  accepted {}  refused: unsigned {} bad tag {} replayed {} other {}  \
             damaged: crc {} other {}",
            if self.signed {
                "signed"
            } else {
                "UNAUTHENTICATED"
            },
            self.accepted,
            self.unsigned,
            self.bad_tag,
            self.replayed,
            self.refused_other,
            self.bad_crc,
            self.bad_frames
        )
    }
}
