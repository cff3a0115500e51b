//! A risk job killed after the refiner asked for a fine raster and resumed: the refinement is
//! neither lost nor flown twice, and the report's refinements and `from_refinement` flags are
//! those of the same job run without interruption.

use std::time::Duration;

use crate::common::*;
use apache_daemon::devices::Devices;
use apache_hil_sim::scene::{GasVolume, Scene};
use apache_hil_sim::world::{World, WorldConfig};
use apache_protocol::planner::{JobState, RequestBody, ResponseBody};
use nalgebra::Vector3;

/// Paper-lab with the cell moved onto the bare wall above the pipes (a low-risk plane, so the
/// risk plan crosses it with coarse lines and the refiner has to look closely).
fn scene() -> Scene {
    let mut s = Scene::paper_lab();
    s.gas = vec![GasVolume::Sphere {
        center: Vector3::new(4.3, -0.4, 2.3),
        radius: 0.25,
        ppm: 2_000.0,
    }];
    s
}

fn job() -> RequestBody {
    wall_risk_job(1)
}

/// The refinements journaled by splices, in journal order.
fn journaled_refinements(dir: &std::path::Path) -> Vec<serde_json::Value> {
    journal(dir, 1)
        .into_iter()
        .filter(|r| r["t"] == "splice")
        .flat_map(|r| r["refined"].as_array().cloned().unwrap_or_default())
        .collect()
}

/// Whether every leak of `b` has one of `a` within 1°.
fn finds_leak_near(a: &serde_json::Value, b: &serde_json::Value) -> bool {
    let pose = |l: &serde_json::Value| {
        [
            l["pan_deg"].as_f64().unwrap(),
            l["tilt_deg"].as_f64().unwrap(),
        ]
    };
    b["leaks"].as_array().unwrap().iter().all(|lb| {
        a["leaks"].as_array().unwrap().iter().any(|la| {
            let (p, q) = (pose(la), pose(lb));
            (p[0] - q[0]).hypot(p[1] - q[1]) < 1.0
        })
    })
}

fn flags(r: &serde_json::Value) -> Vec<bool> {
    r["leaks"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| l["from_refinement"].as_bool().unwrap())
        .collect()
}

#[tokio::test(start_paused = true)]
async fn a_resumed_job_remembers_where_it_refined() {
    let (dir_a, dir_b) = (data_dir("refine-whole"), data_dir("refine-killed"));
    let (ha, run_a) = sim(World::new(scene(), WorldConfig::default()));
    let (hb, run_b) = sim(World::new(scene(), WorldConfig::default()));
    let test = async {
        // Uninterrupted.
        let cfg = config(&dir_a);
        let (d, mut c) = start(ha, &cfg).await;
        c.run_job(job(), 1, Duration::from_secs(900)).await;
        d.shutdown().await;
        drop(c);
        let whole = report(&dir_a, 1);
        let refs = whole["refinements"].as_array().unwrap().clone();
        assert!(!refs.is_empty(), "the job must refine: {whole}");
        assert!(flags(&whole).iter().any(|f| *f), "{whole}");
        assert_eq!(journaled_refinements(&dir_a).len(), refs.len());

        // Killed once the first refinement is journaled, a few readings into its raster.
        let mut cfg = config(&dir_b);
        cfg.planner_silence_timeout_s = 0.0;
        let devices = Devices::from_streams(hb.ptu, hb.lrf, hb.rmld, &cfg);
        let (d, mut c) = start_with(&cfg, devices.clone()).await;
        assert_eq!(
            c.request(job()).await,
            ResponseBody::JobStarted { job_id: 1 }
        );
        let t0 = tokio::time::Instant::now();
        while journaled_refinements(&dir_b).is_empty() {
            assert!(tokio::time::Instant::now() - t0 < Duration::from_secs(900));
            c.drain_for(Duration::from_millis(100)).await;
        }
        c.drain_for(Duration::from_millis(1500)).await;
        drop(d);
        drop(c);
        tokio::time::sleep(Duration::from_secs(1)).await;
        let before = journaled_refinements(&dir_b).len();

        let (d, mut c) = start_with(&cfg, devices).await;
        assert_eq!(
            c.request(RequestBody::Resume { job_id: 1 }).await,
            ResponseBody::Ok
        );
        assert!(
            c.wait_job(1, JobState::Done, Duration::from_secs(900))
                .await
        );
        d.shutdown().await;
        let resumed = report(&dir_b, 1);
        println!(
            "uninterrupted: refinements {} leaks {:?}; killed after {before}, resumed: \
             refinements {} leaks {:?}",
            whole["refinements"],
            flags(&whole),
            resumed["refinements"],
            flags(&resumed)
        );
        // Not lost: every refinement asked for before the kill is in the report, at its place.
        let again = resumed["refinements"].as_array().unwrap();
        let journaled = journaled_refinements(&dir_b);
        for r in journaled.iter().take(before) {
            assert!(
                again.iter().any(|a| a["center_deg"] == r["center_deg"]),
                "refinement {r} lost: {resumed}"
            );
        }
        // Not flown twice: each place once (the refiner's rule: an excess inside a window
        // already flown, i.e. a low line's ±refine radius clipped to the job's window, does
        // not trigger again), each one journaled once.
        let radius = apache_analysis::planning::PlannerConfig::default().refine_radius_deg;
        let win = |axis: &str, k: usize| resumed["window"][axis][k].as_f64().unwrap();
        let inside_job = |p: &serde_json::Value| {
            let (pan, tilt) = (p[0].as_f64().unwrap(), p[1].as_f64().unwrap());
            (win("pan_deg", 0)..=win("pan_deg", 1)).contains(&pan)
                && (win("tilt_deg", 0)..=win("tilt_deg", 1)).contains(&tilt)
        };
        for (i, a) in again.iter().enumerate() {
            for b in again.iter().skip(i + 1) {
                let near = (0..2).all(|k| {
                    (a["center_deg"][k].as_f64().unwrap() - b["center_deg"][k].as_f64().unwrap())
                        .abs()
                        <= radius
                });
                assert!(
                    !(near && inside_job(&b["center_deg"])),
                    "{a} and {b} refine one place twice: {resumed}"
                );
            }
        }
        assert_eq!(journaled.len(), again.len(), "{resumed}");
        // The leaks and their flags are the uninterrupted job's (the two runs' readings are
        // not bit-identical, so the refinements' exact places may differ after the kill).
        assert_eq!(flags(&resumed), flags(&whole), "{resumed}");
        assert!(finds_leak_near(&resumed, &whole), "{resumed}");
    };
    // The first simulator ends when its daemon shuts down; the test goes on with the other.
    let run_a = async {
        let _ = run_a.run().await;
        std::future::pending::<()>().await
    };
    tokio::select! {
        _ = run_a => unreachable!(),
        _ = run_b.run() => unreachable!(),
        _ = test => {}
    }
    let _ = std::fs::remove_dir_all(&dir_a);
    let _ = std::fs::remove_dir_all(&dir_b);
}
