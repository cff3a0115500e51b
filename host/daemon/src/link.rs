//! Planner-link server: `Request` frames in, `HeadToPlanner` frames out, over any byte stream.
//!
//! Requests on one stream are answered in order, each with exactly one `Response`; a frame
//! whose CRC is good but whose payload is not a valid `Request` is answered with a Nack if
//! its request id can be read, and so is a frame that failed its CRC but whose header is
//! readable (`Corrupted`: resend). Events from the daemon's broadcast are interleaved.
//!
//! With `planner_link.key_file` configured ([`LinkGuard`]), every request frame must carry a
//! valid signature newer than the last one accepted; anything else is answered with an
//! `Unauthenticated` Nack and never executed. The daemon signs its own frames as
//! [`DAEMON_LINK_ID`] and refuses requests signed with that id (a reflected frame). One
//! verifier serves every stream, so a frame replayed onto another stream is refused too, and
//! its counters are persisted in `<data_dir>/planner-link.counter` so a frame captured before
//! a restart is refused after it.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use apache_protocol::frame::{self, FrameDecoder, FrameError, RawFrame, MAX_PLANNER_FRAME};
use apache_protocol::planner::{
    nack, HeadToPlanner, LinkCounters, NackCode, Request, Response, DAEMON_LINK_ID,
};
use apache_protocol::sign::{Key, SignError, Signer, Verifier};
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};
use tokio::sync::{broadcast, mpsc};

use crate::config::{ConfigError, DaemonConfig};
use crate::heartbeat::Heartbeat;
use crate::state::Inner;

/// Distinct planner link ids the daemon tracks (each needs its own counter).
const LINKS: usize = 16;

/// Name of the persisted counters in the data dir.
pub(crate) const COUNTER_FILE: &str = "planner-link.counter";

/// How often the counters are persisted while frames are accepted.
const PERSIST_EVERY: Duration = Duration::from_secs(1);

/// Microseconds since the Unix epoch (0 for a clock before 1970).
fn now_us() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| u64::try_from(d.as_micros()).unwrap_or(u64::MAX))
        .unwrap_or(0)
}

/// The signing state of an authenticated link.
struct Auth {
    verifier: Mutex<Verifier<LINKS>>,
    signer: Mutex<Signer>,
    counter_file: PathBuf,
    /// A counter was accepted since the last write of `counter_file`.
    dirty: AtomicBool,
}

/// Authentication and damage counters of every planner stream of one daemon.
pub(crate) struct LinkGuard {
    auth: Option<Auth>,
    bad_crc: AtomicU32,
    bad_frames: AtomicU32,
}

/// Reads a key file (64 hex digits), warning when other users can read it.
pub(crate) fn read_key(path: &Path) -> Result<Key, ConfigError> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|error| ConfigError::Io {
        file: file.clone(),
        error,
    })?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        if let Ok(meta) = std::fs::metadata(path) {
            let mode = meta.permissions().mode();
            if mode & 0o004 != 0 {
                tracing::warn!(
                    file,
                    mode = format!("{:o}", mode & 0o777),
                    "a link key file is world-readable; chmod 600 it"
                );
            }
        }
    }
    Key::from_hex(&text)
        .map_err(|_| ConfigError::Invalid(format!("{file}: a key is 64 hexadecimal digits")))
}

impl LinkGuard {
    /// The guard the configuration asks for: with a key, the verifier's floor is now minus
    /// the clock tolerance, raised per link to the counters persisted in the data dir.
    pub fn load(cfg: &DaemonConfig) -> Result<Self, ConfigError> {
        let Some(path) = &cfg.planner_link.key_file else {
            tracing::warn!(
                "the planner link is unauthenticated: anyone who can write its port commands \
                 motion (set planner_link.key_file)"
            );
            return Ok(Self::unauthenticated());
        };
        let key = read_key(path)?;
        let now = now_us();
        // Validated to [0, 86400] s, so the product fits a u64.
        let tolerance = (cfg.planner_link.clock_tolerance_s * 1e6) as u64;
        let floor = now.saturating_sub(tolerance);
        let mut verifier = Verifier::new(key.clone(), floor).except_from(DAEMON_LINK_ID);
        let counter_file = cfg.data_dir.join(COUNTER_FILE);
        for (id, counter) in read_counters(&counter_file) {
            if verifier.remember(id, counter).is_err() {
                tracing::warn!(
                    link = id,
                    "too many planner links persisted; counter dropped"
                );
            }
        }
        tracing::info!(key_file = %path.display(), "planner link requires signed frames");
        Ok(Self {
            auth: Some(Auth {
                verifier: Mutex::new(verifier),
                signer: Mutex::new(Signer::new(key, DAEMON_LINK_ID, now)),
                counter_file,
                dirty: AtomicBool::new(false),
            }),
            bad_crc: AtomicU32::new(0),
            bad_frames: AtomicU32::new(0),
        })
    }

    /// A guard that accepts every frame (no key configured).
    pub fn unauthenticated() -> Self {
        Self {
            auth: None,
            bad_crc: AtomicU32::new(0),
            bad_frames: AtomicU32::new(0),
        }
    }

    /// Whether the frame may be executed: always without a key, else when its signature is
    /// good and newer than the last from its link.
    fn admit(&self, raw: &RawFrame<'_>) -> Result<(), SignError> {
        let Some(auth) = &self.auth else {
            return Ok(());
        };
        let mut v = auth.verifier.lock().unwrap_or_else(|e| e.into_inner());
        raw.verify(&mut *v)?;
        auth.dirty.store(true, Ordering::Relaxed);
        Ok(())
    }

    /// Frames `msg` (signed with a key) into `out`.
    fn encode(&self, seq: u16, msg: &HeadToPlanner, out: &mut [u8]) -> Result<usize, FrameError> {
        match &self.auth {
            None => frame::encode(seq, msg, out),
            Some(auth) => {
                let mut s = auth.signer.lock().unwrap_or_else(|e| e.into_inner());
                // Counters tied to the clock stay above those of an earlier run of the daemon.
                s.advance_to(now_us());
                frame::encode_signed(seq, msg, &mut s, out)
            }
        }
    }

    /// The counters `GetLinkStats` reports.
    pub fn counters(&self) -> LinkCounters {
        let mut c = LinkCounters {
            signed: self.auth.is_some(),
            bad_crc: self.bad_crc.load(Ordering::Relaxed),
            bad_frames: self.bad_frames.load(Ordering::Relaxed),
            ..LinkCounters::default()
        };
        if let Some(auth) = &self.auth {
            let st = auth
                .verifier
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .stats();
            c.accepted = st.accepted;
            c.unsigned = st.unsigned;
            c.bad_tag = st.bad_tag;
            c.replayed = st.stale;
            c.refused_other = st.too_many_links.saturating_add(st.wrong_link);
        }
        c
    }

    /// Writes the accepted counters to the data dir if they changed since the last write
    /// (atomically: a temporary file renamed over the old one).
    pub fn persist(&self) {
        let Some(auth) = &self.auth else {
            return;
        };
        if !auth.dirty.swap(false, Ordering::Relaxed) {
            return;
        }
        let text: String = {
            let v = auth.verifier.lock().unwrap_or_else(|e| e.into_inner());
            v.links().map(|(id, c)| format!("{id} {c}\n")).collect()
        };
        if let Err(e) = write_atomically(&auth.counter_file, text.as_bytes()) {
            auth.dirty.store(true, Ordering::Relaxed);
            tracing::warn!(file = %auth.counter_file.display(), error = %e,
                "cannot persist the planner link counters");
        }
    }
}

/// The persisted `(link id, last counter)` pairs; a missing file is none, a damaged line is
/// skipped with a warning.
fn read_counters(path: &Path) -> Vec<(u8, u64)> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Vec::new();
    };
    let mut out = Vec::new();
    for line in text.lines().filter(|l| !l.trim().is_empty()) {
        let mut f = line.split_ascii_whitespace();
        match (
            f.next().and_then(|s| s.parse::<u8>().ok()),
            f.next().and_then(|s| s.parse::<u64>().ok()),
        ) {
            (Some(id), Some(c)) => out.push((id, c)),
            _ => tracing::warn!(file = %path.display(), line, "bad planner link counter line"),
        }
    }
    out
}

fn write_atomically(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write as _;
    let tmp = path.with_extension("counter.tmp");
    let mut f = std::fs::File::create(&tmp)?;
    f.write_all(bytes)?;
    f.sync_all()?;
    std::fs::rename(&tmp, path)
}

/// Persists the counters at most once per [`PERSIST_EVERY`] while the daemon runs.
pub(crate) async fn persist_loop(guard: Arc<LinkGuard>) {
    if guard.auth.is_none() {
        return;
    }
    let mut tick = tokio::time::interval(PERSIST_EVERY);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tick.tick().await;
        let g = guard.clone();
        let _ = tokio::task::spawn_blocking(move || g.persist()).await;
    }
}

/// The request id at the start of a postcard `Request` payload (a varint `u32`).
fn leading_id(payload: &[u8]) -> Option<u32> {
    postcard::take_from_bytes::<u32>(payload)
        .ok()
        .map(|(id, _)| id)
}

pub(crate) async fn serve<S: AsyncRead + AsyncWrite + Send + Unpin + 'static>(
    inner: Arc<Inner>,
    stream: S,
) {
    let guard = inner.link.clone();
    let (mut rd, wr) = tokio::io::split(stream);
    let (tx, rx) = mpsc::channel::<Response>(64);
    let events = inner.events.subscribe();
    let writer = tokio::spawn(write_loop(wr, rx, events, guard.clone()));
    inner.track(writer.abort_handle());
    let link = inner.heartbeat.open();
    tracing::info!(link, "planner connected");
    let mut dec: Box<FrameDecoder<MAX_PLANNER_FRAME>> = Box::new(FrameDecoder::new());
    let mut buf = vec![0u8; 1024];
    'outer: loop {
        let n = match rd.read(&mut buf).await {
            Ok(0) | Err(_) => break,
            Ok(n) => n,
        };
        for &b in &buf[..n] {
            let resp = match dec.push(b) {
                None => continue,
                Some(Err(FrameError::BadCrc)) => {
                    guard.bad_crc.fetch_add(1, Ordering::Relaxed);
                    let Some((seq, id)) = dec
                        .damaged()
                        .and_then(|d| leading_id(d.payload).map(|id| (d.seq, id)))
                    else {
                        tracing::debug!("planner frame failed its CRC; header unreadable");
                        continue;
                    };
                    tracing::debug!(seq, id, "planner frame failed its CRC");
                    Response {
                        id,
                        body: nack(
                            NackCode::Corrupted,
                            &format!("frame seq {seq} failed its CRC; resend"),
                        ),
                    }
                }
                Some(Err(e)) => {
                    guard.bad_frames.fetch_add(1, Ordering::Relaxed);
                    tracing::debug!(error = %e, "bad planner frame");
                    continue;
                }
                Some(Ok(raw)) => {
                    if let Err(e) = guard.admit(&raw) {
                        let id = leading_id(raw.payload);
                        tracing::warn!(error = %e, id, seq = raw.seq,
                            "unauthenticated planner frame refused");
                        let Some(id) = id else { continue };
                        Response {
                            id,
                            body: nack(NackCode::Unauthenticated, &e.to_string()),
                        }
                    } else {
                        // Any admitted frame is a sign of life (the planner heartbeat); a
                        // refused one must not keep a job alive.
                        inner.heartbeat.heard(link);
                        match frame::decode::<Request>(raw) {
                            Ok((_, r)) => Heartbeat::scope(link, inner.clone().handle(r)).await,
                            Err(_) => match leading_id(raw.payload) {
                                Some(id) => Response {
                                    id,
                                    body: nack(NackCode::InvalidArgument, "malformed request"),
                                },
                                None => continue,
                            },
                        }
                    }
                }
            };
            if tx.send(resp).await.is_err() {
                break 'outer;
            }
        }
    }
    inner.heartbeat.close(link);
    drop(tx);
    let _ = writer.await;
    tracing::info!("planner disconnected");
}

async fn write_loop<W: AsyncWrite + Unpin>(
    mut wr: W,
    mut rx: mpsc::Receiver<Response>,
    mut events: broadcast::Receiver<apache_protocol::planner::Event>,
    guard: Arc<LinkGuard>,
) {
    let mut seq: u16 = 0;
    let mut out = vec![0u8; MAX_PLANNER_FRAME];
    loop {
        let msg = tokio::select! {
            biased;
            r = rx.recv() => match r {
                Some(r) => HeadToPlanner::Response(r),
                None => return,
            },
            e = events.recv() => match e {
                Ok(e) => HeadToPlanner::Event(e),
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    tracing::warn!(missed = n, "planner link too slow; events dropped");
                    continue;
                }
                Err(broadcast::error::RecvError::Closed) => return,
            },
        };
        seq = seq.wrapping_add(1);
        let Ok(n) = guard.encode(seq, &msg, &mut out) else {
            tracing::error!("planner message does not fit a frame");
            continue;
        };
        if wr.write_all(&out[..n]).await.is_err() || wr.flush().await.is_err() {
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counters_persist_and_raise_the_floor_after_a_restart() {
        let dir = std::env::temp_dir().join(format!("apache-link-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let key_file = dir.join("k");
        std::fs::write(&key_file, "11".repeat(32)).unwrap();
        let mut cfg = DaemonConfig {
            data_dir: dir.clone(),
            ..DaemonConfig::default()
        };
        cfg.planner_link.key_file = Some(key_file.clone());
        let key = read_key(&key_file).unwrap();
        let mut planner = Signer::new(key, 1, now_us() + 10_000_000);
        let guard = LinkGuard::load(&cfg).unwrap();
        let mut buf = [0u8; 64];
        let n = frame::encode_signed(1, &7u32, &mut planner, &mut buf).unwrap();
        let frame_bytes = buf[..n].to_vec();
        let mut dec: FrameDecoder<64> = FrameDecoder::new();
        let check = |g: &LinkGuard, dec: &mut FrameDecoder<64>| {
            let mut res = None;
            for &b in &frame_bytes {
                if let Some(r) = dec.push(b) {
                    res = Some(g.admit(&r.unwrap()));
                }
            }
            res.unwrap()
        };
        assert_eq!(check(&guard, &mut dec), Ok(()));
        guard.persist();
        let text = std::fs::read_to_string(dir.join(COUNTER_FILE)).unwrap();
        assert_eq!(text, format!("1 {}\n", planner_counter(&frame_bytes)));
        // The frame is 10 s in the future, above the restarted daemon's time floor: only
        // the persisted counter refuses it.
        let restarted = LinkGuard::load(&cfg).unwrap();
        assert!(matches!(
            check(&restarted, &mut dec),
            Err(SignError::Stale { .. })
        ));
        assert_eq!(restarted.counters().replayed, 1);
        let _ = std::fs::remove_dir_all(&dir);
    }

    fn planner_counter(frame_bytes: &[u8]) -> u64 {
        let mut dec: FrameDecoder<64> = FrameDecoder::new();
        frame_bytes
            .iter()
            .find_map(|b| dec.push(*b).map(|r| r.unwrap().signature.unwrap().counter))
            .unwrap()
    }
}
