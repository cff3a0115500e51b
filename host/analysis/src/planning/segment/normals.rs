//! Per-point normals and surface variation: from grid neighbours on organised clouds, from
//! 3-D k nearest neighbours (a voxel hash) on unorganised ones.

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
            fit_normal(points, *p, &cand, normal, curv, sp);
        }
    }
}

/// A multiplicative hash for voxel keys (the std SipHash costs more than the whole distance
/// computation of a neighbour search; keys are not attacker-chosen hashes but packed
/// coordinates, and a collision only costs a probe).
#[derive(Default, Clone, Copy)]
pub(super) struct VoxelHasher(u64);

impl std::hash::Hasher for VoxelHasher {
    fn finish(&self) -> u64 {
        // The table indexes by the low bits, which a multiply leaves depending on the low
        // bits of the key alone (one axis): mix the high bits down (splitmix64's finaliser).
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.write_u64(u64::from(b));
        }
    }
    fn write_u64(&mut self, x: u64) {
        self.0 = self.0.rotate_left(5) ^ x;
    }
}

type VoxelMap =
    std::collections::HashMap<u64, (u32, u32), std::hash::BuildHasherDefault<VoxelHasher>>;

/// Half the key range per axis (21 bits each).
const KEY_HALF: i64 = 1 << 20;

/// Points hashed into cubic voxels: the k-nearest-neighbour index of unorganised clouds.
pub(super) struct VoxelIndex {
    /// Voxel edge, m.
    size: f64,
    /// Point indices sorted by voxel.
    order: Vec<u32>,
    /// Voxel key -> range of `order`.
    map: VoxelMap,
}

fn voxel_coord(x: f64, size: f64) -> i64 {
    ((x / size).floor() as i64).clamp(-KEY_HALF + 4, KEY_HALF - 4)
}

fn voxel_key(c: [i64; 3]) -> u64 {
    let u = |x: i64| (x + KEY_HALF) as u64;
    (u(c[0]) << 42) | (u(c[1]) << 21) | u(c[2])
}

impl VoxelIndex {
    /// Index with voxels of `size` metres.
    fn build(points: &[[f64; 3]], size: f64) -> Self {
        let mut keyed: Vec<(u64, u32)> = points
            .iter()
            .enumerate()
            .map(|(i, p)| (voxel_key(p.map(|x| voxel_coord(x, size))), i as u32))
            .collect();
        keyed.sort_unstable();
        let mut map = VoxelMap::with_capacity_and_hasher(keyed.len() / 2, Default::default());
        let mut start = 0usize;
        while start < keyed.len() {
            let key = keyed[start].0;
            let mut end = start + 1;
            while end < keyed.len() && keyed[end].0 == key {
                end += 1;
            }
            map.insert(key, (start as u32, end as u32));
            start = end;
        }
        VoxelIndex {
            size,
            order: keyed.into_iter().map(|(_, i)| i).collect(),
            map,
        }
    }

    /// Index whose voxels hold about `k / 2.5` points each on the surfaces, so the k nearest
    /// usually lie within one voxel's edge and the 27 voxels around a point suffice: the size follows the cloud's own density
    /// (one rebuild after a first guess from the bounding box).
    pub(super) fn for_knn(points: &[[f64; 3]], k: usize) -> Self {
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        for p in points {
            for a in 0..3 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
        let diag = (0..3)
            .map(|a| (hi[a] - lo[a]).powi(2))
            .sum::<f64>()
            .sqrt()
            .max(1e-3);
        // Surfaces: points per voxel grow with the voxel's area.
        let mut size = diag / (points.len().max(1) as f64).sqrt();
        for _ in 0..2 {
            let idx = Self::build(points, size);
            let per_voxel = points.len() as f64 / idx.map.len().max(1) as f64;
            let want = (k as f64 / 2.5).max(1.0);
            if (per_voxel / want - 1.0).abs() < 0.3 {
                return idx;
            }
            size = (size * (want / per_voxel).sqrt()).clamp(1e-4, diag);
        }
        Self::build(points, size)
    }

    /// The `k` nearest other-or-same points of `p` as `(squared distance, index)` in `out`
    /// (exact: cubes of voxels grow until the k-th distance is inside the cube searched,
    /// at most 4 voxels out).
    pub(super) fn knn(
        &self,
        points: &[[f64; 3]],
        p: [f64; 3],
        k: usize,
        out: &mut Vec<(f64, u32)>,
    ) {
        let c = p.map(|x| voxel_coord(x, self.size));
        out.clear();
        let mut done = 0i64;
        for r in 1i64..=4 {
            // Add the shell of voxels at Chebyshev distance (done, r].
            for dx in -r..=r {
                for dy in -r..=r {
                    for dz in -r..=r {
                        if dx.abs().max(dy.abs()).max(dz.abs()) <= done && done > 0 {
                            continue;
                        }
                        let key = voxel_key([c[0] + dx, c[1] + dy, c[2] + dz]);
                        let Some(&(a, b)) = self.map.get(&key) else {
                            continue;
                        };
                        for &j in &self.order[a as usize..b as usize] {
                            let q = points[j as usize];
                            let d = (q[0] - p[0]).powi(2)
                                + (q[1] - p[1]).powi(2)
                                + (q[2] - p[2]).powi(2);
                            out.push((d, j));
                        }
                    }
                }
            }
            done = r;
            if out.len() >= k {
                out.select_nth_unstable_by(k - 1, |a, b| a.0.total_cmp(&b.0));
                out.truncate(k);
                let reach = r as f64 * self.size;
                if out[k - 1].0 <= reach * reach {
                    return;
                }
            }
        }
    }
}

/// Normals, surface variation and spread as [`estimate_normals`] gives them, from the `k`
/// nearest 3-D neighbours of every point (a voxel hash): for unorganised clouds, whose
/// pan/tilt grid is too coarse to pick neighbours from without mixing the faces of a box.
pub(super) fn estimate_normals_knn(
    points: &[[f64; 3]],
    k: usize,
    threads: usize,
) -> (Vec<[f64; 3]>, Vec<f64>, Vec<f64>) {
    let mut normals = vec![[0.0; 3]; points.len()];
    let mut curvature = vec![1.0; points.len()];
    let mut spread = vec![f64::INFINITY; points.len()];
    if points.len() < 3 {
        return (normals, curvature, spread);
    }
    let k = k.clamp(3, 64);
    let index = VoxelIndex::for_knn(points, k);
    let threads = if threads == 0 {
        std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get)
    } else {
        threads
    }
    .clamp(1, MAX_NORMAL_THREADS)
    .min(points.len().div_ceil(MIN_POINTS_PER_THREAD));
    let chunk = points.len().div_ceil(threads);
    let fill = |first: usize, n: &mut [[f64; 3]], c: &mut [f64], s: &mut [f64]| {
        let mut cand: Vec<(f64, u32)> = Vec::with_capacity(4 * k);
        for (off, ((normal, curv), sp)) in
            n.iter_mut().zip(c.iter_mut()).zip(s.iter_mut()).enumerate()
        {
            let p = points[first + off];
            index.knn(points, p, k, &mut cand);
            if cand.len() < 3 {
                continue;
            }
            fit_normal(points, p, &cand, normal, curv, sp);
        }
    };
    let parts: Vec<_> = normals
        .chunks_mut(chunk)
        .zip(curvature.chunks_mut(chunk))
        .zip(spread.chunks_mut(chunk))
        .enumerate()
        .collect();
    if !run_parallel(parts, |(t, ((n, c), s))| fill(t * chunk, n, c, s)) {
        fill(0, &mut normals, &mut curvature, &mut spread);
    }
    (normals, curvature, spread)
}

/// PCA normal of the neighbours `cand` of `p`, oriented towards the sensor, with the surface
/// variation and the spread along the normal.
fn fit_normal(
    points: &[[f64; 3]],
    p: [f64; 3],
    cand: &[(f64, u32)],
    normal: &mut [f64; 3],
    curv: &mut f64,
    sp: &mut f64,
) {
    let n = cand.len() as f64;
    let mut cen = V3::zeros();
    for &(_, j) in cand {
        cen += v(points[j as usize]);
    }
    cen /= n;
    let mut m = Matrix3::zeros();
    for &(_, j) in cand {
        let d = v(points[j as usize]) - cen;
        m += d * d.transpose();
    }
    if let Some((mut nv, cv)) = smallest_eigvec(&m) {
        if nv.dot(&v(p)) > 0.0 {
            nv = -nv;
        }
        *normal = arr(&nv);
        *curv = cv;
        *sp = (cv * m.trace() / n).max(0.0).sqrt();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};

    #[test]
    fn voxel_knn_matches_brute_force() {
        // A wall, a floor and a sphere: dense, sparse and curved parts at once.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut pts = Vec::new();
        for _ in 0..4000 {
            pts.push([
                5.0,
                rng.random_range(-2.0..2.0),
                rng.random_range(-1.0..1.0),
            ]);
            pts.push([
                rng.random_range(1.0..5.0),
                rng.random_range(-2.0..2.0),
                -1.5,
            ]);
        }
        for _ in 0..500 {
            let (a, b): (f64, f64) = (
                rng.random_range(0.0..std::f64::consts::TAU),
                rng.random_range(-1.5..1.5),
            );
            pts.push([
                3.0 + 0.3 * b.cos() * a.cos(),
                0.3 * b.cos() * a.sin(),
                0.3 * b.sin(),
            ]);
        }
        let k = 12;
        let index = VoxelIndex::for_knn(&pts, k);
        let mut got = Vec::new();
        for q in (0..pts.len()).step_by(37) {
            index.knn(&pts, pts[q], k, &mut got);
            let mut mine: Vec<f64> = got.iter().map(|c| c.0).collect();
            mine.sort_by(f64::total_cmp);
            let mut all: Vec<f64> = pts
                .iter()
                .map(|p| (0..3).map(|a| (p[a] - pts[q][a]).powi(2)).sum())
                .collect();
            all.sort_by(f64::total_cmp);
            assert_eq!(mine, all[..k].to_vec(), "query {q}");
        }
    }

    #[test]
    fn knn_normals_of_a_plane_are_its_normal() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let pts: Vec<[f64; 3]> = (0..3000)
            .map(|_| {
                [
                    4.0,
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                ]
            })
            .collect();
        let (normals, curvature, _) = estimate_normals_knn(&pts, 12, 1);
        for (n, c) in normals.iter().zip(&curvature) {
            assert!(n[0] < -0.999, "{n:?}");
            assert!(*c < 1e-9, "{c}");
        }
    }
}
