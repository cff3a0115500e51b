//! Statistical detection: each RMLD reading's expected background (ambient × path length),
//! its noise (the RMLD's σ = a + b·column), its excess scored in σ, and the alarm thresholds
//! derived from false-alarm rates instead of a fixed ppm·m.
//!
//! A TDLAS reading is the column from the head to the first return, so without gas it reads
//! `ambient × range`. The range is what the reading's footprint swept: the RMLD's weighted
//! cone of rays at several poses across the stretch of line it moved over during the reading
//! interval (4° at the low-risk level's 40 °/s), each ray ranged by interpolating the depth
//! grid (the depth scan or the co-aligned LRF's ranges) ([`swept_footprint`]). Where a ray
//! falls between two cells with a range step between them (an edge between a pipe and the
//! wall behind it) the edge may lie anywhere between the cells; that uncertainty, weighted as
//! the footprint weighs the ray, widens σ, while a smooth slope (the floor at grazing
//! incidence, metres of range per degree) is interpolated and widens nothing. A ray past the
//! grid's outermost samples (a footprint on the window's border) is extrapolated with the
//! error of an edge of unknown height; the report counts that error as shared by the
//! readings along the border, so their summed evidence does not grow with their number. The
//! ambient
//! concentration itself is refined by a robust estimate: the median of `reading / range` over readings without an alarm
//! (online a running window, offline all readings). Readings with no range known (a cell the
//! depth grid missed) are scored against the median of recent readings, with σ widened by
//! their spread.
//!
//! Weak excesses that are spatially consistent add up: a reading's neighbourhood score is
//! the Stouffer sum `Σ z / √n` over the readings within `combine_radius_deg` of it (a matched
//! filter for the beam footprint, covering neighbouring samples and the next line of a
//! medium-spaced region), or of the reading and the one before it on the same line (a compact
//! source falling across the boundary of two readings of a fast low-risk line, 4° apart,
//! beyond the radius). A reading alarms when its own z or its neighbourhood score passes
//! the threshold of [`DetectConfig::false_alarm_rate`] (split between the two tests). A leak
//! is reported only when a cluster's evidence passes the stricter
//! [`DetectConfig::leak_false_alarm_rate`]: the trigger flies a fine raster, whose readings
//! then confirm or clear the place.

use std::collections::HashMap;

use serde::{Deserialize, Serialize};

use super::{DepthGrid, Reading};

/// Detector settings; embedded in [`super::PlannerConfig`] as `[planner.detect]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct DetectConfig {
    /// False alarms per gas-free reading accepted for the trigger that flies a refinement
    /// (loose: the fine raster confirms or clears the place, so a false trigger costs seconds,
    /// not a false leak).
    pub false_alarm_rate: f64,
    /// False alarms per gas-free reading accepted for a reported leak (much stricter: a
    /// report is read by people, a refinement costs seconds).
    pub leak_false_alarm_rate: f64,
    /// Constant part of the RMLD noise σ, ppm·m (the simulator's spec by default).
    pub noise_abs_ppm_m: f64,
    /// Proportional part of the RMLD noise σ (fraction of the column).
    pub noise_rel: f64,
    /// Readings within this angle of each other add their evidence, degrees.
    pub combine_radius_deg: f64,
    /// Significant readings within this angle of each other belong to the same source.
    pub cluster_link_deg: f64,
    /// Readings in the running background window of the online detector.
    pub background_window: usize,
}

impl Default for DetectConfig {
    fn default() -> Self {
        DetectConfig {
            false_alarm_rate: 1e-3,
            leak_false_alarm_rate: 1e-6,
            noise_abs_ppm_m: 2.0,
            noise_rel: 0.02,
            combine_radius_deg: 2.1,
            cluster_link_deg: 2.1,
            background_window: 256,
        }
    }
}

impl DetectConfig {
    /// z threshold of one test at the trigger's false-alarm rate, split (Bonferroni) between
    /// the single-reading and the neighbourhood test.
    pub fn alarm_z(&self) -> f64 {
        z_for_rate(self.false_alarm_rate / 2.0)
    }

    /// z threshold of a reported leak's evidence.
    pub fn leak_z(&self) -> f64 {
        z_for_rate(self.leak_false_alarm_rate / 2.0)
    }

    /// Noise σ of a reading whose expected column is `column_ppm_m`.
    pub fn sigma(&self, column_ppm_m: f64) -> f64 {
        let a = if self.noise_abs_ppm_m.is_finite() && self.noise_abs_ppm_m > 0.0 {
            self.noise_abs_ppm_m
        } else {
            2.0
        };
        let b = if self.noise_rel.is_finite() && self.noise_rel >= 0.0 {
            self.noise_rel
        } else {
            0.0
        };
        a + b * column_ppm_m.max(0.0)
    }
}

/// The one-sided standard normal quantile for a tail probability `p` (z with
/// `P(Z > z) = p`); `p` is clamped to `[1e-300, 0.5]`, so the result is in `[0, 37]`.
///
/// ```
/// use apache_analysis::planning::detect::z_for_rate;
/// assert!((z_for_rate(1e-4) - 3.719).abs() < 1e-3);
/// assert!((z_for_rate(0.5)).abs() < 1e-9);
/// ```
pub fn z_for_rate(p: f64) -> f64 {
    let p = if p.is_nan() {
        1e-4
    } else {
        p.clamp(1e-300, 0.5)
    };
    // Acklam's rational approximation of the lower tail (relative error < 1.2e-9).
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    let lower = if p < 0.02425 {
        let q = (-2.0 * p.ln()).sqrt();
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    };
    (-lower).max(0.0)
}

/// The RMLD footprint as the device weighs it: a centre ray and two rings of 6 and 12 rays
/// at ½ and 1 × the beam's half angle, Gaussian-weighted with the 1/e² radius at the cone's
/// edge, each ring's weight spread by its share of the area; `(offset as a fraction of the
/// half angle, azimuth rad, weight)`.
fn footprint_rays() -> [(f64, f64, f64); 19] {
    let mut rays = [(0.0, 0.0, 1.0); 19];
    let mut i = 1;
    for k in 1..=2usize {
        let frac = k as f64 / 2.0;
        let n = 6 * k;
        let w = (-2.0 * frac * frac).exp() * 4.0 * k as f64 / n as f64;
        for j in 0..n {
            let az = (j as f64 + 0.5 * (k % 2) as f64) * std::f64::consts::TAU / n as f64;
            rays[i] = (frac, az, w);
            i += 1;
        }
    }
    rays
}

/// Poses sampled across a reading's stretch of line (the device averages its footprint over
/// the motion during the reading interval).
const BLUR_POSES: usize = 5;

/// Range at an angle interpolated bilinearly between the four depth cells around it, and the
/// 1-σ error of that interpolation: where a range step (an edge, not a smooth slope) lies
/// between two cells, the edge may be anywhere between them, so a ray a fraction `f` of the
/// way across errs by `|step|·√(f(1−f))` for an edge position uniform over the gap. A step is
/// the jump between the two cells beyond what the cells on either side predict (a slope, even
/// a curved one such as the floor at grazing incidence, is interpolated, not widened; a step
/// in the next gap is that gap's). Cells
/// without a return are left out (the error is then the spread of the rest); `None` without
/// any return around.
///
/// Beyond the grid's outermost samples (a footprint at the window's edge reaches half a beam
/// past it) the range is extrapolated from the edge cells, which says nothing of what lies
/// there: the sampled surface may end anywhere before the next, unsampled, cell and show what
/// is behind it. Such a ray errs as across a gap whose step is unknown, taken as large as the
/// range itself (a surface ending in front of one about twice as far, or of no return), at
/// its distance `d` past the last sample (capped at half a cell, where an edge is as likely
/// before as after): `range·√(d(1−d))`. Also returned: the range of the cell the ray falls
/// in (the footprint's spread is that of its rays' cells).
fn interpolated_range(depth: &DepthGrid, pan_deg: f64, tilt_deg: f64) -> Option<Ranged> {
    let step = depth.step_deg;
    let x = (pan_deg - depth.pan0_deg) / step;
    let y = (tilt_deg - depth.tilt0_deg) / step;
    if !(x.is_finite() && y.is_finite())
        || x < -1.0
        || y < -1.0
        || x > depth.cols as f64
        || y > depth.rows as f64
    {
        return None;
    }
    let (c, r) = (x.floor() as i64, y.floor() as i64);
    let (fx, fy) = (x - c as f64, y - r as f64);
    let at = |c: i64, r: i64| -> Option<f64> {
        if c < 0 || r < 0 {
            return None;
        }
        depth.get(c as usize, r as usize)
    };
    let corners: [(Option<f64>, f64); 4] = [
        (at(c, r), (1.0 - fx) * (1.0 - fy)),
        (at(c + 1, r), fx * (1.0 - fy)),
        (at(c, r + 1), (1.0 - fx) * fy),
        (at(c + 1, r + 1), fx * fy),
    ];
    let (mut sw, mut sv, mut lo, mut hi, mut n) = (0.0, 0.0, f64::INFINITY, f64::NEG_INFINITY, 0);
    for (v, w) in corners {
        if let Some(v) = v {
            sw += w;
            sv += w * v;
            lo = lo.min(v);
            hi = hi.max(v);
            n += 1;
        }
    }
    if n == 0 {
        return None;
    }
    let value = if sw > 1e-12 { sv / sw } else { (lo + hi) / 2.0 };
    // How far past the outermost samples the ray lies, in cells, on each axis.
    let past = |u: f64, last: usize| (-u).max(u - last.saturating_sub(1) as f64).clamp(0.0, 0.5);
    let (dx, dy) = (past(x, depth.cols), past(y, depth.rows));
    let extrapolated = value * (dx * (1.0 - dx)).sqrt().hypot((dy * (1.0 - dy)).sqrt());
    // The cell the ray falls in: the footprint's spread is that of the cells its rays hit.
    let nearest = corners
        .iter()
        .filter_map(|&(v, w)| v.map(|v| (v, w)))
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .map_or(value, |(v, _)| v);
    let ranged = |err: f64| Ranged {
        value,
        err,
        extrapolated,
        nearest,
    };
    if n < 4 {
        return Some(ranged((hi - lo) / 2.0));
    }
    // The step across a gap (a → b, with cells before a and after b): its jump beyond the
    // slope the neighbours predict, whichever prediction fits best (the mean slope of both
    // sides for a curved surface, one side's when the other side holds a step of its own),
    // or the whole jump when a side is unknown.
    let excess = |before: Option<f64>, a: f64, b: f64, after: Option<f64>| -> f64 {
        let mid = b - a;
        match (before, after) {
            (Some(p), Some(q)) => {
                let (l, r) = (a - p, q - b);
                (mid - (l + r) / 2.0)
                    .abs()
                    .min((mid - l).abs())
                    .min((mid - r).abs())
            }
            _ => mid.abs(),
        }
    };
    let v = |c: i64, r: i64| at(c, r).unwrap_or(0.0);
    let along_pan = excess(at(c - 1, r), v(c, r), v(c + 1, r), at(c + 2, r)).max(excess(
        at(c - 1, r + 1),
        v(c, r + 1),
        v(c + 1, r + 1),
        at(c + 2, r + 1),
    ));
    let along_tilt = excess(at(c, r - 1), v(c, r), v(c, r + 1), at(c, r + 2)).max(excess(
        at(c + 1, r - 1),
        v(c + 1, r),
        v(c + 1, r + 1),
        at(c + 1, r + 2),
    ));
    let err = (along_pan * (fx * (1.0 - fx)).sqrt()).hypot(along_tilt * (fy * (1.0 - fy)).sqrt());
    Some(ranged(err))
}

/// A ray's range interpolated in the depth grid ([`interpolated_range`]).
#[derive(Debug, Clone, Copy)]
struct Ranged {
    /// Interpolated range, m.
    value: f64,
    /// Its 1-σ interpolation error (an edge between cells), m.
    err: f64,
    /// Its 1-σ extrapolation error (a ray past the grid's outermost samples), m.
    extrapolated: f64,
    /// Range of the cell the ray falls in (the nearest sample with a return), m.
    nearest: f64,
}

/// What a moving reading's footprint swept, ranged in one pass over the depth grid
/// ([`swept_footprint`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SweptFootprint {
    /// The gas-free path length the reading predicts: the footprint-weighted mean range, m.
    pub range_m: f64,
    /// Its 1-σ interpolation error: the rays' errors across edges between cells, weighted and
    /// added as if all correlated (a bound), m.
    pub error_m: f64,
    /// Its 1-σ extrapolation error: the same for the rays past the grid's outermost samples
    /// (a footprint at the window's border), m.
    pub past_grid_m: f64,
    /// Half the spread of the ranges of the depth cells the footprint's rays fall in over the
    /// swept stretch (the worst case of the range inside the footprint), m.
    pub half_spread_m: f64,
}

/// The gas-free path length a moving reading predicts: the footprint's rays (weighted as the
/// RMLD weighs them) at 5 poses across the stretch `from`..`to` it swept, each ranged in the
/// depth grid by interpolation; a pose counts when rays of at least half the footprint's
/// weight return, as on the device. One pass gives the mean range, its 1-σ error and the
/// half-spread of the cells the rays fall between; `None` without a return.
pub fn swept_footprint(
    depth: &DepthGrid,
    from: [f64; 2],
    to: [f64; 2],
    beam_deg: f64,
) -> Option<SweptFootprint> {
    if !(depth.step_deg.is_finite() && depth.step_deg > 0.0) {
        return None;
    }
    let half = (beam_deg.max(0.0) / 2.0).min(10.0);
    let rays = footprint_rays();
    let w_all: f64 = rays.iter().map(|r| r.2).sum();
    let moving = from != to;
    let poses = if moving { BLUR_POSES } else { 1 };
    let (mut sum, mut err, mut past, mut k) = (0.0, 0.0, 0.0, 0usize);
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for b in 0..poses {
        let f = (b as f64 + 0.5) / poses as f64;
        let p = [
            from[0] + f * (to[0] - from[0]),
            from[1] + f * (to[1] - from[1]),
        ];
        let cos_t = p[1].to_radians().cos().max(0.1);
        let (mut w_hit, mut rs, mut es, mut xs) = (0.0, 0.0, 0.0, 0.0);
        let (mut pose_lo, mut pose_hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for &(frac, az, w) in &rays {
            let off = frac * half;
            let q = [p[0] + off * az.cos() / cos_t, p[1] + off * az.sin()];
            if let Some(r) = interpolated_range(depth, q[0], q[1]) {
                w_hit += w;
                rs += w * r.value;
                es += w * r.err;
                xs += w * r.extrapolated;
                pose_lo = pose_lo.min(r.nearest);
                pose_hi = pose_hi.max(r.nearest);
            }
        }
        if w_hit >= 0.5 * w_all && w_hit > 0.0 {
            sum += rs / w_hit;
            err += es / w_hit;
            past += xs / w_hit;
            k += 1;
            lo = lo.min(pose_lo);
            hi = hi.max(pose_hi);
        }
    }
    (k > 0).then(|| SweptFootprint {
        range_m: sum / k as f64,
        error_m: err / k as f64,
        past_grid_m: past / k as f64,
        half_spread_m: (hi - lo) / 2.0,
    })
}

/// [`swept_footprint`]'s mean range and its 1-σ error (interpolation and extrapolation), m:
/// the online trigger's background.
pub fn swept_background(
    depth: &DepthGrid,
    from: [f64; 2],
    to: [f64; 2],
    beam_deg: f64,
) -> Option<(f64, f64)> {
    swept_footprint(depth, from, to, beam_deg).map(|s| (s.range_m, s.error_m.hypot(s.past_grid_m)))
}

/// The stretch of the line a reading integrated over: from the previous reading to this one
/// (the daemon tags a reading with the pose at the end of its interval), when the previous one
/// is on the same line (within `max_gap_deg` and half a second), else the point itself.
fn blur_span(prev: Option<&Reading>, r: &Reading, max_gap_deg: f64) -> ([f64; 2], [f64; 2]) {
    let here = [r.pan_deg, r.tilt_deg];
    match prev {
        Some(q)
            if (r.time_s - q.time_s).abs() <= 0.5
                && (q.pan_deg - r.pan_deg).hypot(q.tilt_deg - r.tilt_deg) <= max_gap_deg =>
        {
            ([q.pan_deg, q.tilt_deg], here)
        }
        _ => (here, here),
    }
}

/// The stretch reading `i` of a whole job swept, as [`blur_span`]; the first reading of a
/// line has no predecessor on it, yet it integrated over one interval too (a line's readings
/// come at the RMLD rate, evenly spaced), so its stretch is the next reading's, mirrored back.
/// `None` for a reading alone on its line (a line piece shorter than two intervals, read
/// without the turns around it): it swept a stretch of unknown direction and length, which
/// the depth grid cannot range.
pub(super) fn offline_span(
    readings: &[Reading],
    i: usize,
    r: &Reading,
) -> Option<([f64; 2], [f64; 2])> {
    let here = [r.pan_deg, r.tilt_deg];
    let on_line = |q: &Reading| {
        (r.time_s - q.time_s).abs() <= 0.5
            && (q.pan_deg - r.pan_deg).hypot(q.tilt_deg - r.tilt_deg) <= MAX_BLUR_DEG
    };
    if let Some(q) = i
        .checked_sub(1)
        .and_then(|j| readings.get(j))
        .filter(|q| on_line(q))
    {
        return Some(([q.pan_deg, q.tilt_deg], here));
    }
    let n = readings.get(i.wrapping_add(1)).filter(|n| on_line(n))?;
    Some((
        [2.0 * here[0] - n.pan_deg, 2.0 * here[1] - n.tilt_deg],
        here,
    ))
}

/// Readings whose z a source's evidence may add up (the report sums up to nine of a
/// cluster's strongest in a Stouffer sum, `Σz/√n`): a range error they share would grow as
/// `√n` there, so the report's σ counts it `√9` times, which keeps the sum of nine readings
/// that share it at one σ of that error.
const CORRELATED_READINGS: f64 = 9.0;

/// Largest distance between consecutive readings of one line that still counts as blur, °.
const MAX_BLUR_DEG: f64 = 8.0;

/// A reading scored against its background.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Score {
    /// Expected gas-free column, ppm·m.
    pub background_ppm_m: f64,
    /// σ of the reading under no gas, ppm·m.
    pub sigma_ppm_m: f64,
    /// Excess above background, ppm·m.
    pub excess_ppm_m: f64,
    /// Excess in σ.
    pub z: f64,
    /// Range of the footprint (its weighted mean over the swept stretch), m, when known.
    pub range_m: Option<f64>,
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let m = v.len() / 2;
    v.select_nth_unstable_by(m, f64::total_cmp);
    Some(v[m])
}

/// Scores a reading given the ambient estimate and, for readings without a range, the
/// median and robust spread of the recent gas-free readings.
fn score_with(
    cfg: &DetectConfig,
    r: &Reading,
    range: Option<(f64, f64)>,
    ambient_ppm: f64,
    fallback: Option<(f64, f64)>,
) -> Score {
    let (bg, sigma, range_m) = match (range, fallback) {
        (Some((range, spread)), _) => {
            let bg = ambient_ppm * range;
            let s = cfg.sigma(bg).hypot(ambient_ppm * spread);
            (bg, s, Some(range))
        }
        (None, Some((med, spread))) => (med, cfg.sigma(med).max(spread), None),
        // Nothing to compare with yet (the first readings of a scan without depth): no
        // evidence either way.
        (None, None) => (r.ppm_m, cfg.sigma(r.ppm_m), None),
    };
    let excess = r.ppm_m - bg;
    Score {
        background_ppm_m: bg,
        sigma_ppm_m: sigma,
        excess_ppm_m: excess,
        z: excess / sigma,
        range_m,
    }
}

/// Whether `p` lies beyond the depth grid's extent by more than a cell and half a beam: the
/// grid says nothing of such a reading's path (the head brakes and turns past a window's edge
/// and the RMLD reads on), and the fallback, the median of other readings, is a different
/// path: such a reading is kept but carries no evidence either way.
fn beyond_grid(depth: &DepthGrid, p: [f64; 2], beam_deg: f64) -> bool {
    let eps = depth.step_deg.max(0.0) + beam_deg.max(0.0) / 2.0;
    !depth.window().contains(p, eps)
}

/// The score of a reading that carries no evidence (see [`beyond_grid`]).
fn unscored(cfg: &DetectConfig, r: &Reading) -> Score {
    Score {
        background_ppm_m: r.ppm_m,
        sigma_ppm_m: cfg.sigma(r.ppm_m),
        excess_ppm_m: 0.0,
        z: 0.0,
        range_m: None,
    }
}

/// Median and 1.4826 × MAD of a set of readings (a robust mean and σ).
fn robust(v: &[f64]) -> Option<(f64, f64)> {
    let med = median(v.to_vec())?;
    let mad = median(v.iter().map(|x| (x - med).abs()).collect()).unwrap_or(0.0);
    Some((med, 1.4826 * mad))
}

/// Offline scoring of a whole job's readings (the report's gas image): the ambient
/// concentration is the median of `reading / range` over all readings with a range (robust
/// to gas in under half of them), readings without one (no return, or alone on their line:
/// see `offline_span`) use the median of the readings the depth map covers.
pub fn score_all(
    cfg: &DetectConfig,
    readings: &[Reading],
    depth: Option<&DepthGrid>,
    beam_deg: f64,
    ambient_ppm: f64,
) -> Vec<Score> {
    let ranges: Vec<Option<(f64, f64)>> = readings
        .iter()
        .enumerate()
        .map(|(i, r)| {
            let (a, b) = offline_span(readings, i, r)?;
            depth
                .and_then(|d| swept_footprint(d, a, b, beam_deg))
                .map(|s| {
                    // The report's leaks are what an operator acts on: they keep the worst
                    // case of the range inside the swept footprint (its half-spread), while
                    // the online trigger uses the interpolation error alone and lets a cheap
                    // refinement settle a weak excess with fine readings, whose spread is small.
                    // Past the grid's border no cell bounds the range: the extrapolation error
                    // is shared by the readings along the border (a line there looks past the
                    // same edge), so it does not average out when a cluster's evidence sums
                    // their z and counts as the error of that sum's readings together.
                    let inside = s.error_m.max(s.half_spread_m);
                    let past = s.past_grid_m * CORRELATED_READINGS.sqrt();
                    (s.range_m, inside.hypot(past))
                })
                .filter(|x| x.0 > 0.0)
        })
        .collect();
    let ratios: Vec<f64> = readings
        .iter()
        .zip(&ranges)
        .filter_map(|(r, g)| g.map(|g| r.ppm_m / g.0))
        .collect();
    let ambient = ambient_estimate(&ratios, ambient_ppm);
    let off: Vec<bool> = readings
        .iter()
        .zip(&ranges)
        .map(|(r, g)| {
            g.is_none() && depth.is_some_and(|d| beyond_grid(d, [r.pan_deg, r.tilt_deg], beam_deg))
        })
        .collect();
    // The fallback background, as online: from the readings the depth map covers.
    let all: Vec<f64> = readings
        .iter()
        .zip(&off)
        .filter(|(_, &o)| !o)
        .map(|(r, _)| r.ppm_m)
        .collect();
    let fallback = robust(&all);
    readings
        .iter()
        .zip(&ranges)
        .zip(&off)
        .map(|((r, g), &o)| {
            if o {
                unscored(cfg, r)
            } else {
                score_with(cfg, r, *g, ambient, fallback)
            }
        })
        .collect()
}

/// The ambient estimate from `reading / range` ratios: their median once there are enough
/// (16) to trust, else the configured value.
fn ambient_estimate(ratios: &[f64], configured: f64) -> f64 {
    if ratios.len() >= 16 {
        if let Some(m) = median(ratios.to_vec()) {
            if m.is_finite() && m > 0.0 {
                return m;
            }
        }
    }
    configured
}

/// Spatial index of scored readings on a grid of `cell_deg` cells.
#[derive(Debug, Clone, Default)]
pub struct Neighbours {
    cell_deg: f64,
    buckets: HashMap<(i64, i64), Vec<usize>>,
    points: Vec<[f64; 2]>,
}

impl Neighbours {
    /// An empty index with cells of `cell_deg` (the search radius is best).
    pub fn new(cell_deg: f64) -> Self {
        Neighbours {
            cell_deg: if cell_deg.is_finite() && cell_deg > 0.0 {
                cell_deg
            } else {
                1.0
            },
            ..Default::default()
        }
    }

    fn key(&self, p: [f64; 2]) -> (i64, i64) {
        (
            (p[0] / self.cell_deg).floor() as i64,
            (p[1] / self.cell_deg).floor() as i64,
        )
    }

    /// Adds a point; returns its index.
    pub fn push(&mut self, p: [f64; 2]) -> usize {
        let i = self.points.len();
        self.points.push(p);
        let k = self.key(p);
        self.buckets.entry(k).or_default().push(i);
        i
    }

    /// Indices of the points within `radius` of `p` (radius at most one cell is exact).
    pub fn within(&self, p: [f64; 2], radius: f64) -> Vec<usize> {
        let (kx, ky) = self.key(p);
        let span = (radius / self.cell_deg).ceil().max(1.0) as i64;
        let mut out = Vec::new();
        for dx in -span..=span {
            for dy in -span..=span {
                if let Some(b) = self.buckets.get(&(kx + dx, ky + dy)) {
                    for &i in b {
                        let q = self.points[i];
                        if (q[0] - p[0]).hypot(q[1] - p[1]) <= radius {
                            out.push(i);
                        }
                    }
                }
            }
        }
        out
    }
}

/// Stouffer sums of every reading's neighbourhood (readings within `radius`, itself
/// included): `Σ z / √n`.
pub fn neighbourhood_scores(readings: &[Reading], z: &[f64], radius: f64) -> Vec<f64> {
    let mut idx = Neighbours::new(radius);
    for r in readings {
        idx.push([r.pan_deg, r.tilt_deg]);
    }
    readings
        .iter()
        .map(|r| {
            let n = idx.within([r.pan_deg, r.tilt_deg], radius);
            let s: f64 = n.iter().map(|&i| z[i]).sum();
            s / (n.len().max(1) as f64).sqrt()
        })
        .collect()
}

/// The online detector of a running gas scan: scores each reading as it arrives against a
/// running ambient estimate, and says whether it (or its neighbourhood) alarms.
#[derive(Debug, Clone)]
pub struct OnlineDetector {
    cfg: DetectConfig,
    beam_deg: f64,
    ambient_ppm: f64,
    absolute_ppm_m: f64,
    depth: Option<DepthGrid>,
    ratios: Vec<f64>,
    recent: Vec<f64>,
    index: Neighbours,
    z: Vec<f64>,
    last: Option<Reading>,
}

/// The online verdict on one reading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Verdict {
    /// The reading's own score.
    pub score: Score,
    /// The Stouffer score of its neighbourhood.
    pub neighbourhood_z: f64,
    /// Whether it alarms.
    pub alarm: bool,
}

impl OnlineDetector {
    /// A detector; `absolute_ppm_m` is an excess that alarms whatever σ says (the older fixed
    /// threshold, kept as a backstop for a wrong noise model).
    pub fn new(
        cfg: &DetectConfig,
        depth: Option<&DepthGrid>,
        beam_deg: f64,
        ambient_ppm: f64,
        absolute_ppm_m: f64,
    ) -> Self {
        OnlineDetector {
            cfg: *cfg,
            beam_deg,
            ambient_ppm,
            absolute_ppm_m,
            depth: depth.cloned(),
            ratios: Vec::new(),
            recent: Vec::new(),
            index: Neighbours::new(cfg.combine_radius_deg),
            z: Vec::new(),
            last: None,
        }
    }

    fn push_window(v: &mut Vec<f64>, x: f64, cap: usize) {
        v.push(x);
        if v.len() > cap.max(16) {
            v.remove(0);
        }
    }

    /// Scores one reading and updates the running estimates with it when it does not alarm.
    pub fn observe(&mut self, r: &Reading) -> Verdict {
        let (a, b) = blur_span(self.last.as_ref(), r, MAX_BLUR_DEG);
        self.last = Some(*r);
        let range = self
            .depth
            .as_ref()
            .and_then(|d| swept_background(d, a, b, self.beam_deg))
            .filter(|x| x.0 > 0.0);
        let ambient = ambient_estimate(&self.ratios, self.ambient_ppm);
        let fallback = robust(&self.recent);
        let off = range.is_none()
            && self
                .depth
                .as_ref()
                .is_some_and(|d| beyond_grid(d, [r.pan_deg, r.tilt_deg], self.beam_deg));
        let score = if off {
            unscored(&self.cfg, r)
        } else {
            score_with(&self.cfg, r, range, ambient, fallback)
        };
        let z = if score.z.is_finite() { score.z } else { 0.0 };
        let p = [r.pan_deg, r.tilt_deg];
        let near = self.index.within(p, self.cfg.combine_radius_deg);
        let sum: f64 = near.iter().map(|&i| self.z[i]).sum::<f64>() + z;
        // The footprint of a compact source can fall across the boundary of two readings of
        // a fast line (4° apart at the low-risk level, beyond the neighbourhood radius): the
        // pair's Stouffer sum is the matched filter for that case.
        let pair = match (self.z.last(), a != b) {
            (Some(&zp), true) => (zp + z) / std::f64::consts::SQRT_2,
            _ => f64::NEG_INFINITY,
        };
        let neighbourhood_z = (sum / ((near.len() + 1) as f64).sqrt()).max(pair);
        self.index.push(p);
        self.z.push(z);
        let t = self.cfg.alarm_z();
        let alarm = z > t || neighbourhood_z > t || score.excess_ppm_m > self.absolute_ppm_m;
        // A reading past the depth map is no sample of the background the fallback stands
        // for (its column's path is unknown): it stays out of the running estimates.
        if !alarm && !off {
            if let Some((range, _)) = range {
                Self::push_window(
                    &mut self.ratios,
                    r.ppm_m / range,
                    self.cfg.background_window,
                );
            }
            Self::push_window(&mut self.recent, r.ppm_m, self.cfg.background_window);
        }
        Verdict {
            score,
            neighbourhood_z,
            alarm,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// Standard normal draws (Box-Muller), so the test needs no distribution crate.
    fn normal(rng: &mut ChaCha8Rng) -> f64 {
        use rand::RngExt;
        let u: f64 = rng.random_range(1e-12..1.0);
        let v: f64 = rng.random_range(0.0..1.0);
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }

    /// The footprint-weighted mean of an exact range function at one pose, as the device
    /// sees it.
    fn exact(range: impl Fn(f64, f64) -> f64, p: [f64; 2]) -> f64 {
        let (mut w, mut s) = (0.0, 0.0);
        for (frac, az, wt) in footprint_rays() {
            let off = frac * 1.05 / 2.0;
            let cos_t = p[1].to_radians().cos();
            s += wt * range(p[0] + off * az.cos() / cos_t, p[1] + off * az.sin());
            w += wt;
        }
        s / w
    }

    #[test]
    fn a_reading_beyond_the_depth_grid_carries_no_evidence() {
        // A wall at 5 m over the window; the head turns 3° past its edge, where the RMLD
        // reads a farther surface: no path length there, so no alarm and no leak evidence.
        let w = super::super::Window {
            pan_deg: [-10.0, 10.0],
            tilt_deg: [-5.0, 5.0],
        };
        let mut depth = DepthGrid::for_window(&w, 1.0);
        for r in 0..depth.rows {
            for c in 0..depth.cols {
                depth.set(c, r, Some(5.0));
            }
        }
        let cfg = DetectConfig::default();
        let mut det = OnlineDetector::new(&cfg, Some(&depth), 1.05, 2.0, 50.0);
        let mut readings = Vec::new();
        for k in 0..40 {
            let r = Reading::at(k as f64 * 0.1, -10.0 + k as f64 * 0.5, 0.0, 10.0);
            assert!(!det.observe(&r).alarm);
            readings.push(r);
        }
        let past = Reading::at(10.0, 13.0, 0.0, 40.0);
        let v = det.observe(&past);
        assert!(!v.alarm && v.score.z == 0.0, "{v:?}");
        readings.push(past);
        let scores = score_all(&cfg, &readings, Some(&depth), 1.05, 2.0);
        assert_eq!(scores.last().map(|s| s.z), Some(0.0));
        // Inside the grid the same excess alarms.
        let inside = Reading::at(20.0, 9.0, 0.0, 40.0);
        assert!(det.observe(&inside).alarm);
    }

    #[test]
    fn a_grazing_floor_is_interpolated_not_widened() {
        let w = super::super::Window {
            pan_deg: [-10.0, 10.0],
            tilt_deg: [-20.0, -3.0],
        };
        let floor = |_: f64, t: f64| 1.5 / (-t).to_radians().sin();
        let mut depth = DepthGrid::for_window(&w, 1.0);
        for r in 0..depth.rows {
            for c in 0..depth.cols {
                let (p, t) = depth.angles(c, r);
                depth.set(c, r, Some(floor(p, t)));
            }
        }
        for tilt in [-7.3, -8.5, -10.6, -14.2] {
            let p = [1.3, tilt];
            let (m, e) = swept_background(&depth, p, p, 1.05).unwrap();
            let truth = exact(floor, p);
            // About 1.7 m of range per degree at -7°: the old half-spread widened σ by that.
            assert!((m - truth).abs() < 0.1, "{tilt}: {m} vs {truth}");
            assert!(e < 0.1, "{tilt}: error {e}");
            let spread = swept_footprint(&depth, p, p, 1.05).unwrap().half_spread_m;
            assert!(spread > 4.0 * e, "{tilt}: {spread} vs {e}");
        }
    }

    #[test]
    fn an_edge_between_cells_widens_sigma_by_where_it_may_be() {
        let w = super::super::Window {
            pan_deg: [-10.0, 10.0],
            tilt_deg: [-10.0, 10.0],
        };
        // A pipe 5 m away in front of a wall at 10 m, its lower edge anywhere between two
        // cells of the 1° grid: the grid is the same for every edge in (0, 1).
        for edge in [0.05, 0.3, 0.5, 0.7, 0.95] {
            let scene = move |_: f64, t: f64| {
                if t >= edge && t <= 3.0 + edge {
                    5.0
                } else {
                    10.0
                }
            };
            let mut depth = DepthGrid::for_window(&w, 1.0);
            for r in 0..depth.rows {
                for c in 0..depth.cols {
                    let (p, t) = depth.angles(c, r);
                    depth.set(c, r, Some(scene(p, t)));
                }
            }
            for tilt in [-0.2, 0.2, 0.5, 0.8, 1.2] {
                // A horizontal stretch of 4° (a low-risk reading along the edge).
                let (a, b) = ([-2.0, tilt], [2.0, tilt]);
                let (m, e) = swept_background(&depth, a, b, 1.05).unwrap();
                let truth = (0..BLUR_POSES)
                    .map(|k| {
                        let f = (k as f64 + 0.5) / BLUR_POSES as f64;
                        exact(scene, [a[0] + f * (b[0] - a[0]), tilt])
                    })
                    .sum::<f64>()
                    / BLUR_POSES as f64;
                assert!(
                    (m - truth).abs() <= 3.0 * e + 0.05,
                    "edge {edge}, tilt {tilt}: {m} ± {e} vs {truth}"
                );
            }
        }
    }

    /// The window's top line runs along a pipe whose upper edge the grid's last row does not
    /// see past: the upper half of each footprint looks over the pipe at the wall 7 m further
    /// on. Gas-free readings there read more than the grid predicts, all alike; the report's
    /// scoring counts the range past the grid as unknown and shared along the line, so nine of
    /// them summed stay below a leak, while a reading one row inside is ranged as before.
    #[test]
    fn a_line_along_the_grids_border_is_not_a_leak() {
        let cfg = DetectConfig::default();
        let w = super::super::Window {
            pan_deg: [-15.0, 15.0],
            tilt_deg: [-5.0, 10.0],
        };
        // The pipe covers tilt 7.5..10.05 at 5 m, the wall behind is at 12 m.
        let scene = |_: f64, t: f64| {
            if (7.5..=10.05).contains(&t) {
                5.0
            } else {
                12.0
            }
        };
        let mut depth = DepthGrid::for_window(&w, 1.0);
        for r in 0..depth.rows {
            for c in 0..depth.cols {
                let (p, t) = depth.angles(c, r);
                depth.set(c, r, Some(scene(p, t)));
            }
        }
        let past = |p: [f64; 2]| swept_footprint(&depth, p, p, 1.05).unwrap().past_grid_m;
        assert!(past([0.0, 10.0]) > 0.3, "{}", past([0.0, 10.0]));
        assert_eq!(past([0.0, 9.0]), 0.0);
        let ambient = 1.9;
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut readings = Vec::new();
        // Lines 1° apart at 10 °/s, ten readings a second, along pan (the top one at 10°).
        for (line, tilt) in [-4.0, -1.0, 2.0, 5.0, 8.0, 10.0].into_iter().enumerate() {
            for k in 0..=28 {
                let pan = -14.0 + k as f64;
                let col = ambient
                    * (0..BLUR_POSES)
                        .map(|b| {
                            exact(
                                scene,
                                [pan - 1.0 + (b as f64 + 0.5) / BLUR_POSES as f64, tilt],
                            )
                        })
                        .sum::<f64>()
                    / BLUR_POSES as f64;
                let t = line as f64 * 10.0 + k as f64 * 0.1;
                readings.push(Reading::at(
                    t,
                    pan,
                    tilt,
                    col + cfg.sigma(col) * normal(&mut rng),
                ));
            }
        }
        let scores = score_all(&cfg, &readings, Some(&depth), 1.05, ambient);
        let mut top: Vec<f64> = readings
            .iter()
            .zip(&scores)
            .filter(|(r, _)| r.tilt_deg == 10.0)
            .map(|(_, s)| s.z)
            .collect();
        top.sort_by(|a, b| b.total_cmp(a));
        let stouffer = top.iter().take(9).sum::<f64>() / 3.0;
        assert!(
            stouffer < cfg.leak_z(),
            "{stouffer} σ along the border: {top:?}"
        );
        // The excess is real (the footprint sees the wall): the grid alone would call it gas.
        let excess: f64 = readings
            .iter()
            .zip(&scores)
            .filter(|(r, _)| r.tilt_deg == 10.0)
            .map(|(_, s)| s.excess_ppm_m)
            .sum::<f64>()
            / top.len() as f64;
        assert!(excess > 2.0 * cfg.sigma(9.5), "mean excess {excess}");
    }

    #[test]
    fn the_first_reading_of_a_line_spans_like_the_next_and_a_lone_one_is_unranged() {
        let r = |t: f64, pan: f64| Reading::at(t, pan, 0.0, 10.0);
        let line = [
            r(0.0, 4.0),
            r(0.1, 8.0),
            r(0.2, 12.0),
            r(5.0, 3.0),
            r(9.0, 6.0),
        ];
        assert_eq!(
            offline_span(&line, 0, &line[0]),
            Some(([0.0, 0.0], [4.0, 0.0]))
        );
        assert_eq!(
            offline_span(&line, 1, &line[1]),
            Some(([4.0, 0.0], [8.0, 0.0]))
        );
        assert_eq!(offline_span(&line, 3, &line[3]), None);
        assert_eq!(offline_span(&line, 4, &line[4]), None);
    }

    #[test]
    fn quantiles() {
        for (p, z) in [(0.5, 0.0), (0.1587, 1.0), (2.275e-2, 2.0), (2.867e-7, 5.0)] {
            assert!((z_for_rate(p) - z).abs() < 2e-3, "{p}: {}", z_for_rate(p));
        }
        assert!(z_for_rate(f64::NAN) > 3.0 && z_for_rate(0.0) < 40.0);
    }

    #[test]
    fn gas_free_noise_rarely_alarms_and_the_weak_excess_does() {
        let cfg = DetectConfig::default();
        let w = super::super::Window {
            pan_deg: [-40.0, 40.0],
            tilt_deg: [-20.0, 20.0],
        };
        let mut depth = DepthGrid::for_window(&w, 1.0);
        for x in depth.ranges_m.iter_mut() {
            *x = Some(4.2);
        }
        let mut det = OnlineDetector::new(&cfg, Some(&depth), 1.05, 1.9, 50.0);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut alarms = 0;
        let mut n = 0;
        for line in 0..10 {
            for k in 0..=80 {
                let bg = 2.0 * 4.2;
                let r = Reading::at(
                    n as f64 * 0.1,
                    -40.0 + k as f64,
                    -20.0 + 4.0 * line as f64,
                    bg + cfg.sigma(bg) * normal(&mut rng),
                );
                n += 1;
                alarms += usize::from(det.observe(&r).alarm);
            }
        }
        assert!(alarms <= 2, "{alarms} alarms in {n} gas-free readings");
        // The weak excess: 17.8 ppm·m over about 8 is more than 4 σ.
        let weak = Reading::at(100.0, 0.5, 18.0, 17.8);
        let v = det.observe(&weak);
        assert!(v.alarm && v.score.z > 4.0, "{v:?}");
    }
}
