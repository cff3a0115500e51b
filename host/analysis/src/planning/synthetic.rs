//! Synthetic depth scans from an analytic ray caster (rectangles and cylinders), for tests,
//! benchmarks and demos of the planner without the simulator.

use rand::{RngExt, SeedableRng};

use super::{direction, DepthGrid, Window};

/// A 3-vector.
pub type V = [f64; 3];

pub(crate) fn dot(a: V, b: V) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
pub(crate) fn sub(a: V, b: V) -> V {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
pub(crate) fn scale(a: V, s: f64) -> V {
    [a[0] * s, a[1] * s, a[2] * s]
}
pub(crate) fn cross(a: V, b: V) -> V {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
pub(crate) fn unit(a: V) -> V {
    scale(a, 1.0 / dot(a, a).sqrt())
}

/// An opaque primitive of a synthetic scene (head frame, metres).
#[derive(Debug, Clone, PartialEq)]
pub enum Shape {
    /// Finite rectangle: centre, unit normal, unit in-plane up, `[width, height]`.
    Rect(V, V, V, [f64; 2]),
    /// Finite open cylinder: axis start, axis end, radius.
    Cyl(V, V, f64),
}

/// Range along the unit beam `d` from the origin to `s`, if it is hit.
pub fn hit(s: &Shape, d: V) -> Option<f64> {
    match *s {
        Shape::Rect(c, n, u, size) => {
            let dn = dot(d, n);
            if dn.abs() < 1e-9 {
                return None;
            }
            let t = dot(c, n) / dn;
            if t <= 0.0 {
                return None;
            }
            let q = sub(scale(d, t), c);
            let right = cross(u, n);
            (dot(q, right).abs() <= size[0] / 2.0 && dot(q, u).abs() <= size[1] / 2.0).then_some(t)
        }
        Shape::Cyl(a, b, r) => {
            let len = dot(sub(b, a), sub(b, a)).sqrt();
            let ax = unit(sub(b, a));
            // |(t d - a) - ((t d - a)·ax) ax|² = r²
            let dp = sub(d, scale(ax, dot(d, ax)));
            let ap = sub(scale(a, -1.0), scale(ax, -dot(a, ax)));
            let (qa, qb, qc) = (dot(dp, dp), 2.0 * dot(dp, ap), dot(ap, ap) - r * r);
            let disc = qb * qb - 4.0 * qa * qc;
            if qa < 1e-12 || disc < 0.0 {
                return None;
            }
            let sq = disc.sqrt();
            [(-qb - sq) / (2.0 * qa), (-qb + sq) / (2.0 * qa)]
                .into_iter()
                .find(|&t| {
                    let h = dot(sub(scale(d, t), a), ax);
                    t > 0.0 && (0.0..=len).contains(&h)
                })
        }
    }
}

/// Ray-casts a depth grid over `w` at `step` degrees with uniform range noise of `±noise_m`.
pub fn scan(shapes: &[Shape], w: &Window, step: f64, noise_m: f64, seed: u64) -> DepthGrid {
    let mut g = DepthGrid::for_window(w, step);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    for row in 0..g.rows {
        for col in 0..g.cols {
            let (p, t) = g.angles(col, row);
            let d = direction(p, t);
            let r = shapes
                .iter()
                .filter_map(|s| hit(s, d))
                .fold(f64::INFINITY, f64::min);
            if r.is_finite() {
                let n: f64 = rng.random_range(-1.0..1.0) * noise_m;
                g.set(col, row, Some(r + n));
            }
        }
    }
    g
}

/// A paper-lab-like scene, head 1 m above the floor: wall 4.5 m ahead, floor, a 6 cm pipe at
/// 3.5 m and a 0.35 m tank.
pub fn paper_lab() -> Vec<Shape> {
    vec![
        Shape::Rect(
            [4.5, 0.0, 0.5],
            [-1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0],
            [8.0, 3.0],
        ),
        Shape::Rect(
            [2.5, 0.0, -1.0],
            [0.0, 0.0, 1.0],
            [1.0, 0.0, 0.0],
            [4.0, 8.0],
        ),
        Shape::Cyl([3.5, -1.5, -0.3], [3.5, 1.5, -0.3], 0.06),
        Shape::Cyl([3.2, 1.2, -1.0], [3.2, 1.2, 0.2], 0.35),
    ]
}
