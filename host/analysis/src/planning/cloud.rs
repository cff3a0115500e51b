//! Depth grid <-> point cloud in the head frame, keeping each point's grid cell, and depth
//! camera points fused onto the pan/tilt grid.

use std::path::Path;

use super::{angles_of, direction, DepthGrid, PlanError, PlannerConfig, Window};

/// Why a cloud file could not be read.
#[derive(Debug, thiserror::Error)]
pub enum CloudFileError {
    /// A PLY file (any extension but `.pcd`).
    #[error("PLY: {0}")]
    Ply(#[from] super::ply::PlyError),
    /// A PCD file (`.pcd`).
    #[error("PCD: {0}")]
    Pcd(#[from] super::pcd::PcdError),
}

/// Reads the points of a cloud file, PCD when its extension is `.pcd` (any case), PLY
/// otherwise.
pub fn read_points(path: &Path) -> Result<Vec<[f64; 3]>, CloudFileError> {
    let pcd = path
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("pcd"));
    Ok(if pcd {
        super::pcd::read_pcd(path)?
    } else {
        super::ply::read_ply(path)?
    })
}

/// Largest grid an inferred step may produce (cells); the step grows until the grid fits.
const INFERRED_MAX_CELLS: usize = 250_000;

/// In-range points of a scan, each with the row-major index of its pan/tilt cell.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Cloud {
    /// Head-frame points, metres.
    pub points: Vec<[f64; 3]>,
    /// Grid cell (row * cols + col) of each point.
    pub cells: Vec<usize>,
}

/// True when a range is inside the RMLD's useful range (layer 1).
pub fn in_range(r: f64, cfg: &PlannerConfig) -> bool {
    r.is_finite() && r >= cfg.min_range_m && r <= cfg.max_range_m
}

/// Points of every in-range cell of a depth grid (layer 1 drops no-return and out-of-range
/// cells from the cloud; they stay in the grid as `Out`).
pub fn cloud_from_grid(grid: &DepthGrid, cfg: &PlannerConfig) -> Cloud {
    let mut cloud = Cloud::default();
    for row in 0..grid.rows {
        for col in 0..grid.cols {
            if let Some(r) = grid.get(col, row).filter(|&r| in_range(r, cfg)) {
                let (p, t) = grid.angles(col, row);
                let d = direction(p, t);
                cloud.points.push([d[0] * r, d[1] * r, d[2] * r]);
                cloud.cells.push(row * grid.cols + col);
            }
        }
    }
    cloud
}

/// Largest inferred step, degrees (as the clamp of the median spacing).
const INFERRED_MAX_STEP: f64 = 2.0;

/// The smallest step from `s0` up (x1.25 at a time, at most [`INFERRED_MAX_STEP`]) at which
/// binning `angles` leaves few holes: empty cells with at least 6 of their 8 neighbours
/// occupied, at most 1 % of the occupied cells. A scan on a regular pan/tilt grid has none
/// at its own spacing; an unorganised cloud (points sampled on surfaces, a camera's pixels
/// resampled to pan/tilt) has many at its median nearest-neighbour spacing, and each hole
/// would become an "unknown" region of its own (8 800 regions on one such cloud).
fn hole_free_step(angles: &[[f64; 2]], window: &Window, s0: f64) -> f64 {
    let mut s = s0;
    loop {
        let g = DepthGrid::for_window(window, s);
        let mut occupied = vec![false; g.cols * g.rows];
        for a in angles {
            if let Some((c, r)) = g.cell_of(a[0], a[1]) {
                occupied[r * g.cols + c] = true;
            }
        }
        let filled = occupied.iter().filter(|&&o| o).count();
        let mut holes = 0;
        for r in 1..g.rows.saturating_sub(1) {
            for c in 1..g.cols.saturating_sub(1) {
                if occupied[r * g.cols + c] {
                    continue;
                }
                let around = [
                    (-1, -1),
                    (0, -1),
                    (1, -1),
                    (-1, 0),
                    (1, 0),
                    (-1, 1),
                    (0, 1),
                    (1, 1),
                ]
                .iter()
                .filter(|(dc, dr)| {
                    let (c2, r2) = ((c as i64 + dc) as usize, (r as i64 + dr) as usize);
                    occupied[r2 * g.cols + c2]
                })
                .count();
                if around >= 6 {
                    holes += 1;
                }
            }
        }
        if holes * 100 <= filled || s >= INFERRED_MAX_STEP {
            return s;
        }
        s = ((s * 1.25 * 100.0).round() / 100.0).min(INFERRED_MAX_STEP);
    }
}

/// Grid step from the angular nearest-neighbour distances of (a sample of) the points, degrees.
fn median_angular_spacing(angles: &[[f64; 2]]) -> Option<f64> {
    let d = nearest_angular_distances(angles)?;
    let q = |f: f64| d[((d.len() - 1) as f64 * f) as usize];
    let (q1, med, q3) = (q(0.25), q(0.5), q(0.75));
    // A scan grid has nearly equal neighbour distances; an irregular (resampled, merged) cloud
    // does not, and cells one spacing wide would then be mostly empty: use twice the spacing.
    let regular = q3 - q1 < 0.1 * med;
    Some(if regular { med } else { 2.0 * med })
}

/// Angular distances (degrees) from (a sample of about 2000 of) the points to their
/// nearest distinct neighbour, ascending; `None` for fewer than two points.
fn nearest_angular_distances(angles: &[[f64; 2]]) -> Option<Vec<f64>> {
    if angles.len() < 2 {
        return None;
    }
    // Nearest distinct neighbour through a uniform hash grid with cells about one mean
    // spacing wide. (A k-d tree from kiddo 4 overflowed on regular scan grids, whose points
    // share coordinates along whole rows; a hash grid has no such case.)
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for a in angles {
        for k in 0..2 {
            lo[k] = lo[k].min(a[k]);
            hi[k] = hi[k].max(a[k]);
        }
    }
    let area = ((hi[0] - lo[0]).max(1e-6)) * ((hi[1] - lo[1]).max(1e-6));
    let cell = (area / angles.len() as f64).sqrt().max(1e-6);
    let key = |a: &[f64; 2]| {
        (
            ((a[0] - lo[0]) / cell).floor() as i64,
            ((a[1] - lo[1]) / cell).floor() as i64,
        )
    };
    let mut buckets: std::collections::HashMap<(i64, i64), Vec<u32>> =
        std::collections::HashMap::with_capacity(angles.len());
    for (i, a) in angles.iter().enumerate() {
        buckets.entry(key(a)).or_default().push(i as u32);
    }
    let nearest = |q: &[f64; 2]| -> Option<f64> {
        let (cx, cy) = key(q);
        // Rings of cells outwards; ring r is at least (r − 1) cells away, so the search
        // stops once that exceeds the best distance (or after 8 rings: an isolated point).
        let mut best = f64::INFINITY;
        for r in 0i64..=8 {
            if (r - 1) as f64 * cell > best {
                break;
            }
            for dx in -r..=r {
                for dy in -r..=r {
                    if dx.abs() != r && dy.abs() != r {
                        continue;
                    }
                    for &j in buckets.get(&(cx + dx, cy + dy)).into_iter().flatten() {
                        let p = angles[j as usize];
                        let d = (p[0] - q[0]).hypot(p[1] - q[1]);
                        if d > 1e-9 && d < best {
                            best = d;
                        }
                    }
                }
            }
        }
        best.is_finite().then_some(best)
    };
    let stride = (angles.len() / 2000).max(1);
    let mut d: Vec<f64> = angles.iter().step_by(stride).filter_map(nearest).collect();
    if d.is_empty() {
        return None;
    }
    d.sort_by(f64::total_cmp);
    Some(d)
}

/// Mean points per occupied cell above which a cloud is treated as unorganised (surface
/// samples or merged scans binned coarsely): an organised scan has one point per cell, a
/// depth camera resampled to pan/tilt about one or two.
pub(crate) const UNORGANISED_POINTS_PER_CELL: f64 = 2.5;

/// Most cells of a segmentation grid per point of the cloud: a finer grid would be mostly
/// holes and cost its index for nothing.
const SEGMENTATION_CELLS_PER_POINT: usize = 16;

/// Quantile of the points' nearest-neighbour spacing taken as the sparse surfaces' spacing.
const SPARSE_QUANTILE: f64 = 0.9;

/// Widest connectivity reach of a segmentation grid, cells.
const MAX_REACH: i64 = 4;

/// The grid an unorganised cloud is segmented on, with each point's cell in it and the
/// smallest connectivity reach (cells) that bridges the holes of its sparsest surfaces;
/// `None` when the cloud is organised on `grid` already (about one point per cell).
///
/// The planning grid of a surface-sampled cloud is coarse (its step grows until the grid has
/// few holes, up to 2°), and the segmentation reads the grid step as the sampling footprint:
/// at 2° a box face 0.5 m wide at 5 m is under three "footprints", too narrow for a plane and
/// wide enough for a thin pipe. Segmenting on a grid at the points' own angular spacing keeps
/// the footprint what it is on the surfaces, while the risk map stays on the planning grid.
pub(crate) fn segmentation_grid(
    cloud: &Cloud,
    grid: &DepthGrid,
) -> Option<(DepthGrid, Vec<usize>, i64)> {
    let n = cloud.points.len();
    let n_cells = grid.cols * grid.rows;
    let mut seen = vec![false; n_cells];
    let mut occupied = 0usize;
    for &c in &cloud.cells {
        if let Some(s) = seen.get_mut(c) {
            if !*s {
                *s = true;
                occupied += 1;
            }
        }
    }
    if (n as f64) <= UNORGANISED_POINTS_PER_CELL * occupied.max(1) as f64 {
        return None;
    }
    let angles: Vec<[f64; 2]> = cloud
        .points
        .iter()
        .map(|&p| {
            let (pan, tilt, _) = angles_of(p);
            [pan, tilt]
        })
        .collect();
    let span = [
        grid.cols as f64 * grid.step_deg,
        grid.rows as f64 * grid.step_deg,
    ];
    let max_cells = n
        .saturating_mul(SEGMENTATION_CELLS_PER_POINT)
        .min(super::MAX_GRID_CELLS);
    // The sparsest surfaces (the nearest, for samples spread by area) set the step: cells
    // finer than their spacing would split them into islands of single points.
    let d = nearest_angular_distances(&angles)?;
    let q = |f: f64| d[((d.len() - 1) as f64 * f) as usize];
    let mut step = (2.0 * q(0.5)).clamp(0.01, grid.step_deg);
    while (span[0] / step).ceil() * (span[1] / step).ceil() > max_cells as f64 {
        step *= 1.1;
    }
    if step >= grid.step_deg {
        return None;
    }
    // The sparsest surfaces (the nearest, for samples spread by area) have holes at this
    // step: connectivity bridges them.
    let reach = ((2.0 * q(SPARSE_QUANTILE) / step).ceil() as i64).clamp(1, MAX_REACH);
    let (cols, rows) = (
        ((span[0] / step).ceil() as usize).max(1),
        ((span[1] / step).ceil() as usize).max(1),
    );
    // Cell edges aligned with the planning grid's outer edges, so every point of it lands
    // inside (clamped against rounding at the border).
    let pan0 = grid.pan0_deg - 0.5 * grid.step_deg + 0.5 * step;
    let tilt0 = grid.tilt0_deg - 0.5 * grid.step_deg + 0.5 * step;
    let mut fine = DepthGrid {
        pan0_deg: pan0,
        tilt0_deg: tilt0,
        step_deg: step,
        cols,
        rows,
        ranges_m: vec![None; cols * rows],
    };
    let mut cells = Vec::with_capacity(n);
    for (p, a) in cloud.points.iter().zip(&angles) {
        let at = |x: f64, x0: f64, len: usize| {
            let k = ((x - x0) / step).round();
            if k.is_finite() {
                (k.max(0.0) as usize).min(len - 1)
            } else {
                0
            }
        };
        let (c, r) = (at(a[0], pan0, cols), at(a[1], tilt0, rows));
        let cell = r * cols + c;
        let range = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
        let old = fine.ranges_m[cell];
        fine.ranges_m[cell] = Some(old.map_or(range, |o: f64| o.min(range)));
        cells.push(cell);
    }
    Some((fine, cells, reach))
}

/// Bins a recorded cloud (head frame) into a pan/tilt depth grid and the in-range cloud.
///
/// `window` defaults to the angular bounding box of the points, `step_deg` to the median
/// angular spacing of the points (twice that for irregular clouds), clamped to 0.1..2° and
/// grown until the grid has at most 250k cells. A cell's range is the nearest point in it (what the LRF would see). Points outside
/// the window or not finite are dropped.
pub fn grid_from_points(
    points: &[[f64; 3]],
    window: Option<Window>,
    step_deg: Option<f64>,
    cfg: &PlannerConfig,
) -> Result<(DepthGrid, Cloud), PlanError> {
    let pts: Vec<([f64; 3], [f64; 2], f64)> = points
        .iter()
        .filter(|p| p.iter().all(|v| v.is_finite()))
        .filter_map(|&p| {
            let (pan, tilt, r) = angles_of(p);
            (r > 1e-9).then_some((p, [pan, tilt], r))
        })
        .collect();
    if pts.is_empty() {
        return Err(PlanError::EmptyCloud);
    }
    let window = match window {
        Some(w) => {
            w.validate()?;
            w
        }
        None => {
            let mut w = Window {
                pan_deg: [f64::INFINITY, f64::NEG_INFINITY],
                tilt_deg: [f64::INFINITY, f64::NEG_INFINITY],
            };
            for (_, a, _) in &pts {
                w.pan_deg = [w.pan_deg[0].min(a[0]), w.pan_deg[1].max(a[0])];
                w.tilt_deg = [w.tilt_deg[0].min(a[1]), w.tilt_deg[1].max(a[1])];
            }
            w
        }
    };
    let step = match step_deg {
        Some(s) => {
            super::check_positive("step_deg", s)?;
            s
        }
        None => {
            let angles: Vec<[f64; 2]> = pts.iter().map(|x| x.1).collect();
            let mut s = median_angular_spacing(&angles)
                .unwrap_or(1.0)
                .clamp(0.1, INFERRED_MAX_STEP);
            s = (s * 100.0).round() / 100.0;
            let area = (window.pan_deg[1] - window.pan_deg[0] + s)
                * (window.tilt_deg[1] - window.tilt_deg[0] + s);
            if area / (s * s) > INFERRED_MAX_CELLS as f64 {
                s = (area / INFERRED_MAX_CELLS as f64).sqrt() * 1.01;
            }
            let angles: Vec<[f64; 2]> = pts.iter().map(|x| x.1).collect();
            hole_free_step(&angles, &window, s)
        }
    };
    let cells = (((window.pan_deg[1] - window.pan_deg[0]) / step + 1.0)
        * ((window.tilt_deg[1] - window.tilt_deg[0]) / step + 1.0))
        .ceil();
    if !(cells.is_finite() && cells <= super::MAX_GRID_CELLS as f64) {
        return Err(PlanError::GridTooLarge {
            cells: if cells.is_finite() {
                cells as usize
            } else {
                usize::MAX
            },
            limit: super::MAX_GRID_CELLS,
        });
    }
    let mut grid = DepthGrid::for_window(&window, step);
    let mut cloud = Cloud::default();
    for (p, a, r) in pts {
        let Some((c, row)) = grid.cell_of(a[0], a[1]) else {
            continue;
        };
        let nearest = grid.get(c, row).map_or(r, |old| old.min(r));
        grid.set(c, row, Some(nearest));
        if in_range(r, cfg) {
            cloud.points.push(p);
            cloud.cells.push(row * grid.cols + c);
        }
    }
    Ok((grid, cloud))
}

/// The median of `v` (sorted in place); `v` is not empty.
fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// One pan/tilt cell fused from depth-camera points by [`fuse_points`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FusedCell {
    /// Column in the grid.
    pub col: usize,
    /// Row in the grid.
    pub row: usize,
    /// The cell's range from the head origin, m: the robust mean of its points' ranges.
    pub range_m: f64,
    /// Robust spread of the points' ranges (1.4826 · MAD, at least 5 mm), m: points farther
    /// than three of these from the median were left out of the mean.
    pub spread_m: f64,
    /// Points averaged into `range_m`.
    pub points: usize,
}

/// Pan/tilt cells of `grid` measured by `points` (head frame): in each cell with at least
/// `min_points` points, the mean range of the points within 3 robust σ (1.4826 · MAD) of
/// their median, which drops flying pixels and averages the range noise. Row-major order.
pub fn fuse_points(grid: &DepthGrid, points: &[[f64; 3]], min_points: usize) -> Vec<FusedCell> {
    let mut bins: Vec<Vec<f64>> = vec![Vec::new(); grid.cols * grid.rows];
    for &p in points {
        let (pan, tilt, r) = angles_of(p);
        if !r.is_finite() {
            continue;
        }
        if let Some((c, row)) = grid.cell_of(pan, tilt) {
            if let Some(b) = bins.get_mut(row * grid.cols + c) {
                b.push(r);
            }
        }
    }
    let mut out = Vec::new();
    for (i, mut b) in bins.into_iter().enumerate() {
        if b.len() < min_points.max(1) {
            continue;
        }
        let med = median(&mut b);
        // The mean of the points within 3 robust σ of the median: as robust as the median
        // (flying pixels and the other side of an edge are dropped) but with the variance of
        // a mean, which the per-pixel noise of a stereo camera at several metres needs.
        let mut dev: Vec<f64> = b.iter().map(|r| (r - med).abs()).collect();
        let sigma = (1.4826 * median(&mut dev)).max(0.005);
        let (sum, n) = b
            .iter()
            .filter(|r| (*r - med).abs() <= 3.0 * sigma)
            .fold((0.0, 0usize), |(s, n), r| (s + r, n + 1));
        let range = if n > 0 { sum / n as f64 } else { med };
        out.push(FusedCell {
            col: i % grid.cols,
            row: i / grid.cols,
            range_m: range,
            spread_m: sigma,
            points: n,
        });
    }
    out
}

/// [`fuse_points`] as `(col, row, range_m)`, the cells a depth scan writes into its grid.
pub fn cells_from_points(
    grid: &DepthGrid,
    points: &[[f64; 3]],
    min_points: usize,
) -> Vec<(usize, usize, f64)> {
    fuse_points(grid, points, min_points)
        .into_iter()
        .map(|c| (c.col, c.row, c.range_m))
        .collect()
}

/// PTU poses whose frames cover `window` (pan/tilt, degrees) with a camera of field of view
/// `fov_deg` (h, v), each frame overlapping its neighbours by `overlap_deg`: as few as the
/// field of view allows, centred on the window, row by row (boustrophedon).
pub fn camera_poses(
    pan_deg: [f64; 2],
    tilt_deg: [f64; 2],
    fov_deg: (f64, f64),
    overlap_deg: f64,
) -> Vec<[f64; 2]> {
    let axis = |a: [f64; 2], fov: f64| -> Vec<f64> {
        let span = (a[1] - a[0]).max(0.0);
        let step = (fov - overlap_deg).max(1.0);
        // n frames of `fov` with overlaps cover n·step + overlap.
        let n = ((span + 2.0 * overlap_deg - fov) / step).ceil().max(0.0) as usize + 1;
        let n = n.min(64);
        let pitch = if n > 1 {
            (span + 2.0 * overlap_deg - fov) / (n - 1) as f64
        } else {
            0.0
        };
        let first = (a[0] + a[1]) / 2.0 - pitch * (n - 1) as f64 / 2.0;
        (0..n).map(|k| first + pitch * k as f64).collect()
    };
    let pans = axis(pan_deg, fov_deg.0);
    let tilts = axis(tilt_deg, fov_deg.1);
    let mut out = Vec::new();
    for (j, &t) in tilts.iter().enumerate() {
        let row: Vec<[f64; 2]> = pans.iter().map(|&p| [p, t]).collect();
        if j % 2 == 0 {
            out.extend(row);
        } else {
            out.extend(row.into_iter().rev());
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_round_trip_keeps_cells_and_ranges() {
        let w = Window {
            pan_deg: [-10.0, 10.0],
            tilt_deg: [-5.0, 5.0],
        };
        let mut g = DepthGrid::for_window(&w, 1.0);
        for row in 0..g.rows {
            for col in 0..g.cols {
                g.set(col, row, Some(3.0 + col as f64 * 0.01));
            }
        }
        g.set(0, 0, None);
        g.set(1, 0, Some(100.0));
        let cfg = PlannerConfig::default();
        let c = cloud_from_grid(&g, &cfg);
        assert_eq!(c.points.len(), g.cols * g.rows - 2);
        let (g2, c2) = grid_from_points(&c.points, Some(w), Some(1.0), &cfg).unwrap();
        assert_eq!((g2.cols, g2.rows), (g.cols, g.rows));
        assert_eq!(c2.cells, c.cells);
        for (a, b) in g.ranges_m.iter().zip(&g2.ranges_m).skip(2) {
            assert!((a.unwrap() - b.unwrap()).abs() < 1e-9);
        }
        // Inferred step and window.
        let (g3, _) = grid_from_points(&c.points, None, None, &cfg).unwrap();
        assert!((g3.step_deg - 1.0).abs() < 0.02, "{}", g3.step_deg);
    }

    #[test]
    fn inferred_step_on_a_regular_image_grid() {
        // A 160x120 depth-camera-like grid on a wall: rows of points share their tilt
        // exactly, the case that overflowed the k-d tree this used to build.
        let mut pts = Vec::new();
        for v in 0..120 {
            for u in 0..160 {
                let (y, z) = ((80.0 - f64::from(u)) * 0.01, (60.0 - f64::from(v)) * 0.01);
                pts.push([3.0, y, z]);
                pts.push([3.0, y, z]);
            }
        }
        let cfg = PlannerConfig::default();
        let (g, c) = grid_from_points(&pts, None, None, &cfg).unwrap();
        // 1 cm at 3 m is 0.19°; duplicates are skipped as neighbours.
        assert!((g.step_deg - 0.19).abs() < 0.02, "{}", g.step_deg);
        assert_eq!(c.points.len(), pts.len());
    }

    #[test]
    fn inferred_step_of_an_unorganised_cloud_leaves_few_holes() {
        use rand::{RngExt, SeedableRng};
        // Points drawn uniformly on a wall (as a mesh sampler makes them): at the median
        // nearest-neighbour spacing a tenth of the cells would be empty, each an "unknown"
        // island in the wall.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let pts: Vec<[f64; 3]> = (0..20_000)
            .map(|_| {
                [
                    3.0,
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-0.75..0.75),
                ]
            })
            .collect();
        let cfg = PlannerConfig::default();
        let (g, c) = grid_from_points(&pts, None, None, &cfg).unwrap();
        assert_eq!(c.points.len(), pts.len());
        let occ = |col: usize, row: usize| g.get(col, row).is_some();
        let filled = (0..g.rows)
            .flat_map(|r| (0..g.cols).map(move |c| (c, r)))
            .filter(|&(c, r)| occ(c, r))
            .count();
        let mut holes = 0;
        for r in 1..g.rows - 1 {
            for c in 1..g.cols - 1 {
                let around = (0..9)
                    .filter(|&k| k != 4 && occ(c + k % 3 - 1, r + k / 3 - 1))
                    .count();
                if !occ(c, r) && around >= 6 {
                    holes += 1;
                }
            }
        }
        assert!(
            holes * 100 <= filled,
            "step {}: {holes} holes in {filled}",
            g.step_deg
        );
        // ~4-5 points per cell are enough: not coarser than needed.
        assert!(g.step_deg < 1.0, "{}", g.step_deg);
    }

    #[test]
    fn unorganised_clouds_get_a_segmentation_grid_at_their_spacing() {
        use rand::{RngExt, SeedableRng};
        let cfg = PlannerConfig::default();
        // An organised scan: one point per cell, segmented on its own grid.
        let w = Window {
            pan_deg: [-10.0, 10.0],
            tilt_deg: [-5.0, 5.0],
        };
        let mut g = DepthGrid::for_window(&w, 0.5);
        for r in g.ranges_m.iter_mut() {
            *r = Some(4.0);
        }
        assert!(segmentation_grid(&cloud_from_grid(&g, &cfg), &g).is_none());
        // Surface samples binned on a 2° grid: a grid at about their spacing, every point in it.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let pts: Vec<[f64; 3]> = (0..20_000)
            .map(|_| {
                [
                    4.0,
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-0.7..0.7),
                ]
            })
            .collect();
        let (g, c) = grid_from_points(&pts, None, Some(2.0), &cfg).unwrap();
        let (fine, cells, reach) = segmentation_grid(&c, &g).expect("unorganised");
        assert_eq!(cells.len(), c.points.len());
        assert!(cells.iter().all(|&k| k < fine.cols * fine.rows));
        // 20 000 points on 2.8 m² at 4 m: about 1.2 cm apart, 0.17°; twice the median
        // nearest-neighbour spacing is about that.
        assert!(
            fine.step_deg > 0.08 && fine.step_deg < 0.4,
            "{}",
            fine.step_deg
        );
        assert!((1..=MAX_REACH).contains(&reach));
        // Each point's cell is the one around its own direction.
        for (p, &k) in c.points.iter().zip(&cells) {
            let (pan, tilt, _) = angles_of(*p);
            let (col, row) = (k % fine.cols, k / fine.cols);
            let (cp, ct) = fine.angles(col, row);
            assert!((pan - cp).abs() <= 0.5 * fine.step_deg + 1e-9, "{pan} {cp}");
            assert!(
                (tilt - ct).abs() <= 0.5 * fine.step_deg + 1e-9,
                "{tilt} {ct}"
            );
        }
    }

    #[test]
    fn empty_and_bad_clouds_are_errors() {
        let cfg = PlannerConfig::default();
        assert_eq!(
            grid_from_points(&[], None, None, &cfg).unwrap_err(),
            PlanError::EmptyCloud
        );
        assert_eq!(
            grid_from_points(&[[f64::NAN, 0.0, 0.0]], None, None, &cfg).unwrap_err(),
            PlanError::EmptyCloud
        );
        assert!(grid_from_points(&[[1.0, 0.0, 0.0]], None, Some(-1.0), &cfg).is_err());
        assert!(
            grid_from_points(&[[1.0, 0.0, 0.0], [1.0, 1.0, 0.0]], None, Some(1e-6), &cfg).is_err()
        );
    }
    #[test]
    fn fused_cells_average_the_noise_and_drop_flying_pixels() {
        use rand::{RngExt, SeedableRng};
        // 40 noisy samples per 1° cell of a wall 5 m ahead (σ 5 cm, a stereo camera's
        // per-pixel noise there), a tenth of them flying pixels half-way to a wall behind.
        let w = Window {
            pan_deg: [-5.0, 5.0],
            tilt_deg: [-3.0, 3.0],
        };
        let g = DepthGrid::for_window(&w, 1.0);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        // Box-Muller: a normal deviate from two uniform ones.
        let mut gauss = move || {
            let (u, v): (f64, f64) = (rng.random_range(1e-12..1.0), rng.random_range(0.0..1.0));
            (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
        };
        let mut pts = Vec::new();
        for row in 0..g.rows {
            for col in 0..g.cols {
                let (p, t) = g.angles(col, row);
                for k in 0..40 {
                    let r = if k % 10 == 0 {
                        6.0
                    } else {
                        5.0 + 0.05 * gauss()
                    };
                    let d = direction(p, t);
                    pts.push([d[0] * r, d[1] * r, d[2] * r]);
                }
            }
        }
        let cells = fuse_points(&g, &pts, 2);
        assert_eq!(cells.len(), g.cols * g.rows);
        let err: Vec<f64> = cells.iter().map(|c| c.range_m - 5.0).collect();
        let rms = (err.iter().map(|e| e * e).sum::<f64>() / err.len() as f64).sqrt();
        // 36 inliers: σ/6 ≈ 8 mm; the flyers (a 10 % bias of 10 cm if kept) are gone.
        assert!(rms < 0.013, "{rms}");
        assert!(err.iter().sum::<f64>().abs() / (err.len() as f64) < 0.006);
        for c in &cells {
            assert!(c.points >= 30 && c.points <= 36, "{}", c.points);
            assert!(c.spread_m > 0.03 && c.spread_m < 0.09, "{}", c.spread_m);
        }
        assert_eq!(
            cells_from_points(&g, &pts, 2)[3],
            (cells[3].col, cells[3].row, cells[3].range_m)
        );
        // Fewer points than asked for: no cell.
        assert!(fuse_points(&g, &pts[..1], 2).is_empty());
    }

    #[test]
    fn camera_poses_cover_the_window() {
        let one = camera_poses([-25.0, 25.0], [-25.0, 25.0], (87.0, 58.0), 2.0);
        assert_eq!(one, vec![[0.0, 0.0]]);
        let many = camera_poses([-35.0, 35.0], [-30.0, 25.0], (87.0, 58.0), 2.0);
        assert_eq!(many.len(), 2);
        // Each reaches 2° beyond the window's tilt edges.
        assert!((many[0][1] - 29.0 - (-32.0)).abs() < 1e-9, "{many:?}");
        assert!((many[1][1] + 29.0 - 27.0).abs() < 1e-9, "{many:?}");
    }
}
