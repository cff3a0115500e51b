//! Flanges and valves on found pipes, and pieces of one surface merged.

use super::ransac::refine_cylinder;
use super::{axial_extent, canonical_axis, radial};
use crate::planning::segment::{arr, cylinder_tol, v, CylinderModel, Label};
use crate::planning::{CylinderParams, DepthGrid, PlannerConfig};

/// Flanges and valves: short cylinders coaxial with a found pipe and fatter than it. With
/// few samples along their axis they rarely hold enough well-estimated normals for a fit
/// of their own, but the pipe's axis is known: the points left near it (within three pipe
/// radii plus 15 cm and the pipe's extent plus a margin) are cut into runs along the axis,
/// and a run is a fitting when most of its points lie at one distance from the axis (the
/// mode of the radial distances, within the inlier distance) over an arc, not on a line.
#[allow(clippy::too_many_arguments)]
pub(super) fn coaxial_fittings(
    cylinders: &mut Vec<CylinderModel>,
    extents: &mut Vec<(f64, f64)>,
    pools: &mut [Vec<usize>],
    labels: &mut [Label],
    pts: &[[f64; 3]],
    noise: &[f64],
    grid: &DepthGrid,
    cfg: &PlannerConfig,
) {
    let cp = cfg.cylinder;
    let step_rad = grid.step_deg.to_radians();
    snap_to_pipes(cylinders, extents);
    let pipes = cylinders.len();
    for id in 0..pipes {
        if cylinders.len() >= cp.max_cylinders {
            break;
        }
        let pipe = cylinders[id];
        if pipe.thin {
            continue;
        }
        let (lo, hi) = extents[id];
        let a = v(pipe.axis);
        let margin = 2.0 * pipe.radius + 0.1;
        let outer = (3.0 * pipe.radius + 0.15).min(cp.max_radius_m);
        // (axial position, radial distance, point) of the candidates, by axial position.
        let mut cand: Vec<(f64, f64, usize)> = pools
            .iter()
            .flatten()
            .copied()
            .filter(|&i| labels[i] == Label::None)
            .filter_map(|i| {
                let p = v(pts[i]);
                let s = (p - v(pipe.point)).dot(&a);
                let (rho, _) = radial(&pipe, p);
                let tol = cylinder_tol(cfg, noise[i]);
                (s >= lo - margin
                    && s <= hi + margin
                    && rho > pipe.radius + 2.0 * tol
                    && rho < outer)
                    .then_some((s, rho, i))
            })
            .collect();
        if cand.len() < cp.min_points {
            continue;
        }
        cand.sort_by(|p, q| p.0.total_cmp(&q.0));
        let mut start = 0;
        while start < cand.len() {
            // A run ends at a gap along the axis of two footprints plus the inlier distance.
            let mut end = start + 1;
            while end < cand.len() {
                let gap = cand[end].0 - cand[end - 1].0;
                let i = cand[end].2;
                if gap > 2.0 * step_rad * v(pts[i]).norm() + cylinder_tol(cfg, noise[i]) {
                    break;
                }
                end += 1;
            }
            let run = &cand[start..end];
            start = end;
            if run.len() < cp.min_points || cylinders.len() >= cp.max_cylinders {
                continue;
            }
            let Some(fit) = coaxial_radius(run, noise, cfg, &pipe, pts) else {
                continue;
            };
            let new_id = cylinders.len();
            let mut members = Vec::new();
            for &(_, rho, i) in run {
                // The fitting's face (the annulus between pipe and rim) belongs to it too.
                if rho <= fit.radius + cylinder_tol(cfg, noise[i]) {
                    labels[i] = Label::Cylinder(new_id);
                    members.push(i);
                }
            }
            let model = CylinderModel {
                inliers: members.len(),
                ..fit
            };
            extents.push(axial_extent(&model, pts, &members));
            cylinders.push(model);
        }
    }
    for pool in pools.iter_mut() {
        pool.retain(|&i| labels[i] == Label::None);
    }
}

/// A fitting fitted on its own (a short fat cylinder) has an axis its few samples along it
/// tell badly; when it sits on a found pipe (axes within 10°, its axis line within a third
/// of its radius from the pipe's, fatter than the pipe and shorter along the axis) it takes
/// the pipe's axis, which the pipe's length determines far better.
fn snap_to_pipes(cylinders: &mut [CylinderModel], extents: &[(f64, f64)]) {
    let cos_max = 10f64.to_radians().cos();
    for j in 0..cylinders.len() {
        let f = cylinders[j];
        if f.thin {
            continue;
        }
        let len = |e: (f64, f64)| e.1 - e.0;
        let host = (0..cylinders.len()).find(|&i| {
            let p = &cylinders[i];
            i != j
                && !p.thin
                && p.radius < f.radius
                && len(extents[i]) > 2.0 * len(extents[j])
                && v(p.axis).dot(&v(f.axis)).abs() >= cos_max
                && radial(p, v(f.point)).0 <= f.radius / 3.0
        });
        if let Some(i) = host {
            let p = cylinders[i];
            // The foot of the fitting's own axis point on the pipe's axis.
            let d = v(f.point) - v(p.point);
            let foot = v(p.point) + v(p.axis) * d.dot(&v(p.axis));
            cylinders[j] = CylinderModel {
                point: arr(&foot),
                axis: p.axis,
                ..f
            };
        }
    }
}

/// The radius of a fitting on `pipe`'s axis from one run of candidates `(s, rho, point)`:
/// the radial distance most points agree with (within the inlier distance); `None` unless
/// at least half the run and `min_points` agree, spread around the axis over 30° at least
/// (points of a plane's edge or a strut crossing near the pipe lie at one angle).
fn coaxial_radius(
    run: &[(f64, f64, usize)],
    noise: &[f64],
    cfg: &PlannerConfig,
    pipe: &CylinderModel,
    pts: &[[f64; 3]],
) -> Option<CylinderModel> {
    let cp = cfg.cylinder;
    let stride = (run.len() / 200).max(1);
    let mut best: Option<(usize, f64)> = None;
    for &(_, r0, i0) in run.iter().step_by(stride) {
        let tol = cylinder_tol(cfg, noise[i0]);
        let n = run.iter().filter(|c| (c.1 - r0).abs() < tol).count();
        if best.is_none_or(|b| n > b.0) {
            best = Some((n, r0));
        }
    }
    let (n, r0) = best?;
    if n < cp.min_points || 2 * n < run.len() {
        return None;
    }
    let inl: Vec<&(f64, f64, usize)> = run
        .iter()
        .filter(|c| (c.1 - r0).abs() < cylinder_tol(cfg, noise[c.2]))
        .collect();
    let radius = inl.iter().map(|c| c.1).sum::<f64>() / inl.len() as f64;
    if !(radius >= cp.min_radius_m && radius <= cp.max_radius_m) {
        return None;
    }
    // Angular spread around the axis, from the sensor's side.
    let a = v(pipe.axis);
    let centre = v(pipe.point);
    let to_sensor = -centre - a * (-centre).dot(&a);
    let e1 = to_sensor.try_normalize(1e-12)?;
    let e2 = a.cross(&e1);
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for c in &inl {
        let d = v(pts[c.2]) - centre;
        let ang = d.dot(&e2).atan2(d.dot(&e1));
        lo = lo.min(ang);
        hi = hi.max(ang);
    }
    if hi - lo < 30f64.to_radians() {
        return None;
    }
    Some(CylinderModel {
        radius,
        inliers: inl.len(),
        thin: false,
        ..*pipe
    })
}

/// Merges fitted (not thin) cylinders that are one surface: a tank or pipe cut in two by
/// something in front of it is fitted piece by piece. Same axis within 2°, axis lines
/// within a tenth of the radius (at least two inlier distances) and radii within 10 %:
/// the pieces' points are relabelled to the first and the model refitted to all of them.
pub(super) fn merge_coaxial(
    cylinders: &mut Vec<CylinderModel>,
    labels: &mut [Label],
    pts: &[[f64; 3]],
    cp: &CylinderParams,
) {
    let cos_max = 2f64.to_radians().cos();
    let n = cylinders.len();
    // `into[j]`: the cylinder that `j` is merged into (itself if none).
    let mut into: Vec<usize> = (0..n).collect();
    for j in 0..n {
        for i in 0..j {
            let (a, b) = (&cylinders[i], &cylinders[j]);
            if into[i] != i || a.thin || b.thin {
                continue;
            }
            let same_axis = v(a.axis).dot(&v(b.axis)).abs() >= cos_max;
            let r = a.radius.max(b.radius);
            let near = radial(a, v(b.point)).0 < (0.1 * r).max(2.0 * cp.distance_m);
            if same_axis && near && (a.radius - b.radius).abs() <= 0.1 * r {
                into[j] = i;
                break;
            }
        }
    }
    if into.iter().enumerate().all(|(j, &i)| i == j) {
        return;
    }
    // New ids of the kept cylinders, in order.
    let mut new_id = vec![usize::MAX; n];
    let mut kept = 0;
    for j in 0..n {
        if into[j] == j {
            new_id[j] = kept;
            kept += 1;
        }
    }
    let mut members: Vec<Vec<usize>> = vec![Vec::new(); kept];
    for (p, l) in labels.iter_mut().enumerate() {
        if let Label::Cylinder(j) = *l {
            if j < n {
                let id = new_id[into[j]];
                *l = Label::Cylinder(id);
                members[id].push(p);
            }
        }
    }
    let old = std::mem::take(cylinders);
    for (j, c) in old.into_iter().enumerate() {
        if into[j] != j {
            continue;
        }
        let idx = &members[new_id[j]];
        let merged = into.iter().enumerate().any(|(k, &i)| i == j && k != j);
        let model = if merged {
            let m = refine_cylinder(&c, pts, idx);
            CylinderModel {
                axis: canonical_axis(m.axis),
                ..m
            }
        } else {
            c
        };
        cylinders.push(CylinderModel {
            inliers: idx.len(),
            ..model
        });
    }
}
