//! Surface labels per depth pixel from the planning segmentation (no ground-truth label
//! image needed): the depth image becomes head-frame points, a subsample of them is binned
//! into a pan/tilt grid and segmented into planes and cylinders by
//! [`crate::planning::segment::segment_cloud`], and every depth pixel takes the label of the
//! nearest segmented sample around it, so the leak detector can tell pipe pixels apart.
//!
//! Why a subsample: the segmentation's cost grows with the points, and a 640x480 depth
//! image holds 300k of them, far more than the pipes need; every second pixel in each
//! direction still puts a 4 cm pipe at 5 m about 4 samples across. A pixel copies a sample's
//! label only when their 3-D points lie within [`SegmentLabelOptions::max_gap_m`], so labels
//! never bleed across a depth jump (a pipe's silhouette against the wall behind it).
//!
//! Segmentation labels cylinders [`LABEL_PIPE`] and planes [`LABEL_PLANE`]; it has no notion
//! of boxes, whose faces come out as planes (or unlabelled). Nothing here panics on any input.

use nalgebra::{Matrix4, Vector4};
use thiserror::Error;

use super::camera::{CameraError, CameraModel};
use super::images::DepthImage;
use super::leak::{LABEL_NONE, LABEL_PIPE, LABEL_PLANE};
use crate::planning::cloud::grid_from_points;
use crate::planning::segment::{segment_cloud, Label};
use crate::planning::{PlanError, PlannerConfig};

/// Settings of [`labels_from_points`] and [`labels_from_depth`].
#[derive(Debug, Clone, PartialEq)]
pub struct SegmentLabelOptions {
    /// Every `stride`-th pixel in each direction is segmented (1 = all).
    pub stride: usize,
    /// Pan/tilt grid step of the segmentation, degrees; `None` takes twice the angular
    /// pitch of adjacent samples.
    pub step_deg: Option<f64>,
    /// A pixel takes a sample's label only when their points are at most this far apart, m.
    pub max_gap_m: f64,
    /// Segmentation settings (range limits, plane and cylinder RANSAC).
    pub planner: PlannerConfig,
}

impl Default for SegmentLabelOptions {
    fn default() -> Self {
        Self {
            stride: 2,
            step_deg: None,
            max_gap_m: 0.03,
            planner: PlannerConfig {
                // An RGB-D camera sees from 0.4 m on; the RMLD's minimum range is not ours.
                min_range_m: 0.3,
                ..PlannerConfig::default()
            },
        }
    }
}

/// Errors of the segmentation labelling.
#[derive(Debug, Error)]
pub enum LabelError {
    /// The point slice does not match `width * height`.
    #[error("{len} points for a {width}x{height} image")]
    Size {
        /// Points given.
        len: usize,
        /// Image width.
        width: u32,
        /// Image height.
        height: u32,
    },
    /// The depth camera model does not fit the depth image or cannot back-project.
    #[error("depth camera: {0}")]
    Camera(String),
    /// Nonsensical options.
    #[error("invalid option: {0}")]
    Options(String),
    /// The segmentation grid could not be built (e.g. too many cells).
    #[error("segmentation grid: {0}")]
    Grid(#[from] PlanError),
}

impl From<CameraError> for LabelError {
    fn from(e: CameraError) -> Self {
        LabelError::Camera(e.to_string())
    }
}

/// What the labelling found, besides the labels.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LabelSummary {
    /// Points handed to the segmentation.
    pub samples: usize,
    /// Planes found.
    pub planes: usize,
    /// Cylinders found.
    pub cylinders: usize,
}

/// Head-frame point of every depth pixel (NaN where the depth is 0), from the depth camera
/// model and `pose_head` (`p_head = pose_head · p_camera`).
pub fn head_points(
    depth: &DepthImage,
    camera: &CameraModel,
    pose_head: &Matrix4<f64>,
) -> Result<Vec<[f32; 3]>, LabelError> {
    if (camera.width, camera.height) != (depth.width, depth.height) {
        return Err(LabelError::Camera(format!(
            "camera is {}x{}, depth image {}x{}",
            camera.width, camera.height, depth.width, depth.height
        )));
    }
    let rays = camera.ray_table()?;
    Ok(depth
        .data
        .iter()
        .zip(&rays)
        .map(|(&d, r)| {
            if d == 0 {
                return [f32::NAN; 3];
            }
            let z = f64::from(d) * 1e-3;
            let p = pose_head * Vector4::new(r[0] * z, r[1] * z, z, 1.0);
            [p[0] as f32, p[1] as f32, p[2] as f32]
        })
        .collect())
}

/// Labels a depth image by segmentation; see the module docs.
pub fn labels_from_depth(
    depth: &DepthImage,
    camera: &CameraModel,
    pose_head: &Matrix4<f64>,
    opts: &SegmentLabelOptions,
) -> Result<(Vec<u8>, LabelSummary), LabelError> {
    let pts = head_points(depth, camera, pose_head)?;
    labels_from_head_points(depth.width, depth.height, &pts, opts)
}

/// Labels organised camera-frame points (as [`super::ThermalMapping::point_d`] holds them,
/// NaN = none) by segmentation in the head frame given by `pose_head`.
pub fn labels_from_points(
    width: u32,
    height: u32,
    points_camera: &[[f32; 3]],
    pose_head: &Matrix4<f64>,
    opts: &SegmentLabelOptions,
) -> Result<(Vec<u8>, LabelSummary), LabelError> {
    let pts: Vec<[f32; 3]> = points_camera
        .iter()
        .map(|p| {
            if !p.iter().all(|v| v.is_finite()) {
                return [f32::NAN; 3];
            }
            let q =
                pose_head * Vector4::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]), 1.0);
            [q[0] as f32, q[1] as f32, q[2] as f32]
        })
        .collect();
    labels_from_head_points(width, height, &pts, opts)
}

/// Labels organised head-frame points (NaN = none) by segmentation.
pub fn labels_from_head_points(
    width: u32,
    height: u32,
    points_head: &[[f32; 3]],
    opts: &SegmentLabelOptions,
) -> Result<(Vec<u8>, LabelSummary), LabelError> {
    let (w, h) = (width as usize, height as usize);
    if points_head.len() != w * h {
        return Err(LabelError::Size {
            len: points_head.len(),
            width,
            height,
        });
    }
    if opts.stride == 0 || !(opts.max_gap_m.is_finite() && opts.max_gap_m > 0.0) {
        return Err(LabelError::Options(format!(
            "stride = {}, max_gap_m = {}",
            opts.stride, opts.max_gap_m
        )));
    }
    let s = opts.stride;
    let finite = |p: &[f32; 3]| p.iter().all(|v| v.is_finite());
    // Samples on the stride lattice, remembering their pixel.
    let mut sample_px = Vec::new();
    let mut sample_pts = Vec::new();
    for y in (0..h).step_by(s) {
        for x in (0..w).step_by(s) {
            let p = points_head[y * w + x];
            if finite(&p) {
                sample_px.push(y * w + x);
                sample_pts.push([f64::from(p[0]), f64::from(p[1]), f64::from(p[2])]);
            }
        }
    }
    let mut labels = vec![LABEL_NONE; w * h];
    let mut summary = LabelSummary {
        samples: sample_pts.len(),
        ..LabelSummary::default()
    };
    if sample_pts.is_empty() {
        return Ok((labels, summary));
    }
    // The organised image gives the angular pitch directly (inferring it from the cloud's
    // kd-tree neighbour distances costs more). A perspective image binned at its own pitch
    // leaves holes in the pan/tilt grid that break the segmentation's connectivity, so the
    // grid is twice as coarse, as `grid_from_points` does for irregular clouds. Measured on
    // the hil-sim scenes: step = pitch finds a quarter of the pipe pixels, 2 x pitch all.
    let step = opts
        .step_deg
        .or_else(|| lattice_pitch_deg(points_head, w, h, s).map(|p| 2.0 * p))
        .unwrap_or(1.0);
    let (grid, cloud) = match grid_from_points(&sample_pts, None, Some(step), &opts.planner) {
        Ok(x) => x,
        // Nothing valid to segment is an unlabelled view, not a failure.
        Err(PlanError::EmptyCloud) => return Ok((labels, summary)),
        Err(e) => return Err(e.into()),
    };
    // `grid_from_points` keeps the in-range points in input order; map them back to pixels.
    let kept: Vec<usize> = sample_pts
        .iter()
        .enumerate()
        .filter(|(_, p)| {
            let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
            grid_in_window(&grid, p) && crate::planning::cloud::in_range(r, &opts.planner)
        })
        .map(|(i, _)| sample_px[i])
        .collect();
    if kept.len() != cloud.points.len() {
        return Err(LabelError::Options(format!(
            "segmentation kept {} of {} samples, expected {}",
            cloud.points.len(),
            sample_pts.len(),
            kept.len()
        )));
    }
    summary.samples = cloud.points.len();
    let seg = segment_cloud(&cloud, &grid, &opts.planner);
    summary.planes = seg.planes.len();
    summary.cylinders = seg.cylinders.len();
    // `segment_cloud` keeps the points it is given (all are finite and in-cell here).
    let mut sample_label = vec![LABEL_NONE; w * h];
    let mut is_sample = vec![false; w * h];
    for (&px, l) in kept.iter().zip(&seg.labels) {
        is_sample[px] = true;
        sample_label[px] = match l {
            Label::Cylinder(_) => LABEL_PIPE,
            Label::Plane(_) => LABEL_PLANE,
            Label::None => LABEL_NONE,
        };
    }
    let gap2 = (opts.max_gap_m * opts.max_gap_m) as f32;
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let p = points_head[i];
            if !finite(&p) {
                continue;
            }
            let (x0, y0) = (x / s * s, y / s * s);
            let mut best = (f32::INFINITY, LABEL_NONE);
            for (sx, sy) in [(x0, y0), (x0 + s, y0), (x0, y0 + s), (x0 + s, y0 + s)] {
                if sx >= w || sy >= h || !is_sample[sy * w + sx] {
                    continue;
                }
                let q = points_head[sy * w + sx];
                let d2 = (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2);
                if d2 < best.0 {
                    best = (d2, sample_label[sy * w + sx]);
                }
            }
            if best.0 <= gap2 {
                labels[i] = best.1;
            }
        }
    }
    tracing::debug!(
        samples = summary.samples,
        planes = summary.planes,
        cylinders = summary.cylinders,
        "segmentation labels"
    );
    Ok((labels, summary))
}

/// Median angle between horizontally adjacent lattice samples, degrees (clamped to
/// 0.05..1°, so twice it stays in `grid_from_points`' 0.1..2°); `None` without any pair.
fn lattice_pitch_deg(points: &[[f32; 3]], w: usize, h: usize, s: usize) -> Option<f64> {
    let dir = |p: [f32; 3]| {
        let v = nalgebra::Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
        let n = v.norm();
        (n.is_finite() && n > 1e-9).then(|| v / n)
    };
    // A few rows suffice: the pitch varies slowly across a lens.
    let row_step = (h / 16).max(1).div_ceil(s) * s;
    let mut angles = Vec::new();
    for y in (0..h).step_by(row_step) {
        for x in (0..w.saturating_sub(s)).step_by(s) {
            if let (Some(a), Some(b)) = (dir(points[y * w + x]), dir(points[y * w + x + s])) {
                angles.push(a.dot(&b).clamp(-1.0, 1.0).acos().to_degrees());
            }
        }
    }
    if angles.is_empty() {
        return None;
    }
    let mid = angles.len() / 2;
    let m = *angles.select_nth_unstable_by(mid, f64::total_cmp).1;
    Some(m.clamp(0.05, 1.0))
}

/// Whether `grid_from_points` keeps a point: inside the grid's cells.
fn grid_in_window(grid: &crate::planning::DepthGrid, p: &[f64; 3]) -> bool {
    let (pan, tilt, _) = crate::planning::angles_of(*p);
    grid.cell_of(pan, tilt).is_some()
}

/// Agreement of a label image with a reference (ground truth) for one label.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LabelAgreement {
    /// Reference pixels of the label that were labelled so (recall).
    pub recall: f64,
    /// Pixels labelled so that the reference has so (precision).
    pub precision: f64,
    /// Reference pixels of the label.
    pub reference_px: usize,
    /// Pixels labelled so.
    pub labelled_px: usize,
}

/// Recall and precision of `labels` against `reference` for `label`, counting only pixels
/// where `valid` holds (e.g. pixels with depth); `None` when the slices differ in length.
pub fn agreement(
    labels: &[u8],
    reference: &[u8],
    valid: impl Fn(usize) -> bool,
    label: u8,
) -> Option<LabelAgreement> {
    if labels.len() != reference.len() {
        return None;
    }
    let (mut both, mut refn, mut labn) = (0usize, 0usize, 0usize);
    for (i, (&l, &r)) in labels.iter().zip(reference).enumerate() {
        if !valid(i) {
            continue;
        }
        let (a, b) = (l == label, r == label);
        both += usize::from(a && b);
        refn += usize::from(b);
        labn += usize::from(a);
    }
    let frac = |a: usize, b: usize| if b > 0 { a as f64 / b as f64 } else { 0.0 };
    Some(LabelAgreement {
        recall: frac(both, refn),
        precision: frac(both, labn),
        reference_px: refn,
        labelled_px: labn,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A wall at 4 m with a horizontal pipe (r 5 cm) at 3.5 m, as head-frame points of a
    /// 160x120 pinhole camera looking along +x; also the ground-truth labels.
    fn wall_and_pipe() -> (Vec<[f32; 3]>, Vec<u8>) {
        let (w, h, f) = (160usize, 120usize, 140.0f64);
        let mut pts = Vec::with_capacity(w * h);
        let mut gt = Vec::with_capacity(w * h);
        for v in 0..h {
            for u in 0..w {
                // Ray in the head frame: x forward, y left, z up.
                let d = [1.0, -(u as f64 - 79.5) / f, -(v as f64 - 59.5) / f];
                let mut t = 4.0 / d[0];
                let mut lab = LABEL_PLANE;
                // Pipe axis along y at x = 3.5, z = 0: solve |(x, z) - (3.5, 0)| = r.
                let (a, b, c) = (
                    d[0] * d[0] + d[2] * d[2],
                    -2.0 * 3.5 * d[0],
                    3.5f64 * 3.5 - 0.05 * 0.05,
                );
                let disc = b * b - 4.0 * a * c;
                if disc >= 0.0 {
                    let tp = (-b - disc.sqrt()) / (2.0 * a);
                    if tp > 0.0 && tp < t {
                        t = tp;
                        lab = LABEL_PIPE;
                    }
                }
                pts.push([(d[0] * t) as f32, (d[1] * t) as f32, (d[2] * t) as f32]);
                gt.push(lab);
            }
        }
        (pts, gt)
    }

    #[test]
    fn pipe_in_front_of_a_wall_is_labelled_pipe() {
        let (pts, gt) = wall_and_pipe();
        let opts = SegmentLabelOptions {
            stride: 1,
            ..SegmentLabelOptions::default()
        };
        let (labels, summary) = labels_from_head_points(160, 120, &pts, &opts).unwrap();
        assert!(summary.planes >= 1 && summary.cylinders >= 1, "{summary:?}");
        let a = agreement(&labels, &gt, |_| true, LABEL_PIPE).unwrap();
        assert!(a.recall > 0.7 && a.precision > 0.8, "{a:?}");
        let p = agreement(&labels, &gt, |_| true, LABEL_PLANE).unwrap();
        assert!(p.recall > 0.95 && p.precision > 0.95, "{p:?}");
    }

    #[test]
    fn bad_inputs_are_errors_and_empty_views_unlabelled() {
        let opts = SegmentLabelOptions::default();
        assert!(matches!(
            labels_from_head_points(4, 4, &[[0.0; 3]; 3], &opts),
            Err(LabelError::Size { .. })
        ));
        let bad = SegmentLabelOptions {
            stride: 0,
            ..SegmentLabelOptions::default()
        };
        assert!(matches!(
            labels_from_head_points(2, 2, &[[1.0, 0.0, 0.0]; 4], &bad),
            Err(LabelError::Options(_))
        ));
        let (l, s) = labels_from_head_points(2, 2, &[[f32::NAN; 3]; 4], &opts).unwrap();
        assert_eq!(l, vec![LABEL_NONE; 4]);
        assert_eq!(s.samples, 0);
        assert!(agreement(&[1], &[1, 2], |_| true, 1).is_none());
    }
}
