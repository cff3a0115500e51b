//! A raster job and a risk job on the paper-lab scene, in simulated time, find the cell.

use std::time::Duration;

use crate::common::*;
use apache_daemon::devices::Devices;
use apache_hil_sim::world::WorldConfig;
use apache_protocol::planner::{Event, HeadState};

/// Distance of the report's first leak from the paper-lab cell's centre, metres; panics with
/// `why` when the leak has no position.
fn cell_error_m(r: &serde_json::Value, why: &str) -> f64 {
    let pos = r["leaks"][0]["position_m"].as_array().expect(why);
    let truth = [4.1, 0.4, 0.815];
    (0..3)
        .map(|i| (pos[i].as_f64().unwrap() - truth[i]).powi(2))
        .sum::<f64>()
        .sqrt()
}

#[tokio::test(start_paused = true)]
async fn raster_job_finds_the_cell() {
    let (dir, h, runner, cfg) = rig("raster", WorldConfig::default());
    let test = async {
        let (d, mut c) = start(h, &cfg).await;
        c.run_job(raster(1), 1, Duration::from_secs(300)).await;
        let r = report(&dir, 1);
        eprintln!("{r}");
        assert_eq!(r["strategy"], "raster");
        assert_eq!(r["state"], "done");
        assert!(r["samples"].as_u64().unwrap() > 50, "{r}");
        assert!(finds_cell(&r, 1.5), "{r}");
        // One cell, one leak: nothing split off it, nothing false elsewhere.
        assert_eq!(r["leaks"].as_array().unwrap().len(), 1, "{r}");
        assert_eq!(
            r["leaks"][0]["ambiguous"], false,
            "the cell sits on a pipe: {r}"
        );
        assert_eq!(r["coverage"].as_array().unwrap().len(), 1, "{r}");
        // The lines are queued on the PTU and blended into each other; the planner's time
        // model follows the firmware, so the flown time is the planned one.
        let (planned, flown) = (
            r["planned_time_s"].as_f64().unwrap(),
            r["scan_time_s"].as_f64().unwrap(),
        );
        assert!(
            (flown - planned).abs() <= 0.02 * planned,
            "flown {flown} s, planned {planned} s"
        );
        // No depth scan, but the co-aligned LRF's ranges during the gas scan place the leak.
        let err = cell_error_m(
            &r,
            "raster leaks are placed by the LRF ranges of the gas scan",
        );
        assert!(err < 0.5, "leak {} m from the cell: {r}", err);
        let idx = c.gas_indices(1);
        assert_eq!(idx.len() as u64, r["samples"].as_u64().unwrap());
        assert!(idx.windows(2).all(|w| w[1] == w[0] + 1));
        assert!(c.events.iter().any(|e| matches!(
            e,
            Event::StateChanged {
                to: HeadState::GasScan,
                ..
            }
        )));
        assert!(c
            .events
            .iter()
            .any(|e| matches!(e, Event::LeakFound { job_id: 1, .. })));
        d.shutdown().await;
    };
    drive(runner, &dir, test).await;
}

#[tokio::test(start_paused = true)]
async fn risk_job_finds_the_cell_and_confirm_confirms_it() {
    let (dir, h, runner, cfg) = rig("risk", WorldConfig::default());
    let test = async {
        let (d, mut c) = start(h, &cfg).await;
        c.run_job(risk(2), 2, Duration::from_secs(600)).await;
        let r = report(&dir, 2);
        eprintln!("{r}");
        assert_eq!(r["strategy"], "risk");
        assert!(r["depth_scan_time_s"].as_f64().unwrap() > 0.0);
        assert!(!r["regions"].as_array().unwrap().is_empty());
        assert!(finds_cell(&r, 1.5), "{r}");
        assert_eq!(r["leaks"].as_array().unwrap().len(), 1, "{r}");
        let leak = &r["leaks"][0];
        assert!(leak["significance_sigma"].as_f64().unwrap() > 10.0, "{r}");
        assert!(leak["integrated_ppm_m_deg2"].as_f64().unwrap() > 0.0, "{r}");
        let coverage = r["coverage"].as_array().unwrap();
        assert_eq!(
            coverage.len(),
            r["regions"].as_array().unwrap().len(),
            "{r}"
        );
        assert!(coverage
            .iter()
            .all(|c| c["min_plume_deg"].as_f64().unwrap() >= 0.0));
        let err = cell_error_m(&r, "risk jobs know the depth");
        assert!(err < 0.5, "leak {} m from the cell: {r}", err);
        for f in [
            "report.json",
            "gas.png",
            "risk.png",
            "cloud.ply",
            "plan.json",
            "readings.jsonl",
        ] {
            assert!(dir.join("jobs/2").join(f).exists(), "{f}");
        }
        // A confirm job around the found leak.
        let (p, t) = (
            leak["pan_deg"].as_f64().unwrap(),
            leak["tilt_deg"].as_f64().unwrap(),
        );
        let req = apache_protocol::planner::RequestBody::StartConfirm(
            apache_protocol::planner::ConfirmRequest {
                job_id: 3,
                center: apache_protocol::ptu::PanTilt::from_deg(p, t).unwrap(),
                radius: 2_000,
            },
        );
        c.run_job(req, 3, Duration::from_secs(300)).await;
        let r = report(&dir, 3);
        assert_eq!(r["strategy"], "confirm");
        assert_eq!(r["confirmed"], true, "{r}");
        assert!(r["peak_ppm_m"].as_f64().unwrap() > 500.0);
        assert!(c.events.iter().any(|e| matches!(
            e,
            Event::StateChanged {
                to: HeadState::DepthScan,
                ..
            }
        )));
        d.shutdown().await;
    };
    drive(runner, &dir, test).await;
}

#[tokio::test(start_paused = true)]
async fn raster_job_with_the_ptu_on_can() {
    use apache_daemon::devices::can::{MemCanBus, MemCanOpener};
    use apache_daemon::devices::StreamConnector;
    use std::sync::Arc;
    let (dir, h, runner, cfg) = rig("can", WorldConfig::default());
    let test = async {
        let node = apache_hil_sim::ptu::SimPtuConfig::default().node_id;
        let (opener, plug) = MemCanOpener::new(node);
        plug.send(MemCanBus {
            tx: h.can.tx,
            rx: h.can.rx,
        })
        .await
        .unwrap();
        let devices = Devices::with_can_ptu(
            opener,
            Arc::new(StreamConnector::new(h.lrf, "lrf")),
            Arc::new(StreamConnector::new(h.rmld, "rmld")),
            &cfg.driver_settings(),
        );
        let (d, mut c) = start_with(&cfg, devices).await;
        c.run_job(raster(1), 1, Duration::from_secs(300)).await;
        let r = report(&dir, 1);
        assert!(finds_cell(&r, 1.5), "{r}");
        d.shutdown().await;
    };
    drive(runner, &dir, test).await;
}

#[tokio::test(start_paused = true)]
async fn gas_free_raster_job_reports_no_leak() {
    let dir = data_dir("gas-free");
    let mut scene = apache_hil_sim::scene::Scene::paper_lab();
    scene.gas.clear();
    let (h, runner) = sim(apache_hil_sim::world::World::new(
        scene,
        WorldConfig::default(),
    ));
    let cfg = config(&dir);
    let test = async {
        let (d, mut c) = start(h, &cfg).await;
        c.run_job(raster(1), 1, Duration::from_secs(300)).await;
        let r = report(&dir, 1);
        assert_eq!(r["state"], "done", "{r}");
        assert!(r["samples"].as_u64().unwrap() > 50, "{r}");
        assert_eq!(r["leaks"].as_array().unwrap().len(), 0, "{r}");
        assert!(!c
            .events
            .iter()
            .any(|e| matches!(e, Event::LeakFound { .. })));
        d.shutdown().await;
    };
    drive(runner, &dir, test).await;
}
