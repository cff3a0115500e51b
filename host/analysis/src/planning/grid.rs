//! The angular layout the planner's pan/tilt grids share (depth grid, risk map, gas image):
//! the one implementation of their cell <-> angle arithmetic.

use super::Window;

/// Column 0 / row 0 at (`pan0_deg`, `tilt0_deg`), square cells of `step_deg`, row-major
/// cell indices `row * cols + col`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct AngleGrid {
    /// Pan of column 0, degrees.
    pub(crate) pan0_deg: f64,
    /// Tilt of row 0, degrees.
    pub(crate) tilt0_deg: f64,
    /// Cell size, degrees.
    pub(crate) step_deg: f64,
    /// Columns.
    pub(crate) cols: usize,
    /// Rows.
    pub(crate) rows: usize,
}

impl AngleGrid {
    /// (col, row) of a row-major cell index.
    pub(crate) fn col_row(&self, cell: usize) -> (usize, usize) {
        let cols = self.cols.max(1);
        (cell % cols, cell / cols)
    }

    /// (pan, tilt) in degrees of a cell centre.
    pub(crate) fn angles(&self, col: usize, row: usize) -> (f64, f64) {
        (
            self.pan0_deg + col as f64 * self.step_deg,
            self.tilt0_deg + row as f64 * self.step_deg,
        )
    }

    /// (pan, tilt) in degrees of the centre of a row-major cell.
    pub(crate) fn cell_angles(&self, cell: usize) -> [f64; 2] {
        let (col, row) = self.col_row(cell);
        let (pan, tilt) = self.angles(col, row);
        [pan, tilt]
    }

    /// The window spanned by the cell centres.
    pub(crate) fn window(&self) -> Window {
        Window {
            pan_deg: [
                self.pan0_deg,
                self.pan0_deg + (self.cols.max(1) - 1) as f64 * self.step_deg,
            ],
            tilt_deg: [
                self.tilt0_deg,
                self.tilt0_deg + (self.rows.max(1) - 1) as f64 * self.step_deg,
            ],
        }
    }

    /// Nearest cell (col, row) of an angle pair, if inside the grid (half a step tolerance).
    pub(crate) fn cell_of(&self, pan_deg: f64, tilt_deg: f64) -> Option<(usize, usize)> {
        let c = ((pan_deg - self.pan0_deg) / self.step_deg).round();
        let r = ((tilt_deg - self.tilt0_deg) / self.step_deg).round();
        if c.is_finite() && r.is_finite() && c >= 0.0 && r >= 0.0 {
            let (c, r) = (c as usize, r as usize);
            (c < self.cols && r < self.rows).then_some((c, r))
        } else {
            None
        }
    }

    /// Row-major index of the nearest cell of an angle pair, if inside the grid.
    pub(crate) fn index_of(&self, pan_deg: f64, tilt_deg: f64) -> Option<usize> {
        self.cell_of(pan_deg, tilt_deg)
            .map(|(c, r)| r * self.cols + c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cells_and_angles_round_trip() {
        let g = AngleGrid {
            pan0_deg: -10.0,
            tilt0_deg: 5.0,
            step_deg: 0.5,
            cols: 41,
            rows: 3,
        };
        for cell in [0, 40, 41, 122] {
            let [p, t] = g.cell_angles(cell);
            assert_eq!(g.index_of(p + 0.2, t - 0.2), Some(cell));
        }
        assert_eq!(g.index_of(-10.3, 5.0), None);
        assert_eq!(g.index_of(f64::INFINITY, 5.0), None);
        assert_eq!(g.index_of(0.0, f64::NAN), None);
        let w = g.window();
        assert_eq!((w.pan_deg, w.tilt_deg), ([-10.0, 10.0], [5.0, 6.0]));
    }
}
