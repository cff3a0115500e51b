//! Plotted pictures: a raster on labelled axes with ticks, a title, a colour bar with units,
//! a legend and overlays (lines, dashed lines, numbered markers), drawn with `plotters` into
//! an RGB buffer.
//!
//! Text goes through `ab_glyph` with DejaVu Sans compiled into the binary
//! (`assets/fonts/`, licence beside it), so drawing needs no system font library and gives
//! the same pixels on every machine.
//!
//! [`draw`] returns the picture and its [`Geometry`]: where the raster and the colour bar
//! landed and the value range the bar spans, so callers and tests can find the pixel of an
//! angle or check the bar's ends. Nothing here panics on any input; a degenerate axis or
//! bar range is widened for drawing only.

use std::sync::OnceLock;

use image::{Rgb, RgbImage};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

/// The embedded font (DejaVu Sans 2.37, Bitstream Vera licence: `assets/fonts/`).
const FONT: &[u8] = include_bytes!("../assets/fonts/DejaVuSans.ttf");

/// Family name the embedded font is registered under.
const FAMILY: &str = "sans-serif";

/// Narrowest picture drawn, pixels (the labels need this much).
pub const MIN_WIDTH: u32 = 600;

/// Widest picture drawn, pixels.
pub const MAX_WIDTH: u32 = 4000;

/// Width of the pictures the products are written at: legible at 1 000 px.
pub const DEFAULT_WIDTH: u32 = 1000;

/// Errors drawing a picture.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// The embedded font could not be registered (a corrupt build).
    #[error("the embedded font cannot be loaded")]
    Font,
    /// The raster has no pixels.
    #[error("empty raster")]
    EmptyRaster,
    /// plotters refused a drawing operation.
    #[error("drawing: {0}")]
    Draw(String),
}

fn draw_err<E: std::fmt::Debug>(e: E) -> PlotError {
    PlotError::Draw(format!("{e:?}"))
}

fn font() -> Result<(), PlotError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED
        .get_or_init(|| plotters::style::register_font(FAMILY, FontStyle::Normal, FONT).is_ok());
    ok.then_some(()).ok_or(PlotError::Font)
}

/// One axis of the raster: the values at its outer edges (the left and right edge of the
/// picture for x, bottom and top for y). `start > end` draws the axis reversed (pan grows
/// to the left in the head's pictures).
#[derive(Debug, Clone, PartialEq)]
pub struct Axis {
    /// Axis title with its unit, e.g. "pan (°)".
    pub label: String,
    /// Value at the left (x) or bottom (y) edge of the raster.
    pub start: f64,
    /// Value at the right (x) or top (y) edge of the raster.
    pub end: f64,
}

/// A colour bar: what the raster's colours mean.
#[derive(Debug, Clone, Copy)]
pub struct ColourBar<'a> {
    /// Quantity and unit, e.g. "ppm·m above background".
    pub label: &'a str,
    /// Value of the bar's bottom (colour `map(0.0)`).
    pub min: f64,
    /// Value of the bar's top (colour `map(1.0)`).
    pub max: f64,
    /// Colour of a value at fraction `t` in `0..=1` of the range.
    pub map: fn(f64) -> Rgb<u8>,
}

/// How a legend entry is drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Mark {
    /// A filled square (a raster class).
    Swatch(Rgb<u8>),
    /// A solid line of this width.
    Line(Rgb<u8>, u32),
    /// A dashed line of this width.
    Dashed(Rgb<u8>, u32),
    /// A numbered marker (a leak or candidate).
    Marker(Rgb<u8>),
    /// No mark: a line of explanation.
    Note,
}

/// One legend line.
#[derive(Debug, Clone, PartialEq)]
pub struct LegendEntry {
    /// Its mark.
    pub mark: Mark,
    /// Its text.
    pub label: String,
}

/// Something drawn over the raster, in axis values.
#[derive(Debug, Clone, PartialEq)]
pub enum Overlay {
    /// A polyline.
    Line {
        /// Vertices (x, y) in axis values.
        points: Vec<[f64; 2]>,
        /// Colour.
        colour: Rgb<u8>,
        /// Width, pixels.
        width: u32,
        /// Dashed (slews) rather than solid (scan lines).
        dashed: bool,
    },
    /// Separate straight segments of one style (region outlines).
    Segments {
        /// Segments (from, to) in axis values.
        segments: Vec<[[f64; 2]; 2]>,
        /// Colour.
        colour: Rgb<u8>,
        /// Width, pixels.
        width: u32,
    },
    /// A marker: a cross in a circle with a label on a white box beside it.
    Marker {
        /// Position (x, y) in axis values.
        at: [f64; 2],
        /// Label, e.g. "1: 1481 ppm·m".
        label: String,
        /// Colour of the cross and circle.
        colour: Rgb<u8>,
    },
}

/// A picture to draw.
#[derive(Debug, Clone)]
pub struct Figure<'a> {
    /// First line of the title (what the picture is).
    pub title: String,
    /// Second line (scene, strategy, date, settings); may be empty.
    pub subtitle: String,
    /// Horizontal axis.
    pub x: Axis,
    /// Vertical axis.
    pub y: Axis,
    /// The raster, row 0 at the top, column 0 at the left, stretched over the axes' range.
    pub raster: &'a RgbImage,
    /// The colour bar, if the raster's colours are a scale.
    pub colour_bar: Option<ColourBar<'a>>,
    /// Legend lines, drawn under the colour bar.
    pub legend: Vec<LegendEntry>,
    /// Lines and markers over the raster.
    pub overlays: Vec<Overlay>,
}

/// The colour bar as drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BarGeometry {
    /// Value at the bottom end.
    pub min: f64,
    /// Value at the top end.
    pub max: f64,
    /// Left pixel column of the gradient.
    pub x0: i32,
    /// Right pixel column of the gradient (inclusive).
    pub x1: i32,
    /// Pixel row of `max` (top end, inclusive).
    pub y_max: i32,
    /// Pixel row of `min` (bottom end, inclusive).
    pub y_min: i32,
}

/// Where things landed in a drawn picture.
#[derive(Debug, Clone, PartialEq)]
pub struct Geometry {
    /// Picture width, pixels.
    pub width: u32,
    /// Picture height, pixels.
    pub height: u32,
    /// Pixel column of the x axis' `start` edge and of its `end` edge.
    pub x_px: [f64; 2],
    /// Pixel row of the y axis' `start` edge and of its `end` edge.
    pub y_px: [f64; 2],
    /// The x axis' (start, end) values.
    pub x_range: [f64; 2],
    /// The y axis' (start, end) values.
    pub y_range: [f64; 2],
    /// The colour bar, if one was drawn.
    pub bar: Option<BarGeometry>,
}

impl Geometry {
    /// The pixel (column, row) of an (x, y) in axis values; `None` outside the picture.
    pub fn pixel_of(&self, x: f64, y: f64) -> Option<(u32, u32)> {
        let f = |v: f64, r: [f64; 2], p: [f64; 2]| {
            let d = r[1] - r[0];
            if d == 0.0 || !d.is_finite() {
                return None;
            }
            Some(p[0] + (v - r[0]) / d * (p[1] - p[0]))
        };
        let (px, py) = (
            f(x, self.x_range, self.x_px)?,
            f(y, self.y_range, self.y_px)?,
        );
        (px.is_finite()
            && py.is_finite()
            && px >= 0.0
            && py >= 0.0
            && px < f64::from(self.width)
            && py < f64::from(self.height))
        .then_some((px as u32, py as u32))
    }
}

/// A nicely rounded number for a label: no `-0`, at most 3 decimals, trailing zeros cut.
pub fn tick_label(v: f64) -> String {
    let v = if v.abs() < 1e-9 { 0.0 } else { v };
    let s = if v.abs() >= 100.0 || v.fract().abs() < 1e-9 {
        format!("{v:.0}")
    } else {
        let s = format!("{v:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    };
    if s == "-0" {
        "0".into()
    } else {
        s
    }
}

fn colour(c: Rgb<u8>) -> RGBColor {
    RGBColor(c.0[0], c.0[1], c.0[2])
}

/// A range plotters can draw: finite and not empty.
fn drawable(a: f64, b: f64) -> (f64, f64) {
    let (a, b) = (
        if a.is_finite() { a } else { 0.0 },
        if b.is_finite() { b } else { 1.0 },
    );
    if (b - a).abs() < 1e-12 {
        (a - 0.5, b + 0.5)
    } else {
        (a, b)
    }
}

const SIDE_W: u32 = 250;
const TOP_H: u32 = 64;
const LEFT_W: u32 = 92;
const BOTTOM_H: u32 = 58;
const PAD: u32 = 14;

/// Draws a figure `width` pixels wide (clamped to `MIN_WIDTH..=MAX_WIDTH`); the height
/// follows the axes' aspect, one degree (or unit) as long on both axes.
pub fn draw(fig: &Figure, width: u32) -> Result<(RgbImage, Geometry), PlotError> {
    font()?;
    let (rw, rh) = fig.raster.dimensions();
    if rw == 0 || rh == 0 {
        return Err(PlotError::EmptyRaster);
    }
    let width = width.clamp(MIN_WIDTH, MAX_WIDTH);
    let (xs, xe) = drawable(fig.x.start, fig.x.end);
    let (ys, ye) = drawable(fig.y.start, fig.y.end);
    let plot_w = f64::from(width - SIDE_W - LEFT_W - PAD);
    let aspect = ((ye - ys) / (xe - xs)).abs();
    let plot_h = (plot_w * aspect).clamp(280.0, 1.6 * plot_w) as u32;
    let bar_h = if fig.colour_bar.is_some() {
        bar_height(plot_h) + 24 + 16 + 52
    } else {
        0
    };
    let side_h = TOP_H + PAD + bar_h + 24 * fig.legend.len().min(200) as u32 + PAD;
    let height = (TOP_H + PAD + plot_h + BOTTOM_H).max(side_h);
    let mut buf = vec![255u8; width as usize * height as usize * 3];
    let mut geometry = {
        let root = BitMapBackend::with_buffer(&mut buf, (width, height)).into_drawing_area();
        layout(&root, fig, (xs, xe), (ys, ye), plot_h)?
    };
    blit(&mut buf, width, &geometry, fig.raster);
    {
        let root = BitMapBackend::with_buffer(&mut buf, (width, height)).into_drawing_area();
        let bar = decorate(&root, fig, (xs, xe), (ys, ye), plot_h, &geometry)?;
        root.present().map_err(draw_err)?;
        geometry.bar = bar;
    }
    let img = RgbImage::from_raw(width, height, buf).ok_or(PlotError::EmptyRaster)?;
    Ok((img, geometry))
}

type Chart<'a, 'b> = ChartContext<
    'a,
    BitMapBackend<'b>,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

/// The main chart. Reversed axes are drawn as negated values with negated labels, because
/// plotters' tick generation expects ascending ranges.
fn chart<'a, 'b>(
    root: &'a DrawingArea<BitMapBackend<'b>, Shift>,
    x: (f64, f64),
    y: (f64, f64),
    plot_h: u32,
) -> Result<Chart<'a, 'b>, PlotError> {
    let (w, _) = root.dim_in_pixel();
    let main = root.margin(TOP_H, 0, 0, 0).split_horizontally(w - SIDE_W).0;
    let main = main
        .clone()
        .shrink((0, 0), (w - SIDE_W, PAD + plot_h + BOTTOM_H));
    let sx = if x.0 > x.1 { -1.0 } else { 1.0 };
    let sy = if y.0 > y.1 { -1.0 } else { 1.0 };
    ChartBuilder::on(&main)
        .margin_top(PAD)
        .margin_left(PAD)
        .margin_right(PAD)
        .set_label_area_size(LabelAreaPosition::Left, LEFT_W - PAD)
        .set_label_area_size(LabelAreaPosition::Bottom, BOTTOM_H)
        .build_cartesian_2d(sx * x.0..sx * x.1, sy * y.0..sy * y.1)
        .map_err(draw_err)
}

fn signs(x: (f64, f64), y: (f64, f64)) -> (f64, f64) {
    (
        if x.0 > x.1 { -1.0 } else { 1.0 },
        if y.0 > y.1 { -1.0 } else { 1.0 },
    )
}

/// First pass: where the raster goes.
fn layout(
    root: &DrawingArea<BitMapBackend<'_>, Shift>,
    fig: &Figure,
    x: (f64, f64),
    y: (f64, f64),
    plot_h: u32,
) -> Result<Geometry, PlotError> {
    let c = chart(root, x, y, plot_h)?;
    let (sx, sy) = signs(x, y);
    let a = c.backend_coord(&(sx * x.0, sy * y.0));
    let b = c.backend_coord(&(sx * x.1, sy * y.1));
    let (w, h) = root.dim_in_pixel();
    let _ = fig;
    Ok(Geometry {
        width: w,
        height: h,
        x_px: [f64::from(a.0), f64::from(b.0)],
        y_px: [f64::from(a.1), f64::from(b.1)],
        x_range: [x.0, x.1],
        y_range: [y.0, y.1],
        bar: None,
    })
}

/// Copies the raster (nearest neighbour) into the plot area.
fn blit(buf: &mut [u8], width: u32, g: &Geometry, raster: &RgbImage) {
    let (rw, rh) = raster.dimensions();
    let (x0, x1) = (g.x_px[0].min(g.x_px[1]), g.x_px[0].max(g.x_px[1]));
    let (y0, y1) = (g.y_px[0].min(g.y_px[1]), g.y_px[0].max(g.y_px[1]));
    let (pw, ph) = ((x1 - x0).max(1.0), (y1 - y0).max(1.0));
    for py in (y0 as u32)..(y1 as u32) {
        let ry = (((f64::from(py) + 0.5 - y0) / ph * f64::from(rh)) as u32).min(rh - 1);
        for px in (x0 as u32)..(x1 as u32) {
            let rx = (((f64::from(px) + 0.5 - x0) / pw * f64::from(rw)) as u32).min(rw - 1);
            let i = (py as usize * width as usize + px as usize) * 3;
            if let Some(dst) = buf.get_mut(i..i + 3) {
                dst.copy_from_slice(&raster.get_pixel(rx, ry).0);
            }
        }
    }
}

const DARK_GREY: RGBColor = RGBColor(60, 60, 60);

fn text_style(size: f64, c: &'static RGBColor) -> TextStyle<'static> {
    TextStyle::from((FAMILY, size).into_font()).color(c)
}

/// The part of segment `a`-`b` inside the rectangle `r` = (x0, y0, x1, y1) (Liang-Barsky),
/// so plan lines that run past the map (ramps, slews to the start) stop at its edge.
fn clip(a: (i32, i32), b: (i32, i32), r: (f64, f64, f64, f64)) -> Option<[(i32, i32); 2]> {
    let (ax, ay) = (f64::from(a.0), f64::from(a.1));
    let (dx, dy) = (f64::from(b.0) - ax, f64::from(b.1) - ay);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (p, q) in [
        (-dx, ax - r.0),
        (dx, r.2 - ax),
        (-dy, ay - r.1),
        (dy, r.3 - ay),
    ] {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let t = q / p;
            if p < 0.0 {
                t0 = t0.max(t);
            } else {
                t1 = t1.min(t);
            }
        }
    }
    (t0 <= t1).then(|| {
        let at = |t: f64| ((ax + dx * t).round() as i32, (ay + dy * t).round() as i32);
        [at(t0), at(t1)]
    })
}

/// Dashes of `on` pixels every `on + off` pixels along a pixel-space segment.
fn dashes(a: (i32, i32), b: (i32, i32), on: f64, off: f64) -> Vec<[(i32, i32); 2]> {
    let (dx, dy) = (f64::from(b.0 - a.0), f64::from(b.1 - a.1));
    let len = dx.hypot(dy);
    if len < 1.0 {
        return vec![[a, b]];
    }
    let mut out = Vec::new();
    let mut s = 0.0;
    while s < len && out.len() < 100_000 {
        let e = (s + on).min(len);
        let p = |t: f64| {
            (
                a.0 + (dx * t / len).round() as i32,
                a.1 + (dy * t / len).round() as i32,
            )
        };
        out.push([p(s), p(e)]);
        s += on + off;
    }
    out
}

/// Second pass: axes, overlays, title, colour bar and legend.
fn decorate(
    root: &DrawingArea<BitMapBackend<'_>, Shift>,
    fig: &Figure,
    x: (f64, f64),
    y: (f64, f64),
    plot_h: u32,
    g: &Geometry,
) -> Result<Option<BarGeometry>, PlotError> {
    let mut c = chart(root, x, y, plot_h)?;
    let (sx, sy) = signs(x, y);
    let fx = move |v: &f64| tick_label(sx * v);
    let fy = move |v: &f64| tick_label(sy * v);
    c.configure_mesh()
        .disable_mesh()
        .x_desc(fig.x.label.as_str())
        .y_desc(fig.y.label.as_str())
        .x_labels(10)
        .y_labels(10)
        .x_label_formatter(&fx)
        .y_label_formatter(&fy)
        .label_style(text_style(15.0, &BLACK))
        .axis_desc_style(text_style(16.0, &BLACK))
        .draw()
        .map_err(draw_err)?;
    let px = |p: [f64; 2]| c.backend_coord(&(sx * p[0], sy * p[1]));
    let rect = (
        g.x_px[0].min(g.x_px[1]),
        g.y_px[0].min(g.y_px[1]),
        g.x_px[0].max(g.x_px[1]),
        g.y_px[0].max(g.y_px[1]),
    );
    // Drawn on the root in pixels so nothing is clipped at the plot's edge by accident and
    // dashes keep their pixel length.
    for o in &fig.overlays {
        match o {
            Overlay::Line {
                points,
                colour: col,
                width,
                dashed,
            } => {
                let style = colour(*col).stroke_width(*width);
                let pts: Vec<(i32, i32)> = points.iter().map(|&p| px(p)).collect();
                for w in pts.windows(2) {
                    let Some([a, b]) = clip(w[0], w[1], rect) else {
                        continue;
                    };
                    let pieces = if *dashed {
                        dashes(a, b, 7.0, 5.0)
                    } else {
                        vec![[a, b]]
                    };
                    for d in pieces {
                        root.draw(&PathElement::new(d.to_vec(), style))
                            .map_err(draw_err)?;
                    }
                }
            }
            Overlay::Segments {
                segments,
                colour: col,
                width,
            } => {
                let style = colour(*col).stroke_width(*width);
                for s in segments {
                    if let Some(d) = clip(px(s[0]), px(s[1]), rect) {
                        root.draw(&PathElement::new(d.to_vec(), style))
                            .map_err(draw_err)?;
                    }
                }
            }
            Overlay::Marker { .. } => {}
        }
    }
    // Markers last, so no line crosses a label.
    for o in &fig.overlays {
        if let Overlay::Marker {
            at,
            label,
            colour: col,
        } = o
        {
            let (mx, my) = px(*at);
            marker(root, (mx, my), colour(*col))?;
            let style = text_style(15.0, &BLACK);
            let (tw, th) = root.estimate_text_size(label, &style).map_err(draw_err)?;
            let (tw, th) = (tw as i32, th as i32);
            let (lx, ly) = (mx + 14, my - 14 - th);
            root.draw(&Rectangle::new(
                [(lx - 3, ly - 2), (lx + tw + 3, ly + th + 2)],
                WHITE.mix(0.85).filled(),
            ))
            .map_err(draw_err)?;
            root.draw(&Text::new(label.clone(), (lx, ly), style))
                .map_err(draw_err)?;
        }
    }
    // Title.
    root.draw(&Text::new(
        fig.title.clone(),
        (PAD as i32, 8),
        text_style(22.0, &BLACK),
    ))
    .map_err(draw_err)?;
    root.draw(&Text::new(
        fig.subtitle.clone(),
        (PAD as i32, 38),
        text_style(15.0, &DARK_GREY),
    ))
    .map_err(draw_err)?;
    let side_x = (g.width - SIDE_W) as i32 + 10;
    let mut cursor = (TOP_H + PAD) as i32;
    let mut drawn = None;
    if let Some(bar) = &fig.colour_bar {
        let bg = colour_bar(root, bar, side_x, cursor, plot_h)?;
        cursor = bg.y_min + 52;
        drawn = Some(bg);
    }
    legend(root, &fig.legend, side_x, cursor)?;
    Ok(drawn)
}

fn marker(
    root: &DrawingArea<BitMapBackend<'_>, Shift>,
    (x, y): (i32, i32),
    c: RGBColor,
) -> Result<(), PlotError> {
    // A black halo under the marker keeps it visible on bright and dark cells alike.
    for (col, w) in [(BLACK, 5), (c, 2)] {
        let s = col.stroke_width(w);
        root.draw(&Circle::new((x, y), 9, s)).map_err(draw_err)?;
        root.draw(&PathElement::new(vec![(x - 13, y), (x + 13, y)], s))
            .map_err(draw_err)?;
        root.draw(&PathElement::new(vec![(x, y - 13), (x, y + 13)], s))
            .map_err(draw_err)?;
    }
    Ok(())
}

/// Length of the colour bar's gradient, pixels.
fn bar_height(plot_h: u32) -> u32 {
    plot_h.clamp(160, 380)
}

/// The colour bar in the side panel: its label above, the gradient, ticks on its right.
fn colour_bar(
    root: &DrawingArea<BitMapBackend<'_>, Shift>,
    bar: &ColourBar,
    x: i32,
    top: i32,
    plot_h: u32,
) -> Result<BarGeometry, PlotError> {
    root.draw(&Text::new(
        bar.label.to_string(),
        (x, top),
        text_style(15.0, &BLACK),
    ))
    .map_err(draw_err)?;
    let (lo, hi) = drawable(bar.min, bar.max);
    let (lo_d, hi_d) = if bar.min.is_finite() && bar.max.is_finite() && bar.max > bar.min {
        (bar.min, bar.max)
    } else {
        (lo, hi)
    };
    let h = bar_height(plot_h) as i32;
    let area = root.clone().shrink((x, top + 24), (90u32, h as u32 + 16));
    let mut c = ChartBuilder::on(&area)
        .margin_top(6)
        .margin_bottom(8)
        .set_label_area_size(LabelAreaPosition::Right, 64)
        .build_cartesian_2d(0.0..1.0, lo..hi)
        .map_err(draw_err)?;
    let ticks = |v: &f64| tick_label(*v);
    c.configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .y_labels(6)
        .y_label_formatter(&ticks)
        .label_style(text_style(14.0, &BLACK))
        .draw()
        .map_err(draw_err)?;
    let (x0, y_max) = c.backend_coord(&(0.0, hi_d));
    let (x1, y_min) = c.backend_coord(&(1.0, lo_d));
    let (x1, x0) = (x1 - 2, x0);
    let span = (y_min - y_max).max(1);
    for yy in y_max..=y_min {
        let t = f64::from(y_min - yy) / f64::from(span);
        let c = colour((bar.map)(t));
        for xx in x0..=x1 {
            root.draw_pixel((xx, yy), &c).map_err(draw_err)?;
        }
    }
    // The ends as numbers: the ticks are rounded and rarely fall on them.
    root.draw(&Text::new(
        format!("shown: {} to {}", tick_label(bar.min), tick_label(bar.max)),
        (x, y_min + 18),
        text_style(14.0, &BLACK),
    ))
    .map_err(draw_err)?;
    Ok(BarGeometry {
        min: bar.min,
        max: bar.max,
        x0,
        x1,
        y_max,
        y_min,
    })
}

fn legend(
    root: &DrawingArea<BitMapBackend<'_>, Shift>,
    entries: &[LegendEntry],
    x: i32,
    top: i32,
) -> Result<(), PlotError> {
    let style = text_style(14.0, &BLACK);
    for (i, e) in entries.iter().enumerate() {
        let y = top + 24 * i as i32;
        let mid = y + 8;
        match e.mark {
            Mark::Swatch(c) => {
                root.draw(&Rectangle::new(
                    [(x, y), (x + 22, y + 16)],
                    colour(c).filled(),
                ))
                .map_err(draw_err)?;
                root.draw(&Rectangle::new([(x, y), (x + 22, y + 16)], BLACK))
                    .map_err(draw_err)?;
            }
            Mark::Line(c, w) => root
                .draw(&PathElement::new(
                    vec![(x, mid), (x + 26, mid)],
                    colour(c).stroke_width(w),
                ))
                .map(|_| ())
                .map_err(draw_err)?,
            Mark::Dashed(c, w) => {
                for d in dashes((x, mid), (x + 26, mid), 7.0, 5.0) {
                    root.draw(&PathElement::new(d.to_vec(), colour(c).stroke_width(w)))
                        .map_err(draw_err)?;
                }
            }
            Mark::Marker(c) => {
                let s = colour(c).stroke_width(2);
                root.draw(&Circle::new((x + 11, mid), 7, BLACK.stroke_width(4)))
                    .map_err(draw_err)?;
                root.draw(&Circle::new((x + 11, mid), 7, s))
                    .map_err(draw_err)?;
            }
            Mark::Note => {}
        }
        let tx = if e.mark == Mark::Note { x } else { x + 34 };
        root.draw(&Text::new(
            e.label.clone(),
            (tx, mid),
            style.pos(Pos::new(HPos::Left, VPos::Center)),
        ))
        .map_err(draw_err)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grey(t: f64) -> Rgb<u8> {
        let v = (t.clamp(0.0, 1.0) * 255.0).round() as u8;
        Rgb([v, v, v])
    }

    #[test]
    fn raster_axes_bar_and_marker_land_where_the_geometry_says() {
        // A 20x10 raster: left half red, right half blue.
        let raster = RgbImage::from_fn(20, 10, |x, _| {
            if x < 10 {
                Rgb([255, 0, 0])
            } else {
                Rgb([0, 0, 255])
            }
        });
        let fig = Figure {
            title: "test".into(),
            subtitle: "sub".into(),
            x: Axis {
                label: "pan (°)".into(),
                start: 10.0,
                end: -10.0,
            },
            y: Axis {
                label: "tilt (°)".into(),
                start: -5.0,
                end: 5.0,
            },
            raster: &raster,
            colour_bar: Some(ColourBar {
                label: "units",
                min: -3.0,
                max: 42.0,
                map: grey,
            }),
            legend: vec![LegendEntry {
                mark: Mark::Swatch(Rgb([1, 2, 3])),
                label: "x".into(),
            }],
            overlays: vec![],
        };
        let (img, g) = draw(&fig, 1000).unwrap();
        assert_eq!((img.width(), img.height()), (g.width, g.height));
        assert_eq!(img.width(), 1000);
        // Pan grows to the left: pan 5 (left half) is red, pan -5 blue.
        let (x, y) = g.pixel_of(5.0, 0.0).unwrap();
        assert_eq!(img.get_pixel(x, y), &Rgb([255, 0, 0]));
        let (x, y) = g.pixel_of(-5.0, 2.0).unwrap();
        assert_eq!(img.get_pixel(x, y), &Rgb([0, 0, 255]));
        let b = g.bar.expect("a bar was asked for");
        assert_eq!((b.min, b.max), (-3.0, 42.0));
        let mid = (b.x0 + b.x1) as u32 / 2;
        assert_eq!(img.get_pixel(mid, b.y_max as u32), &grey(1.0));
        assert_eq!(img.get_pixel(mid, b.y_min as u32), &grey(0.0));
        assert!(b.y_min - b.y_max > 150, "{b:?}");
        assert_eq!(tick_label(-0.0001), "0");
        assert_eq!(tick_label(2.5), "2.5");
        assert_eq!(tick_label(1481.3), "1481");
    }

    #[test]
    fn lines_are_clipped_to_the_plot() {
        let r = (10.0, 10.0, 100.0, 50.0);
        assert_eq!(clip((0, 20), (200, 20), r), Some([(10, 20), (100, 20)]));
        assert_eq!(clip((0, 0), (5, 5), r), None);
        assert_eq!(clip((20, 20), (30, 30), r), Some([(20, 20), (30, 30)]));
        assert_eq!(dashes((0, 0), (24, 0), 7.0, 5.0).len(), 2);
    }

    #[test]
    fn empty_raster_is_an_error() {
        let raster = RgbImage::new(0, 0);
        let fig = Figure {
            title: String::new(),
            subtitle: String::new(),
            x: Axis {
                label: String::new(),
                start: 0.0,
                end: 0.0,
            },
            y: Axis {
                label: String::new(),
                start: 0.0,
                end: 0.0,
            },
            raster: &raster,
            colour_bar: None,
            legend: vec![],
            overlays: vec![],
        };
        assert!(matches!(draw(&fig, 1000), Err(PlotError::EmptyRaster)));
    }
}
