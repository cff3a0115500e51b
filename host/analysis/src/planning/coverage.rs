//! Coverage per region: how far apart the sampled beam footprints are, across the lines (the
//! line spacing) and along a line (velocity / RMLD rate), and so the smallest plume that is
//! guaranteed to be sampled at least once, in degrees and in metres at the region's range.
//!
//! A reading samples the column inside its footprint (a cone of the beam's full angle `b`).
//! With lines `s` apart and samples `a` apart along them, the point farthest from every
//! footprint centre lies `d = ½·√(s² + a²)` from the nearest one, so a plume (taken as a disc
//! of angular diameter `D`) is sure to overlap a footprint only when `D ≥ 2d − b`. Smaller
//! plumes may fall between the samples; the adaptive refinement cannot help with those, since
//! nothing triggers it. The raster at 1° and 10 °/s (1° between samples) leaves only plumes
//! below about 0.4° unsampled; the low-risk level at 4° and 40 °/s leaves up to 4.6°.

use std::path::Path;

use image::{Rgb, RgbImage};
use serde::{Deserialize, Serialize};

use super::detect::Neighbours;
use super::{gas::range_at, DepthGrid, Plan, PlannerConfig, Segment, Window};

/// Coverage of one region of a plan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RegionCoverage {
    /// Index of the region in the plan.
    pub region: usize,
    /// Its risk level (`"high"`, `"medium"`, `"low"`).
    pub risk: String,
    /// Line spacing, degrees.
    pub spacing_deg: f64,
    /// Distance between consecutive readings along a line (velocity / RMLD rate), degrees.
    pub sample_step_deg: f64,
    /// Beam full angle, degrees.
    pub beam_deg: f64,
    /// Largest gap between footprints across the lines, degrees (0 = they touch).
    pub gap_across_deg: f64,
    /// Largest gap between footprints along a line, degrees.
    pub gap_along_deg: f64,
    /// Smallest plume diameter guaranteed to be sampled at least once, degrees.
    pub min_plume_deg: f64,
    /// Median range of the region along its lines, m (`None` without depth).
    pub range_m: Option<f64>,
    /// `min_plume_deg` at `range_m`, m.
    pub min_plume_m: Option<f64>,
}

/// Why the coverage picture could not be written.
#[derive(Debug, thiserror::Error)]
pub enum CoverageError {
    /// Encoding or writing the image failed.
    #[error("coverage image: {0}")]
    Image(#[from] image::ImageError),
    /// Drawing the axes, colour bar or legend failed.
    #[error("coverage picture: {0}")]
    Plot(#[from] crate::plot::PlotError),
}

/// The smallest plume diameter (degrees) a lattice of footprints `spacing` × `step` apart
/// with a beam of full angle `beam` samples at least once.
///
/// ```
/// use apache_analysis::planning::coverage::min_plume_deg;
/// assert!((min_plume_deg(4.0, 4.0, 1.05) - 4.607).abs() < 1e-3);
/// assert_eq!(min_plume_deg(0.5, 0.5, 1.05), 0.0);
/// ```
pub fn min_plume_deg(spacing: f64, step: f64, beam: f64) -> f64 {
    let d = 0.5 * spacing.max(0.0).hypot(step.max(0.0));
    (2.0 * d - beam.max(0.0)).max(0.0)
}

fn beam(cfg: &PlannerConfig) -> f64 {
    if cfg.beam_full_angle_deg.is_finite() && cfg.beam_full_angle_deg > 0.0 {
        cfg.beam_full_angle_deg
    } else {
        1.05
    }
}

/// Reading positions along the plan's sweeps at the RMLD rate, with each sweep's region.
pub fn sample_points(plan: &Plan, cfg: &PlannerConfig) -> Vec<([f64; 2], usize)> {
    let rate = if cfg.rmld_rate_hz.is_finite() && cfg.rmld_rate_hz > 0.0 {
        cfg.rmld_rate_hz
    } else {
        10.0
    };
    let mut out = Vec::new();
    for s in &plan.segments {
        if let Segment::Sweep {
            from,
            to,
            velocity_deg_s,
            region,
            ..
        } = *s
        {
            let len = (to[0] - from[0]).hypot(to[1] - from[1]);
            let step = (velocity_deg_s / rate).max(1e-3);
            let n = ((len / step).floor() as usize).min(100_000);
            for k in 0..=n {
                let f = if len > 0.0 {
                    k as f64 * step / len
                } else {
                    0.0
                };
                out.push((
                    [
                        from[0] + f * (to[0] - from[0]),
                        from[1] + f * (to[1] - from[1]),
                    ],
                    region,
                ));
            }
        }
    }
    out
}

/// Coverage of every region of `plan`; ranges from `depth` where given.
pub fn coverage(
    plan: &Plan,
    depth: Option<&DepthGrid>,
    cfg: &PlannerConfig,
) -> Vec<RegionCoverage> {
    let b = beam(cfg);
    let rate = if cfg.rmld_rate_hz.is_finite() && cfg.rmld_rate_hz > 0.0 {
        cfg.rmld_rate_hz
    } else {
        10.0
    };
    let points = sample_points(plan, cfg);
    plan.regions
        .iter()
        .enumerate()
        .map(|(i, r)| {
            let step = r.velocity_deg_s / rate;
            let ranges: Vec<f64> = depth
                .map(|d| {
                    points
                        .iter()
                        .filter(|p| p.1 == i)
                        .filter_map(|p| range_at(d, p.0[0], p.0[1]))
                        .collect()
                })
                .unwrap_or_default();
            let range_m = median(ranges);
            let min_plume = min_plume_deg(r.spacing_deg, step, b);
            RegionCoverage {
                region: i,
                risk: r.risk.name().to_owned(),
                spacing_deg: r.spacing_deg,
                sample_step_deg: step,
                beam_deg: b,
                gap_across_deg: (r.spacing_deg - b).max(0.0),
                gap_along_deg: (step - b).max(0.0),
                min_plume_deg: min_plume,
                range_m,
                min_plume_m: range_m.map(|x| x * min_plume.to_radians()),
            }
        })
        .collect()
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let m = v.len() / 2;
    v.select_nth_unstable_by(m, f64::total_cmp);
    Some(v[m])
}

/// Pixel size of the coverage picture, degrees.
const PIXEL_DEG: f64 = 0.25;

/// Distance at which the picture's colour ramp saturates, degrees.
const RAMP_DEG: f64 = 3.0;

/// Writes the coverage picture of `plan` over `window`, 1 000 px wide: the map of
/// [`coverage_image`] on pan/tilt axes (pan growing to the left and tilt up, as in the other
/// pictures), with a colour bar of the distance beyond the nearest planned footprint and a
/// legend, so what the plan cannot see stands out.
pub fn write_coverage_png(
    path: &Path,
    plan: &Plan,
    window: &Window,
    cfg: &PlannerConfig,
) -> Result<(), CoverageError> {
    draw_coverage(plan, window, cfg)?.save(path)?;
    Ok(())
}

/// The plotted coverage picture (see [`write_coverage_png`]).
pub fn draw_coverage(
    plan: &Plan,
    window: &Window,
    cfg: &PlannerConfig,
) -> Result<RgbImage, CoverageError> {
    use crate::plot::{self, Axis, ColourBar, Figure, LegendEntry, Mark};
    let b = beam(cfg);
    let w = valid_window(window);
    // Column 0 of the map is the lowest pan; the axes put the highest pan on the left.
    let raster = image::imageops::flip_horizontal(&coverage_image(plan, window, cfg));
    let sweeps = plan
        .segments
        .iter()
        .filter(|s| matches!(s, Segment::Sweep { .. }))
        .count();
    let fig = Figure {
        title: "Coverage of the planned readings".into(),
        subtitle: format!("{sweeps} scan lines · beam {b:.2}° full angle · pixel {PIXEL_DEG}°"),
        x: Axis {
            label: "pan (°)".into(),
            start: w.pan_deg[1],
            end: w.pan_deg[0],
        },
        y: Axis {
            label: "tilt (°)".into(),
            start: w.tilt_deg[0],
            end: w.tilt_deg[1],
        },
        raster: &raster,
        colour_bar: Some(ColourBar {
            label: "gap beyond the nearest footprint (°)",
            min: 0.0,
            max: RAMP_DEG - b / 2.0,
            map: gap_colour,
        }),
        legend: vec![
            LegendEntry {
                mark: Mark::Swatch(Rgb([255, 255, 255])),
                label: "inside a planned footprint".into(),
            },
            LegendEntry {
                mark: Mark::Note,
                label: format!("dark red: ≥ {RAMP_DEG}° from readings"),
            },
        ],
        overlays: Vec::new(),
    };
    Ok(plot::draw(&fig, 1000)?.0)
}

/// `window` if it is valid, else a unit square (the picture of an empty plan).
fn valid_window(window: &Window) -> Window {
    if window.validate().is_ok() {
        *window
    } else {
        Window {
            pan_deg: [0.0, 1.0],
            tilt_deg: [0.0, 1.0],
        }
    }
}

/// The coverage picture (see [`write_coverage_png`]).
pub fn coverage_image(plan: &Plan, window: &Window, cfg: &PlannerConfig) -> RgbImage {
    let b = beam(cfg);
    let w = valid_window(window);
    let mut px = PIXEL_DEG;
    let dims = |s: f64| {
        (
            ((w.pan_deg[1] - w.pan_deg[0]) / s).ceil().max(1.0) as u32,
            ((w.tilt_deg[1] - w.tilt_deg[0]) / s).ceil().max(1.0) as u32,
        )
    };
    while dims(px).0 as u64 * dims(px).1 as u64 > 1_000_000 {
        px *= 2.0;
    }
    let (cols, rows) = dims(px);
    let mut idx = Neighbours::new(RAMP_DEG);
    for (p, _) in sample_points(plan, cfg) {
        idx.push(p);
    }
    let pts: Vec<[f64; 2]> = sample_points(plan, cfg).into_iter().map(|p| p.0).collect();
    let mut img = RgbImage::new(cols, rows);
    for y in 0..rows {
        for x in 0..cols {
            let p = [
                w.pan_deg[0] + (x as f64 + 0.5) * px,
                w.tilt_deg[1] - (y as f64 + 0.5) * px,
            ];
            let d = idx
                .within(p, RAMP_DEG)
                .iter()
                .map(|&i| (pts[i][0] - p[0]).hypot(pts[i][1] - p[1]))
                .fold(f64::INFINITY, f64::min);
            img.put_pixel(x, y, ramp(d, b));
        }
    }
    img
}

/// White inside a footprint; yellow → red → dark red as the distance beyond it grows.
fn ramp(d: f64, beam: f64) -> Rgb<u8> {
    if d <= beam / 2.0 {
        return Rgb([255, 255, 255]);
    }
    gap_colour((d - beam / 2.0) / (RAMP_DEG - beam / 2.0))
}

/// The colour of a gap at fraction `t` (0..=1) of the ramp: yellow to dark red.
fn gap_colour(t: f64) -> Rgb<u8> {
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        1.0
    };
    let lerp = |a: f64, b: f64| (a + (b - a) * t).round() as u8;
    Rgb([lerp(255.0, 110.0), lerp(220.0, 0.0), lerp(60.0, 0.0)])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::planning::{plan_raster, LevelParams, PtuLimits};

    #[test]
    fn the_plotted_picture_puts_the_map_on_axes_1000_px_wide() {
        let w = Window {
            pan_deg: [-10.0, 10.0],
            tilt_deg: [-5.0, 5.0],
        };
        let cfg = PlannerConfig::default();
        let lp = LevelParams {
            spacing_deg: 4.0,
            velocity_deg_s: 40.0,
        };
        let plan = plan_raster(&w, &lp, &PtuLimits::default()).unwrap();
        let raw = coverage_image(&plan, &w, &cfg);
        let img = draw_coverage(&plan, &w, &cfg).unwrap();
        assert_eq!(img.width(), 1000);
        assert!(img.height() > raw.height(), "{}", img.height());
        // Both ends of the ramp appear: sampled (white) and far from every reading.
        let has = |c: Rgb<u8>| img.pixels().any(|p| *p == c);
        assert!(has(Rgb([255, 255, 255])));
        assert!(has(gap_colour(0.5)) || has(gap_colour(1.0)));
    }

    #[test]
    fn raster_coverage_is_what_its_spacing_gives() {
        let w = Window {
            pan_deg: [-10.0, 10.0],
            tilt_deg: [-5.0, 5.0],
        };
        let cfg = PlannerConfig::default();
        let mut uncovered = Vec::new();
        for (s, v) in [(1.0, 10.0), (4.0, 40.0)] {
            let lp = LevelParams {
                spacing_deg: s,
                velocity_deg_s: v,
            };
            let plan = plan_raster(&w, &lp, &PtuLimits::default()).unwrap();
            let mut depth = DepthGrid::for_window(&w, 1.0);
            depth.ranges_m.iter_mut().for_each(|r| *r = Some(5.0));
            let c = coverage(&plan, Some(&depth), &cfg);
            assert_eq!(c.len(), 1);
            let c = &c[0];
            assert!((c.sample_step_deg - v / 10.0).abs() < 1e-9);
            assert!((c.gap_across_deg - (s - 1.05f64).max(0.0)).abs() < 1e-9);
            let want = min_plume_deg(s, v / 10.0, 1.05);
            assert!((c.min_plume_deg - want).abs() < 1e-9);
            assert_eq!(c.range_m, Some(5.0));
            let m = c.min_plume_m.unwrap();
            assert!((m - 5.0 * want.to_radians()).abs() < 1e-9);
            // The picture: coarse lines leave pixels far from every reading.
            let img = coverage_image(&plan, &w, &cfg);
            let far = img.pixels().filter(|p| p.0 != [255, 255, 255]).count();
            uncovered.push(far as f64 / img.pixels().len() as f64);
        }
        // Footprints of 1.05° on a 1° lattice leave the corners (~14 %); on 4° most is open.
        assert!(uncovered[0] < 0.3 && uncovered[1] > 0.8, "{uncovered:?}");
    }
}
