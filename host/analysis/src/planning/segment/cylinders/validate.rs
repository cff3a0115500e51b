//! Acceptance of a hypothesis: support, not a plane, one curved surface.

use super::ransac::refine_cylinder;
use super::{cylinder_band, cylinder_inliers, radial};
use crate::planning::segment::planes::fit_plane;
use crate::planning::segment::{cylinder_tol, v, CylinderModel};
use crate::planning::PlannerConfig;

/// Refines a scored hypothesis on the point set `idx` and accepts it when it is one curved
/// surface with enough support (`count` of the `scored` points it was scored on).
#[allow(clippy::too_many_arguments)]
pub(super) fn validate_cylinder(
    model: CylinderModel,
    count: usize,
    scored: usize,
    pts: &[[f64; 3]],
    normals: &[[f64; 3]],
    noise: &[f64],
    idx: &[usize],
    cfg: &PlannerConfig,
) -> Option<CylinderModel> {
    let cp = cfg.cylinder;
    let mut model = model;
    if count < cp.min_points.min(scored) / 2 {
        return None;
    }
    for _ in 0..2 {
        let inl = cylinder_inliers(&model, pts, normals, noise, idx, cfg, true);
        if inl.len() < cp.min_points {
            return None;
        }
        model = refine_cylinder(&model, pts, &inl);
    }
    let mut inl = cylinder_inliers(&model, pts, normals, noise, idx, cfg, true);
    // Normals of a pipe a few grid cells across are averaged over much of its arc, biased
    // towards the view direction, so the hypotheses built from them overestimate the
    // radius; the narrow band of such a model holds only the middle of the arc, which a
    // larger circle fits as well as the true one, and the refit stays there. Refitting from
    // a wider band (shrinking back to the inlier distance) lets the flanks of the arc pull
    // it to the true radius; the regrown model is kept when it explains more points.
    let mut grown = model;
    for widen in [3.0, 2.0, 1.5] {
        let band = cylinder_band(&grown, pts, noise, idx, cfg, widen);
        if band.len() < cp.min_points {
            break;
        }
        grown = refine_cylinder(&grown, pts, &band);
    }
    let grown_inl = cylinder_inliers(&grown, pts, normals, noise, idx, cfg, true);
    if grown_inl.len() > inl.len() {
        model = grown;
        inl = grown_inl;
    }
    if !(model.radius >= cp.min_radius_m && model.radius <= cp.max_radius_m)
        || inl.len() < cp.min_points
    {
        return None;
    }
    // A flat patch fits a large cylinder too: reject when a plane explains it as well. Judged
    // on every point near the surface, whatever its normal: on a pipe a few samples across
    // only the middle of the arc has normals near the radial direction, and that strip alone
    // is nearly flat, while the whole visible arc curves by the radius.
    let band = cylinder_band(&model, pts, noise, idx, cfg, 1.0);
    let band = if band.len() >= inl.len() {
        band
    } else {
        inl.clone()
    };
    if let Some(h) = fit_plane(pts, &band) {
        let plane_rms = (band
            .iter()
            .map(|&i| (h.n.dot(&v(pts[i])) + h.d).powi(2))
            .sum::<f64>()
            / band.len() as f64)
            .sqrt();
        let cyl_rms = (band
            .iter()
            .map(|&i| (radial(&model, v(pts[i])).0 - model.radius).powi(2))
            .sum::<f64>()
            / band.len() as f64)
            .sqrt();
        let tol = band
            .iter()
            .map(|&i| cylinder_tol(cfg, noise[i]))
            .sum::<f64>()
            / band.len().max(1) as f64;
        // On a flat patch the two residuals are the same noise. A pipe whose radius is many
        // inlier distances curves far beyond it: the plane's residuals are at least half
        // again the circle's. One whose radius is only a few inlier distances (a pipe about
        // four samples across) curves by less, but over many points that is still well
        // beyond the residuals' own scatter (a relative standard error of 1/√(2n)): there
        // three standard errors suffice.
        let small = model.radius < 4.0 * tol;
        let factor = if small {
            1.0 + (3.0 / (2.0 * band.len() as f64).sqrt()).max(0.1)
        } else {
            1.5
        };
        if plane_rms < factor * cyl_rms + if small { 0.05 } else { 0.2 } * tol {
            return None;
        }
    }
    if !surface_consistent(&model, pts, &inl) {
        return None;
    }
    Some(CylinderModel {
        inliers: inl.len(),
        ..model
    })
}

/// Whether the inliers of a cylinder hypothesis are one curved surface and not facets: a
/// box's or beam's 90° edge, or a wall corner, fits a cylinder through the two faces near
/// their tangent lines, with a hole in between where the corner bulges out of the band.
/// Around the axis the inliers must cover the visible arc without a gap (each eighth of the
/// arc's span holds a tenth of its share of the points at least), and two straight lines
/// meeting at a corner (the best split of the arc) must not explain the cross-section
/// clearly better (half the squared residuals) than the circle.
fn surface_consistent(c: &CylinderModel, pts: &[[f64; 3]], inl: &[usize]) -> bool {
    let a = v(c.axis).normalize();
    let centre = v(c.point);
    let to_sensor = -centre - a * (-centre).dot(&a);
    let Some(e1) = to_sensor.try_normalize(1e-12) else {
        return true; // looking down the axis: nothing to tell
    };
    let e2 = a.cross(&e1);
    // Cross-section coordinates and angle around the axis (0 facing the sensor).
    let mut xs: Vec<(f64, f64, f64)> = inl
        .iter()
        .map(|&i| {
            let d = v(pts[i]) - centre;
            let (x, y) = (d.dot(&e1), d.dot(&e2));
            (y.atan2(x), x, y)
        })
        .collect();
    let n = xs.len();
    if n < 8 {
        return false;
    }
    xs.sort_by(|p, q| p.0.total_cmp(&q.0));
    let (lo, hi) = (xs[n / 20].0, xs[n - 1 - n / 20].0);
    let span = hi - lo;
    if span <= 1e-9 {
        return false;
    }
    const BINS: usize = 8;
    let mut hist = [0usize; BINS];
    for p in &xs {
        if p.0 >= lo && p.0 <= hi {
            hist[(((p.0 - lo) / span * BINS as f64) as usize).min(BINS - 1)] += 1;
        }
    }
    let share = n as f64 / BINS as f64;
    if hist.iter().any(|&h| (h as f64) < 0.1 * share) {
        return false;
    }
    // Circle residuals against the best corner of two lines.
    let circle: f64 = xs
        .iter()
        .map(|p| (p.1.hypot(p.2) - c.radius).powi(2))
        .sum::<f64>();
    let line_ss = |part: &[(f64, f64, f64)]| -> f64 {
        let m = part.len() as f64;
        if part.len() < 3 {
            return 0.0;
        }
        let (mx, my) = part
            .iter()
            .fold((0.0, 0.0), |(sx, sy), p| (sx + p.1 / m, sy + p.2 / m));
        let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
        for p in part {
            let (dx, dy) = (p.1 - mx, p.2 - my);
            sxx += dx * dx;
            sxy += dx * dy;
            syy += dy * dy;
        }
        // Smallest eigenvalue of the 2x2 scatter: the squared residuals of the best line.
        let tr = sxx + syy;
        let det = sxx * syy - sxy * sxy;
        (tr / 2.0 - ((tr * tr / 4.0 - det).max(0.0)).sqrt()).max(0.0)
    };
    let best_corner = (5..=15)
        .map(|k| {
            let cut = n * k / 20;
            line_ss(&xs[..cut]) + line_ss(&xs[cut..])
        })
        .fold(f64::INFINITY, f64::min);
    best_corner >= 0.5 * circle
}
