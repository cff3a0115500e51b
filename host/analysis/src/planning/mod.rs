//! Risk-based scan planning: depth scan -> point cloud -> layered segmentation (range, planes,
//! cylinders) -> risk map on the pan/tilt grid -> regional boustrophedon rasters ordered by a
//! small TSP, plus adaptive refinement and the gas image with leak localisation.
//!
//! Everything here is pure and deterministic for a seed (`PlannerConfig::seed`): no I/O except
//! the explicit file writers in [`render`] and [`ply`], no async.
//!
//! Angles are degrees, lengths metres, the head frame is x forward, y left, z up, and a beam at
//! (pan p, tilt t) points along `(cos t cos p, cos t sin p, sin t)` (see docs/contracts.md).
//!
//! ```
//! use apache_analysis::planning::{plan_raster, LevelParams, PtuLimits, Window};
//! let w = Window { pan_deg: [-10.0, 10.0], tilt_deg: [-5.0, 5.0] };
//! let p = plan_raster(&w, &LevelParams { spacing_deg: 1.0, velocity_deg_s: 10.0 }, &PtuLimits::default()).unwrap();
//! assert_eq!(p.lines, 10);
//! assert!(p.estimated_time_s > 20.0);
//! ```

pub mod cloud;
pub mod coverage;
pub mod detect;
pub mod gas;
mod grid;
pub mod path;
pub mod pcd;
pub mod ply;
pub mod refine;
pub mod render;
pub mod risk;
#[cfg(test)]
mod scene_tests;
pub mod segment;
pub mod synthetic;
pub mod triangulate;

use serde::{Deserialize, Serialize};

pub use cloud::{cloud_from_grid, grid_from_points, read_points, Cloud, CloudFileError};
pub use gas::{GasImage, Leak, Reading};
pub use path::{estimate_time, plan_raster, plan_regions};
pub use refine::Refiner;
pub use risk::{build_risk_map, Region, RiskMap};
pub use segment::{
    segment_cloud, segment_cloud_timed, CylinderModel, Label, PlaneModel, Segmentation, StageTimes,
};

/// Errors of the planner (bad input; the planner itself never panics on data).
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PlanError {
    /// The inspection window is empty, inverted or not finite.
    #[error("invalid window: pan {pan:?}, tilt {tilt:?}")]
    InvalidWindow {
        /// Pan interval as given.
        pan: [f64; 2],
        /// Tilt interval as given.
        tilt: [f64; 2],
    },
    /// The window does not intersect the PTU's soft limits.
    #[error("window lies outside the PTU soft limits")]
    OutsideLimits,
    /// A spacing, velocity, step or limit is not a positive finite number.
    #[error("invalid parameter {name}: {value}")]
    InvalidParameter {
        /// Which parameter.
        name: &'static str,
        /// Its value.
        value: f64,
    },
    /// The depth grid's dimensions do not match its range vector.
    #[error("depth grid is {cols}x{rows} but has {len} ranges")]
    GridShape {
        /// Columns.
        cols: usize,
        /// Rows.
        rows: usize,
        /// Length of `ranges_m`.
        len: usize,
    },
    /// The point cloud is empty or has no finite point.
    #[error("point cloud has no usable points")]
    EmptyCloud,
    /// The grid would be too large to plan on.
    #[error("grid of {cells} cells exceeds the limit of {limit}")]
    GridTooLarge {
        /// Requested cells.
        cells: usize,
        /// Maximum allowed.
        limit: usize,
    },
}

/// Largest pan/tilt grid the planner accepts (cells); bigger ones are an input error.
pub const MAX_GRID_CELLS: usize = 4_000_000;

pub(crate) fn check_positive(name: &'static str, value: f64) -> Result<(), PlanError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(PlanError::InvalidParameter { name, value })
    }
}

/// Inspection window in pan/tilt, `[min, max]` degrees.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Window {
    /// Pan interval, degrees.
    pub pan_deg: [f64; 2],
    /// Tilt interval, degrees.
    pub tilt_deg: [f64; 2],
}

impl Window {
    /// Checks that both intervals are finite and not inverted.
    pub fn validate(&self) -> Result<(), PlanError> {
        let ok = |a: [f64; 2]| a[0].is_finite() && a[1].is_finite() && a[0] <= a[1];
        if ok(self.pan_deg) && ok(self.tilt_deg) {
            Ok(())
        } else {
            Err(PlanError::InvalidWindow {
                pan: self.pan_deg,
                tilt: self.tilt_deg,
            })
        }
    }

    /// True when `[pan, tilt]` lies inside the window (with a tolerance of `eps` degrees).
    pub fn contains(&self, p: [f64; 2], eps: f64) -> bool {
        p[0] >= self.pan_deg[0] - eps
            && p[0] <= self.pan_deg[1] + eps
            && p[1] >= self.tilt_deg[0] - eps
            && p[1] <= self.tilt_deg[1] + eps
    }

    /// The part of the window inside the PTU soft limits.
    pub fn clipped_to(&self, limits: &PtuLimits) -> Result<Window, PlanError> {
        self.validate()?;
        let w = Window {
            pan_deg: [
                self.pan_deg[0].max(limits.pan_deg[0]),
                self.pan_deg[1].min(limits.pan_deg[1]),
            ],
            tilt_deg: [
                self.tilt_deg[0].max(limits.tilt_deg[0]),
                self.tilt_deg[1].min(limits.tilt_deg[1]),
            ],
        };
        if w.pan_deg[0] > w.pan_deg[1] || w.tilt_deg[0] > w.tilt_deg[1] {
            return Err(PlanError::OutsideLimits);
        }
        Ok(w)
    }

    /// Clamps a pan/tilt point into the window.
    pub fn clamp(&self, p: [f64; 2]) -> [f64; 2] {
        [
            p[0].clamp(self.pan_deg[0], self.pan_deg[1]),
            p[1].clamp(self.tilt_deg[0], self.tilt_deg[1]),
        ]
    }
}

/// An LRF scan on a regular pan/tilt grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DepthGrid {
    /// Pan angle of column 0, degrees.
    pub pan0_deg: f64,
    /// Tilt angle of row 0, degrees.
    pub tilt0_deg: f64,
    /// Grid step (both axes), degrees.
    pub step_deg: f64,
    /// Number of columns (pan).
    pub cols: usize,
    /// Number of rows (tilt).
    pub rows: usize,
    /// Row-major ranges: index = row * cols + col; `None` = no return.
    pub ranges_m: Vec<Option<f64>>,
}

impl DepthGrid {
    /// An empty (all "no return") grid covering `w` at `step_deg`; column 0 / row 0 sit at the
    /// window's minimum pan / tilt. A non-positive step is treated as 1°.
    pub fn for_window(w: &Window, step_deg: f64) -> Self {
        let step = if step_deg.is_finite() && step_deg > 0.0 {
            step_deg
        } else {
            1.0
        };
        let n = |a: [f64; 2]| {
            let span = (a[1] - a[0]).max(0.0);
            if span.is_finite() {
                ((span / step + 1e-9).floor() as usize + 1).min(1 << 16)
            } else {
                1
            }
        };
        let (cols, rows) = (n(w.pan_deg), n(w.tilt_deg));
        DepthGrid {
            pan0_deg: w.pan_deg[0],
            tilt0_deg: w.tilt_deg[0],
            step_deg: step,
            cols,
            rows,
            ranges_m: vec![None; cols.saturating_mul(rows).min(MAX_GRID_CELLS)],
        }
    }

    /// (pan, tilt) in degrees of a cell centre.
    pub fn angles(&self, col: usize, row: usize) -> (f64, f64) {
        self.layout().angles(col, row)
    }

    /// Sets the range of a cell; out-of-grid cells are ignored.
    pub fn set(&mut self, col: usize, row: usize, r: Option<f64>) {
        if col < self.cols && row < self.rows {
            if let Some(v) = self.ranges_m.get_mut(row * self.cols + col) {
                *v = r;
            }
        }
    }

    /// Range of a cell (`None` for no return or outside the grid).
    pub fn get(&self, col: usize, row: usize) -> Option<f64> {
        if col < self.cols && row < self.rows {
            self.ranges_m.get(row * self.cols + col).copied().flatten()
        } else {
            None
        }
    }

    /// The window spanned by the cell centres.
    pub fn window(&self) -> Window {
        self.layout().window()
    }

    /// Nearest cell (col, row) of an angle pair, if inside the grid (half a step tolerance).
    pub fn cell_of(&self, pan_deg: f64, tilt_deg: f64) -> Option<(usize, usize)> {
        self.layout().cell_of(pan_deg, tilt_deg)
    }

    /// The grid's angular layout.
    pub(crate) fn layout(&self) -> grid::AngleGrid {
        grid::AngleGrid {
            pan0_deg: self.pan0_deg,
            tilt0_deg: self.tilt0_deg,
            step_deg: self.step_deg,
            cols: self.cols,
            rows: self.rows,
        }
    }

    /// Checks the grid's shape and step.
    pub fn validate(&self) -> Result<(), PlanError> {
        check_positive("step_deg", self.step_deg)?;
        if !self.pan0_deg.is_finite() || !self.tilt0_deg.is_finite() {
            return Err(PlanError::InvalidParameter {
                name: "grid origin",
                value: f64::NAN,
            });
        }
        let cells = self.cols.saturating_mul(self.rows);
        if cells > MAX_GRID_CELLS {
            return Err(PlanError::GridTooLarge {
                cells,
                limit: MAX_GRID_CELLS,
            });
        }
        if cells != self.ranges_m.len() || cells == 0 {
            return Err(PlanError::GridShape {
                cols: self.cols,
                rows: self.rows,
                len: self.ranges_m.len(),
            });
        }
        Ok(())
    }
}

/// Unit beam direction in the head frame for (pan, tilt) in degrees.
pub fn direction(pan_deg: f64, tilt_deg: f64) -> [f64; 3] {
    let (p, t) = (pan_deg.to_radians(), tilt_deg.to_radians());
    [t.cos() * p.cos(), t.cos() * p.sin(), t.sin()]
}

/// (pan, tilt, range) of a head-frame point; the inverse of [`direction`] times range.
pub fn angles_of(p: [f64; 3]) -> (f64, f64, f64) {
    let h = (p[0] * p[0] + p[1] * p[1]).sqrt();
    (
        p[1].atan2(p[0]).to_degrees(),
        p[2].atan2(h).to_degrees(),
        (h * h + p[2] * p[2]).sqrt(),
    )
}

/// Pan-tilt unit soft limits and dynamics.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PtuLimits {
    /// Pan soft limits `[min, max]`, degrees.
    pub pan_deg: [f64; 2],
    /// Tilt soft limits `[min, max]`, degrees.
    pub tilt_deg: [f64; 2],
    /// Maximum axis velocity, °/s (slews run at this speed).
    pub max_vel_deg_s: f64,
    /// Maximum axis acceleration, °/s².
    pub max_acc_deg_s2: f64,
}

impl Default for PtuLimits {
    fn default() -> Self {
        PtuLimits {
            pan_deg: [-170.0, 170.0],
            tilt_deg: [-60.0, 60.0],
            max_vel_deg_s: 60.0,
            max_acc_deg_s2: 120.0,
        }
    }
}

impl PtuLimits {
    /// Checks that the limits are usable.
    pub fn validate(&self) -> Result<(), PlanError> {
        check_positive("max_vel_deg_s", self.max_vel_deg_s)?;
        check_positive("max_acc_deg_s2", self.max_acc_deg_s2)?;
        Window {
            pan_deg: self.pan_deg,
            tilt_deg: self.tilt_deg,
        }
        .validate()
        .map_err(|_| PlanError::OutsideLimits)
    }
}

/// Risk level of a pan/tilt cell.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize, Default,
)]
#[serde(rename_all = "lowercase")]
pub enum Risk {
    /// Out of range or no return: a beam there measures nothing, skipped.
    #[default]
    Out,
    /// Planar surface (walls, floor).
    Low,
    /// In range but neither planar nor cylindrical.
    Medium,
    /// Cylindrical (pipes, tanks): gas-carrying.
    High,
}

impl Risk {
    /// Lowercase name as in JSON.
    pub fn name(self) -> &'static str {
        match self {
            Risk::Out => "out",
            Risk::Low => "low",
            Risk::Medium => "medium",
            Risk::High => "high",
        }
    }

    /// Small integer code (0 out .. 3 high), used in the PLY.
    pub fn code(self) -> u8 {
        self as u8
    }
}

/// Scan parameters of one risk level.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LevelParams {
    /// Distance between scan lines, degrees.
    pub spacing_deg: f64,
    /// Sweep velocity along a line, °/s (capped by `spacing · rmld_rate_hz`).
    pub velocity_deg_s: f64,
}

/// Plane RANSAC parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PlaneParams {
    /// Inlier distance threshold, m.
    pub distance_m: f64,
    /// Maximum angle between a point's normal and the plane normal for an inlier, degrees.
    pub normal_angle_deg: f64,
    /// Minimum support as a fraction of the in-range points.
    pub min_fraction: f64,
    /// Minimum support in points (the larger of the two wins).
    pub min_points: usize,
    /// Success probability for the adaptive iteration count.
    pub probability: f64,
    /// Iteration cap per plane.
    pub max_iterations: usize,
    /// At most this many planes.
    pub max_planes: usize,
}

impl Default for PlaneParams {
    fn default() -> Self {
        PlaneParams {
            distance_m: 0.03,
            normal_angle_deg: 25.0,
            min_fraction: 0.01,
            min_points: 40,
            probability: 0.999,
            max_iterations: 500,
            max_planes: 16,
        }
    }
}

/// Cylinder RANSAC parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct CylinderParams {
    /// Inlier distance threshold from the surface, m.
    pub distance_m: f64,
    /// Maximum angle between a point's normal and the radial direction, degrees.
    pub normal_angle_deg: f64,
    /// Weight of the normal term in the score (0 = distance only), as PCL's normal distance weight.
    pub normal_weight: f64,
    /// Smallest accepted radius, m.
    pub min_radius_m: f64,
    /// Largest accepted radius, m.
    pub max_radius_m: f64,
    /// Minimum support in points.
    pub min_points: usize,
    /// Iteration cap per cylinder.
    pub max_iterations: usize,
    /// At most this many cylinders.
    pub max_cylinders: usize,
    /// Neighbours for normal estimation.
    pub k_neighbours: usize,
}

impl Default for CylinderParams {
    fn default() -> Self {
        CylinderParams {
            distance_m: 0.01,
            normal_angle_deg: 30.0,
            normal_weight: 0.3,
            min_radius_m: 0.01,
            max_radius_m: 1.5,
            min_points: 12,
            max_iterations: 400,
            max_cylinders: 16,
            k_neighbours: 12,
        }
    }
}

/// Assumed leak probability per risk level (reported, as in the paper; not estimated).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LeakProbabilities {
    /// Cylinders.
    pub high: f64,
    /// Unclassified surfaces.
    pub medium: f64,
    /// Planes.
    pub low: f64,
}

impl Default for LeakProbabilities {
    fn default() -> Self {
        LeakProbabilities {
            high: 0.6,
            medium: 0.3,
            low: 0.1,
        }
    }
}

/// All planner settings; embeddable in the daemon's TOML config (every field has a default).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PlannerConfig {
    /// RMLD useful range minimum, m (layer 1).
    pub min_range_m: f64,
    /// RMLD useful range maximum, m (layer 1).
    pub max_range_m: f64,
    /// Plane extraction (layer 2).
    pub plane: PlaneParams,
    /// Cylinder extraction (layer 3).
    pub cylinder: CylinderParams,
    /// High-risk scan parameters.
    pub high: LevelParams,
    /// Medium-risk scan parameters.
    pub medium: LevelParams,
    /// Low-risk scan parameters.
    pub low: LevelParams,
    /// Safety margin: high risk is dilated by this angle, degrees.
    pub margin_deg: f64,
    /// Blobs of fewer cells are merged into their neighbours.
    pub min_blob_cells: usize,
    /// Deprecated absolute trigger: an excess above this (ppm·m) always triggers a
    /// refinement whatever the noise model says. Detection is statistical (see `detect`).
    pub alarm_ppm_m: f64,
    /// Statistical detection: noise model and false-alarm rates.
    pub detect: detect::DetectConfig,
    /// Half-width of the adaptive fine raster, degrees.
    pub refine_radius_deg: f64,
    /// RMLD reading rate, Hz (caps sweep velocities).
    pub rmld_rate_hz: f64,
    /// Ambient methane, ppm (background = ambient × range).
    pub ambient_ppm: f64,
    /// RMLD beam full angle, degrees (gas image footprint).
    pub beam_full_angle_deg: f64,
    /// Gas image pixel size, degrees.
    pub gas_pixel_deg: f64,
    /// Assumed leak probabilities per level.
    pub leak_probability: LeakProbabilities,
    /// RNG seed of the RANSAC stages.
    pub seed: u64,
    /// Threads for the per-point normal estimation (0 = the machine's parallelism, at most
    /// 4 are used). The result does not depend on it.
    pub threads: usize,
}

impl Default for PlannerConfig {
    fn default() -> Self {
        PlannerConfig {
            min_range_m: 0.5,
            max_range_m: 30.0,
            plane: PlaneParams::default(),
            cylinder: CylinderParams::default(),
            high: LevelParams {
                spacing_deg: 1.0,
                velocity_deg_s: 10.0,
            },
            medium: LevelParams {
                spacing_deg: 2.0,
                velocity_deg_s: 20.0,
            },
            low: LevelParams {
                spacing_deg: 4.0,
                velocity_deg_s: 40.0,
            },
            margin_deg: 1.0,
            min_blob_cells: 4,
            alarm_ppm_m: 50.0,
            detect: detect::DetectConfig::default(),
            refine_radius_deg: 3.0,
            rmld_rate_hz: 10.0,
            ambient_ppm: 1.9,
            beam_full_angle_deg: 1.05,
            gas_pixel_deg: 0.25,
            leak_probability: LeakProbabilities::default(),
            seed: 0x5eed,
            threads: 0,
        }
    }
}

impl PlannerConfig {
    /// Scan parameters of a level (`None` for `Out`), velocity capped by the RMLD rate.
    pub fn level(&self, risk: Risk) -> Option<LevelParams> {
        let p = match risk {
            Risk::Out => return None,
            Risk::Low => self.low,
            Risk::Medium => self.medium,
            Risk::High => self.high,
        };
        Some(LevelParams {
            spacing_deg: p.spacing_deg,
            velocity_deg_s: p
                .velocity_deg_s
                .min(p.spacing_deg * self.rmld_rate_hz.max(f64::MIN_POSITIVE)),
        })
    }

    /// Checks every numeric parameter.
    pub fn validate(&self) -> Result<(), PlanError> {
        check_positive("min_range_m", self.min_range_m)?;
        check_positive("max_range_m", self.max_range_m)?;
        for (n, l) in [
            ("high", self.high),
            ("medium", self.medium),
            ("low", self.low),
        ] {
            check_positive(n, l.spacing_deg)?;
            check_positive(n, l.velocity_deg_s)?;
        }
        check_positive("rmld_rate_hz", self.rmld_rate_hz)?;
        check_positive("beam_full_angle_deg", self.beam_full_angle_deg)?;
        check_positive("gas_pixel_deg", self.gas_pixel_deg)?;
        check_positive("plane.distance_m", self.plane.distance_m)?;
        check_positive("cylinder.distance_m", self.cylinder.distance_m)?;
        if !(self.margin_deg.is_finite() && self.margin_deg >= 0.0) {
            return Err(PlanError::InvalidParameter {
                name: "margin_deg",
                value: self.margin_deg,
            });
        }
        Ok(())
    }
}

/// One motion of a plan.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum Segment {
    /// Point-to-point move at the PTU's full speed to `[pan, tilt]` degrees.
    Slew {
        /// Target `[pan, tilt]`, degrees.
        to: [f64; 2],
    },
    /// Constant-velocity scan line; the firmware ramps up/down outside `from`..`to`.
    Sweep {
        /// Start `[pan, tilt]`, degrees.
        from: [f64; 2],
        /// End `[pan, tilt]`, degrees.
        to: [f64; 2],
        /// Velocity along the line, °/s.
        velocity_deg_s: f64,
        /// Risk level of the region it scans.
        risk: Risk,
        /// Index of the region in `Plan::regions`.
        region: usize,
    },
}

/// Summary of one scanned region.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RegionSummary {
    /// Its risk level.
    pub risk: Risk,
    /// Line spacing used, degrees.
    pub spacing_deg: f64,
    /// Sweep velocity used, °/s.
    pub velocity_deg_s: f64,
    /// Grid cells.
    pub cells: usize,
    /// Solid angle in deg² (cells × step²).
    pub area_deg2: f64,
}

/// An executable scan plan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    /// Motions in order.
    pub segments: Vec<Segment>,
    /// Scanned regions (indexed by `Segment::Sweep::region`).
    pub regions: Vec<RegionSummary>,
    /// Number of sweeps.
    pub lines: usize,
    /// Predicted execution time from the plan's start point, s.
    pub estimated_time_s: f64,
    /// Where the plan assumes the PTU starts, `[pan, tilt]` degrees.
    pub start: [f64; 2],
    /// Time spent on the lines themselves, Σ length / velocity, s.
    #[serde(default)]
    pub line_time_s: f64,
    /// A lower bound of the execution time of these lines, each region flown as one block:
    /// the line time, one ramp in and out, and per change of line within a region the
    /// unavoidable turn at the PTU's limits (the larger of the pan reversal `2v/a` and the
    /// tilt step `2√(spacing/a)`), s.
    #[serde(default)]
    pub lower_bound_s: f64,
}

impl Plan {
    /// Plan efficiency: the share of the predicted time spent on the lines (0 for an
    /// empty plan).
    pub fn efficiency(&self) -> f64 {
        if self.estimated_time_s > 0.0 {
            self.line_time_s / self.estimated_time_s
        } else {
            0.0
        }
    }
}

/// The risk-based plan with the intermediate results that produced it.
#[derive(Debug, Clone)]
pub struct RiskPlan {
    /// The plan.
    pub plan: Plan,
    /// Planes, cylinders and per-point labels.
    pub segmentation: Segmentation,
    /// Risk per grid cell and regions.
    pub risk_map: RiskMap,
}

/// Plans a risk-based scan from a depth grid: cloud, segmentation, risk map, regional rasters.
///
/// ```
/// use apache_analysis::planning::{plan_risk, synthetic, PlannerConfig, PtuLimits, Risk, Window};
/// let w = Window { pan_deg: [-25.0, 25.0], tilt_deg: [-25.0, 25.0] };
/// let grid = synthetic::scan(&synthetic::paper_lab(), &w, 1.0, 0.002, 1);
/// let rp = plan_risk(&grid, &PlannerConfig::default(), &PtuLimits::default()).unwrap();
/// assert!(rp.segmentation.planes.len() >= 2);
/// assert!(rp.plan.regions.iter().any(|r| r.risk == Risk::High));
/// ```
pub fn plan_risk(
    grid: &DepthGrid,
    cfg: &PlannerConfig,
    limits: &PtuLimits,
) -> Result<RiskPlan, PlanError> {
    grid.validate()?;
    let cloud = cloud_from_grid(grid, cfg);
    plan_risk_cloud(&cloud, grid, cfg, limits)
}

/// Plans from an arbitrary cloud whose points are already mapped to cells of `grid` (the grid
/// supplies the ranges per cell for the range layer and the planning raster).
pub fn plan_risk_cloud(
    cloud: &Cloud,
    grid: &DepthGrid,
    cfg: &PlannerConfig,
    limits: &PtuLimits,
) -> Result<RiskPlan, PlanError> {
    cfg.validate()?;
    limits.validate()?;
    grid.validate()?;
    let segmentation = segment_cloud(cloud, grid, cfg);
    let risk_map = build_risk_map(grid, &segmentation, cfg);
    let plan = plan_regions(&risk_map, cfg, limits)?;
    Ok(RiskPlan {
        plan,
        segmentation,
        risk_map,
    })
}

/// The raster over `window` at the high-risk level, and why, when `plan` would take longer
/// than it: a risk plan is never longer than the raster with the high-risk spacing over the
/// same window (labels that fragment the window into many small regions, or slow low-risk
/// levels, can make it so). `None` keeps `plan`. The reason is what `plan --json` and a
/// risk job's report give as `fallback`.
pub fn raster_if_shorter(
    plan: &Plan,
    window: &Window,
    cfg: &PlannerConfig,
    limits: &PtuLimits,
) -> Result<Option<(Plan, String)>, PlanError> {
    let hi = cfg.level(Risk::High).ok_or(PlanError::InvalidParameter {
        name: "high",
        value: f64::NAN,
    })?;
    let raster = plan_raster(window, &hi, limits)?;
    Ok(fallback_reason(plan, &raster).map(|why| (raster, why)))
}

/// Why `raster` replaces `plan`, when `plan` takes longer (see [`raster_if_shorter`]).
pub fn fallback_reason(plan: &Plan, raster: &Plan) -> Option<String> {
    (plan.estimated_time_s > raster.estimated_time_s).then(|| {
        format!(
            "the risk plan ({:.1} s, {} lines over {} regions) would take longer than the \
             raster ({:.1} s): planning the raster instead",
            plan.estimated_time_s,
            plan.lines,
            plan.regions.len(),
            raster.estimated_time_s
        )
    })
}
