//! The three kinds of cloud the planner meets, ray-cast or sampled from a corpus scene, every
//! point tagged with the object it came from (`None` for a mixed pixel, which lies on no
//! surface).
//!
//! - [`lrf_scan`]: the LRF's organised pan/tilt scan as the daemon takes it, range noise
//!   σ = `sigma0_m + sigma_per_m · range`, and mixed pixels at depth edges (a beam straddling
//!   an edge returns a range between the two surfaces).
//! - [`depth_camera`]: the simulated depth camera's frames ([`crate::depthcam`], D435-like:
//!   noise σ ∝ z², grazing and edge dropouts, flying pixels at depth edges) fused onto the
//!   planner's pan/tilt grid as the daemon's depth scan fuses them: organised like the LRF
//!   scan, with the camera's own noise.
//! - [`uniform_samples`]: unorganised points drawn uniformly by area over every surface
//!   (seen or not), as Open3D's `sample_points_uniformly` draws them from a mesh.

use apache_analysis::planning::cloud::{camera_poses, fuse_points};
use apache_analysis::planning::{angles_of, direction, DepthGrid, Window};
use nalgebra::Vector3;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::depthcam::{DepthCam, DepthCamConfig};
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

/// Settings of [`depth_camera`]: the simulated camera of [`crate::depthcam`] and the
/// daemon's depth scan with it (its `depth_camera` defaults: 24 frames per pose, 2° overlap,
/// 2 points per cell).
#[derive(Debug, Clone, PartialEq)]
pub struct DepthCamera {
    /// Scan window (the poses cover it as the daemon's do).
    pub window: Window,
    /// Planner grid step the frames are fused onto, degrees.
    pub step_deg: f64,
    /// The camera (noise σ = z² · subpixel / (focal · baseline), range limits, grazing,
    /// edge dropouts and flying pixels).
    pub camera: DepthCamConfig,
    /// Frames fused per pose.
    pub frames_per_pose: usize,
    /// Overlap of neighbouring frames and beyond the window's edges, degrees.
    pub overlap_deg: f64,
    /// Points a cell needs to get a camera range.
    pub min_points: usize,
    /// Noise seed.
    pub seed: u64,
}

impl Default for DepthCamera {
    fn default() -> Self {
        DepthCamera {
            window: LrfScan::default().window,
            step_deg: 0.25,
            // The D435 at its native 848 x 480 depth resolution (0.13° per pixel at the
            // centre): pixels finer than the planner's grid, so every cell in view gets some.
            camera: DepthCamConfig {
                width: 848,
                height: 480,
                ..DepthCamConfig::default()
            },
            frames_per_pose: 24,
            overlap_deg: 2.0,
            min_points: 2,
            seed: 2,
        }
    }
}

/// The depth camera's cloud as the daemon's depth scan makes it: frames at the poses that
/// cover the window (the first at its centre), each pixel reprojected into the head frame
/// and the frames of a pose fused onto the planner's pan/tilt grid by
/// [`apache_analysis::planning::cloud::fuse_points`] (robust per-cell mean; cells an
/// earlier pose measured are kept). A cell's tag is the object most of its averaged pixels
/// saw when at least two thirds of them saw it, `None` otherwise (an edge cell or a
/// flying-pixel mix). The scene's head must sit at the origin with yaw 0 (corpus scenes do).
pub fn depth_camera(scene: &Scene, cfg: &DepthCamera) -> TaggedGrid {
    let mut grid = DepthGrid::for_window(&cfg.window, cfg.step_deg);
    let mut tags = vec![None; grid.ranges_m.len()];
    let mut cam = DepthCam::new(cfg.camera.clone(), cfg.seed);
    let k = cfg.camera.intrinsics();
    let fov = (
        2.0 * (f64::from(cfg.camera.width) / 2.0 / f64::from(k.fx))
            .atan()
            .to_degrees(),
        2.0 * (f64::from(cfg.camera.height) / 2.0 / f64::from(k.fy))
            .atan()
            .to_degrees(),
    );
    let w = cfg.window;
    let centre = [
        (w.pan_deg[0] + w.pan_deg[1]) / 2.0,
        (w.tilt_deg[0] + w.tilt_deg[1]) / 2.0,
    ];
    let mut poses = vec![centre];
    let cover = camera_poses(w.pan_deg, w.tilt_deg, fov, cfg.overlap_deg);
    if cover.len() > 1 {
        poses.extend(cover);
    }
    let n_px = usize::from(cfg.camera.width) * usize::from(cfg.camera.height);
    let mut depth = vec![0u16; n_px];
    let mut flying = vec![false; n_px];
    for pose in poses {
        let truth = cam.truth(pose[0], pose[1], scene);
        let mut points: Vec<[f64; 3]> = Vec::new();
        let mut point_tags: Vec<Option<Tag>> = Vec::new();
        for _ in 0..cfg.frames_per_pose.max(1) {
            cam.expose_into(&truth, &mut depth, Some(&mut flying));
            for (i, &mm) in depth.iter().enumerate() {
                if mm == 0 {
                    continue;
                }
                // Millimetres as the frame carries them, reprojected as the daemon does.
                let p = truth.point(&k, i, f64::from(mm) / 1000.0);
                points.push([p.x, p.y, p.z]);
                point_tags.push(if flying[i] { None } else { truth.object(i) });
            }
        }
        let fused = fuse_points(&grid, &points, cfg.min_points);
        // Cells this pose measures first, with their range and spread.
        let mut at: Vec<Option<(f64, f64)>> = vec![None; grid.ranges_m.len()];
        for c in &fused {
            if grid.get(c.col, c.row).is_none() {
                at[c.row * grid.cols + c.col] = Some((c.range_m, c.spread_m));
            }
        }
        // The tags of each cell's averaged points: those within three spreads of the cell's
        // range (the fusion's own inlier rule, about its mean instead of its median).
        let mut votes: Vec<Vec<(Option<Tag>, usize)>> = vec![Vec::new(); at.len()];
        for (p, t) in points.iter().zip(&point_tags) {
            let (pan, tilt, r) = angles_of(*p);
            let Some((c, row)) = grid.cell_of(pan, tilt) else {
                continue;
            };
            let cell = row * grid.cols + c;
            if let Some((range, spread)) = at[cell] {
                if (r - range).abs() <= 3.0 * spread {
                    let v = &mut votes[cell];
                    match v.iter_mut().find(|(u, _)| u == t) {
                        Some((_, n)) => *n += 1,
                        None => v.push((*t, 1)),
                    }
                }
            }
        }
        for (cell, a) in at.iter().enumerate() {
            let Some((range, _)) = *a else { continue };
            grid.ranges_m[cell] = Some(range);
            let n: usize = votes[cell].iter().map(|(_, m)| m).sum();
            // The first of equal counts (the order points came in): deterministic.
            let best =
                votes[cell]
                    .iter()
                    .fold(None, |b: Option<&(Option<Tag>, usize)>, x| match b {
                        Some(y) if y.1 >= x.1 => Some(y),
                        _ => Some(x),
                    });
            tags[cell] = best.filter(|(_, m)| 3 * m >= 2 * n).and_then(|(t, _)| *t);
        }
    }
    TaggedGrid { grid, tags }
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
        // A small camera on a coarse grid (the test's speed): every fused cell has a
        // range, most a tag, and deterministically so.
        let small = DepthCamera {
            step_deg: 1.0,
            camera: DepthCamConfig {
                width: 160,
                height: 90,
                ..DepthCamConfig::default()
            },
            frames_per_pose: 4,
            ..DepthCamera::default()
        };
        let cam = depth_camera(&cs.scene, &small);
        assert_eq!(cam.grid, depth_camera(&cs.scene, &small).grid);
        assert_eq!(cam.tags.len(), cam.grid.ranges_m.len());
        let cells = cam.grid.ranges_m.iter().filter(|r| r.is_some()).count();
        let tagged = cam.tags.iter().filter(|t| t.is_some()).count();
        assert!(cells > 2000, "{cells}");
        assert!(
            tagged * 10 > cells * 8 && tagged <= cells,
            "{tagged} of {cells}"
        );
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
