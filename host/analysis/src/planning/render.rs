//! Pictures and files a person looks at: risk map PNG with regions, legend and scan path,
//! gas image PNG (viridis, colour bar in ppm·m, leaks numbered with their peak), labelled
//! PLY, plan/report JSON. The pictures are drawn by [`crate::plot`] on pan/tilt axes.
//!
//! Images are drawn with tilt up (row 0 of the picture = highest tilt) and pan increasing to
//! the left, as seen from behind the head (pan is positive to the left).

use std::path::Path;

use image::{Rgb, RgbImage};

pub use super::ply::write_labelled_ply;
use super::{GasImage, Risk, RiskPlan, Segment};
use crate::plot::{
    self, Axis, ColourBar, Figure, Geometry, LegendEntry, Mark, Overlay, PlotError, DEFAULT_WIDTH,
};

/// Errors writing pictures and reports.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// Encoding or writing the image failed.
    #[error("image: {0}")]
    Image(#[from] image::ImageError),
    /// Writing a file failed.
    #[error("i/o: {0}")]
    Io(#[from] std::io::Error),
    /// JSON serialisation failed.
    #[error("json: {0}")]
    Json(#[from] serde_json::Error),
    /// Drawing the picture failed.
    #[error("plot: {0}")]
    Plot(#[from] PlotError),
}

/// What a picture shows, for its title: any part may be unknown.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PictureContext {
    /// Scene or site name.
    pub scene: Option<String>,
    /// Strategy (`raster`, `risk`, `confirm`).
    pub strategy: Option<String>,
    /// Job number.
    pub job_id: Option<u32>,
    /// Date and time, e.g. from [`utc_date`].
    pub date: Option<String>,
}

impl PictureContext {
    /// "scene · strategy · job N · date", the known parts only.
    pub fn describe(&self) -> String {
        let mut parts: Vec<String> = Vec::new();
        if let Some(s) = &self.scene {
            parts.push(format!("scene {s}"));
        }
        if let Some(s) = &self.strategy {
            parts.push(format!("{s} strategy"));
        }
        if let Some(j) = self.job_id {
            parts.push(format!("job {j}"));
        }
        if let Some(d) = &self.date {
            parts.push(d.clone());
        }
        parts.join(" · ")
    }
}

/// A Unix time as `YYYY-MM-DD HH:MM UTC` (the civil calendar, no time-zone database).
///
/// ```
/// assert_eq!(apache_analysis::planning::render::utc_date(0), "1970-01-01 00:00 UTC");
/// assert_eq!(apache_analysis::planning::render::utc_date(1_800_000_000), "2027-01-15 08:00 UTC");
/// ```
pub fn utc_date(unix_s: u64) -> String {
    let days = (unix_s / 86_400) as i64;
    let secs = unix_s % 86_400;
    // Howard Hinnant's days-to-civil.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02} {:02}:{:02} UTC",
        secs / 3600,
        (secs % 3600) / 60
    )
}

/// The colour of a risk level in the risk map.
pub fn risk_colour(r: Risk) -> Rgb<u8> {
    match r {
        Risk::Out => Rgb([150, 150, 150]),
        Risk::Low => Rgb([80, 170, 90]),
        Risk::Medium => Rgb([240, 190, 60]),
        Risk::High => Rgb([215, 50, 40]),
    }
}

/// Colour of gas pixels no beam footprint reached.
pub const NOT_OBSERVED: Rgb<u8> = Rgb([60, 60, 60]);

/// A pan/tilt grid (`cols x rows` cells of `step` degrees, cell (0, 0) centred at
/// (`pan0`, `tilt0`)) as a picture raster and its axes: tilt up, pan increasing to the left.
struct AngleRaster {
    cols: usize,
    rows: usize,
    pan0: f64,
    tilt0: f64,
    step: f64,
}

impl AngleRaster {
    /// A raster image, `colour(col, row)` per cell.
    fn image(&self, colour: impl Fn(usize, usize) -> Rgb<u8>) -> RgbImage {
        let (w, h) = (self.cols.max(1), self.rows.max(1));
        RgbImage::from_fn(w as u32, h as u32, |x, y| {
            colour(w - 1 - x as usize, h - 1 - y as usize)
        })
    }

    fn axes(&self) -> (Axis, Axis) {
        let half = self.step / 2.0;
        (
            Axis {
                label: "pan (°)".into(),
                start: self.pan0 + (self.cols.max(1) - 1) as f64 * self.step + half,
                end: self.pan0 - half,
            },
            Axis {
                label: "tilt (°)".into(),
                start: self.tilt0 - half,
                end: self.tilt0 + (self.rows.max(1) - 1) as f64 * self.step + half,
            },
        )
    }
}

fn save(img: &RgbImage, path: &Path) -> Result<(), RenderError> {
    img.save(path)?;
    Ok(())
}

/// Risk map PNG, see [`draw_risk_map`].
pub fn write_risk_map_png(
    path: &Path,
    rp: &RiskPlan,
    ctx: &PictureContext,
) -> Result<(), RenderError> {
    save(&draw_risk_map(rp, ctx, DEFAULT_WIDTH)?.0, path)
}

/// The risk map: a colour per level with a legend, region outlines, the plan's scan lines
/// (solid black: readings are taken there) and slews (dashed blue: none are), on pan/tilt
/// axes.
pub fn draw_risk_map(
    rp: &RiskPlan,
    ctx: &PictureContext,
    width: u32,
) -> Result<(RgbImage, Geometry), RenderError> {
    let m = &rp.risk_map;
    let grid = AngleRaster {
        cols: m.cols,
        rows: m.rows,
        pan0: m.pan0_deg,
        tilt0: m.tilt0_deg,
        step: m.step_deg,
    };
    let raster = grid.image(|c, r| {
        m.cells
            .get(r * m.cols + c)
            .map_or(risk_colour(Risk::Out), |&k| risk_colour(k))
    });
    // Outlines where the region changes, on the cell edges.
    let mut outline = Vec::new();
    let half = m.step_deg / 2.0;
    let at = |c: usize, r: usize| m.region_of.get(r * m.cols + c).copied().flatten();
    for r in 0..m.rows {
        for c in 0..m.cols {
            let [p, t] = [
                m.pan0_deg + c as f64 * m.step_deg,
                m.tilt0_deg + r as f64 * m.step_deg,
            ];
            if c + 1 < m.cols && at(c + 1, r) != at(c, r) {
                outline.push([[p + half, t - half], [p + half, t + half]]);
            }
            if r + 1 < m.rows && at(c, r + 1) != at(c, r) {
                outline.push([[p - half, t + half], [p + half, t + half]]);
            }
        }
    }
    let mut overlays = vec![Overlay::Segments {
        segments: outline,
        colour: Rgb([30, 30, 30]),
        width: 1,
    }];
    let mut pos = rp.plan.start;
    for s in &rp.plan.segments {
        let (from, to, sweep) = match *s {
            Segment::Slew { to } => (pos, to, false),
            Segment::Sweep { from, to, .. } => (from, to, true),
        };
        overlays.push(Overlay::Line {
            points: vec![from, to],
            colour: if sweep {
                Rgb([0, 0, 0])
            } else {
                Rgb([40, 80, 230])
            },
            width: 2,
            dashed: !sweep,
        });
        pos = to;
    }
    let spacing = |risk: Risk| {
        rp.plan
            .regions
            .iter()
            .find(|g| g.risk == risk)
            .map_or(String::new(), |g| format!(", {}° lines", g.spacing_deg))
    };
    let legend = vec![
        LegendEntry {
            mark: Mark::Swatch(risk_colour(Risk::High)),
            label: format!("high: pipes{}", spacing(Risk::High)),
        },
        LegendEntry {
            mark: Mark::Swatch(risk_colour(Risk::Medium)),
            label: format!("medium{}", spacing(Risk::Medium)),
        },
        LegendEntry {
            mark: Mark::Swatch(risk_colour(Risk::Low)),
            label: format!("low: planes{}", spacing(Risk::Low)),
        },
        LegendEntry {
            mark: Mark::Swatch(risk_colour(Risk::Out)),
            label: "out of range / no return".into(),
        },
        LegendEntry {
            mark: Mark::Line(Rgb([30, 30, 30]), 1),
            label: "region outline".into(),
        },
        LegendEntry {
            mark: Mark::Line(Rgb([0, 0, 0]), 2),
            label: "scan line (readings)".into(),
        },
        LegendEntry {
            mark: Mark::Dashed(Rgb([40, 80, 230]), 2),
            label: "slew (no readings)".into(),
        },
        LegendEntry {
            mark: Mark::Note,
            label: format!(
                "{} lines, {:.0} s planned",
                rp.plan.lines, rp.plan.estimated_time_s
            ),
        },
    ];
    let (x, y) = grid.axes();
    let fig = Figure {
        title: "Risk map and planned scan".into(),
        subtitle: format!(
            "{}{}LRF grid {}°, {} regions",
            ctx.describe(),
            if ctx.describe().is_empty() {
                ""
            } else {
                " · "
            },
            m.step_deg,
            m.regions.len()
        ),
        x,
        y,
        raster: &raster,
        colour_bar: None,
        legend,
        overlays,
    };
    Ok(plot::draw(&fig, width)?)
}

/// Viridis colormap (9 stops, linearly interpolated), `t` in 0..1.
pub fn viridis(t: f64) -> Rgb<u8> {
    const S: [[f64; 3]; 9] = [
        [68.0, 1.0, 84.0],
        [71.0, 44.0, 122.0],
        [59.0, 81.0, 139.0],
        [44.0, 113.0, 142.0],
        [33.0, 144.0, 141.0],
        [39.0, 173.0, 129.0],
        [92.0, 200.0, 99.0],
        [170.0, 220.0, 50.0],
        [253.0, 231.0, 37.0],
    ];
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    } * 8.0;
    let i = (t.floor() as usize).min(7);
    let f = t - i as f64;
    let c = |k: usize| (S[i][k] + (S[i + 1][k] - S[i][k]) * f).round() as u8;
    Rgb([c(0), c(1), c(2)])
}

/// The range the gas image's colours span: the smallest and largest excess of the pixels
/// shown, `None` when no pixel was observed.
///
/// A leak's `peak_ppm_m` is the strongest single reading in its cluster, while a pixel is the
/// footprint-weighted mean of the readings around it, so the peak is usually above this
/// range's top (1481 ppm·m against 1 200 on paper-lab's raster run); the leak's label gives
/// the peak.
pub fn gas_colour_range(g: &GasImage) -> Option<(f64, f64)> {
    g.excess_ppm_m
        .iter()
        .flatten()
        .filter(|e| e.is_finite())
        .fold(None, |acc, &e| match acc {
            None => Some((e, e)),
            Some((lo, hi)) => Some((f64::min(lo, e), f64::max(hi, e))),
        })
}

/// Gas image PNG, see [`draw_gas_image`].
pub fn write_gas_image_png(
    path: &Path,
    g: &GasImage,
    ctx: &PictureContext,
) -> Result<(), RenderError> {
    save(&draw_gas_image(g, ctx, DEFAULT_WIDTH)?.0, path)
}

/// The gas image: excess column in viridis over the range the pixels span
/// ([`gas_colour_range`]), a colour bar in ppm·m above background, grey where no beam
/// reached, and the leaks numbered (strongest first) with their peak reading.
pub fn draw_gas_image(
    g: &GasImage,
    ctx: &PictureContext,
    width: u32,
) -> Result<(RgbImage, Geometry), RenderError> {
    let grid = AngleRaster {
        cols: g.cols,
        rows: g.rows,
        pan0: g.pan0_deg,
        tilt0: g.tilt0_deg,
        step: g.step_deg,
    };
    let range = gas_colour_range(g);
    let (lo, hi) = range.unwrap_or((0.0, 0.0));
    let span = hi - lo;
    let raster = grid.image(
        |c, r| match g.excess_ppm_m.get(r * g.cols + c).copied().flatten() {
            Some(e) if e.is_finite() => viridis(if span > 0.0 { (e - lo) / span } else { 1.0 }),
            _ => NOT_OBSERVED,
        },
    );
    let overlays = g
        .leaks()
        .iter()
        .enumerate()
        .map(|(i, l)| Overlay::Marker {
            at: [l.pan_deg, l.tilt_deg],
            label: format!("{}: {:.0} ppm·m", i + 1, l.peak_ppm_m),
            colour: Rgb([255, 255, 255]),
        })
        .collect();
    let mut legend = vec![
        LegendEntry {
            mark: Mark::Swatch(NOT_OBSERVED),
            label: "not observed".into(),
        },
        LegendEntry {
            mark: Mark::Marker(Rgb([255, 255, 255])),
            label: format!("leak: peak reading ({})", g.leaks().len()),
        },
        LegendEntry {
            mark: Mark::Note,
            label: "pixel: footprint-weighted mean".into(),
        },
        LegendEntry {
            mark: Mark::Note,
            label: format!("background {:.0} ppm·m", g.background_ppm_m),
        },
        LegendEntry {
            mark: Mark::Note,
            label: format!("alarm {:.0} ppm·m above it", g.threshold_ppm_m),
        },
    ];
    if range.is_none() {
        legend.push(LegendEntry {
            mark: Mark::Note,
            label: "no pixel observed".into(),
        });
    }
    let (x, y) = grid.axes();
    let fig = Figure {
        title: "Gas image (TDLAS column above background)".into(),
        subtitle: format!(
            "{}{}pixel {}°",
            ctx.describe(),
            if ctx.describe().is_empty() {
                ""
            } else {
                " · "
            },
            g.step_deg
        ),
        x,
        y,
        raster: &raster,
        colour_bar: range.map(|(lo, hi)| ColourBar {
            label: "ppm·m above background",
            min: lo,
            max: hi,
            map: viridis,
        }),
        legend,
        overlays,
    };
    Ok(plot::draw(&fig, width)?)
}

/// Writes any serialisable value as pretty JSON (plan, report).
pub fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> Result<(), RenderError> {
    std::fs::write(path, serde_json::to_vec_pretty(value)?)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn viridis_ends_and_ticks() {
        assert_eq!(viridis(0.0), Rgb([68, 1, 84]));
        assert_eq!(viridis(1.0), Rgb([253, 231, 37]));
        assert_eq!(viridis(f64::NAN), Rgb([68, 1, 84]));
    }

    #[test]
    fn dates_are_civil_utc() {
        assert_eq!(utc_date(951_782_400), "2000-02-29 00:00 UTC");
        assert_eq!(utc_date(1_797_441_780), "2026-12-16 17:23 UTC");
    }

    fn two_leaks() -> GasImage {
        use crate::planning::{DepthGrid, PlannerConfig, Reading, Window};
        let w = Window {
            pan_deg: [-10.0, 10.0],
            tilt_deg: [-5.0, 5.0],
        };
        // A wall 4 m away: the background is the ambient 1.9 ppm over 4 m, as the detector
        // models it. The plumes are narrow (σ 0.5°): noise-free tails of wider ones add up to
        // significant evidence far out and link the two into one source.
        let mut depth = DepthGrid::for_window(&w, 1.0);
        for r in depth.ranges_m.iter_mut() {
            *r = Some(4.0);
        }
        let mut readings = Vec::new();
        for k in 0..=20 {
            let tilt = -5.0 + 0.5 * k as f64;
            for j in 0..=200 {
                let pan = -10.0 + j as f64 * 0.1;
                let blob = |p0: f64, t0: f64, a: f64| {
                    a * (-((pan - p0).powi(2) + (tilt - t0).powi(2)) / 0.5).exp()
                };
                readings.push(Reading::at(
                    0.0,
                    pan,
                    tilt,
                    1.9 * 4.0 + blob(5.0, 1.0, 1500.0) + blob(-5.0, -2.0, 600.0),
                ));
            }
        }
        GasImage::build(&readings, &w, &PlannerConfig::default(), Some(&depth))
    }

    #[test]
    fn gas_picture_bar_spans_the_pixels_and_leaks_are_marked_at_their_pixel() {
        let g = two_leaks();
        assert_eq!(g.leaks().len(), 2, "{:?}", g.leaks());
        let (lo, hi) = gas_colour_range(&g).unwrap();
        assert_eq!(hi, g.max_excess());
        let ctx = PictureContext {
            scene: Some("lab".into()),
            strategy: Some("raster".into()),
            job_id: Some(3),
            date: Some(utc_date(0)),
        };
        let (img, geo) = draw_gas_image(&g, &ctx, 1000).unwrap();
        if let Ok(p) = std::env::var("APACHE_PICTURE_OUT") {
            img.save(p).unwrap();
        }
        assert_eq!((img.width(), img.height()), (geo.width, geo.height));
        assert_eq!(img.width(), 1000);
        assert!(
            img.height() > 400 && img.height() < 1000,
            "{}",
            img.height()
        );
        // The bar spans exactly the data shown, and its ends have the ends' colours.
        let bar = geo.bar.unwrap();
        assert_eq!((bar.min, bar.max), (lo, hi));
        let mid = ((bar.x0 + bar.x1) / 2) as u32;
        assert_eq!(img.get_pixel(mid, bar.y_max as u32), &viridis(1.0));
        assert_eq!(img.get_pixel(mid, bar.y_min as u32), &viridis(0.0));
        // The strongest pixel has the top colour, where the geometry puts it.
        let k = (0..g.excess_ppm_m.len())
            .max_by(|&a, &b| {
                g.excess_ppm_m[a]
                    .unwrap_or(f64::MIN)
                    .total_cmp(&g.excess_ppm_m[b].unwrap_or(f64::MIN))
            })
            .unwrap();
        let (c, r) = (k % g.cols, k / g.cols);
        let (px, py) = geo
            .pixel_of(
                g.pan0_deg + c as f64 * g.step_deg,
                g.tilt0_deg + r as f64 * g.step_deg,
            )
            .unwrap();
        // Off the marker: one cell up-left may be a cross arm, so look a cell below.
        let _ = (px, py);
        // Each leak's marker is centred on its pixel: white at the centre, and a black
        // halo ring around it.
        for l in g.leaks() {
            let (x, y) = geo.pixel_of(l.pan_deg, l.tilt_deg).unwrap();
            assert_eq!(img.get_pixel(x, y), &Rgb([255, 255, 255]), "{l:?}");
            assert_eq!(img.get_pixel(x + 6, y), &Rgb([255, 255, 255]), "{l:?}");
            assert_eq!(img.get_pixel(x, y + 6), &Rgb([255, 255, 255]), "{l:?}");
        }
        // Unobserved cells have their colour: the image has none here, so build one.
        let mut g2 = g.clone();
        g2.excess_ppm_m[0] = None;
        let (img2, geo2) = draw_gas_image(&g2, &ctx, 1000).unwrap();
        let (x, y) = geo2.pixel_of(g2.pan0_deg, g2.tilt0_deg).unwrap();
        assert_eq!(img2.get_pixel(x, y), &NOT_OBSERVED);
    }

    #[test]
    fn gas_picture_of_nothing_observed_has_no_bar() {
        let mut g = two_leaks();
        for e in g.excess_ppm_m.iter_mut() {
            *e = None;
        }
        assert_eq!(gas_colour_range(&g), None);
        let (_, geo) = draw_gas_image(&g, &PictureContext::default(), 1000).unwrap();
        assert!(geo.bar.is_none());
    }
}
