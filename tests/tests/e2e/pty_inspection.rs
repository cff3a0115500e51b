//! `hil-sim` + `apache-head run` + `apache-ctl inspect` over real pseudo-terminals, in real
//! time: a risk-based inspection of a small scene completes and its report names the leak;
//! then `apache-ctl confirm --candidates` (a thermal candidates file) confirms gas at the
//! cell and not at a bare spot of the wall.

use std::time::{Duration, Instant};

use apache_tests::{angles_to, ctl_json, has_leak_near, scene, start_head, start_sim};

use crate::scratch;

/// The sample cell of `small-lab.toml` and the head it is seen from.
const CELL: [f64; 3] = [4.1, 0.4, 0.815];
const HEAD: [f64; 3] = [0.0, 0.0, 1.0];

#[test]
fn risk_inspection_over_ptys_finds_the_cell() {
    let _one = crate::one_at_a_time();
    let dir = scratch("pty_inspection");
    let sim = start_sim(&scene("small-lab.toml"), &[], &dir).unwrap();
    let mut head = start_head(&sim, &dir.join("data"), &[], &dir).unwrap();
    let t0 = Instant::now();
    let (code, v) = ctl_json(
        &head.planner,
        &[
            "inspect",
            "--strategy",
            "risk",
            "--window",
            "0,12,-8,3",
            "--job",
            "1",
        ],
        Duration::from_secs(90),
        &dir,
    )
    .unwrap_or_else(|e| panic!("{e}\n{}", head.proc.log_tail()));
    let wall = t0.elapsed();
    eprintln!("risk inspection over PTYs: {wall:?} wall\n{v:#}");
    assert_eq!(code, 0, "apache-ctl failed: {v}");
    assert_eq!(v["state"], "done", "{v}");
    let report = &v["report"];
    assert_eq!(report["strategy"], "risk", "{report}");
    assert!(report["samples"].as_u64().unwrap_or(0) > 0, "{report}");
    let (pan, tilt) = angles_to(HEAD, CELL);
    assert!(
        has_leak_near(&report["leaks"], pan, tilt, 1.5),
        "no leak within 1.5° of the cell at pan {pan:.2}° tilt {tilt:.2}°: {}",
        report["leaks"]
    );
    assert_eq!(
        report["leaks"].as_array().map(Vec::len),
        Some(1),
        "one cell, one leak: {}",
        report["leaks"]
    );

    // A candidates file as `apache-head project --candidates` writes it: one candidate on
    // the cell, one on the wall 8° to its right, where there is no gas.
    let cands = dir.join("candidates.json");
    let file = serde_json::json!({
        "frame": "head",
        "candidates": [
            { "pan_deg": pan, "tilt_deg": tilt, "delta_k": 3.0 },
            { "pan_deg": pan - 8.0, "tilt_deg": tilt, "delta_k": 2.0 },
        ],
    });
    std::fs::write(&cands, file.to_string()).unwrap();
    let cands = cands.to_string_lossy().into_owned();
    let t1 = Instant::now();
    let (code, v) = ctl_json(
        &head.planner,
        &["confirm", "--candidates", &cands, "--job", "2"],
        Duration::from_secs(60),
        &dir,
    )
    .unwrap_or_else(|e| panic!("{e}\n{}", head.proc.log_tail()));
    eprintln!(
        "two confirm scans over PTYs: {:?} wall\n{v:#}",
        t1.elapsed()
    );
    assert_eq!(code, 0, "apache-ctl confirm failed: {v}");
    let rows = v["candidates"].as_array().expect("candidates array");
    assert_eq!(rows.len(), 2, "{v}");
    assert_eq!(rows[0]["state"], "done", "{v}");
    assert_eq!(
        rows[0]["confirmed"], true,
        "the cell was not confirmed: {v}"
    );
    assert!(rows[0]["peak_ppm_m"].as_f64().unwrap_or(0.0) > 100.0, "{v}");
    assert_eq!(rows[1]["state"], "done", "{v}");
    assert_eq!(
        rows[1]["confirmed"], false,
        "gas confirmed on a bare wall: {v}"
    );
    assert!(
        head.proc.running(),
        "the daemon died\n{}",
        head.proc.log_tail()
    );
}
