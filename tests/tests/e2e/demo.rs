//! `apache-head demo --json` on the reference scene: one JSON object, both strategies find
//! the sample cell, the risk-based scan is at least twice as fast as the raster, and the
//! thermal stage finds no cold spot (the sealed cell cools nothing).

use std::process::Command;
use std::time::{Duration, Instant};

use apache_tests::{bin, Proc};

use crate::scratch;
use serde_json::Value;

/// The sample cell of `paper-lab`, and where the head sees it from.
const CELL: [f64; 3] = [4.1, 0.4, 0.815];
const HEAD: [f64; 3] = [0.0, 0.0, 1.0];

/// Whether a run reports a leak in the cell's direction (within 1°), and, where it knows the
/// leak's position, within 0.6 m of the cell. (The position is the surface the beam hit
/// behind the gas: the cell sits in front of the wall, 0.4 m nearer than the wall itself.)
fn finds_cell(run: &Value) -> bool {
    let (pan, tilt) = apache_tests::angles_to(HEAD, CELL);
    run["leaks"].as_array().is_some_and(|ls| {
        ls.iter().any(|l| {
            let near = |k: &str, x: f64| (l[k].as_f64().unwrap_or(f64::NAN) - x).abs() <= 1.0;
            let close = match l["position_m"].as_array() {
                None => true,
                Some(p) => {
                    let d: f64 = p
                        .iter()
                        .zip(CELL)
                        .map(|(a, b)| (a.as_f64().unwrap_or(f64::NAN) - b).powi(2))
                        .sum::<f64>()
                        .sqrt();
                    d < 0.6
                }
            };
            near("pan_deg", pan) && near("tilt_deg", tilt) && close
        })
    })
}

#[test]
fn demo_json_on_paper_lab() {
    let _one = crate::one_at_a_time();
    let dir = scratch("demo");
    let out = dir.join("out");
    let mut cmd = Command::new(bin("apache-head"));
    cmd.args(["demo", "--json", "--out"]).arg(&out);
    let t0 = Instant::now();
    let mut proc = Proc::spawn("apache-head-demo", cmd, &dir).unwrap();
    let (status, stdout) = proc.wait(Duration::from_secs(120)).unwrap();
    let wall = t0.elapsed();
    assert!(
        status.success(),
        "demo failed ({status})\n{stdout}\n{}",
        proc.log_tail()
    );
    // Exactly one JSON value on stdout, nothing else.
    let values: Vec<Value> = serde_json::Deserializer::from_str(&stdout)
        .into_iter::<Value>()
        .collect::<Result<_, _>>()
        .unwrap_or_else(|e| panic!("stdout is not JSON ({e}):\n{stdout}"));
    assert_eq!(values.len(), 1, "expected one JSON object:\n{stdout}");
    let v = &values[0];
    eprintln!("demo: {wall:?} wall\n{v:#}");
    assert_eq!(v["scene"], "paper-lab");
    for key in ["reduction_pct", "reduction_incl_depth_pct"] {
        assert!(v[key].is_number(), "{key} missing: {v}");
    }
    for key in [
        "scan_time_s",
        "depth_scan_time_s",
        "samples",
        "leaks",
        "regions",
    ] {
        assert!(!v["risk"][key].is_null(), "risk.{key} missing: {v}");
    }
    for key in ["scan_time_s", "samples", "leaks"] {
        assert!(!v["raster"][key].is_null(), "raster.{key} missing: {v}");
    }
    assert!(
        finds_cell(&v["raster"]),
        "raster missed the cell: {}",
        v["raster"]["leaks"]
    );
    assert!(
        finds_cell(&v["risk"]),
        "risk missed the cell: {}",
        v["risk"]["leaks"]
    );
    // The thermal stage (optional key): paper-lab's only gas is a sealed cell, which cools
    // no pipe, so a cold-spot candidate here would be a false positive of the segmentation
    // or the detector (host/tests/fusion_thermal_confirm.rs has the leaking-pipe case).
    let th = &v["thermal"];
    assert!(
        th["candidates"].as_array().is_some_and(|c| c.is_empty()),
        "thermal candidates on paper-lab: {th}"
    );
    assert!(th["pipe_px"].as_u64().unwrap_or(0) > 10_000, "{th}");
    let reduction = v["reduction_pct"].as_f64().unwrap();
    assert!(reduction >= 50.0, "reduction {reduction:.1} % < 50 %");
    // The pictures and reports of both runs, and the JSON again.
    for f in [
        "raster/report.json",
        "raster/gas.png",
        "risk/report.json",
        "risk/gas.png",
        "risk/risk.png",
        "demo.json",
        "thermal/view0_overlay.png",
        "thermal/view0_segmentation.png",
        "thermal/candidates.json",
    ] {
        assert!(out.join(f).is_file(), "{f} missing in {}", out.display());
    }
    // Wall time is reported, not asserted: it depends on the machine's load (the demo's own
    // figure is measured with the release build, see docs/demo.md).
    eprintln!("demo wall time {wall:?}");
}
