//! The depth map from the depth camera: far less depth time than the LRF rows, the LRF
//! filling what lies beyond the camera's range, and a resumed job that does not grab again.

use std::path::Path;
use std::time::Duration;

use crate::common::*;
use apache_daemon::config::DepthSource;
use apache_daemon::devices::Devices;
use apache_daemon::DaemonConfig;
use apache_hil_sim::depthcam::DepthCamConfig;
use apache_hil_sim::ports::SimHandles;
use apache_hil_sim::world::WorldConfig;
use apache_protocol::planner::{
    InspectionRequest, JobState, RequestBody, ResponseBody, RiskParams, Strategy,
};
use serde_json::Value;

/// A risk job on the small window at a 1° depth grid (the step of the demo).
fn risk_1deg(job_id: u32) -> RequestBody {
    RequestBody::StartInspection(InspectionRequest {
        job_id,
        window: small_window(),
        strategy: Strategy::RiskBased(RiskParams {
            adaptive: true,
            ..Default::default()
        }),
        depth_resolution: 1_000,
    })
}

fn records<'a>(j: &'a [Value], t: &str) -> Vec<&'a Value> {
    j.iter().filter(|r| r["t"] == t).collect()
}

fn devices(h: SimHandles, cfg: &DaemonConfig) -> Devices {
    Devices::from_streams_with_camera(h.ptu, h.lrf, h.rmld, h.depthcam, cfg)
}

/// Polls the journal until the depth scan is done (or `limit` of simulated time passes).
async fn wait_depth_done(c: &mut Client, dir: &Path, job: u32, limit: Duration) -> bool {
    let t0 = tokio::time::Instant::now();
    while tokio::time::Instant::now() - t0 < limit {
        if !records(&journal(dir, job), "depth_done").is_empty() {
            return true;
        }
        c.drain_for(Duration::from_millis(200)).await;
    }
    false
}

/// The depth scan's time and parts, with `source` and `world`, then the job aborted.
async fn depth_of(name: &str, source: DepthSource, world: WorldConfig) -> (f64, Value, Vec<Value>) {
    let (dir, h, runner, mut cfg) = rig(name, world);
    cfg.depth_source = source;
    // The client only watches the journal: no dead-man pause.
    cfg.planner_silence_timeout_s = 0.0;
    let mut out = None;
    let d2 = dir.clone();
    drive(runner, &dir, async {
        let (_d, mut c) = start_with(&cfg, devices(h, &cfg)).await;
        assert_eq!(
            c.request(risk_1deg(1)).await,
            ResponseBody::JobStarted { job_id: 1 }
        );
        assert!(wait_depth_done(&mut c, &d2, 1, Duration::from_secs(200)).await);
        let _ = c.request(RequestBody::Abort { job_id: 1 }).await;
        let j = journal(&d2, 1);
        let t = records(&j, "depth_done")[0]["time_s"].as_f64().unwrap();
        let parts = records(&j, "depth_parts")[0]["parts"].clone();
        out = Some((t, parts, j));
    })
    .await;
    out.unwrap()
}

#[tokio::test(start_paused = true)]
async fn camera_depth_takes_far_less_time_than_lrf_rows() {
    let (t_cam, cam, j) = depth_of("dc-camera", DepthSource::Camera, WorldConfig::default()).await;
    let (t_lrf, lrf, _) = depth_of("dc-lrf", DepthSource::Lrf, WorldConfig::default()).await;
    assert_eq!(cam["source"], "camera");
    assert_eq!(cam["poses"], 1, "a 9°×7° window is one frame: {cam}");
    assert_eq!(cam["lrf_rows"], 0);
    assert_eq!(lrf["source"], "lrf");
    assert_eq!(lrf["frames"], 0);
    assert!(t_cam < 0.25 * t_lrf, "camera {t_cam} s vs LRF {t_lrf} s");
    assert!(t_cam < 3.0, "{t_cam}");
    // The camera ranged (nearly) the whole window, as the LRF rows did.
    let cells = records(&j, "depth_frame")[0]["cells"]
        .as_array()
        .unwrap()
        .len();
    let (c, l) = (
        cam["camera_cells"].as_u64().unwrap(),
        lrf["lrf_cells"].as_u64().unwrap(),
    );
    assert_eq!(cells as u64, c);
    assert!(c as f64 >= 0.95 * l as f64, "camera {c} cells, LRF {l}");
}

/// A camera that ranges only to 4.3 m: the wall of the lab (4.5 m) is beyond it.
fn short_camera() -> WorldConfig {
    WorldConfig {
        depthcam: Some(DepthCamConfig {
            max_range_m: 4.3,
            ..Default::default()
        }),
        ..Default::default()
    }
}

#[tokio::test(start_paused = true)]
async fn gaps_beyond_the_camera_range_are_filled_by_lrf_rows() {
    let (_, parts, j) = depth_of("dc-gaps", DepthSource::Auto, short_camera()).await;
    assert_eq!(parts["source"], "camera+lrf", "{parts}");
    let gaps = parts["gap_cells"].as_u64().unwrap();
    let lrf = parts["lrf_cells"].as_u64().unwrap();
    assert!(gaps > 20, "{parts}");
    // The wall is in range of the LRF: its rows range nearly every gap.
    assert!(lrf as f64 > 0.9 * gaps as f64, "{parts}");
    let rows = records(&j, "depth_row");
    assert_eq!(rows.len() as u64, parts["lrf_rows"].as_u64().unwrap());
    let wall = rows
        .iter()
        .flat_map(|r| r["cells"].as_array().unwrap())
        .filter(|c| c[2].as_f64().unwrap() > 4.3)
        .count();
    assert!(wall > 20, "{wall}");
    // Only the gap cells were swept, not the rows' camera cells again: the cells the LRF
    // filled were all gaps of the camera.
    let cam: std::collections::HashSet<(u64, u64)> = records(&j, "depth_frame")[0]["cells"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| (c[0].as_u64().unwrap(), c[1].as_u64().unwrap()))
        .collect();
    assert!(rows
        .iter()
        .flat_map(|r| r["cells"].as_array().unwrap())
        .all(|c| !cam.contains(&(c[0].as_u64().unwrap(), c[1].as_u64().unwrap()))));
}

#[tokio::test(start_paused = true)]
async fn resumed_job_keeps_the_camera_frames() {
    let (dir, h, runner, mut cfg) = rig("dc-resume", short_camera());
    cfg.depth_source = DepthSource::Auto;
    cfg.planner_silence_timeout_s = 0.0;
    let d2 = dir.clone();
    drive(runner, &dir, async {
        let devices = devices(h, &cfg);
        let (d, mut c) = start_with(&cfg, devices.clone()).await;
        assert_eq!(
            c.request(risk_1deg(3)).await,
            ResponseBody::JobStarted { job_id: 3 }
        );
        // Kill once the frame is fused and the LRF has swept a gap row or two.
        let t0 = tokio::time::Instant::now();
        loop {
            let j = journal(&d2, 3);
            if !records(&j, "depth_frame").is_empty() && records(&j, "depth_row").len() >= 2 {
                break;
            }
            assert!(tokio::time::Instant::now() - t0 < Duration::from_secs(60));
            c.drain_for(Duration::from_millis(100)).await;
        }
        drop(d);
        drop(c);
        tokio::time::sleep(Duration::from_secs(1)).await;
        let rows_before = records(&journal(&d2, 3), "depth_row").len();

        let (_d, mut c) = start_with(&cfg, devices).await;
        assert_eq!(
            c.request(RequestBody::Resume { job_id: 3 }).await,
            ResponseBody::Ok
        );
        assert!(wait_depth_done(&mut c, &d2, 3, Duration::from_secs(200)).await);
        let j = journal(&d2, 3);
        // The frame was not grabbed again, the rows done were not swept again.
        assert_eq!(records(&j, "depth_frame").len(), 1);
        let rows: Vec<u64> = records(&j, "depth_row")
            .iter()
            .map(|r| r["row"].as_u64().unwrap())
            .collect();
        let mut unique = rows.clone();
        unique.sort_unstable();
        unique.dedup();
        assert_eq!(unique.len(), rows.len(), "{rows:?}");
        assert!(rows.len() > rows_before);
        let parts = &records(&j, "depth_parts")[0]["parts"];
        assert!(parts["lrf_cells"].as_u64().unwrap() > 0, "{parts}");
        assert!(
            c.wait_job(3, JobState::Done, Duration::from_secs(400))
                .await,
            "the resumed job completes"
        );
        let r = report(&d2, 3);
        assert_eq!(
            r["depth"]["frames"].as_u64(),
            Some(cfg.depth_camera.frames_per_pose as u64)
        );
        assert_eq!(r["depth"]["source"], "camera+lrf");
        assert!(finds_cell(&r, 1.5), "{r}");
    })
    .await;
}

/// A world whose depth camera reports a sensor fault (`fault`) or is silent, from the start.
fn broken_camera(silent: bool) -> WorldConfig {
    let always = vec![apache_hil_sim::faults::Window {
        from_s: 0.0,
        to_s: f64::INFINITY,
    }];
    let mut faults = apache_hil_sim::faults::FaultConfig::default();
    if silent {
        faults.depthcam_silent = always;
    } else {
        faults.depthcam_fault = always;
    }
    WorldConfig {
        faults,
        ..Default::default()
    }
}

fn fault_texts(j: &[Value]) -> Vec<String> {
    records(j, "fault")
        .iter()
        .filter_map(|r| r["detail"].as_str().map(str::to_owned))
        .collect()
}

#[tokio::test(start_paused = true)]
async fn a_faulted_camera_is_no_frame_and_the_lrf_rows_take_over() {
    let (t, parts, j) = depth_of("dc-fault", DepthSource::Auto, broken_camera(false)).await;
    assert_eq!(parts["source"], "lrf", "{parts}");
    assert_eq!(parts["frames"], 0, "{parts}");
    assert!(parts["lrf_cells"].as_u64().unwrap() > 50, "{parts}");
    let faults = fault_texts(&j);
    assert!(
        faults
            .iter()
            .any(|f| f.contains("no frame at pose 0") && f.contains("reports a fault")),
        "{faults:?}"
    );
    // The faulted frames are answered at once: the camera costs well under a second.
    assert!(parts["camera_time_s"].as_f64().unwrap() < 1.5, "{parts}");
    assert!(t < 120.0, "{t}");
}

#[tokio::test(start_paused = true)]
async fn a_silent_camera_times_out_and_never_hangs_the_job() {
    let (t, parts, j) = depth_of("dc-silent", DepthSource::Auto, broken_camera(true)).await;
    assert_eq!(parts["source"], "lrf", "{parts}");
    let faults = fault_texts(&j);
    assert!(
        faults
            .iter()
            .any(|f| f.contains("no frame at pose 0") && f.contains("no depth frame within")),
        "{faults:?}"
    );
    // Three grabs of at most the configured timeout each, then the LRF.
    let cam_s = parts["camera_time_s"].as_f64().unwrap();
    let timeout_s = DaemonConfig::default().depth_camera.timeout_ms as f64 / 1000.0;
    assert!(cam_s <= 3.0 * timeout_s + 3.0, "{parts}");
    assert!(t < 130.0, "{t}");
}

#[tokio::test(start_paused = true)]
async fn camera_only_depth_with_a_faulted_camera_fails_with_a_clear_reason() {
    let (dir, h, runner, mut cfg) = rig("dc-fault-only", broken_camera(false));
    cfg.depth_source = DepthSource::Camera;
    cfg.planner_silence_timeout_s = 0.0;
    let d2 = dir.clone();
    drive(runner, &dir, async {
        let (_d, mut c) = start_with(&cfg, devices(h, &cfg)).await;
        assert_eq!(
            c.request(risk_1deg(5)).await,
            ResponseBody::JobStarted { job_id: 5 }
        );
        assert!(
            c.wait_job(5, JobState::Failed, Duration::from_secs(60))
                .await
        );
        let r = report(&d2, 5);
        let faults = r["faults"].to_string();
        assert!(faults.contains("no usable frame"), "{r}");
        assert!(faults.contains("reports a fault"), "{r}");
    })
    .await;
}
