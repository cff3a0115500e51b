//! The thermal "leak suspected" candidates file: written by `apache-head project
//! --candidates` (and inside the demo's JSON), read by `apache-ctl confirm --candidates`.

use std::path::Path;

use serde::{Deserialize, Serialize};

/// One candidate: where to point a confirming gas scan (head frame).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Candidate {
    /// Pan towards the cold spot, degrees (positive left).
    pub pan_deg: f64,
    /// Tilt towards the cold spot, degrees (positive up).
    pub tilt_deg: f64,
    /// Position of the cold spot in the head frame, m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub position_head_m: Option<[f64; 3]>,
    /// Peak temperature deficit below the surrounding surface, K.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delta_k: Option<f64>,
    /// Cold-spot area, depth pixels.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub area_px: Option<usize>,
}

/// The candidates file: `{"frame": "head", "candidates": [...]}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CandidatesFile {
    /// The frame of the angles and positions; always `"head"`.
    pub frame: String,
    /// The candidates, strongest first.
    pub candidates: Vec<Candidate>,
}

/// Why a candidates file could not be read.
#[derive(Debug, thiserror::Error)]
pub enum CandidatesError {
    /// The file could not be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not JSON, or not in any accepted shape.
    #[error("{path}: {why}")]
    Format {
        /// The file.
        path: String,
        /// What is wrong.
        why: String,
    },
}

impl CandidatesFile {
    /// A file in the head frame.
    pub fn new(candidates: Vec<Candidate>) -> Self {
        Self {
            frame: "head".to_owned(),
            candidates,
        }
    }

    /// Parses the candidates from JSON in any of the shapes the tools write: this file, the
    /// demo's JSON (its `thermal.candidates`), or a bare array of candidates. Every candidate
    /// must have a finite `pan_deg` and `tilt_deg`.
    pub fn parse(text: &str) -> Result<Self, String> {
        let v: serde_json::Value =
            serde_json::from_str(text).map_err(|e| format!("not JSON: {e}"))?;
        if let Some(frame) = v.get("frame").and_then(|f| f.as_str()) {
            if frame != "head" {
                return Err(format!("frame {frame:?}: only \"head\" is understood"));
            }
        }
        let list = v
            .get("candidates")
            .or_else(|| v.get("thermal").and_then(|t| t.get("candidates")))
            .unwrap_or(&v);
        if !list.is_array() {
            return Err("no `candidates` array".to_owned());
        }
        let candidates: Vec<Candidate> =
            serde_json::from_value(list.clone()).map_err(|e| format!("bad candidate: {e}"))?;
        for (i, c) in candidates.iter().enumerate() {
            if !(c.pan_deg.is_finite() && c.tilt_deg.is_finite()) {
                return Err(format!("candidate {i} lacks a finite pan_deg / tilt_deg"));
            }
        }
        Ok(Self::new(candidates))
    }

    /// Reads and parses a file (see [`CandidatesFile::parse`]).
    pub fn read(path: &Path) -> Result<Self, CandidatesError> {
        let text = std::fs::read_to_string(path).map_err(|source| CandidatesError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::parse(&text).map_err(|why| CandidatesError::Format {
            path: path.display().to_string(),
            why,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_written_shape_is_accepted() {
        let project = r#"{"frame": "head", "candidates": [{"pan_deg": -2.5, "tilt_deg": -4.0, "delta_k": 3.0}]}"#;
        let f = CandidatesFile::parse(project).unwrap();
        assert_eq!(f.candidates.len(), 1);
        assert_eq!(f.candidates[0].delta_k, Some(3.0));
        let demo = r#"{"scene": "x", "thermal": {"candidates": [{"pan_deg": 1, "tilt_deg": 2}, {"pan_deg": 3, "tilt_deg": 4}]}}"#;
        assert_eq!(CandidatesFile::parse(demo).unwrap().candidates.len(), 2);
        assert!(CandidatesFile::parse("[]").unwrap().candidates.is_empty());
        let again = serde_json::to_string(&f).unwrap();
        assert_eq!(CandidatesFile::parse(&again).unwrap(), f);
    }

    #[test]
    fn malformed_files_are_errors() {
        for text in [
            r#"{"leaks": []}"#,
            r#"{"candidates": [{"pan_deg": 1}]}"#,
            r#"{"candidates": [{"pan_deg": "x", "tilt_deg": 1}]}"#,
            r#"{"frame": "world", "candidates": []}"#,
            "pan 1 tilt 2",
        ] {
            assert!(CandidatesFile::parse(text).is_err(), "{text}");
        }
        assert!(CandidatesFile::read(Path::new("/nonexistent/c.json")).is_err());
    }
}
