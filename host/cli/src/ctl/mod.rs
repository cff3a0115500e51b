//! `apache-ctl`: the mission planner's client of the head daemon, for people and scripts.
//!
//! Talks the planner link over a serial port (`--port`, e.g. the PTY `apache-head run
//! --planner-serial pty` printed), the daemon's control socket (`--socket`) or TCP (`--tcp`). Readable tables by default, one JSON
//! object per command with `--json`. Exit codes: 0 success, 1 the job failed or was aborted,
//! 2 the link failed (cannot open, closed, timeout) or an argument was refused (NaN, ±inf,
//! negative, zero or out of range: one line on stderr, nothing sent), 3 the daemon refused
//! the request (Nack), 130 a foreground wait was ended by Ctrl-C (the motion was stopped
//! first, unless `--detach`).
//!
//! One module per command; [`names`] holds the names printed for the protocol's codes.

pub mod confirm;
pub mod inspect;
pub mod jobs;
pub mod motion;
pub mod names;
pub mod report;
pub mod status;
mod wait;

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{bail, Context};
use apache_client::{ClientError, PlannerClient, Signing};
use clap::{Parser, Subcommand};
use serde::Serialize;

/// Client of the Apache head daemon's planner link.
#[derive(Parser, Debug)]
#[command(name = "apache-ctl", version)]
pub struct Cli {
    /// Serial port of the planner link (e.g. the PTY printed by `apache-head run`).
    #[arg(long, required_unless_present_any = ["tcp", "socket"], conflicts_with_all = ["tcp", "socket"])]
    pub port: Option<PathBuf>,
    /// The daemon's local control socket (`<data_dir>/control.sock`) instead of a serial
    /// port: usable while another client holds the serial link (e.g. for `estop`).
    #[arg(long, value_name = "PATH", conflicts_with = "tcp")]
    pub socket: Option<PathBuf>,
    /// Baud rate of the serial port.
    #[arg(long, default_value_t = 115_200)]
    pub baud: u32,
    /// TCP address of the planner link instead of a serial port (development).
    #[arg(long)]
    pub tcp: Option<String>,
    /// Print one JSON object on stdout instead of tables.
    #[arg(long, global = true)]
    pub json: bool,
    /// Request timeout, seconds.
    #[arg(long, default_value_t = 5.0, value_parser = crate::args::positive)]
    pub timeout: f64,
    /// Sign requests with the key in this file (64 hex digits, as the daemon's
    /// `planner_link.key_file`) and accept only frames the daemon signed with it.
    /// `APACHE_KEY_FILE` in the environment stands for it when the flag is absent.
    #[arg(long, global = true, value_name = "PATH")]
    pub key_file: Option<PathBuf>,
    /// Link id to sign as (give planners that run at the same time their own).
    #[arg(long, global = true, default_value_t = apache_protocol::planner::PLANNER_LINK_ID)]
    pub link_id: u8,
    /// The command.
    #[command(subcommand)]
    pub command: Command,
}

/// The commands of `apache-ctl`.
#[derive(Subcommand, Debug)]
#[command(allow_negative_numbers = true)]
pub enum Command {
    /// State, pose, faults and current job.
    Status,
    /// Home the PTU.
    Home,
    /// Point the head.
    #[command(allow_negative_numbers = true)]
    Goto(motion::GotoArgs),
    /// Run an inspection job and wait for its report.
    Inspect(inspect::InspectArgs),
    /// Run a confirming gas scan around a suspected leak.
    #[command(allow_negative_numbers = true)]
    Confirm(confirm::ConfirmArgs),
    /// Fetch a job's report (and its pictures with --out).
    Report(report::ReportArgs),
    /// List the daemon's jobs.
    Jobs,
    /// Controlled stop of all motion (pauses a running job).
    Stop,
    /// Emergency stop.
    Estop,
    /// Leave the emergency stop.
    Clear,
    /// Resume a paused or interrupted job and wait for it.
    Resume(jobs::ResumeArgs),
    /// Abort a job.
    Abort(jobs::AbortArgs),
}

/// The link could not be opened (exit code 2, like the other link failures).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct LinkOpenError(String);

/// The documented exit code of a failed command.
pub fn exit_code(e: &anyhow::Error) -> u8 {
    match e.downcast_ref::<ClientError>() {
        Some(ClientError::Nack { .. }) => 3,
        // A number the request cannot carry: a usage error, like clap's.
        Some(ClientError::Invalid { .. }) => 2,
        Some(ClientError::Unexpected { .. } | ClientError::UnknownJob(_)) => 1,
        Some(_) => 2,
        None if e.downcast_ref::<LinkOpenError>().is_some() => 2,
        None => 1,
    }
}

/// A failed command as `--json` reports it, on stdout like every other result.
#[derive(Debug, Serialize)]
pub struct ErrorJson {
    /// What went wrong.
    pub error: String,
    /// The daemon's refusal code, when it refused.
    pub nack: Option<String>,
    /// The process's exit code.
    pub exit_code: u8,
}

impl ErrorJson {
    /// The report of `e`.
    pub fn new(e: &anyhow::Error) -> Self {
        let (error, nack) = match e.downcast_ref::<ClientError>() {
            Some(ClientError::Nack { code, detail }) => (
                format!("the daemon refused: {code:?}: {detail}"),
                Some(format!("{code:?}")),
            ),
            _ => (format!("{e:#}"), None),
        };
        Self {
            error,
            nack,
            exit_code: exit_code(e),
        }
    }
}

/// Opens the planner link the options name.
async fn connect(cli: &Cli) -> anyhow::Result<PlannerClient> {
    let timeout = Duration::try_from_secs_f64(cli.timeout)
        .ok()
        .filter(|t| !t.is_zero())
        .context("--timeout must be a positive number of seconds")?;
    let key_file = cli
        .key_file
        .clone()
        .or_else(|| std::env::var_os("APACHE_KEY_FILE").map(PathBuf::from));
    let signing = match &key_file {
        None => None,
        Some(path) => {
            let mut s = Signing::from_key_file(path).map_err(|e| LinkOpenError(e.to_string()))?;
            s.link_id = cli.link_id;
            Some(s)
        }
    };
    let client = |s| match signing {
        None => PlannerClient::with_timeout(s, timeout),
        Some(signing) => PlannerClient::with_signing(s, timeout, signing),
    };
    if let Some(addr) = &cli.tcp {
        let s = tokio::net::TcpStream::connect(addr)
            .await
            .map_err(|e| LinkOpenError(format!("cannot connect to {addr}: {e}")))?;
        return Ok(client(Box::new(s) as Box<dyn Stream>));
    }
    if let Some(path) = &cli.socket {
        let s = tokio::net::UnixStream::connect(path)
            .await
            .map_err(|e| LinkOpenError(format!("cannot connect to {}: {e}", path.display())))?;
        return Ok(PlannerClient::with_timeout(s, timeout));
    }
    let Some(port) = &cli.port else {
        bail!("give --port PATH, --socket PATH or --tcp ADDR");
    };
    let path = port.to_string_lossy().into_owned();
    let s = tokio_serial::SerialStream::open(&tokio_serial::new(&path, cli.baud))
        .map_err(|e| LinkOpenError(format!("cannot open {path}: {e}")))?;
    Ok(client(Box::new(s)))
}

/// A byte stream of either transport.
trait Stream: tokio::io::AsyncRead + tokio::io::AsyncWrite + Send + Unpin {}
impl<T: tokio::io::AsyncRead + tokio::io::AsyncWrite + Send + Unpin> Stream for T {}

/// Runs the command; returns the exit code of a command that ran (0, or 1 when its job
/// did not complete).
pub async fn run(cli: Cli) -> anyhow::Result<u8> {
    let client = connect(&cli).await?;
    let json = cli.json;
    let c = &client;
    match cli.command {
        Command::Status => status::run(c, json).await,
        Command::Home => motion::home(c, json).await,
        Command::Goto(args) => motion::goto(c, args, json).await,
        Command::Stop => motion::stop(c, json).await,
        Command::Estop => motion::estop(c, json).await,
        Command::Clear => motion::clear(c, json).await,
        Command::Jobs => jobs::list(c, json).await,
        Command::Abort(args) => jobs::abort(c, args, json).await,
        Command::Resume(args) => jobs::resume(c, args, json).await,
        Command::Inspect(args) => inspect::run(c, args, json).await,
        Command::Confirm(args) => confirm::run(c, args, json).await,
        Command::Report(args) => report::run(c, args, json).await,
    }
}

/// `{"ok": true}`.
#[derive(Debug, Serialize)]
struct OkJson {
    ok: bool,
}

/// The answer of a command without a result: `what` for people, `{"ok": true}` for scripts.
fn ok(json: bool, what: &str) -> anyhow::Result<u8> {
    if json {
        print_json(&OkJson { ok: true })?;
    } else {
        println!("{what}");
    }
    Ok(0)
}

/// A result as JSON: through `serde_json::Value`, whose objects keep their keys sorted, so
/// the output is the same whatever order a struct declares its fields in.
fn json_value<T: Serialize>(v: &T) -> serde_json::Result<serde_json::Value> {
    serde_json::to_value(v)
}

/// Prints a result as one line of JSON on stdout.
pub fn print_json<T: Serialize>(v: &T) -> anyhow::Result<()> {
    println!("{}", json_value(v)?);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn confirm_takes_positional_angles_or_a_file() {
        let c = Cli::try_parse_from(["apache-ctl", "--tcp", "x", "confirm", "-3.5", "2"]).unwrap();
        assert!(matches!(
            c.command,
            Command::Confirm(confirm::ConfirmArgs { pan: Some(p), tilt: Some(t), candidates: None, .. }) if p == -3.5 && t == 2.0
        ));
        let c = Cli::try_parse_from([
            "apache-ctl",
            "--tcp",
            "x",
            "confirm",
            "--candidates",
            "c.json",
        ])
        .unwrap();
        assert!(matches!(
            c.command,
            Command::Confirm(confirm::ConfirmArgs {
                pan: None,
                candidates: Some(_),
                ..
            })
        ));
        assert!(Cli::try_parse_from(["apache-ctl", "--tcp", "x", "confirm"]).is_err());
        assert!(Cli::try_parse_from([
            "apache-ctl",
            "--tcp",
            "x",
            "confirm",
            "1",
            "2",
            "--candidates",
            "c"
        ])
        .is_err());
    }

    #[test]
    fn key_file_and_link_id_are_global_flags() {
        let c = Cli::try_parse_from([
            "apache-ctl",
            "--tcp",
            "x",
            "status",
            "--key-file",
            "k.hex",
            "--link-id",
            "3",
        ])
        .unwrap();
        assert_eq!(c.key_file.as_deref(), Some(std::path::Path::new("k.hex")));
        assert_eq!(c.link_id, 3);
        let c = Cli::try_parse_from(["apache-ctl", "--tcp", "x", "status"]).unwrap();
        assert_eq!((c.key_file, c.link_id), (None, 1));
    }

    #[test]
    fn goto_takes_negative_angles() {
        let c = Cli::try_parse_from(["apache-ctl", "--tcp", "x", "goto", "-10", "-5.5"]).unwrap();
        assert!(matches!(
            c.command,
            Command::Goto(motion::GotoArgs { pan, tilt, speed: None }) if pan == -10.0 && tilt == -5.5
        ));
    }

    #[test]
    fn bad_numbers_are_usage_errors() {
        use clap::error::ErrorKind;
        let refused = |argv: &[&str]| {
            let mut full = vec!["apache-ctl", "--tcp", "x"];
            full.extend_from_slice(argv);
            let e = Cli::try_parse_from(full).unwrap_err();
            assert_eq!(e.kind(), ErrorKind::ValueValidation, "{argv:?}: {e}");
            assert_eq!(e.exit_code(), 2);
            let line = crate::args::one_line(&e);
            assert!(
                !line.contains('\n') && line.starts_with("invalid value"),
                "{line}"
            );
        };
        refused(&["goto", "nan", "nan"]);
        refused(&["goto", "inf", "0"]);
        refused(&["goto", "0", "-inf"]);
        refused(&["goto", "1e9", "0"]);
        refused(&["goto", "0", "0", "--speed=-5"]);
        refused(&["goto", "0", "0", "--speed", "0"]);
        refused(&["goto", "0", "0", "--speed", "nan"]);
        refused(&["inspect", "--spacing=-1"]);
        refused(&["inspect", "--spacing", "0"]);
        refused(&["inspect", "--velocity", "inf"]);
        refused(&["inspect", "--depth-resolution", "nan"]);
        refused(&["inspect", "--window", "-inf,inf,-10,10"]);
        refused(&["inspect", "--window", "nan,1,0,1"]);
        refused(&["confirm", "nan", "0"]);
        refused(&["confirm", "1", "2", "--radius", "0"]);
        refused(&["confirm", "1", "2", "--radius=-3"]);
        refused(&["--timeout", "nan", "status"]);
        assert!(Cli::try_parse_from([
            "apache-ctl",
            "--tcp",
            "x",
            "goto",
            "1",
            "2",
            "--speed",
            "5"
        ])
        .is_ok());
    }
}
