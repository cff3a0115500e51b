//! The whole paper-lab aperture through the daemon, raster then risk (prints the figures):
//! at the demo's 1° depth grid both must find the sample cell and risk must be at least 50 %
//! faster; the 0.5° run only reports its figures.

use std::time::Duration;

use crate::common::*;
use apache_hil_sim::world::WorldConfig;
use apache_protocol::planner::{
    InspectionRequest, LineParams, RequestBody, RiskParams, Strategy, Window,
};
use apache_protocol::ptu::PanTilt;

/// World position of the paper-lab sample cell (scene file).
const CELL: [f64; 3] = [4.1, 0.4, 0.815];

#[tokio::test(start_paused = true)]
#[ignore = "full-window run (a few s wall); run with --ignored --nocapture"]
async fn paper_lab_full_window_1deg_depth() {
    full_window("full1deg", 1_000, true).await;
}

#[tokio::test(start_paused = true)]
#[ignore = "full-window run (~10-30 s wall); run with --ignored --nocapture"]
async fn paper_lab_full_window_half_deg_depth() {
    full_window("full05deg", 500, false).await;
}

/// Raster then risk over the whole aperture with the risk job's depth grid at
/// `depth_mdeg`; with `strict`, both must find the cell and risk must save ≥ 50 %.
async fn full_window(name: &str, depth_mdeg: u32, strict: bool) {
    let (dir, h, runner, cfg) = rig(name, WorldConfig::default());
    let window = Window {
        min: PanTilt::new(-25_000, -25_000),
        max: PanTilt::new(25_000, 25_000),
    };
    let test = async {
        let (d, mut c) = start(h, &cfg).await;
        let jobs = [
            (
                1,
                Strategy::Raster(LineParams {
                    spacing: 1_000,
                    velocity: 10_000,
                }),
                0,
            ),
            (
                2,
                Strategy::RiskBased(RiskParams {
                    adaptive: true,
                    ..Default::default()
                }),
                depth_mdeg,
            ),
        ];
        let mut times = Vec::new();
        for (id, strategy, depth_resolution) in jobs {
            let req = RequestBody::StartInspection(InspectionRequest {
                job_id: id,
                window,
                strategy,
                depth_resolution,
            });
            c.run_job(req, id, Duration::from_secs(3000)).await;
            let r = report(&dir, id);
            let scan = r["scan_time_s"].as_f64().unwrap();
            println!(
                "job {id} {}: scan {scan:.1} s, depth {:.1} s, planned {:.1} s, {} samples, leaks {}",
                r["strategy"],
                r["depth_scan_time_s"].as_f64().unwrap(),
                r["planned_time_s"].as_f64().unwrap(),
                r["samples"],
                r["leaks"]
            );
            if strict {
                assert!(finds_cell(&r, 1.5), "job {id} missed the cell: {r}");
            }
            if id == 2 {
                for level in ["high", "medium", "low"] {
                    let regs: Vec<&serde_json::Value> = r["regions"]
                        .as_array()
                        .map(|a| a.iter().filter(|g| g["risk"] == level).collect())
                        .unwrap_or_default();
                    let cells: u64 = regs.iter().filter_map(|g| g["cells"].as_u64()).sum();
                    println!("  {level}: {} regions, {cells} cells", regs.len());
                }
                let err = r["leaks"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .filter_map(|l| {
                        let p = l["position_m"].as_array()?;
                        let d: f64 = (0..3)
                            .map(|k| (p[k].as_f64().unwrap_or(1e9) - CELL[k]).powi(2))
                            .sum();
                        Some(d.sqrt())
                    })
                    .fold(f64::INFINITY, f64::min);
                println!("risk leak position error {err:.3} m");
            }
            times.push(scan);
        }
        let reduction = 100.0 * (1.0 - times[1] / times[0]);
        println!("reduction {reduction:.1} %");
        if strict {
            assert!(reduction >= 50.0, "reduction {reduction:.1} %");
        }
        d.shutdown().await;
    };
    drive(runner, &dir, test).await;
}
