//! Reading a job's `recording.mcap` back: its channels, the readings, poses and the replay's
//! inputs; [`Recording::replay`] rebuilds the gas image and the report with the very
//! function the daemon uses ([`crate::report::build`]).

use std::collections::BTreeMap;
use std::path::Path;

use apache_analysis::planning::{DepthGrid, GasImage, Reading};
use foxglove::messages::FrameTransforms;
use foxglove::Decode;
use serde::Deserialize;

pub use super::scene::{frames, pose_of, topics};
use crate::report::{Report, ReportInputs};

/// Errors of reading a recording.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not a readable MCAP.
    #[error("not a readable MCAP file: {0}")]
    Mcap(#[from] mcap::McapError),
    /// A message on one of the job's topics does not decode.
    #[error("{topic}: message {index} does not decode: {detail}")]
    Message {
        /// Its topic.
        topic: String,
        /// Its number on the topic.
        index: usize,
        /// Why.
        detail: String,
    },
    /// Something the replay needs is missing.
    #[error("the recording has no {0} (not a whole job's recording?)")]
    Missing(&'static str),
}

/// One channel of a recording.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelInfo {
    /// Topic.
    pub topic: String,
    /// Schema name (`foxglove.PointCloud`, `apache.Reading`, ...).
    pub schema: String,
    /// Schema encoding (`protobuf`, `jsonschema`).
    pub schema_encoding: String,
    /// Message encoding (`protobuf`, `json`).
    pub message_encoding: String,
    /// Messages on it.
    pub messages: usize,
}

/// A `/apache/reading` record.
#[derive(Debug, Deserialize)]
struct ReadingRecord {
    index: u32,
    #[serde(flatten)]
    reading: Reading,
}

/// What a recording holds.
#[derive(Debug, Clone)]
pub struct Recording {
    /// Its channels by topic.
    pub channels: BTreeMap<String, ChannelInfo>,
    /// The readings with their journal indices, in the order recorded.
    pub readings: Vec<(u32, Reading)>,
    /// The PTU poses of `/tf` (pan, tilt degrees) with their log times (ns).
    pub poses: Vec<(u64, [f64; 2])>,
    /// The `/apache/job` record (the job's specification and the head), if recorded.
    pub job: Option<serde_json::Value>,
    /// The depth the gas image was placed with: `None` if not recorded, `Some(None)` if the
    /// job knew none.
    pub depth: Option<Option<DepthGrid>>,
    /// What the report was built from, if recorded.
    pub outcome: Option<ReportInputs>,
}

fn decode_json<T: for<'de> Deserialize<'de>>(
    topic: &str,
    index: usize,
    data: &[u8],
) -> Result<T, ReadError> {
    serde_json::from_slice(data).map_err(|e| ReadError::Message {
        topic: topic.into(),
        index,
        detail: e.to_string(),
    })
}

impl Recording {
    /// Reads the recording at `path`.
    pub fn read(path: &Path) -> Result<Self, ReadError> {
        let bytes = std::fs::read(path).map_err(|source| ReadError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_bytes(&bytes)
    }

    /// Reads a recording from its bytes.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, ReadError> {
        let mut rec = Recording {
            channels: BTreeMap::new(),
            readings: Vec::new(),
            poses: Vec::new(),
            job: None,
            depth: None,
            outcome: None,
        };
        for m in mcap::MessageStream::new(bytes)? {
            let m = m?;
            let topic = m.channel.topic.as_str();
            let info = rec
                .channels
                .entry(topic.to_string())
                .or_insert_with(|| ChannelInfo {
                    topic: topic.to_string(),
                    schema: m
                        .channel
                        .schema
                        .as_ref()
                        .map(|s| s.name.clone())
                        .unwrap_or_default(),
                    schema_encoding: m
                        .channel
                        .schema
                        .as_ref()
                        .map(|s| s.encoding.clone())
                        .unwrap_or_default(),
                    message_encoding: m.channel.message_encoding.clone(),
                    messages: 0,
                });
            let index = info.messages;
            info.messages = info.messages.saturating_add(1);
            let data: &[u8] = &m.data;
            match topic {
                topics::READING => {
                    let r: ReadingRecord = decode_json(topic, index, data)?;
                    rec.readings.push((r.index, r.reading));
                }
                topics::TF => {
                    let t = FrameTransforms::decode(data).map_err(|e| ReadError::Message {
                        topic: topic.into(),
                        index,
                        detail: e.to_string(),
                    })?;
                    if let Some(p) = pose_of(&t) {
                        rec.poses.push((m.log_time, p));
                    }
                }
                topics::JOB => rec.job = Some(decode_json(topic, index, data)?),
                topics::DEPTH => rec.depth = Some(decode_json(topic, index, data)?),
                topics::OUTCOME => rec.outcome = Some(decode_json(topic, index, data)?),
                _ => {}
            }
        }
        Ok(rec)
    }

    /// The readings in journal order (as readings.jsonl lists them).
    pub fn readings_in_order(&self) -> Vec<Reading> {
        let mut v = self.readings.clone();
        v.sort_by_key(|(i, _)| *i);
        v.into_iter().map(|(_, r)| r).collect()
    }

    /// Rebuilds the gas image and the report from the recording alone.
    pub fn replay(&self) -> Result<(GasImage, Report), ReadError> {
        let inputs = self
            .outcome
            .as_ref()
            .ok_or(ReadError::Missing(topics::OUTCOME))?;
        let depth = self
            .depth
            .as_ref()
            .ok_or(ReadError::Missing(topics::DEPTH))?;
        Ok(crate::report::build(
            inputs,
            &self.readings_in_order(),
            depth.as_ref(),
        ))
    }
}
