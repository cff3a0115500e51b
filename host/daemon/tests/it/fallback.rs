//! A risk job whose risk plan would take longer than the raster over its window flies the
//! raster instead (the rule `apache-head plan` follows) and its report says so and why.

use std::time::Duration;

use crate::common::*;
use apache_hil_sim::world::WorldConfig;
use apache_protocol::planner::{
    InspectionRequest, LineParams, RequestBody, ResponseBody, RiskParams, Strategy,
};
use serde_json::Value;

#[tokio::test(start_paused = true)]
async fn a_risk_plan_longer_than_the_raster_flies_the_raster_and_says_why() {
    let (dir, h, runner, mut cfg) = rig("fallback", WorldConfig::default());
    cfg.planner_silence_timeout_s = 0.0;
    // Low- and medium-risk lines at the high-risk spacing but a tenth of its velocity: the
    // risk plan over the (mostly planar) window is several times the raster's time.
    let slow = LineParams {
        spacing: 1_000,
        velocity: 1_000,
    };
    let req = RequestBody::StartInspection(InspectionRequest {
        job_id: 4,
        window: small_window(),
        strategy: Strategy::RiskBased(RiskParams {
            medium: Some(slow),
            low: Some(slow),
            adaptive: false,
            ..Default::default()
        }),
        depth_resolution: 1_000,
    });
    let d2 = dir.clone();
    drive(runner, &dir, async {
        let (d, mut c) = start(h, &cfg).await;
        assert_eq!(c.request(req).await, ResponseBody::JobStarted { job_id: 4 });
        assert!(
            c.wait_job(
                4,
                apache_protocol::planner::JobState::Done,
                Duration::from_secs(600)
            )
            .await,
            "the job completes"
        );
        let r = report(&d2, 4);
        let why = r["fallback"].as_str().unwrap_or_else(|| panic!("{r}"));
        assert!(why.contains("planning the raster instead"), "{why}");
        // The plan flown is the raster at the high-risk level: no line at the slow levels'
        // velocity, lines 1° apart over the whole window.
        let journal = std::fs::read_to_string(d2.join("jobs/4/journal.jsonl")).unwrap();
        let plan: Value = journal
            .lines()
            .filter_map(|l| serde_json::from_str::<Value>(l.split_once(' ')?.1).ok())
            .find(|r| r["t"] == "plan")
            .expect("a plan record");
        let sweeps: Vec<&Value> = plan["segments"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|s| s["kind"] == "sweep")
            .collect();
        assert!(sweeps.len() >= 7, "{plan}");
        for s in &sweeps {
            assert_eq!(s["velocity_deg_s"].as_f64(), Some(10.0), "{s}");
        }
        let planned = r["planned_time_s"].as_f64().unwrap();
        let risk_s: f64 = why
            .split("risk plan (")
            .nth(1)
            .and_then(|t| t.split(" s").next())
            .and_then(|t| t.parse().ok())
            .unwrap_or_else(|| panic!("{why}"));
        assert!(
            planned < risk_s,
            "flew {planned} s, the risk plan was {risk_s} s"
        );
        // The raster finds the cell as a raster job would.
        assert!(finds_cell(&r, 1.5), "{r}");
        d.shutdown().await;
    })
    .await;
}
