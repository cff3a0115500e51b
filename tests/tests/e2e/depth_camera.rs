//! The depth camera over real pseudo-terminals: `hil-sim` serves its simulated camera on a
//! PTY of its own and `apache-head run` takes it as `ports.depthcam_serial`
//! (`depth_source = "auto"`, the default):
//! - a risk inspection makes its depth map from camera frames in under a quarter of the LRF
//!   rows' time (the same window, LRF only, timed on a second daemon) and finds the cell;
//! - a camera that reports a sensor fault (`[[depthcam_fault]]` in the simulator's fault
//!   file) is "no frame": the job warns, ranges the window with LRF rows, says so in its
//!   report and still finds the cell.

use std::path::Path;
use std::time::{Duration, Instant};

use apache_tests::{angles_to, ctl_json, has_leak_near, scene, start_head, start_sim, Head};
use serde_json::Value;

use crate::scratch;

/// The sample cell of `small-lab.toml` and the head it is seen from.
const CELL: [f64; 3] = [4.1, 0.4, 0.815];
const HEAD: [f64; 3] = [0.0, 0.0, 1.0];

/// `apache-ctl inspect --strategy risk` over the small lab's window; its final JSON.
fn inspect_risk(head: &Head, job: &str, dir: &Path) -> Value {
    let (code, v) = ctl_json(
        &head.planner,
        &[
            "inspect",
            "--strategy",
            "risk",
            "--window",
            "0,12,-8,3",
            "--job",
            job,
        ],
        Duration::from_secs(90),
        dir,
    )
    .unwrap_or_else(|e| panic!("{e}\n{}", head.proc.log_tail()));
    assert_eq!(code, 0, "apache-ctl failed: {v}\n{}", head.proc.log_tail());
    assert_eq!(v["state"], "done", "{v}");
    v
}

fn finds_the_cell(report: &Value) -> bool {
    let (pan, tilt) = angles_to(HEAD, CELL);
    has_leak_near(&report["leaks"], pan, tilt, 1.5)
}

/// The journal records of job `job` under `data`, `<crc> <json>` per line.
fn journal(data: &Path, job: u32) -> Vec<Value> {
    std::fs::read_to_string(data.join(format!("jobs/{job}/journal.jsonl")))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str(l.split_once(' ')?.1).ok())
        .collect()
}

#[test]
fn risk_inspection_with_the_depth_camera_finds_the_cell_in_a_fraction_of_the_depth_time() {
    let _one = crate::one_at_a_time();
    let dir = scratch("pty_depth_camera");
    let sim = start_sim(&scene("small-lab.toml"), &[], &dir).unwrap();
    let cam = sim.camera_args();
    let cam: Vec<&str> = cam.iter().map(String::as_str).collect();
    let head = start_head(&sim, &dir.join("data"), &cam, &dir).unwrap();
    let t0 = Instant::now();
    let v = inspect_risk(&head, "1", &dir);
    eprintln!("risk inspection with the camera: {:?} wall", t0.elapsed());
    let report = &v["report"];
    let depth = &report["depth"];
    assert!(
        depth["source"]
            .as_str()
            .is_some_and(|s| s.starts_with("camera")),
        "the camera was not used: {report}"
    );
    assert!(depth["frames"].as_u64().unwrap_or(0) > 0, "{report}");
    assert!(finds_the_cell(report), "{}", report["leaks"]);
    assert!(report.get("fallback").is_none(), "{report}");
    let camera_s = report["depth_scan_time_s"].as_f64().unwrap();
    drop(head);

    // The same window's depth map from the LRF alone: a second daemon on the same
    // simulator, aborted once its depth scan is journaled.
    let data = dir.join("data-lrf");
    let head = start_head(
        &sim,
        &data,
        &[
            "--set",
            "depth_source=\"lrf\"",
            "--set",
            "planner_silence_timeout_s=0",
        ],
        &dir,
    )
    .unwrap();
    let (code, v) = ctl_json(
        &head.planner,
        &[
            "inspect",
            "--strategy",
            "risk",
            "--window",
            "0,12,-8,3",
            "--job",
            "2",
            "--no-wait",
        ],
        Duration::from_secs(20),
        &dir,
    )
    .unwrap_or_else(|e| panic!("{e}\n{}", head.proc.log_tail()));
    assert_eq!(code, 0, "{v}");
    // The LRF's depth scan is timed from the daemon entering it; it need not run to its end
    // to show it takes more than four times the camera's (the test's wall time stays short).
    let t1 = Instant::now();
    loop {
        let (_, st) = ctl_json(&head.planner, &["status"], Duration::from_secs(10), &dir)
            .unwrap_or_else(|e| panic!("{e}\n{}", head.proc.log_tail()));
        if st["state"] == "depth_scan" {
            break;
        }
        assert!(
            t1.elapsed() < Duration::from_secs(30),
            "no depth scan: {st}\n{}",
            head.proc.log_tail()
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let t_depth = Instant::now();
    let bound_s = 4.0 * camera_s;
    let lrf_s = loop {
        let j = journal(&data, 2);
        if let Some(d) = j.iter().find(|r| r["t"] == "depth_done") {
            let parts = j.iter().find(|r| r["t"] == "depth_parts").unwrap();
            assert_eq!(parts["parts"]["source"], "lrf", "{parts}");
            break d["time_s"].as_f64().unwrap();
        }
        let so_far = t_depth.elapsed().as_secs_f64();
        if so_far > bound_s {
            break so_far;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let _ = ctl_json(
        &head.planner,
        &["abort", "2"],
        Duration::from_secs(20),
        &dir,
    );
    eprintln!("depth map: camera {camera_s:.2} s, LRF rows {lrf_s:.2} s (or more)");
    assert!(
        lrf_s >= bound_s,
        "camera {camera_s:.2} s is not far below the LRF's {lrf_s:.2} s"
    );
}

#[test]
fn a_faulted_depth_camera_is_no_frame_and_lrf_rows_take_over() {
    let _one = crate::one_at_a_time();
    let dir = scratch("pty_depth_camera_fault");
    let faults = dir.join("faults.toml");
    std::fs::write(&faults, "[[depthcam_fault]]\nfrom_s = 0.0\n").unwrap();
    let faults = faults.display().to_string();
    let sim = start_sim(&scene("small-lab.toml"), &["--faults", &faults], &dir).unwrap();
    let cam = sim.camera_args();
    let cam: Vec<&str> = cam.iter().map(String::as_str).collect();
    let head = start_head(&sim, &dir.join("data"), &cam, &dir).unwrap();
    let v = inspect_risk(&head, "1", &dir);
    let report = &v["report"];
    assert_eq!(report["depth"]["source"], "lrf", "{report}");
    assert_eq!(report["depth"]["frames"], 0, "{report}");
    let faults = report["faults"].to_string();
    assert!(
        faults.contains("reports a fault") && faults.contains("LRF rows range its part"),
        "the report does not say the camera faulted: {faults}"
    );
    assert!(finds_the_cell(report), "{}", report["leaks"]);
    // The daemon said it at WARN level.
    let log = std::fs::read_to_string(&head.proc.log).unwrap();
    assert!(
        log.lines()
            .any(|l| l.contains("WARN") && l.contains("no frame at pose 0")),
        "{}",
        head.proc.log_tail()
    );
}
