//! Request handling: start-up, and one answer per planner request. Manual motion (`Home`,
//! `GoTo`, `Stop`, E-stop) is in [`manual`], request validation into a job spec in [`spec`],
//! and the job requests (start, abort, resume, reports, listing) in [`jobs`].

mod jobs;
mod manual;
mod spec;

use std::path::PathBuf;
use std::sync::Arc;

use apache_protocol::planner::{
    self as pl, nack, HeadState, NackCode, Request, RequestBody, Response, ResponseBody, Status,
    PLANNER_LINK_VERSION,
};
use apache_protocol::ptu::StateFlags;

use crate::config::DaemonConfig;
use crate::devices::Devices;
use crate::journal::Replay;
use crate::motion::{Motion, MotionError};
use crate::safety::Safety;
use crate::state::{Inner, JobTable};

/// Errors starting the daemon.
#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    /// The configuration is unusable.
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    /// The data dir cannot be used.
    #[error("data dir {path}: {source}")]
    DataDir {
        /// The directory.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The live Foxglove server could not start (address in use, ...).
    #[error("foxglove live server on {addr}: {source}")]
    Live {
        /// The address asked for.
        addr: String,
        /// Why.
        source: foxglove::FoxgloveError,
    },
}

/// Validates the configuration, loads the job table and starts the device monitor.
pub(crate) async fn start(cfg: DaemonConfig, devices: Devices) -> Result<Arc<Inner>, DaemonError> {
    cfg.validate()?;
    let jobs_dir = cfg.data_dir.join("jobs");
    std::fs::create_dir_all(&jobs_dir).map_err(|source| DaemonError::DataDir {
        path: jobs_dir.clone(),
        source,
    })?;
    let jobs = JobTable::load(&jobs_dir);
    let safety = Safety {
        limits: cfg.limits,
        keep_out: cfg.keep_out.clone(),
    };
    let motion = Motion::new(devices.ptu.clone(), safety);
    let link = Arc::new(crate::link::LinkGuard::load(&cfg)?);
    if let Some(path) = &cfg.ptu_link.key_file {
        // The PTU driver reads it too (and stays closed if it cannot); a bad key file is a
        // start-up error here rather than a link that never opens.
        crate::link::read_key(path)?;
    }
    let inner = Arc::new(Inner::new(cfg, devices, motion, jobs, link.clone()));
    if let Some(addr) = inner.cfg.recording.foxglove.clone() {
        start_live(&inner, &addr).await?;
    }
    let persist = tokio::spawn(crate::link::persist_loop(link));
    inner.track(persist.abort_handle());
    let weak = Arc::downgrade(&inner);
    let monitor = tokio::spawn(crate::monitor::run(
        weak,
        inner.devices.clone(),
        inner.cfg.limits,
    ));
    inner.track(monitor.abort_handle());
    let check = tokio::spawn(warn_if_outside_limits(Arc::downgrade(&inner)));
    inner.track(check.abort_handle());
    tracing::info!(data_dir = %inner.cfg.data_dir.display(), "daemon started");
    Ok(inner)
}

/// Starts the live Foxglove server on `addr` (checked by the configuration's validation),
/// serving every job's recording channels.
async fn start_live(inner: &Inner, addr: &str) -> Result<(), DaemonError> {
    let live = |source| DaemonError::Live {
        addr: addr.to_string(),
        source,
    };
    let sa: std::net::SocketAddr = addr.parse().map_err(|_| {
        live(foxglove::FoxgloveError::ValueError(format!(
            "{addr} is not host:port"
        )))
    })?;
    let server = foxglove::WebSocketServer::new()
        .name("apache-head")
        .bind(sa.ip().to_string(), sa.port())
        .context(&inner.foxglove)
        .start()
        .await
        .map_err(live)?;
    tracing::info!(port = server.port(), "foxglove live view serving");
    if let Ok(mut l) = inner.live.lock() {
        *l = Some(server);
    }
    Ok(())
}

/// Warns once, at the first telemetry, when the head is outside the soft limits in force (a
/// restart with narrowed limits): jobs are refused until an operator moves it inside.
async fn warn_if_outside_limits(inner: std::sync::Weak<Inner>) {
    let Some(ptu) = inner.upgrade().map(|i| i.devices.ptu.clone()) else {
        return;
    };
    let t0 = tokio::time::Instant::now();
    let Ok(s) = ptu
        .wait_for(t0, std::time::Duration::from_secs(3600), |_| true)
        .await
    else {
        return;
    };
    let Some(inner) = inner.upgrade() else { return };
    let p = crate::motion::pose_of(&s);
    if !inner.motion.safety().within_limits(p) {
        tracing::warn!(
            pan_deg = p[0],
            tilt_deg = p[1],
            "head outside the soft limits in force (narrowed since it moved there?): jobs are \
             refused until it is moved inside with GoTo or Home"
        );
    }
}

fn ok() -> ResponseBody {
    ResponseBody::Ok
}

/// A refused request (kept small; turned into a Nack body at the edge).
#[derive(Debug)]
pub(crate) struct Refusal {
    code: NackCode,
    detail: String,
}

fn refuse(code: NackCode, detail: &str) -> Refusal {
    Refusal {
        code,
        detail: detail.to_string(),
    }
}

impl From<Refusal> for ResponseBody {
    fn from(r: Refusal) -> Self {
        nack(r.code, &r.detail)
    }
}

/// The Nack for a motion command that failed: refused by the gate or by the PTU.
fn ptu_nack(e: impl Into<MotionError>) -> ResponseBody {
    match e.into() {
        MotionError::Ptu(e) => nack(NackCode::DeviceFault, &e.to_string()),
        MotionError::Unsafe(e) => nack(NackCode::OutOfLimits, &e.to_string()),
    }
}

/// The Nack for a poisoned state lock.
fn poisoned() -> ResponseBody {
    nack(NackCode::DeviceFault, "state poisoned")
}

impl Inner {
    /// Stops every task, then the PTU.
    pub async fn shutdown(&self) {
        self.abort_all();
        let live = self.live.lock().ok().and_then(|mut l| l.take());
        if let Some(server) = live {
            server.stop().wait().await;
        }
        self.link.persist();
        let _ = self.motion.stop().await;
        tracing::info!("daemon stopped");
    }

    /// Answers one request (exactly one response).
    pub async fn handle(self: Arc<Self>, req: Request) -> Response {
        let id = req.id;
        let body = self.handle_body(req.body).await;
        if let ResponseBody::Nack { code, detail } = &body {
            tracing::info!(id, ?code, detail = detail.as_str(), "request refused");
        }
        Response { id, body }
    }

    async fn handle_body(self: &Arc<Self>, body: RequestBody) -> ResponseBody {
        use RequestBody as R;
        match body {
            R::Hello { version, .. } => {
                if version != PLANNER_LINK_VERSION {
                    return nack(NackCode::Unsupported, "planner link version mismatch");
                }
                ResponseBody::Hello {
                    version: PLANNER_LINK_VERSION,
                    ptu_version: apache_protocol::frame::PROTOCOL_VERSION,
                    capabilities: pl::CAP_RISK_BASED
                        | pl::CAP_ADAPTIVE
                        | pl::CAP_CONFIRM
                        | pl::CAP_RESUME
                        | pl::CAP_HEAD_POSE
                        | pl::CAP_CONFIRM_HEAD_POSE,
                }
            }
            R::Ping { nonce } => ResponseBody::Pong { nonce },
            R::GetStatus => ResponseBody::Status(self.status()),
            R::Home => self.home().await,
            R::GoTo { target, speed } => self.goto(target, speed).await,
            R::Stop => self.stop().await,
            R::EStop => self.estop().await,
            R::ClearEStop => self.clear_estop().await,
            R::StartInspection(r) => match self.inspection_spec(&r, None) {
                Ok(spec) => self.start_job(spec, Replay::default()),
                Err(n) => n.into(),
            },
            R::StartInspectionAt { request, head } => {
                match self.inspection_spec(&request, Some(&head)) {
                    Ok(spec) => self.start_job(spec, Replay::default()),
                    Err(n) => n.into(),
                }
            }
            R::StartConfirm(r) => match self.confirm_spec(&r, None) {
                Ok(spec) => self.start_job(spec, Replay::default()),
                Err(n) => n.into(),
            },
            R::StartConfirmAt { request, head } => match self.confirm_spec(&request, Some(&head)) {
                Ok(spec) => self.start_job(spec, Replay::default()),
                Err(n) => n.into(),
            },
            R::Abort { job_id } => self.abort(job_id),
            R::Resume { job_id } => self.resume(job_id),
            R::GetReport {
                job_id,
                part,
                offset,
            } => self.report_chunk(job_id, part, offset),
            R::ListJobs { start } => self.list_jobs(start),
            R::GetLinkStats => ResponseBody::LinkStats(self.link.counters()),
            R::GetPtuLinkStats => ResponseBody::PtuLinkStats(self.devices.ptu.link_counters()),
        }
    }

    fn status(&self) -> Status {
        let latest = self.devices.ptu.latest();
        let (state, faults, job) = self
            .st
            .lock()
            .map(|s| (s.state, s.faults, s.active.as_ref().map(|a| a.id)))
            .unwrap_or((HeadState::Fault, 0, None));
        Status {
            state,
            pose: latest.map(|(_, s)| s.position).unwrap_or_default(),
            homed: latest.is_some_and(|(_, s)| s.flags.has(StateFlags::HOMED)),
            faults,
            job,
        }
    }

    /// `Idle` with no job and no motion task is the only state that accepts motion.
    fn require_idle(&self) -> Result<(), Refusal> {
        let st = self
            .st
            .lock()
            .map_err(|_| refuse(NackCode::DeviceFault, "state poisoned"))?;
        match st.state {
            HeadState::Idle if st.active.is_none() => Ok(()),
            HeadState::Idle | HeadState::Paused => Err(refuse(
                NackCode::InvalidState,
                "a job is paused; resume or abort it first",
            )),
            HeadState::Homing | HeadState::DepthScan | HeadState::Planning | HeadState::GasScan => {
                Err(refuse(NackCode::Busy, "busy with another job or motion"))
            }
            HeadState::Fault => Err(refuse(NackCode::InvalidState, "fault latched")),
            HeadState::EStop => Err(refuse(NackCode::InvalidState, "E-stop latched")),
        }
    }
}
