//! Pictures and files a person looks at: risk map PNG with regions and scan path, gas image
//! PNG (viridis, scale bar in ppm·m, leaks marked), labelled PLY, plan/report JSON.
//!
//! Images are drawn with tilt up (row 0 of the picture = highest tilt) and pan increasing to
//! the left, as seen from behind the head (pan is positive to the left).

use std::path::Path;

use image::{Rgb, RgbImage};

pub use super::ply::write_labelled_ply;
use super::{GasImage, Risk, RiskPlan, Segment};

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
}

/// 5x7 bitmap digits 0-9, then '.', '-', each row 5 bits (MSB left).
const FONT: [[u8; 7]; 12] = [
    [0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E],
    [0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E],
    [0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F],
    [0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E],
    [0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02],
    [0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E],
    [0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E],
    [0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
    [0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E],
    [0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C],
    [0x00, 0x00, 0x00, 0x00, 0x00, 0x0C, 0x0C],
    [0x00, 0x00, 0x00, 0x1F, 0x00, 0x00, 0x00],
];

fn put(img: &mut RgbImage, x: i64, y: i64, c: Rgb<u8>) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, c);
    }
}

fn rect(img: &mut RgbImage, x0: i64, y0: i64, x1: i64, y1: i64, c: Rgb<u8>) {
    for y in y0..=y1 {
        for x in x0..=x1 {
            put(img, x, y, c);
        }
    }
}

fn line(img: &mut RgbImage, a: (f64, f64), b: (f64, f64), c: Rgb<u8>, width: i64) {
    let n = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).clamp(1, 100_000);
    for k in 0..=n {
        let t = k as f64 / n as f64;
        let (x, y) = (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t);
        let (x, y) = (x.round() as i64, y.round() as i64);
        for d in 0..width {
            put(img, x + d - width / 2, y, c);
            put(img, x, y + d - width / 2, c);
        }
    }
}

fn text(img: &mut RgbImage, x: i64, y: i64, s: &str, c: Rgb<u8>, scale: i64) {
    let mut cx = x;
    for ch in s.chars() {
        let g = match ch {
            '0'..='9' => Some(FONT[ch as usize - '0' as usize]),
            '.' => Some(FONT[10]),
            '-' => Some(FONT[11]),
            _ => None,
        };
        if let Some(g) = g {
            for (row, bits) in g.iter().enumerate() {
                for col in 0..5 {
                    if bits & (0x10 >> col) != 0 {
                        rect(
                            img,
                            cx + col * scale,
                            y + row as i64 * scale,
                            cx + col * scale + scale - 1,
                            y + row as i64 * scale + scale - 1,
                            c,
                        );
                    }
                }
            }
        }
        cx += 6 * scale;
    }
}

fn risk_colour(r: Risk) -> Rgb<u8> {
    match r {
        Risk::Out => Rgb([90, 90, 90]),
        Risk::Low => Rgb([80, 170, 90]),
        Risk::Medium => Rgb([240, 190, 60]),
        Risk::High => Rgb([215, 50, 40]),
    }
}

/// Maps grid (col, row) of a `cols x rows` grid to picture coordinates with `px` pixels per
/// cell: pan increases to the left, tilt up.
struct View {
    cols: usize,
    rows: usize,
    px: f64,
    pan0: f64,
    tilt0: f64,
    step: f64,
}

impl View {
    fn cell_origin(&self, col: usize, row: usize) -> (i64, i64) {
        (
            ((self.cols - 1 - col) as f64 * self.px) as i64,
            ((self.rows - 1 - row) as f64 * self.px) as i64,
        )
    }

    fn angle_to_px(&self, p: [f64; 2]) -> (f64, f64) {
        let c = (p[0] - self.pan0) / self.step;
        let r = (p[1] - self.tilt0) / self.step;
        (
            ((self.cols as f64 - 1.0 - c) + 0.5) * self.px,
            ((self.rows as f64 - 1.0 - r) + 0.5) * self.px,
        )
    }
}

/// Risk map PNG: a colour per level, region outlines, sweeps (black) and slews (blue).
pub fn write_risk_map_png(path: &Path, rp: &RiskPlan) -> Result<(), RenderError> {
    let m = &rp.risk_map;
    let (cols, rows) = (m.cols.max(1), m.rows.max(1));
    let px = (1200.0 / cols.max(rows) as f64).clamp(1.0, 16.0).floor();
    let view = View {
        cols,
        rows,
        px,
        pan0: m.pan0_deg,
        tilt0: m.tilt0_deg,
        step: m.step_deg,
    };
    let (w, h) = ((cols as f64 * px) as u32, (rows as f64 * px) as u32);
    let mut img = RgbImage::from_pixel(w.max(1), h.max(1), Rgb([0, 0, 0]));
    let p = px as i64;
    for row in 0..m.rows {
        for col in 0..m.cols {
            let c = row * m.cols + col;
            let (x, y) = view.cell_origin(col, row);
            rect(
                &mut img,
                x,
                y,
                x + p - 1,
                y + p - 1,
                risk_colour(m.cells[c]),
            );
            // Outline where the region changes.
            let me = m.region_of[c];
            let dark = Rgb([30, 30, 30]);
            if col + 1 < m.cols && m.region_of[c + 1] != me {
                rect(&mut img, x, y, x, y + p - 1, dark);
            }
            if col > 0 && m.region_of[c - 1] != me {
                rect(&mut img, x + p - 1, y, x + p - 1, y + p - 1, dark);
            }
            if row + 1 < m.rows && m.region_of[c + m.cols] != me {
                rect(&mut img, x, y, x + p - 1, y, dark);
            }
            if row > 0 && m.region_of[c - m.cols] != me {
                rect(&mut img, x, y + p - 1, x + p - 1, y + p - 1, dark);
            }
        }
    }
    let mut pos = rp.plan.start;
    for s in &rp.plan.segments {
        match *s {
            Segment::Slew { to } => {
                line(
                    &mut img,
                    view.angle_to_px(pos),
                    view.angle_to_px(to),
                    Rgb([60, 90, 230]),
                    1,
                );
                pos = to;
            }
            Segment::Sweep { from, to, .. } => {
                line(
                    &mut img,
                    view.angle_to_px(from),
                    view.angle_to_px(to),
                    Rgb([0, 0, 0]),
                    2,
                );
                pos = to;
            }
        }
    }
    img.save(path)?;
    Ok(())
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

fn nice_step(max: f64) -> f64 {
    let raw = (max / 5.0).max(1e-9);
    let mag = 10f64.powf(raw.log10().floor());
    for m in [1.0, 2.0, 5.0, 10.0] {
        if raw <= m * mag {
            return m * mag;
        }
    }
    10.0 * mag
}

/// Gas image PNG: excess column in viridis (grey = not observed), a scale bar in ppm·m with
/// ticks and labels underneath, leaks marked with white crosses.
pub fn write_gas_image_png(path: &Path, g: &GasImage) -> Result<(), RenderError> {
    let (cols, rows) = (g.cols.max(1), g.rows.max(1));
    let px = (1000.0 / cols.max(rows) as f64).clamp(1.0, 8.0).floor();
    let view = View {
        cols,
        rows,
        px,
        pan0: g.pan0_deg,
        tilt0: g.tilt0_deg,
        step: g.step_deg,
    };
    let (w, h) = ((cols as f64 * px) as u32, (rows as f64 * px) as u32);
    let bar_h = 50;
    let width = w.max(240);
    let mut img = RgbImage::from_pixel(width, h + bar_h, Rgb([255, 255, 255]));
    let vmax = g.max_excess().max(g.threshold_ppm_m).max(1.0);
    let p = px as i64;
    for row in 0..g.rows {
        for col in 0..g.cols {
            let (x, y) = view.cell_origin(col, row);
            let c = match g.excess_ppm_m[row * g.cols + col] {
                Some(e) => viridis(e / vmax),
                None => Rgb([60, 60, 60]),
            };
            rect(&mut img, x, y, x + p - 1, y + p - 1, c);
        }
    }
    for l in g.leaks() {
        let (x, y) = view.angle_to_px([l.pan_deg, l.tilt_deg]);
        let r = (3.0 * px).max(6.0);
        line(&mut img, (x - r, y), (x + r, y), Rgb([255, 255, 255]), 2);
        line(&mut img, (x, y - r), (x, y + r), Rgb([255, 255, 255]), 2);
    }
    // Scale bar.
    let (bx0, bx1) = (10i64, width as i64 - 30);
    let by = h as i64 + 8;
    for x in bx0..=bx1 {
        let t = (x - bx0) as f64 / (bx1 - bx0).max(1) as f64;
        rect(&mut img, x, by, x, by + 12, viridis(t));
    }
    let step = nice_step(vmax);
    let mut v = 0.0;
    let black = Rgb([0, 0, 0]);
    while v <= vmax + 1e-9 {
        let x = bx0 + ((v / vmax) * (bx1 - bx0) as f64).round() as i64;
        rect(&mut img, x, by + 12, x, by + 18, black);
        let label = if step >= 1.0 {
            format!("{v:.0}")
        } else {
            format!("{v:.2}")
        };
        text(&mut img, x - 6, by + 22, &label, black, 2);
        v += step;
    }
    img.save(path)?;
    Ok(())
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
        assert_eq!(nice_step(1000.0), 200.0);
        assert_eq!(nice_step(48.0), 10.0);
    }
}
