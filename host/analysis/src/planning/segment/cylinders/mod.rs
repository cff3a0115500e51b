//! Layer 3: cylinders fitted from normals per connected object of the non-planar points,
//! grown over their rims and strays, then under-resolved thin pipes from line fits.
//!
//! `ransac` draws and refines hypotheses, `validate` accepts one only when it is a single
//! curved surface, `fittings` adds flanges and valves on found pipes and merges pieces of
//! one surface, `thin` is the line-fit fallback for pipes too thin for normals.

use super::planes::{local_plane, MAX_LOCAL_PLANES};
use super::{
    cylinder_tol, grid_components, plane_tol, v, CylinderModel, Label, PlaneModel, Segmenter, V3,
};
use crate::planning::PlannerConfig;

mod fittings;
mod ransac;
mod thin;
mod validate;

use fittings::{coaxial_fittings, merge_coaxial};
use ransac::ransac_cylinder;
use thin::{borders_planes, ransac_line, thin_cylinder};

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
                    if let Some(c) = thin_cylinder(pts, noise, &sub, grid, cfg) {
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

/// An axis has no sign: report it with its largest component positive, so runs compare.
pub(super) fn canonical_axis(a: [f64; 3]) -> [f64; 3] {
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
pub(super) fn radial(c: &CylinderModel, p: V3) -> (f64, V3) {
    let a = v(c.axis);
    let d = p - v(c.point);
    let r = d - a * d.dot(&a);
    let n = r.norm();
    (n, if n > 1e-12 { r / n } else { V3::zeros() })
}

pub(super) fn cylinder_inliers(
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

/// Range `(lo, hi)` of the positions of points `idx` along the axis of `c`.
pub(super) fn axial_extent(c: &CylinderModel, pts: &[[f64; 3]], idx: &[usize]) -> (f64, f64) {
    let a = v(c.axis);
    idx.iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &i| {
            let s = (v(pts[i]) - v(c.point)).dot(&a);
            (lo.min(s), hi.max(s))
        })
}

/// Whether `p` lies within `band` of the surface of `c` and within `margin` of its axial
/// extent `(lo, hi)`.
pub(super) fn on_cylinder(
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
pub(super) fn cylinder_band(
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
