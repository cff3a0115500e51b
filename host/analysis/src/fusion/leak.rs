//! Thermal leak indication (Kroll et al.'s principle: gas escaping from a pressurised pipe
//! expands and cools the surface around the leak).
//!
//! On depth pixels labelled as pipe, each pixel's temperature is compared with the robust
//! local surface temperature: the median of the same pipe's pixels in a window around it,
//! recomputed without the values already found cold so a large cold spot cannot drag its own
//! reference down. Pixels colder than that by the threshold form 8-connected cold spots; those
//! of at least the minimum area become candidates, located at the delta-weighted centroid of
//! their 3-D points and turned into head-frame pan/tilt (docs/contracts.md: pan about +z,
//! positive left; tilt is elevation).
//!
//! The pipe mask is eroded first: at a pipe's silhouette the thermal pixel mixes pipe and
//! background, which would look like a cold rim on every hot pipe.

use nalgebra::{Matrix4, Vector4};
use thiserror::Error;

use super::mapping::ThermalMapping;

/// Label of pixels with no known surface.
pub const LABEL_NONE: u8 = 0;
/// Label of planar surfaces (walls, floor).
pub const LABEL_PLANE: u8 = 1;
/// Label of pipes and cylinders: the surfaces scanned for cold spots.
pub const LABEL_PIPE: u8 = 2;
/// Label of boxes.
pub const LABEL_BOX: u8 = 3;

/// A "leak suspected" candidate, for the daemon's confirming gas scan.
#[derive(Debug, Clone, PartialEq)]
pub struct LeakCandidate {
    /// Position of the cold spot in the head frame (m).
    pub position_head_m: [f64; 3],
    /// Pan towards it in the head frame (degrees, positive left).
    pub pan_deg: f64,
    /// Tilt towards it in the head frame (degrees, positive up).
    pub tilt_deg: f64,
    /// Peak temperature deficit below the local surface temperature (K).
    pub delta_k: f64,
    /// Cold-spot area in depth pixels.
    pub area_px: usize,
}

/// A candidate with the detector's intermediate values.
#[derive(Debug, Clone, PartialEq)]
pub struct LeakDetection {
    /// The candidate.
    pub candidate: LeakCandidate,
    /// Position in the depth camera frame (m).
    pub position_camera_m: [f64; 3],
    /// Centroid in depth pixel coordinates.
    pub centroid_px: [f64; 2],
    /// Local surface temperature at the centroid (°C).
    pub surface_c: f64,
}

/// Settings of the detector.
#[derive(Debug, Clone, PartialEq)]
pub struct LeakOptions {
    /// A pixel is cold when this much below the local surface temperature (K).
    pub threshold_k: f64,
    /// Minimum cold-spot area (depth pixels).
    pub min_area_px: usize,
    /// Half-width of the median window (depth pixels).
    pub window_px: usize,
    /// The median is computed on a grid of this spacing (depth pixels).
    pub block_px: usize,
    /// Pipe-mask erosion (depth pixels) against mixed silhouette pixels.
    pub erode_px: usize,
    /// Labels that count as pipe.
    pub pipe_labels: Vec<u8>,
    /// Pose of the depth camera in the head frame: `p_head = pose · p_camera`.
    pub camera_pose_head: Matrix4<f64>,
}

impl Default for LeakOptions {
    fn default() -> Self {
        Self {
            threshold_k: 1.5,
            min_area_px: 20,
            window_px: 60,
            block_px: 4,
            erode_px: 3,
            pipe_labels: vec![LABEL_PIPE],
            // Optical frame (x right, y down, z forward) to head frame (x forward, y left,
            // z up), camera at the head origin.
            camera_pose_head: Matrix4::new(
                0.0, 0.0, 1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0,
            ),
        }
    }
}

/// Errors of the detector.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum LeakError {
    /// Input slices do not match `width * height`.
    #[error("input `{which}` has {len} entries, expected {expected}")]
    Size {
        /// Which slice.
        which: &'static str,
        /// Its length.
        len: usize,
        /// `width * height`.
        expected: usize,
    },
    /// Nonsensical options.
    #[error("invalid option: {0}")]
    Options(String),
}

/// Per-depth-pixel inputs of the detector.
#[derive(Debug, Clone, Copy)]
pub struct LeakInput<'a> {
    /// Depth image width.
    pub width: u32,
    /// Depth image height.
    pub height: u32,
    /// 3-D point per depth pixel in the depth camera frame (NaN = none).
    pub points: &'a [[f32; 3]],
    /// Temperature per depth pixel (°C, NaN = none).
    pub temp_c: &'a [f32],
    /// Surface label per depth pixel ([`LABEL_PIPE`] etc.).
    pub labels: &'a [u8],
}

impl<'a> LeakInput<'a> {
    /// Inputs from a depth -> thermal mapping and a label image.
    pub fn from_mapping(m: &'a ThermalMapping, labels: &'a [u8]) -> Self {
        Self {
            width: m.width,
            height: m.height,
            points: &m.point_d,
            temp_c: &m.temp_c,
            labels,
        }
    }
}

/// Head-frame pan and tilt (degrees) towards a head-frame point.
pub fn pan_tilt_deg(p: [f64; 3]) -> (f64, f64) {
    (
        p[1].atan2(p[0]).to_degrees(),
        p[2].atan2(p[0].hypot(p[1])).to_degrees(),
    )
}

fn median(v: &mut [f32]) -> Option<f32> {
    if v.is_empty() {
        return None;
    }
    let mid = v.len() / 2;
    Some(*v.select_nth_unstable_by(mid, f32::total_cmp).1)
}

/// Finds cold spots on pipe pixels; see the module docs.
pub fn detect_leaks(
    input: &LeakInput<'_>,
    opts: &LeakOptions,
) -> Result<Vec<LeakCandidate>, LeakError> {
    Ok(detect_leaks_detailed(input, opts)?
        .into_iter()
        .map(|d| d.candidate)
        .collect())
}

/// Like [`detect_leaks`], with camera-frame positions and pixel centroids.
pub fn detect_leaks_detailed(
    input: &LeakInput<'_>,
    opts: &LeakOptions,
) -> Result<Vec<LeakDetection>, LeakError> {
    let (w, h) = (input.width as usize, input.height as usize);
    let n = w * h;
    for (which, len) in [
        ("points", input.points.len()),
        ("temp_c", input.temp_c.len()),
        ("labels", input.labels.len()),
    ] {
        if len != n {
            return Err(LeakError::Size {
                which,
                len,
                expected: n,
            });
        }
    }
    if !(opts.threshold_k.is_finite() && opts.threshold_k > 0.0) || opts.block_px == 0 {
        return Err(LeakError::Options(format!(
            "threshold_k = {}, block_px = {}",
            opts.threshold_k, opts.block_px
        )));
    }
    let finite = |i: usize| input.temp_c[i].is_finite() && input.points[i][2].is_finite();
    let pipe: Vec<bool> = (0..n)
        .map(|i| opts.pipe_labels.contains(&input.labels[i]) && finite(i))
        .collect();
    // Components of the pipe mask, so the median only sees the same pipe.
    let comp = components(&pipe, w, h, false);
    let eroded = erode(&pipe, w, h, opts.erode_px);

    let b = opts.block_px;
    let (bw, bh) = (w.div_ceil(b), h.div_ceil(b));
    let r = opts.window_px;
    let thr = opts.threshold_k as f32;
    let mut background = vec![f32::NAN; n];
    let mut buf = Vec::new();
    for by in 0..bh {
        for bx in 0..bw {
            let (x0, y0) = (bx * b, by * b);
            let (x1, y1) = ((x0 + b).min(w), (y0 + b).min(h));
            // Only blocks holding eroded pipe pixels need a reference, per pipe component.
            let mut ids: Vec<u32> = Vec::new();
            for y in y0..y1 {
                for x in x0..x1 {
                    let i = y * w + x;
                    if eroded[i] && !ids.contains(&comp[i]) {
                        ids.push(comp[i]);
                    }
                }
            }
            let (cx, cy) = ((x0 + x1) / 2, (y0 + y1) / 2);
            for id in ids {
                buf.clear();
                for y in cy.saturating_sub(r)..(cy + r + 1).min(h) {
                    for x in cx.saturating_sub(r)..(cx + r + 1).min(w) {
                        let i = y * w + x;
                        if pipe[i] && comp[i] == id {
                            buf.push(input.temp_c[i]);
                        }
                    }
                }
                let Some(mut m) = median(&mut buf) else {
                    continue;
                };
                // Drop what is already cold and take the median again (twice), so a spot
                // covering much of the window does not lower its own reference.
                for _ in 0..2 {
                    let mut warm: Vec<f32> = buf.iter().copied().filter(|&t| t > m - thr).collect();
                    match median(&mut warm) {
                        Some(m2) => m = m2,
                        None => break,
                    }
                }
                for y in y0..y1 {
                    for x in x0..x1 {
                        let i = y * w + x;
                        if eroded[i] && comp[i] == id {
                            background[i] = m;
                        }
                    }
                }
            }
        }
    }
    let cold: Vec<bool> = (0..n)
        .map(|i| eroded[i] && background[i] - input.temp_c[i] > thr)
        .collect();
    let spots = components(&cold, w, h, true);
    let mut acc: std::collections::BTreeMap<u32, Spot> = std::collections::BTreeMap::new();
    for i in 0..n {
        if !cold[i] {
            continue;
        }
        let d = f64::from(background[i] - input.temp_c[i]);
        let e = acc.entry(spots[i]).or_default();
        let p = input.points[i];
        e.area += 1;
        e.wsum += d;
        for (acc_k, p_k) in e.pos.iter_mut().zip(p) {
            *acc_k += d * f64::from(p_k);
        }
        e.px[0] += d * (i % w) as f64;
        e.px[1] += d * (i / w) as f64;
        e.surface += d * f64::from(background[i]);
        e.peak = e.peak.max(d);
    }
    let mut out = Vec::new();
    for s in acc.values() {
        if s.area < opts.min_area_px.max(1) || s.wsum <= 0.0 {
            continue;
        }
        let pc = [s.pos[0] / s.wsum, s.pos[1] / s.wsum, s.pos[2] / s.wsum];
        let ph = opts.camera_pose_head * Vector4::new(pc[0], pc[1], pc[2], 1.0);
        let ph = [ph[0], ph[1], ph[2]];
        let (pan_deg, tilt_deg) = pan_tilt_deg(ph);
        out.push(LeakDetection {
            candidate: LeakCandidate {
                position_head_m: ph,
                pan_deg,
                tilt_deg,
                delta_k: s.peak,
                area_px: s.area,
            },
            position_camera_m: pc,
            centroid_px: [s.px[0] / s.wsum, s.px[1] / s.wsum],
            surface_c: s.surface / s.wsum,
        });
    }
    out.sort_by(|a, b| b.candidate.delta_k.total_cmp(&a.candidate.delta_k));
    tracing::debug!(candidates = out.len(), "thermal leak indication");
    Ok(out)
}

#[derive(Default)]
struct Spot {
    area: usize,
    wsum: f64,
    pos: [f64; 3],
    px: [f64; 2],
    surface: f64,
    peak: f64,
}

/// Connected-component ids (4- or 8-connected) of `mask`; `u32::MAX` off the mask.
fn components(mask: &[bool], w: usize, h: usize, eight: bool) -> Vec<u32> {
    let mut id = vec![u32::MAX; w * h];
    let mut next = 0u32;
    let mut stack = Vec::new();
    for start in 0..w * h {
        if !mask[start] || id[start] != u32::MAX {
            continue;
        }
        id[start] = next;
        stack.push(start);
        while let Some(i) = stack.pop() {
            let (x, y) = ((i % w) as isize, (i / w) as isize);
            for dy in -1isize..=1 {
                for dx in -1isize..=1 {
                    if (dx == 0 && dy == 0) || (!eight && dx != 0 && dy != 0) {
                        continue;
                    }
                    let (nx, ny) = (x + dx, y + dy);
                    if nx < 0 || ny < 0 || nx >= w as isize || ny >= h as isize {
                        continue;
                    }
                    let j = ny as usize * w + nx as usize;
                    if mask[j] && id[j] == u32::MAX {
                        id[j] = next;
                        stack.push(j);
                    }
                }
            }
        }
        next += 1;
    }
    id
}

/// Erosion of `mask` by a square of half-width `r`.
fn erode(mask: &[bool], w: usize, h: usize, r: usize) -> Vec<bool> {
    if r == 0 {
        return mask.to_vec();
    }
    let mut tmp = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            tmp[y * w + x] = x >= r && x + r < w && (x - r..=x + r).all(|xx| mask[y * w + xx]);
        }
    }
    let mut out = vec![false; w * h];
    for y in r..h.saturating_sub(r) {
        for x in 0..w {
            out[y * w + x] = (y - r..=y + r).all(|yy| tmp[yy * w + x]);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A horizontal pipe band across a 160x60 image at 3 m, 40 °C, optional cold spot.
    fn scene(spot: Option<(usize, f32)>) -> (Vec<[f32; 3]>, Vec<f32>, Vec<u8>) {
        let (w, h) = (160usize, 60usize);
        let mut pts = vec![[f32::NAN; 3]; w * h];
        let mut temp = vec![20.0f32; w * h];
        let mut lab = vec![LABEL_PLANE; w * h];
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                pts[i] = [(x as f32 - 80.0) * 0.005, (y as f32 - 30.0) * 0.005, 3.0];
                if (20..40).contains(&y) {
                    lab[i] = LABEL_PIPE;
                    temp[i] = 40.0 + 0.01 * x as f32;
                    if let Some((sx, dk)) = spot {
                        let d2 =
                            ((x as f32 - sx as f32).powi(2) + (y as f32 - 30.0).powi(2)) / 64.0;
                        temp[i] -= dk * (-0.5 * d2).exp();
                    }
                }
            }
        }
        (pts, temp, lab)
    }

    #[test]
    fn finds_the_cold_spot_and_nothing_else() {
        let (pts, temp, lab) = scene(Some((100, 4.0)));
        let input = LeakInput {
            width: 160,
            height: 60,
            points: &pts,
            temp_c: &temp,
            labels: &lab,
        };
        let d = detect_leaks_detailed(&input, &LeakOptions::default()).unwrap();
        assert_eq!(d.len(), 1, "{d:?}");
        assert!(
            (d[0].centroid_px[0] - 100.0).abs() < 1.5 && (d[0].centroid_px[1] - 30.0).abs() < 1.5
        );
        assert!(d[0].candidate.delta_k > 3.0 && d[0].candidate.delta_k < 4.5);
        // Camera (0.1, 0, 3) in optical frame -> head (3, -0.1, 0): right of centre.
        let c = &d[0].candidate;
        assert!(
            (c.position_head_m[0] - 3.0).abs() < 0.01 && (c.position_head_m[1] + 0.1).abs() < 0.01
        );
        assert!(c.pan_deg < 0.0 && c.tilt_deg.abs() < 0.2);

        let (pts, temp, lab) = scene(None);
        let input = LeakInput {
            width: 160,
            height: 60,
            points: &pts,
            temp_c: &temp,
            labels: &lab,
        };
        assert!(detect_leaks(&input, &LeakOptions::default())
            .unwrap()
            .is_empty());
    }

    #[test]
    fn shallow_spots_and_bad_sizes() {
        let (pts, temp, lab) = scene(Some((100, 1.0)));
        let input = LeakInput {
            width: 160,
            height: 60,
            points: &pts,
            temp_c: &temp,
            labels: &lab,
        };
        assert!(detect_leaks(&input, &LeakOptions::default())
            .unwrap()
            .is_empty());
        let bad = LeakInput {
            labels: &lab[1..],
            ..input
        };
        assert!(matches!(
            detect_leaks(&bad, &LeakOptions::default()),
            Err(LeakError::Size { .. })
        ));
    }

    #[test]
    fn pan_tilt_convention() {
        let (p, t) = pan_tilt_deg([1.0, 1.0, 0.0]);
        assert!((p - 45.0).abs() < 1e-12 && t.abs() < 1e-12);
        let (_, t) = pan_tilt_deg([1.0, 0.0, 1.0]);
        assert!((t - 45.0).abs() < 1e-12);
    }
}
