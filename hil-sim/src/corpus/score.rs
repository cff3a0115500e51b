//! Scores a segmentation and risk map against a corpus scene's truth.
//!
//! - A found cylinder matches a true one when the axes agree within 3°, the radii within
//!   15 %, the found axis passes within a quarter radius (plus 1 cm) of the true axis and the
//!   found inliers' extent along the true axis overlaps the true extent.
//! - Recall counts the true cylinders (pipes, flanges, tanks, railings) resolved by the cloud:
//!   at least [`MIN_ACROSS`] samples across (2r over the footprint of one grid step at
//!   their range) and [`MIN_VISIBLE`] points seen. Precision counts every found cylinder,
//!   except one whose inliers are mostly an under-resolved true cylinder (neither right nor
//!   wrong: the thin-pipe fallback is allowed there).
//! - Radius error over the matched cylinders at least [`MIN_ACROSS_RADIUS`] samples across.
//! - Plane recall: a true plane with [`MIN_PLANE_POINTS`] points seen is found when half of
//!   them are labelled one plane whose normal is within 5° of the truth.
//! - Area fractions are point fractions (on a pan/tilt scan every point is one cell): of the
//!   resolved true cylinders' points, those whose cell is high risk; of the boxes' and beams'
//!   points, those labelled cylinder (and, for reference, those whose cell is high risk, which
//!   includes the safety margin dilated around nearby pipes).

use std::collections::HashMap;

use apache_analysis::planning::{
    cloud_from_grid, grid_from_points, plan_risk_cloud, CylinderModel, DepthGrid, Label, PlanError,
    PlannerConfig, PtuLimits, Risk, RiskPlan,
};
use nalgebra::Vector3;

use super::clouds::{Tag, TaggedGrid, TaggedPoints};
use super::{CorpusScene, Role};
use crate::scene::HitKind;

/// Fewest samples across a true cylinder for it to count in recall.
pub const MIN_ACROSS: f64 = 4.0;
/// Fewest samples across a true cylinder for its radius error to count.
pub const MIN_ACROSS_RADIUS: f64 = 6.0;
/// Fewest points seen of a true cylinder for it to count in recall.
pub const MIN_VISIBLE: usize = 40;
/// Fewest points seen of a true plane for it to count in plane recall.
pub const MIN_PLANE_POINTS: usize = 300;

/// Counts of one scored scene (sums over scenes give the overall figures).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SceneScore {
    /// True cylinders resolved (in the recall).
    pub cylinders_resolved: usize,
    /// Of those, matched by a found cylinder.
    pub cylinders_found: usize,
    /// Found cylinders counted in the precision.
    pub found: usize,
    /// Of those, matching a true cylinder.
    pub found_correct: usize,
    /// Relative radius errors `(found − true) / true` of the matched cylinders at least
    /// [`MIN_ACROSS_RADIUS`] samples across.
    pub radius_errors: Vec<f64>,
    /// True planes seen well enough.
    pub planes_seen: usize,
    /// Of those, found.
    pub planes_found: usize,
    /// Points of resolved true cylinders.
    pub cylinder_points: usize,
    /// Of those, in a high-risk cell.
    pub cylinder_points_high: usize,
    /// Points of boxes and beams.
    pub boxy_points: usize,
    /// Of those, labelled cylinder.
    pub boxy_points_cylinder: usize,
    /// Of those, in a high-risk cell (includes the margin around nearby pipes).
    pub boxy_points_high: usize,
    /// Where the box/beam high area comes from: `[labelled cylinder, within the margin of a
    /// matched cylinder, within the margin of a wrong cylinder only, neither]` (cells holding
    /// a cylinder point; else cylinder cells within the default margin; else the blob
    /// clean-up or a coarser map cell).
    pub boxy_high_sources: [usize; 4],
    /// Where the resolved true cylinders' high area comes from, split as
    /// [`SceneScore::boxy_high_sources`] (a pipe's rims and fittings left unlabelled or
    /// labelled plane are high through the margin of the cylinder found on it).
    pub cylinder_high_sources: [usize; 4],
    /// One line per missed resolved cylinder and per wrong found cylinder.
    pub notes: Vec<String>,
    /// Points segmented.
    pub points: usize,
    /// Grid step the planner used, degrees.
    pub step_deg: f64,
}

impl SceneScore {
    /// Adds another scene's counts to these.
    pub fn add(&mut self, o: &SceneScore) {
        self.cylinders_resolved += o.cylinders_resolved;
        self.cylinders_found += o.cylinders_found;
        self.found += o.found;
        self.found_correct += o.found_correct;
        self.radius_errors.extend_from_slice(&o.radius_errors);
        self.planes_seen += o.planes_seen;
        self.planes_found += o.planes_found;
        self.cylinder_points += o.cylinder_points;
        self.cylinder_points_high += o.cylinder_points_high;
        self.boxy_points += o.boxy_points;
        self.boxy_points_cylinder += o.boxy_points_cylinder;
        self.boxy_points_high += o.boxy_points_high;
        for (a, b) in self.boxy_high_sources.iter_mut().zip(o.boxy_high_sources) {
            *a += b;
        }
        for (a, b) in self
            .cylinder_high_sources
            .iter_mut()
            .zip(o.cylinder_high_sources)
        {
            *a += b;
        }
        self.points += o.points;
    }

    /// Cylinder recall (1 when nothing was to be found).
    pub fn recall(&self) -> f64 {
        ratio(self.cylinders_found, self.cylinders_resolved)
    }

    /// Cylinder precision (1 when nothing was found).
    pub fn precision(&self) -> f64 {
        ratio(self.found_correct, self.found)
    }

    /// Plane recall.
    pub fn plane_recall(&self) -> f64 {
        ratio(self.planes_found, self.planes_seen)
    }

    /// Fraction of resolved cylinder area in high-risk cells.
    pub fn cylinder_high(&self) -> f64 {
        ratio(self.cylinder_points_high, self.cylinder_points)
    }

    /// Fraction of box/beam area labelled cylinder.
    pub fn boxy_cylinder(&self) -> f64 {
        if self.boxy_points == 0 {
            0.0
        } else {
            self.boxy_points_cylinder as f64 / self.boxy_points as f64
        }
    }

    /// Fraction of box/beam area in high-risk cells.
    pub fn boxy_high(&self) -> f64 {
        if self.boxy_points == 0 {
            0.0
        } else {
            self.boxy_points_high as f64 / self.boxy_points as f64
        }
    }

    /// Median and largest absolute relative radius error, and the fraction within 10 %.
    pub fn radius_summary(&self) -> (f64, f64, f64) {
        if self.radius_errors.is_empty() {
            return (0.0, 0.0, 1.0);
        }
        let mut a: Vec<f64> = self.radius_errors.iter().map(|e| e.abs()).collect();
        a.sort_by(f64::total_cmp);
        let within = a.iter().filter(|&&e| e <= 0.1).count() as f64 / a.len() as f64;
        (a[a.len() / 2], a[a.len() - 1], within)
    }
}

fn ratio(a: usize, b: usize) -> f64 {
    if b == 0 {
        1.0
    } else {
        a as f64 / b as f64
    }
}

/// Plans on an organised scan (the LRF's, or camera frames fused onto the grid) and scores
/// it.
pub fn score_lrf(
    cs: &CorpusScene,
    scan: &TaggedGrid,
    cfg: &PlannerConfig,
    limits: &PtuLimits,
) -> Result<(RiskPlan, SceneScore), PlanError> {
    let cloud = cloud_from_grid(&scan.grid, cfg);
    let rp = plan_risk_cloud(&cloud, &scan.grid, cfg, limits)?;
    let tags: Vec<Option<Tag>> = rp
        .segmentation
        .cells
        .iter()
        .map(|&c| scan.tags.get(c).copied().flatten())
        .collect();
    let s = score(cs, &rp, &scan.grid, &tags);
    Ok((rp, s))
}

/// Bins a point cloud as a recorded cloud is binned (inferred step and window), plans on it
/// and scores it.
pub fn score_points(
    cs: &CorpusScene,
    pts: &TaggedPoints,
    cfg: &PlannerConfig,
    limits: &PtuLimits,
) -> Result<(RiskPlan, SceneScore), PlanError> {
    let (grid, cloud) = grid_from_points(&pts.points, None, None, cfg)?;
    let rp = plan_risk_cloud(&cloud, &grid, cfg, limits)?;
    let key = |p: &[f64; 3]| p.map(f64::to_bits);
    let by_point: HashMap<[u64; 3], Option<Tag>> = pts
        .points
        .iter()
        .zip(&pts.tags)
        .map(|(p, t)| (key(p), *t))
        .collect();
    let tags: Vec<Option<Tag>> = rp
        .segmentation
        .points
        .iter()
        .map(|p| by_point.get(&key(p)).copied().flatten())
        .collect();
    let s = score(cs, &rp, &grid, &tags);
    Ok((rp, s))
}

/// Distance from the origin to the nearest point of a cylinder's axis segment, m.
fn axis_range(c: &crate::scene::Cylinder) -> f64 {
    let ab = c.end - c.start;
    let t = (-c.start.dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0);
    (c.start + ab * t).norm()
}

/// Samples across a true cylinder at the grid's step.
pub fn samples_across(c: &crate::scene::Cylinder, step_deg: f64) -> f64 {
    let range = (axis_range(c) - c.radius).max(0.1);
    2.0 * c.radius / (range * step_deg.to_radians())
}

fn v(p: [f64; 3]) -> Vector3<f64> {
    Vector3::new(p[0], p[1], p[2])
}

/// Whether found cylinder `f` (inliers `pts`) matches true cylinder `t`.
fn matches(f: &CylinderModel, inl: &[[f64; 3]], t: &crate::scene::Cylinder) -> bool {
    let ta = (t.end - t.start).normalize();
    let fa = v(f.axis).normalize();
    let angle = fa.dot(&ta).abs().min(1.0).acos().to_degrees();
    if angle > 3.0 || (f.radius - t.radius).abs() > 0.15 * t.radius {
        return false;
    }
    let d = v(f.point) - t.start;
    if (d - ta * d.dot(&ta)).norm() > 0.25 * t.radius + 0.01 {
        return false;
    }
    let len = (t.end - t.start).norm();
    let (lo, hi) = inl
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
            let s = (v(*p) - t.start).dot(&ta);
            (lo.min(s), hi.max(s))
        });
    hi >= 0.0 && lo <= len
}

/// Scores a plan's segmentation and risk map; `tags[i]` is the truth of segmentation point `i`.
pub fn score(
    cs: &CorpusScene,
    rp: &RiskPlan,
    grid: &DepthGrid,
    tags: &[Option<Tag>],
) -> SceneScore {
    let seg = &rp.segmentation;
    let scene = &cs.scene;
    let step = grid.step_deg;
    let mut s = SceneScore {
        points: seg.points.len(),
        step_deg: step,
        ..SceneScore::default()
    };
    let n_cyl = scene.cylinders.len();
    let mut seen_cyl = vec![0usize; n_cyl];
    let mut seen_plane = vec![0usize; scene.planes.len()];
    for t in tags.iter().flatten() {
        match t.0 {
            HitKind::Cylinder if t.1 < n_cyl => seen_cyl[t.1] += 1,
            HitKind::Plane if t.1 < seen_plane.len() => seen_plane[t.1] += 1,
            _ => {}
        }
    }
    let across: Vec<f64> = scene
        .cylinders
        .iter()
        .map(|c| samples_across(c, step))
        .collect();
    let resolved: Vec<bool> = (0..n_cyl)
        .map(|i| across[i] >= MIN_ACROSS && seen_cyl[i] >= MIN_VISIBLE)
        .collect();
    // Inliers of each found cylinder and their majority truth.
    let nf = seg.cylinders.len();
    let mut inl: Vec<Vec<[f64; 3]>> = vec![Vec::new(); nf];
    let mut votes: Vec<HashMap<Tag, usize>> = vec![HashMap::new(); nf];
    for (i, l) in seg.labels.iter().enumerate() {
        if let Label::Cylinder(j) = *l {
            if j < nf {
                inl[j].push(seg.points[i]);
                if let Some(t) = tags.get(i).copied().flatten() {
                    *votes[j].entry(t).or_default() += 1;
                }
            }
        }
    }
    let mut matched_truth = vec![false; n_cyl];
    // Whether each found cylinder matches a true one (for the sources of the box/beam area).
    let mut correct = vec![false; nf];
    for (j, f) in seg.cylinders.iter().enumerate() {
        let hits: Vec<usize> = (0..n_cyl)
            .filter(|&i| matches(f, &inl[j], &scene.cylinders[i]))
            .collect();
        let majority = votes[j]
            .iter()
            .max_by_key(|(t, n)| (**n, t.1))
            .map(|(t, _)| *t);
        if hits.is_empty() {
            if let Some((HitKind::Cylinder, i)) = majority {
                if i < n_cyl && !resolved[i] {
                    continue; // an under-resolved pipe: neither right nor wrong
                }
            }
            s.found += 1;
            let what = majority.map_or("nothing".to_string(), |t| describe(cs, t));
            s.notes.push(format!(
                "wrong cylinder r {:.3} m ({} pts{}) on {what}",
                f.radius,
                f.inliers,
                if f.thin { ", thin" } else { "" }
            ));
            continue;
        }
        s.found += 1;
        s.found_correct += 1;
        correct[j] = true;
        for &i in &hits {
            matched_truth[i] = true;
            if across[i] >= MIN_ACROSS_RADIUS && majority == Some((HitKind::Cylinder, i)) {
                let t = &scene.cylinders[i];
                s.radius_errors.push((f.radius - t.radius) / t.radius);
            }
        }
    }
    for i in 0..n_cyl {
        if !resolved[i] {
            continue;
        }
        s.cylinders_resolved += 1;
        if matched_truth[i] {
            s.cylinders_found += 1;
        } else {
            // Where its points went: planes, other cylinders or left unlabelled.
            let mut went = [0usize; 3];
            for (l, t) in seg.labels.iter().zip(tags) {
                if *t == Some((HitKind::Cylinder, i)) {
                    went[match l {
                        Label::Plane(_) => 0,
                        Label::Cylinder(_) => 1,
                        Label::None => 2,
                    }] += 1;
                }
            }
            s.notes.push(format!(
                "missed {} ({:.1} across, {} pts: {} plane, {} cylinder, {} none)",
                describe(cs, (HitKind::Cylinder, i)),
                across[i],
                seen_cyl[i],
                went[0],
                went[1],
                went[2]
            ));
        }
    }
    // Planes.
    let mut plane_votes: Vec<HashMap<usize, usize>> = vec![HashMap::new(); scene.planes.len()];
    for (i, l) in seg.labels.iter().enumerate() {
        if let (Label::Plane(k), Some((HitKind::Plane, p))) = (*l, tags.get(i).copied().flatten()) {
            if p < plane_votes.len() {
                *plane_votes[p].entry(k).or_default() += 1;
            }
        }
    }
    for (p, pl) in scene.planes.iter().enumerate() {
        if seen_plane[p] < MIN_PLANE_POINTS {
            continue;
        }
        s.planes_seen += 1;
        let ok = plane_votes[p].iter().any(|(&k, &n)| {
            seg.planes
                .get(k)
                .is_some_and(|m| v(m.normal).dot(&pl.normal).abs() >= 5f64.to_radians().cos())
                && 2 * n >= seen_plane[p]
        });
        if ok {
            s.planes_found += 1;
        } else {
            s.notes.push(format!(
                "plane missed: {}",
                describe(cs, (HitKind::Plane, p))
            ));
        }
    }
    // Per risk-map cell: 1 when it holds a point of a matched cylinder, 2 of a wrong one only.
    let map = &rp.risk_map;
    let mut cyl_cell = vec![0u8; map.cells.len()];
    for (i, l) in seg.labels.iter().enumerate() {
        if let (Label::Cylinder(j), Some(&c)) = (*l, seg.cells.get(i)) {
            if c < cyl_cell.len() && j < nf {
                let k = if correct[j] { 1 } else { 2 };
                if cyl_cell[c] == 0 || k < cyl_cell[c] {
                    cyl_cell[c] = k;
                }
            }
        }
    }
    let reach = (PlannerConfig::default().margin_deg / map.step_deg - 1e-9)
        .ceil()
        .max(0.0) as i64;
    let source = |cell: usize| -> usize {
        if cyl_cell[cell] != 0 {
            return 0;
        }
        let (col, row) = ((cell % map.cols) as i64, (cell / map.cols) as i64);
        let mut best = 3;
        for dr in -reach..=reach {
            for dc in -reach..=reach {
                let (c2, r2) = (col + dc, row + dr);
                if c2 < 0 || r2 < 0 || c2 >= map.cols as i64 || r2 >= map.rows as i64 {
                    continue;
                }
                match cyl_cell[r2 as usize * map.cols + c2 as usize] {
                    1 => return 1,
                    2 => best = 2,
                    _ => {}
                }
            }
        }
        best
    };
    // Area fractions.
    for (i, t) in tags.iter().enumerate() {
        let Some(t) = *t else { continue };
        let high = seg
            .cells
            .get(i)
            .and_then(|&c| rp.risk_map.cells.get(c))
            .is_some_and(|&r| r == Risk::High);
        match t.0 {
            HitKind::Cylinder if t.1 < n_cyl && resolved[t.1] => {
                s.cylinder_points += 1;
                s.cylinder_points_high += usize::from(high);
                if high {
                    if let Some(&c) = seg.cells.get(i) {
                        s.cylinder_high_sources[source(c)] += 1;
                    }
                }
            }
            HitKind::Box if cs.truth.boxes.get(t.1).is_some_and(|r| r.is_boxy()) => {
                s.boxy_points += 1;
                s.boxy_points_high += usize::from(high);
                if high {
                    if let Some(&c) = seg.cells.get(i) {
                        s.boxy_high_sources[source(c)] += 1;
                    }
                }
                s.boxy_points_cylinder += usize::from(matches!(seg.labels[i], Label::Cylinder(_)));
            }
            _ => {}
        }
    }
    s
}

/// `role #index (r 0.050 m at 4.2 m)` of a tagged object.
fn describe(cs: &CorpusScene, t: Tag) -> String {
    match t.0 {
        HitKind::Cylinder => {
            let c = &cs.scene.cylinders[t.1];
            let role = cs.truth.cylinders.get(t.1).map_or("?", |r| r.name());
            format!(
                "{role} #{} (r {:.3} m at {:.1} m)",
                t.1,
                c.radius,
                axis_range(c)
            )
        }
        HitKind::Plane => {
            let role = cs.truth.planes.get(t.1).map_or("?", |r| r.name());
            format!("{role} #{}", t.1)
        }
        HitKind::Box => {
            let role = cs.truth.boxes.get(t.1).copied().unwrap_or(Role::Box).name();
            format!("{role} #{}", t.1)
        }
    }
}
