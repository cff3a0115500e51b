//! Safety of every motion path: a job resumed under a keep-out added at the restart never
//! enters it (the simulator's true pose, sampled at 1 kHz) and ends `incomplete` with the
//! dropped work in its faults; a lost PTU link pauses the job within 300 ms.

use std::time::Duration;

use crate::common::*;
use apache_daemon::devices::Devices;
use apache_daemon::KeepOut;
use apache_hil_sim::faults::{FaultConfig, LinkFaults, Window};
use apache_hil_sim::world::WorldConfig;
use apache_protocol::planner::{
    Event, HeadState, HeadToPlanner, JobState, RequestBody, ResponseBody,
};

/// A box across the middle of the small window, added only at the restart.
const BOX: KeepOut = KeepOut {
    pan_deg: [3.0, 6.0],
    tilt_deg: [-4.0, -1.0],
};

fn inside(k: &KeepOut, (p, t): (f64, f64), margin: f64) -> bool {
    p > k.pan_deg[0] + margin
        && p < k.pan_deg[1] - margin
        && t > k.tilt_deg[0] + margin
        && t < k.tilt_deg[1] - margin
}

#[tokio::test(start_paused = true)]
async fn resumed_job_never_enters_a_new_keep_out_and_ends_incomplete() {
    let (dir, h, runner, mut cfg) = rig("resume-keepout", WorldConfig::default());
    // This client only listens while the job runs: no dead-man pause.
    cfg.planner_silence_timeout_s = 0.0;
    let control = h.control.clone();
    let restarted = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = restarted.clone();
    let test = async {
        let devices = Devices::from_streams(h.ptu, h.lrf, h.rmld, &cfg);
        let (d, mut c) = start_with(&cfg, devices.clone()).await;
        assert_eq!(
            c.request(raster(7)).await,
            ResponseBody::JobStarted { job_id: 7 }
        );
        // Kill part-way through the scan, with the head clear of the box to come (a head
        // inside it would leave it by the straight path, which this test does not cover).
        let t0 = tokio::time::Instant::now();
        while c.gas_indices(7).len() < 30 || inside(&BOX, control.pose_deg(), -1.0) {
            assert!(tokio::time::Instant::now() - t0 < Duration::from_secs(120));
            c.drain_for(Duration::from_millis(20)).await;
        }
        drop(d);
        drop(c);
        tokio::time::sleep(Duration::from_millis(500)).await;

        let mut cfg2 = cfg.clone();
        cfg2.keep_out = vec![BOX];
        flag.store(true, std::sync::atomic::Ordering::SeqCst);
        let (d, mut c) = start_with(&cfg2, devices).await;
        assert_eq!(
            c.request(RequestBody::Resume { job_id: 7 }).await,
            ResponseBody::Ok
        );
        assert!(
            c.wait_job(7, JobState::Incomplete, Duration::from_secs(300))
                .await,
            "the resumed job dropped the sweeps through the box: incomplete, not done"
        );
        let r = report(&dir, 7);
        assert_eq!(r["state"], "incomplete", "{r}");
        let faults = r["faults"].as_array().unwrap();
        assert!(
            faults
                .iter()
                .any(|f| f.as_str().unwrap().starts_with("dropped: resume")),
            "{r}"
        );
        // No reading of the resumed run lies inside the box.
        let lines = std::fs::read_to_string(dir.join("jobs/7/readings.jsonl")).unwrap();
        let rows: Vec<serde_json::Value> = lines
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        let before = rows.len().min(30);
        for v in &rows[before..] {
            let p = (
                v["pan_deg"].as_f64().unwrap(),
                v["tilt_deg"].as_f64().unwrap(),
            );
            assert!(!inside(&BOX, p, 0.05), "reading inside keep-out: {v}");
        }
        assert!(rows.len() > 40, "the resumed run measured: {}", rows.len());
        d.shutdown().await;
    };
    let watch = async {
        // Ground truth every millisecond once the daemon restarted with the box (0.05° for
        // servo overshoot at its edges).
        let mut samples = 0u64;
        loop {
            if restarted.load(std::sync::atomic::Ordering::SeqCst) {
                let pose = control.pose_deg();
                assert!(
                    !inside(&BOX, pose, 0.05),
                    "PTU inside the new keep-out at {pose:?} after {samples} samples"
                );
                samples += 1;
            }
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
    };
    drive(runner, &dir, async {
        tokio::select! { _ = test => {}, _ = watch => {} }
    })
    .await;
}

#[tokio::test(start_paused = true)]
async fn lost_ptu_link_pauses_the_job_within_300_ms() {
    const LOSS_AT: f64 = 6.0;
    let faults = FaultConfig {
        ptu: LinkFaults {
            disconnect: vec![Window {
                from_s: LOSS_AT,
                to_s: LOSS_AT + 3.0,
            }],
            ..Default::default()
        },
        ..Default::default()
    };
    let (dir, h, runner, mut cfg) = rig(
        "link-loss",
        WorldConfig {
            faults,
            ..Default::default()
        },
    );
    // This client only listens while the job runs: no dead-man pause.
    cfg.planner_silence_timeout_s = 0.0;
    let control = h.control.clone();
    let test = async {
        let (d, mut c) = start(h, &cfg).await;
        assert_eq!(
            c.request(raster(1)).await,
            ResponseBody::JobStarted { job_id: 1 }
        );
        let mut scanning_at_loss = false;
        let paused_at = loop {
            let m = tokio::time::timeout(Duration::from_secs(60), c.next())
                .await
                .expect("a message within 60 s")
                .expect("link open");
            let now = control.time_s();
            if let HeadToPlanner::Event(Event::StateChanged { from, to }) = m {
                if now < LOSS_AT {
                    scanning_at_loss = to == HeadState::GasScan;
                } else if to == HeadState::Paused {
                    assert_eq!(from, HeadState::GasScan);
                    break now;
                }
            }
        };
        assert!(scanning_at_loss, "the job was scanning when the link went");
        let delay = paused_at - LOSS_AT;
        assert!(delay <= 0.3, "paused {delay:.3} s after the link loss");
        // The job goes on when the link is back, and ends.
        assert!(
            c.wait_job(1, JobState::Done, Duration::from_secs(300))
                .await
        );
        d.shutdown().await;
    };
    drive(runner, &dir, test).await;
}

#[tokio::test(start_paused = true)]
async fn silent_planner_pauses_its_job_until_resumed() {
    let (dir, h, runner, mut cfg) = rig("heartbeat", WorldConfig::default());
    cfg.planner_silence_timeout_s = 2.0;
    let test = async {
        let (d, mut c) = start(h, &cfg).await;
        assert_eq!(
            c.request(raster(1)).await,
            ResponseBody::JobStarted { job_id: 1 }
        );
        let t0 = tokio::time::Instant::now();
        // Only listen: no request, so the link that started the job is silent.
        let paused_after = loop {
            match tokio::time::timeout(Duration::from_secs(10), c.next()).await {
                Ok(Some(HeadToPlanner::Event(Event::StateChanged {
                    to: HeadState::Paused,
                    ..
                }))) => break tokio::time::Instant::now() - t0,
                Ok(Some(_)) => {}
                other => panic!("no pause: {:?}", other.is_ok()),
            }
        };
        assert!(
            paused_after >= Duration::from_secs(2) && paused_after < Duration::from_millis(2_400),
            "paused {paused_after:?} after the last request"
        );
        // Speaking again does not resume it: an explicit Resume does (here from another link).
        assert!(matches!(
            c.request(RequestBody::GetStatus).await,
            ResponseBody::Status(s) if s.state == HeadState::Paused
        ));
        c.drain_for(Duration::from_secs(1)).await;
        let mut other = Client::connect(&d);
        assert_eq!(
            other.request(RequestBody::Resume { job_id: 1 }).await,
            ResponseBody::Ok
        );
        assert!(
            other
                .wait_job(1, JobState::Done, Duration::from_secs(300))
                .await
        );
        d.shutdown().await;
    };
    drive(runner, &dir, test).await;
}
