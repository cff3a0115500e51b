//! The per-job journal: JSON lines appended to `<data_dir>/jobs/<id>/journal.jsonl`, fsync'd
//! in small batches. Replaying it after a crash restores the job (phase, depth rows, plan,
//! finished segments, every reading) so `Resume` continues without re-measuring.
//!
//! A torn or corrupt line (a crash mid-write) is skipped with a warning, never a panic.

use std::fs::{File, OpenOptions};
use std::io::{self, BufRead, BufReader, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use apache_analysis::planning::{Reading, Segment, Window};

/// Errors of the journal.
#[derive(Debug, thiserror::Error)]
pub enum JournalError {
    /// Writing or syncing failed.
    #[error("journal {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: io::Error,
    },
}

/// What a job is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum JobKind {
    /// Plain raster.
    Raster {
        /// Line spacing, degrees.
        spacing_deg: f64,
        /// Sweep velocity, °/s.
        velocity_deg_s: f64,
    },
    /// Risk-based: depth scan, planning, regional rasters.
    Risk {
        /// Adaptive refinement on.
        adaptive: bool,
    },
    /// Confirming raster around a suspected leak.
    Confirm {
        /// Centre `[pan, tilt]`, degrees.
        center: [f64; 2],
    },
}

impl JobKind {
    /// The strategy name in report.json.
    pub fn strategy(&self) -> &'static str {
        match self {
            JobKind::Raster { .. } => "raster",
            JobKind::Risk { .. } => "risk",
            JobKind::Confirm { .. } => "confirm",
        }
    }
}

/// A job's immutable description.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JobSpec {
    /// Planner's job id.
    pub job_id: u32,
    /// What kind.
    pub kind: JobKind,
    /// Window, degrees.
    pub window: Window,
    /// Depth grid step, degrees.
    pub depth_step_deg: f64,
    /// Planner settings in effect for the job (request overrides applied).
    pub planner: apache_analysis::planning::PlannerConfig,
}

/// One journal line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "t", rename_all = "snake_case")]
pub enum Record {
    /// The job was accepted.
    Start {
        /// Its description.
        spec: Box<JobSpec>,
    },
    /// The job entered a phase (`"depth_scan"`, `"planning"`, `"gas_scan"`, ...).
    Phase {
        /// Phase name.
        phase: String,
    },
    /// One depth-scan row finished; the cells it filled.
    DepthRow {
        /// Row index of the sweep.
        row: usize,
        /// `(col, row, range_m)` of every filled cell.
        cells: Vec<(usize, usize, f64)>,
    },
    /// Depth scan finished after this many simulated seconds.
    DepthDone {
        /// Duration of the depth scan, s.
        time_s: f64,
    },
    /// The gas-scan plan (already made safe).
    Plan {
        /// Segments in order.
        segments: Vec<Segment>,
        /// Planned time, s.
        planned_time_s: f64,
    },
    /// `remove` segments at `at` were replaced by `insert` (refinement, resumed sweeps).
    Splice {
        /// Index in the segment list.
        at: usize,
        /// How many were replaced.
        remove: usize,
        /// What replaces them.
        insert: Vec<Segment>,
    },
    /// Segment `index` was flown completely.
    SegmentDone {
        /// Its index.
        index: usize,
    },
    /// A gas reading (journaled before the planner hears of it).
    Reading {
        /// Index in the job.
        index: u32,
        /// The reading (time since the gas scan started).
        #[serde(flatten)]
        reading: Reading,
    },
    /// The gas scan's measured duration so far (first motion to last reading), s.
    ScanTime {
        /// Seconds.
        time_s: f64,
    },
    /// A fault during the job.
    Fault {
        /// Free text.
        detail: String,
    },
    /// The job ended.
    End {
        /// `"done"`, `"aborted"` or `"failed"`.
        state: String,
    },
}

/// An open journal being appended to.
pub struct Journal {
    path: PathBuf,
    file: File,
    unsynced: usize,
}

impl Journal {
    /// The journal path of a job.
    pub fn path_for(job_dir: &Path) -> PathBuf {
        job_dir.join("journal.jsonl")
    }

    /// Opens (creating) a job's journal for appending.
    pub fn open(job_dir: &Path) -> Result<Self, JournalError> {
        let path = Self::path_for(job_dir);
        let io = |source| JournalError::Io {
            path: path.clone(),
            source,
        };
        std::fs::create_dir_all(job_dir).map_err(io)?;
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(io)?;
        // A torn last line from a crash must not swallow the next record.
        let len = file.metadata().map_err(io)?.len();
        let torn = len > 0 && !ends_with_newline(&path);
        let mut j = Self {
            path,
            file,
            unsynced: 0,
        };
        if torn {
            if let Err(source) = j.file.write_all(b"\n") {
                return Err(JournalError::Io {
                    path: j.path,
                    source,
                });
            }
        }
        Ok(j)
    }

    /// Appends a record (buffered in the OS until [`Journal::sync`]).
    pub fn append(&mut self, r: &Record) -> Result<(), JournalError> {
        let mut line = serde_json::to_vec(r).unwrap_or_default();
        line.push(b'\n');
        self.file
            .write_all(&line)
            .map_err(|source| JournalError::Io {
                path: self.path.clone(),
                source,
            })?;
        self.unsynced += 1;
        Ok(())
    }

    /// Makes every appended record durable.
    pub fn sync(&mut self) -> Result<(), JournalError> {
        if self.unsynced == 0 {
            return Ok(());
        }
        self.file.sync_data().map_err(|source| JournalError::Io {
            path: self.path.clone(),
            source,
        })?;
        self.unsynced = 0;
        Ok(())
    }

    /// Appends and syncs at once (job transitions).
    pub fn commit(&mut self, r: &Record) -> Result<(), JournalError> {
        self.append(r)?;
        self.sync()
    }
}

fn ends_with_newline(path: &Path) -> bool {
    use std::io::{Read, Seek, SeekFrom};
    let Ok(mut f) = File::open(path) else {
        return true;
    };
    if f.seek(SeekFrom::End(-1)).is_err() {
        return true;
    }
    let mut b = [0u8; 1];
    f.read_exact(&mut b).is_ok() && b[0] == b'\n'
}

/// Reads every well-formed record of a journal; corrupt lines are skipped with a warning.
pub fn read(path: &Path) -> io::Result<Vec<Record>> {
    let f = File::open(path)?;
    let mut out = Vec::new();
    for (n, line) in BufReader::new(f).split(b'\n').enumerate() {
        let line = line?;
        if line.iter().all(u8::is_ascii_whitespace) {
            continue;
        }
        match serde_json::from_slice::<Record>(&line) {
            Ok(r) => out.push(r),
            Err(e) => {
                tracing::warn!(file = %path.display(), line = n + 1, error = %e, "skipping corrupt journal line")
            }
        }
    }
    Ok(out)
}

/// A job's state rebuilt from its journal.
#[derive(Debug, Clone, Default)]
pub struct Replay {
    /// The description (`None`: the journal has no start record and is unusable).
    pub spec: Option<JobSpec>,
    /// Last phase entered.
    pub phase: Option<String>,
    /// Finished depth rows.
    pub depth_rows: Vec<usize>,
    /// Filled depth cells.
    pub depth_cells: Vec<(usize, usize, f64)>,
    /// Depth scan duration, if it finished.
    pub depth_time_s: Option<f64>,
    /// The plan with every splice applied.
    pub segments: Option<Vec<Segment>>,
    /// Planned time of the original plan, s.
    pub planned_time_s: f64,
    /// Segments `0..segments_done` were flown completely.
    pub segments_done: usize,
    /// Every journaled reading, in index order.
    pub readings: Vec<Reading>,
    /// Gas scan duration so far.
    pub scan_time_s: f64,
    /// Faults noted.
    pub faults: Vec<String>,
    /// Final state, if the job ended.
    pub end: Option<String>,
}

impl Replay {
    /// Folds the records of one journal.
    pub fn from_records(records: &[Record]) -> Self {
        let mut r = Replay::default();
        for rec in records {
            match rec {
                Record::Start { spec } => r.spec = Some((**spec).clone()),
                Record::Phase { phase } => r.phase = Some(phase.clone()),
                Record::DepthRow { row, cells } => {
                    r.depth_rows.push(*row);
                    r.depth_cells.extend_from_slice(cells);
                }
                Record::DepthDone { time_s } => r.depth_time_s = Some(*time_s),
                Record::Plan {
                    segments,
                    planned_time_s,
                } => {
                    r.segments = Some(segments.clone());
                    r.planned_time_s = *planned_time_s;
                    r.segments_done = 0;
                }
                Record::Splice { at, remove, insert } => {
                    if let Some(s) = r.segments.as_mut() {
                        let at = (*at).min(s.len());
                        let end = (at + remove).min(s.len());
                        s.splice(at..end, insert.iter().copied());
                    }
                }
                Record::SegmentDone { index } => r.segments_done = r.segments_done.max(index + 1),
                Record::Reading { index, reading } => {
                    // Indices are dense; a duplicate (replayed batch) is ignored.
                    if *index as usize == r.readings.len() {
                        r.readings.push(*reading);
                    }
                }
                Record::ScanTime { time_s } => r.scan_time_s = *time_s,
                Record::Fault { detail } => r.faults.push(detail.clone()),
                Record::End { state } => r.end = Some(state.clone()),
            }
        }
        r
    }

    /// Reads and folds a journal file.
    pub fn load(path: &Path) -> io::Result<Self> {
        Ok(Self::from_records(&read(path)?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replays_and_skips_a_torn_tail() {
        let dir = std::env::temp_dir().join(format!("apache-journal-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut j = Journal::open(&dir).unwrap();
        let spec = JobSpec {
            job_id: 3,
            kind: JobKind::Risk { adaptive: true },
            window: Window {
                pan_deg: [-1.0, 1.0],
                tilt_deg: [0.0, 1.0],
            },
            depth_step_deg: 0.5,
            planner: Default::default(),
        };
        j.commit(&Record::Start {
            spec: Box::new(spec.clone()),
        })
        .unwrap();
        j.commit(&Record::Plan {
            segments: vec![Segment::Slew { to: [1.0, 2.0] }],
            planned_time_s: 3.0,
        })
        .unwrap();
        for i in 0..3 {
            let reading = Reading {
                time_s: i as f64,
                pan_deg: 0.0,
                tilt_deg: 0.0,
                ppm_m: 5.0,
            };
            j.append(&Record::Reading { index: i, reading }).unwrap();
        }
        j.append(&Record::SegmentDone { index: 0 }).unwrap();
        j.sync().unwrap();
        drop(j);
        // A crash mid-line.
        let p = Journal::path_for(&dir);
        let mut f = OpenOptions::new().append(true).open(&p).unwrap();
        f.write_all(b"{\"t\":\"reading\",\"index\":3,\"ti").unwrap();
        drop(f);
        let mut j = Journal::open(&dir).unwrap();
        j.commit(&Record::End {
            state: "done".into(),
        })
        .unwrap();
        let r = Replay::load(&p).unwrap();
        assert_eq!(r.spec, Some(spec));
        assert_eq!(r.readings.len(), 3);
        assert_eq!(r.segments_done, 1);
        assert_eq!(r.end.as_deref(), Some("done"));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
