//! Risk map on the pan/tilt grid: per-cell level, safety margin, blob clean-up, regions.

use serde::Serialize;

use super::grid::AngleGrid;
use super::{cloud::in_range, DepthGrid, Label, PlannerConfig, Risk, Segmentation, Window};

/// A connected set of cells of one risk level.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Region {
    /// Its level.
    pub risk: Risk,
    /// Row-major cell indices, ascending.
    pub cells: Vec<usize>,
}

/// Risk per cell of the scan grid and its regions.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RiskMap {
    /// Pan of column 0, degrees.
    pub pan0_deg: f64,
    /// Tilt of row 0, degrees.
    pub tilt0_deg: f64,
    /// Cell size, degrees.
    pub step_deg: f64,
    /// Columns.
    pub cols: usize,
    /// Rows.
    pub rows: usize,
    /// Level per cell (row-major).
    pub cells: Vec<Risk>,
    /// Region index per cell (`None` for `Out`).
    pub region_of: Vec<Option<usize>>,
    /// Regions (connected components per level, `Out` excluded).
    pub regions: Vec<Region>,
    /// Cells with a return outside the useful range.
    pub out_of_range: usize,
    /// Cells without any return.
    pub unknown: usize,
}

impl RiskMap {
    /// (pan, tilt) of a cell centre.
    pub fn angles(&self, cell: usize) -> [f64; 2] {
        self.layout().cell_angles(cell)
    }

    /// Level at an angle pair (nearest cell; `Out` outside the grid).
    pub fn risk_at(&self, pan_deg: f64, tilt_deg: f64) -> Risk {
        self.layout()
            .index_of(pan_deg, tilt_deg)
            .and_then(|k| self.cells.get(k).copied())
            .unwrap_or(Risk::Out)
    }

    /// The window spanned by the cell centres.
    pub fn window(&self) -> Window {
        self.layout().window()
    }

    /// The map's angular layout.
    pub(crate) fn layout(&self) -> AngleGrid {
        AngleGrid {
            pan0_deg: self.pan0_deg,
            tilt0_deg: self.tilt0_deg,
            step_deg: self.step_deg,
            cols: self.cols,
            rows: self.rows,
        }
    }

    /// Builds a map from per-cell levels (margin and clean-up already applied).
    pub fn from_levels(
        pan0_deg: f64,
        tilt0_deg: f64,
        step_deg: f64,
        cols: usize,
        rows: usize,
        cells: Vec<Risk>,
    ) -> Self {
        let (region_of, regions) = components(&cells, cols, rows);
        RiskMap {
            pan0_deg,
            tilt0_deg,
            step_deg,
            cols,
            rows,
            cells,
            region_of,
            regions,
            out_of_range: 0,
            unknown: 0,
        }
    }
}

/// 4-connected components of equal level, `Out` skipped.
fn components(cells: &[Risk], cols: usize, rows: usize) -> (Vec<Option<usize>>, Vec<Region>) {
    let mut region_of = vec![None; cells.len()];
    let mut regions = Vec::new();
    let mut stack = Vec::new();
    for start in 0..cells.len() {
        if cells[start] == Risk::Out || region_of[start].is_some() {
            continue;
        }
        let id = regions.len();
        let risk = cells[start];
        region_of[start] = Some(id);
        stack.push(start);
        let mut members = Vec::new();
        while let Some(c) = stack.pop() {
            members.push(c);
            for n in neighbours4(c, cols, rows) {
                if cells[n] == risk && region_of[n].is_none() {
                    region_of[n] = Some(id);
                    stack.push(n);
                }
            }
        }
        members.sort_unstable();
        regions.push(Region {
            risk,
            cells: members,
        });
    }
    (region_of, regions)
}

fn neighbours4(c: usize, cols: usize, rows: usize) -> impl Iterator<Item = usize> {
    let (col, row) = (c % cols, c / cols);
    [
        (col > 0).then(|| c - 1),
        (col + 1 < cols).then(|| c + 1),
        (row > 0).then(|| c - cols),
        (row + 1 < rows).then(|| c + cols),
    ]
    .into_iter()
    .flatten()
}

/// Merges segmentation labels into a risk map: low = planar, high = cylinder, medium = rest,
/// out = no return / out of range; dilates high by `margin_deg` (not onto planar surfaces in
/// front of the pipe, which hide it from the beam), absorbs blobs smaller than
/// `min_blob_cells` into their most common neighbour (high is never downgraded) and splits the
/// result into regions.
pub fn build_risk_map(grid: &DepthGrid, seg: &Segmentation, cfg: &PlannerConfig) -> RiskMap {
    let (cols, rows) = (grid.cols, grid.rows);
    let n = cols * rows;
    let mut out_of_range = 0;
    let mut unknown = 0;
    let mut cells: Vec<Risk> = grid
        .ranges_m
        .iter()
        .map(|r| match r {
            None => {
                unknown += 1;
                Risk::Out
            }
            Some(r) if !in_range(*r, cfg) => {
                out_of_range += 1;
                Risk::Out
            }
            Some(_) => Risk::Medium,
        })
        .collect();
    // Per cell: the highest level of its points, except that a cell whose points are all
    // planar is low (a recorded cloud can put several points into one cell).
    let mut has_plane = vec![false; n];
    let mut has_other = vec![false; n];
    let mut has_cyl = vec![false; n];
    for (i, &cell) in seg.cells.iter().enumerate() {
        if cell >= n {
            continue;
        }
        match seg.labels[i] {
            Label::Plane(_) => has_plane[cell] = true,
            Label::Cylinder(_) => has_cyl[cell] = true,
            Label::None => has_other[cell] = true,
        }
    }
    for c in 0..n {
        if cells[c] == Risk::Out {
            continue;
        }
        cells[c] = if has_cyl[c] {
            Risk::High
        } else if has_plane[c] && !has_other[c] {
            Risk::Low
        } else {
            Risk::Medium
        };
    }
    // Safety margin around high risk (square dilation, in range cells only): the beam's
    // footprint and the labels' uncertain border around a pipe, and the fittings and rims a
    // fit left out. A cell whose points are all planar and nearer than the pipe by more than
    // its fittings stand proud (1.5 radii; a flange is at most 1.2 radii + 2 cm larger), 5 cm
    // and three footprints of range noise is a surface in front of it (a box face, a beam
    // flange, a cabinet): the beam stops there, short of the pipe and the gas around it, so
    // the cell keeps its own level. Unlabelled cells in front keep the margin (a pipe the
    // fits missed may be there), and so does everything beside and behind the pipe, which
    // the beam reaches past the pipe's surroundings.
    let m = (cfg.margin_deg / grid.step_deg - 1e-9).ceil().max(0.0) as i64;
    if m > 0 {
        // Largest radius of the cylinders with a point in each cell.
        let mut cyl_r = vec![0.0f64; n];
        for (&cell, &label) in seg.cells.iter().zip(&seg.labels) {
            if let (Label::Cylinder(j), Some(r)) = (label, cyl_r.get_mut(cell)) {
                if let Some(c) = seg.cylinders.get(j) {
                    *r = r.max(c.radius);
                }
            }
        }
        let src = cells.clone();
        let step_rad = grid.step_deg.to_radians();
        let range = |c: usize| grid.ranges_m.get(c).copied().flatten();
        for (c, _) in src.iter().enumerate().filter(|(_, &r)| r == Risk::High) {
            let (col, row) = ((c % cols) as i64, (c / cols) as i64);
            let r0 = range(c);
            let proud = r0.map(|r0| 1.5 * cyl_r[c] + 0.05 + 3.0 * step_rad * r0);
            for dr in -m..=m {
                for dc in -m..=m {
                    let (c2, r2) = (col + dc, row + dr);
                    if c2 >= 0 && r2 >= 0 && (c2 as usize) < cols && (r2 as usize) < rows {
                        let k = r2 as usize * cols + c2 as usize;
                        if cells[k] == Risk::Out {
                            continue;
                        }
                        let in_front = match (r0, proud, range(k)) {
                            (Some(r0), Some(p), Some(r1)) => src[k] == Risk::Low && r1 < r0 - p,
                            _ => false,
                        };
                        if !in_front {
                            cells[k] = Risk::High;
                        }
                    }
                }
            }
        }
    }
    // Small-blob clean-up: a few cells of their own cost more in slews than they save.
    for _pass in 0..2 {
        let (_, regions) = components(&cells, cols, rows);
        let mut changed = false;
        for reg in &regions {
            if reg.risk == Risk::High || reg.cells.len() >= cfg.min_blob_cells {
                continue;
            }
            let mut votes = [0usize; 4];
            for &c in &reg.cells {
                for k in neighbours4(c, cols, rows) {
                    if cells[k] != Risk::Out && cells[k] != reg.risk {
                        votes[cells[k] as usize] += 1;
                    }
                }
            }
            let best = (1..4).max_by_key(|&i| (votes[i], i)).unwrap_or(0);
            if votes[best] > 0 {
                let to = [Risk::Out, Risk::Low, Risk::Medium, Risk::High][best];
                for &c in &reg.cells {
                    cells[c] = to;
                }
                changed = true;
            }
        }
        if !changed {
            break;
        }
    }
    let mut map = RiskMap::from_levels(
        grid.pan0_deg,
        grid.tilt0_deg,
        grid.step_deg,
        cols,
        rows,
        cells,
    );
    map.out_of_range = out_of_range;
    map.unknown = unknown;
    map
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::planning::Window;

    #[test]
    fn margin_blobs_and_regions() {
        let w = Window {
            pan_deg: [0.0, 19.0],
            tilt_deg: [0.0, 9.0],
        };
        let mut g = DepthGrid::for_window(&w, 1.0);
        for r in g.ranges_m.iter_mut() {
            *r = Some(4.0);
        }
        g.set(19, 9, None);
        let n = g.cols * g.rows;
        let mut seg = Segmentation {
            cells: (0..n).collect(),
            labels: vec![Label::Plane(0); n],
            ..Default::default()
        };
        seg.labels[5 * 20 + 10] = Label::Cylinder(0);
        seg.labels[2 * 20 + 2] = Label::None; // a lone medium cell on the plane
        seg.labels.truncate(n);
        let map = build_risk_map(&g, &seg, &PlannerConfig::default());
        assert_eq!(map.unknown, 1);
        assert_eq!(map.cells[19 + 9 * 20], Risk::Out);
        assert_eq!(map.cells[2 * 20 + 2], Risk::Low, "blob absorbed");
        let highs = map.cells.iter().filter(|&&r| r == Risk::High).count();
        assert_eq!(highs, 9, "3x3 margin around the cylinder cell");
        assert_eq!(map.regions.len(), 2);
    }

    #[test]
    fn margin_skips_planar_surfaces_in_front_of_the_pipe() {
        let w = Window {
            pan_deg: [0.0, 19.0],
            tilt_deg: [0.0, 9.0],
        };
        let mut g = DepthGrid::for_window(&w, 1.0);
        // Left of the pipe a box face 1 m in front of it (3 m), right a wall behind (5 m).
        for row in 0..g.rows {
            for col in 0..g.cols {
                g.set(col, row, Some(if col < 10 { 3.0 } else { 5.0 }));
            }
        }
        let n = g.cols * g.rows;
        let mut seg = Segmentation {
            cells: (0..n).collect(),
            labels: vec![Label::Plane(0); n],
            cylinders: vec![crate::planning::CylinderModel {
                point: [4.0, 0.0, 0.0],
                axis: [0.0, 0.0, 1.0],
                radius: 0.05,
                inliers: 10,
                thin: false,
            }],
            ..Default::default()
        };
        // A vertical pipe in column 10 at 4 m; one unlabelled cell on the box face.
        for row in 0..g.rows {
            seg.labels[row * 20 + 10] = Label::Cylinder(0);
            g.set(10, row, Some(4.0));
        }
        seg.labels[5 * 20 + 9] = Label::None;
        let map = build_risk_map(&g, &seg, &PlannerConfig::default());
        assert_eq!(map.cells[5 * 20 + 11], Risk::High, "the wall behind");
        assert_eq!(map.cells[5 * 20 + 9], Risk::High, "unlabelled, in front");
        assert_eq!(map.cells[3 * 20 + 9], Risk::Low, "the box face in front");
        // The same face at the pipe's range (a box beside it) keeps the margin.
        for row in 0..g.rows {
            for col in 0..10 {
                g.set(col, row, Some(4.0));
            }
        }
        let map = build_risk_map(&g, &seg, &PlannerConfig::default());
        assert_eq!(map.cells[3 * 20 + 9], Risk::High, "the box face beside it");
    }
}
