//! `apache-ctl goto nan nan` over the real planner PTY used to answer "moving" and drive the
//! head to 0°/0°. Now every bad number is refused by `apache-ctl` itself (exit code 2, one
//! line on stderr) and the simulated head stays where it was put.

use std::process::Command;
use std::time::{Duration, Instant};

use apache_tests::{bin, ctl_json, scene, start_head, start_sim};
use serde_json::Value;

use crate::scratch;

/// Polls `status` until `done` holds for it, within `within`.
fn wait_status(
    port: &str,
    dir: &std::path::Path,
    within: Duration,
    done: impl Fn(&Value) -> bool,
) -> Value {
    let t0 = Instant::now();
    loop {
        let (code, v) = ctl_json(port, &["status"], Duration::from_secs(20), dir).unwrap();
        assert_eq!(code, 0, "{v}");
        if done(&v) {
            return v;
        }
        assert!(t0.elapsed() < within, "status never got there: {v}");
        std::thread::sleep(Duration::from_millis(250));
    }
}

fn pose(v: &Value) -> (f64, f64) {
    (
        v["pan_deg"].as_f64().unwrap_or(f64::NAN),
        v["tilt_deg"].as_f64().unwrap_or(f64::NAN),
    )
}

#[test]
fn goto_nan_is_refused_and_the_head_does_not_move() {
    let _one = crate::one_at_a_time();
    let dir = scratch("bad_numbers");
    let sim = start_sim(&scene("small-lab.toml"), &[], &dir).unwrap();
    let head = start_head(&sim, &dir.join("data"), &[], &dir).unwrap();
    let port = head.planner.clone();
    let idle =
        |v: &Value| v["state"] == "idle" && v["faults"].as_array().is_some_and(|f| f.is_empty());
    wait_status(&port, &dir, Duration::from_secs(30), idle);
    let (code, v) = ctl_json(&port, &["home"], Duration::from_secs(20), &dir).unwrap();
    assert_eq!(code, 0, "{v}");
    wait_status(&port, &dir, Duration::from_secs(60), |v| {
        v["homed"] == true && v["state"] == "idle"
    });
    // Put the head somewhere other than 0°/0°, where the old NaN would have sent it.
    let (code, v) = ctl_json(&port, &["goto", "10", "5"], Duration::from_secs(20), &dir).unwrap();
    assert_eq!(code, 0, "{v}");
    let at = wait_status(&port, &dir, Duration::from_secs(30), |v| {
        let (p, t) = pose(v);
        (p - 10.0).abs() < 0.2 && (t - 5.0).abs() < 0.2
    });
    std::thread::sleep(Duration::from_millis(500));
    let before = pose(&wait_status(&port, &dir, Duration::from_secs(5), |_| true));
    for args in [
        &["goto", "nan", "nan"][..],
        &["goto", "inf", "-inf"],
        &["goto", "0", "0", "--speed=-5"],
    ] {
        let o = Command::new(bin("apache-ctl"))
            .args(["--port", &port])
            .args(args)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {stderr}");
        assert_eq!(stderr.trim_end().lines().count(), 1, "{args:?}: {stderr:?}");
        assert!(
            !String::from_utf8_lossy(&o.stdout).contains("moving"),
            "{args:?}"
        );
    }
    std::thread::sleep(Duration::from_secs(1));
    let after = wait_status(&port, &dir, Duration::from_secs(5), |_| true);
    let (p, t) = pose(&after);
    assert!(
        (p - before.0).abs() < 0.05 && (t - before.1).abs() < 0.05,
        "the head moved: {before:?} -> {:?} (was at {at})",
        (p, t)
    );
    assert_eq!(after["state"], "idle", "{after}");
}
