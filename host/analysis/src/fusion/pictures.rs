//! Camera pictures on pan/tilt axes: a camera image (the thermal overlay, the ironbow
//! thermal image) resampled onto the head's pan/tilt grid so it reads like the gas image,
//! with a °C colour bar and the leak candidates marked.

use image::{Rgb, RgbImage};
use nalgebra::Matrix4;

use super::camera::CameraModel;
use super::images::ironbow;
use crate::planning::{angles_of, direction};
use crate::plot::{self, Axis, ColourBar, Figure, Geometry, LegendEntry, Mark, Overlay, PlotError};

/// Colour of the pan/tilt cells the camera does not see.
pub const OUTSIDE_VIEW: Rgb<u8> = Rgb([255, 255, 255]);

/// A camera image to draw on pan/tilt axes.
#[derive(Debug, Clone)]
pub struct ViewPicture<'a> {
    /// Title (what the picture is).
    pub title: String,
    /// Second title line (scene, view, date).
    pub subtitle: String,
    /// RGB bytes, row-major, the camera's size.
    pub rgb: &'a [u8],
    /// The camera that took it.
    pub camera: &'a CameraModel,
    /// Camera optical frame to head frame.
    pub t_head_camera: Matrix4<f64>,
    /// Temperature range the colours span, °C (the colour bar), if they are a scale.
    pub temperature_c: Option<(f64, f64)>,
    /// Leak candidates: (pan, tilt) degrees and label.
    pub markers: Vec<([f64; 2], String)>,
    /// Extra legend lines.
    pub notes: Vec<String>,
}

fn ironbow_rgb(t: f64) -> Rgb<u8> {
    Rgb(ironbow(t as f32))
}

/// Head-frame pan/tilt of a camera pixel, `None` where the inverse distortion fails.
fn pixel_angles(cam: &CameraModel, t: &Matrix4<f64>, u: f64, v: f64) -> Option<[f64; 2]> {
    let [x, y] = cam.pixel_to_normalized(u, v).ok()?;
    let r = t.fixed_view::<3, 3>(0, 0);
    let d = r * nalgebra::Vector3::new(x, y, 1.0);
    let (pan, tilt, _) = angles_of([d[0], d[1], d[2]]);
    Some([pan, tilt])
}

/// Draws the picture `width` pixels wide: the image resampled (nearest pixel) onto a
/// pan/tilt grid as fine as the camera's centre pixel, pan growing to the left.
pub fn draw_view(v: &ViewPicture, width: u32) -> Result<(RgbImage, Geometry), PlotError> {
    let cam = v.camera;
    let (w, h) = (cam.width, cam.height);
    let n = (w as usize).saturating_mul(h as usize).saturating_mul(3);
    if w == 0 || h == 0 || v.rgb.len() != n {
        return Err(PlotError::EmptyRaster);
    }
    // Extent: the angles of the border pixels.
    let (mut pan, mut tilt) = (
        [f64::INFINITY, f64::NEG_INFINITY],
        [f64::INFINITY, f64::NEG_INFINITY],
    );
    let (wf, hf) = (f64::from(w) - 1.0, f64::from(h) - 1.0);
    let steps = 64;
    for k in 0..=steps {
        let s = f64::from(k) / f64::from(steps);
        for (u, vv) in [(s * wf, 0.0), (s * wf, hf), (0.0, s * hf), (wf, s * hf)] {
            if let Some([p, t]) = pixel_angles(cam, &v.t_head_camera, u, vv) {
                pan = [pan[0].min(p), pan[1].max(p)];
                tilt = [tilt[0].min(t), tilt[1].max(t)];
            }
        }
    }
    if !(pan[0] < pan[1] && tilt[0] < tilt[1]) {
        return Err(PlotError::EmptyRaster);
    }
    let step = (1.0 / cam.fx.max(cam.fy)).atan().to_degrees().max(1e-3);
    let cols = (((pan[1] - pan[0]) / step).ceil() as u32).clamp(1, 2000);
    let rows = (((tilt[1] - tilt[0]) / step).ceil() as u32).clamp(1, 2000);
    let (sp, st) = (
        (pan[1] - pan[0]) / f64::from(cols),
        (tilt[1] - tilt[0]) / f64::from(rows),
    );
    let inv = v.t_head_camera.fixed_view::<3, 3>(0, 0).transpose();
    let raster = RgbImage::from_fn(cols, rows, |x, y| {
        // Column 0 is the left edge: the largest pan.
        let p = pan[1] - (f64::from(x) + 0.5) * sp;
        let t = tilt[1] - (f64::from(y) + 0.5) * st;
        let d = direction(p, t);
        let c = inv * nalgebra::Vector3::new(d[0], d[1], d[2]);
        cam.project([c[0], c[1], c[2]])
            .map(|[u, vv]| (u.round(), vv.round()))
            .filter(|&(u, vv)| u >= 0.0 && vv >= 0.0 && u <= wf && vv <= hf)
            .map_or(OUTSIDE_VIEW, |(u, vv)| {
                let i = 3 * (vv as usize * w as usize + u as usize);
                Rgb([v.rgb[i], v.rgb[i + 1], v.rgb[i + 2]])
            })
    });
    let mut legend = Vec::new();
    if !v.markers.is_empty() {
        legend.push(LegendEntry {
            mark: Mark::Marker(Rgb([80, 200, 255])),
            label: format!("leak candidate ({})", v.markers.len()),
        });
    }
    legend.push(LegendEntry {
        mark: Mark::Swatch(OUTSIDE_VIEW),
        label: "outside the camera's view".into(),
    });
    legend.extend(v.notes.iter().map(|n| LegendEntry {
        mark: Mark::Note,
        label: n.clone(),
    }));
    let fig = Figure {
        title: v.title.clone(),
        subtitle: v.subtitle.clone(),
        x: Axis {
            label: "pan (°)".into(),
            start: pan[1],
            end: pan[0],
        },
        y: Axis {
            label: "tilt (°)".into(),
            start: tilt[0],
            end: tilt[1],
        },
        raster: &raster,
        colour_bar: v.temperature_c.map(|(lo, hi)| ColourBar {
            label: "temperature (°C)",
            min: lo,
            max: hi,
            map: ironbow_rgb,
        }),
        legend,
        overlays: v
            .markers
            .iter()
            .map(|(at, label)| Overlay::Marker {
                at: *at,
                label: label.clone(),
                colour: Rgb([80, 200, 255]),
            })
            .collect(),
    };
    plot::draw(&fig, width)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fusion::camera::Distortion;

    #[test]
    fn view_lands_on_its_pan_tilt_and_the_marker_on_its_pixel() {
        let cam = CameraModel::new(80, 60, 60.0, 60.0, 39.5, 29.5, Distortion::NONE).unwrap();
        // Optical frame (x right, y down, z forward) to head (x forward, y left, z up),
        // looking along pan = tilt = 0.
        let t = Matrix4::new(
            0.0, 0.0, 1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0,
        );
        // Left half of the image red, right half blue.
        let rgb: Vec<u8> = (0..60)
            .flat_map(|_| (0..80).flat_map(|u| if u < 40 { [255, 0, 0] } else { [0, 0, 255] }))
            .collect();
        let pic = ViewPicture {
            title: "t".into(),
            subtitle: String::new(),
            rgb: &rgb,
            camera: &cam,
            t_head_camera: t,
            temperature_c: Some((20.0, 30.0)),
            markers: vec![([10.0, 5.0], "1: ΔT 2.0 K".into())],
            notes: vec![],
        };
        let (img, g) = draw_view(&pic, 1000).unwrap();
        // The image's left is the head's left: positive pan.
        let (x, y) = g.pixel_of(20.0, -10.0).unwrap();
        assert_eq!(img.get_pixel(x, y), &Rgb([255, 0, 0]));
        let (x, y) = g.pixel_of(-20.0, 10.0).unwrap();
        assert_eq!(img.get_pixel(x, y), &Rgb([0, 0, 255]));
        let (x, y) = g.pixel_of(10.0, 5.0).unwrap();
        assert_eq!(img.get_pixel(x, y), &Rgb([80, 200, 255]));
        let bar = g.bar.unwrap();
        assert_eq!((bar.min, bar.max), (20.0, 30.0));
        let mid = ((bar.x0 + bar.x1) / 2) as u32;
        assert_eq!(img.get_pixel(mid, bar.y_max as u32), &ironbow_rgb(1.0));
        assert_eq!(img.get_pixel(mid, bar.y_min as u32), &ironbow_rgb(0.0));
    }
}
