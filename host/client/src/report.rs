//! `report.json`: what a job found, written by the daemon into `<data_dir>/jobs/<id>/` and
//! fetched over the planner link (`GetReport` with `ReportPart::Json`).
//!
//! One definition for every reader and writer: the daemon serialises [`Report`], `apache-ctl`
//! and the demo deserialise it. Keys are a contract (see `docs/contracts.md`): new keys may be
//! added, none renamed. Readers accept reports without the optional keys, so a report from an
//! older daemon still parses.

use serde::{Deserialize, Serialize};

/// One leak (world-frame position where the depth is known).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReportLeak {
    /// Pan of the peak, degrees.
    pub pan_deg: f64,
    /// Tilt of the peak, degrees.
    pub tilt_deg: f64,
    /// World position, m; `null` where no depth is known.
    pub position_m: Option<[f64; 3]>,
    /// Peak column above background, ppm·m.
    pub peak_ppm_m: f64,
    /// Excess integrated over the source's pixels of the gas image, ppm·m·deg².
    #[serde(default)]
    pub integrated_ppm_m_deg2: f64,
    /// Evidence of the source in σ of the RMLD noise model.
    #[serde(default)]
    pub significance_sigma: f64,
    /// Significant readings clustered into this source.
    #[serde(default)]
    pub readings: usize,
    /// 1-σ uncertainty of `pan_deg`/`tilt_deg`, degrees.
    #[serde(default)]
    pub uncertainty_deg: f64,
    /// Where along the beam the source may be, `[near, far]` m from the head; `null` without
    /// depth.
    #[serde(default)]
    pub range_m: Option<[f64; 2]>,
    /// 1-σ uncertainty of `position_m` across the beam, m.
    #[serde(default)]
    pub position_sigma_m: Option<f64>,
    /// No surface or pipe within the footprint explains the source: the gas may be anywhere
    /// in `range_m` and `position_m` is `null`.
    #[serde(default)]
    pub ambiguous: bool,
    /// Found (or confirmed) by a fine raster flown around a significant excess on a coarse
    /// line.
    #[serde(default)]
    pub from_refinement: bool,
}

/// A fine raster flown around a significant excess in a medium or low region.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReportRefinement {
    /// Where the excess was, `[pan, tilt]` degrees.
    pub center_deg: [f64; 2],
    /// Whether a leak was found within the fine raster (else the excess was cleared).
    pub confirmed: bool,
}

/// A leak of this job triangulated with beams of earlier jobs taken from other head poses
/// (inspection points): where the beams towards it cross, in the world frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReportTriangulated {
    /// Index of the leak in `leaks`.
    pub leak: usize,
    /// The least-squares point closest to the beams, world frame, m.
    pub position_m: [f64; 3],
    /// 1-σ uncertainty of `position_m` along its worst direction, m.
    pub sigma_m: f64,
    /// The jobs whose beams were used, this job first.
    pub jobs: Vec<u32>,
    /// Largest distance between `position_m` and one of the beams, m.
    pub miss_m: f64,
    /// Largest angle between two of the beams, degrees.
    #[serde(default)]
    pub angle_deg: f64,
    /// Largest distance between two of the head positions, m.
    #[serde(default)]
    pub baseline_m: f64,
}

/// Coverage of one scanned region: the gaps between sampled footprints and the smallest
/// plume sure to be sampled at least once.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReportCoverage {
    /// Index of the region (as in `regions`; a raster job has one).
    pub region: usize,
    /// `"high"`, `"medium"` or `"low"`.
    pub risk: String,
    /// Line spacing, degrees.
    pub spacing_deg: f64,
    /// Distance between readings along a line (velocity / RMLD rate), degrees.
    pub sample_step_deg: f64,
    /// Beam full angle, degrees.
    pub beam_deg: f64,
    /// Largest gap between footprints across the lines, degrees.
    pub gap_across_deg: f64,
    /// Largest gap between footprints along a line, degrees.
    pub gap_along_deg: f64,
    /// Smallest plume diameter guaranteed to be sampled, degrees.
    pub min_plume_deg: f64,
    /// Median range of the region, m (`null` without depth).
    pub range_m: Option<f64>,
    /// `min_plume_deg` at `range_m`, m.
    pub min_plume_m: Option<f64>,
}

/// One risk region of a risk-based plan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReportRegion {
    /// `"high"`, `"medium"` or `"low"`.
    pub risk: String,
    /// Line spacing, degrees.
    pub spacing_deg: f64,
    /// Sweep velocity, degrees per second.
    pub velocity_deg_s: f64,
    /// Area, square degrees.
    pub area_deg2: f64,
    /// Grid cells of the region.
    #[serde(default)]
    pub cells: usize,
}

/// The inspected window, degrees in the head frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ReportWindow {
    /// `[min, max]` pan.
    pub pan_deg: [f64; 2],
    /// `[min, max]` tilt.
    pub tilt_deg: [f64; 2],
}

/// Where the head stood for a job, world frame: the pose its leaks' world positions and
/// beams are taken from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ReportHead {
    /// Position of the pan/tilt axes' intersection, m.
    pub position_m: [f64; 3],
    /// World heading of pan = 0, degrees.
    pub yaw_deg: f64,
}

/// How a risk job's depth map was made.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ReportDepth {
    /// `"camera"`, `"lrf"` or `"camera+lrf"` (camera frames, LRF rows for their gaps).
    pub source: String,
    /// Camera part: slews to the poses, settling, frames, s.
    pub camera_time_s: f64,
    /// LRF part: the rows swept, s.
    pub lrf_time_s: f64,
    /// Camera poses flown.
    pub poses: usize,
    /// Camera frames fused.
    pub frames: usize,
    /// Grid cells ranged by the camera.
    pub camera_cells: usize,
    /// LRF rows swept (whole rows, or the spans of a row the camera left without range).
    pub lrf_rows: usize,
    /// Grid cells ranged by the LRF.
    pub lrf_cells: usize,
    /// Grid cells without a range before the LRF part.
    pub gap_cells: usize,
}

/// `report.json` of one job.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// The job.
    pub job_id: u32,
    /// `"raster"`, `"risk"` or `"confirm"`.
    pub strategy: String,
    /// `"done"` when the job completed; `"aborted"`, `"failed"`, ... otherwise.
    pub state: String,
    /// Gas scan time: first motion to last reading, s.
    pub scan_time_s: f64,
    /// The depth scan the risk strategy needs first, s (0 for other jobs).
    #[serde(default)]
    pub depth_scan_time_s: f64,
    /// How the depth map was made (risk jobs): source and the time of each part.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth: Option<ReportDepth>,
    /// The plan's estimated time, s.
    #[serde(default)]
    pub planned_time_s: f64,
    /// RMLD readings taken.
    pub samples: usize,
    /// Leaks found.
    #[serde(default)]
    pub leaks: Vec<ReportLeak>,
    /// Risk regions (risk jobs).
    #[serde(default)]
    pub regions: Vec<ReportRegion>,
    /// The window inspected.
    pub window: ReportWindow,
    /// Where the head stood (the `[head]` of the daemon, or the job's own pose); absent in
    /// reports of older daemons.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub head: Option<ReportHead>,
    /// Faults met during the job, and products that could not be written.
    #[serde(default)]
    pub faults: Vec<String>,
    /// Segments flown.
    #[serde(default)]
    pub segments_done: usize,
    /// Segments in the (refined) plan.
    #[serde(default)]
    pub segments_total: usize,
    /// Coverage per scanned region.
    #[serde(default)]
    pub coverage: Vec<ReportCoverage>,
    /// Fine rasters flown around significant excesses (adaptive risk jobs).
    #[serde(default)]
    pub refinements: Vec<ReportRefinement>,
    /// Leaks also seen from other head poses by earlier jobs, triangulated.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub triangulated: Vec<ReportTriangulated>,
    /// Confirm jobs: whether a leak was confirmed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub confirmed: Option<bool>,
    /// Confirm jobs: the highest excess column seen, ppm·m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub peak_ppm_m: Option<f64>,
    /// Confirm jobs: the centre asked for, `[pan, tilt]` degrees.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub center_deg: Option<[f64; 2]>,
    /// Risk jobs: why the raster over the window was flown instead of the risk plan (the
    /// risk plan would have taken longer), as `apache-head plan --json` gives it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fallback: Option<String>,
}

impl Report {
    /// Parses a report from its JSON bytes.
    pub fn from_json(bytes: &[u8]) -> Result<Self, serde_json::Error> {
        serde_json::from_slice(bytes)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_minimal_report_parses_and_round_trips() {
        let text = r#"{"job_id": 3, "strategy": "raster", "state": "done", "scan_time_s": 12.5,
            "samples": 10, "window": {"pan_deg": [-1, 1], "tilt_deg": [-2, 2]},
            "unknown_key": 1}"#;
        let r = Report::from_json(text.as_bytes()).unwrap();
        assert_eq!((r.job_id, r.samples, r.leaks.len()), (3, 10, 0));
        assert_eq!(r.confirmed, None);
        let again = Report::from_json(&serde_json::to_vec(&r).unwrap()).unwrap();
        assert_eq!(again, r);
        assert!(!serde_json::to_string(&r).unwrap().contains("confirmed"));
    }

    #[test]
    fn a_report_without_required_keys_is_an_error() {
        assert!(Report::from_json(br#"{"job_id": 3}"#).is_err());
        assert!(Report::from_json(b"not json").is_err());
    }
}
