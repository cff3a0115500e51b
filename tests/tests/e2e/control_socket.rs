//! The E-stop is always reachable: while an `apache-ctl inspect` holds the (exclusive)
//! serial planner link, a second `apache-ctl` cannot open it, but reaches the daemon over
//! its control socket (`<data_dir>/control.sock`) and E-stops the head; and Ctrl-C (SIGINT)
//! to a foreground `apache-ctl inspect` stops the motion before the client exits.

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use apache_tests::{bin, ctl_json, scene, start_head, start_sim};
use serde_json::Value;

use crate::scratch;

/// `apache-ctl --socket SOCK --json ARGS...`: exit code and its JSON object.
fn ctl_socket(sock: &Path, args: &[&str]) -> (i32, Value) {
    let out = Command::new(bin("apache-ctl"))
        .arg("--socket")
        .arg(sock)
        .arg("--json")
        .args(args)
        .output()
        .expect("apache-ctl runs");
    let v = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "apache-ctl {args:?}: no JSON ({e}): {}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        )
    });
    (out.status.code().unwrap_or(-1), v)
}

/// A foreground raster inspection of the small lab over the serial link.
fn inspect(planner: &str, dir: &Path) -> Child {
    let log = std::fs::File::create(dir.join("inspect.log")).unwrap();
    Command::new(bin("apache-ctl"))
        .args([
            "--port",
            planner,
            "--json",
            "inspect",
            "--strategy",
            "raster",
        ])
        .args(["--window", "0,12,-8,3", "--job", "1"])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::from(log))
        .spawn()
        .expect("apache-ctl inspect starts")
}

/// Polls `status` over the socket until the head is in `state` (within `timeout`).
fn wait_state(sock: &Path, state: &str, timeout: Duration) -> Value {
    let t0 = Instant::now();
    loop {
        let (code, v) = ctl_socket(sock, &["status"]);
        if code == 0 && v["state"] == state {
            return v;
        }
        assert!(t0.elapsed() < timeout, "never {state}: last status {v}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Asserts the head holds still (true pose over 0.5 s, as the daemon's telemetry sees it).
fn assert_still(sock: &Path) {
    std::thread::sleep(Duration::from_millis(300));
    let (_, a) = ctl_socket(sock, &["status"]);
    std::thread::sleep(Duration::from_millis(500));
    let (_, b) = ctl_socket(sock, &["status"]);
    for k in ["pan_deg", "tilt_deg"] {
        let d = (a[k].as_f64().unwrap() - b[k].as_f64().unwrap()).abs();
        assert!(d < 0.02, "{k} moved {d:.3}° after the stop: {a} -> {b}");
    }
}

#[test]
fn estop_over_the_control_socket_while_inspect_holds_the_serial_link() {
    let _one = crate::one_at_a_time();
    let dir = scratch("control_socket_estop");
    let sim = start_sim(&scene("small-lab.toml"), &[], &dir).unwrap();
    let data = dir.join("data");
    let mut head = start_head(&sim, &data, &[], &dir).unwrap();
    let sock = data.join("control.sock");
    let mode =
        std::os::unix::fs::PermissionsExt::mode(&std::fs::metadata(&sock).unwrap().permissions());
    assert_eq!(mode & 0o777, 0o600, "the control socket is private");
    let mut client = inspect(&head.planner, &dir);
    wait_state(&sock, "gas_scan", Duration::from_secs(30));
    // The serial link is held by the inspect: a second client cannot open it...
    let (code, v) = ctl_json(&head.planner, &["estop"], Duration::from_secs(10), &dir).unwrap();
    assert_eq!(code, 2, "the serial link is exclusive: {v}");
    // ...but the control socket takes the E-stop.
    let (code, v) = ctl_socket(&sock, &["estop"]);
    assert_eq!((code, &v["ok"]), (0, &Value::Bool(true)), "{v}");
    wait_state(&sock, "estop", Duration::from_secs(2));
    assert_still(&sock);
    assert!(
        matches!(client.try_wait(), Ok(None)),
        "the inspect keeps waiting for its (E-stopped) job"
    );
    let _ = client.kill();
    let _ = client.wait();
    assert!(head.proc.running(), "{}", head.proc.log_tail());
}

#[test]
fn ctrl_c_during_a_foreground_inspect_stops_the_motion() {
    let _one = crate::one_at_a_time();
    let dir = scratch("control_socket_ctrl_c");
    let sim = start_sim(&scene("small-lab.toml"), &[], &dir).unwrap();
    let data = dir.join("data");
    let mut head = start_head(&sim, &data, &[], &dir).unwrap();
    let sock = data.join("control.sock");
    let mut client = inspect(&head.planner, &dir);
    wait_state(&sock, "gas_scan", Duration::from_secs(30));
    let st = Command::new("kill")
        .args(["-INT", &client.id().to_string()])
        .status()
        .unwrap();
    assert!(st.success());
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = client.try_wait().unwrap() {
            break s;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "apache-ctl did not exit on Ctrl-C"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    let log = std::fs::read_to_string(dir.join("inspect.log")).unwrap_or_default();
    assert_eq!(status.code(), Some(130), "{log}");
    let v = wait_state(&sock, "paused", Duration::from_secs(2));
    assert_eq!(v["job"], 1, "{v}");
    assert_still(&sock);
    // The job is paused, not lost: it is still the daemon's (resumable) job.
    let (code, v) = ctl_socket(&sock, &["jobs"]);
    assert_eq!(code, 0, "{v}");
    assert!(head.proc.running(), "{}", head.proc.log_tail());
}
