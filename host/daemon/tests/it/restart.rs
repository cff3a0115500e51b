//! Kill (drop) the daemon mid-scan, restart it on the same data dir: the job is Resumable,
//! Resume completes it, and every reading the planner saw is in the final report.

use std::time::Duration;

use crate::common::*;
use apache_daemon::devices::Devices;
use apache_hil_sim::world::WorldConfig;
use apache_protocol::planner::{Event, JobState, RequestBody, ResponseBody};

#[tokio::test(start_paused = true)]
async fn resume_after_kill_keeps_every_acknowledged_reading() {
    let (dir, h, runner, mut cfg) = rig("restart", WorldConfig::default());
    // The client only listens until the kill: no dead-man pause.
    cfg.planner_silence_timeout_s = 0.0;
    let test = async {
        let devices = Devices::from_streams(h.ptu, h.lrf, h.rmld, &cfg);
        let (d, mut c) = start_with(&cfg, devices.clone()).await;
        assert_eq!(
            c.request(raster(7)).await,
            ResponseBody::JobStarted { job_id: 7 }
        );
        // Run until a good part of the scan is done, then kill.
        let t0 = tokio::time::Instant::now();
        while c.gas_indices(7).len() < 30 {
            assert!(tokio::time::Instant::now() - t0 < Duration::from_secs(120));
            c.drain_for(Duration::from_millis(200)).await;
        }
        drop(d);
        let seen: Vec<Event> = c
            .events
            .iter()
            .filter(|e| matches!(e, Event::GasReading { .. }))
            .cloned()
            .collect();
        drop(c);
        tokio::time::sleep(Duration::from_secs(1)).await;

        let (d, mut c) = start_with(&cfg, devices).await;
        match c.request(RequestBody::ListJobs { start: 0 }).await {
            ResponseBody::Jobs { jobs, .. } => {
                let j = jobs.iter().find(|j| j.job_id == 7).expect("job listed");
                assert_eq!(j.state, JobState::Resumable);
                assert!(j.readings as usize >= seen.len());
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(
            c.request(RequestBody::Resume { job_id: 7 }).await,
            ResponseBody::Ok
        );
        assert!(
            c.wait_job(7, JobState::Done, Duration::from_secs(300))
                .await
        );
        let r = report(&dir, 7);
        assert!(finds_cell(&r, 1.5), "{r}");
        // Every reading announced before the kill is in readings.jsonl, unchanged.
        let lines = std::fs::read_to_string(dir.join("jobs/7/readings.jsonl")).unwrap();
        let rows: Vec<serde_json::Value> = lines
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(rows.len() as u64, r["samples"].as_u64().unwrap());
        for e in &seen {
            let Event::GasReading {
                index,
                ppm_m_x10,
                pose,
                ..
            } = e
            else {
                unreachable!()
            };
            let row = &rows[*index as usize];
            assert_eq!(row["index"].as_u64().unwrap(), u64::from(*index));
            assert!((row["ppm_m"].as_f64().unwrap() * 10.0 - f64::from(*ppm_m_x10)).abs() < 1.0);
            assert!((row["pan_deg"].as_f64().unwrap() * 1000.0 - f64::from(pose.pan)).abs() < 1.0);
        }
        // The resumed run did not re-measure finished segments: far fewer than two scans.
        let fresh = r["segments_total"].as_u64().unwrap();
        assert_eq!(r["segments_done"].as_u64().unwrap(), fresh);
        assert!(
            r["samples"].as_u64().unwrap() < 2 * seen.len() as u64 + 120,
            "{r}"
        );
        d.shutdown().await;
    };
    drive(runner, &dir, test).await;
}
