//! Bursty links: every device's bytes reach the host in bursts (RMLD every 330 ms, LRF every
//! 70 ms, PTU every 45 ms, as behind USB-serial adapters' latency timers or a host that
//! reads late). Readings keep the pose of their own time: on every raster line across the
//! sample cell the strongest reading sits on the cell, whichever way the line runs.

use std::time::Duration;

use crate::common::*;
use apache_hil_sim::faults::{FaultConfig, LinkFaults};
use apache_hil_sim::world::WorldConfig;

/// Per line across the cell: `(tilt, pan of its strongest reading, ppm·m)`.
fn line_peaks(dir: &std::path::Path) -> Vec<(f64, f64, f64)> {
    let text = std::fs::read_to_string(dir.join("jobs/1/readings.jsonl")).unwrap();
    let mut peaks: Vec<(f64, f64, f64)> = Vec::new();
    for l in text.lines() {
        let v: serde_json::Value = serde_json::from_str(l).unwrap();
        let (p, t, c) = (
            v["pan_deg"].as_f64().unwrap(),
            v["tilt_deg"].as_f64().unwrap(),
            v["ppm_m"].as_f64().unwrap(),
        );
        match peaks.iter_mut().find(|(pt, _, _)| (pt - t).abs() < 0.3) {
            Some(row) if c > row.2 => *row = (row.0, p, c),
            Some(_) => {}
            None => peaks.push((t, p, c)),
        }
    }
    peaks.retain(|&(_, _, c)| c > 100.0);
    peaks
}

fn bursty(ms: f64) -> LinkFaults {
    LinkFaults {
        burst_ms: ms,
        ..Default::default()
    }
}

#[tokio::test(start_paused = true)]
async fn readings_keep_their_pose_over_bursty_links() {
    let faults = FaultConfig {
        ptu: bursty(45.0),
        lrf: bursty(70.0),
        rmld: bursty(330.0),
        ..Default::default()
    };
    let (dir, h, runner, cfg) = rig(
        "bursts",
        WorldConfig {
            faults,
            ..Default::default()
        },
    );
    let test = async {
        let (d, mut c) = start(h, &cfg).await;
        c.run_job(raster(1), 1, Duration::from_secs(600)).await;
        let r = report(&dir, 1);
        assert!(finds_cell(&r, 0.5), "{}", r["leaks"]);
        assert_eq!(
            r["leaks"].as_array().map(Vec::len),
            Some(1),
            "{}",
            r["leaks"]
        );
        let cell_pan = 0.4f64.atan2(4.1).to_degrees();
        let peaks = line_peaks(&dir);
        eprintln!("line peaks (tilt, pan, ppm·m): {peaks:.2?}");
        assert!(peaks.len() >= 2, "{peaks:?}");
        for (t, p, c) in peaks {
            // A reading integrates over the 1° its 10 °/s line sweeps in 100 ms and is tagged
            // at the end of it, so the strongest lies within 1° of the cell; stamped on
            // arrival, a 330 ms burst would move it by up to 3.3° (measured: 2.1° and 2.8°,
            // and three leaks; with the device clocks 0.0° and 0.7°, one leak).
            assert!(
                (p - cell_pan).abs() < 1.0,
                "line at tilt {t:.2}°: strongest reading ({c:.0} ppm·m) at pan {p:.2}°, \
                 the cell is at {cell_pan:.2}°"
            );
        }
        d.shutdown().await;
    };
    drive(runner, &dir, test).await;
}
