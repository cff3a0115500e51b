//! Gas image: RMLD readings splatted onto a pan/tilt image, background removed, hotspots
//! clustered into leaks localised at their peaks (and in 3-D through the depth grid).

use serde::{Deserialize, Serialize};

use super::{cloud::in_range, direction, DepthGrid, Label, PlannerConfig, Segmentation, Window};

/// One RMLD reading.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Reading {
    /// Time of the reading, s.
    pub time_s: f64,
    /// Beam pan, degrees.
    pub pan_deg: f64,
    /// Beam tilt, degrees.
    pub tilt_deg: f64,
    /// Path-integrated concentration, ppm·m.
    pub ppm_m: f64,
    /// Range of the co-aligned LRF at the reading's time, m (`None`: no return, or no LRF
    /// sample close enough in time). Absent from older journals.
    #[serde(default)]
    pub range_m: Option<f64>,
    /// The RMLD's status bits of the sample the reading came from (0 in older journals).
    #[serde(default)]
    pub rmld_status: u8,
    /// The RMLD's reflection (return signal) strength, percent 0..=100 (0 in older journals).
    #[serde(default)]
    pub reflection_pct: u8,
}

impl Reading {
    /// A reading with no context (no LRF range, status 0, reflection 0): what synthetic
    /// readings and older journals carry.
    pub fn at(time_s: f64, pan_deg: f64, tilt_deg: f64, ppm_m: f64) -> Self {
        Self {
            time_s,
            pan_deg,
            tilt_deg,
            ppm_m,
            range_m: None,
            rmld_status: 0,
            reflection_pct: 0,
        }
    }
}

/// A localised leak.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Leak {
    /// Pan of the hotspot peak, degrees.
    pub pan_deg: f64,
    /// Tilt of the hotspot peak, degrees.
    pub tilt_deg: f64,
    /// Head-frame source position along the peak beam (see [`source_range`]), or `None`.
    pub position_m: Option<[f64; 3]>,
    /// Peak reading above background, ppm·m.
    pub peak_ppm_m: f64,
}

/// Footprint-weighted pan/tilt gas image with background removed.
#[derive(Debug, Clone, PartialEq)]
pub struct GasImage {
    /// Pan of column 0, degrees.
    pub pan0_deg: f64,
    /// Tilt of row 0, degrees.
    pub tilt0_deg: f64,
    /// Pixel size, degrees.
    pub step_deg: f64,
    /// Columns.
    pub cols: usize,
    /// Rows (row 0 = lowest tilt).
    pub rows: usize,
    /// Weighted mean column above background per pixel, ppm·m (`None` = not observed).
    pub excess_ppm_m: Vec<Option<f64>>,
    /// Background used where no depth is known (median of the readings), ppm·m.
    pub background_ppm_m: f64,
    /// Alarm threshold above background, ppm·m.
    pub threshold_ppm_m: f64,
    leaks: Vec<Leak>,
}

/// Largest gas image accepted (pixels); the pixel size grows for larger windows.
const MAX_PIXELS: usize = 1_000_000;

fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let m = v.len() / 2;
    v.select_nth_unstable_by(m, f64::total_cmp);
    Some(v[m])
}

/// Range at an angle from the depth grid: the nearest cell with a return within one cell.
pub fn range_at(depth: &DepthGrid, pan_deg: f64, tilt_deg: f64) -> Option<f64> {
    let (c, r) = depth.cell_of(pan_deg, tilt_deg)?;
    if let Some(x) = depth.get(c, r) {
        return Some(x);
    }
    let mut best: Option<(f64, f64)> = None;
    for dr in -1i64..=1 {
        for dc in -1i64..=1 {
            let (c2, r2) = (c as i64 + dc, r as i64 + dr);
            if c2 < 0 || r2 < 0 {
                continue;
            }
            if let Some(x) = depth.get(c2 as usize, r2 as usize) {
                let (p, t) = depth.angles(c2 as usize, r2 as usize);
                let d = (p - pan_deg).hypot(t - tilt_deg);
                if best.is_none_or(|b| d < b.0) {
                    best = Some((d, x));
                }
            }
        }
    }
    best.map(|b| b.1)
}

/// Range along the peak beam at which the source is put. The RMLD integrates along the whole
/// beam, so the depth at the peak pixel is often the wall behind a plume. Rule: among the depth
/// cells within the beam's full angle + 1° of the peak (the peak itself is only known to about
/// a beam width, and the LRF grid is 1° coarse), take the nearest surface labelled
/// cylinder (gas-carrying equipment) and put the source on its axis (surface range + radius,
/// radius capped at 0.15 m); without such a surface take the nearest in-range return there.
pub fn source_range(
    depth: &DepthGrid,
    seg: &Segmentation,
    pan_deg: f64,
    tilt_deg: f64,
    beam_deg: f64,
    cfg: &PlannerConfig,
) -> Option<f64> {
    let reach = beam_deg + 1.0;
    let step = depth.step_deg;
    if !(step.is_finite() && step > 0.0 && reach.is_finite()) {
        return None;
    }
    let near = |cell: usize| {
        let [p, t] = depth.layout().cell_angles(cell);
        (p - pan_deg).hypot(t - tilt_deg) <= reach + 1e-9
    };
    // (surface range, source range on the axis) of the nearest cylinder surface.
    let mut best_cyl: Option<(f64, f64)> = None;
    let mut best_any: Option<f64> = None;
    for (i, (&cell, p)) in seg.cells.iter().zip(&seg.points).enumerate() {
        if !near(cell) {
            continue;
        }
        let range = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
        if !in_range(range, cfg) {
            continue;
        }
        best_any = Some(best_any.map_or(range, |b: f64| b.min(range)));
        if let Some(Label::Cylinder(k)) = seg.labels.get(i) {
            let radius = seg
                .cylinders
                .get(*k)
                .map_or(0.0, |c| c.radius.clamp(0.0, 0.15));
            if best_cyl.is_none_or(|b| range < b.0) {
                best_cyl = Some((range, range + radius));
            }
        }
    }
    best_cyl
        .map(|b| b.1)
        .or(best_any)
        .or_else(|| range_at(depth, pan_deg, tilt_deg))
}

impl GasImage {
    /// The image's angular layout.
    fn layout(&self) -> super::grid::AngleGrid {
        super::grid::AngleGrid {
            pan0_deg: self.pan0_deg,
            tilt0_deg: self.tilt0_deg,
            step_deg: self.step_deg,
            cols: self.cols,
            rows: self.rows,
        }
    }

    /// Builds the image: each reading's excess over background (ambient × range where the depth
    /// is known, else the median reading) is splatted with a Gaussian footprint of the beam's
    /// full angle; hotspots above `cfg.alarm_ppm_m` are clustered (8-connected) into leaks.
    ///
    /// ```
    /// use apache_analysis::planning::{GasImage, PlannerConfig, Reading, Window};
    /// let w = Window { pan_deg: [-5.0, 5.0], tilt_deg: [-5.0, 5.0] };
    /// let readings: Vec<Reading> = (0..121)
    ///     .map(|k| {
    ///         let (pan, tilt) = (-5.0 + (k % 11) as f64, -5.0 + (k / 11) as f64);
    ///         let ppm_m = if pan == 2.0 && tilt == 1.0 { 400.0 } else { 8.0 };
    ///         Reading::at(k as f64 * 0.1, pan, tilt, ppm_m)
    ///     })
    ///     .collect();
    /// let img = GasImage::build(&readings, &w, &PlannerConfig::default(), None);
    /// assert_eq!(img.leaks().len(), 1);
    /// assert!((img.leaks()[0].pan_deg - 2.0).abs() < 0.3);
    /// ```
    pub fn build(
        readings: &[Reading],
        window: &Window,
        cfg: &PlannerConfig,
        depth: Option<&DepthGrid>,
    ) -> GasImage {
        let w = if window.validate().is_ok() {
            *window
        } else {
            Window {
                pan_deg: [0.0, 0.0],
                tilt_deg: [0.0, 0.0],
            }
        };
        let mut step = if cfg.gas_pixel_deg.is_finite() && cfg.gas_pixel_deg > 0.0 {
            cfg.gas_pixel_deg
        } else {
            0.25
        };
        let dims = |s: f64| {
            (
                ((w.pan_deg[1] - w.pan_deg[0]) / s).floor() as usize + 1,
                ((w.tilt_deg[1] - w.tilt_deg[0]) / s).floor() as usize + 1,
            )
        };
        while dims(step).0 * dims(step).1 > MAX_PIXELS {
            step *= 1.5;
        }
        let (cols, rows) = dims(step);
        let valid: Vec<&Reading> = readings
            .iter()
            .filter(|r| r.pan_deg.is_finite() && r.tilt_deg.is_finite() && r.ppm_m.is_finite())
            .collect();
        let background = median(valid.iter().map(|r| r.ppm_m).collect()).unwrap_or(0.0);
        let bg_of = |r: &Reading| -> f64 {
            depth
                .and_then(|d| range_at(d, r.pan_deg, r.tilt_deg))
                .map_or(background, |range| cfg.ambient_ppm * range)
        };
        let excess: Vec<f64> = valid.iter().map(|r| r.ppm_m - bg_of(r)).collect();
        let beam = if cfg.beam_full_angle_deg.is_finite() && cfg.beam_full_angle_deg > 0.0 {
            cfg.beam_full_angle_deg
        } else {
            1.05
        };
        // Full angle taken as the FWHM of a Gaussian footprint, truncated at the full angle.
        let sigma = beam / 2.355;
        let reach = beam;
        let mut wsum = vec![0.0; cols * rows];
        let mut vsum = vec![0.0; cols * rows];
        let k = (reach / step).ceil() as i64;
        for (r, &e) in valid.iter().zip(&excess) {
            let c0 = ((r.pan_deg - w.pan_deg[0]) / step).round() as i64;
            let r0 = ((r.tilt_deg - w.tilt_deg[0]) / step).round() as i64;
            for dr in -k..=k {
                for dc in -k..=k {
                    let (c, rr) = (c0 + dc, r0 + dr);
                    if c < 0 || rr < 0 || c >= cols as i64 || rr >= rows as i64 {
                        continue;
                    }
                    let p = w.pan_deg[0] + c as f64 * step - r.pan_deg;
                    let t = w.tilt_deg[0] + rr as f64 * step - r.tilt_deg;
                    let d2 = p * p + t * t;
                    if d2 > reach * reach {
                        continue;
                    }
                    let wt = (-0.5 * d2 / (sigma * sigma)).exp();
                    let i = rr as usize * cols + c as usize;
                    wsum[i] += wt;
                    vsum[i] += wt * e;
                }
            }
        }
        let excess_ppm_m: Vec<Option<f64>> = wsum
            .iter()
            .zip(&vsum)
            .map(|(&ws, &vs)| (ws > 1e-3).then(|| vs / ws))
            .collect();
        let mut img = GasImage {
            pan0_deg: w.pan_deg[0],
            tilt0_deg: w.tilt_deg[0],
            step_deg: step,
            cols,
            rows,
            excess_ppm_m,
            background_ppm_m: background,
            threshold_ppm_m: cfg.alarm_ppm_m,
            leaks: Vec::new(),
        };
        // Segment the depth grid once (only when there is a hotspot) so sources can be put on
        // gas-carrying equipment rather than the wall behind the plume.
        let seg = depth
            .filter(|_| {
                img.excess_ppm_m
                    .iter()
                    .flatten()
                    .any(|&e| e > img.threshold_ppm_m)
            })
            .map(|d| {
                let cloud = super::cloud_from_grid(d, cfg);
                (cloud.points.is_empty())
                    .then(Segmentation::default)
                    .unwrap_or_else(|| super::segment_cloud(&cloud, d, cfg))
            });
        img.leaks = img.find_leaks(&valid, &excess, depth.zip(seg.as_ref()), beam, cfg);
        img
    }

    fn find_leaks(
        &self,
        readings: &[&Reading],
        excess: &[f64],
        depth: Option<(&DepthGrid, &Segmentation)>,
        beam_deg: f64,
        cfg: &PlannerConfig,
    ) -> Vec<Leak> {
        let n = self.cols * self.rows;
        let hot: Vec<bool> = self
            .excess_ppm_m
            .iter()
            .map(|e| e.is_some_and(|e| e > self.threshold_ppm_m))
            .collect();
        let mut comp = vec![usize::MAX; n];
        let mut clusters: Vec<Vec<usize>> = Vec::new();
        let mut stack = Vec::new();
        for s in 0..n {
            if !hot[s] || comp[s] != usize::MAX {
                continue;
            }
            let id = clusters.len();
            comp[s] = id;
            stack.push(s);
            let mut members = Vec::new();
            while let Some(c) = stack.pop() {
                members.push(c);
                let (col, row) = ((c % self.cols) as i64, (c / self.cols) as i64);
                for dr in -1..=1i64 {
                    for dc in -1..=1i64 {
                        let (c2, r2) = (col + dc, row + dr);
                        if c2 < 0 || r2 < 0 || c2 >= self.cols as i64 || r2 >= self.rows as i64 {
                            continue;
                        }
                        let k = r2 as usize * self.cols + c2 as usize;
                        if hot[k] && comp[k] == usize::MAX {
                            comp[k] = id;
                            stack.push(k);
                        }
                    }
                }
            }
            clusters.push(members);
        }
        let mut leaks = Vec::new();
        for (id, members) in clusters.iter().enumerate() {
            let peak = members
                .iter()
                .copied()
                .max_by(|&a, &b| {
                    self.excess_ppm_m[a]
                        .unwrap_or(f64::MIN)
                        .total_cmp(&self.excess_ppm_m[b].unwrap_or(f64::MIN))
                })
                .unwrap_or(members[0]);
            let [mut pan, mut tilt] = self.layout().cell_angles(peak);
            // Peak value: the strongest single reading that falls into the cluster.
            let mut peak_val = self.excess_ppm_m[peak].unwrap_or(0.0);
            let mut members_r: Vec<(f64, f64, f64)> = Vec::new();
            for (r, &e) in readings.iter().zip(excess) {
                if let Some(k) = self.layout().index_of(r.pan_deg, r.tilt_deg) {
                    if comp[k] == id {
                        peak_val = peak_val.max(e);
                        members_r.push((r.pan_deg, r.tilt_deg, e));
                    }
                }
            }
            // Location: excess-weighted centroid of the strong readings (beam positions are
            // exact; the splatted image is flat between sparse lines, so its argmax is not).
            let strong: Vec<&(f64, f64, f64)> =
                members_r.iter().filter(|m| m.2 >= 0.5 * peak_val).collect();
            let wsum: f64 = strong.iter().map(|m| m.2).sum();
            if wsum > 0.0 {
                pan = strong.iter().map(|m| m.0 * m.2).sum::<f64>() / wsum;
                tilt = strong.iter().map(|m| m.1 * m.2).sum::<f64>() / wsum;
            }
            let position_m = depth
                .and_then(|(d, seg)| source_range(d, seg, pan, tilt, beam_deg, cfg))
                .map(|range| {
                    let dv = direction(pan, tilt);
                    [dv[0] * range, dv[1] * range, dv[2] * range]
                });
            leaks.push(Leak {
                pan_deg: pan,
                tilt_deg: tilt,
                position_m,
                peak_ppm_m: peak_val,
            });
        }
        leaks.sort_by(|a, b| b.peak_ppm_m.total_cmp(&a.peak_ppm_m));
        leaks
    }

    /// The leaks found, strongest first.
    pub fn leaks(&self) -> &[Leak] {
        &self.leaks
    }

    /// Largest excess in the image (0 when empty).
    pub fn max_excess(&self) -> f64 {
        self.excess_ppm_m
            .iter()
            .flatten()
            .fold(0.0f64, |a, &b| a.max(b))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_hotspot_one_leak_at_its_peak() {
        let w = Window {
            pan_deg: [-10.0, 10.0],
            tilt_deg: [-5.0, 5.0],
        };
        let mut depth = DepthGrid::for_window(&w, 1.0);
        for r in depth.ranges_m.iter_mut() {
            *r = Some(4.0);
        }
        let cfg = PlannerConfig::default();
        let mut readings = Vec::new();
        let mut t = 0.0;
        for k in 0..=10 {
            let tilt = -5.0 + k as f64;
            for j in 0..=200 {
                let pan = -10.0 + j as f64 * 0.1;
                let d2 = (pan - 3.0).powi(2) + (tilt - 1.0).powi(2);
                let gas = 800.0 * (-d2 / 2.0).exp();
                readings.push(Reading::at(t, pan, tilt, 1.9 * 4.0 + gas));
                t += 0.1;
            }
        }
        let img = GasImage::build(&readings, &w, &cfg, Some(&depth));
        assert_eq!(img.leaks().len(), 1);
        let l = img.leaks()[0];
        assert!(
            (l.pan_deg - 3.0).abs() < 0.3 && (l.tilt_deg - 1.0).abs() < 0.3,
            "{l:?}"
        );
        assert!((l.peak_ppm_m - 800.0).abs() < 20.0);
        let p = l.position_m.unwrap();
        assert!(((p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() - 4.0).abs() < 1e-9);
        // Background only: nothing.
        let quiet: Vec<Reading> = readings
            .iter()
            .map(|r| Reading { ppm_m: 7.6, ..*r })
            .collect();
        assert!(GasImage::build(&quiet, &w, &cfg, None).leaks().is_empty());
    }
}
