//! The daemon's shared state and request handling (the state machine).

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use apache_protocol::planner::{
    self as pl, nack, Event, HeadFault, HeadState, JobState, JobSummary, NackCode, ReportPart,
    Request, RequestBody, Response, ResponseBody, Status, JOBS_PER_PAGE, PLANNER_LINK_VERSION,
    REPORT_CHUNK,
};
use apache_protocol::ptu::{Limits, PanTilt, PtuCommand, StateFlags};
use apache_protocol::units::{deg_to_mdeg, deg_to_umdeg, mdeg_to_deg, umdeg_to_deg};
use tokio::sync::{broadcast, watch};
use tokio::task::{AbortHandle, JoinHandle};

use super::config::DaemonConfig;
use super::journal::{self, JobKind, JobSpec, Journal, Record, Replay};
use super::safety::Safety;
use crate::devices::{Devices, LinkState, PtuError};
use apache_analysis::planning::{LevelParams, Window};

/// Errors starting the daemon.
#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    /// The configuration is unusable.
    #[error(transparent)]
    Config(#[from] super::config::ConfigError),
    /// The data dir cannot be used.
    #[error("data dir {path}: {source}")]
    DataDir {
        /// The directory.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
}

/// What the planner asked of the running job.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Control {
    /// Keep going.
    Run,
    /// Stop motion and wait for `Resume`.
    Pause,
    /// Stop and end the job as aborted.
    Abort,
}

/// The job being executed (running or paused).
pub(crate) struct ActiveJob {
    pub id: u32,
    pub control: watch::Sender<Control>,
    pub task: AbortHandle,
}

/// What `ListJobs` reports about a job.
#[derive(Debug, Clone, Copy)]
pub(crate) struct JobInfo {
    pub state: JobState,
    pub readings: u32,
    pub leaks: u16,
}

pub(crate) struct CoreState {
    pub state: HeadState,
    pub faults: u32,
    pub active: Option<ActiveJob>,
    pub jobs: BTreeMap<u32, JobInfo>,
    /// Job ids, oldest first.
    pub order: Vec<u32>,
    pub motion: Option<JoinHandle<()>>,
}

pub(crate) struct Inner {
    pub cfg: DaemonConfig,
    pub devices: Devices,
    pub safety: Safety,
    pub events: broadcast::Sender<Event>,
    pub st: Mutex<CoreState>,
    pub tasks: Mutex<Vec<AbortHandle>>,
}

impl Drop for Inner {
    fn drop(&mut self) {
        self.abort_all();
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

/// A request angle in µ°, where 0 asks for `default` (degrees); the result must lie in
/// `range` or the request is refused with `detail`.
fn angle_param(
    raw: u32,
    default: f64,
    range: std::ops::RangeInclusive<f64>,
    detail: &str,
) -> Result<f64, Refusal> {
    let v = if raw == 0 { default } else { umdeg_to_deg(raw) };
    if range.contains(&v) {
        Ok(v)
    } else {
        Err(refuse(NackCode::InvalidArgument, detail))
    }
}

impl From<Refusal> for ResponseBody {
    fn from(r: Refusal) -> Self {
        nack(r.code, &r.detail)
    }
}

fn window_deg(w: &pl::Window) -> Window {
    let (p0, t0) = w.min.to_deg();
    let (p1, t1) = w.max.to_deg();
    Window {
        pan_deg: [p0, p1],
        tilt_deg: [t0, t1],
    }
}

impl Inner {
    pub async fn start(cfg: DaemonConfig, devices: Devices) -> Result<Arc<Self>, DaemonError> {
        cfg.validate()?;
        let jobs_dir = cfg.data_dir.join("jobs");
        std::fs::create_dir_all(&jobs_dir).map_err(|source| DaemonError::DataDir {
            path: jobs_dir.clone(),
            source,
        })?;
        let (jobs, order) = load_jobs(&jobs_dir);
        let (events, _) = broadcast::channel(1 << 16);
        let inner = Arc::new(Self {
            safety: Safety {
                limits: cfg.limits,
                keep_out: cfg.keep_out.clone(),
            },
            cfg,
            devices,
            events,
            st: Mutex::new(CoreState {
                state: HeadState::Idle,
                faults: 0,
                active: None,
                jobs,
                order,
                motion: None,
            }),
            tasks: Mutex::new(Vec::new()),
        });
        let weak = Arc::downgrade(&inner);
        let monitor = tokio::spawn(monitor(weak, inner.devices.clone(), inner.cfg.limits));
        inner.track(monitor.abort_handle());
        tracing::info!(data_dir = %inner.cfg.data_dir.display(), "daemon started");
        Ok(inner)
    }

    pub fn track(&self, h: AbortHandle) {
        if let Ok(mut t) = self.tasks.lock() {
            t.retain(|h| !h.is_finished());
            t.push(h);
        }
    }

    pub fn abort_all(&self) {
        if let Ok(mut t) = self.tasks.lock() {
            for h in t.drain(..) {
                h.abort();
            }
        }
        if let Ok(mut st) = self.st.lock() {
            if let Some(a) = st.active.take() {
                a.task.abort();
            }
            if let Some(m) = st.motion.take() {
                m.abort();
            }
        }
    }

    pub async fn shutdown(&self) {
        self.abort_all();
        let _ = self.devices.ptu.command(PtuCommand::Stop).await;
        tracing::info!("daemon stopped");
    }

    pub fn job_dir(&self, id: u32) -> PathBuf {
        self.cfg.data_dir.join("jobs").join(id.to_string())
    }

    pub fn state(&self) -> HeadState {
        self.st.lock().map(|s| s.state).unwrap_or(HeadState::Fault)
    }

    /// Moves the state machine to `to` (logged and sent as `StateChanged`).
    pub fn set_state(&self, to: HeadState) {
        let from = {
            let Ok(mut st) = self.st.lock() else { return };
            let from = st.state;
            if from == to {
                return;
            }
            st.state = to;
            from
        };
        tracing::info!(?from, ?to, "state");
        let _ = self.events.send(Event::StateChanged { from, to });
    }

    /// Sets the state only if it is `from` now.
    pub fn transition(&self, from: HeadState, to: HeadState) -> bool {
        if self.state() == from {
            self.set_state(to);
            true
        } else {
            false
        }
    }

    pub fn event(&self, e: Event) {
        let _ = self.events.send(e);
    }

    pub fn fault(&self, code: HeadFault, on: bool, detail: &str) {
        let changed = {
            let Ok(mut st) = self.st.lock() else { return };
            let before = st.faults;
            if on {
                st.faults |= code.bit();
            } else {
                st.faults &= !code.bit();
            }
            before != st.faults
        };
        if changed && on {
            tracing::warn!(?code, detail, "fault");
            self.event(Event::Fault {
                code,
                detail: pl::truncated(detail),
            });
        } else if changed {
            tracing::info!(?code, "fault cleared");
        }
    }

    pub fn update_job(&self, id: u32, f: impl FnOnce(&mut JobInfo)) {
        if let Ok(mut st) = self.st.lock() {
            if let Some(j) = st.jobs.get_mut(&id) {
                f(j);
            }
        }
    }

    /// Ends the active job's bookkeeping (called by the job task as it finishes).
    pub fn job_finished(&self, id: u32, state: JobState) {
        if let Ok(mut st) = self.st.lock() {
            if st.active.as_ref().is_some_and(|a| a.id == id) {
                st.active = None;
            }
            if let Some(j) = st.jobs.get_mut(&id) {
                j.state = state;
            }
        }
        let s = self.state();
        if !matches!(s, HeadState::EStop | HeadState::Fault) {
            self.set_state(HeadState::Idle);
        }
    }

    fn homed(&self) -> bool {
        self.devices
            .ptu
            .latest()
            .is_some_and(|(_, s)| s.flags.has(StateFlags::HOMED))
    }

    fn pose_deg(&self) -> Option<[f64; 2]> {
        self.devices.ptu.latest().map(|(_, s)| {
            let (p, t) = s.position.to_deg();
            [p, t]
        })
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
                        | pl::CAP_RESUME,
                }
            }
            R::Ping { nonce } => ResponseBody::Pong { nonce },
            R::GetStatus => ResponseBody::Status(self.status()),
            R::Home => self.home().await,
            R::GoTo { target, speed } => self.goto(target, speed).await,
            R::Stop => self.stop().await,
            R::EStop => self.estop().await,
            R::ClearEStop => self.clear_estop().await,
            R::StartInspection(r) => match self.inspection_spec(&r) {
                Ok(spec) => self.start_job(spec, Replay::default()),
                Err(n) => n.into(),
            },
            R::StartConfirm(r) => match self.confirm_spec(&r) {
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

    fn ptu_nack(e: PtuError) -> ResponseBody {
        nack(NackCode::DeviceFault, &e.to_string())
    }

    async fn home(self: &Arc<Self>) -> ResponseBody {
        if let Err(n) = self.require_idle() {
            return n.into();
        }
        if let Err(e) = self.devices.ptu.command(PtuCommand::Home).await {
            return Self::ptu_nack(e);
        }
        self.set_state(HeadState::Homing);
        let me = self.clone();
        let task = tokio::spawn(async move {
            let r = wait_homed(&me.devices, Duration::from_secs(180)).await;
            if r.is_err() {
                me.fault(HeadFault::PtuFault, true, "homing did not finish");
            }
            me.transition(HeadState::Homing, HeadState::Idle);
        });
        self.track(task.abort_handle());
        if let Ok(mut st) = self.st.lock() {
            if let Some(old) = st.motion.replace(task) {
                old.abort();
            }
        }
        ok()
    }

    async fn goto(self: &Arc<Self>, target: PanTilt, speed: u32) -> ResponseBody {
        let to = {
            let (p, t) = target.to_deg();
            [p, t]
        };
        if let Err(e) = self.safety.check_point(to) {
            return nack(NackCode::OutOfLimits, &e.to_string());
        }
        let max = deg_to_umdeg(self.cfg.limits.max_vel_deg_s);
        if speed > max {
            return nack(NackCode::OutOfLimits, "speed above the PTU's limit");
        }
        if let Err(n) = self.require_idle() {
            return n.into();
        }
        if !self.homed() {
            return nack(NackCode::InvalidState, "PTU not homed");
        }
        let Some(from) = self.pose_deg() else {
            return nack(NackCode::DeviceFault, "no PTU telemetry");
        };
        let route = match self.safety.route(from, to) {
            Ok(r) => r,
            Err(e) => return nack(NackCode::OutOfLimits, &e.to_string()),
        };
        let vel = if speed == 0 { max } else { speed };
        let acc = deg_to_umdeg(self.cfg.limits.max_acc_deg_s2);
        let mv = move |p: [f64; 2]| PtuCommand::MoveTo {
            target: PanTilt::from_deg(p[0], p[1]),
            max_vel: vel,
            max_acc: acc,
            sync: true,
        };
        // The first leg is commanded now so a refusal reaches the planner.
        if let Err(e) = self.devices.ptu.command(mv(route[0])).await {
            return Self::ptu_nack(e);
        }
        let me = self.clone();
        let task = tokio::spawn(async move {
            let ptu = &me.devices.ptu;
            for (i, p) in route.iter().enumerate() {
                if i > 0 && ptu.command(mv(*p)).await.is_err() {
                    return;
                }
                let t0 = tokio::time::Instant::now();
                let near = |s: &apache_protocol::ptu::PtuState| {
                    let (a, b) = s.position.to_deg();
                    !s.flags.has(StateFlags::MOVING) && (a - p[0]).hypot(b - p[1]) < 0.2
                };
                if ptu
                    .wait_for(t0, Duration::from_secs(30), near)
                    .await
                    .is_err()
                {
                    return;
                }
            }
        });
        self.track(task.abort_handle());
        if let Ok(mut st) = self.st.lock() {
            if let Some(old) = st.motion.replace(task) {
                old.abort();
            }
        }
        ok()
    }

    /// Cancels any manual motion and pauses a running job: what Stop and E-stop share.
    fn halt_and_pause(&self) {
        if let Ok(mut st) = self.st.lock() {
            if let Some(m) = st.motion.take() {
                m.abort();
            }
            if let Some(a) = &st.active {
                a.control.send_if_modified(|c| {
                    let ch = *c == Control::Run;
                    if ch {
                        *c = Control::Pause;
                    }
                    ch
                });
            }
        }
    }

    async fn stop(self: &Arc<Self>) -> ResponseBody {
        self.halt_and_pause();
        self.transition(HeadState::Homing, HeadState::Idle);
        match self.devices.ptu.command(PtuCommand::Stop).await {
            Ok(()) => ok(),
            Err(e) => Self::ptu_nack(e),
        }
    }

    async fn estop(self: &Arc<Self>) -> ResponseBody {
        self.halt_and_pause();
        self.set_state(HeadState::EStop);
        // Latched whatever the link says; the stop is best effort.
        let _ = self.devices.ptu.command(PtuCommand::Stop).await;
        ok()
    }

    async fn clear_estop(self: &Arc<Self>) -> ResponseBody {
        let s = self.state();
        if !matches!(s, HeadState::EStop | HeadState::Fault) {
            return nack(NackCode::InvalidState, "no E-stop or fault latched");
        }
        if let Err(e) = self.devices.ptu.command(PtuCommand::ClearFault).await {
            return Self::ptu_nack(e);
        }
        self.fault(HeadFault::PtuFault, false, "");
        let paused = self.st.lock().map(|s| s.active.is_some()).unwrap_or(false);
        self.set_state(if paused {
            HeadState::Paused
        } else {
            HeadState::Idle
        });
        ok()
    }

    fn level(&self, p: &pl::LineParams, default: LevelParams) -> Result<LevelParams, Refusal> {
        let spacing = if p.spacing == 0 {
            default.spacing_deg
        } else {
            umdeg_to_deg(p.spacing)
        };
        let velocity = if p.velocity == 0 {
            default.velocity_deg_s
        } else {
            umdeg_to_deg(p.velocity)
        };
        if !(0.01..=45.0).contains(&spacing) {
            return Err(refuse(
                NackCode::InvalidArgument,
                "line spacing must be 0.01..45 deg",
            ));
        }
        if velocity > self.cfg.limits.max_vel_deg_s {
            return Err(refuse(
                NackCode::OutOfLimits,
                "sweep velocity above the PTU's limit",
            ));
        }
        if velocity < 0.01 {
            return Err(refuse(
                NackCode::InvalidArgument,
                "sweep velocity too small",
            ));
        }
        Ok(LevelParams {
            spacing_deg: spacing,
            velocity_deg_s: velocity,
        })
    }

    fn check_job_id(&self, id: u32) -> Result<(), Refusal> {
        let known = self
            .st
            .lock()
            .map(|s| s.jobs.contains_key(&id))
            .unwrap_or(true);
        if known {
            return Err(refuse(NackCode::InvalidArgument, "job id already used"));
        }
        Ok(())
    }

    fn check_window(&self, w: &Window, step: f64) -> Result<(), Refusal> {
        let ok = |a: [f64; 2]| a[0].is_finite() && a[1].is_finite() && a[0] < a[1];
        if !ok(w.pan_deg) || !ok(w.tilt_deg) {
            return Err(refuse(
                NackCode::InvalidArgument,
                "window must have min < max",
            ));
        }
        if let Err(e) = self.safety.check_window(w) {
            return Err(refuse(NackCode::OutOfLimits, &e.to_string()));
        }
        let cells = ((w.pan_deg[1] - w.pan_deg[0]) / step + 1.0)
            * ((w.tilt_deg[1] - w.tilt_deg[0]) / step + 1.0);
        if cells > 250_000.0 {
            return Err(refuse(
                NackCode::InvalidArgument,
                "window too large for this resolution",
            ));
        }
        Ok(())
    }

    fn inspection_spec(&self, r: &pl::InspectionRequest) -> Result<JobSpec, Refusal> {
        self.check_job_id(r.job_id)?;
        let mut window = window_deg(&r.window);
        if r.window.min == PanTilt::default() && r.window.max == PanTilt::default() {
            window = self
                .cfg
                .default_window
                .ok_or_else(|| refuse(NackCode::InvalidArgument, "empty window and no default"))?;
        }
        let step = angle_param(
            r.depth_resolution,
            self.cfg.depth_resolution_deg,
            0.05..=10.0,
            "depth resolution must be 0.05..10 deg",
        )?;
        let mut planner = self.cfg.planner.clone();
        planner.rmld_rate_hz = self.cfg.rmld_rate_hz;
        let kind = match &r.strategy {
            pl::Strategy::Raster(p) => {
                let l = self.level(p, self.cfg.raster)?;
                self.check_window(&window, l.spacing_deg.min(step).max(0.05))?;
                JobKind::Raster {
                    spacing_deg: l.spacing_deg,
                    velocity_deg_s: l.velocity_deg_s,
                }
            }
            pl::Strategy::RiskBased(p) => {
                if let Some(h) = &p.high {
                    planner.high = self.level(h, planner.high)?;
                }
                if let Some(m) = &p.medium {
                    planner.medium = self.level(m, planner.medium)?;
                }
                if let Some(l) = &p.low {
                    planner.low = self.level(l, planner.low)?;
                }
                if let Some(m) = p.margin {
                    let m = umdeg_to_deg(m);
                    if m > 20.0 {
                        return Err(refuse(NackCode::InvalidArgument, "margin above 20 deg"));
                    }
                    planner.margin_deg = m;
                }
                self.check_window(&window, step)?;
                JobKind::Risk {
                    adaptive: p.adaptive,
                }
            }
        };
        Ok(JobSpec {
            job_id: r.job_id,
            kind,
            window,
            depth_step_deg: step,
            planner,
        })
    }

    fn confirm_spec(&self, r: &pl::ConfirmRequest) -> Result<JobSpec, Refusal> {
        self.check_job_id(r.job_id)?;
        let c = [mdeg_to_deg(r.center.pan), mdeg_to_deg(r.center.tilt)];
        if let Err(e) = self.safety.check_point(c) {
            return Err(refuse(NackCode::OutOfLimits, &e.to_string()));
        }
        let rad = angle_param(
            r.radius,
            self.cfg.confirm_radius_deg,
            0.1..=20.0,
            "confirm radius must be 0.1..20 deg",
        )?;
        let l = &self.cfg.limits;
        let window = Window {
            pan_deg: [
                (c[0] - rad).max(l.pan_deg[0]),
                (c[0] + rad).min(l.pan_deg[1]),
            ],
            tilt_deg: [
                (c[1] - rad).max(l.tilt_deg[0]),
                (c[1] + rad).min(l.tilt_deg[1]),
            ],
        };
        self.check_window(&window, 0.1)?;
        let mut planner = self.cfg.planner.clone();
        planner.rmld_rate_hz = self.cfg.rmld_rate_hz;
        Ok(JobSpec {
            job_id: r.job_id,
            kind: JobKind::Confirm { center: c },
            window,
            depth_step_deg: self.cfg.depth_resolution_deg,
            planner,
        })
    }

    /// Starts (or resumes, with a non-empty replay) a job task.
    fn start_job(self: &Arc<Self>, spec: JobSpec, replay: Replay) -> ResponseBody {
        if let Err(n) = self.require_idle() {
            return n.into();
        }
        let id = spec.job_id;
        let fresh = replay.spec.is_none();
        let journal = match Journal::open(&self.job_dir(id)) {
            Ok(mut j) => {
                if fresh {
                    if let Err(e) = j.commit(&Record::Start {
                        spec: Box::new(spec.clone()),
                    }) {
                        self.fault(HeadFault::Journal, true, &e.to_string());
                        return nack(NackCode::DeviceFault, "journal not writable");
                    }
                }
                j
            }
            Err(e) => {
                self.fault(HeadFault::Journal, true, &e.to_string());
                return nack(NackCode::DeviceFault, "journal not writable");
            }
        };
        let (control, control_rx) = watch::channel(Control::Run);
        let me = self.clone();
        let readings = replay.readings.len() as u32;
        let Ok(mut st) = self.st.lock() else {
            return nack(NackCode::DeviceFault, "state poisoned");
        };
        if st.active.is_some() {
            return nack(NackCode::Busy, "another job is active");
        }
        let task = tokio::spawn(super::job::run(me, spec, replay, journal, control_rx));
        self.track(task.abort_handle());
        st.active = Some(ActiveJob {
            id,
            control,
            task: task.abort_handle(),
        });
        if !st.jobs.contains_key(&id) {
            st.order.push(id);
        }
        st.jobs.insert(
            id,
            JobInfo {
                state: JobState::Running,
                readings,
                leaks: 0,
            },
        );
        ResponseBody::JobStarted { job_id: id }
    }

    fn abort(self: &Arc<Self>, id: u32) -> ResponseBody {
        let Ok(mut st) = self.st.lock() else {
            return nack(NackCode::DeviceFault, "state poisoned");
        };
        if let Some(a) = st.active.as_ref().filter(|a| a.id == id) {
            a.control.send_replace(Control::Abort);
            return ok();
        }
        match st.jobs.get_mut(&id) {
            None => nack(NackCode::UnknownJob, "no such job"),
            Some(j) if j.state == JobState::Resumable => {
                match Journal::open(&self.job_dir(id)).and_then(|mut jr| {
                    jr.commit(&Record::End {
                        state: "aborted".into(),
                    })
                }) {
                    Ok(()) => {
                        j.state = JobState::Aborted;
                        ok()
                    }
                    Err(e) => nack(NackCode::DeviceFault, &e.to_string()),
                }
            }
            Some(_) => nack(NackCode::InvalidState, "job already ended"),
        }
    }

    fn resume(self: &Arc<Self>, id: u32) -> ResponseBody {
        let state = self.state();
        let info = {
            let Ok(st) = self.st.lock() else {
                return nack(NackCode::DeviceFault, "state poisoned");
            };
            if let Some(a) = st.active.as_ref() {
                if a.id != id {
                    return nack(NackCode::InvalidState, "another job is active");
                }
                if matches!(state, HeadState::EStop | HeadState::Fault) {
                    return nack(NackCode::InvalidState, "clear the E-stop or fault first");
                }
                let changed = a.control.send_if_modified(|c| {
                    let ch = *c == Control::Pause;
                    if ch {
                        *c = Control::Run;
                    }
                    ch
                });
                return if changed || state != HeadState::Paused {
                    ok()
                } else {
                    nack(NackCode::InvalidState, "job is not paused")
                };
            }
            st.jobs.get(&id).copied()
        };
        match info {
            None => nack(NackCode::UnknownJob, "no such job"),
            Some(j) if j.state == JobState::Resumable => {
                let replay = match Replay::load(&journal::Journal::path_for(&self.job_dir(id))) {
                    Ok(r) => r,
                    Err(e) => return nack(NackCode::DeviceFault, &e.to_string()),
                };
                let Some(spec) = replay.spec.clone() else {
                    return nack(NackCode::DeviceFault, "journal has no start record");
                };
                match self.start_job(spec, replay) {
                    ResponseBody::JobStarted { .. } => ok(),
                    other => other,
                }
            }
            Some(_) => nack(NackCode::InvalidState, "job is not resumable"),
        }
    }

    fn report_chunk(&self, id: u32, part: ReportPart, offset: u32) -> ResponseBody {
        let known = self
            .st
            .lock()
            .map(|s| s.jobs.contains_key(&id))
            .unwrap_or(false);
        if !known {
            return nack(NackCode::UnknownJob, "no such job");
        }
        let name = match part {
            ReportPart::Json => "report.json",
            ReportPart::GasImage => "gas.png",
            ReportPart::RiskMap => "risk.png",
        };
        let Ok(data) = std::fs::read(self.job_dir(id).join(name)) else {
            return nack(NackCode::InvalidState, "report part not available (yet)");
        };
        let total = data.len() as u32;
        if offset > total {
            return nack(NackCode::InvalidArgument, "offset past the end");
        }
        let start = offset as usize;
        let end = (start + REPORT_CHUNK).min(data.len());
        ResponseBody::ReportChunk {
            job_id: id,
            part,
            offset,
            total,
            data: heapless::Vec::from_slice(&data[start..end]).unwrap_or_default(),
        }
    }

    fn list_jobs(&self, start: u32) -> ResponseBody {
        let Ok(st) = self.st.lock() else {
            return nack(NackCode::DeviceFault, "state poisoned");
        };
        let mut jobs = heapless::Vec::new();
        let newest: Vec<u32> = st.order.iter().rev().copied().collect();
        let start = start as usize;
        for id in newest.iter().skip(start).take(JOBS_PER_PAGE) {
            if let Some(j) = st.jobs.get(id) {
                let _ = jobs.push(JobSummary {
                    job_id: *id,
                    state: j.state,
                    readings: j.readings,
                    leaks: j.leaks,
                });
            }
        }
        ResponseBody::Jobs {
            jobs,
            more: newest.len() > start.saturating_add(JOBS_PER_PAGE),
        }
    }
}

/// How long devices may take to come up before their absence is reported.
const STARTUP_GRACE: Duration = Duration::from_secs(2);

/// Waits until the PTU reports homed and not homing.
pub(crate) async fn wait_homed(devices: &Devices, timeout: Duration) -> Result<(), PtuError> {
    let t0 = tokio::time::Instant::now();
    devices
        .ptu
        .wait_for(t0, timeout, |s| {
            s.flags.has(StateFlags::HOMED)
                && !s.flags.has(StateFlags::HOMING)
                && !s.flags.has(StateFlags::MOVING)
        })
        .await
        .map(|_| ())
}

/// The jobs found in the data dir; interrupted ones are `Resumable`.
fn load_jobs(dir: &std::path::Path) -> (BTreeMap<u32, JobInfo>, Vec<u32>) {
    let mut jobs = BTreeMap::new();
    let mut order = Vec::new();
    let Ok(rd) = std::fs::read_dir(dir) else {
        return (jobs, Vec::new());
    };
    for e in rd.flatten() {
        let Some(id) = e.file_name().to_str().and_then(|s| s.parse::<u32>().ok()) else {
            continue;
        };
        let path = Journal::path_for(&e.path());
        let Ok(replay) = Replay::load(&path) else {
            continue;
        };
        if replay.spec.is_none() {
            tracing::warn!(job = id, "journal without a start record ignored");
            continue;
        }
        let state = match replay.end.as_deref() {
            Some("done") => JobState::Done,
            Some("aborted") => JobState::Aborted,
            Some("failed") => JobState::Failed,
            _ => JobState::Resumable,
        };
        let leaks = std::fs::read(e.path().join("report.json"))
            .ok()
            .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
            .and_then(|v| {
                v.get("leaks")
                    .and_then(|l| l.as_array())
                    .map(|a| a.len() as u16)
            })
            .unwrap_or(0);
        let mtime = std::fs::metadata(&path).and_then(|m| m.modified()).ok();
        order.push((mtime, id));
        jobs.insert(
            id,
            JobInfo {
                state,
                readings: replay.readings.len() as u32,
                leaks,
            },
        );
    }
    order.sort();
    (jobs, order.into_iter().map(|(_, id)| id).collect())
}

/// Watches the devices: pushes the limits to the PTU whenever its link comes up, latches
/// PTU faults and E-stops into the state machine, and reports lost devices.
async fn monitor(
    inner: std::sync::Weak<Inner>,
    devices: Devices,
    limits: apache_analysis::planning::PtuLimits,
) {
    let wire = Limits {
        min: PanTilt::new(
            deg_to_mdeg(limits.pan_deg[0]),
            deg_to_mdeg(limits.tilt_deg[0]),
        ),
        max: PanTilt::new(
            deg_to_mdeg(limits.pan_deg[1]),
            deg_to_mdeg(limits.tilt_deg[1]),
        ),
        max_vel: deg_to_umdeg(limits.max_vel_deg_s),
        max_acc: deg_to_umdeg(limits.max_acc_deg_s2),
    };
    let mut limits_sent = false;
    let mut tick = tokio::time::interval(Duration::from_millis(50));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut last_ptu_fault = false;
    let started = tokio::time::Instant::now();
    loop {
        tick.tick().await;
        let Some(inner) = inner.upgrade() else { return };
        let ptu_up = devices.ptu.link_state() == LinkState::Up;
        // Devices get a moment to come up before their absence counts as a fault.
        if started.elapsed() > STARTUP_GRACE {
            inner.fault(HeadFault::PtuLost, !ptu_up, "PTU link lost");
            inner.fault(
                HeadFault::RmldLost,
                devices.rmld.link_state() != LinkState::Up,
                "RMLD silent or lost",
            );
            inner.fault(
                HeadFault::LrfLost,
                devices.lrf.link_state() != LinkState::Up,
                "LRF silent or lost",
            );
        }
        if !ptu_up {
            limits_sent = false;
            continue;
        }
        if !limits_sent {
            match devices.ptu.command(PtuCommand::SetLimits(wire)).await {
                Ok(()) => limits_sent = true,
                Err(PtuError::Nack(c)) => {
                    // Busy while moving, OutOfLimits outside the new box: retried later.
                    tracing::debug!(?c, "SetLimits refused; will retry");
                }
                Err(_) => {}
            }
        }
        if let Some((_, s)) = devices.ptu.latest() {
            let estop = s.flags.has(StateFlags::ESTOP);
            let fault = s.flags.has(StateFlags::FAULT);
            if (estop || fault) && !last_ptu_fault {
                inner.fault(
                    HeadFault::PtuFault,
                    true,
                    &format!("PTU fault {:?}", s.fault),
                );
                if let Ok(st) = inner.st.lock() {
                    if let Some(a) = &st.active {
                        a.control.send_if_modified(|c| {
                            let ch = *c == Control::Run;
                            if ch {
                                *c = Control::Pause;
                            }
                            ch
                        });
                    }
                }
                inner.set_state(if estop {
                    HeadState::EStop
                } else {
                    HeadState::Fault
                });
            }
            last_ptu_fault = estop || fault;
        }
    }
}
