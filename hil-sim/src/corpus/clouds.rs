//! The three kinds of cloud the planner meets, ray-cast or sampled from a corpus scene, every
//! point tagged with the object it came from (`None` for a mixed pixel, which lies on no
//! surface).
//!
//! - [`lrf_scan`]: the LRF's organised pan/tilt scan as the daemon takes it, range noise
//!   σ = `sigma0_m + sigma_per_m · range`, and mixed pixels at depth edges (a beam straddling
//!   an edge returns a range between the two surfaces).
//! - [`depth_camera`]: a pinhole depth camera's organised cloud, noise σ = `k · z²` along the
//!   ray, flying pixels at depth edges too.
//! - [`uniform_samples`]: unorganised points drawn uniformly by area over every surface
//!   (seen or not), as Open3D's `sample_points_uniformly` draws them from a mesh.

use apache_analysis::planning::{direction, DepthGrid, Window};
use nalgebra::Vector3;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::scene::{HitKind, Scene};

/// The object a point came from: its kind and index in the scene's list of that kind.
pub type Tag = (HitKind, usize);

/// An organised LRF scan and the object behind every cell.
#[derive(Debug, Clone)]
pub struct TaggedGrid {
    /// The scan, as the daemon records it.
    pub grid: DepthGrid,
    /// Object per cell (row-major like `grid.ranges_m`); `None` for no return or a mixed pixel.
    pub tags: Vec<Option<Tag>>,
}

/// An unorganised (or camera-organised) head-frame cloud and the object behind every point.
#[derive(Debug, Clone, Default)]
pub struct TaggedPoints {
    /// Head-frame points, m.
    pub points: Vec<[f64; 3]>,
    /// Object per point; `None` for a mixed pixel.
    pub tags: Vec<Option<Tag>>,
}

/// Settings of [`lrf_scan`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LrfScan {
    /// Scan window.
    pub window: Window,
    /// Grid step, degrees.
    pub step_deg: f64,
    /// Range noise at zero range, m.
    pub sigma0_m: f64,
    /// Growth of the range noise with range, m per m.
    pub sigma_per_m: f64,
    /// Probability that a cell at a depth edge returns a mixed range.
    pub mixed_probability: f64,
    /// Beyond this the LRF returns nothing, m.
    pub max_range_m: f64,
    /// Noise seed.
    pub seed: u64,
}

impl Default for LrfScan {
    fn default() -> Self {
        LrfScan {
            window: Window {
                pan_deg: [-35.0, 35.0],
                tilt_deg: [-30.0, 25.0],
            },
            step_deg: 0.25,
            sigma0_m: 0.002,
            sigma_per_m: 0.0008,
            mixed_probability: 0.5,
            max_range_m: 30.0,
            seed: 1,
        }
    }
}

/// Depth jump between neighbouring samples beyond which they see different surfaces (m):
/// 5 cm plus a few footprints, so a steeply seen floor is not an edge.
fn is_edge(r0: f64, r1: f64, step_rad: f64) -> bool {
    (r0 - r1).abs() > 0.05 + 4.0 * step_rad * r0.min(r1)
}

/// Replaces samples at depth edges by mixed returns: with probability `p` a sample one of
/// whose 4-neighbours is across an edge takes a range between the two (`ranges` row-major
/// `cols` wide, mixed ones get tag `None`).
fn mix_edges(
    ranges: &mut [Option<f64>],
    tags: &mut [Option<Tag>],
    cols: usize,
    step_rad: f64,
    p: f64,
    rng: &mut ChaCha8Rng,
) {
    if cols == 0 || p <= 0.0 {
        return;
    }
    let rows = ranges.len() / cols;
    let src = ranges.to_vec();
    for row in 0..rows {
        for col in 0..cols {
            let k = row * cols + col;
            let Some(r0) = src[k] else { continue };
            let mut far = None;
            for (dc, dr) in [(-1i64, 0i64), (1, 0), (0, -1), (0, 1)] {
                let (c2, r2) = (col as i64 + dc, row as i64 + dr);
                if c2 < 0 || r2 < 0 || c2 >= cols as i64 || r2 >= rows as i64 {
                    continue;
                }
                if let Some(r1) = src[r2 as usize * cols + c2 as usize] {
                    if r1 > r0 && is_edge(r0, r1, step_rad) {
                        far = Some(far.map_or(r1, |f: f64| f.max(r1)));
                    }
                }
            }
            // Only the near side of an edge mixes: its footprint spills onto the far surface.
            if let Some(r1) = far {
                if rng.random_bool(p.clamp(0.0, 1.0)) {
                    let w: f64 = rng.random_range(0.15..0.85);
                    ranges[k] = Some(r0 + w * (r1 - r0));
                    tags[k] = None;
                }
            }
        }
    }
}

fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    StandardNormal.sample(rng)
}

/// The LRF's pan/tilt scan of a scene whose head is at the origin with yaw 0.
pub fn lrf_scan(scene: &Scene, cfg: &LrfScan) -> TaggedGrid {
    let mut grid = DepthGrid::for_window(&cfg.window, cfg.step_deg);
    let mut tags = vec![None; grid.ranges_m.len()];
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    for row in 0..grid.rows {
        for col in 0..grid.cols {
            let (p, t) = grid.angles(col, row);
            let d = direction(p, t);
            let Some(hit) = scene.cast(Vector3::zeros(), d) else {
                continue;
            };
            if hit.range_m > cfg.max_range_m {
                continue;
            }
            let sigma = cfg.sigma0_m + cfg.sigma_per_m * hit.range_m;
            let r = (hit.range_m + sigma * gauss(&mut rng)).max(0.0);
            grid.set(col, row, Some(r));
            tags[row * grid.cols + col] = Some((hit.kind, hit.object));
        }
    }
    let cols = grid.cols;
    mix_edges(
        &mut grid.ranges_m,
        &mut tags,
        cols,
        cfg.step_deg.to_radians(),
        cfg.mixed_probability,
        &mut rng,
    );
    TaggedGrid { grid, tags }
}

/// Settings of [`depth_camera`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthCamera {
    /// Image width, px.
    pub width: usize,
    /// Image height, px.
    pub height: usize,
    /// Focal length, px (square pixels, principal point at the centre).
    pub focal_px: f64,
    /// Where the camera looks (PTU pose), degrees.
    pub pan_deg: f64,
    /// Where the camera looks (PTU pose), degrees.
    pub tilt_deg: f64,
    /// Depth noise σ = `noise_per_m2 · z²`, m.
    pub noise_per_m2: f64,
    /// Valid depth `[min, max]`, m.
    pub range_m: [f64; 2],
    /// Probability of a flying pixel at a depth edge.
    pub mixed_probability: f64,
    /// Noise seed.
    pub seed: u64,
}

impl Default for DepthCamera {
    fn default() -> Self {
        DepthCamera {
            width: 320,
            height: 240,
            focal_px: 285.0,
            pan_deg: 0.0,
            tilt_deg: -5.0,
            noise_per_m2: 0.0012,
            range_m: [0.4, 8.0],
            mixed_probability: 0.3,
            seed: 2,
        }
    }
}

/// A depth camera's organised cloud (head frame; invalid pixels dropped).
pub fn depth_camera(scene: &Scene, cfg: &DepthCamera) -> TaggedPoints {
    let fwd = Vector3::from(direction(cfg.pan_deg, cfg.tilt_deg));
    let left = Vector3::from(direction(cfg.pan_deg + 90.0, 0.0));
    let right = -left;
    let down = right.cross(&fwd);
    let (cx, cy) = (
        (cfg.width as f64 - 1.0) / 2.0,
        (cfg.height as f64 - 1.0) / 2.0,
    );
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let n = cfg.width * cfg.height;
    let mut depth: Vec<Option<f64>> = vec![None; n];
    let mut tags = vec![None; n];
    let mut rays = vec![Vector3::zeros(); n];
    for v in 0..cfg.height {
        for u in 0..cfg.width {
            let k = v * cfg.width + u;
            // Unit forward component: the point is `ray · z`.
            let ray = fwd
                + right * ((u as f64 - cx) / cfg.focal_px)
                + down * ((v as f64 - cy) / cfg.focal_px);
            rays[k] = ray;
            let Some(hit) = scene.cast(Vector3::zeros(), ray) else {
                continue;
            };
            let z = hit.range_m / ray.norm();
            if !(z >= cfg.range_m[0] && z <= cfg.range_m[1]) {
                continue;
            }
            depth[k] = Some(z + cfg.noise_per_m2 * z * z * gauss(&mut rng));
            tags[k] = Some((hit.kind, hit.object));
        }
    }
    mix_edges(
        &mut depth,
        &mut tags,
        cfg.width,
        1.0 / cfg.focal_px,
        cfg.mixed_probability,
        &mut rng,
    );
    let mut out = TaggedPoints::default();
    for k in 0..n {
        if let Some(z) = depth[k] {
            let p = rays[k] * z;
            out.points.push([p.x, p.y, p.z]);
            out.tags.push(tags[k]);
        }
    }
    out
}

/// Area of a plane's rectangle less its holes (holes assumed inside and disjoint), m².
fn plane_area(p: &crate::scene::Plane) -> f64 {
    let holes: f64 = p.holes.iter().map(|h| h.size[0] * h.size[1]).sum();
    (p.size[0] * p.size[1] - holes).max(0.0)
}

/// `n` points drawn uniformly by area over every surface of the scene (planes less their
/// holes, cylinder mantles, all six box faces), with Gaussian noise σ `noise_m` along each
/// coordinate; points farther than `max_range_m` from the head are dropped.
pub fn uniform_samples(
    scene: &Scene,
    n: usize,
    noise_m: f64,
    max_range_m: f64,
    seed: u64,
) -> TaggedPoints {
    // Per surface: its area and a sampler.
    let mut areas: Vec<(f64, HitKind, usize, usize)> = Vec::new();
    for (i, p) in scene.planes.iter().enumerate() {
        areas.push((plane_area(p), HitKind::Plane, i, 0));
    }
    for (i, c) in scene.cylinders.iter().enumerate() {
        let a = 2.0 * std::f64::consts::PI * c.radius * (c.end - c.start).norm();
        areas.push((a, HitKind::Cylinder, i, 0));
    }
    for (i, b) in scene.boxes.iter().enumerate() {
        let s = b.size;
        for (face, a) in [s.y * s.z, s.x * s.z, s.x * s.y].into_iter().enumerate() {
            // Both faces of a pair.
            areas.push((2.0 * a, HitKind::Box, i, face));
        }
    }
    let total: f64 = areas.iter().map(|a| a.0).sum();
    let mut out = TaggedPoints::default();
    if total.is_nan() || total <= 0.0 {
        return out;
    }
    let mut cum = Vec::with_capacity(areas.len());
    let mut acc = 0.0;
    for a in &areas {
        acc += a.0;
        cum.push(acc);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let noise = noise_m.max(0.0);
    for _ in 0..n {
        let x: f64 = rng.random_range(0.0..total);
        let k = cum.partition_point(|&c| c < x).min(areas.len() - 1);
        let (_, kind, i, face) = areas[k];
        let p = match kind {
            HitKind::Plane => {
                let pl = &scene.planes[i];
                let mut q = None;
                for _ in 0..16 {
                    let u = rng.random_range(-0.5..0.5) * pl.size[0];
                    let w = rng.random_range(-0.5..0.5) * pl.size[1];
                    let inside = pl.holes.iter().any(|h| {
                        (u - h.offset[0]).abs() < h.size[0] / 2.0
                            && (w - h.offset[1]).abs() < h.size[1] / 2.0
                    });
                    if !inside {
                        q = Some(pl.center + pl.right * u + pl.up * w);
                        break;
                    }
                }
                match q {
                    Some(q) => q,
                    None => continue,
                }
            }
            HitKind::Cylinder => {
                let c = &scene.cylinders[i];
                let axis = c.end - c.start;
                let a = axis.normalize();
                let helper = if a.x.abs() < 0.9 {
                    Vector3::x()
                } else {
                    Vector3::y()
                };
                let e1 = a.cross(&helper).normalize();
                let e2 = a.cross(&e1);
                let phi: f64 = rng.random_range(0.0..std::f64::consts::TAU);
                let s: f64 = rng.random_range(0.0..1.0);
                c.start + axis * s + (e1 * phi.cos() + e2 * phi.sin()) * c.radius
            }
            HitKind::Box => {
                let b = &scene.boxes[i];
                let h = b.size / 2.0;
                let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
                let mut l = Vector3::new(
                    rng.random_range(-h.x..=h.x),
                    rng.random_range(-h.y..=h.y),
                    rng.random_range(-h.z..=h.z),
                );
                l[face] = sign * h[face];
                let (s, c) = b.yaw_deg.to_radians().sin_cos();
                b.center + Vector3::new(c * l.x - s * l.y, s * l.x + c * l.y, l.z)
            }
        };
        let p = p + Vector3::new(gauss(&mut rng), gauss(&mut rng), gauss(&mut rng)) * noise;
        if p.norm() > max_range_m || p.norm() < 1e-6 {
            continue;
        }
        out.points.push([p.x, p.y, p.z]);
        out.tags.push(Some((kind, i)));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::corpus::{build, entries};

    #[test]
    fn clouds_are_tagged_and_deterministic() {
        let cs = build(&entries()[0]);
        let cfg = LrfScan {
            step_deg: 1.0,
            ..LrfScan::default()
        };
        let a = lrf_scan(&cs.scene, &cfg);
        let b = lrf_scan(&cs.scene, &cfg);
        assert_eq!(a.grid, b.grid);
        assert_eq!(a.tags.len(), a.grid.ranges_m.len());
        let hits = a.grid.ranges_m.iter().filter(|r| r.is_some()).count();
        let mixed = a
            .grid
            .ranges_m
            .iter()
            .zip(&a.tags)
            .filter(|(r, t)| r.is_some() && t.is_none())
            .count();
        assert!(hits > 1000, "{hits}");
        assert!(mixed > 0 && mixed * 10 < hits, "{mixed} of {hits}");
        let cam = depth_camera(
            &cs.scene,
            &DepthCamera {
                width: 80,
                height: 60,
                focal_px: 70.0,
                ..DepthCamera::default()
            },
        );
        assert_eq!(cam.points.len(), cam.tags.len());
        assert!(cam.points.len() > 2000, "{}", cam.points.len());
        let u = uniform_samples(&cs.scene, 5000, 0.0, 30.0, 3);
        assert!(u.points.len() > 4500);
        // Exact samples lie on their surface: a cylinder's points at its radius.
        for (p, t) in u.points.iter().zip(&u.tags) {
            if let Some((HitKind::Cylinder, i)) = *t {
                let c = &cs.scene.cylinders[i];
                let a = (c.end - c.start).normalize();
                let d = Vector3::from(*p) - c.start;
                let rho = (d - a * d.dot(&a)).norm();
                assert!((rho - c.radius).abs() < 1e-9);
            }
        }
    }
}
