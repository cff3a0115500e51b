//! PTU driver: commands with sequence numbers, Ack/Nack matching, timeouts and retries,
//! heartbeats, and time-stamped telemetry.
//!
//! The driver task owns a [`PtuTransport`] opened by a [`PtuOpener`] (COBS frames over any
//! byte stream, or CAN frames); [`Ptu`] is the cheap, cloneable handle the daemon uses.
//! Firmware Nacks come back as [`PtuError::Nack`], kept apart from link failures
//! ([`PtuError::Timeout`], [`PtuError::Disconnected`]).
//!
//! Each driver picks a random controller session id when it starts and sends it in every
//! heartbeat: the firmware's watchdog is fed only by the session that opened it, so a
//! restarted daemon takes over once the old session's watchdog has tripped (its heartbeats
//! are refused with `NoSession` until then).
//!
//! With a key ([`PtuConfig::key_file`], the daemon's `ptu_link.key_file`) every frame to the
//! firmware is signed as [`PTU_HOST_LINK_ID`], its counter the wall clock in microseconds
//! (so a restarted daemon's counters continue above its predecessor's), and a firmware
//! provisioned with the same key runs nothing else. Refusals (`Nack(Unauthenticated)`:
//! a key mismatch, or frames a forger sent) are counted and logged at WARN.
//!
//! The other direction too: with a key, every frame from the firmware (Acks, Nacks and
//! telemetry) must be signed as [`PTU_FIRMWARE_LINK_ID`] with a counter above the last one
//! accepted ([`ReplyCheck`], kept across reconnects). An unsigned, forged or replayed frame
//! is counted, logged at WARN and dropped before it is decoded: it answers no command and
//! never changes the pose or the E-stop state the daemon sees. A line that carries only such
//! frames is a silent PTU (link loss: the job pauses).

use std::collections::HashMap;
use std::future::Future;
use std::io;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use apache_protocol::frame::{self, FrameDecoder, FrameError, RawFrame, MAX_PTU_FRAME};
use apache_protocol::planner::LinkCounters;
use apache_protocol::ptu::{
    NackCode, PtuCommand, PtuReply, PtuState, PTU_FIRMWARE_LINK_ID, PTU_HOST_LINK_ID,
};
use apache_protocol::sign::{Key, SignError, Signer, Verifier};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::sync::{mpsc, oneshot, watch};
use tokio::time::{Instant, MissedTickBehavior};
use tracing::Instrument;

use super::telemetry::TelemetryRing;
use super::{Backoff, BoxStream, Connector, LinkState};

/// Errors of a PTU command.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PtuError {
    /// The firmware refused the command.
    #[error("PTU refused the command: {0:?}")]
    Nack(NackCode),
    /// No Ack or Nack arrived in time (after the retries of an idempotent command).
    #[error("PTU did not answer in time")]
    Timeout,
    /// The link is down (port lost, reopening).
    #[error("PTU link is down")]
    Disconnected,
    /// The driver task has ended.
    #[error("PTU driver stopped")]
    DriverGone,
}

/// Transport-level failure of a PTU link.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// I/O error on the port.
    #[error("I/O: {0}")]
    Io(#[from] io::Error),
    /// The port was closed by the other side.
    #[error("port closed")]
    Closed,
    /// A message could not be encoded.
    #[error("encode: {0}")]
    Encode(frame::FrameError),
}

/// Carries PTU commands out and replies in; one implementation per physical link.
///
/// `recv` must be cancel-safe (it is raced against commands and timers).
pub trait PtuTransport: Send + 'static {
    /// Sends `cmd` with sequence number `seq`.
    fn send(
        &mut self,
        seq: u16,
        cmd: &PtuCommand,
    ) -> impl Future<Output = Result<(), LinkError>> + Send;
    /// Receives the next well-formed reply (damaged frames are skipped and counted).
    fn recv(&mut self) -> impl Future<Output = Result<PtuReply, LinkError>> + Send;
}

/// Opens a [`PtuTransport`]; called again after the link is lost.
pub trait PtuOpener: Send + Sync + 'static {
    /// The transport it opens.
    type Transport: PtuTransport;
    /// Opens the link once (the driver retries with backoff).
    fn open(&self) -> impl Future<Output = io::Result<Self::Transport>> + Send;
    /// A name for logs.
    fn describe(&self) -> String;
}

/// The daemon's check of the frames that come from the PTU, and its counts of what it
/// refused; one per PTU link, shared by every transport the link reopens (so a frame
/// captured before a reconnect is still a replay after it).
#[derive(Debug)]
pub struct ReplyCheck {
    /// With a key: the verifier of the firmware's signatures (firmware link id only).
    verifier: Option<Mutex<Verifier<1>>>,
    /// Frames that failed their CRC.
    bad_crc: AtomicU32,
    /// Other damaged or undecodable frames.
    bad_frames: AtomicU32,
}

impl ReplyCheck {
    /// With a `key`, frames count only when signed by the firmware with that key; without
    /// one every intact frame counts.
    ///
    /// The floor is 0: the firmware's counters come from its own store, not a clock the
    /// daemon shares, so a restarted daemon accepts the first signed frame it sees and
    /// only newer ones after it.
    pub fn new(key: Option<Key>) -> Self {
        Self {
            verifier: key.map(|k| Mutex::new(Verifier::new(k, 0).only_from(PTU_FIRMWARE_LINK_ID))),
            bad_crc: AtomicU32::new(0),
            bad_frames: AtomicU32::new(0),
        }
    }

    /// Whether `raw` may be decoded: always without a key, else only if its signature is
    /// the firmware's and newer than the last one accepted. A refusal is counted and
    /// logged at WARN (the first and then every hundredth: a forger may send many).
    pub fn accept(&self, raw: &RawFrame<'_>) -> bool {
        let Some(v) = &self.verifier else {
            return true;
        };
        let mut v = v.lock().unwrap_or_else(|e| e.into_inner());
        match raw.verify(&mut *v) {
            Ok(()) => true,
            Err(e) => {
                let refused = v.stats().refused();
                if refused % 100 == 1 {
                    tracing::warn!(
                        error = %e,
                        refused,
                        "refused a frame from the PTU link: {} (someone else writes the                          daemon's side of the line, or the firmware's key differs)",
                        why(&e)
                    );
                }
                false
            }
        }
    }

    /// Counts a frame that did not survive the line.
    fn damaged(&self, e: &FrameError) {
        let c = if *e == FrameError::BadCrc {
            &self.bad_crc
        } else {
            &self.bad_frames
        };
        c.fetch_add(1, Ordering::Relaxed);
    }

    /// What was accepted and refused so far.
    pub fn counters(&self) -> LinkCounters {
        let mut c = LinkCounters {
            signed: self.verifier.is_some(),
            bad_crc: self.bad_crc.load(Ordering::Relaxed),
            bad_frames: self.bad_frames.load(Ordering::Relaxed),
            ..LinkCounters::default()
        };
        if let Some(v) = &self.verifier {
            let st = v.lock().unwrap_or_else(|e| e.into_inner()).stats();
            c.accepted = st.accepted;
            c.unsigned = st.unsigned;
            c.bad_tag = st.bad_tag;
            c.replayed = st.stale;
            c.refused_other = st.too_many_links.saturating_add(st.wrong_link);
        }
        c
    }
}

/// A few words on a refusal, for the log.
fn why(e: &SignError) -> &'static str {
    match e {
        SignError::Unsigned => "unsigned",
        SignError::BadTag => "forged or damaged",
        SignError::Stale { .. } => "replayed",
        SignError::WrongLink(_) => "not signed as the firmware (a reflected frame?)",
        _ => "refused",
    }
}

/// The PTU protocol in COBS frames over a byte stream (serial, pty, in-memory duplex).
pub struct FramedTransport {
    stream: BoxStream,
    /// Signs every outgoing frame (a key is configured).
    signer: Option<Signer>,
    /// Checks every incoming frame (the firmware's signature, with a key).
    check: Arc<ReplyCheck>,
    decoder: Box<FrameDecoder<MAX_PTU_FRAME>>,
    pending: std::collections::VecDeque<PtuReply>,
    buf: Box<[u8; 512]>,
}

impl FramedTransport {
    /// Wraps an open stream; frames go out unsigned and any intact reply is taken.
    pub fn new(stream: BoxStream) -> Self {
        Self::signed(stream, None)
    }

    /// Wraps an open stream; with a `key`, every frame goes out signed as
    /// [`PTU_HOST_LINK_ID`] with a counter from the wall clock, and only frames the
    /// firmware signed with it come in.
    pub fn signed(stream: BoxStream, key: Option<Key>) -> Self {
        let check = Arc::new(ReplyCheck::new(key.clone()));
        Self::checked(stream, key, check)
    }

    /// As [`FramedTransport::signed`], checking incoming frames with `check` (the link's
    /// one, shared across reopens).
    pub fn checked(stream: BoxStream, key: Option<Key>, check: Arc<ReplyCheck>) -> Self {
        Self {
            stream,
            signer: key.map(|k| Signer::new(k, PTU_HOST_LINK_ID, now_us())),
            check,
            decoder: Box::new(FrameDecoder::new()),
            pending: Default::default(),
            buf: Box::new([0; 512]),
        }
    }
}

impl PtuTransport for FramedTransport {
    async fn send(&mut self, seq: u16, cmd: &PtuCommand) -> Result<(), LinkError> {
        let mut out = [0u8; MAX_PTU_FRAME];
        let n = match &mut self.signer {
            Some(s) => {
                // Tied to the clock: above every counter an earlier run of the daemon used.
                s.advance_to(now_us());
                frame::encode_signed(seq, cmd, s, &mut out)
            }
            None => frame::encode(seq, cmd, &mut out),
        }
        .map_err(LinkError::Encode)?;
        self.stream.write_all(&out[..n]).await?;
        self.stream.flush().await?;
        Ok(())
    }

    async fn recv(&mut self) -> Result<PtuReply, LinkError> {
        loop {
            if let Some(r) = self.pending.pop_front() {
                return Ok(r);
            }
            // Cancel-safe: bytes are decoded synchronously right after `read` returns.
            let n = self.stream.read(&mut self.buf[..]).await?;
            if n == 0 {
                return Err(LinkError::Closed);
            }
            for &b in &self.buf[..n] {
                match self.decoder.push(b) {
                    None => {}
                    // The signature first: a refused frame's payload is never looked at.
                    Some(Ok(raw)) if !self.check.accept(&raw) => {}
                    Some(Ok(raw)) => match frame::decode::<PtuReply>(raw) {
                        Ok((_, reply)) => self.pending.push_back(reply),
                        Err(e) => self.check.damaged(&e),
                    },
                    Some(Err(e)) => self.check.damaged(&e),
                }
            }
        }
    }
}

/// Microseconds since the Unix epoch (the signing counter's clock).
fn now_us() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| u64::try_from(d.as_micros()).unwrap_or(u64::MAX))
        .unwrap_or(0)
}

/// Opens a [`FramedTransport`] through a [`Connector`], signing with the key if one is
/// given and checking what comes back with the link's [`ReplyCheck`].
pub struct FramedOpener(pub Arc<dyn Connector>, pub Option<Key>, pub Arc<ReplyCheck>);

impl PtuOpener for FramedOpener {
    type Transport = FramedTransport;

    async fn open(&self) -> io::Result<FramedTransport> {
        // One attempt: the driver's own loop retries with backoff.
        Ok(FramedTransport::checked(
            self.0.open().await?,
            self.1.clone(),
            self.2.clone(),
        ))
    }

    fn describe(&self) -> String {
        self.0.describe()
    }
}

/// PTU driver settings.
#[derive(Debug, Clone)]
pub struct PtuConfig {
    /// Heartbeat period (the firmware watchdog is 250 ms).
    pub heartbeat: Duration,
    /// Time to wait for an Ack/Nack.
    pub command_timeout: Duration,
    /// Retries of idempotent commands after a timeout.
    pub retries: u32,
    /// Telemetry rate asked of the firmware, Hz.
    pub telemetry_hz: u16,
    /// Telemetry silence after which the link counts as lost.
    pub silence: Duration,
    /// Samples kept in the telemetry ring.
    pub ring_capacity: usize,
    /// The PTU link's key file (64 hex digits; `ptu_link.key_file`): frames go out signed.
    /// A file that cannot be read keeps the link closed (every command fails
    /// `Disconnected`) rather than fall back to unsigned frames.
    pub key_file: Option<PathBuf>,
}

impl Default for PtuConfig {
    fn default() -> Self {
        Self {
            heartbeat: Duration::from_millis(50),
            command_timeout: Duration::from_millis(200),
            retries: 3,
            telemetry_hz: 100,
            silence: Duration::from_millis(500),
            ring_capacity: 8192,
            key_file: None,
        }
    }
}

/// Whether resending `cmd` after a lost Ack is harmless.
pub fn is_idempotent(cmd: &PtuCommand) -> bool {
    // A resent Sweep or Home would restart the motion from its beginning, a resent
    // QueueSweep would fly its line twice.
    !matches!(
        cmd,
        PtuCommand::Sweep { .. } | PtuCommand::QueueSweep { .. } | PtuCommand::Home
    )
}

struct CmdRequest {
    cmd: PtuCommand,
    reply: oneshot::Sender<Result<(), PtuError>>,
}

struct Pending {
    cmd: PtuCommand,
    reply: oneshot::Sender<Result<(), PtuError>>,
    deadline: Instant,
    tries_left: u32,
    /// Sent again once after a `NoSession` refusal (the watchdog tripped on a link loss).
    session_retried: bool,
}

struct Shared {
    ring: Mutex<TelemetryRing>,
    /// When the newest telemetry sample arrived (its stamp is when it was taken).
    arrived: Mutex<Option<Instant>>,
    /// Frames the firmware refused as unauthenticated.
    unauthenticated: AtomicU32,
}

/// A random controller session id (std's per-process random hash keys, no extra crate).
fn random_session() -> u32 {
    use std::hash::{BuildHasher, Hasher};
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u128(
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or_default(),
    );
    h.finish() as u32
}

/// Handle of the PTU driver (cloneable; the driver stops when every handle is dropped).
#[derive(Clone)]
pub struct Ptu {
    session: u32,
    tx: mpsc::Sender<CmdRequest>,
    shared: Arc<Shared>,
    state: watch::Receiver<Option<(Instant, PtuState)>>,
    link: watch::Receiver<LinkState>,
    /// The check of incoming frames (framed links only).
    replies: Option<Arc<ReplyCheck>>,
}

impl Ptu {
    /// Starts a driver speaking COBS frames over the connector's streams, signed with the
    /// key of [`PtuConfig::key_file`] if one is set (without one it warns that the link is
    /// unauthenticated).
    pub fn spawn_framed(connector: Arc<dyn Connector>, cfg: PtuConfig) -> Self {
        let key = match &cfg.key_file {
            None => {
                tracing::warn!(
                    "the PTU link is unauthenticated: anyone who can write its port commands \
                     motion (set ptu_link.key_file and provision the key into the firmware)"
                );
                None
            }
            Some(path) => match crate::link::read_key(path) {
                Ok(k) => {
                    tracing::info!(key_file = %path.display(), "PTU link frames are signed");
                    Some(k)
                }
                Err(e) => {
                    tracing::error!(error = %e, "PTU link key unusable; the PTU link stays closed");
                    return Self::spawn(KeyMissing(path.display().to_string()), cfg);
                }
            },
        };
        let check = Arc::new(ReplyCheck::new(key.clone()));
        let mut ptu = Self::spawn(FramedOpener(connector, key, check.clone()), cfg);
        ptu.replies = Some(check);
        ptu
    }

    /// Starts a driver over a CAN bus.
    pub fn spawn_can<B: super::can::CanOpener>(bus: B, cfg: PtuConfig) -> Self {
        Self::spawn(super::can::CanPtuOpener(bus), cfg)
    }

    /// Starts a driver over any transport.
    pub fn spawn<O: PtuOpener>(opener: O, cfg: PtuConfig) -> Self {
        let (tx, rx) = mpsc::channel(32);
        let (state_tx, state) = watch::channel(None);
        let (link_tx, link) = watch::channel(LinkState::Connecting);
        let shared = Arc::new(Shared {
            ring: Mutex::new(TelemetryRing::new(cfg.ring_capacity)),
            arrived: Mutex::new(None),
            unauthenticated: AtomicU32::new(0),
        });
        let session = random_session();
        let span = tracing::info_span!("ptu", port = %opener.describe(), session);
        let links = (state_tx, link_tx);
        tokio::spawn(driver(opener, cfg, session, rx, shared.clone(), links).instrument(span));
        Self {
            session,
            tx,
            shared,
            state,
            link,
            replies: None,
        }
    }

    /// Sends a command and waits for its Ack (retrying idempotent ones on timeout).
    pub async fn command(&self, cmd: PtuCommand) -> Result<(), PtuError> {
        let (reply, rx) = oneshot::channel();
        self.tx
            .send(CmdRequest { cmd, reply })
            .await
            .map_err(|_| PtuError::DriverGone)?;
        rx.await.unwrap_or(Err(PtuError::DriverGone))
    }

    /// Frames the firmware refused as unauthenticated (`Nack(Unauthenticated)`): a key
    /// mismatch between daemon and firmware, or a forger's frames answered on the line.
    pub fn unauthenticated_nacks(&self) -> u32 {
        self.shared.unauthenticated.load(Ordering::Relaxed)
    }

    /// What the daemon accepted and refused of the frames from the PTU (`GetPtuLinkStats`);
    /// the default (nothing counted, unsigned) for a link without framing (CAN).
    pub fn link_counters(&self) -> LinkCounters {
        self.replies
            .as_ref()
            .map_or_else(LinkCounters::default, |c| c.counters())
    }

    /// The controller session id this driver's heartbeats carry.
    pub fn session(&self) -> u32 {
        self.session
    }

    /// The newest telemetry sample and the instant it was taken (host clock).
    pub fn latest(&self) -> Option<(Instant, PtuState)> {
        *self.state.borrow()
    }

    /// When the newest telemetry sample arrived (host clock): the link's liveness, where
    /// [`Ptu::latest`]'s stamp is the sample's own time.
    pub fn telemetry_arrived(&self) -> Option<Instant> {
        self.shared.arrived.lock().ok().and_then(|a| *a)
    }

    /// The pose `[pan, tilt]` (degrees) at host time `t`, interpolated from telemetry.
    pub fn pose_at(&self, t: Instant) -> Option<[f64; 2]> {
        self.shared.ring.lock().ok()?.pose_at(t)
    }

    /// The link's state.
    pub fn link_state(&self) -> LinkState {
        *self.link.borrow()
    }

    /// A receiver of link-state changes.
    pub fn link_watch(&self) -> watch::Receiver<LinkState> {
        self.link.clone()
    }

    /// A receiver of every telemetry update.
    pub fn state_watch(&self) -> watch::Receiver<Option<(Instant, PtuState)>> {
        self.state.clone()
    }

    /// Waits until a telemetry sample newer than `after` satisfies `pred`, or `timeout` passes.
    pub async fn wait_for(
        &self,
        after: Instant,
        timeout: Duration,
        mut pred: impl FnMut(&PtuState) -> bool,
    ) -> Result<PtuState, PtuError> {
        let mut w = self.state.clone();
        let fut = async {
            loop {
                if let Some((t, s)) = *w.borrow_and_update() {
                    if t >= after && pred(&s) {
                        return Ok(s);
                    }
                }
                if w.changed().await.is_err() {
                    return Err(PtuError::DriverGone);
                }
            }
        };
        tokio::time::timeout(timeout, fut)
            .await
            .unwrap_or(Err(PtuError::Timeout))
    }
}

/// Where the driver publishes telemetry and the link's state.
type Publish = (
    watch::Sender<Option<(Instant, PtuState)>>,
    watch::Sender<LinkState>,
);

async fn driver<O: PtuOpener>(
    opener: O,
    cfg: PtuConfig,
    session_id: u32,
    mut rx: mpsc::Receiver<CmdRequest>,
    shared: Arc<Shared>,
    (state_tx, link_tx): Publish,
) {
    let mut backoff = Backoff::default();
    let mut seq: u16 = 0;
    loop {
        let _ = link_tx.send(LinkState::Connecting);
        // Open with backoff, failing commands that arrive meanwhile so callers never hang.
        let mut transport = loop {
            tokio::select! {
                // An open that is ready now wins over failing a queued command.
                biased;
                r = opener.open() => match r {
                    Ok(t) => { backoff.reset(); break t; }
                    Err(e) => {
                        let d = backoff.next_delay();
                        tracing::warn!(error = %e, retry_in = ?d, "PTU port open failed");
                        let sleep = tokio::time::sleep(d);
                        tokio::pin!(sleep);
                        loop {
                            tokio::select! {
                                _ = &mut sleep => break,
                                req = rx.recv() => match req {
                                    Some(r) => { let _ = r.reply.send(Err(PtuError::Disconnected)); }
                                    None => return,
                                },
                            }
                        }
                    }
                },
                req = rx.recv() => match req {
                    Some(r) => { let _ = r.reply.send(Err(PtuError::Disconnected)); }
                    None => return,
                },
            }
        };
        tracing::info!("PTU link open");
        match session(
            &mut transport,
            &cfg,
            session_id,
            &mut rx,
            &shared,
            &state_tx,
            &link_tx,
            &mut seq,
        )
        .await
        {
            SessionEnd::Lost(e) => tracing::warn!(error = %e, "PTU link lost; reopening"),
            SessionEnd::HandlesGone => return,
        }
        tokio::time::sleep(backoff.next_delay()).await;
    }
}

enum SessionEnd {
    Lost(LinkError),
    HandlesGone,
}

#[allow(clippy::too_many_arguments)] // one session's context, passed once
async fn session<T: PtuTransport>(
    t: &mut T,
    cfg: &PtuConfig,
    session_id: u32,
    rx: &mut mpsc::Receiver<CmdRequest>,
    shared: &Shared,
    state_tx: &watch::Sender<Option<(Instant, PtuState)>>,
    link_tx: &watch::Sender<LinkState>,
    seq: &mut u16,
) -> SessionEnd {
    let mut pending: HashMap<u16, Pending> = HashMap::new();
    let mut heartbeat = tokio::time::interval(cfg.heartbeat);
    heartbeat.set_missed_tick_behavior(MissedTickBehavior::Delay);
    let mut last_rx = Instant::now();
    let mut silent = false;
    let mut rate_sent = false;
    // The firmware's 32-bit µs clock; a new session may face a reset firmware.
    let mut clock = super::DeviceClock::new(Duration::from_micros(1), 32);
    let end = loop {
        // Ask for telemetry (again after silence: the firmware may have restarted).
        if !rate_sent {
            *seq = seq.wrapping_add(1);
            let cmd = PtuCommand::SetTelemetryRate {
                hz: cfg.telemetry_hz,
            };
            if let Err(e) = t.send(*seq, &cmd).await {
                break SessionEnd::Lost(e);
            }
            rate_sent = true;
        }
        let next_deadline = pending
            .values()
            .map(|p| p.deadline)
            .min()
            .unwrap_or_else(|| Instant::now() + Duration::from_secs(3600));
        let silence_at = last_rx + cfg.silence;
        tokio::select! {
            r = t.recv() => match r {
                Ok(reply) => {
                    last_rx = Instant::now();
                    if silent {
                        silent = false;
                        tracing::info!("PTU telemetry back");
                    }
                    if *link_tx.borrow() != LinkState::Up {
                        let _ = link_tx.send(LinkState::Up);
                    }
                    match reply {
                        PtuReply::Ack { seq: s } => {
                            if let Some(p) = pending.remove(&s) { let _ = p.reply.send(Ok(())); }
                        }
                        PtuReply::Nack { seq: s, code } => {
                            if code == NackCode::Unauthenticated {
                                let n = shared.unauthenticated.fetch_add(1, Ordering::Relaxed);
                                // Once per 100: a mismatch Nacks every heartbeat (20 per s).
                                if n.is_multiple_of(100) {
                                    tracing::warn!(
                                        refused = n + 1,
                                        "the PTU refused a frame as unauthenticated: \
                                         ptu_link.key_file differs from the firmware's key, \
                                         or someone else writes the PTU link"
                                    );
                                }
                            }
                            let reopen = code == NackCode::NoSession
                                && pending.get(&s).is_some_and(|p| !p.session_retried);
                            if let Some(mut p) = reopen.then(|| pending.remove(&s)).flatten() {
                                // The firmware's watchdog tripped (a link loss) and closed our
                                // session: a heartbeat reopens it, and the refused (so never
                                // executed) command goes once more. Held by another session,
                                // the second try is refused too and the caller hears it.
                                p.session_retried = true;
                                tracing::info!(cmd = ?p.cmd, "PTU session closed; reopening it");
                                let hb = PtuCommand::Heartbeat { session: session_id };
                                *seq = seq.wrapping_add(1);
                                let sent = match t.send(*seq, &hb).await {
                                    Ok(()) => {
                                        *seq = seq.wrapping_add(1);
                                        t.send(*seq, &p.cmd).await
                                    }
                                    Err(e) => Err(e),
                                };
                                if let Err(e) = sent {
                                    let _ = p.reply.send(Err(PtuError::Disconnected));
                                    break SessionEnd::Lost(e);
                                }
                                p.deadline = Instant::now() + cfg.command_timeout;
                                pending.insert(*seq, p);
                            } else if let Some(p) = pending.remove(&s) {
                                tracing::debug!(cmd = ?p.cmd, ?code, "PTU nack");
                                let _ = p.reply.send(Err(PtuError::Nack(code)));
                            } else if code == NackCode::NoSession {
                                // A heartbeat: another session still holds the watchdog
                                // (a previous daemon); ours opens once that one trips.
                                tracing::debug!("PTU held by another controller session");
                            }
                        }
                        PtuReply::State(s) => {
                            // Stamped at the firmware's sample instant, not on arrival.
                            let now = Instant::now();
                            let at = clock.stamp(u64::from(s.time_us), now);
                            if let Ok(mut a) = shared.arrived.lock() { *a = Some(now); }
                            if let Ok(mut ring) = shared.ring.lock() { ring.push(at, s); }
                            let _ = state_tx.send(Some((at, s)));
                        }
                    }
                }
                Err(e) => break SessionEnd::Lost(e),
            },
            req = rx.recv() => match req {
                Some(CmdRequest { cmd, reply }) => {
                    *seq = seq.wrapping_add(1);
                    if let Err(e) = t.send(*seq, &cmd).await {
                        let _ = reply.send(Err(PtuError::Disconnected));
                        break SessionEnd::Lost(e);
                    }
                    let tries_left = if is_idempotent(&cmd) { cfg.retries } else { 0 };
                    pending.insert(*seq, Pending { cmd, reply, deadline: Instant::now() + cfg.command_timeout, tries_left, session_retried: false });
                }
                None => break SessionEnd::HandlesGone,
            },
            _ = heartbeat.tick() => {
                *seq = seq.wrapping_add(1);
                let hb = PtuCommand::Heartbeat { session: session_id };
                if let Err(e) = t.send(*seq, &hb).await {
                    break SessionEnd::Lost(e);
                }
            }
            _ = tokio::time::sleep_until(next_deadline) => {
                let now = Instant::now();
                let expired: Vec<u16> = pending.iter().filter(|(_, p)| p.deadline <= now).map(|(s, _)| *s).collect();
                for s in expired {
                    let Some(mut p) = pending.remove(&s) else { continue };
                    if p.tries_left == 0 {
                        tracing::debug!(cmd = ?p.cmd, "PTU command timed out");
                        let _ = p.reply.send(Err(PtuError::Timeout));
                        continue;
                    }
                    p.tries_left -= 1;
                    *seq = seq.wrapping_add(1);
                    tracing::debug!(cmd = ?p.cmd, "PTU command retried");
                    if let Err(e) = t.send(*seq, &p.cmd).await {
                        let _ = p.reply.send(Err(PtuError::Disconnected));
                        return SessionEnd::Lost(e);
                    }
                    p.deadline = now + cfg.command_timeout;
                    pending.insert(*seq, p);
                }
            }
            _ = tokio::time::sleep_until(silence_at), if !silent => {
                silent = true;
                rate_sent = false;
                tracing::warn!("PTU silent");
                let _ = link_tx.send(LinkState::Silent);
            }
        }
    };
    for (_, p) in pending.drain() {
        let _ = p.reply.send(Err(PtuError::Disconnected));
    }
    end
}

/// The opener of a PTU link whose key file cannot be used: it never opens, so nothing
/// goes out unsigned to a firmware that expects signatures (or to one that would run it).
struct KeyMissing(String);

impl PtuOpener for KeyMissing {
    type Transport = FramedTransport;

    async fn open(&self) -> io::Result<FramedTransport> {
        Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("PTU link key file {} is unusable", self.0),
        ))
    }

    fn describe(&self) -> String {
        format!("ptu (no usable key: {})", self.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use apache_protocol::frame::Decoder;
    use apache_protocol::ptu::PanTilt;

    /// A tiny firmware stand-in on the far end of a duplex: Acks MoveTo, Nacks Sweep, drops
    /// the first GetState, and sends telemetry after every heartbeat.
    async fn far_end(mut s: tokio::io::DuplexStream) {
        let mut dec: Decoder<PtuCommand, MAX_PTU_FRAME> = Decoder::new();
        let mut buf = [0u8; 256];
        let mut dropped = false;
        let mut t = 0u32;
        loop {
            let Ok(n) = s.read(&mut buf).await else {
                return;
            };
            if n == 0 {
                return;
            }
            for &b in &buf[..n] {
                let Some(Ok((seq, cmd))) = dec.push(b) else {
                    continue;
                };
                let reply = match cmd {
                    PtuCommand::Sweep { .. } => PtuReply::Nack {
                        seq,
                        code: NackCode::NotHomed,
                    },
                    PtuCommand::GetState if !dropped => {
                        dropped = true;
                        continue;
                    }
                    PtuCommand::Heartbeat { .. } => {
                        t += 50_000;
                        PtuReply::State(PtuState {
                            time_us: t,
                            position: PanTilt::new(t as i32 / 50, 0),
                            ..Default::default()
                        })
                    }
                    _ => PtuReply::Ack { seq },
                };
                let mut out = [0u8; MAX_PTU_FRAME];
                let n = frame::encode(0, &reply, &mut out).unwrap();
                if s.write_all(&out[..n]).await.is_err() {
                    return;
                }
            }
        }
    }

    #[tokio::test(start_paused = true)]
    async fn lost_port_is_reopened() {
        let (conn, plug) = super::super::ChannelConnector::new("mem");
        let ptu = Ptu::spawn_framed(Arc::new(conn), PtuConfig::default());
        let (a, b) = tokio::io::duplex(4096);
        plug.send(Box::new(a)).await.unwrap();
        let far = tokio::spawn(far_end(b));
        assert_eq!(ptu.command(PtuCommand::Stop).await, Ok(()));
        // Unplug: the far end goes away; commands fail fast instead of hanging.
        far.abort();
        let _ = far.await;
        tokio::time::sleep(Duration::from_millis(100)).await;
        assert_ne!(ptu.link_state(), LinkState::Up);
        assert!(ptu.command(PtuCommand::Stop).await.is_err());
        // Replug: the driver reopens and commands work again.
        let (a, b) = tokio::io::duplex(4096);
        plug.send(Box::new(a)).await.unwrap();
        tokio::spawn(far_end(b));
        tokio::time::sleep(Duration::from_millis(500)).await;
        assert_eq!(ptu.command(PtuCommand::Stop).await, Ok(()));
        assert_eq!(ptu.link_state(), LinkState::Up);
    }

    #[tokio::test(start_paused = true)]
    async fn acks_nacks_retries_and_telemetry() {
        let (a, b) = tokio::io::duplex(4096);
        tokio::spawn(far_end(b));
        let ptu = Ptu::spawn_framed(
            Arc::new(super::super::StreamConnector::new(a, "mem")),
            PtuConfig::default(),
        );
        let mv = PtuCommand::MoveTo {
            target: PanTilt::new(1000, 0),
            max_vel: 1000,
            max_acc: 1000,
            sync: true,
        };
        assert_eq!(ptu.command(mv).await, Ok(()));
        let sw = PtuCommand::Sweep {
            from: PanTilt::new(0, 0),
            to: PanTilt::new(1, 0),
            velocity: 1,
        };
        assert_eq!(
            ptu.command(sw).await,
            Err(PtuError::Nack(NackCode::NotHomed))
        );
        // The first GetState is dropped; the retry is answered.
        assert_eq!(ptu.command(PtuCommand::GetState).await, Ok(()));
        tokio::time::sleep(Duration::from_millis(300)).await;
        let (t, s) = ptu.latest().unwrap();
        assert!(s.position.pan > 0);
        assert!(ptu.pose_at(t).is_some());
        assert_eq!(ptu.link_state(), LinkState::Up);
    }
}
