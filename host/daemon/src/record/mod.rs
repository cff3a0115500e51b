//! Recordings and the live view: every job's data as Foxglove channels, written to
//! `<data_dir>/jobs/<id>/recording.mcap` and, with `recording.foxglove` set, served live to
//! the Foxglove app over its WebSocket protocol (the `foxglove` SDK does both).
//!
//! The job never waits for either: it hands small items (a pose, a reading, the plan, ...)
//! to a bounded queue with a `try_send`, and a writer thread of its own turns them into
//! Foxglove messages, rebuilds the growing gas image and writes the file. A full queue drops
//! the item and counts it (the report lists the count among its faults), so motion is never
//! blocked by a slow disk or a slow viewer. Only what the job sends once its motion has
//! ended (the replay's inputs) waits for room.
//!
//! The topics and their schemas are listed in `docs/foxglove.md`; [`read`] reads a recording
//! back (the replay, the tests).

pub mod read;
mod scene;

use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, SyncSender, TrySendError};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::SystemTime;

use apache_analysis::planning::{DepthGrid, GasImage, Leak, Reading, RiskMap, Segment};
use serde::{Deserialize, Serialize};
use tokio::time::Instant;

use crate::config::HeadGeometry;
use crate::journal::JobSpec;
use crate::report::ReportInputs;

/// The recording's file name in the job's directory.
pub const RECORDING_FILE: &str = "recording.mcap";

/// Settings of recordings and the live view (`[recording]` in the daemon's TOML).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RecordingConfig {
    /// Write `recording.mcap` for every job.
    pub enabled: bool,
    /// Items the queue to the writer thread holds; beyond that they are dropped and counted.
    pub queue: usize,
    /// Serve the live view here (`host:port`, e.g. `127.0.0.1:8765`; port 0 picks one).
    pub foxglove: Option<String>,
}

impl Default for RecordingConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            // A demo job sends about 6 000 items in a few wall seconds: even a writer that
            // gets no CPU at all then loses none.
            queue: 16_384,
            foxglove: None,
        }
    }
}

/// Errors of recording.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The recording file could not be created or written.
    #[error("recording {path}: {source}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The Foxglove SDK refused (a channel, the MCAP writer, the live server).
    #[error("foxglove: {0}")]
    Foxglove(#[from] foxglove::FoxgloveError),
    /// The writer thread could not be started or died.
    #[error("recording writer thread: {0}")]
    Thread(String),
}

/// One thing worth recording, as the job knows it (turned into messages by the writer).
#[derive(Debug, Clone)]
pub(crate) enum Item {
    /// The job and the head (the first item).
    Start {
        /// The job.
        spec: Box<JobSpec>,
        /// Where the head sits.
        head: HeadGeometry,
    },
    /// The PTU's pose, degrees.
    Pose([f64; 2]),
    /// One RMLD reading with its journal index.
    Reading {
        /// Journal index (the `GasReading` event's).
        index: u32,
        /// The reading.
        reading: Reading,
    },
    /// The plan to fly (or added refinement segments).
    Plan {
        /// Its segments.
        segments: Vec<Segment>,
        /// Segments added by online refinement rather than a whole plan.
        refinement: bool,
    },
    /// The depth scan's cloud with the risk of each cell (risk jobs).
    Cloud {
        /// The depth grid.
        grid: Box<DepthGrid>,
        /// Its risk map.
        risk: Option<Box<RiskMap>>,
    },
    /// A line of the job's log.
    Log {
        /// Severity.
        level: LogLevel,
        /// Text.
        text: String,
    },
    /// The depth grid the gas image is placed with (`None`: none known).
    Depth(Option<DepthGrid>),
    /// What the report is built from (see [`ReportInputs`]).
    Outcome(Box<ReportInputs>),
    /// The final gas image and its leaks (head frame).
    Leaks {
        /// The leaks.
        leaks: Vec<Leak>,
        /// The final gas image.
        image: Box<GasImage>,
    },
}

/// Severity of a job log line.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum LogLevel {
    /// Normal progress.
    Info,
    /// A fault the job goes on after.
    Warning,
    /// The job failed.
    Error,
}

/// What a finished recording holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RecordStats {
    /// Items written.
    pub written: u64,
    /// Items dropped because the queue was full.
    pub dropped: u64,
}

/// A job's recording: the sending end of the queue to the writer thread.
pub(crate) struct Recorder {
    tx: Option<SyncSender<(u64, Item)>>,
    dropped: Arc<AtomicU64>,
    origin: Instant,
    origin_unix_ns: u64,
    thread: Option<JoinHandle<Result<u64, RecordError>>>,
}

impl Recorder {
    /// Creates `path` and starts the writer thread on `ctx` (shared with the live server);
    /// records `spec` and `head` first.
    pub(crate) fn start(
        ctx: &Arc<foxglove::Context>,
        path: &Path,
        queue: usize,
        spec: &JobSpec,
        head: HeadGeometry,
    ) -> Result<Self, RecordError> {
        let file = std::fs::File::create(path).map_err(|source| RecordError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let mcap = ctx.mcap_writer().create(std::io::BufWriter::new(file))?;
        let (tx, rx) = mpsc::sync_channel(queue.max(1));
        let writer = scene::Writer::new(ctx, mcap)?;
        let thread = std::thread::Builder::new()
            .name("recording".into())
            .spawn(move || write_loop(writer, rx))
            .map_err(|e| RecordError::Thread(e.to_string()))?;
        // Log times follow the job's clock (the paused clock of a simulation included) from
        // the wall time at start, so a replayed recording plays at the job's own pace.
        let origin_unix_ns = SystemTime::now()
            .duration_since(SystemTime::UNIX_EPOCH)
            .map(|d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
            .unwrap_or(0);
        let rec = Self {
            tx: Some(tx),
            dropped: Arc::new(AtomicU64::new(0)),
            origin: Instant::now(),
            origin_unix_ns,
            thread: Some(thread),
        };
        rec.send_final(Item::Start {
            spec: Box::new(spec.clone()),
            head,
        });
        Ok(rec)
    }

    fn now_ns(&self) -> u64 {
        let since = Instant::now().saturating_duration_since(self.origin);
        self.origin_unix_ns
            .saturating_add(u64::try_from(since.as_nanos()).unwrap_or(u64::MAX))
    }

    /// Queues `item` without ever waiting: a full queue drops it and counts it.
    pub(crate) fn send(&self, item: Item) {
        let Some(tx) = self.tx.as_ref() else { return };
        match tx.try_send((self.now_ns(), item)) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
                self.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    /// Queues `item`, waiting for room if the queue is full: only for what the job sends
    /// after its motion has ended (the replay's inputs), never during a scan.
    pub(crate) fn send_final(&self, item: Item) {
        let Some(tx) = self.tx.as_ref() else { return };
        if tx.send((self.now_ns(), item)).is_err() {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Items dropped so far.
    pub(crate) fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// Closes the queue, waits for the writer to finish the file and returns what it holds.
    pub(crate) fn finish(mut self) -> Result<RecordStats, RecordError> {
        self.tx = None;
        let written = match self.thread.take().map(|t| t.join()) {
            Some(Ok(r)) => r?,
            Some(Err(_)) => return Err(RecordError::Thread("panicked".into())),
            None => 0,
        };
        Ok(RecordStats {
            written,
            dropped: self.dropped(),
        })
    }
}

impl Drop for Recorder {
    /// A recorder dropped without [`Recorder::finish`] (an aborted job task) still closes
    /// its file: the writer thread finishes once the queue is closed.
    fn drop(&mut self) {
        self.tx = None;
    }
}

/// The writer thread: every item until the queue closes, then the file is finished.
fn write_loop(mut writer: scene::Writer, rx: Receiver<(u64, Item)>) -> Result<u64, RecordError> {
    let mut written = 0u64;
    while let Ok((t, item)) = rx.recv() {
        writer.write(t, item);
        written = written.saturating_add(1);
    }
    writer.close()?;
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::journal::JobKind;
    use apache_analysis::planning::{PlannerConfig, Window};

    fn spec() -> JobSpec {
        JobSpec {
            job_id: 9,
            kind: JobKind::Raster {
                spacing_deg: 1.0,
                velocity_deg_s: 10.0,
            },
            window: Window {
                pan_deg: [-2.0, 2.0],
                tilt_deg: [-1.0, 1.0],
            },
            depth_step_deg: 1.0,
            planner: PlannerConfig::default(),
            head: None,
        }
    }

    #[test]
    fn a_full_queue_drops_and_counts_instead_of_waiting() {
        let dir = std::env::temp_dir().join(format!("apache-record-full-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(RECORDING_FILE);
        let ctx = foxglove::Context::new();
        let rec = Recorder::start(&ctx, &path, 1, &spec(), HeadGeometry::default()).unwrap();
        // Far faster than the writer can encode and write: most of these find the
        // one-item queue full.
        let sent = 20_000u64;
        for k in 0..sent {
            rec.send(Item::Pose([k as f64 * 1e-4, 0.0]));
        }
        let stats = rec.finish().unwrap();
        assert!(stats.dropped > 0, "{stats:?}");
        // Every item is either written or counted (the start record included).
        assert_eq!(stats.written + stats.dropped, sent + 1, "{stats:?}");
        let back = read::Recording::read(&path).unwrap();
        assert_eq!(
            back.poses.len() as u64,
            stats.written - 1,
            "every written pose is in the file"
        );
        assert!(back.job.is_some());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
