//! Two jobs on one scene from two head poses (inspection points): a plume in free air, which
//! one view can only place somewhere along its beam, is triangulated from both; once with
//! the daemon restarted on a new `[head]`, once with one daemon told each job's pose
//! (`StartInspectionAt`, then a confirming scan `StartConfirmAt`) while a robot moves the
//! head between the jobs.

use std::time::Duration;

use crate::common::*;
use apache_daemon::{DaemonConfig, HeadGeometry};
use apache_hil_sim::scene::{GasVolume, Scene};
use apache_hil_sim::world::{World, WorldConfig};
use apache_protocol::planner::{
    ConfirmRequest, HeadPose, InspectionRequest, LineParams, NackCode, RequestBody, ResponseBody,
    Strategy, Window,
};
use apache_protocol::ptu::PanTilt;
use nalgebra::Vector3;

/// The plume: in free air, 2 m in front of paper-lab's wall.
const PLUME: [f64; 3] = [2.5, 0.4, 1.05];

/// Paper-lab with the cell replaced by the plume and the head at `head`.
fn scene(head: HeadGeometry) -> Scene {
    let mut s = Scene::paper_lab();
    s.head.position = Vector3::from(head.position_m);
    s.head.yaw_deg = head.yaw_deg;
    s.gas = vec![GasVolume::Gaussian {
        center: Vector3::from(PLUME),
        sigma: Vector3::new(0.06, 0.06, 0.06),
        // ≈ 750 ppm·m through its centre.
        peak_ppm: 5_000.0,
    }];
    s
}

/// A 1° raster over ±4° around where the plume is seen from `head`.
fn raster_at(job_id: u32, head: &HeadGeometry) -> RequestBody {
    RequestBody::StartInspection(inspection_towards(job_id, head))
}

/// `head` as the wire carries it.
fn wire_pose(head: &HeadGeometry) -> HeadPose {
    let mm = |m: f64| (m * 1000.0).round() as i32;
    HeadPose {
        position_mm: head.position_m.map(mm),
        yaw: (head.yaw_deg * 1000.0).round() as i32,
    }
}

/// The raster of [`raster_at`] from `head`, which the request names.
fn raster_from(job_id: u32, head: &HeadGeometry) -> RequestBody {
    RequestBody::StartInspectionAt {
        request: inspection_towards(job_id, head),
        head: wire_pose(head),
    }
}

/// Pan and tilt (degrees, head frame) at which `head` sees the plume.
fn plume_seen_from(head: &HeadGeometry) -> (f64, f64) {
    let d = [
        PLUME[0] - head.position_m[0],
        PLUME[1] - head.position_m[1],
        PLUME[2] - head.position_m[2],
    ];
    let pan = d[1].atan2(d[0]).to_degrees() - head.yaw_deg;
    let tilt = d[2].atan2(d[0].hypot(d[1])).to_degrees();
    (pan, tilt)
}

fn mdeg(a: f64) -> i32 {
    (a * 1000.0).round() as i32
}

fn inspection_towards(job_id: u32, head: &HeadGeometry) -> InspectionRequest {
    let (pan, tilt) = plume_seen_from(head);
    InspectionRequest {
        job_id,
        window: Window {
            min: PanTilt::new(mdeg(pan - 4.0), mdeg(tilt - 4.0)),
            max: PanTilt::new(mdeg(pan + 4.0), mdeg(tilt + 4.0)),
        },
        strategy: Strategy::Raster(LineParams {
            spacing: 1_000,
            velocity: 10_000,
        }),
        depth_resolution: 0,
    }
}

/// A confirming scan (the daemon's default radius) around where `head`, which the request
/// names, sees the plume.
fn confirm_from(job_id: u32, head: &HeadGeometry) -> RequestBody {
    let (pan, tilt) = plume_seen_from(head);
    RequestBody::StartConfirmAt {
        request: ConfirmRequest {
            job_id,
            center: PanTilt::new(mdeg(pan), mdeg(tilt)),
            radius: 0,
        },
        head: wire_pose(head),
    }
}

/// The two inspection points: A in front of the plume, B 2 m to the right, turned towards it
/// (the beams cross at about 35°).
fn poses() -> (HeadGeometry, HeadGeometry) {
    (
        HeadGeometry {
            position_m: [0.0, 0.0, 1.0],
            yaw_deg: 0.0,
        },
        HeadGeometry {
            position_m: [0.0, -2.0, 1.0],
            yaw_deg: 40.0,
        },
    )
}

/// The one leak of job `job` from a single view: somewhere along the beam, not placed.
fn one_ambiguous_leak(dir: &std::path::Path, job: u32) {
    let one = report(dir, job);
    let leaks = one["leaks"].as_array().unwrap();
    assert_eq!(leaks.len(), 1, "{one}");
    assert!(leaks[0]["ambiguous"].as_bool().unwrap(), "{one}");
    assert!(leaks[0]["position_m"].is_null(), "{one}");
    assert!(
        one.get("triangulated").is_none(),
        "nothing to pair with yet: {one}"
    );
}

/// Job `job`'s one leak, triangulated with job `earlier`'s within 0.1 m of the plume;
/// returns the report.
fn triangulated_with(dir: &std::path::Path, job: u32, earlier: u32) -> serde_json::Value {
    let two = report(dir, job);
    assert_eq!(two["leaks"].as_array().unwrap().len(), 1, "{two}");
    let tri = two["triangulated"].as_array().expect("triangulated");
    assert_eq!(tri.len(), 1, "{two}");
    let t = &tri[0];
    let err = dist(&t["position_m"], PLUME);
    println!(
        "triangulated {} sigma {} m, miss {} m, angle {} deg, baseline {} m: {err:.3} m from \
         the plume",
        t["position_m"], t["sigma_m"], t["miss_m"], t["angle_deg"], t["baseline_m"]
    );
    assert!(err < 0.1, "{err} m off: {t}");
    assert_eq!(t["jobs"], serde_json::json!([job, earlier]));
    assert_eq!(t["leak"], 0);
    let sigma = t["sigma_m"].as_f64().unwrap();
    assert!(sigma > 0.0 && sigma < 0.1, "{t}");
    // Far better than the single view: the plume could be anywhere in its range interval.
    let r = &two["leaks"][0]["range_m"];
    let span = r[1].as_f64().unwrap() - r[0].as_f64().unwrap();
    assert!(span > 10.0 * err, "range interval {r} vs error {err}");
    two
}

/// Runs `test` while the simulators run; a simulator ending as its daemon shuts down does
/// not end the test.
async fn with_sims(
    runners: Vec<apache_hil_sim::ports::SimRunner<tokio::io::DuplexStream>>,
    test: impl std::future::Future<Output = ()>,
) {
    let sims = futures_util::future::join_all(runners.into_iter().map(|r| async move {
        r.run().await;
        std::future::pending::<()>().await
    }));
    tokio::select! {
        _ = sims => unreachable!(),
        _ = test => {}
    }
}

/// The head pose a job's file `name` (report.json, readings.meta.json) states.
fn stated_head(dir: &std::path::Path, job: u32, name: &str) -> HeadGeometry {
    let b = std::fs::read(dir.join("jobs").join(job.to_string()).join(name)).unwrap();
    let v: serde_json::Value = serde_json::from_slice(&b).unwrap();
    serde_json::from_value(v["head"].clone()).unwrap()
}

fn dist(a: &serde_json::Value, b: [f64; 3]) -> f64 {
    (0..3)
        .map(|i| (a[i].as_f64().unwrap() - b[i]).powi(2))
        .sum::<f64>()
        .sqrt()
}

#[tokio::test(start_paused = true)]
async fn a_plume_in_free_air_seen_from_two_poses_is_triangulated() {
    let dir = data_dir("triangulation");
    let (a, b) = poses();
    let (ha, run_a) = sim(World::new(scene(a), WorldConfig::default()));
    let (hb, run_b) = sim(World::new(scene(b), WorldConfig::default()));
    let cfg_at = |head| DaemonConfig {
        head,
        ..config(&dir)
    };
    let test = async {
        let cfg = cfg_at(a);
        let (d, mut c) = start(ha, &cfg).await;
        c.run_job(raster_at(1, &a), 1, Duration::from_secs(300))
            .await;
        d.shutdown().await;
        one_ambiguous_leak(&dir, 1);
        drop(c);

        let cfg = cfg_at(b);
        let (d, mut c) = start(hb, &cfg).await;
        c.run_job(raster_at(2, &b), 2, Duration::from_secs(300))
            .await;
        d.shutdown().await;
        triangulated_with(&dir, 2, 1);
        drop(c);
    };
    with_sims(vec![run_a, run_b], test).await;
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(start_paused = true)]
async fn one_daemon_told_each_jobs_head_pose_triangulates_across_them() {
    let dir = data_dir("triangulation-pose");
    let (a, b) = poses();
    // The simulated head starts at A; the daemon's `[head]` is somewhere else again, so a
    // job that fell back on it would place its beams wrongly and miss the plume.
    let (h, runner) = sim(World::new(scene(a), WorldConfig::default()));
    let robot = runner.control();
    let cfg = DaemonConfig {
        head: HeadGeometry {
            position_m: [5.0, 5.0, 3.0],
            yaw_deg: -120.0,
        },
        ..config(&dir)
    };
    let test = async {
        let (d, mut c) = start(h, &cfg).await;
        c.run_job(raster_from(1, &a), 1, Duration::from_secs(300))
            .await;
        one_ambiguous_leak(&dir, 1);
        assert_eq!(stated_head(&dir, 1, "report.json"), a);
        assert_eq!(stated_head(&dir, 1, "readings.meta.json"), a);

        // The robot drives to the second inspection point.
        robot.with(|w| {
            w.scene.head.position = Vector3::from(b.position_m);
            w.scene.head.yaw_deg = b.yaw_deg;
        });
        // Poses the wire can carry but no plant has are refused, for an inspection and a
        // confirming scan alike, before anything moves (the head settles first: the last
        // line's ramp-out may still be running).
        c.drain_for(Duration::from_secs(3)).await;
        let before = robot.pose_deg();
        for bad in [
            HeadPose {
                position_mm: [0, i32::MIN, 1_000],
                yaw: 0,
            },
            HeadPose {
                position_mm: [0, 0, 10_000_001],
                yaw: 0,
            },
            HeadPose {
                position_mm: [0, 0, 1_000],
                yaw: 360_001,
            },
        ] {
            let RequestBody::StartConfirmAt { request, .. } = confirm_from(9, &b) else {
                unreachable!()
            };
            for body in [
                RequestBody::StartInspectionAt {
                    request: inspection_towards(9, &b),
                    head: bad,
                },
                RequestBody::StartConfirmAt { request, head: bad },
            ] {
                let r = c.request(body.clone()).await;
                assert!(
                    matches!(
                        r,
                        ResponseBody::Nack {
                            code: NackCode::InvalidArgument,
                            ..
                        }
                    ),
                    "{body:?}: {r:?}"
                );
            }
        }
        c.drain_for(Duration::from_secs(2)).await;
        let after = robot.pose_deg();
        assert!(
            (after.0 - before.0).abs() < 0.01 && (after.1 - before.1).abs() < 0.01,
            "a refused pose moved the head: {before:?} -> {after:?}"
        );
        assert!(
            !dir.join("jobs").join("9").exists(),
            "a refused job was journaled"
        );

        // From B, a confirming scan where the plume should be.
        c.run_job(confirm_from(2, &b), 2, Duration::from_secs(300))
            .await;
        d.shutdown().await;
        assert_eq!(stated_head(&dir, 2, "report.json"), b);
        assert_eq!(stated_head(&dir, 2, "readings.meta.json"), b);
        // The journal keeps the job's pose, so a resumed job keeps its inspection point.
        let journal =
            std::fs::read_to_string(dir.join("jobs").join("2").join("journal.jsonl")).unwrap();
        let start = journal.lines().next().unwrap();
        assert!(
            start.contains(r#""head":{"position_m":[0.0,-2.0,1.0],"yaw_deg":40.0}"#),
            "{start}"
        );
        let two = triangulated_with(&dir, 2, 1);
        let t = &two["triangulated"][0];
        assert!(
            (t["baseline_m"].as_f64().unwrap() - 2.0).abs() < 1e-6,
            "{t}"
        );
        drop(c);
    };
    with_sims(vec![runner], test).await;
    let _ = std::fs::remove_dir_all(&dir);
}
