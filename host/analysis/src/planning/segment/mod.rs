//! Layers 2 and 3: iterative RANSAC planes and cylinders on the raw points.
//!
//! Neighbourhoods are 3-D nearest neighbours among the points of nearby pan/tilt bins (an
//! organised neighbour search; several points per bin are fine), so irregular, denser recorded
//! clouds work as well as grid scans; the grid also gives connectivity (coplanar patches far
//! apart become separate planes, objects are separated at depth jumps).
//!
//! Resolution: a cylinder is fitted from surface normals when it spans at least ~4 points
//! across (e.g. a 6 cm pipe at 4 m needs a grid step of about 0.2°). Thinner returns (1-3 cells
//! across, as a 6 cm pipe at 4 m gives at 1°) are accepted as "thin" cylinders when the cluster
//! is elongated and not planar: the axis is the cluster's principal direction and the radius
//! comes from the visible width, which is only accurate to about one grid footprint.
//!
//! The stages are split by layer: `normals` estimates the per-point normals both layers
//! use, `planes` is layer 2 and `cylinders` is layer 3; the shared pieces (the cell index
//! and its connected components, the small linear-algebra helpers) live here.

use nalgebra::{Matrix3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{Cloud, DepthGrid, PlannerConfig};

mod cylinders;
mod normals;
mod planes;

/// A plane `normal · x + d = 0` (Hessian normal form, unit normal towards the sensor).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlaneModel {
    /// Unit normal, head frame.
    pub normal: [f64; 3],
    /// Offset, m.
    pub d: f64,
    /// Supporting points.
    pub inliers: usize,
}

/// A cylinder: a point on its axis, a unit axis direction and a radius (metres, head frame).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CylinderModel {
    /// Point on the axis (closest to the inliers' centroid).
    pub point: [f64; 3],
    /// Unit axis direction.
    pub axis: [f64; 3],
    /// Radius, m.
    pub radius: f64,
    /// Supporting points.
    pub inliers: usize,
    /// Fitted from an under-resolved thin, elongated cluster (line + width), not from normals.
    #[serde(default)]
    pub thin: bool,
}

/// What a point was classified as.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Label {
    /// Inlier of `planes[i]`.
    Plane(usize),
    /// Inlier of `cylinders[i]`.
    Cylinder(usize),
    /// Neither.
    None,
}

/// Result of layers 2 and 3.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Segmentation {
    /// The points (head frame).
    pub points: Vec<[f64; 3]>,
    /// Grid cell of each point.
    pub cells: Vec<usize>,
    /// Unit normals (towards the sensor), zero where undefined.
    pub normals: Vec<[f64; 3]>,
    /// Label of each point.
    pub labels: Vec<Label>,
    /// Planes found, in extraction order.
    pub planes: Vec<PlaneModel>,
    /// Cylinders found.
    pub cylinders: Vec<CylinderModel>,
}

type V3 = Vector3<f64>;

fn v(p: [f64; 3]) -> V3 {
    V3::new(p[0], p[1], p[2])
}

fn arr(p: &V3) -> [f64; 3] {
    [p.x, p.y, p.z]
}

/// Centroid and covariance of a set of points.
fn moments(points: &[[f64; 3]], idx: &[usize]) -> (V3, Matrix3<f64>) {
    let n = idx.len().max(1) as f64;
    let mut c = V3::zeros();
    for &i in idx {
        c += v(points[i]);
    }
    c /= n;
    let mut m = Matrix3::zeros();
    for &i in idx {
        let d = v(points[i]) - c;
        m += d * d.transpose();
    }
    (c, m / n)
}

/// Eigenvalues ascending with their eigenvectors (columns).
fn eigen_sorted(m: Matrix3<f64>) -> ([f64; 3], [V3; 3]) {
    let e = m.symmetric_eigen();
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| e.eigenvalues[a].total_cmp(&e.eigenvalues[b]));
    let vals = order.map(|i| e.eigenvalues[i]);
    let vecs = order.map(|i| e.eigenvectors.column(i).into_owned());
    (vals, vecs)
}

fn adaptive_iterations(p: f64, w: f64, n: i32, cap: usize) -> usize {
    let wn = w.clamp(0.0, 1.0).powi(n);
    if wn >= 1.0 - 1e-12 {
        return 1;
    }
    if wn <= 1e-12 {
        return cap;
    }
    let k = (1.0 - p.clamp(0.5, 0.999_999)).ln() / (1.0 - wn).ln();
    (k.ceil() as usize).clamp(1, cap)
}

/// Points bucketed by pan/tilt cell (CSR layout) plus scratch space for connected components,
/// allocated once per segmentation so the many component passes stay cheap.
struct CellIndex {
    cols: usize,
    rows: usize,
    /// Start of each cell's points in `items` (len = cells + 1).
    start: Vec<u32>,
    items: Vec<u32>,
    /// Generation stamps and component ids for `grid_components`.
    stamp: Vec<u32>,
    comp: Vec<u32>,
    slot: Vec<u32>,
    generation: u32,
    /// Smallest reach of [`grid_components`] (more than 1 on an unorganised cloud's grid,
    /// whose sparse surfaces leave holes between their cells).
    min_reach: i64,
}

impl CellIndex {
    fn new(grid: &DepthGrid, cells: &[usize]) -> Self {
        let n = grid.cols * grid.rows;
        let mut count = vec![0u32; n + 1];
        for &c in cells {
            if c < n {
                count[c + 1] += 1;
            }
        }
        for i in 0..n {
            count[i + 1] += count[i];
        }
        let mut fill = count.clone();
        let mut items = vec![0u32; count[n] as usize];
        for (i, &c) in cells.iter().enumerate() {
            if c < n {
                items[fill[c] as usize] = i as u32;
                fill[c] += 1;
            }
        }
        CellIndex {
            cols: grid.cols,
            rows: grid.rows,
            start: count,
            items,
            stamp: vec![0; n],
            comp: vec![0; n],
            slot: vec![0; n],
            generation: 0,
            min_reach: 1,
        }
    }

    fn points_in(&self, cell: usize) -> &[u32] {
        &self.items[self.start[cell] as usize..self.start[cell + 1] as usize]
    }
}

/// Connected components on the grid of the given points' cells (neighbours up to `reach`
/// cells away, so sparse irregular clouds with empty cells stay connected); with `check_jumps`
/// neighbouring cells whose nearest ranges jump by more than a few footprints (plus 5 cm) are
/// different objects. Returns, per component, the point indices.
fn grid_components(
    ci: &mut CellIndex,
    step_deg: f64,
    cells_of_points: &[usize],
    idx: &[usize],
    points: &[[f64; 3]],
    check_jumps: bool,
    reach: i64,
) -> Vec<Vec<usize>> {
    ci.generation = ci.generation.wrapping_add(1);
    if ci.generation == 0 {
        ci.stamp.iter_mut().for_each(|s| *s = 0);
        ci.generation = 1;
    }
    let generation = ci.generation;
    let reach = reach.max(ci.min_reach);
    const UNSEEN: u32 = u32::MAX;
    // Mark the cells holding selected points; per occupied cell keep its selected points.
    let mut occupied: Vec<usize> = Vec::new();
    for &i in idx {
        let c = cells_of_points[i];
        if ci.stamp[c] != generation {
            ci.stamp[c] = generation;
            ci.comp[c] = UNSEEN;
            ci.slot[c] = occupied.len() as u32;
            occupied.push(c);
        }
    }
    let mut slot_start = vec![0u32; occupied.len() + 1];
    let mut slot_of_point = Vec::with_capacity(idx.len());
    for &i in idx {
        let s = ci.slot[cells_of_points[i]] as usize;
        slot_of_point.push(s);
        slot_start[s + 1] += 1;
    }
    for s in 0..occupied.len() {
        slot_start[s + 1] += slot_start[s];
    }
    let mut fill = slot_start.clone();
    let mut members_of = vec![0usize; idx.len()];
    let mut range = vec![f64::INFINITY; occupied.len()];
    for (k, &i) in idx.iter().enumerate() {
        let s = slot_of_point[k];
        members_of[fill[s] as usize] = i;
        fill[s] += 1;
        range[s] = range[s].min(v(points[i]).norm());
    }
    let step_rad = step_deg.to_radians();
    let mut out: Vec<Vec<usize>> = Vec::new();
    let mut stack = Vec::new();
    for (s0, &start) in occupied.iter().enumerate() {
        if ci.comp[start] != UNSEEN {
            continue;
        }
        let id = out.len() as u32;
        ci.comp[start] = id;
        stack.push((start, s0));
        let mut members = Vec::new();
        while let Some((cell, s)) = stack.pop() {
            members
                .extend_from_slice(&members_of[slot_start[s] as usize..slot_start[s + 1] as usize]);
            let (col, row) = ((cell % ci.cols) as i64, (cell / ci.cols) as i64);
            for dr in -reach..=reach {
                for dc in -reach..=reach {
                    let (c2, r2) = (col + dc, row + dr);
                    if (dr == 0 && dc == 0)
                        || c2 < 0
                        || r2 < 0
                        || c2 >= ci.cols as i64
                        || r2 >= ci.rows as i64
                    {
                        continue;
                    }
                    let n = r2 as usize * ci.cols + c2 as usize;
                    if ci.stamp[n] != generation || ci.comp[n] != UNSEEN {
                        continue;
                    }
                    let sn = ci.slot[n] as usize;
                    if check_jumps {
                        let (r0, r1) = (range[s], range[sn]);
                        // A beam step at grazing incidence spans several footprints; beyond
                        // that (plus 5 cm) the surfaces are different objects.
                        if (r1 - r0).abs() > 0.05 + 8.0 * step_rad * r0.min(r1) {
                            continue;
                        }
                    }
                    ci.comp[n] = id;
                    stack.push((n, sn));
                }
            }
        }
        out.push(members);
    }
    out
}

/// The inputs both RANSAC layers read (the sanitised cloud, its grid and the normals) and
/// the state they hand on from one to the next: the cell index, the random stream and the
/// labels.
struct Segmenter<'a> {
    /// Range noise σ at each point (m), from [`noise_model`].
    noise: &'a [f64],
    pts: &'a [[f64; 3]],
    cells: &'a [usize],
    normals: &'a [[f64; 3]],
    grid: &'a DepthGrid,
    cfg: &'a PlannerConfig,
    ci: CellIndex,
    rng: ChaCha8Rng,
    labels: Vec<Label>,
}

/// A uniform index below `n`, drawn as rand 0.8's `gen_range(0..n)` did on 64-bit targets
/// (widening multiply, rejection zone). rand does not keep its integer sampling stable across
/// versions; drawing indices here keeps the segmentation (and so the plans and the demo
/// figures) the same whatever rand does. `n = 0` gives 0.
fn draw_index<R: Rng + ?Sized>(rng: &mut R, n: usize) -> usize {
    let range = n as u64;
    if range == 0 {
        return 0;
    }
    let zone = (range << range.leading_zeros()).wrapping_sub(1);
    loop {
        let m = u128::from(rng.next_u64()) * u128::from(range);
        if (m as u64) <= zone {
            return (m >> 64) as usize;
        }
    }
}

/// Width of a range bin of the noise model, m.
const NOISE_BIN_M: f64 = 1.0;

/// The range noise σ(R) of the cloud at hand, evaluated at every point (m): per 1 m range
/// bin, a low quantile of the neighbours' spread along their normal (flat surfaces, the
/// walls and floors, dominate it; curved and edge points spread more), scaled for the
/// bias of the smallest eigenvalue of a 12-point neighbourhood; bins without enough points
/// take their nearest neighbour's value and σ never falls with range. Thresholds then follow
/// the sensor and the distance instead of one tuned value.
fn noise_model(pts: &[[f64; 3]], spread: &[f64]) -> Vec<f64> {
    const BINS: usize = 64;
    let bin = |p: &[f64; 3]| ((v(*p).norm() / NOISE_BIN_M) as usize).min(BINS - 1);
    let mut per_bin: Vec<Vec<f64>> = vec![Vec::new(); BINS];
    for (i, p) in pts.iter().enumerate() {
        // Every point votes: on a noisy far surface (σ above the footprint) even flat points
        // look curved, and the low quantile keeps edges and curved points out anyway.
        if spread[i].is_finite() {
            per_bin[bin(p)].push(spread[i]);
        }
    }
    let mut sigma: Vec<Option<f64>> = per_bin
        .iter_mut()
        .map(|b| {
            if b.len() < 50 {
                return None;
            }
            let k = b.len() / 4;
            let (_, q, _) = b.select_nth_unstable_by(k, f64::total_cmp);
            Some(1.5 * *q)
        })
        .collect();
    // Fill empty bins from the nearest filled one, then make σ non-decreasing with range.
    let filled: Vec<usize> = (0..BINS).filter(|&b| sigma[b].is_some()).collect();
    if filled.is_empty() {
        return vec![0.0; pts.len()];
    }
    for b in 0..BINS {
        if sigma[b].is_none() {
            let near = filled
                .iter()
                .min_by_key(|&&f| f.abs_diff(b))
                .copied()
                .unwrap_or(b);
            sigma[b] = sigma[near];
        }
    }
    let mut run = 0.0f64;
    let sigma: Vec<f64> = sigma
        .into_iter()
        .map(|s| {
            run = run.max(s.unwrap_or(0.0));
            run
        })
        .collect();
    pts.iter().map(|p| sigma[bin(p)]).collect()
}

/// Plane inlier distance at a point: the configured one, or three noise σ where the cloud is
/// noisier.
fn plane_tol(cfg: &PlannerConfig, sigma: f64) -> f64 {
    cfg.plane.distance_m.max(3.0 * sigma)
}

/// Cylinder inlier distance at a point: the configured one, or 2.5 noise σ where the cloud is
/// noisier.
fn cylinder_tol(cfg: &PlannerConfig, sigma: f64) -> f64 {
    cfg.cylinder.distance_m.max(2.5 * sigma)
}

/// Wall time of each stage of one segmentation, milliseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StageTimes {
    /// Checking the cloud, the segmentation grid and its cell index.
    pub prepare_ms: f64,
    /// Normals (grid neighbours, or k-NN for unorganised clouds).
    pub normals_ms: f64,
    /// The range-noise model.
    pub noise_ms: f64,
    /// Layer 2 (planes).
    pub planes_ms: f64,
    /// Layer 3 (cylinders, local planes, thin pipes).
    pub cylinders_ms: f64,
    /// Whether the cloud was treated as unorganised (k-NN normals, its own grid).
    pub unorganised: bool,
    /// Step of the grid the segmentation ran on, degrees.
    pub step_deg: f64,
}

/// Runs layers 2 and 3 on the in-range cloud.
pub fn segment_cloud(cloud: &Cloud, grid: &DepthGrid, cfg: &PlannerConfig) -> Segmentation {
    segment_cloud_timed(cloud, grid, cfg).0
}

/// [`segment_cloud`] with the wall time of each stage (for benchmarks).
///
/// An unorganised cloud (several points per cell of `grid`, as surface samples binned on a
/// coarse planning grid) is segmented on a grid at its own angular spacing with normals from
/// its 3-D nearest neighbours; the returned cells are those of `grid` either way.
pub fn segment_cloud_timed(
    cloud: &Cloud,
    grid: &DepthGrid,
    cfg: &PlannerConfig,
) -> (Segmentation, StageTimes) {
    let _span = tracing::debug_span!("segment", points = cloud.points.len()).entered();
    let mut times = StageTimes::default();
    let mut clock = std::time::Instant::now();
    let mut lap = |slot: &mut f64| {
        let now = std::time::Instant::now();
        *slot = (now - clock).as_secs_f64() * 1e3;
        clock = now;
    };
    let n_cells = grid.cols * grid.rows;
    let consistent = cloud.points.len() == cloud.cells.len()
        && cloud.cells.iter().all(|&c| c < n_cells)
        && cloud.points.iter().all(|p| p.iter().all(|x| x.is_finite()));
    let sanitized;
    let cloud = if consistent {
        cloud
    } else {
        // Drop points without a valid cell rather than fail: the caller built the mapping.
        tracing::warn!("cloud has points without a valid grid cell; dropping them");
        let (points, cells) = cloud
            .points
            .iter()
            .zip(&cloud.cells)
            .filter(|(p, &c)| c < n_cells && p.iter().all(|x| x.is_finite()))
            .map(|(p, &c)| (*p, c))
            .unzip();
        sanitized = Cloud { points, cells };
        &sanitized
    };
    let pts = &cloud.points;
    let own = super::cloud::segmentation_grid(cloud, grid);
    let (seg_grid, seg_cells, reach) = match &own {
        Some((g, c, reach)) => (g, c.as_slice(), *reach),
        None => (grid, cloud.cells.as_slice(), 1),
    };
    times.unorganised = own.is_some();
    times.step_deg = seg_grid.step_deg;
    let mut ci = CellIndex::new(seg_grid, seg_cells);
    ci.min_reach = reach;
    lap(&mut times.prepare_ms);
    let (normals, curvature, spread) = if own.is_some() {
        normals::estimate_normals_knn(pts, cfg.cylinder.k_neighbours, cfg.threads)
    } else {
        normals::estimate_normals(pts, &ci, seg_cells, cfg.cylinder.k_neighbours, cfg.threads)
    };
    lap(&mut times.normals_ms);
    let noise = noise_model(pts, &spread);
    lap(&mut times.noise_ms);
    let mut seg = Segmenter {
        noise: &noise,
        pts,
        cells: seg_cells,
        normals: &normals,
        grid: seg_grid,
        cfg,
        ci,
        rng: ChaCha8Rng::seed_from_u64(cfg.seed),
        labels: vec![Label::None; pts.len()],
    };
    let mut planes = seg.planes(&curvature);
    lap(&mut times.planes_ms);
    let cylinders = seg.cylinders(&mut planes);
    lap(&mut times.cylinders_ms);
    tracing::debug!(
        planes = planes.len(),
        cylinders = cylinders.len(),
        "segmentation done"
    );
    let labels = seg.labels;
    (
        Segmentation {
            points: cloud.points.clone(),
            cells: cloud.cells.clone(),
            normals,
            labels,
            planes,
            cylinders,
        },
        times,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn adaptive_iterations_follow_formula() {
        assert_eq!(adaptive_iterations(0.99, 0.5, 3, 10_000), 35);
        assert_eq!(adaptive_iterations(0.99, 0.0, 3, 77), 77);
        assert_eq!(adaptive_iterations(0.99, 1.0, 3, 77), 1);
    }

    #[test]
    fn closed_form_normal_matches_nalgebra() {
        let m = Matrix3::new(2.0, 0.3, 0.1, 0.3, 1.0, 0.2, 0.1, 0.2, 0.05);
        let (n, _) = normals::smallest_eigvec(&m).unwrap();
        let (_, vecs) = eigen_sorted(m);
        assert!(n.dot(&vecs[0]).abs() > 0.999_999);
    }

    #[test]
    fn threads_do_not_change_the_segmentation() {
        use crate::planning::synthetic::{paper_lab, scan};
        use crate::planning::{cloud_from_grid, Window};
        let w = Window {
            pan_deg: [-25.0, 25.0],
            tilt_deg: [-25.0, 25.0],
        };
        // ~25k in-range points: enough for three threads.
        let g = scan(&paper_lab(), &w, 0.31, 0.003, 3);
        let one = PlannerConfig {
            threads: 1,
            ..PlannerConfig::default()
        };
        let cloud = cloud_from_grid(&g, &one);
        assert!(
            cloud.points.len() > 3 * normals::MIN_POINTS_PER_THREAD,
            "{}",
            cloud.points.len()
        );
        let a = segment_cloud(&cloud, &g, &one);
        let b = segment_cloud(
            &cloud,
            &g,
            &PlannerConfig {
                threads: 3,
                ..one.clone()
            },
        );
        assert_eq!(a.normals, b.normals);
        assert_eq!(a.labels, b.labels);
        assert_eq!(a.planes, b.planes);
    }
}
