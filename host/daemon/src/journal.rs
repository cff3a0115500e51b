//! The per-job journal: records appended to `<data_dir>/jobs/<id>/journal.jsonl`, fsync'd
//! in small batches. Replaying it after a crash restores the job (phase, depth rows, plan,
//! finished segments, every reading) so `Resume` continues without re-measuring.
//!
//! Each record is one line, `<crc> <json>\n`, where `<crc>` is the CRC-32/ISO-HDLC of the
//! JSON bytes as 8 lower-case hex digits. A torn or damaged record (a crash mid-write, a
//! flipped bit on disk) fails its check and is skipped and counted, never a panic, and never
//! takes the records after it along: the reader resynchronises at the next line, and a
//! record whose newline was damaged is recovered from the merged line. Readings carry their
//! index, so the readings after a lost one keep theirs. Lines without a CRC (a journal of an
//! older daemon) are still read.

use std::fs::{File, OpenOptions};
use std::io::{self, Write};
use std::path::{Path, PathBuf};

use std::collections::BTreeMap;

use crc::{Crc, CRC_32_ISO_HDLC};
use serde::{Deserialize, Serialize};

use apache_analysis::planning::{Reading, Segment, Window};

/// The record checksum (the zlib CRC-32, as the serial framing uses).
const CRC: Crc<u32> = Crc::<u32>::new(&CRC_32_ISO_HDLC);

/// Length of a record's prefix: 8 hex digits and a space.
const PREFIX: usize = 9;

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
    /// The head's pose in the world when the job began (`None` in journals of older
    /// daemons: the configuration's `[head]` then), so a job resumed after the head was
    /// reconfigured keeps its own inspection point.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub head: Option<crate::config::HeadGeometry>,
}

/// How a job's depth map was made: which source, how long each part took.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DepthParts {
    /// `"camera"`, `"lrf"` or `"camera+lrf"`.
    pub source: String,
    /// Camera part: slews, settling and frames, s.
    pub camera_time_s: f64,
    /// LRF part: the rows swept, s.
    pub lrf_time_s: f64,
    /// Camera poses flown.
    pub poses: usize,
    /// Frames fused.
    pub frames: usize,
    /// Cells ranged by the camera.
    pub camera_cells: usize,
    /// LRF rows swept (whole rows or gap spans).
    pub lrf_rows: usize,
    /// Cells ranged by the LRF.
    pub lrf_cells: usize,
    /// Cells the camera could not range before the LRF part.
    pub gap_cells: usize,
}

/// A fine raster the refiner asked for: the reading whose excess triggered it and the centre
/// it was flown around. Journaled with the splice that put the raster into the plan, so a
/// resumed job knows both or neither.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Refined {
    /// Journal index of the triggering reading.
    pub reading: u32,
    /// Centre of the fine raster, `[pan, tilt]` degrees.
    pub center_deg: [f64; 2],
    /// Risk level of the line the trigger was read on (it sizes the raster); absent in
    /// journals of older daemons, taken as low.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub risk: Option<apache_analysis::planning::Risk>,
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
    /// The depth camera's frames at one pose were fused; the cells they filled.
    DepthFrame {
        /// Index of the pose in the job's list of camera poses.
        pose: usize,
        /// The camera's field of view (horizontal, vertical), degrees.
        fov_deg: [f64; 2],
        /// Frames fused there.
        frames: usize,
        /// `(col, row, range_m)` of every filled cell.
        cells: Vec<(usize, usize, f64)>,
    },
    /// How the depth map was made (written just before [`Record::DepthDone`]).
    DepthParts {
        /// The parts.
        parts: DepthParts,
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
        /// The refinements this splice flies (none in journals of older daemons and in
        /// splices of resumed sweeps).
        #[serde(default, skip_serializing_if = "Vec::is_empty")]
        refined: Vec<Refined>,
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
        let line = encode(r);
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

/// One record as a journal line: `<crc> <json>\n`.
pub fn encode(r: &Record) -> Vec<u8> {
    // A `Record` always serialises (plain data, string keys); an empty body would be caught
    // by the reader as a damaged record rather than lost silently.
    let json = serde_json::to_vec(r).unwrap_or_default();
    let mut line = Vec::with_capacity(json.len() + PREFIX + 1);
    line.extend_from_slice(format!("{:08x} ", CRC.checksum(&json)).as_bytes());
    line.extend_from_slice(&json);
    line.push(b'\n');
    line
}

/// Decodes one line (without its newline): a checked record, or a legacy record without a
/// CRC. `None` when the line is damaged.
fn decode(line: &[u8]) -> Option<Record> {
    if line.first() == Some(&b'{') {
        return serde_json::from_slice(line).ok();
    }
    let (prefix, json) = (line.get(..PREFIX)?, line.get(PREFIX..)?);
    let hex = std::str::from_utf8(prefix.get(..8)?).ok()?;
    if prefix.get(8) != Some(&b' ') || !hex.bytes().all(|b| b.is_ascii_hexdigit()) {
        return None;
    }
    let crc = u32::from_str_radix(hex, 16).ok()?;
    if hex.bytes().any(|b| b.is_ascii_uppercase()) || CRC.checksum(json) != crc {
        return None;
    }
    serde_json::from_slice(json).ok()
}

/// Whether `bytes` starts like a checked record: 8 lower-case hex digits, a space, `{`.
fn starts_like_record(bytes: &[u8]) -> bool {
    bytes.len() > PREFIX
        && bytes
            .iter()
            .take(8)
            .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(b))
        && bytes.get(8) == Some(&b' ')
        && bytes.get(PREFIX) == Some(&b'{')
}

/// Splits a damaged line that is really several records whose newline was damaged: a record
/// ends with `}` right before the damaged byte, and the next one starts right after it.
/// Returns the records recovered and whether a damaged part remained.
fn recover_merged(line: &[u8]) -> (Vec<Record>, bool) {
    let mut out = Vec::new();
    let mut rest = line;
    'pieces: loop {
        if let Some(r) = decode(rest) {
            out.push(r);
            return (out, false);
        }
        // The last record of the file with its newline damaged.
        if let Some(r) = rest.split_last().and_then(|(_, body)| decode(body)) {
            out.push(r);
            return (out, false);
        }
        // Only positions that look like a record boundary are checked, so a long damaged line
        // costs a few checksums, not one per byte.
        for k in PREFIX + 2..rest.len() {
            let boundary =
                rest.get(k - 1) == Some(&b'}') && rest.get(k + 1..).is_some_and(starts_like_record);
            if !boundary {
                continue;
            }
            if let (Some(r), Some(next)) = (rest.get(..k).and_then(decode), rest.get(k + 1..)) {
                out.push(r);
                rest = next;
                continue 'pieces;
            }
        }
        return (out, true);
    }
}

/// The well-formed records of a journal and how many damaged lines were skipped.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Records {
    /// The records, in file order.
    pub records: Vec<Record>,
    /// Lines that failed their check (torn or damaged) and were skipped.
    pub skipped: usize,
}

/// Reads every well-formed record of a journal; damaged lines are skipped with a warning and
/// counted.
pub fn read(path: &Path) -> io::Result<Records> {
    let bytes = std::fs::read(path)?;
    Ok(parse(&bytes, &path.display().to_string()))
}

/// The records of a journal's bytes (`file` names it in warnings).
pub fn parse(bytes: &[u8], file: &str) -> Records {
    let mut out = Records::default();
    for (n, line) in bytes.split(|b| *b == b'\n').enumerate() {
        if line.iter().all(u8::is_ascii_whitespace) {
            continue;
        }
        if let Some(r) = decode(line) {
            out.records.push(r);
            continue;
        }
        let (recovered, damaged) = recover_merged(line);
        if damaged {
            tracing::warn!(file, line = n + 1, "skipping a damaged journal record");
            out.skipped += 1;
        }
        if !recovered.is_empty() {
            tracing::warn!(
                file,
                line = n + 1,
                records = recovered.len(),
                "records recovered from a line with a damaged newline"
            );
            out.records.extend(recovered);
        }
    }
    out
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
    /// Camera poses whose frames were fused.
    pub depth_frames: Vec<usize>,
    /// The cells the camera filled (also in `depth_cells`).
    pub camera_cells: Vec<(usize, usize, f64)>,
    /// The camera's field of view, from its first fused frames.
    pub camera_fov_deg: Option<[f64; 2]>,
    /// Frames fused at those poses.
    pub camera_frames: usize,
    /// How the depth map was made, if the depth scan finished.
    pub depth_parts: Option<DepthParts>,
    /// The plan with every splice applied.
    pub segments: Option<Vec<Segment>>,
    /// Planned time of the original plan, s.
    pub planned_time_s: f64,
    /// Segments `0..segments_done` were flown completely.
    pub segments_done: usize,
    /// Every journaled reading, in index order (an index whose record was lost is missing).
    pub readings: Vec<Reading>,
    /// The journal index of each of `readings`.
    pub reading_indices: Vec<u32>,
    /// The refinements spliced into the plan, in the order they were asked for.
    pub refined: Vec<Refined>,
    /// The index the next reading takes: one past the highest journaled index, so a reading
    /// taken after a lost record never reuses a surviving index.
    pub next_reading_index: u32,
    /// Damaged records skipped while reading the journal.
    pub skipped_records: usize,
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
        let mut readings = BTreeMap::new();
        for rec in records {
            match rec {
                Record::Start { spec } => r.spec = Some((**spec).clone()),
                Record::Phase { phase } => r.phase = Some(phase.clone()),
                Record::DepthRow { row, cells } => {
                    r.depth_rows.push(*row);
                    r.depth_cells.extend_from_slice(cells);
                }
                Record::DepthFrame {
                    pose,
                    fov_deg,
                    frames,
                    cells,
                } => {
                    r.depth_frames.push(*pose);
                    r.camera_frames += frames;
                    r.depth_cells.extend_from_slice(cells);
                    r.camera_cells.extend_from_slice(cells);
                    r.camera_fov_deg.get_or_insert(*fov_deg);
                }
                Record::DepthParts { parts } => r.depth_parts = Some(parts.clone()),
                Record::DepthDone { time_s } => r.depth_time_s = Some(*time_s),
                Record::Plan {
                    segments,
                    planned_time_s,
                } => {
                    r.segments = Some(segments.clone());
                    r.planned_time_s = *planned_time_s;
                    r.segments_done = 0;
                }
                Record::Splice {
                    at,
                    remove,
                    insert,
                    refined,
                } => {
                    r.refined.extend_from_slice(refined);
                    if let Some(s) = r.segments.as_mut() {
                        let at = (*at).min(s.len());
                        // Saturating: a damaged count must not wrap (or panic) the range.
                        let end = at.saturating_add(*remove).min(s.len());
                        s.splice(at..end, insert.iter().copied());
                    }
                }
                Record::SegmentDone { index } => {
                    r.segments_done = r.segments_done.max(index.saturating_add(1));
                }
                Record::Reading { index, reading } => {
                    // Keyed by index: a duplicate (a batch written twice) keeps the first.
                    readings.entry(*index).or_insert(*reading);
                }
                Record::ScanTime { time_s } => r.scan_time_s = *time_s,
                Record::Fault { detail } => r.faults.push(detail.clone()),
                Record::End { state } => r.end = Some(state.clone()),
            }
        }
        r.next_reading_index = readings
            .keys()
            .next_back()
            .map_or(0, |i| i.saturating_add(1));
        r.reading_indices = readings.keys().copied().collect();
        r.readings = readings.into_values().collect();
        r
    }

    /// Reads and folds a journal file.
    pub fn load(path: &Path) -> io::Result<Self> {
        let read = read(path)?;
        let mut r = Self::from_records(&read.records);
        r.skipped_records = read.skipped;
        Ok(r)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_reading_record_without_context_still_parses() {
        // As written before readings carried the LRF range and the RMLD's status.
        let line =
            br#"{"t":"reading","index":4,"time_s":0.5,"pan_deg":1.5,"tilt_deg":-2.0,"ppm_m":9.5}"#;
        let Some(Record::Reading { index, reading }) = decode(line) else {
            panic!("not read");
        };
        assert_eq!(index, 4);
        assert_eq!(reading, Reading::at(0.5, 1.5, -2.0, 9.5));
        assert_eq!(
            (reading.range_m, reading.rmld_status, reading.reflection_pct),
            (None, 0, 0)
        );
    }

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
            head: None,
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
            let reading = Reading::at(i as f64, 0.0, 0.0, 5.0);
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

    /// A journal with one record of every kind that matters to a resume.
    fn sample_records() -> Vec<Record> {
        let spec = JobSpec {
            job_id: 7,
            kind: JobKind::Raster {
                spacing_deg: 1.0,
                velocity_deg_s: 10.0,
            },
            window: Window {
                pan_deg: [-2.0, 2.0],
                tilt_deg: [-1.0, 1.0],
            },
            depth_step_deg: 1.0,
            planner: Default::default(),
            head: None,
        };
        let mut v = vec![
            Record::Start {
                spec: Box::new(spec),
            },
            Record::Phase {
                phase: "gas_scan".into(),
            },
            Record::Plan {
                segments: vec![
                    Segment::Slew { to: [-2.0, -1.0] },
                    Segment::Slew { to: [2.0, 1.0] },
                ],
                planned_time_s: 4.5,
            },
        ];
        for i in 0..4u32 {
            v.push(Record::Reading {
                index: i,
                reading: Reading::at(
                    f64::from(i) * 0.1,
                    f64::from(i) - 2.0,
                    -1.0,
                    3.5 + f64::from(i),
                ),
            });
        }
        v.push(Record::SegmentDone { index: 0 });
        v.push(Record::End {
            state: "done".into(),
        });
        v
    }

    /// Damaging any one byte of a journal loses at most the record that byte belongs to:
    /// every other record, and the readings after a lost one with their indices, survive.
    #[test]
    fn one_damaged_byte_loses_only_its_record() {
        let records = sample_records();
        let lines: Vec<Vec<u8>> = records.iter().map(encode).collect();
        let bytes: Vec<u8> = lines.concat();
        // Which record each byte belongs to (its newline included).
        let owner: Vec<usize> = lines
            .iter()
            .enumerate()
            .flat_map(|(i, l)| std::iter::repeat_n(i, l.len()))
            .collect();
        assert_eq!(parse(&bytes, "test").records, records);
        for pos in 0..bytes.len() {
            for damage in [|b: u8| b ^ 0x01, |b: u8| b ^ 0x80, |_| b'\n', |_| b'{'] {
                let mut bad = bytes.clone();
                bad[pos] = damage(bad[pos]);
                if bad[pos] == bytes[pos] {
                    continue;
                }
                let got = parse(&bad, "test").records;
                let lost = owner[pos];
                let without: Vec<Record> = records
                    .iter()
                    .enumerate()
                    .filter(|(i, _)| *i != lost)
                    .map(|(_, r)| r.clone())
                    .collect();
                assert!(
                    got == records || got == without,
                    "byte {pos} (record {lost}) damaged: got {} records",
                    got.len()
                );
                let replay = Replay::from_records(&got);
                let readings = replay.readings.len();
                assert!(readings >= 3, "byte {pos}: {readings} readings");
                let last_reading_lost =
                    matches!(records[lost], Record::Reading { index: 3, .. }) && got != records;
                let next = if last_reading_lost { 3 } else { 4 };
                assert_eq!(replay.next_reading_index, next, "byte {pos}");
            }
        }
    }

    #[test]
    fn a_lost_reading_keeps_the_indices_after_it() {
        let mut records = sample_records();
        records.retain(|r| !matches!(r, Record::Reading { index: 1, .. }));
        let replay = Replay::from_records(&records);
        let pans: Vec<f64> = replay.readings.iter().map(|r| r.pan_deg).collect();
        assert_eq!(pans, vec![-2.0, 0.0, 1.0]);
        assert_eq!(replay.next_reading_index, 4);
    }

    #[test]
    fn legacy_lines_without_a_crc_are_read() {
        let r = Record::Phase {
            phase: "planning".into(),
        };
        let mut text = serde_json::to_vec(&r).unwrap();
        text.push(b'\n');
        text.extend(encode(&Record::End {
            state: "done".into(),
        }));
        let got = parse(&text, "test");
        assert_eq!(got.records.len(), 2);
        assert_eq!(got.skipped, 0);
    }
}
