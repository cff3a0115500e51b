//! Layer 2: iterative RANSAC planes, split into connected patches that must be flat and wide.

use super::draw_index;
use nalgebra::{SMatrix, SVector};

use super::{
    adaptive_iterations, arr, eigen_sorted, grid_components, moments, plane_tol, v, Label,
    PlaneModel, Segmenter, V3,
};
use crate::planning::{DepthGrid, PlannerConfig};

impl Segmenter<'_> {
    /// Layer 2: extracts planes one at a time and labels their points; the strips it finds
    /// curved or narrow are left unlabelled for the cylinder layer.
    pub(super) fn planes(&mut self, curvature: &[f64]) -> Vec<PlaneModel> {
        let (pts, cells, normals, grid, cfg, noise) = (
            self.pts,
            self.cells,
            self.normals,
            self.grid,
            self.cfg,
            self.noise,
        );
        let (ci, rng, labels) = (&mut self.ci, &mut self.rng, &mut self.labels);
        let n_pts = pts.len();
        let mut planes = Vec::new();
        let pp = cfg.plane;
        let min_support = pp
            .min_points
            .max((pp.min_fraction * n_pts as f64) as usize)
            .max(3);
        let cos_plane = pp.normal_angle_deg.to_radians().cos();
        let mut remaining: Vec<usize> = (0..n_pts).collect();
        let mut excluded_mask = vec![false; n_pts];
        let mut failures = 0;
        while planes.len() < pp.max_planes && remaining.len() >= min_support && failures < 3 {
            // Score hypotheses on a subsample: exact counts are only needed for the winner.
            let sub: Vec<usize> = if remaining.len() > 3000 {
                (0..3000)
                    .map(|_| remaining[draw_index(rng, remaining.len())])
                    .collect()
            } else {
                remaining.clone()
            };
            // Hypotheses from a point and its (low-curvature) normal: one sample per hypothesis, so
            // the adaptive count log(1-p)/log(1-w) stays small even for planes of a few percent.
            let mut best: Option<(usize, PlaneHyp)> = None;
            let mut iters = pp.max_iterations.max(1);
            let mut it = 0;
            while it < iters {
                it += 1;
                let i = remaining[draw_index(rng, remaining.len())];
                let hyp = if it % 4 == 0 {
                    // Every fourth hypothesis is a classic 3-point sample (no normal needed).
                    let a = pts[i];
                    let b = pts[sub[draw_index(rng, sub.len())]];
                    let c = pts[sub[draw_index(rng, sub.len())]];
                    let n = (v(b) - v(a)).cross(&(v(c) - v(a)));
                    if n.norm() < 1e-9 {
                        continue;
                    }
                    let n = n.normalize();
                    PlaneHyp {
                        n,
                        d: -n.dot(&v(a)),
                    }
                } else {
                    if curvature[i] > 0.05 {
                        continue;
                    }
                    let n = v(normals[i]);
                    PlaneHyp {
                        n,
                        d: -n.dot(&v(pts[i])),
                    }
                };
                let score = sub
                    .iter()
                    .filter(|&&j| {
                        (hyp.n.dot(&v(pts[j])) + hyp.d).abs() < plane_tol(cfg, noise[j])
                            && hyp.n.dot(&v(normals[j])).abs() >= cos_plane
                    })
                    .count();
                if best.as_ref().is_none_or(|b| score > b.0) {
                    iters = adaptive_iterations(
                        pp.probability,
                        score as f64 / sub.len() as f64,
                        1,
                        pp.max_iterations.max(1),
                    )
                    .max(20);
                    best = Some((score, hyp));
                }
            }
            let Some((_, hyp)) = best else {
                failures += 1;
                continue;
            };
            // PCA refit twice on all remaining points.
            let mut h = hyp;
            let mut inl = plane_inliers(
                &h,
                pts,
                normals,
                &remaining,
                |i| plane_tol(cfg, noise[i]),
                cos_plane,
            );
            for _ in 0..2 {
                match fit_plane(pts, &inl) {
                    Some(h2) => h = h2,
                    None => break,
                }
                inl = plane_inliers(
                    &h,
                    pts,
                    normals,
                    &remaining,
                    |i| plane_tol(cfg, noise[i]),
                    cos_plane,
                );
            }
            if inl.len() < min_support {
                failures += 1;
                continue;
            }
            // Coplanar patches far apart are separate planes.
            let mut accepted = false;
            let mut excluded = false;
            for comp in grid_components(ci, grid.step_deg, cells, &inl, pts, false, 2) {
                if comp.len() < min_support {
                    continue;
                }
                let Some(hc) = fit_plane(pts, &comp) else {
                    continue;
                };
                if !is_flat_patch(&hc, pts, normals, &comp, grid, cfg) {
                    // A strip of a pipe or a facet of a tank: keep it for the cylinder layer and
                    // never seed planes from it again.
                    for &i in &comp {
                        excluded_mask[i] = true;
                    }
                    excluded = true;
                    continue;
                }
                let id = planes.len();
                for &i in &comp {
                    labels[i] = Label::Plane(id);
                }
                planes.push(PlaneModel {
                    normal: arr(&hc.n),
                    d: hc.d,
                    inliers: comp.len(),
                });
                accepted = true;
            }
            if accepted || excluded {
                remaining.retain(|&i| labels[i] == Label::None && !excluded_mask[i]);
                failures = 0;
            } else {
                failures += 1;
            }
        }

        planes
    }
}

/// Most planes [`local_plane`] may add in one segmentation.
pub(super) const MAX_LOCAL_PLANES: usize = 64;

/// The largest flat, wide patch among one object's leftover points `idx` (a face of a box, a
/// cabinet or a beam too small for the global plane layer's minimum support, which is a
/// fraction of the whole cloud), as a plane model and its points; `None` when there is none.
/// The patch must pass the global layer's test (wide and not curved), so a pipe's front
/// strip or a tank's mantle stay for the cylinder layer.
#[allow(clippy::too_many_arguments)]
pub(super) fn local_plane(
    pts: &[[f64; 3]],
    normals: &[[f64; 3]],
    noise: &[f64],
    cells: &[usize],
    idx: &[usize],
    grid: &DepthGrid,
    cfg: &PlannerConfig,
    rng: &mut rand_chacha::ChaCha8Rng,
    ci: &mut super::CellIndex,
) -> Option<(PlaneModel, Vec<usize>)> {
    let pp = cfg.plane;
    if idx.len() < pp.min_points {
        return None;
    }
    let cos_plane = pp.normal_angle_deg.to_radians().cos();
    let sub: Vec<usize> = if idx.len() > 600 {
        (0..600).map(|_| idx[draw_index(rng, idx.len())]).collect()
    } else {
        idx.to_vec()
    };
    let mut best: Option<(usize, PlaneHyp)> = None;
    for _ in 0..48 {
        let i = idx[draw_index(rng, idx.len())];
        let n = v(normals[i]);
        if n.norm() < 0.5 {
            continue;
        }
        let hyp = PlaneHyp {
            n,
            d: -n.dot(&v(pts[i])),
        };
        let score = sub
            .iter()
            .filter(|&&j| {
                (hyp.n.dot(&v(pts[j])) + hyp.d).abs() < plane_tol(cfg, noise[j])
                    && hyp.n.dot(&v(normals[j])).abs() >= cos_plane
            })
            .count();
        if best.as_ref().is_none_or(|b| score > b.0) {
            best = Some((score, hyp));
        }
    }
    let (score, mut h) = best?;
    if score * idx.len() < pp.min_points * sub.len() {
        return None;
    }
    let tol = |i: usize| plane_tol(cfg, noise[i]);
    let mut inl = plane_inliers(&h, pts, normals, idx, tol, cos_plane);
    for _ in 0..2 {
        match fit_plane(pts, &inl) {
            Some(h2) => h = h2,
            None => return None,
        }
        inl = plane_inliers(&h, pts, normals, idx, tol, cos_plane);
    }
    let comp = grid_components(ci, grid.step_deg, cells, &inl, pts, false, 1)
        .into_iter()
        .max_by_key(Vec::len)?;
    if comp.len() < pp.min_points {
        return None;
    }
    let hc = fit_plane(pts, &comp)?;
    if !is_flat_patch(&hc, pts, normals, &comp, grid, cfg) {
        return None;
    }
    Some((
        PlaneModel {
            normal: arr(&hc.n),
            d: hc.d,
            inliers: comp.len(),
        },
        comp,
    ))
}

/// A plane hypothesis `n · x + d = 0`, unit normal towards the sensor.
pub(super) struct PlaneHyp {
    /// Unit normal.
    pub(super) n: V3,
    /// Offset, m.
    pub(super) d: f64,
}

fn plane_inliers(
    h: &PlaneHyp,
    pts: &[[f64; 3]],
    normals: &[[f64; 3]],
    idx: &[usize],
    thr: impl Fn(usize) -> f64,
    cos_a: f64,
) -> Vec<usize> {
    idx.iter()
        .copied()
        .filter(|&i| {
            let p = v(pts[i]);
            (h.n.dot(&p) + h.d).abs() < thr(i) && h.n.dot(&v(normals[i])).abs() >= cos_a
        })
        .collect()
}

/// PCA plane through the points `idx` (least squares, oriented towards the sensor).
pub(super) fn fit_plane(pts: &[[f64; 3]], idx: &[usize]) -> Option<PlaneHyp> {
    if idx.len() < 3 {
        return None;
    }
    let (c, m) = moments(pts, idx);
    let (_, vecs) = eigen_sorted(m);
    let mut n = vecs[0].normalize();
    if !n.iter().all(|x| x.is_finite()) {
        return None;
    }
    // Orient towards the sensor, as the normals are.
    if n.dot(&c) > 0.0 {
        n = -n;
    }
    Some(PlaneHyp { n, d: -n.dot(&c) })
}

/// Fewest footprints across a narrow patch accepted as a face (its normals must be
/// estimated from points of the face itself for their turn to mean anything).
const NARROW_FACE_FOOTPRINTS: f64 = 3.0;

/// How fast the normals of the points `idx` turn across the patch (centroid `c`, in-plane
/// axes `axes`), 1/m: the larger least-squares slope of each in-plane normal component
/// against the position along its axis (1/r on a cylinder's strip, about 0 on a face).
fn normal_turn(pts: &[[f64; 3]], normals: &[[f64; 3]], idx: &[usize], c: V3, axes: [V3; 2]) -> f64 {
    let mut turn = 0.0f64;
    for e in axes {
        let (mut sx, mut sy, mut sxx, mut sxy, mut n) = (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0.0f64);
        for &i in idx {
            let x = (v(pts[i]) - c).dot(&e);
            let y = v(normals[i]).dot(&e);
            sx += x;
            sy += y;
            sxx += x * x;
            sxy += x * y;
            n += 1.0;
        }
        let var = sxx - sx * sx / n.max(1.0);
        if var > 1e-12 {
            turn = turn.max(((sxy - sx * sy / n) / var).abs());
        }
    }
    turn
}

/// A plane component is accepted only when it is wide (not a strip along a pipe) or narrow
/// with normals that do not turn, and not curved (a quadratic fit in the plane's frame shows no curvature radius below the largest
/// cylinder radius while explaining the residuals clearly better than the plane).
fn is_flat_patch(
    h: &PlaneHyp,
    pts: &[[f64; 3]],
    normals: &[[f64; 3]],
    idx: &[usize],
    grid: &DepthGrid,
    cfg: &PlannerConfig,
) -> bool {
    let (c, m) = moments(pts, idx);
    let (vals, vecs) = eigen_sorted(m);
    let width = (12.0 * vals[1].max(0.0)).sqrt();
    let footprint = grid.step_deg.to_radians() * c.norm();
    let (e1, e2) = (vecs[2], vecs[1]);
    if width < (5.0 * footprint).max(0.15) {
        // Narrow: the flange of a beam, the side of a small box, or the front strip of a
        // pipe, which the points' positions cannot tell apart (the strip's sagitta is within
        // the noise). Its normals can: across a strip of a cylinder of radius r they turn
        // by 1/r per metre, on a face not at all.
        return width >= NARROW_FACE_FOOTPRINTS * footprint
            && normal_turn(pts, normals, idx, c, [e1, e2])
                < 0.5 / cfg.cylinder.max_radius_m.max(0.1);
    }
    let stride = (idx.len() / 2000).max(1);
    let mut ata = SMatrix::<f64, 6, 6>::zeros();
    let mut atb = SVector::<f64, 6>::zeros();
    let mut plane_ss = 0.0;
    let mut n = 0usize;
    let mut samples = Vec::new();
    for &i in idx.iter().step_by(stride) {
        let d = v(pts[i]) - c;
        let (u, w, z) = (d.dot(&e1), d.dot(&e2), h.n.dot(&v(pts[i])) + h.d);
        let row = SVector::<f64, 6>::new(u * u, u * w, w * w, u, w, 1.0);
        ata += row * row.transpose();
        atb += row * z;
        plane_ss += z * z;
        n += 1;
        samples.push((row, z));
    }
    let Some(q) = ata.lu().solve(&atb) else {
        return true;
    };
    let quad_ss: f64 = samples.iter().map(|(r, z)| (r.dot(&q) - z).powi(2)).sum();
    let hess = nalgebra::Matrix2::new(2.0 * q[0], q[1], q[1], 2.0 * q[2]);
    let e = hess.symmetric_eigen();
    let kappa = e.eigenvalues.iter().fold(0.0f64, |a, b| a.max(b.abs()));
    let curved = kappa > 1.0 / cfg.cylinder.max_radius_m.max(0.1);
    let explained = quad_ss < 0.5 * plane_ss && plane_ss / n.max(1) as f64 > 1e-8;
    !(curved && explained)
}
