//! Fault injection: 1 % byte loss on every link, a 3 s RMLD silence and a 3 s PTU port
//! disconnect during the scan; the job still completes and finds the cell.

use std::time::Duration;

use crate::common::*;
use apache_hil_sim::faults::{FaultConfig, LinkFaults, Window};
use apache_hil_sim::world::WorldConfig;

#[tokio::test(start_paused = true)]
async fn job_survives_loss_silence_and_disconnect() {
    let lossy = LinkFaults {
        loss_rate: 0.01,
        ..Default::default()
    };
    let faults = FaultConfig {
        ptu: LinkFaults {
            disconnect: vec![Window {
                from_s: 14.0,
                to_s: 17.0,
            }],
            ..lossy.clone()
        },
        lrf: lossy.clone(),
        rmld: lossy,
        rmld_silent: vec![Window {
            from_s: 8.0,
            to_s: 11.0,
        }],
        ..Default::default()
    };
    let (dir, h, runner, cfg) = rig(
        "faults",
        WorldConfig {
            faults,
            ..Default::default()
        },
    );
    let control = h.control.clone();
    let test = async {
        let (d, mut c) = start(h, &cfg).await;
        c.run_job(raster(1), 1, Duration::from_secs(600)).await;
        let r = report(&dir, 1);
        eprintln!("{r}");
        assert!(finds_cell(&r, 1.5), "{r}");
        let faults = r["faults"].as_array().unwrap();
        assert!(
            faults.iter().any(|f| f.as_str().unwrap().contains("RMLD")),
            "{r}"
        );
        assert!(
            faults.iter().any(|f| f.as_str().unwrap().contains("PTU")),
            "{r}"
        );
        // Every announced reading is in the report.
        let idx = c.gas_indices(1);
        assert_eq!(idx.len() as u64, r["samples"].as_u64().unwrap());
        assert!(
            control.time_s() > 17.0,
            "the faults happened during the run"
        );
        d.shutdown().await;
    };
    let watch_limits = async {
        // The PTU never leaves its soft limits (ground truth, checked every 10 ms).
        loop {
            let (p, t) = control.pose_deg();
            assert!(p.abs() <= 170.5 && t.abs() <= 60.5, "pose {p} {t}");
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    };
    drive(runner, &dir, async {
        tokio::select! { _ = test => {}, _ = watch_limits => {} }
    })
    .await;
}

#[tokio::test(start_paused = true)]
async fn keep_out_zone_is_never_entered_during_a_job() {
    use apache_daemon::KeepOut;
    let (dir, h, runner, mut cfg) = rig("keepout", WorldConfig::default());
    let control = h.control.clone();
    // A box across the middle of the window: rows must be clipped and slews routed around.
    let k = KeepOut {
        pan_deg: [3.0, 6.0],
        tilt_deg: [-4.0, -1.0],
    };
    cfg.keep_out = vec![k];
    let test = async {
        let (d, mut c) = start(h, &cfg).await;
        c.run_job(raster(1), 1, Duration::from_secs(300)).await;
        let r = report(&dir, 1);
        assert!(r["samples"].as_u64().unwrap() > 20, "{r}");
        // No reading was taken inside the box.
        let lines = std::fs::read_to_string(dir.join("jobs/1/readings.jsonl")).unwrap();
        for l in lines.lines() {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            let (p, t) = (
                v["pan_deg"].as_f64().unwrap(),
                v["tilt_deg"].as_f64().unwrap(),
            );
            assert!(
                !(p > 3.05 && p < 5.95 && t > -3.95 && t < -1.05),
                "reading inside keep-out: {v}"
            );
        }
        d.shutdown().await;
    };
    let watch = async {
        // Ground truth every millisecond: the beam never enters the box (0.05° tolerance for
        // servo overshoot at its edges).
        loop {
            let (p, t) = control.pose_deg();
            assert!(
                !(p > k.pan_deg[0] + 0.05
                    && p < k.pan_deg[1] - 0.05
                    && t > k.tilt_deg[0] + 0.05
                    && t < k.tilt_deg[1] - 0.05),
                "PTU inside the keep-out zone at {p:.3}, {t:.3}"
            );
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
    };
    drive(runner, &dir, async {
        tokio::select! { _ = test => {}, _ = watch => {} }
    })
    .await;
}
