//! Per-point normals and surface variation, from organised nearest neighbours.

use nalgebra::Matrix3;

use super::{arr, v, CellIndex, V3};
use crate::parallel::run_parallel;

/// Smallest eigenvector of a symmetric 3x3 matrix, fast closed form for the normals stage.
pub(super) fn smallest_eigvec(m: &Matrix3<f64>) -> Option<(V3, f64)> {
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

/// Per-point normals from the k nearest neighbours among the points of the surrounding pan/tilt
/// cells (an organised neighbour search, as PCL does for organised clouds: 3-D neighbours of a
/// point seen from the head lie in nearby beams), oriented towards the sensor (origin).
/// Returns normals, the surface variation `λ0 / (λ0 + λ1 + λ2)` and the spread of the
/// neighbours along the normal `sqrt(λ0)` (m; the range noise on a flat surface); `threads`
/// as [`crate::planning::PlannerConfig::threads`].
pub(super) fn estimate_normals(
    points: &[[f64; 3]],
    ci: &CellIndex,
    cells: &[usize],
    k: usize,
    threads: usize,
) -> (Vec<[f64; 3]>, Vec<f64>, Vec<f64>) {
    let mut normals = vec![[0.0; 3]; points.len()];
    let mut curvature = vec![1.0; points.len()];
    let mut spread = vec![f64::INFINITY; points.len()];
    if points.len() < 3 || cells.len() != points.len() {
        return (normals, curvature, spread);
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
        .zip(spread.chunks_mut(chunk))
        .enumerate()
        .collect();
    if !run_parallel(parts, |(t, ((n, c), s))| ctx.fill(t * chunk, n, c, s)) {
        // The OS refused a thread: do it all here (same result).
        ctx.fill(0, &mut normals, &mut curvature, &mut spread);
    }
    (normals, curvature, spread)
}

/// Most threads of the normal estimation (its speed-up flattens beyond a few cores).
const MAX_NORMAL_THREADS: usize = 4;

/// Points per added normal-estimation thread (~5 ms of work): one thread per started block
/// of this many, so small clouds do not pay for a spawn.
pub(super) const MIN_POINTS_PER_THREAD: usize = 8192;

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
    fn fill(
        &self,
        first: usize,
        normals: &mut [[f64; 3]],
        curvature: &mut [f64],
        spread: &mut [f64],
    ) {
        let ci = self.ci;
        let (points, reach) = (self.points, self.reach);
        let mut cand: Vec<(f64, u32)> = Vec::with_capacity(64);
        let slots = normals
            .iter_mut()
            .zip(curvature.iter_mut())
            .zip(spread.iter_mut());
        for ((p, &c), ((normal, curv), sp)) in points[first.min(points.len())..]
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
                *sp = (cv * m.trace() / n).max(0.0).sqrt();
            }
        }
    }
}
