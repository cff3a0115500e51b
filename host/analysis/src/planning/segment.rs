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

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{Cloud, DepthGrid, PlannerConfig};
use crate::parallel::run_parallel;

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

/// Smallest eigenvector of a symmetric 3x3 matrix, fast closed form for the normals stage.
fn smallest_eigvec(m: &Matrix3<f64>) -> Option<(V3, f64)> {
    let (a, b, c, d, e, f) = (
        m[(0, 0)],
        m[(1, 1)],
        m[(2, 2)],
        m[(0, 1)],
        m[(1, 2)],
        m[(0, 2)],
    );
    let p1 = d * d + e * e + f * f;
    let q = (a + b + c) / 3.0;
    let p2 = (a - q).powi(2) + (b - q).powi(2) + (c - q).powi(2) + 2.0 * p1;
    let p = (p2 / 6.0).sqrt();
    if p.is_nan() || p <= 1e-300 {
        return None;
    }
    let bm = (m - Matrix3::identity() * q) / p;
    let r = (bm.determinant() / 2.0).clamp(-1.0, 1.0);
    let phi = r.acos() / 3.0;
    let l_min = q + 2.0 * p * (phi + 2.0 * std::f64::consts::PI / 3.0).cos();
    let a_m = m - Matrix3::identity() * l_min;
    let (r0, r1, r2) = (
        a_m.row(0).transpose(),
        a_m.row(1).transpose(),
        a_m.row(2).transpose(),
    );
    let cands = [r0.cross(&r1), r0.cross(&r2), r1.cross(&r2)];
    let best = cands
        .iter()
        .max_by(|x, y| x.norm_squared().total_cmp(&y.norm_squared()))?;
    let n = best.norm();
    if n < 1e-300 {
        return None;
    }
    Some((best / n, l_min.max(0.0) / (a + b + c).max(1e-300)))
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
        }
    }

    fn points_in(&self, cell: usize) -> &[u32] {
        &self.items[self.start[cell] as usize..self.start[cell + 1] as usize]
    }
}

/// Per-point normals from the k nearest neighbours among the points of the surrounding pan/tilt
/// cells (an organised neighbour search, as PCL does for organised clouds: 3-D neighbours of a
/// point seen from the head lie in nearby beams), oriented towards the sensor (origin).
/// Returns normals and the surface variation `λ0 / (λ0 + λ1 + λ2)`; `threads` as
/// [`PlannerConfig::threads`].
fn estimate_normals(
    points: &[[f64; 3]],
    ci: &CellIndex,
    cells: &[usize],
    k: usize,
    threads: usize,
) -> (Vec<[f64; 3]>, Vec<f64>) {
    let mut normals = vec![[0.0; 3]; points.len()];
    let mut curvature = vec![1.0; points.len()];
    if points.len() < 3 || cells.len() != points.len() {
        return (normals, curvature);
    }
    let k = k.clamp(3, 64);
    let occupied = (0..ci.cols * ci.rows)
        .filter(|&c| ci.start[c + 1] > ci.start[c])
        .count()
        .max(1);
    let per_cell = points.len() as f64 / occupied as f64;
    // Search radius in cells: enough candidates for k neighbours (at least 2 rings).
    let reach = if per_cell * 9.0 >= 2.0 * k as f64 {
        1i64
    } else {
        2
    };
    let ctx = NormalCtx {
        points,
        ci,
        cells,
        k,
        reach,
    };
    // Every point's normal depends on the input alone, so the points are split into
    // contiguous chunks, one per thread, with the same result for any split.
    // A single part runs on the calling thread (no spawn). 0 = the machine's parallelism.
    let threads = if threads == 0 {
        std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get)
    } else {
        threads
    }
    .clamp(1, MAX_NORMAL_THREADS)
    .min(points.len().div_ceil(MIN_POINTS_PER_THREAD));
    let chunk = points.len().div_ceil(threads);
    let parts: Vec<_> = normals
        .chunks_mut(chunk)
        .zip(curvature.chunks_mut(chunk))
        .enumerate()
        .collect();
    if !run_parallel(parts, |(t, (n, c))| ctx.fill(t * chunk, n, c)) {
        // The OS refused a thread: do it all here (same result).
        ctx.fill(0, &mut normals, &mut curvature);
    }
    (normals, curvature)
}

/// Most threads of the normal estimation (its speed-up flattens beyond a few cores).
const MAX_NORMAL_THREADS: usize = 4;

/// Points per added normal-estimation thread (~5 ms of work): one thread per started block
/// of this many, so small clouds do not pay for a spawn.
const MIN_POINTS_PER_THREAD: usize = 8192;

/// Inputs of the normal estimation shared by its threads.
struct NormalCtx<'a> {
    points: &'a [[f64; 3]],
    ci: &'a CellIndex,
    cells: &'a [usize],
    k: usize,
    reach: i64,
}

impl NormalCtx<'_> {
    /// Normals and surface variation of the points from index `first` on, one per slot.
    fn fill(&self, first: usize, normals: &mut [[f64; 3]], curvature: &mut [f64]) {
        let ci = self.ci;
        let (points, reach) = (self.points, self.reach);
        let mut cand: Vec<(f64, u32)> = Vec::with_capacity(64);
        let slots = normals.iter_mut().zip(curvature.iter_mut());
        for ((p, &c), (normal, curv)) in points[first.min(points.len())..]
            .iter()
            .zip(&self.cells[first.min(self.cells.len())..])
            .zip(slots)
        {
            let (col, row) = ((c % ci.cols) as i64, (c / ci.cols) as i64);
            cand.clear();
            for dr in -reach..=reach {
                let r2 = row + dr;
                if r2 < 0 || r2 >= ci.rows as i64 {
                    continue;
                }
                for dc in -reach..=reach {
                    let c2 = col + dc;
                    if c2 < 0 || c2 >= ci.cols as i64 {
                        continue;
                    }
                    for &j in ci.points_in(r2 as usize * ci.cols + c2 as usize) {
                        let q = points[j as usize];
                        let d =
                            (q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2) + (q[2] - p[2]).powi(2);
                        cand.push((d, j));
                    }
                }
            }
            if cand.len() < 3 {
                continue;
            }
            if cand.len() > self.k {
                cand.select_nth_unstable_by(self.k - 1, |a, b| a.0.total_cmp(&b.0));
                cand.truncate(self.k);
            }
            let n = cand.len() as f64;
            let mut cen = V3::zeros();
            for &(_, j) in &cand {
                cen += v(points[j as usize]);
            }
            cen /= n;
            let mut m = Matrix3::zeros();
            for &(_, j) in &cand {
                let d = v(points[j as usize]) - cen;
                m += d * d.transpose();
            }
            if let Some((mut nv, cv)) = smallest_eigvec(&m) {
                if nv.dot(&v(*p)) > 0.0 {
                    nv = -nv;
                }
                *normal = arr(&nv);
                *curv = cv;
            }
        }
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

struct PlaneHyp {
    n: V3,
    d: f64,
}

fn plane_inliers(
    h: &PlaneHyp,
    pts: &[[f64; 3]],
    normals: &[[f64; 3]],
    idx: &[usize],
    thr: f64,
    cos_a: f64,
) -> Vec<usize> {
    idx.iter()
        .copied()
        .filter(|&i| {
            let p = v(pts[i]);
            (h.n.dot(&p) + h.d).abs() < thr && h.n.dot(&v(normals[i])).abs() >= cos_a
        })
        .collect()
}

fn fit_plane(pts: &[[f64; 3]], idx: &[usize]) -> Option<PlaneHyp> {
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

/// A plane component is accepted only when it is wide (not a strip along a pipe) and not
/// curved (a quadratic fit in the plane's frame shows no curvature radius below the largest
/// cylinder radius while explaining the residuals clearly better than the plane).
fn is_flat_patch(
    h: &PlaneHyp,
    pts: &[[f64; 3]],
    idx: &[usize],
    grid: &DepthGrid,
    cfg: &PlannerConfig,
) -> bool {
    let (c, m) = moments(pts, idx);
    let (vals, vecs) = eigen_sorted(m);
    let width = (12.0 * vals[1].max(0.0)).sqrt();
    let footprint = grid.step_deg.to_radians() * c.norm();
    if width < (5.0 * footprint).max(0.15) {
        return false;
    }
    let (e1, e2) = (vecs[2], vecs[1]);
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

/// Runs layers 2 and 3 on the in-range cloud.
pub fn segment_cloud(cloud: &Cloud, grid: &DepthGrid, cfg: &PlannerConfig) -> Segmentation {
    let _span = tracing::debug_span!("segment", points = cloud.points.len()).entered();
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
    let n_pts = pts.len();
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut ci = CellIndex::new(grid, &cloud.cells);
    let (normals, curvature) = estimate_normals(
        pts,
        &ci,
        &cloud.cells,
        cfg.cylinder.k_neighbours,
        cfg.threads,
    );
    let mut labels = vec![Label::None; n_pts];
    let mut planes = Vec::new();
    let mut cylinders = Vec::new();

    // ---- Layer 2: planes.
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
                .map(|_| remaining[draw_index(&mut rng, remaining.len())])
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
            let i = remaining[draw_index(&mut rng, remaining.len())];
            let hyp = if it % 4 == 0 {
                // Every fourth hypothesis is a classic 3-point sample (no normal needed).
                let a = pts[i];
                let b = pts[sub[draw_index(&mut rng, sub.len())]];
                let c = pts[sub[draw_index(&mut rng, sub.len())]];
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
                    (hyp.n.dot(&v(pts[j])) + hyp.d).abs() < pp.distance_m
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
        let mut inl = plane_inliers(&h, pts, &normals, &remaining, pp.distance_m, cos_plane);
        for _ in 0..2 {
            match fit_plane(pts, &inl) {
                Some(h2) => h = h2,
                None => break,
            }
            inl = plane_inliers(&h, pts, &normals, &remaining, pp.distance_m, cos_plane);
        }
        if inl.len() < min_support {
            failures += 1;
            continue;
        }
        // Coplanar patches far apart are separate planes.
        let mut accepted = false;
        let mut excluded = false;
        for comp in grid_components(&mut ci, grid.step_deg, &cloud.cells, &inl, pts, false, 2) {
            if comp.len() < min_support {
                continue;
            }
            let Some(hc) = fit_plane(pts, &comp) else {
                continue;
            };
            if !is_flat_patch(&hc, pts, &comp, grid, cfg) {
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

    // ---- Layer 3: cylinders, per connected object of the non-planar points.
    let cp = cfg.cylinder;
    let rest: Vec<usize> = (0..n_pts).filter(|&i| labels[i] == Label::None).collect();
    let comps = grid_components(&mut ci, grid.step_deg, &cloud.cells, &rest, pts, true, 1);
    // Axial extent of each fitted cylinder's points, for taking in stray points of its surface.
    let mut extents: Vec<(f64, f64)> = Vec::new();
    let mut pools = Vec::with_capacity(comps.len());
    // Strips of a found cylinder's surface cut off from it by an occluder in front (a pipe
    // across a tank) or by empty grid cells are their own components, or ride along with
    // another object's: they belong to that cylinder, not to a fit of their own nor to the
    // thin-pipe stage below.
    // Along the axis a stray may lie two grid footprints beyond the surface's points.
    let axial_margin = |p: [f64; 3]| cp.distance_m + 2.0 * grid.step_deg.to_radians() * v(p).norm();
    let take_strays = |left: &mut Vec<usize>,
                       labels: &mut [Label],
                       cylinders: &mut [CylinderModel],
                       extents: &[(f64, f64)]| {
        for &i in left.iter() {
            if labels[i] != Label::None {
                continue;
            }
            let margin = axial_margin(pts[i]);
            let found = cylinders
                .iter()
                .zip(extents)
                .position(|(c, &e)| on_cylinder(c, e, 3.0 * cp.distance_m, margin, pts[i]));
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
    while let Some((_, _, mut left)) = queue.pop() {
        take_strays(&mut left, &mut labels, &mut cylinders, &extents);
        if cylinders.len() >= cp.max_cylinders || left.len() < cp.min_points {
            pools.push(left);
            continue;
        }
        let Some(cyl) = ransac_cylinder(pts, &normals, &left, cfg, &mut rng) else {
            pools.push(left);
            continue;
        };
        // The axis as reported: the extents below are measured along it.
        let cyl = CylinderModel {
            axis: canonical_axis(cyl.axis),
            ..cyl
        };
        let mut inl = cylinder_inliers(&cyl, pts, &normals, &left, &cp, false);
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
                            3.0 * cp.distance_m,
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
        take_strays(pool, &mut labels, &mut cylinders, &extents);
    }
    for mut pool in pools {
        // Under-resolved pipes: thin, elongated, non-planar clusters. A component can hold
        // several (a riser crossing a pipe, a valve on it), so lines are taken out one by one
        // by a small line RANSAC before the shape checks.
        let mut misses = 0;
        while cylinders.len() < cp.max_cylinders && pool.len() >= 5 && misses < 2 {
            let Some(line) = ransac_line(pts, &pool, grid, &mut rng) else {
                break;
            };
            let mut accepted = false;
            for sub in grid_components(&mut ci, grid.step_deg, &cloud.cells, &line, pts, true, 1) {
                // Edge strips of a found plane (mixed normals at its border) are not pipes.
                let on_plane = sub
                    .iter()
                    .filter(|&&i| {
                        planes.iter().any(|pl: &PlaneModel| {
                            (v(pl.normal).dot(&v(pts[i])) + pl.d).abs() < pp.distance_m
                        })
                    })
                    .count();
                if on_plane * 5 >= sub.len() * 4 {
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
                take_strays(&mut pool, &mut labels, &mut cylinders, &extents);
                misses = 0;
            } else {
                // Not a pipe: drop the line's points from the search and try the rest once more.
                let drop: std::collections::BTreeSet<usize> = line.into_iter().collect();
                pool.retain(|i| !drop.contains(i));
                misses += 1;
            }
        }
    }
    merge_coaxial(&mut cylinders, &mut labels, pts, &cp);
    tracing::debug!(
        planes = planes.len(),
        cylinders = cylinders.len(),
        "segmentation done"
    );
    Segmentation {
        points: cloud.points.clone(),
        cells: cloud.cells.clone(),
        normals,
        labels,
        planes,
        cylinders,
    }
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
    idx: &[usize],
    cp: &super::CylinderParams,
    strict_normals: bool,
) -> Vec<usize> {
    let cos_a = cp.normal_angle_deg.to_radians().cos();
    idx.iter()
        .copied()
        .filter(|&i| {
            let (rho, u) = radial(c, v(pts[i]));
            let nv = v(normals[i]);
            (rho - c.radius).abs() < cp.distance_m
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
    cp: &super::CylinderParams,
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

/// Points of `idx` within `band` of the surface of `c`, whatever their normals.
fn cylinder_band(c: &CylinderModel, pts: &[[f64; 3]], idx: &[usize], band: f64) -> Vec<usize> {
    idx.iter()
        .copied()
        .filter(|&i| (radial(c, v(pts[i])).0 - c.radius).abs() < band)
        .collect()
}

fn ransac_cylinder(
    pts: &[[f64; 3]],
    normals: &[[f64; 3]],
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
    let mut best: Option<(f64, usize, CylinderModel)> = None;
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
            if dist < cp.distance_m {
                let cn = v(normals[k]).dot(&u).abs();
                if cn >= cos_a {
                    score += (1.0 - cp.normal_weight) * (1.0 - dist / cp.distance_m)
                        + cp.normal_weight * cn;
                    count += 1;
                }
            }
        }
        if best.as_ref().is_none_or(|b| score > b.0) {
            iters = adaptive_iterations(0.999, count as f64 / sub.len() as f64, 2, iters)
                .max(30)
                .min(cp.max_iterations.max(1));
            best = Some((score, count, model));
        }
    }
    let (_, count, mut model) = best?;
    if count < cp.min_points.min(sub.len()) / 2 {
        return None;
    }
    for _ in 0..2 {
        let inl = cylinder_inliers(&model, pts, normals, idx, &cp, true);
        if inl.len() < cp.min_points {
            return None;
        }
        model = refine_cylinder(&model, pts, &inl);
    }
    let mut inl = cylinder_inliers(&model, pts, normals, idx, &cp, true);
    // Normals of a pipe a few grid cells across are averaged over much of its arc, biased
    // towards the view direction, so the hypotheses built from them overestimate the
    // radius; the narrow band of such a model holds only the middle of the arc, which a
    // larger circle fits as well as the true one, and the refit stays there. Refitting from
    // a wider band (shrinking back to the inlier distance) lets the flanks of the arc pull
    // it to the true radius; the regrown model is kept when it explains more points.
    let mut grown = model;
    for widen in [3.0, 2.0, 1.5] {
        let band = cylinder_band(&grown, pts, idx, widen * cp.distance_m);
        if band.len() < cp.min_points {
            break;
        }
        grown = refine_cylinder(&grown, pts, &band);
    }
    let grown_inl = cylinder_inliers(&grown, pts, normals, idx, &cp, true);
    if grown_inl.len() > inl.len() {
        model = grown;
        inl = grown_inl;
    }
    if !(model.radius >= cp.min_radius_m && model.radius <= cp.max_radius_m)
        || inl.len() < cp.min_points
    {
        return None;
    }
    // A flat patch fits a large cylinder too: reject when a plane explains it as well.
    if let Some(h) = fit_plane(pts, &inl) {
        let plane_rms = (inl
            .iter()
            .map(|&i| (h.n.dot(&v(pts[i])) + h.d).powi(2))
            .sum::<f64>()
            / inl.len() as f64)
            .sqrt();
        let cyl_rms = (inl
            .iter()
            .map(|&i| (radial(&model, v(pts[i])).0 - model.radius).powi(2))
            .sum::<f64>()
            / inl.len() as f64)
            .sqrt();
        if plane_rms < 1.5 * cyl_rms + 0.2 * cp.distance_m {
            return None;
        }
    }
    Some(CylinderModel {
        inliers: inl.len(),
        ..model
    })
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
    // Reject a narrow planar strip (e.g. a board seen edge-on is flat in depth): a pipe's
    // surface curves away from the sensor, a strip does not, but at 1-3 points across this is
    // not measurable, so only strips much wider than deep are rejected.
    if width > 10.0 * footprint {
        return None;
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
        let (n, _) = smallest_eigvec(&m).unwrap();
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
            cloud.points.len() > 3 * MIN_POINTS_PER_THREAD,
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
