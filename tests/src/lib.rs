//! The harness of the tests that run the workspace's binaries: finding (or building) them,
//! child processes that are killed when a test ends, their JSON output lines and logs, and
//! the simulator / daemon / client set-up of the end-to-end tests.
//!
//! One copy for every crate that spawns the binaries: the end-to-end tests of this crate
//! (`tests/e2e`) and `apache-host`'s own command-line tests (a dev-dependency there).
//! Failures are [`HarnessError`]s that carry the child's log tail; tests unwrap them.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use serde_json::Value;

/// A harness step failed: what, with the child's log tail where there is one.
#[derive(Debug)]
pub struct HarnessError(String);

impl std::fmt::Display for HarnessError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for HarnessError {}

/// The harness's results.
pub type Result<T> = std::result::Result<T, HarnessError>;

/// Fails with a formatted message.
macro_rules! fail {
    ($($t:tt)*) => { return Err(HarnessError(format!($($t)*))) };
}

/// Adds what was being done to an error (the harness's small `anyhow::Context`).
trait Context<T> {
    /// `what` failed.
    fn with_context(self, what: impl FnOnce() -> String) -> Result<T>;

    /// `what` failed.
    fn context(self, what: &str) -> Result<T>
    where
        Self: Sized,
    {
        self.with_context(|| what.to_owned())
    }
}

impl<T, E: std::fmt::Display> Context<T> for std::result::Result<T, E> {
    fn with_context(self, what: impl FnOnce() -> String) -> Result<T> {
        self.map_err(|e| HarnessError(format!("{}: {e}", what())))
    }
}

impl<T> Context<T> for Option<T> {
    fn with_context(self, what: impl FnOnce() -> String) -> Result<T> {
        self.ok_or_else(|| HarnessError(what()))
    }
}

/// The directory holding this test's binaries' siblings: `target/<profile>/`.
fn profile_dir() -> PathBuf {
    // target/<profile>/deps/<test>-<hash>  ->  target/<profile>
    let exe = std::env::current_exe().expect("the test knows its own path");
    exe.parent()
        .and_then(Path::parent)
        .expect("test binaries live in target/<profile>/deps")
        .to_path_buf()
}

/// The workspace's binaries, which [`bin`] builds.
const BINARIES: [&str; 3] = ["hil-sim", "apache-head", "apache-ctl"];

/// Path of a workspace binary built with this test's profile.
///
/// A plain `cargo test -p apache-tests` does not build other packages' binaries, and an old
/// binary would test old code, so each test process runs `cargo build --workspace --bins
/// --tests` once. That selection resolves the same features as `cargo test --workspace`
/// (dev-dependencies on, every member), so after it the build is a no-op; a narrower
/// `cargo build -p <pkg> --bin <name>` resolves other features and rebuilt some 25 crates
/// into a second copy, which once filled a CI machine's disk. Set
/// `APACHE_TESTS_NO_BUILD=1` to use whatever is in `target/<profile>/`.
pub fn bin(name: &str) -> PathBuf {
    assert!(BINARIES.contains(&name), "unknown workspace binary {name}");
    static BUILT: Mutex<bool> = Mutex::new(false);
    let dir = profile_dir();
    let path = dir.join(name);
    let mut built = BUILT.lock().unwrap_or_else(|e| e.into_inner());
    let skip = std::env::var_os("APACHE_TESTS_NO_BUILD").is_some_and(|v| v != "0");
    if *built || (skip && path.exists()) {
        return path;
    }
    let profile = dir
        .file_name()
        .and_then(|s| s.to_str())
        .unwrap_or("debug")
        .to_owned();
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let mut cmd = Command::new(&cargo);
    cmd.args(["build", "--workspace", "--bins", "--tests"]);
    match profile.as_str() {
        "debug" => {}
        "release" => {
            cmd.arg("--release");
        }
        other => {
            cmd.args(["--profile", other]);
        }
    }
    let status = cmd
        .status()
        .unwrap_or_else(|e| panic!("cannot run {cargo} to build {name}: {e}"));
    assert!(
        status.success() && path.exists(),
        "building {name} with `{cmd:?}` failed ({status}); build it by hand and rerun"
    );
    *built = true;
    path
}

/// A scene shipped with the end-to-end tests (`tests/scenes/`).
pub fn scene(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("scenes")
        .join(name)
}

/// A scene shipped with the simulator (`hil-sim/scenes/`).
pub fn sim_scene(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../hil-sim/scenes")
        .join(name)
}

/// A fresh, empty scratch directory `<root>/<test>-<pid>` for one test; `root` is the
/// calling test's `env!("CARGO_TARGET_TMPDIR")` (set for test targets only).
pub fn scratch(root: &str, test: &str) -> PathBuf {
    let dir = Path::new(root).join(format!("{test}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch directory");
    dir
}

/// A child process that is killed (SIGKILL) and reaped when dropped; its stdout is read
/// line by line in a thread, its stderr goes to a log file.
pub struct Proc {
    /// Short name for messages.
    pub name: String,
    child: Child,
    lines: Receiver<String>,
    /// Every stdout line so far.
    pub stdout: Vec<String>,
    /// The stderr log file.
    pub log: PathBuf,
}

impl Proc {
    /// Spawns `cmd` (stdin closed, stdout piped, stderr to `<dir>/<name>.log`).
    pub fn spawn(name: &str, mut cmd: Command, dir: &Path) -> Result<Proc> {
        let log = dir.join(format!("{name}.log"));
        let err = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log)
            .with_context(|| format!("cannot create {}", log.display()))?;
        cmd.stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::from(err));
        if std::env::var_os("RUST_LOG").is_none() {
            cmd.env("RUST_LOG", "info");
        }
        let mut child = cmd
            .spawn()
            .with_context(|| format!("cannot start {name}: {cmd:?}"))?;
        let out = child.stdout.take().context("stdout is piped")?;
        let (tx, lines) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines() {
                let Ok(line) = line else { break };
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Ok(Proc {
            name: name.to_owned(),
            child,
            lines,
            stdout: Vec::new(),
            log,
        })
    }

    /// The next stdout line that is a JSON object, within `timeout`.
    pub fn json_line(&mut self, timeout: Duration) -> Result<Value> {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) => {
                    self.stdout.push(line.clone());
                    if let Ok(v @ Value::Object(_)) = serde_json::from_str::<Value>(&line) {
                        return Ok(v);
                    }
                }
                Err(RecvTimeoutError::Timeout) => {
                    fail!(
                        "{} printed no JSON line within {timeout:?}\n{}",
                        self.name,
                        self.log_tail()
                    )
                }
                Err(RecvTimeoutError::Disconnected) => {
                    let status = self.child.wait().ok();
                    fail!(
                        "{} exited ({status:?}) before printing a JSON line\n{}",
                        self.name,
                        self.log_tail()
                    )
                }
            }
        }
    }

    /// Waits for the process to exit within `timeout`; returns its status and all of stdout.
    pub fn wait(&mut self, timeout: Duration) -> Result<(ExitStatus, String)> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(status) = self.child.try_wait().context("cannot wait for the child")? {
                // The reader thread ends at EOF; collect what is left.
                while let Ok(line) = self.lines.recv_timeout(Duration::from_secs(2)) {
                    self.stdout.push(line);
                }
                return Ok((status, self.stdout.join("\n")));
            }
            while let Ok(line) = self.lines.try_recv() {
                self.stdout.push(line);
            }
            if Instant::now() > deadline {
                let _ = self.child.kill();
                fail!(
                    "{} did not finish within {timeout:?}\nstdout:\n{}\n{}",
                    self.name,
                    self.stdout.join("\n"),
                    self.log_tail()
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// `kill -9` and reap.
    pub fn kill9(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// The process id (for signals other than `kill -9`, e.g. `hil-sim`'s SIGUSR1).
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Whether the process is still running.
    pub fn running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    /// The last lines of the stderr log, for failure messages.
    pub fn log_tail(&self) -> String {
        let text = std::fs::read_to_string(&self.log).unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        let from = lines.len().saturating_sub(40);
        format!(
            "--- last lines of {} ---\n{}",
            self.log.display(),
            lines[from..].join("\n")
        )
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.kill9();
    }
}

/// The simulator on real pseudo-terminals, and its device paths.
pub struct Sim {
    /// The process.
    pub proc: Proc,
    /// PTU serial path.
    pub ptu: String,
    /// LRF serial path.
    pub lrf: String,
    /// RMLD serial path.
    pub rmld: String,
    /// Depth camera serial path (the daemon uses it only when told: [`Sim::camera_args`]).
    pub depthcam: String,
}

impl Sim {
    /// The `apache-head run` arguments that give the daemon the simulator's depth camera
    /// (`ports.depthcam_serial`), for [`start_head`]'s `extra`.
    pub fn camera_args(&self) -> [String; 2] {
        [
            "--set".to_owned(),
            format!("ports.depthcam_serial={}", toml_string(&self.depthcam)),
        ]
    }
}

/// `s` as a TOML basic string (for `--set key=value`).
fn toml_string(s: &str) -> String {
    let mut out = String::with_capacity(s.len() + 2);
    out.push('"');
    for c in s.chars() {
        match c {
            '"' | '\\' => {
                out.push('\\');
                out.push(c);
            }
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

/// Starts `hil-sim --scene SCENE --realtime [extra...]` and reads its port line.
pub fn start_sim(scene: &Path, extra: &[&str], dir: &Path) -> Result<Sim> {
    let mut cmd = Command::new(bin("hil-sim"));
    cmd.arg("--scene").arg(scene).arg("--realtime").args(extra);
    let mut proc = Proc::spawn("hil-sim", cmd, dir)?;
    let v = proc.json_line(Duration::from_secs(20))?;
    let get = |k: &str| {
        v.get(k)
            .and_then(Value::as_str)
            .map(str::to_owned)
            .with_context(|| format!("hil-sim's port line lacks {k}: {v}"))
    };
    Ok(Sim {
        ptu: get("ptu_serial")?,
        lrf: get("lrf_serial")?,
        rmld: get("rmld_serial")?,
        depthcam: get("depthcam_serial")?,
        proc,
    })
}

/// The daemon on the simulator's ports with a PTY planner link, and the link's path.
pub struct Head {
    /// The process.
    pub proc: Proc,
    /// Planner link PTY path.
    pub planner: String,
}

/// Starts `apache-head run` against `sim` with its data dir `data` and reads its link line.
pub fn start_head(sim: &Sim, data: &Path, extra: &[&str], dir: &Path) -> Result<Head> {
    let mut cmd = Command::new(bin("apache-head"));
    cmd.arg("run")
        .args(["--ptu-serial", &sim.ptu])
        .args(["--lrf-serial", &sim.lrf])
        .args(["--rmld-serial", &sim.rmld])
        .args(["--planner-serial", "pty"])
        .arg("--data-dir")
        .arg(data)
        .args(extra);
    let mut proc = Proc::spawn("apache-head", cmd, dir)?;
    let v = proc.json_line(Duration::from_secs(30))?;
    let planner = v
        .get("planner_serial")
        .and_then(Value::as_str)
        .map(str::to_owned)
        .with_context(|| format!("apache-head's link line lacks planner_serial: {v}"))?;
    Ok(Head { proc, planner })
}

/// Runs `apache-ctl --port PORT --json ARGS...` to completion within `timeout`; returns its
/// exit code and the single JSON object it printed.
pub fn ctl_json(port: &str, args: &[&str], timeout: Duration, dir: &Path) -> Result<(i32, Value)> {
    let mut cmd = Command::new(bin("apache-ctl"));
    cmd.args(["--port", port, "--json"]).args(args);
    let mut proc = Proc::spawn("apache-ctl", cmd, dir)?;
    let (status, out) = proc.wait(timeout)?;
    let v: Value = serde_json::from_str(out.trim()).with_context(|| {
        format!(
            "apache-ctl {args:?} ({status}) printed no single JSON object:\n{out}\n{}",
            proc.log_tail()
        )
    })?;
    Ok((status.code().unwrap_or(-1), v))
}

/// Pan and tilt (degrees) from the head at `head` to the world point `p` (head yaw 0).
pub fn angles_to(head: [f64; 3], p: [f64; 3]) -> (f64, f64) {
    let d = [p[0] - head[0], p[1] - head[1], p[2] - head[2]];
    let pan = d[1].atan2(d[0]).to_degrees();
    let tilt = d[2].atan2((d[0] * d[0] + d[1] * d[1]).sqrt()).to_degrees();
    (pan, tilt)
}

/// Whether a report's leak list has one within `tol_deg` of (`pan`, `tilt`).
pub fn has_leak_near(leaks: &Value, pan: f64, tilt: f64, tol_deg: f64) -> bool {
    leaks.as_array().is_some_and(|ls| {
        ls.iter().any(|l| {
            let p = l["pan_deg"].as_f64().unwrap_or(f64::NAN);
            let t = l["tilt_deg"].as_f64().unwrap_or(f64::NAN);
            (p - pan).abs() <= tol_deg && (t - tilt).abs() <= tol_deg
        })
    })
}

/// Runs `cmd` to completion and returns its output; panics, with its stderr, unless it
/// succeeded.
pub fn output_ok(cmd: &mut Command) -> std::process::Output {
    let out = cmd
        .output()
        .unwrap_or_else(|e| panic!("cannot run {cmd:?}: {e}"));
    assert!(
        out.status.success(),
        "{cmd:?} failed ({}):\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// The one JSON value a successful command printed on stdout.
pub fn json_stdout(out: &std::process::Output) -> Value {
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "stdout is not one JSON value ({e}):\n{}",
            String::from_utf8_lossy(&out.stdout)
        )
    })
}

/// Runs `cmd` to completion and returns its stderr; panics unless it failed (a clean
/// error, not a crash: a panic's exit code 101 counts as a crash).
pub fn output_err(cmd: &mut Command) -> String {
    let out = cmd
        .output()
        .unwrap_or_else(|e| panic!("cannot run {cmd:?}: {e}"));
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(
        !out.status.success(),
        "{cmd:?} succeeded; it should have failed"
    );
    assert_ne!(out.status.code(), Some(101), "{cmd:?} panicked:\n{stderr}");
    stderr
}
