//! Layer 3: cylinders fitted from normals per connected object of the non-planar points,
//! grown over their rims and strays, then under-resolved thin pipes from line fits.

use super::draw_index;
use nalgebra::{SMatrix, SVector};
use rand_chacha::ChaCha8Rng;

use super::planes::{fit_plane, local_plane, MAX_LOCAL_PLANES};
use super::{
    adaptive_iterations, arr, cylinder_tol, eigen_sorted, grid_components, moments, plane_tol, v,
    CylinderModel, Label, PlaneModel, Segmenter, V3,
};
use crate::planning::{CylinderParams, DepthGrid, PlannerConfig};

impl Segmenter<'_> {
    /// Layer 3: fits cylinders on the points the plane layer left and labels their points;
    /// `planes` are the planes found, whose edge strips are not taken for thin pipes. The
    /// faces of objects too small for the plane layer (boxes, beams) are added to `planes`
    /// first, object by object, so their edges are not fitted as pipes.
    pub(super) fn cylinders(&mut self, planes: &mut Vec<PlaneModel>) -> Vec<CylinderModel> {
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
        let mut cylinders = Vec::new();
        let cp = cfg.cylinder;
        let rest: Vec<usize> = (0..n_pts).filter(|&i| labels[i] == Label::None).collect();
        let comps = grid_components(ci, grid.step_deg, cells, &rest, pts, true, 1);
        // Axial extent of each fitted cylinder's points, for taking in stray points of its surface.
        let mut extents: Vec<(f64, f64)> = Vec::new();
        let mut pools = Vec::with_capacity(comps.len());
        // Strips of a found cylinder's surface cut off from it by an occluder in front (a pipe
        // across a tank) or by empty grid cells are their own components, or ride along with
        // another object's: they belong to that cylinder, not to a fit of their own nor to the
        // thin-pipe stage below.
        // Along the axis a stray may lie two grid footprints beyond the surface's points.
        let axial_margin =
            |p: [f64; 3]| cp.distance_m + 2.0 * grid.step_deg.to_radians() * v(p).norm();
        let take_strays = |left: &mut Vec<usize>,
                           labels: &mut [Label],
                           cylinders: &mut [CylinderModel],
                           extents: &[(f64, f64)]| {
            for &i in left.iter() {
                if labels[i] != Label::None {
                    continue;
                }
                let margin = axial_margin(pts[i]);
                let found = cylinders.iter().zip(extents).position(|(c, &e)| {
                    on_cylinder(c, e, 3.0 * cylinder_tol(cfg, noise[i]), margin, pts[i])
                });
                if let Some(id) = found {
                    labels[i] = Label::Cylinder(id);
                    cylinders[id].inliers += 1;
                }
            }
            left.retain(|&i| labels[i] == Label::None);
        };
        // One cylinder at a time from the largest point set left (a component, or what is left
        // of one after a fit), so that big surfaces are fitted before the strays they own.
        let mut queue: std::collections::BinaryHeap<(usize, std::cmp::Reverse<usize>, Vec<usize>)> =
            comps
                .into_iter()
                .enumerate()
                .map(|(k, c)| (c.len(), std::cmp::Reverse(k), c))
                .collect();
        let mut order = queue.len();
        let mut local_planes = 0;
        while let Some((_, _, mut left)) = queue.pop() {
            take_strays(&mut left, labels, &mut cylinders, &extents);
            if cylinders.len() >= cp.max_cylinders || left.len() < cp.min_points {
                pools.push(left);
                continue;
            }
            if local_planes < MAX_LOCAL_PLANES {
                if let Some((plane, comp)) =
                    local_plane(pts, normals, noise, cells, &left, grid, cfg, rng, ci)
                {
                    let id = planes.len();
                    for &i in &comp {
                        labels[i] = Label::Plane(id);
                    }
                    planes.push(plane);
                    local_planes += 1;
                    left.retain(|&i| labels[i] == Label::None);
                    queue.push((left.len(), std::cmp::Reverse(order), left));
                    order += 1;
                    continue;
                }
            }
            let Some(cyl) = ransac_cylinder(pts, normals, noise, &left, cfg, rng) else {
                pools.push(left);
                continue;
            };
            // The axis as reported: the extents below are measured along it.
            let cyl = CylinderModel {
                axis: canonical_axis(cyl.axis),
                ..cyl
            };
            let mut inl = cylinder_inliers(&cyl, pts, normals, noise, &left, cfg, false);
            if inl.len() < cp.min_points {
                pools.push(left);
                continue;
            }
            // The rims of the visible arc, seen at grazing incidence, and the ends of a pipe,
            // where the normals mix with what surrounds it, fall outside the inlier band: left
            // alone they would be fitted as slivers of small "pipes" beside this one. Points of
            // the same set near the surface (a wider band, normals not asked for) and next to the
            // inliers along the axis are the same surface: grow the inliers along it.
            let id = cylinders.len();
            for &i in &inl {
                labels[i] = Label::Cylinder(id);
            }
            let mut extent = axial_extent(&cyl, pts, &inl);
            for _ in 0..64 {
                let grown: Vec<usize> = left
                    .iter()
                    .copied()
                    .filter(|&i| {
                        labels[i] == Label::None
                            && on_cylinder(
                                &cyl,
                                extent,
                                3.0 * cylinder_tol(cfg, noise[i]),
                                axial_margin(pts[i]),
                                pts[i],
                            )
                    })
                    .collect();
                if grown.is_empty() {
                    break;
                }
                for &i in &grown {
                    labels[i] = Label::Cylinder(id);
                }
                inl.extend(grown);
                extent = axial_extent(&cyl, pts, &inl);
            }
            cylinders.push(CylinderModel {
                inliers: inl.len(),
                ..cyl
            });
            extents.push(extent);
            left.retain(|&i| labels[i] == Label::None);
            queue.push((left.len(), std::cmp::Reverse(order), left));
            order += 1;
        }
        // Strays of cylinders fitted after their set was given up.
        for pool in &mut pools {
            take_strays(pool, labels, &mut cylinders, &extents);
        }
        coaxial_fittings(
            &mut cylinders,
            &mut extents,
            &mut pools,
            labels,
            pts,
            noise,
            grid,
            cfg,
        );
        for mut pool in pools {
            // Under-resolved pipes: thin, elongated, non-planar clusters. A component can hold
            // several (a riser crossing a pipe, a valve on it), so lines are taken out one by one
            // by a small line RANSAC before the shape checks.
            let mut misses = 0;
            while cylinders.len() < cp.max_cylinders && pool.len() >= 5 && misses < 2 {
                let Some(line) = ransac_line(pts, &pool, grid, rng) else {
                    break;
                };
                let mut accepted = false;
                for sub in grid_components(ci, grid.step_deg, cells, &line, pts, true, 1) {
                    // Edge strips of a found plane (mixed normals at its border) are not pipes.
                    let on_plane = sub
                        .iter()
                        .filter(|&&i| {
                            planes.iter().any(|pl| {
                                (v(pl.normal).dot(&v(pts[i])) + pl.d).abs()
                                    < plane_tol(cfg, noise[i])
                            })
                        })
                        .count();
                    // A few points are no evidence of a pipe (noise, a mixed pixel's run).
                    if sub.len() < cp.min_points || on_plane * 5 >= sub.len() * 4 {
                        continue;
                    }
                    // The edge band of a flat object (a box's or a beam's faces, too narrow
                    // here for normals) borders its faces without a depth jump along most of
                    // its length; a pipe is separated from what is behind it, and one resting
                    // on the floor touches it along one rim only.
                    if borders_planes(&sub, pts, cells, labels, ci, grid) * 2 >= sub.len() {
                        continue;
                    }
                    if let Some(c) = thin_cylinder(pts, &sub, grid, cfg) {
                        let id = cylinders.len();
                        for &i in &sub {
                            labels[i] = Label::Cylinder(id);
                        }
                        let c = CylinderModel {
                            axis: canonical_axis(c.axis),
                            ..c
                        };
                        extents.push(axial_extent(&c, pts, &sub));
                        cylinders.push(c);
                        accepted = true;
                        if cylinders.len() >= cp.max_cylinders {
                            break;
                        }
                    }
                }
                if accepted {
                    // The line's band holds the middle of the pipe; its rims are the same pipe.
                    take_strays(&mut pool, labels, &mut cylinders, &extents);
                    misses = 0;
                } else {
                    // Not a pipe: drop the line's points from the search and try the rest once more.
                    let drop: std::collections::BTreeSet<usize> = line.into_iter().collect();
                    pool.retain(|i| !drop.contains(i));
                    misses += 1;
                }
            }
        }
        merge_coaxial(&mut cylinders, labels, pts, &cp);
        cylinders
    }
}

/// Flanges and valves: short cylinders coaxial with a found pipe and fatter than it. With
/// few samples along their axis they rarely hold enough well-estimated normals for a fit
/// of their own, but the pipe's axis is known: the points left near it (within three pipe
/// radii plus 15 cm and the pipe's extent plus a margin) are cut into runs along the axis,
/// and a run is a fitting when most of its points lie at one distance from the axis (the
/// mode of the radial distances, within the inlier distance) over an arc, not on a line.
#[allow(clippy::too_many_arguments)]
fn coaxial_fittings(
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

/// How many of the points `idx` have a point labelled plane in one of the 8 neighbouring
/// grid cells at nearly the same range (2 cm plus three footprints: the same surface
/// continuing, not a wall a little behind a pipe).
fn borders_planes(
    idx: &[usize],
    pts: &[[f64; 3]],
    cells: &[usize],
    labels: &[Label],
    ci: &super::CellIndex,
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

/// An axis has no sign: report it with its largest component positive, so runs compare.
fn canonical_axis(a: [f64; 3]) -> [f64; 3] {
    let k = (0..3)
        .max_by(|&i, &j| a[i].abs().total_cmp(&a[j].abs()))
        .unwrap_or(0);
    if a[k] < 0.0 {
        [-a[0], -a[1], -a[2]]
    } else {
        a
    }
}

/// Distance of `p` from the axis line and the radial unit vector.
fn radial(c: &CylinderModel, p: V3) -> (f64, V3) {
    let a = v(c.axis);
    let d = p - v(c.point);
    let r = d - a * d.dot(&a);
    let n = r.norm();
    (n, if n > 1e-12 { r / n } else { V3::zeros() })
}

fn cylinder_inliers(
    c: &CylinderModel,
    pts: &[[f64; 3]],
    normals: &[[f64; 3]],
    noise: &[f64],
    idx: &[usize],
    cfg: &PlannerConfig,
    strict_normals: bool,
) -> Vec<usize> {
    let cos_a = cfg.cylinder.normal_angle_deg.to_radians().cos();
    idx.iter()
        .copied()
        .filter(|&i| {
            let (rho, u) = radial(c, v(pts[i]));
            let nv = v(normals[i]);
            (rho - c.radius).abs() < cylinder_tol(cfg, noise[i])
                && (!strict_normals || nv.norm() < 0.5 || nv.dot(&u).abs() >= cos_a)
        })
        .collect()
}

/// Merges fitted (not thin) cylinders that are one surface: a tank or pipe cut in two by
/// something in front of it is fitted piece by piece. Same axis within 2°, axis lines
/// within a tenth of the radius (at least two inlier distances) and radii within 10 %:
/// the pieces' points are relabelled to the first and the model refitted to all of them.
fn merge_coaxial(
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

/// Range `(lo, hi)` of the positions of points `idx` along the axis of `c`.
fn axial_extent(c: &CylinderModel, pts: &[[f64; 3]], idx: &[usize]) -> (f64, f64) {
    let a = v(c.axis);
    idx.iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &i| {
            let s = (v(pts[i]) - v(c.point)).dot(&a);
            (lo.min(s), hi.max(s))
        })
}

/// Whether `p` lies within `band` of the surface of `c` and within `margin` of its axial
/// extent `(lo, hi)`.
fn on_cylinder(
    c: &CylinderModel,
    (lo, hi): (f64, f64),
    band: f64,
    margin: f64,
    p: [f64; 3],
) -> bool {
    let s = (v(p) - v(c.point)).dot(&v(c.axis));
    (radial(c, v(p)).0 - c.radius).abs() < band && s >= lo - margin && s <= hi + margin
}

/// Points of `idx` within `widen` inlier distances of the surface of `c`, whatever their
/// normals.
fn cylinder_band(
    c: &CylinderModel,
    pts: &[[f64; 3]],
    noise: &[f64],
    idx: &[usize],
    cfg: &PlannerConfig,
    widen: f64,
) -> Vec<usize> {
    idx.iter()
        .copied()
        .filter(|&i| {
            (radial(c, v(pts[i])).0 - c.radius).abs() < widen * cylinder_tol(cfg, noise[i])
        })
        .collect()
}

fn ransac_cylinder(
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

/// Refines a scored hypothesis on the point set `idx` and accepts it when it is one curved
/// surface with enough support (`count` of the `scored` points it was scored on).
#[allow(clippy::too_many_arguments)]
fn validate_cylinder(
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

/// Geometric least squares (Levenberg-Marquardt) over axis direction, axis point and radius.
fn refine_cylinder(init: &CylinderModel, pts: &[[f64; 3]], idx: &[usize]) -> CylinderModel {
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

/// Points of `idx` near the best 3-D line through two of them (tolerance one grid footprint
/// plus 2 cm), the line found by RANSAC; `None` when no line holds 5 points.
fn ransac_line(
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
fn thin_cylinder(
    pts: &[[f64; 3]],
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
    // tenth of its width, a strip's are the range noise.
    if width >= 3.0 * footprint {
        if let Some(h) = fit_plane(pts, idx) {
            let rms = (idx
                .iter()
                .map(|&i| (h.n.dot(&v(pts[i])) + h.d).powi(2))
                .sum::<f64>()
                / idx.len() as f64)
                .sqrt();
            if rms < 0.05 * width {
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
