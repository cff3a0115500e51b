//! The head daemon: state machine, job executor, journal, planner-link server.
//!
//! [`Daemon::start`] takes a [`DaemonConfig`] and the three [`Devices`] and returns a
//! [`DaemonHandle`]; [`DaemonHandle::serve_planner`] serves the planner link (the
//! [`apache_protocol::planner`] messages in [`apache_protocol::frame`] frames) on any number
//! of byte streams at once. Every request gets exactly one response; events go to every
//! connected planner.
//!
//! States: `Idle / Homing / DepthScan / Planning / GasScan / Paused / Fault / EStop`; each
//! transition is logged (inside the job's tracing span) and sent as `StateChanged`.
//! Jobs write `<data_dir>/jobs/<job_id>/` (journal, report.json, readings.jsonl, pictures).
//!
//! Modules, each using only those below it:
//! - `link`: planner-link framing over one byte stream; requests go to `core`.
//! - `core`: start-up and one answer per request (`manual` motion, `spec` validation of job
//!   requests, `jobs`: start, abort, resume, reports, listing).
//! - `job`: the executor of one job (phases and checkpoints, the `scan`s, `fly`ing one
//!   segment, the `report`); owns the job's journal while it runs.
//! - `heartbeat`: when each planner link was last heard, and which one owns the running job.
//! - `monitor`: device links, PTU faults and E-stops latched into the state machine.
//! - `state`: owns the state machine, latched faults, the job table, the active job's
//!   control, the event broadcast and the background tasks.
//! - `motion`: the gate every head motion passes (plans made safe, PTU motion commands); its
//!   docs list the motion paths and those that bypass it today.
//! - [`safety`] (limits, keep-outs), [`journal`] (per-job records and replay), `report` (job
//!   products on disk), [`devices`] (drivers), [`config`].

pub mod config;
pub mod devices;
pub mod journal;
pub mod record;
pub mod report;
pub mod safety;

mod core;
mod heartbeat;
mod job;
mod link;
mod monitor;
mod motion;
mod state;

use std::sync::Arc;

use tokio::io::{AsyncRead, AsyncWrite};
use tokio::task::JoinHandle;

pub use self::core::DaemonError;
pub use config::{
    ConfigError, DaemonConfig, HeadGeometry, KeepOut, PlannerLinkConfig, PortsConfig,
    PtuLinkConfig, TriangulationConfig,
};
pub use journal::{JobKind, JobSpec};
pub use safety::{Safety, SafetyError};

use crate::devices::Devices;

/// The daemon (see [`Daemon::start`]).
pub struct Daemon;

impl Daemon {
    /// Validates the configuration, loads the jobs of the data dir (interrupted ones become
    /// `Resumable`), pushes the limits to the PTU and starts serving.
    pub async fn start(cfg: DaemonConfig, devices: Devices) -> Result<DaemonHandle, DaemonError> {
        let inner = core::start(cfg, devices).await?;
        Ok(DaemonHandle { inner })
    }
}

/// A running daemon.
pub struct DaemonHandle {
    inner: Arc<state::Inner>,
}

impl DaemonHandle {
    /// Serves the planner link on `stream` until it closes.
    pub fn serve_planner<S: AsyncRead + AsyncWrite + Send + Unpin + 'static>(
        &self,
        stream: S,
    ) -> JoinHandle<()> {
        let h = tokio::spawn(link::serve(self.inner.clone(), stream));
        self.inner.track(h.abort_handle());
        h
    }

    /// The current state.
    pub fn state(&self) -> apache_protocol::planner::HeadState {
        self.inner.state()
    }

    /// A receiver of every event the daemon sends to planners.
    pub fn subscribe(&self) -> tokio::sync::broadcast::Receiver<apache_protocol::planner::Event> {
        self.inner.events.subscribe()
    }

    /// Answers one request directly (the same path the planner link uses).
    pub async fn request(
        &self,
        req: apache_protocol::planner::Request,
    ) -> apache_protocol::planner::Response {
        self.inner.clone().handle(req).await
    }

    /// The configuration in effect.
    pub fn config(&self) -> &DaemonConfig {
        &self.inner.cfg
    }

    /// The port of the live Foxglove server, when one runs (`recording.foxglove`).
    pub fn foxglove_port(&self) -> Option<u16> {
        self.inner
            .live
            .lock()
            .ok()
            .and_then(|l| l.as_ref().map(|s| s.port()))
    }

    /// Stops the running job (it stays resumable), the PTU and every planner link.
    pub async fn shutdown(self) {
        self.inner.shutdown().await;
    }
}

impl Drop for DaemonHandle {
    /// Dropping the handle stops the daemon at once, as a crash would: the running job is
    /// left as its journal says (resumable after a restart).
    fn drop(&mut self) {
        self.inner.abort_all();
    }
}
