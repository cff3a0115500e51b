//! Cylinder hypotheses from pairs of normals, scored on a subset, and their refinement.

use nalgebra::{SMatrix, SVector};
use rand_chacha::ChaCha8Rng;

use super::radial;
use super::validate::validate_cylinder;
use crate::planning::segment::{
    adaptive_iterations, arr, cylinder_tol, draw_index, moments, v, CylinderModel, V3,
};
use crate::planning::PlannerConfig;

pub(super) fn ransac_cylinder(
    pts: &[[f64; 3]],
    normals: &[[f64; 3]],
    noise: &[f64],
    idx: &[usize],
    cfg: &PlannerConfig,
    rng: &mut ChaCha8Rng,
) -> Option<CylinderModel> {
    let cp = cfg.cylinder;
    let cos_a = cp.normal_angle_deg.to_radians().cos();
    let sub: Vec<usize> = if idx.len() > 1500 {
        (0..1500).map(|_| idx[draw_index(rng, idx.len())]).collect()
    } else {
        idx.to_vec()
    };
    // The best few distinct hypotheses, best first: when the best is refused (two facets
    // of a box beside the pipe, a flat patch), the next distinct one is validated instead of
    // giving the whole point set up to the thin-pipe stage.
    let mut tops: Vec<(f64, usize, CylinderModel)> = Vec::with_capacity(MAX_HYPOTHESES + 1);
    let cos_same = 5f64.to_radians().cos();
    let mut iters = cp.max_iterations.max(1);
    let mut it = 0;
    while it < iters {
        it += 1;
        let i = idx[draw_index(rng, idx.len())];
        let j = idx[draw_index(rng, idx.len())];
        let (ni, nj) = (v(normals[i]), v(normals[j]));
        let ax = ni.cross(&nj);
        if ax.norm() < 0.1 {
            continue;
        }
        let a = ax.normalize();
        // Closest points of the two normal lines: both pass through the axis.
        let (pi, pj) = (v(pts[i]), v(pts[j]));
        let w0 = pi - pj;
        let (b, d, e) = (ni.dot(&nj), ni.dot(&w0), nj.dot(&w0));
        let den = 1.0 - b * b;
        if den < 1e-9 {
            continue;
        }
        let s = (b * e - d) / den;
        let t = (e - b * d) / den;
        let centre = (pi + ni * s + pj + nj * t) / 2.0;
        let model = CylinderModel {
            point: arr(&centre),
            axis: arr(&a),
            radius: 0.0,
            inliers: 0,
            thin: false,
        };
        let r = (radial(&model, pi).0 + radial(&model, pj).0) / 2.0;
        if !(r >= cp.min_radius_m && r <= cp.max_radius_m) || s > 0.0 || t > 0.0 {
            continue;
        }
        let model = CylinderModel { radius: r, ..model };
        let mut score = 0.0;
        let mut count = 0;
        for &k in &sub {
            let (rho, u) = radial(&model, v(pts[k]));
            let dist = (rho - r).abs();
            let tol = cylinder_tol(cfg, noise[k]);
            if dist < tol {
                let cn = v(normals[k]).dot(&u).abs();
                if cn >= cos_a {
                    score += (1.0 - cp.normal_weight) * (1.0 - dist / tol) + cp.normal_weight * cn;
                    count += 1;
                }
            }
        }
        if count == 0 {
            continue;
        }
        if tops.first().is_none_or(|b| score > b.0) {
            iters = adaptive_iterations(0.999, count as f64 / sub.len() as f64, 2, iters)
                .max(30)
                .min(cp.max_iterations.max(1));
        }
        // Same surface as a kept hypothesis: axes within 5°, axis lines and radii within a
        // third of the radius; keep the better of the two.
        let same = tops.iter().position(|(_, _, m)| {
            v(m.axis).dot(&a).abs() >= cos_same
                && (m.radius - r).abs() <= m.radius.max(r) / 3.0
                && radial(m, centre).0 <= m.radius.max(r) / 3.0
        });
        match same {
            Some(k) if tops[k].0 >= score => continue,
            Some(k) => {
                tops.remove(k);
            }
            None => {}
        }
        let at = tops.iter().position(|t| t.0 < score).unwrap_or(tops.len());
        if at < MAX_HYPOTHESES {
            tops.insert(at, (score, count, model));
            tops.truncate(MAX_HYPOTHESES);
        }
    }
    tops.into_iter().find_map(|(_, count, model)| {
        validate_cylinder(model, count, sub.len(), pts, normals, noise, idx, cfg)
    })
}

/// Distinct hypotheses kept per point set for validation.
const MAX_HYPOTHESES: usize = 4;

/// Geometric least squares (Levenberg-Marquardt) over axis direction, axis point and radius.
pub(super) fn refine_cylinder(
    init: &CylinderModel,
    pts: &[[f64; 3]],
    idx: &[usize],
) -> CylinderModel {
    // An evenly strided subset is as accurate for 5 parameters and bounds the cost.
    let stride = (idx.len() / 1500).max(1);
    let sub: Vec<usize> = idx.iter().copied().step_by(stride).collect();
    let idx = &sub[..];
    let a0 = v(init.axis).normalize();
    // Tangent basis of the axis direction.
    let helper = if a0.x.abs() < 0.9 { V3::x() } else { V3::y() };
    let u = a0.cross(&helper).normalize();
    let w = a0.cross(&u);
    let (mut c, _) = moments(pts, idx);
    // Move the reference point to the axis foot nearest the centroid.
    let d = c - v(init.point);
    c = v(init.point) + a0 * d.dot(&a0);
    let base = c;
    // Parameters: axis tilt (alpha, beta), point offset (x, y) in the u/w plane, radius.
    let mut x = SVector::<f64, 5>::new(0.0, 0.0, 0.0, 0.0, init.radius);
    let model_of = |x: &SVector<f64, 5>| {
        let a = (a0 + u * x[0] + w * x[1]).normalize();
        let p = base + u * x[2] + w * x[3];
        (a, p, x[4])
    };
    let residuals = |x: &SVector<f64, 5>| -> Vec<f64> {
        let (a, p, r) = model_of(x);
        idx.iter()
            .map(|&i| {
                let d = v(pts[i]) - p;
                (d - a * d.dot(&a)).norm() - r
            })
            .collect()
    };
    let mut lambda = 1e-3;
    let mut res = residuals(&x);
    let mut cost: f64 = res.iter().map(|r| r * r).sum();
    for _ in 0..15 {
        let mut jtj = SMatrix::<f64, 5, 5>::zeros();
        let mut jtr = SVector::<f64, 5>::zeros();
        let h = 1e-6;
        let mut cols: Vec<Vec<f64>> = Vec::with_capacity(5);
        for k in 0..5 {
            let mut xp = x;
            xp[k] += h;
            let rp = residuals(&xp);
            cols.push(rp.iter().zip(&res).map(|(a, b)| (a - b) / h).collect());
        }
        for (n, r) in res.iter().enumerate() {
            let jrow = SVector::<f64, 5>::from_fn(|k, _| cols[k][n]);
            jtj += jrow * jrow.transpose();
            jtr += jrow * *r;
        }
        let mut improved = false;
        for _ in 0..5 {
            let mut a = jtj;
            for k in 0..5 {
                a[(k, k)] *= 1.0 + lambda;
                a[(k, k)] += 1e-12;
            }
            let Some(step) = a.lu().solve(&(-jtr)) else {
                break;
            };
            let xn = x + step;
            let rn = residuals(&xn);
            let cn: f64 = rn.iter().map(|r| r * r).sum();
            if cn.is_finite() && cn < cost {
                x = xn;
                res = rn;
                let done = cost - cn < 1e-12 * cost.max(1e-30);
                cost = cn;
                lambda = (lambda * 0.3).max(1e-9);
                improved = !done;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    let (a, p, r) = model_of(&x);
    if !(a.iter().all(|q| q.is_finite()) && p.iter().all(|q| q.is_finite()) && r.is_finite()) {
        return *init;
    }
    CylinderModel {
        point: arr(&p),
        axis: arr(&a),
        radius: r.abs(),
        inliers: idx.len(),
        thin: false,
    }
}
