//! The PTU link over real PTYs, as an attacker on the PTU's port and as a power cut would
//! have it:
//! - with the key provisioned into the simulated firmware (`hil-sim --ptu-key-file`) and
//!   the daemon (`ptu_link.key_file`), the E-stop survives `kill -9` of the daemon *and* a
//!   reset of the firmware (`SIGUSR1` to `hil-sim`): the new daemon starts in `estop`,
//!   nothing moves until `apache-ctl clear`;
//! - a foreign `SetLimits(1000 °/s)` plus a `MoveTo` at 1000 °/s written straight onto the
//!   PTU's port: with a key neither runs (the head stays still); without one the limits are
//!   refused by the build-time envelope and the move is capped at 60 °/s, measured on the
//!   simulator's true pose logged every millisecond (`--pose-log`).

use std::io::Write as _;
use std::path::Path;
use std::time::{Duration, Instant};

use apache_protocol::frame::{encode, MAX_PTU_FRAME};
use apache_protocol::ptu::{Limits, PanTilt, PtuCommand};
use apache_tests::{ctl_json, scene, start_head, start_sim, Head};
use serde_json::Value;

use crate::scratch;

const KEY_HEX: &str = "9d3b5c7e1f20a4b6c8d0e2f41627384950a1b2c3d4e5f60718293a4b5c6d7e8f";

fn status(head: &Head, dir: &Path) -> Value {
    let (code, v) = ctl_json(&head.planner, &["status"], Duration::from_secs(10), dir)
        .unwrap_or_else(|e| panic!("{e}\n{}", head.proc.log_tail()));
    assert_eq!(code, 0, "{v}");
    v
}

fn wait_status(head: &Head, dir: &Path, max: Duration, pred: impl Fn(&Value) -> bool) -> Value {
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

fn ctl(head: &Head, dir: &Path, args: &[&str]) -> (i32, Value) {
    ctl_json(&head.planner, args, Duration::from_secs(20), dir)
        .unwrap_or_else(|e| panic!("{e}\n{}", head.proc.log_tail()))
}

fn home(head: &Head, dir: &Path) {
    let (code, v) = ctl(head, dir, &["home"]);
    assert_eq!(code, 0, "{v}\n{}", head.proc.log_tail());
    wait_status(head, dir, Duration::from_secs(25), |v| {
        v["homed"] == true && v["state"] == "idle"
    });
}

fn pose(v: &Value) -> (f64, f64) {
    (
        v["pan_deg"].as_f64().unwrap_or(f64::NAN),
        v["tilt_deg"].as_f64().unwrap_or(f64::NAN),
    )
}

fn key_file(dir: &Path) -> String {
    let path = dir.join("ptu.key");
    std::fs::write(&path, KEY_HEX).unwrap();
    path.display().to_string()
}

#[test]
fn estop_survives_kill_9_and_a_firmware_reset() {
    let _one = crate::one_at_a_time();
    let dir = scratch("ptu_estop_reset");
    let key = key_file(&dir);
    let sim = start_sim(&scene("small-lab.toml"), &["--ptu-key-file", &key], &dir).unwrap();
    let data = dir.join("data");
    let set_key = format!("ptu_link.key_file={key}");
    let head_args = ["--set", set_key.as_str()];
    let mut head = start_head(&sim, &data, &head_args, &dir).unwrap();
    std::thread::sleep(Duration::from_millis(500));
    home(&head, &dir);
    let (code, v) = ctl(&head, &dir, &["estop"]);
    assert_eq!(code, 0, "{v}");
    std::thread::sleep(Duration::from_millis(300));
    head.proc.kill9();
    // The PTU board loses power while the daemon is down.
    let ok = std::process::Command::new("kill")
        .args(["-USR1", &sim.proc.pid().to_string()])
        .status()
        .unwrap();
    assert!(ok.success());
    std::thread::sleep(Duration::from_millis(500));

    let head = start_head(&sim, &data, &head_args, &dir).unwrap();
    let v = wait_status(&head, &dir, Duration::from_secs(10), |v| {
        v["state"] == "estop"
    });
    assert_eq!(v["homed"], false, "the reset left the axes unhomed: {v}");
    let before = pose(&v);
    let (code, refused) = ctl(&head, &dir, &["home"]);
    assert_ne!(code, 0, "home accepted while latched: {refused}");
    let (code, refused) = ctl(&head, &dir, &["goto", "10", "5"]);
    assert_ne!(code, 0, "goto accepted while latched: {refused}");
    std::thread::sleep(Duration::from_secs(2));
    let v = status(&head, &dir);
    let after = pose(&v);
    assert!(
        (after.0 - before.0).abs() < 0.01 && (after.1 - before.1).abs() < 0.01,
        "moved from {before:?} to {after:?}"
    );
    assert_eq!(v["state"], "estop", "{v}");
    let sim_log = std::fs::read_to_string(&sim.proc.log).unwrap_or_default();
    assert!(sim_log.contains("PTU firmware reset"), "no reset logged");

    let (code, v) = ctl(&head, &dir, &["clear"]);
    assert_eq!(code, 0, "{v}\n{}", head.proc.log_tail());
    home(&head, &dir);
    let (code, v) = ctl(&head, &dir, &["goto", "10", "5"]);
    assert_eq!(code, 0, "{v}\n{}", head.proc.log_tail());
    wait_status(&head, &dir, Duration::from_secs(10), |v| {
        let (p, t) = pose(v);
        (p - 10.0).abs() < 0.05 && (t - 5.0).abs() < 0.05
    });
}

/// `(time_s, pan_deg)` samples of a pose log from `t_from` on (the last line may be torn).
fn pan_samples(log: &Path, t_from: f64) -> Vec<(f64, f64)> {
    let text = std::fs::read_to_string(log).unwrap();
    text.lines()
        .filter_map(|l| {
            let mut it = l.split(',').map(|x| x.parse::<f64>().ok());
            Some((it.next()??, it.next()??))
        })
        .filter(|(t, _)| *t >= t_from)
        .collect()
}

/// The highest pan speed over 20 ms windows, °/s.
fn peak_speed(samples: &[(f64, f64)]) -> f64 {
    samples
        .windows(21)
        .map(|w| {
            let (a, b) = (w[0], w[20]);
            (b.1 - a.1).abs() / (b.0 - a.0).max(1e-6)
        })
        .fold(0.0, f64::max)
}

/// Writes a foreign `SetLimits(1000 °/s, 100000 °/s²)` and a `MoveTo(pan 90°)` at that speed
/// straight onto the PTU's port (as a second process on the port would); returns false if
/// the port cannot be opened (a non-root user, with the daemon's exclusive lock on it).
fn foreign_writer(ptu_port: &str) -> bool {
    use std::os::unix::fs::OpenOptionsExt;
    let port = std::fs::OpenOptions::new()
        .write(true)
        // O_NOCTTY: the test process must not make the PTY its controlling terminal.
        .custom_flags(0o400)
        .open(ptu_port);
    let mut port = match port {
        Ok(p) => p,
        Err(e) => {
            eprintln!("cannot open the PTU port {ptu_port} as a second writer ({e}); skipped");
            return false;
        }
    };
    let mut bytes = Vec::new();
    let limits = Limits {
        max_vel: 1_000_000,
        max_acc: 100_000_000,
        ..Limits::default()
    };
    for (seq, cmd) in [
        (0xF000u16, PtuCommand::SetLimits(limits)),
        (
            0xF001,
            PtuCommand::MoveTo {
                target: PanTilt::new(90_000, 0),
                max_vel: 1_000_000,
                max_acc: 100_000_000,
                sync: true,
            },
        ),
    ] {
        let mut buf = [0u8; MAX_PTU_FRAME];
        let n = encode(seq, &cmd, &mut buf).unwrap();
        bytes.extend_from_slice(&buf[..n]);
    }
    port.write_all(&bytes).unwrap();
    true
}

/// Runs the foreign writer against a homed head (keyed or not) and returns the pose log's
/// samples from then on.
fn foreign_set_limits(keyed: bool) -> Option<Vec<(f64, f64)>> {
    let dir = scratch(if keyed {
        "ptu_foreign_keyed"
    } else {
        "ptu_foreign_open"
    });
    let key = key_file(&dir);
    let log = dir.join("pose.csv");
    let log_arg = log.display().to_string();
    let mut sim_args = vec!["--pose-log", log_arg.as_str()];
    let set_key = format!("ptu_link.key_file={key}");
    let mut head_args = Vec::new();
    if keyed {
        sim_args.extend(["--ptu-key-file", key.as_str()]);
        head_args.extend(["--set", set_key.as_str()]);
    }
    let sim = start_sim(&scene("small-lab.toml"), &sim_args, &dir).unwrap();
    let head = start_head(&sim, &dir.join("data"), &head_args, &dir).unwrap();
    std::thread::sleep(Duration::from_millis(500));
    home(&head, &dir);
    std::thread::sleep(Duration::from_millis(300));
    let t_from = pan_samples(&log, 0.0).last().map_or(0.0, |s| s.0);
    if !foreign_writer(&sim.ptu) {
        return None;
    }
    std::thread::sleep(Duration::from_secs(3));
    Some(pan_samples(&log, t_from))
}

#[test]
fn a_foreign_set_limits_cannot_raise_the_speed() {
    let _one = crate::one_at_a_time();
    // Signed link: neither frame runs; the head holds still.
    let Some(samples) = foreign_set_limits(true) else {
        return;
    };
    assert!(samples.len() > 2000, "{} samples in 3 s", samples.len());
    let moved = samples
        .iter()
        .map(|s| (s.1 - samples[0].1).abs())
        .fold(0.0, f64::max);
    assert!(
        moved < 0.05,
        "the foreign move ran on a signed link ({moved}°)"
    );
    // Open link: the move runs, but the envelope refused the limits, so at 60 °/s at most.
    let Some(samples) = foreign_set_limits(false) else {
        return;
    };
    let travel = samples.last().unwrap().1 - samples[0].1;
    assert!(travel > 30.0, "the foreign move did not run ({travel}°)");
    // 5 % above the ceiling for the servo's tracking at the end of the ramp; the foreign
    // command asked for 1000 °/s.
    let peak = peak_speed(&samples);
    eprintln!("foreign move on an open link: {travel:.1}° at up to {peak:.1} °/s");
    assert!(
        peak <= 63.0,
        "the foreign move reached {peak} °/s, above the 60 °/s ceiling"
    );
}

/// `(time_s, pan_deg, tilt_deg)` samples of a pose log from `t_from` on.
fn poses(log: &Path, t_from: f64) -> Vec<(f64, f64, f64)> {
    let text = std::fs::read_to_string(log).unwrap();
    text.lines()
        .filter_map(|l| {
            let mut it = l.split(',').map(|x| x.parse::<f64>().ok());
            Some((it.next()??, it.next()??, it.next()??))
        })
        .filter(|s| s.0 >= t_from)
        .collect()
}

/// Starts a raster over pan -8..8, tilt -4..4 as job 1 and waits until its gas scan has run
/// `run_s` seconds.
fn raster_running(head: &Head, dir: &Path, run_s: f64) {
    let (code, v) = ctl(
        head,
        dir,
        &[
            "inspect",
            "--strategy",
            "raster",
            "--window=-8,8,-4,4",
            "--spacing",
            "1",
            "--velocity",
            "8",
            "--job",
            "1",
            "--no-wait",
        ],
    );
    assert_eq!(code, 0, "{v}\n{}", head.proc.log_tail());
    wait_status(head, dir, Duration::from_secs(40), |v| {
        v["state"] == "gas_scan"
    });
    std::thread::sleep(Duration::from_secs_f64(run_s));
}

#[test]
fn a_resumed_job_never_enters_a_keep_out_added_at_the_restart() {
    let _one = crate::one_at_a_time();
    let dir = scratch("ptu_keepout_resume");
    let log = dir.join("pose.csv");
    let log_arg = log.display().to_string();
    let sim = start_sim(&scene("small-lab.toml"), &["--pose-log", &log_arg], &dir).unwrap();
    let data = dir.join("data");
    let quiet = ["--set", "planner_silence_timeout_s=0"];
    let mut head = start_head(&sim, &data, &quiet, &dir).unwrap();
    std::thread::sleep(Duration::from_millis(500));
    home(&head, &dir);
    let t_scan = poses(&log, 0.0).last().map_or(0.0, |s| s.0);
    raster_running(&head, &dir, 4.0);
    let scan = poses(&log, t_scan);
    let start_tilt = scan.first().map_or(0.0, |s| s.2);
    head.proc.kill9();
    // The firmware's watchdog stops the head; then the daemon restarts with a box over the
    // rows still to fly, on the side the raster was moving towards.
    std::thread::sleep(Duration::from_secs(1));
    let (t_restart, _, tilt_now) = *poses(&log, 0.0).last().unwrap();
    // The raster starts at one tilt edge of the window; the rows left lie towards the
    // other, the side with more room (the pose log before the scan starts at home, 0°).
    let _ = start_tilt;
    let up = tilt_now < 0.0;
    let (lo, hi) = if up {
        (tilt_now + 1.5, 4.5)
    } else {
        (-4.5, tilt_now - 1.5)
    };
    assert!(
        hi - lo >= 1.0,
        "the raster is nearly done (tilt {tilt_now}); no rows left"
    );
    let keep_out = format!("keep_out=[{{pan_deg=[-3.0,3.0],tilt_deg=[{lo:.3},{hi:.3}]}}]");
    let head = start_head(
        &sim,
        &data,
        &["--set", "planner_silence_timeout_s=0", "--set", &keep_out],
        &dir,
    )
    .unwrap();
    let (code, done) = ctl_json(
        &head.planner,
        &["resume", "1"],
        Duration::from_secs(90),
        &dir,
    )
    .unwrap_or_else(|e| panic!("{e}\n{}", head.proc.log_tail()));
    // An incomplete job is not a success: apache-ctl says so with its exit code.
    assert_ne!(code, 0, "{done}");
    assert_eq!(done["state"], "incomplete", "the box removed work: {done}");
    std::thread::sleep(Duration::from_millis(300));
    let after = poses(&log, t_restart);
    let span = after.last().unwrap().0 - after[0].0;
    assert!(
        after.len() as f64 >= 500.0 * span,
        "{} true poses over {span} s: below 500 Hz",
        after.len()
    );
    let tol = 0.05;
    let inside: Vec<_> = after
        .iter()
        .filter(|(_, p, t)| *p > -3.0 + tol && *p < 3.0 - tol && *t > lo + tol && *t < hi - tol)
        .collect();
    assert!(
        inside.is_empty(),
        "{} of {} true poses after the restart inside the box, first {:?}",
        inside.len(),
        after.len(),
        inside.first()
    );
}

/// `line` without its ANSI colour escapes (the daemon's log may be coloured).
fn plain(line: &str) -> String {
    let mut out = String::with_capacity(line.len());
    let mut escape = false;
    for c in line.chars() {
        match (escape, c) {
            (false, '\x1b') => escape = true,
            (true, 'm') => escape = false,
            (true, _) => {}
            (false, c) => out.push(c),
        }
    }
    out
}

/// Seconds since midnight UTC of a tracing timestamp `YYYY-MM-DDTHH:MM:SS.ffffffZ` that
/// starts `line` (already [`plain`]).
fn log_time_of_day(line: &str) -> Option<f64> {
    let t = line.split_whitespace().next()?;
    let hms = t.split('T').nth(1)?.trim_end_matches('Z');
    let mut it = hms.split(':');
    let h: f64 = it.next()?.parse().ok()?;
    let m: f64 = it.next()?.parse().ok()?;
    let s: f64 = it.next()?.parse().ok()?;
    Some(h * 3600.0 + m * 60.0 + s)
}

fn now_time_of_day() -> f64 {
    let d = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap();
    (d.as_secs() % 86_400) as f64 + f64::from(d.subsec_micros()) * 1e-6
}

/// The time of day at which the daemon logged its state change to `Paused` at or after
/// `after` (its `state from=.. to=Paused` line: the moment the state a client sees
/// changed; the job's "job paused" line comes only once the stop over the dead link has
/// been tried), polling its log for up to `wait`.
fn paused_logged_at(head: &Head, after: f64, wait: Duration) -> Option<f64> {
    let t0 = Instant::now();
    loop {
        let text = std::fs::read_to_string(&head.proc.log).unwrap_or_default();
        let found = text
            .lines()
            .map(plain)
            .filter(|l| l.contains(" state ") && l.contains("to=Paused"))
            .filter_map(|l| log_time_of_day(&l))
            .find(|t| *t >= after);
        if found.is_some() || t0.elapsed() > wait {
            return found;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn a_lost_ptu_link_pauses_the_job_within_300_ms() {
    let _one = crate::one_at_a_time();
    let dir = scratch("ptu_link_loss");
    let sim = start_sim(&scene("small-lab.toml"), &[], &dir).unwrap();
    // No planner keeps the link alive between the polls: the dead-man stays out of it.
    let quiet = ["--set", "planner_silence_timeout_s=0"];
    let head = start_head(&sim, &dir.join("data"), &quiet, &dir).unwrap();
    std::thread::sleep(Duration::from_millis(500));
    home(&head, &dir);
    raster_running(&head, &dir, 1.0);
    let pid = sim.proc.pid().to_string();
    // The PTU goes silent: the simulator is frozen (its firmware, its telemetry, its time).
    // Its last telemetry left it before this instant, so the latency measured from here is
    // at most the true one.
    let t0 = now_time_of_day();
    assert!(std::process::Command::new("kill")
        .args(["-STOP", &pid])
        .status()
        .unwrap()
        .success());
    let paused = paused_logged_at(&head, t0 - 0.001, Duration::from_secs(2));
    let v = status(&head, &dir);
    assert!(std::process::Command::new("kill")
        .args(["-CONT", &pid])
        .status()
        .unwrap()
        .success());
    assert_eq!(v["state"], "paused", "{v}");
    let paused = paused
        .unwrap_or_else(|| panic!("no state change to Paused logged\n{}", head.proc.log_tail()));
    let latency = paused - t0;
    eprintln!("PTU link loss to pause: {:.0} ms", latency * 1e3);
    assert!(
        (0.0..=0.3).contains(&latency),
        "paused {:.0} ms after the link went silent",
        latency * 1e3
    );
    // The job goes on once the PTU speaks again.
    wait_status(&head, &dir, Duration::from_secs(20), |v| {
        v["state"] == "gas_scan" || v["state"] == "idle"
    });
}
