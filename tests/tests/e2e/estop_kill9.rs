//! The E-stop is latched in the PTU firmware: `apache-ctl estop`, `kill -9` of the daemon, a
//! new daemon (a new driver with a new watchdog session) starts in `estop` and refuses a
//! `goto` with no motion; `apache-ctl clear` releases it and the `goto` works.

use std::time::{Duration, Instant};

use apache_tests::{ctl_json, scene, start_head, start_sim, Head};
use serde_json::Value;

use crate::scratch;

fn status(head: &Head, dir: &std::path::Path) -> Value {
    let (code, v) = ctl_json(&head.planner, &["status"], Duration::from_secs(10), dir)
        .unwrap_or_else(|e| panic!("{e}\n{}", head.proc.log_tail()));
    assert_eq!(code, 0, "{v}");
    v
}

/// Polls `status` until `pred` holds (at most `max`).
fn wait_status(
    head: &Head,
    dir: &std::path::Path,
    max: Duration,
    pred: impl Fn(&Value) -> bool,
) -> Value {
    let t0 = Instant::now();
    loop {
        let v = status(head, dir);
        if pred(&v) {
            return v;
        }
        assert!(t0.elapsed() < max, "timed out; last status {v}");
        std::thread::sleep(Duration::from_millis(200));
    }
}

#[test]
fn estop_survives_kill_9_of_the_daemon() {
    let _one = crate::one_at_a_time();
    let dir = scratch("estop_kill9");
    let sim = start_sim(&scene("small-lab.toml"), &[], &dir).unwrap();
    let data = dir.join("data");
    let mut head = start_head(&sim, &data, &[], &dir).unwrap();
    let ctl = |head: &Head, args: &[&str]| {
        ctl_json(&head.planner, args, Duration::from_secs(20), &dir)
            .unwrap_or_else(|e| panic!("{e}\n{}", head.proc.log_tail()))
    };
    std::thread::sleep(Duration::from_millis(500));
    assert_eq!(ctl(&head, &["home"]).0, 0);
    wait_status(&head, &dir, Duration::from_secs(20), |v| {
        v["homed"] == true && v["state"] == "idle"
    });
    let (code, v) = ctl(&head, &["estop"]);
    assert_eq!(code, 0, "{v}");
    std::thread::sleep(Duration::from_millis(300));
    head.proc.kill9();

    let head = start_head(&sim, &data, &[], &dir).unwrap();
    let v = wait_status(&head, &dir, Duration::from_secs(10), |v| {
        v["state"] == "estop"
    });
    let before = (
        v["pan_deg"].as_f64().unwrap(),
        v["tilt_deg"].as_f64().unwrap(),
    );
    let (code, refused) = ctl(&head, &["goto", "10", "5"]);
    assert_ne!(
        code, 0,
        "goto accepted while the PTU's E-stop is latched: {refused}"
    );
    std::thread::sleep(Duration::from_secs(2));
    let v = status(&head, &dir);
    let after = (
        v["pan_deg"].as_f64().unwrap(),
        v["tilt_deg"].as_f64().unwrap(),
    );
    assert!(
        (after.0 - before.0).abs() < 0.01 && (after.1 - before.1).abs() < 0.01,
        "moved from {before:?} to {after:?}"
    );
    assert_eq!(v["state"], "estop", "{v}");

    let (code, v) = ctl(&head, &["clear"]);
    assert_eq!(code, 0, "{v}\n{}", head.proc.log_tail());
    let (code, v) = ctl(&head, &["goto", "10", "5"]);
    assert_eq!(code, 0, "{v}\n{}", head.proc.log_tail());
    wait_status(&head, &dir, Duration::from_secs(10), |v| {
        (v["pan_deg"].as_f64().unwrap_or(0.0) - 10.0).abs() < 0.05
            && (v["tilt_deg"].as_f64().unwrap_or(0.0) - 5.0).abs() < 0.05
    });
    drop(head);
    drop(sim);
}
