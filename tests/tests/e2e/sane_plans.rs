//! Plans that are never absurd, over real pseudo-terminals: a raster in the corner of the
//! PTU's soft limits (`--window -170,-168,-60,-58`, no room to ramp outside the lines) is
//! either flown at its level's velocity with the ramps inside the lines, in a sane time, or
//! refused with a clear error; never crawled at a fraction of a degree per second.
//! (`apache-head plan --window` outside the cloud or the limits is a clear error with a
//! non-zero exit code: `apache-host`'s `plan_cli` test runs the binary for that.)

use std::time::{Duration, Instant};

use apache_tests::{ctl_json, scene, start_head, start_sim};
use serde_json::Value;

use crate::scratch;

#[test]
fn a_raster_in_the_corner_of_the_limits_flies_at_its_velocity_or_is_refused() {
    let _one = crate::one_at_a_time();
    let dir = scratch("pty_corner_raster");
    let sim = start_sim(&scene("small-lab.toml"), &[], &dir).unwrap();
    let data = dir.join("data");
    let head = start_head(&sim, &data, &[], &dir).unwrap();
    let t0 = Instant::now();
    let (code, v) = ctl_json(
        &head.planner,
        &[
            "inspect",
            "--strategy",
            "raster",
            "--window=-170,-168,-60,-58",
            "--spacing",
            "1",
            "--velocity",
            "10",
            "--job",
            "1",
        ],
        Duration::from_secs(60),
        &dir,
    )
    .unwrap_or_else(|e| panic!("{e}\n{}", head.proc.log_tail()));
    let wall = t0.elapsed();
    eprintln!("corner raster: exit {code} after {wall:?}\n{v:#}");
    if code != 0 {
        // Refused: with a reason that names the limits, before any motion.
        let text = v.to_string();
        assert!(
            text.contains("limit") || text.contains("ramp"),
            "refused without a clear reason: {v}"
        );
        assert_ne!(v["state"], "done", "{v}");
        return;
    }
    assert_eq!(v["state"], "done", "{v}");
    let report = &v["report"];
    // Two 2° lines at 10 °/s with their ramps: seconds, not the hour a 0.001 °/s crawl took.
    let scan = report["scan_time_s"].as_f64().unwrap();
    let planned = report["planned_time_s"].as_f64().unwrap();
    assert!(
        scan < 20.0 && planned < 20.0,
        "scan {scan} s, planned {planned} s"
    );
    assert!(report["samples"].as_u64().unwrap_or(0) > 0, "{report}");
    // Every line of the journaled plan at the level's velocity, inside the window.
    let journal = std::fs::read_to_string(data.join("jobs/1/journal.jsonl")).unwrap();
    let plan: Value = journal
        .lines()
        .filter_map(|l| serde_json::from_str::<Value>(l.split_once(' ')?.1).ok())
        .find(|r| r["t"] == "plan")
        .expect("a plan record");
    let sweeps: Vec<&Value> = plan["segments"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|s| s["kind"] == "sweep")
        .collect();
    assert!(!sweeps.is_empty(), "{plan}");
    for s in sweeps {
        let vel = s["velocity_deg_s"].as_f64().unwrap();
        assert!(vel >= 10.0 - 1e-9, "a line at {vel} °/s: {s}");
        for end in ["from", "to"] {
            let p = s[end][0].as_f64().unwrap();
            let t = s[end][1].as_f64().unwrap();
            assert!(
                (-170.0 - 1e-6..=-168.0 + 1e-6).contains(&p)
                    && (-60.0 - 1e-6..=-58.0 + 1e-6).contains(&t),
                "a line end outside the window: {s}"
            );
        }
    }
}
