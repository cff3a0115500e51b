//! Fallback for pipes too thin for normals: line RANSAC, shape checks, plane-edge bands.

use rand_chacha::ChaCha8Rng;

use crate::planning::segment::planes::fit_plane;
use crate::planning::segment::{
    arr, draw_index, eigen_sorted, moments, v, CellIndex, CylinderModel, Label, V3,
};
use crate::planning::{DepthGrid, PlannerConfig};

/// How many of the points `idx` have a point labelled plane in one of the 8 neighbouring
/// grid cells at nearly the same range (2 cm plus three footprints: the same surface
/// continuing, not a wall a little behind a pipe).
pub(super) fn borders_planes(
    idx: &[usize],
    pts: &[[f64; 3]],
    cells: &[usize],
    labels: &[Label],
    ci: &CellIndex,
    grid: &DepthGrid,
) -> usize {
    let step_rad = grid.step_deg.to_radians();
    idx.iter()
        .filter(|&&i| {
            let r0 = v(pts[i]).norm();
            let (col, row) = ((cells[i] % ci.cols) as i64, (cells[i] / ci.cols) as i64);
            (-1i64..=1).any(|dr| {
                (-1i64..=1).any(|dc| {
                    let (c2, r2) = (col + dc, row + dr);
                    if (dr == 0 && dc == 0)
                        || c2 < 0
                        || r2 < 0
                        || c2 >= ci.cols as i64
                        || r2 >= ci.rows as i64
                    {
                        return false;
                    }
                    ci.points_in(r2 as usize * ci.cols + c2 as usize)
                        .iter()
                        .any(|&j| {
                            let j = j as usize;
                            let r1 = v(pts[j]).norm();
                            matches!(labels[j], Label::Plane(_))
                                && (r1 - r0).abs() <= 0.02 + 3.0 * step_rad * r0.min(r1)
                        })
                })
            })
        })
        .count()
}

/// Points of `idx` near the best 3-D line through two of them (tolerance one grid footprint
/// plus 2 cm), the line found by RANSAC; `None` when no line holds 5 points.
pub(super) fn ransac_line(
    pts: &[[f64; 3]],
    idx: &[usize],
    grid: &DepthGrid,
    rng: &mut ChaCha8Rng,
) -> Option<Vec<usize>> {
    if idx.len() < 5 {
        return None;
    }
    let step_rad = grid.step_deg.to_radians();
    let sub: Vec<usize> = if idx.len() > 800 {
        (0..800).map(|_| idx[draw_index(rng, idx.len())]).collect()
    } else {
        idx.to_vec()
    };
    let near = |a: V3, d: V3, p: V3| {
        let q = p - a;
        let tol = step_rad * p.norm() + 0.02;
        (q - d * q.dot(&d)).norm_squared() < tol * tol
    };
    let mut best: Option<(usize, V3, V3)> = None;
    for _ in 0..150 {
        let a = v(pts[sub[draw_index(rng, sub.len())]]);
        let b = v(pts[sub[draw_index(rng, sub.len())]]);
        let d = b - a;
        if d.norm() < 0.1 {
            continue;
        }
        let d = d.normalize();
        let score = sub.iter().filter(|&&k| near(a, d, v(pts[k]))).count();
        if best.is_none_or(|bst| score > bst.0) {
            best = Some((score, a, d));
        }
    }
    let (_, a, d) = best?;
    let inl: Vec<usize> = idx
        .iter()
        .copied()
        .filter(|&k| near(a, d, v(pts[k])))
        .collect();
    (inl.len() >= 5).then_some(inl)
}

/// A thin, elongated, non-planar cluster as a cylinder: principal direction + visible width.
pub(super) fn thin_cylinder(
    pts: &[[f64; 3]],
    noise: &[f64],
    idx: &[usize],
    grid: &DepthGrid,
    cfg: &PlannerConfig,
) -> Option<CylinderModel> {
    if idx.len() < 5 {
        return None;
    }
    let (c, m) = moments(pts, idx);
    let (vals, vecs) = eigen_sorted(m);
    let (l0, l1, l2) = (vals[0].max(0.0), vals[1].max(0.0), vals[2].max(0.0));
    let length = (12.0 * l2).sqrt();
    let a = vecs[2].normalize();
    let range = c.norm();
    let footprint = grid.step_deg.to_radians() * range;
    // Elongated: at least 6 footprints long and 4x longer than wide.
    if length < 6.0 * footprint || l1.sqrt() * 4.0 > l2.sqrt() {
        return None;
    }
    let view = c / range.max(1e-9);
    let lateral = a.cross(&view);
    if lateral.norm() < 0.2 {
        return None; // pointing at the sensor: width is not observable
    }
    let lateral = lateral.normalize();
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for &i in idx {
        let s = (v(pts[i]) - c).dot(&lateral);
        lo = lo.min(s);
        hi = hi.max(s);
    }
    let width = hi - lo + footprint;
    let radius = width / 2.0;
    let _ = l0;
    if !(radius >= cfg.cylinder.min_radius_m && radius <= cfg.cylinder.max_radius_m) {
        return None;
    }
    // The fallback is for pipes too thin for normals (under ~5 samples across); a wider
    // cluster the normal fit did not take is a strip of something else (a beam's flange seen
    // face on, a box's edge band).
    if width > 5.0 * footprint {
        return None;
    }
    // A strip 3-5 samples wide is flat in depth where a pipe's surface curves away from the
    // sensor by a quarter of its radius: the best plane's residuals of an arc are about a
    // tenth of its width (0.11 for a half circle), a strip's are the range noise alone. The
    // cut sits between the two in quadrature, so a far strip whose noise exceeds 5 % of its
    // width is still recognised as flat.
    if width >= 3.0 * footprint {
        if let Some(h) = fit_plane(pts, idx) {
            let rms = (idx
                .iter()
                .map(|&i| (h.n.dot(&v(pts[i])) + h.d).powi(2))
                .sum::<f64>()
                / idx.len() as f64)
                .sqrt();
            let sigma = idx.iter().map(|&i| noise[i]).sum::<f64>() / idx.len() as f64;
            if rms * rms < sigma * sigma + (0.05 * width).powi(2) {
                return None;
            }
        }
    }
    let axis_point = c + view * radius;
    Some(CylinderModel {
        point: arr(&axis_point),
        axis: arr(&a),
        radius,
        inliers: idx.len(),
        thin: true,
    })
}
