//! Planner-side client of the head daemon's planner link.
//!
//! [`PlannerClient`] speaks the [`apache_protocol::planner`] messages in
//! [`apache_protocol::frame`] frames over any byte stream: a serial port
//! (`tokio_serial::SerialStream`), a TCP socket, or an in-memory `tokio::io::DuplexStream`.
//! A background task reads the stream, matches responses to their requests by id and
//! broadcasts the unsolicited [`Event`]s, so many requests may be in flight at once and
//! responses may arrive in any order. Damaged frames (line noise, a daemon restarting
//! mid-frame) are counted and skipped: the framing resynchronises at the next delimiter.
//!
//! With [`PlannerClient::with_signing`] every request is signed with a shared [`Key`] and
//! every frame from the daemon must carry the daemon's valid, newer signature: a refused
//! frame is counted and dropped (and fails the request it claims to answer with
//! [`ClientError::Unauthenticated`]), so a forged daemon cannot answer for the real one.
//!
//! ```no_run
//! # async fn demo() -> Result<(), apache_client::ClientError> {
//! let (ours, _theirs) = tokio::io::duplex(4096);
//! let client = apache_client::PlannerClient::new(ours);
//! let status = client.status().await?;
//! println!("{:?}", status.state);
//! # Ok(()) }
//! ```

pub mod candidates;
pub mod report;
mod signing;
pub mod validate;

pub use candidates::{Candidate, CandidatesFile};
pub use report::Report;
pub use signing::Signing;

use std::collections::HashMap;
use std::sync::atomic::{AtomicU16, AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use apache_protocol::frame::{self, FeedResult, FrameDecoder, MAX_PLANNER_FRAME};
use apache_protocol::planner::{
    ConfirmRequest, Event, HeadPose, HeadState, HeadToPlanner, InspectionRequest, JobState,
    JobSummary, LinkCounters, NackCode, ReportPart, Request, RequestBody, Response, ResponseBody,
    Status, DAEMON_LINK_ID, PLANNER_LINK_VERSION,
};
use apache_protocol::ptu::PanTilt;
pub use apache_protocol::sign::Key;
use apache_protocol::sign::{SignError, Signer, Verifier};
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};
use tokio::sync::{broadcast, oneshot};

/// Default time a request waits for its response.
pub const DEFAULT_TIMEOUT: Duration = Duration::from_secs(5);

/// Events buffered per subscriber before the slowest one starts losing the oldest.
const EVENT_CAPACITY: usize = 65_536;

/// Largest report part accepted from a daemon (guards against a corrupt `total`).
pub const MAX_REPORT_BYTES: usize = 256 * 1024 * 1024;

/// What can go wrong talking to the daemon.
///
/// Transport failures ([`ClientError::Io`], [`ClientError::Closed`],
/// [`ClientError::Timeout`]) are kept apart from refusals the daemon reported
/// ([`ClientError::Nack`]) and from answers that break the protocol.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ClientError {
    /// Writing to the link failed.
    #[error("planner link I/O error: {0}")]
    Io(#[from] std::io::Error),
    /// The link was closed (EOF or read error) before the response arrived.
    #[error("planner link closed")]
    Closed,
    /// No response within the timeout.
    #[error("no response to {request} (id {id}) within {after:?}")]
    Timeout {
        /// Name of the request.
        request: &'static str,
        /// Its id.
        id: u32,
        /// How long we waited.
        after: Duration,
    },
    /// The daemon refused the request.
    #[error("daemon refused the request: {code:?}: {detail}")]
    Nack {
        /// Why.
        code: NackCode,
        /// The daemon's free-text detail.
        detail: String,
    },
    /// The request could not be framed (a bug: every request fits a frame).
    #[error("cannot encode request: {0}")]
    Encode(frame::FrameError),
    /// The daemon answered with the wrong kind of response.
    #[error("unexpected response to {request}: {got}")]
    Unexpected {
        /// Name of the request.
        request: &'static str,
        /// What came back.
        got: String,
    },
    /// The daemon does not list the job.
    #[error("the daemon does not know job {0}")]
    UnknownJob(u32),
    /// A number of the request is not one it can carry (NaN, infinite, negative rate,
    /// beyond the wire unit): refused before anything was sent.
    #[error("invalid {field} {value}: {reason}")]
    Invalid {
        /// The request field (`pan`, `speed`, ...).
        field: &'static str,
        /// The value given.
        value: f64,
        /// Why it was refused.
        reason: String,
    },
    /// The frame answering the request failed verification (a signing client only).
    #[error("the daemon's answer failed verification: {0} (is the daemon using the same key?)")]
    Unauthenticated(SignError),
    /// A key file could not be read or holds no key.
    #[error("key file {file}: {reason}")]
    KeyFile {
        /// The file.
        file: String,
        /// What is wrong with it.
        reason: String,
    },
}

/// Microseconds since the Unix epoch (0 for a clock before 1970).
fn now_us() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| u64::try_from(d.as_micros()).unwrap_or(u64::MAX))
        .unwrap_or(0)
}

/// Link counters, for diagnostics.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkStats {
    /// Frames decoded and dispatched.
    pub frames: u64,
    /// Damaged frames skipped (CRC, COBS, overflow, undecodable payload).
    pub bad_frames: u64,
    /// Responses whose id matched no pending request (late after a timeout, or spurious).
    pub unmatched: u64,
    /// Frames refused by signature verification (unsigned, forged, replayed).
    pub unauthenticated: u64,
}

/// What a pending request receives: its response, or why a frame claiming to be it was
/// refused.
type Delivery = Result<ResponseBody, SignError>;

type Pending = HashMap<u32, oneshot::Sender<Delivery>>;

/// State shared between the client and its reader task.
struct Shared {
    /// Requests waiting for their response; `None` once the link is closed.
    pending: Mutex<Option<Pending>>,
    events: broadcast::Sender<Event>,
    frames: AtomicU64,
    bad_frames: AtomicU64,
    unmatched: AtomicU64,
    unauthenticated: AtomicU64,
}

impl Shared {
    fn lock(&self) -> std::sync::MutexGuard<'_, Option<Pending>> {
        // A poisoned map is still consistent: every operation on it is a single insert/remove.
        self.pending.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn dispatch(&self, msg: HeadToPlanner) {
        self.frames.fetch_add(1, Ordering::Relaxed);
        match msg {
            HeadToPlanner::Response(Response { id, body }) => {
                let tx = self.lock().as_mut().and_then(|p| p.remove(&id));
                match tx {
                    // The caller may have timed out and gone; that is not an error here.
                    Some(tx) => drop(tx.send(Ok(body))),
                    None => {
                        self.unmatched.fetch_add(1, Ordering::Relaxed);
                        tracing::debug!(id, "response matches no pending request");
                    }
                }
            }
            HeadToPlanner::Event(ev) => {
                // No subscriber is fine: events are advisory.
                let _ = self.events.send(ev);
            }
        }
    }

    /// A frame that failed verification: counted; if it reads as the response to a pending
    /// request, that request fails (an attacker can jam a link anyway, but not answer it).
    fn refused(&self, frame: frame::RawFrame<'_>, e: SignError) {
        self.unauthenticated.fetch_add(1, Ordering::Relaxed);
        tracing::warn!(error = %e, "unauthenticated frame from the daemon's side dropped");
        if let Ok((_, HeadToPlanner::Response(Response { id, .. }))) =
            frame::decode::<HeadToPlanner>(frame)
        {
            if let Some(tx) = self.lock().as_mut().and_then(|p| p.remove(&id)) {
                drop(tx.send(Err(e)));
            }
        }
    }

    fn close(&self) {
        // Dropping the senders wakes every waiting caller with `Closed`.
        self.lock().take();
    }
}

/// A client of the head daemon's planner link; see the module docs.
///
/// Cheap to share behind an `Arc`: every method takes `&self`.
pub struct PlannerClient {
    shared: Arc<Shared>,
    writer: tokio::sync::Mutex<Writer>,
    next_id: AtomicU32,
    timeout: Duration,
    reader: tokio::task::JoinHandle<()>,
}

struct Writer {
    io: Box<dyn AsyncWrite + Send + Unpin>,
    seq: u16,
    /// Signs every request (a signing client).
    signer: Option<Signer>,
    /// Whether the leading delimiter (flushing any partial frame at the far end) went out.
    primed: bool,
    buf: Vec<u8>,
}

impl std::fmt::Debug for PlannerClient {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PlannerClient")
            .field("timeout", &self.timeout)
            .field("stats", &self.stats())
            .finish_non_exhaustive()
    }
}

impl Drop for PlannerClient {
    fn drop(&mut self) {
        self.reader.abort();
    }
}

/// Sequence numbers are informational on the planner link; a shared counter keeps them unique.
static SEQ_SEED: AtomicU16 = AtomicU16::new(0);

impl PlannerClient {
    /// A client over `stream` with the [`DEFAULT_TIMEOUT`]; spawns the reader task, so it
    /// must be called inside a tokio runtime.
    pub fn new<S>(stream: S) -> Self
    where
        S: AsyncRead + AsyncWrite + Send + 'static,
    {
        Self::with_timeout(stream, DEFAULT_TIMEOUT)
    }

    /// A client over `stream` whose requests time out after `timeout`.
    pub fn with_timeout<S>(stream: S, timeout: Duration) -> Self
    where
        S: AsyncRead + AsyncWrite + Send + 'static,
    {
        Self::build(stream, timeout, None)
    }

    /// A client that signs its requests and accepts only frames the daemon signed (with
    /// the same key, its own link id, counters newer than the last and than our start minus
    /// the clock tolerance).
    pub fn with_signing<S>(stream: S, timeout: Duration, signing: Signing) -> Self
    where
        S: AsyncRead + AsyncWrite + Send + 'static,
    {
        Self::build(stream, timeout, Some(signing))
    }

    fn build<S>(stream: S, timeout: Duration, signing: Option<Signing>) -> Self
    where
        S: AsyncRead + AsyncWrite + Send + 'static,
    {
        let now = now_us();
        let (signer, verifier) = match signing {
            None => (None, None),
            Some(s) => {
                let tol = u64::try_from(s.clock_tolerance.as_micros()).unwrap_or(u64::MAX);
                let v =
                    Verifier::new(s.key.clone(), now.saturating_sub(tol)).only_from(DAEMON_LINK_ID);
                (Some(Signer::new(s.key, s.link_id, now)), Some(v))
            }
        };
        let (read, write) = tokio::io::split(stream);
        let (events, _) = broadcast::channel(EVENT_CAPACITY);
        let shared = Arc::new(Shared {
            pending: Mutex::new(Some(HashMap::new())),
            events,
            frames: AtomicU64::new(0),
            bad_frames: AtomicU64::new(0),
            unmatched: AtomicU64::new(0),
            unauthenticated: AtomicU64::new(0),
        });
        let reader = tokio::spawn(read_loop(read, shared.clone(), verifier));
        PlannerClient {
            shared,
            writer: tokio::sync::Mutex::new(Writer {
                io: Box::new(write),
                seq: SEQ_SEED.fetch_add(0x1000, Ordering::Relaxed),
                signer,
                primed: false,
                buf: vec![0; MAX_PLANNER_FRAME + 1],
            }),
            next_id: AtomicU32::new(1),
            timeout,
            reader,
        }
    }

    /// The request timeout.
    pub fn timeout(&self) -> Duration {
        self.timeout
    }

    /// A receiver of every event that arrives from now on.
    pub fn subscribe(&self) -> broadcast::Receiver<Event> {
        self.shared.events.subscribe()
    }

    /// Whether the link is still open (the reader has seen neither EOF nor an error).
    pub fn is_open(&self) -> bool {
        self.shared.lock().is_some()
    }

    /// Link counters so far.
    pub fn stats(&self) -> LinkStats {
        LinkStats {
            frames: self.shared.frames.load(Ordering::Relaxed),
            bad_frames: self.shared.bad_frames.load(Ordering::Relaxed),
            unmatched: self.shared.unmatched.load(Ordering::Relaxed),
            unauthenticated: self.shared.unauthenticated.load(Ordering::Relaxed),
        }
    }

    /// Sends `body` and waits for its response; a Nack becomes [`ClientError::Nack`].
    pub async fn call(&self, body: RequestBody) -> Result<ResponseBody, ClientError> {
        self.call_with_timeout(body, self.timeout).await
    }

    /// [`PlannerClient::call`] with an explicit timeout.
    pub async fn call_with_timeout(
        &self,
        body: RequestBody,
        timeout: Duration,
    ) -> Result<ResponseBody, ClientError> {
        let request = request_name(&body);
        let id = self.next_id.fetch_add(1, Ordering::Relaxed);
        let (tx, rx) = oneshot::channel();
        match self.shared.lock().as_mut() {
            Some(p) => p.insert(id, tx),
            None => return Err(ClientError::Closed),
        };
        if let Err(e) = self.send(&Request { id, body }).await {
            self.forget(id);
            return Err(e);
        }
        let body = match tokio::time::timeout(timeout, rx).await {
            Ok(Ok(Ok(body))) => body,
            Ok(Ok(Err(e))) => return Err(ClientError::Unauthenticated(e)),
            Ok(Err(_)) => return Err(ClientError::Closed),
            Err(_) => {
                self.forget(id);
                return Err(ClientError::Timeout {
                    request,
                    id,
                    after: timeout,
                });
            }
        };
        match body {
            ResponseBody::Nack { code, detail } => Err(ClientError::Nack {
                code,
                detail: detail.as_str().to_owned(),
            }),
            other => Ok(other),
        }
    }

    fn forget(&self, id: u32) {
        if let Some(p) = self.shared.lock().as_mut() {
            p.remove(&id);
        }
    }

    async fn send(&self, req: &Request) -> Result<(), ClientError> {
        let mut w = self.writer.lock().await;
        let w = &mut *w;
        w.seq = w.seq.wrapping_add(1);
        // Byte 0 is a delimiter on the first write: it flushes whatever partial frame the
        // daemon's decoder holds from an earlier client or from line noise.
        let start = usize::from(!w.primed);
        w.buf[0] = 0;
        let n = match &mut w.signer {
            None => frame::encode(w.seq, req, &mut w.buf[1..]),
            Some(s) => {
                // Counters tied to the clock keep concurrent clients of one link id ordered.
                s.advance_to(now_us());
                frame::encode_signed(w.seq, req, s, &mut w.buf[1..])
            }
        }
        .map_err(ClientError::Encode)?;
        w.io.write_all(&w.buf[1 - start..1 + n]).await?;
        w.io.flush().await?;
        w.primed = true;
        Ok(())
    }

    /// Exchanges versions; returns the daemon's answer (version, PTU version, capabilities).
    pub async fn hello(&self, client: &str) -> Result<(u16, u8, u32), ClientError> {
        let body = RequestBody::Hello {
            version: PLANNER_LINK_VERSION,
            client: apache_protocol::planner::truncated(client),
        };
        match self.call(body).await? {
            ResponseBody::Hello {
                version,
                ptu_version,
                capabilities,
            } => Ok((version, ptu_version, capabilities)),
            other => Err(unexpected("Hello", &other)),
        }
    }

    /// Liveness check; returns once the daemon echoed the nonce.
    pub async fn ping(&self, nonce: u32) -> Result<(), ClientError> {
        match self.call(RequestBody::Ping { nonce }).await? {
            ResponseBody::Pong { nonce: n } if n == nonce => Ok(()),
            other => Err(unexpected("Ping", &other)),
        }
    }

    /// The daemon's state, pose, faults and job.
    pub async fn status(&self) -> Result<Status, ClientError> {
        match self.call(RequestBody::GetStatus).await? {
            ResponseBody::Status(s) => Ok(s),
            other => Err(unexpected("GetStatus", &other)),
        }
    }

    /// The daemon's planner link counters (signatures accepted and refused, damaged frames).
    pub async fn link_stats(&self) -> Result<LinkCounters, ClientError> {
        match self.call(RequestBody::GetLinkStats).await? {
            ResponseBody::LinkStats(c) => Ok(c),
            other => Err(unexpected("GetLinkStats", &other)),
        }
    }

    /// The daemon's counters of the frames from the PTU (the firmware's signatures accepted
    /// and refused, damaged frames).
    pub async fn ptu_link_stats(&self) -> Result<LinkCounters, ClientError> {
        match self.call(RequestBody::GetPtuLinkStats).await? {
            ResponseBody::PtuLinkStats(c) => Ok(c),
            other => Err(unexpected("GetPtuLinkStats", &other)),
        }
    }

    /// Homes the PTU (returns when the daemon accepted the command).
    pub async fn home(&self) -> Result<(), ClientError> {
        self.expect_ok(RequestBody::Home, "Home").await
    }

    /// Points the head at (`pan_deg`, `tilt_deg`); `speed_deg_s` 0 means full speed.
    /// NaN, infinite or out-of-range angles and negative speeds are refused
    /// ([`ClientError::Invalid`]) before anything is sent.
    pub async fn goto(
        &self,
        pan_deg: f64,
        tilt_deg: f64,
        speed_deg_s: f64,
    ) -> Result<(), ClientError> {
        let body = RequestBody::GoTo {
            target: pan_tilt(pan_deg, tilt_deg)?,
            speed: validate::rate("speed", speed_deg_s)?,
        };
        self.expect_ok(body, "GoTo").await
    }

    /// Controlled stop of all motion (pauses a running job).
    pub async fn stop(&self) -> Result<(), ClientError> {
        self.expect_ok(RequestBody::Stop, "Stop").await
    }

    /// Emergency stop: motion stops now and the head latches `EStop`.
    pub async fn estop(&self) -> Result<(), ClientError> {
        self.expect_ok(RequestBody::EStop, "EStop").await
    }

    /// Leaves `EStop`.
    pub async fn clear_estop(&self) -> Result<(), ClientError> {
        self.expect_ok(RequestBody::ClearEStop, "ClearEStop").await
    }

    /// Starts an inspection job; returns its id.
    pub async fn inspect(&self, req: InspectionRequest) -> Result<u32, ClientError> {
        self.expect_job(RequestBody::StartInspection(req), "StartInspection")
            .await
    }

    /// Starts an inspection job with the head standing at `head` (an inspection point the
    /// robot moved it to) instead of the daemon's configured `[head]`; returns its id.
    /// `None` sends the plain `StartInspection`, which every daemon understands.
    pub async fn inspect_at(
        &self,
        req: InspectionRequest,
        head: Option<HeadPose>,
    ) -> Result<u32, ClientError> {
        match head {
            None => self.inspect(req).await,
            Some(head) => {
                let body = RequestBody::StartInspectionAt { request: req, head };
                self.expect_job(body, "StartInspectionAt").await
            }
        }
    }

    /// Starts a confirming gas scan around a suspected leak; returns the job id.
    pub async fn confirm(&self, req: ConfirmRequest) -> Result<u32, ClientError> {
        self.expect_job(RequestBody::StartConfirm(req), "StartConfirm")
            .await
    }

    /// Starts a confirming gas scan with the head standing at `head` (the inspection point
    /// the robot moved it to) instead of the daemon's configured `[head]`; returns the job id.
    /// `None` sends the plain `StartConfirm`, which every daemon understands.
    pub async fn confirm_at(
        &self,
        req: ConfirmRequest,
        head: Option<HeadPose>,
    ) -> Result<u32, ClientError> {
        match head {
            None => self.confirm(req).await,
            Some(head) => {
                let body = RequestBody::StartConfirmAt { request: req, head };
                self.expect_job(body, "StartConfirmAt").await
            }
        }
    }

    /// Aborts a job.
    pub async fn abort(&self, job_id: u32) -> Result<(), ClientError> {
        self.expect_ok(RequestBody::Abort { job_id }, "Abort").await
    }

    /// Resumes a paused or interrupted job.
    pub async fn resume(&self, job_id: u32) -> Result<(), ClientError> {
        match self.call(RequestBody::Resume { job_id }).await? {
            // A daemon may answer `JobStarted` for a resumed job, too.
            ResponseBody::Ok | ResponseBody::JobStarted { .. } => Ok(()),
            other => Err(unexpected("Resume", &other)),
        }
    }

    /// Every job the daemon knows, newest first (all pages).
    pub async fn list_jobs(&self) -> Result<Vec<JobSummary>, ClientError> {
        let mut all = Vec::new();
        loop {
            let start = u32::try_from(all.len()).unwrap_or(u32::MAX);
            let (jobs, more) = self.list_jobs_page(start).await?;
            let got = jobs.len();
            all.extend(jobs);
            // An empty page with `more` set would loop forever; treat it as the end.
            if !more || got == 0 {
                return Ok(all);
            }
        }
    }

    /// One page of `ListJobs` starting at the `start`-th newest job, and whether more follow.
    pub async fn list_jobs_page(&self, start: u32) -> Result<(Vec<JobSummary>, bool), ClientError> {
        match self.call(RequestBody::ListJobs { start }).await? {
            ResponseBody::Jobs { jobs, more } => Ok((jobs.into_iter().collect(), more)),
            other => Err(unexpected("ListJobs", &other)),
        }
    }

    /// The summary of one job, searching the pages of `ListJobs`.
    pub async fn job(&self, job_id: u32) -> Result<Option<JobSummary>, ClientError> {
        let mut start = 0u32;
        loop {
            let (jobs, more) = self.list_jobs_page(start).await?;
            if let Some(j) = jobs.iter().find(|j| j.job_id == job_id) {
                return Ok(Some(*j));
            }
            if !more || jobs.is_empty() {
                return Ok(None);
            }
            start = start.saturating_add(u32::try_from(jobs.len()).unwrap_or(u32::MAX));
        }
    }

    /// Fetches a whole report part by chunked `GetReport` requests until `total` bytes.
    pub async fn fetch_report(
        &self,
        job_id: u32,
        part: ReportPart,
    ) -> Result<Vec<u8>, ClientError> {
        let mut out: Vec<u8> = Vec::new();
        loop {
            let offset = u32::try_from(out.len()).unwrap_or(u32::MAX);
            let body = RequestBody::GetReport {
                job_id,
                part,
                offset,
            };
            let got = self.call(body).await?;
            let ResponseBody::ReportChunk {
                job_id: j,
                part: p,
                offset: o,
                total,
                data,
            } = &got
            else {
                return Err(unexpected("GetReport", &got));
            };
            let total = *total as usize;
            if *j != job_id || *p != part || *o != offset || total > MAX_REPORT_BYTES {
                return Err(unexpected("GetReport", &got));
            }
            if out.len() + data.len() > total || (data.is_empty() && out.len() < total) {
                return Err(unexpected("GetReport", &got));
            }
            out.extend_from_slice(data);
            if out.len() == total {
                return Ok(out);
            }
        }
    }

    /// Waits until `job_id` is `Done`, `Aborted` or `Failed` and returns its summary.
    ///
    /// Watches the events (a `StateChanged` to `Idle` triggers an immediate check) and polls
    /// `ListJobs` every `poll` as a fallback, since events may be lost on a noisy link. A
    /// `Resumable` job is waited for too (the daemon resumes it after a device comes back);
    /// wrap the call in a timeout to bound the wait.
    pub async fn wait_job_done(
        &self,
        job_id: u32,
        poll: Duration,
    ) -> Result<JobSummary, ClientError> {
        let mut events = self.subscribe();
        let mut tick = tokio::time::interval(poll.max(Duration::from_millis(1)));
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let mut missing = 0u32;
        loop {
            tokio::select! {
                _ = tick.tick() => {}
                ev = events.recv() => match ev {
                    Ok(Event::StateChanged { to: HeadState::Idle | HeadState::Fault, .. }) => {}
                    Ok(_) | Err(broadcast::error::RecvError::Lagged(_)) => continue,
                    Err(broadcast::error::RecvError::Closed) => return Err(ClientError::Closed),
                },
            }
            match self.job(job_id).await? {
                Some(j) if is_terminal(j.state) => return Ok(j),
                Some(_) => missing = 0,
                // A job is listed as soon as it starts; allow a few polls for slow daemons.
                None => {
                    missing += 1;
                    if missing >= 3 {
                        return Err(ClientError::UnknownJob(job_id));
                    }
                }
            }
        }
    }

    async fn expect_ok(&self, body: RequestBody, request: &'static str) -> Result<(), ClientError> {
        match self.call(body).await? {
            ResponseBody::Ok => Ok(()),
            other => Err(unexpected(request, &other)),
        }
    }

    async fn expect_job(
        &self,
        body: RequestBody,
        request: &'static str,
    ) -> Result<u32, ClientError> {
        match self.call(body).await? {
            ResponseBody::JobStarted { job_id } => Ok(job_id),
            other => Err(unexpected(request, &other)),
        }
    }
}

/// Whether a job in this state will not change any more.
pub fn is_terminal(state: JobState) -> bool {
    matches!(
        state,
        JobState::Done | JobState::Aborted | JobState::Failed | JobState::Incomplete
    )
}

/// A wire pose from degrees (see [`validate::pose`]).
pub fn pan_tilt(pan_deg: f64, tilt_deg: f64) -> Result<PanTilt, ClientError> {
    validate::pose(pan_deg, tilt_deg)
}

fn unexpected(request: &'static str, got: &ResponseBody) -> ClientError {
    ClientError::Unexpected {
        request,
        got: format!("{got:?}"),
    }
}

/// The request's variant name, for error messages.
fn request_name(body: &RequestBody) -> &'static str {
    match body {
        RequestBody::Hello { .. } => "Hello",
        RequestBody::Ping { .. } => "Ping",
        RequestBody::GetStatus => "GetStatus",
        RequestBody::Home => "Home",
        RequestBody::GoTo { .. } => "GoTo",
        RequestBody::Stop => "Stop",
        RequestBody::EStop => "EStop",
        RequestBody::ClearEStop => "ClearEStop",
        RequestBody::StartInspection(_) => "StartInspection",
        RequestBody::StartConfirm(_) => "StartConfirm",
        RequestBody::Abort { .. } => "Abort",
        RequestBody::Resume { .. } => "Resume",
        RequestBody::GetReport { .. } => "GetReport",
        RequestBody::ListJobs { .. } => "ListJobs",
        RequestBody::GetLinkStats => "GetLinkStats",
        RequestBody::GetPtuLinkStats => "GetPtuLinkStats",
        RequestBody::StartInspectionAt { .. } => "StartInspectionAt",
        RequestBody::StartConfirmAt { .. } => "StartConfirmAt",
    }
}

async fn read_loop<R: AsyncRead + Unpin>(
    mut io: R,
    shared: Arc<Shared>,
    mut verifier: Option<Verifier<1>>,
) {
    let mut dec = FrameDecoder::<MAX_PLANNER_FRAME>::new();
    let mut buf = vec![0u8; 4096];
    loop {
        let n = match io.read(&mut buf).await {
            Ok(0) => break,
            Ok(n) => n,
            Err(e) => {
                tracing::debug!(error = %e, "planner link read failed");
                break;
            }
        };
        let mut rest = &buf[..n];
        loop {
            match dec.feed(rest) {
                FeedResult::Consumed => break,
                FeedResult::Frame { frame, remaining } => {
                    let verdict = verifier.as_mut().map_or(Ok(()), |v| frame.verify(v));
                    match verdict {
                        Err(e) => shared.refused(frame, e),
                        Ok(()) => match frame::decode::<HeadToPlanner>(frame) {
                            Ok((_, msg)) => shared.dispatch(msg),
                            Err(e) => bad_frame(&shared, e),
                        },
                    }
                    rest = remaining;
                }
                FeedResult::Error { error, remaining } => {
                    bad_frame(&shared, error);
                    rest = remaining;
                }
            }
        }
    }
    shared.close();
}

fn bad_frame(shared: &Shared, e: frame::FrameError) {
    shared.bad_frames.fetch_add(1, Ordering::Relaxed);
    tracing::debug!(error = %e, "damaged frame on the planner link skipped");
}

#[cfg(test)]
mod tests;
