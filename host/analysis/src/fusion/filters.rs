//! Image filters for the registration: the paper's 9x9 Gaussian (σ = 1.85), Sobel
//! gradients, Canny (non-maximum suppression and hysteresis, no second blur) and its soft
//! (gradient-strength) edge image, 2x area downsampling for the pyramid and a binary
//! dilation for the edge band.
//!
//! Borders replicate the edge pixel. Nothing here panics on any size, including 0x0 and 1x1.

use super::images::{quantile_range, ImageF32};

/// Normalised 1-D Gaussian kernel of `size` taps.
pub fn gaussian_kernel(size: usize, sigma: f64) -> Vec<f32> {
    let r = (size / 2) as f64;
    let k: Vec<f64> = (0..size)
        .map(|i| (-(i as f64 - r).powi(2) / (2.0 * sigma * sigma)).exp())
        .collect();
    let s: f64 = k.iter().sum();
    k.into_iter().map(|x| (x / s) as f32).collect()
}

/// Separable convolution with replicated borders.
pub fn convolve_separable(img: &ImageF32, k: &[f32]) -> ImageF32 {
    let (w, h) = (img.width as usize, img.height as usize);
    if w == 0 || h == 0 || k.is_empty() {
        return img.clone();
    }
    let r = (k.len() / 2) as isize;
    let mut tmp = vec![0.0f32; w * h];
    for y in 0..h {
        let row = &img.data[y * w..(y + 1) * w];
        for x in 0..w {
            let mut acc = 0.0;
            for (i, kv) in k.iter().enumerate() {
                let xx = (x as isize + i as isize - r).clamp(0, w as isize - 1) as usize;
                acc += kv * row[xx];
            }
            tmp[y * w + x] = acc;
        }
    }
    let mut out = vec![0.0f32; w * h];
    for y in 0..h {
        for (i, kv) in k.iter().enumerate() {
            let yy = (y as isize + i as isize - r).clamp(0, h as isize - 1) as usize;
            let src = &tmp[yy * w..(yy + 1) * w];
            let dst = &mut out[y * w..(y + 1) * w];
            for (d, s) in dst.iter_mut().zip(src) {
                *d += kv * s;
            }
        }
    }
    ImageF32 {
        width: img.width,
        height: img.height,
        data: out,
    }
}

/// The paper's pre-filter: 9x9 Gaussian with σ = 1.85.
pub fn gaussian_9x9(img: &ImageF32) -> ImageF32 {
    convolve_separable(img, &gaussian_kernel(9, 1.85))
}

/// Sobel gradients (gx, gy) with replicated borders.
pub fn sobel(img: &ImageF32) -> (Vec<f32>, Vec<f32>) {
    let (w, h) = (img.width as usize, img.height as usize);
    let mut gx = vec![0.0f32; w * h];
    let mut gy = vec![0.0f32; w * h];
    if w == 0 || h == 0 {
        return (gx, gy);
    }
    let p = |x: isize, y: isize| {
        img.data[(y.clamp(0, h as isize - 1) as usize) * w + x.clamp(0, w as isize - 1) as usize]
    };
    for y in 0..h as isize {
        for x in 0..w as isize {
            let i = y as usize * w + x as usize;
            gx[i] = (p(x + 1, y - 1) + 2.0 * p(x + 1, y) + p(x + 1, y + 1))
                - (p(x - 1, y - 1) + 2.0 * p(x - 1, y) + p(x - 1, y + 1));
            gy[i] = (p(x - 1, y + 1) + 2.0 * p(x, y + 1) + p(x + 1, y + 1))
                - (p(x - 1, y - 1) + 2.0 * p(x, y - 1) + p(x + 1, y - 1));
        }
    }
    (gx, gy)
}

/// Canny thresholds as quantiles of the gradient magnitude, so the same defaults work for
/// 8-bit visual and °C thermal images.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CannyOptions {
    /// Quantile of the magnitude used as the high threshold.
    pub high_quantile: f64,
    /// Low threshold as a fraction of the high one.
    pub low_ratio: f32,
}

impl Default for CannyOptions {
    fn default() -> Self {
        Self {
            high_quantile: 0.85,
            low_ratio: 0.4,
        }
    }
}

/// Canny edge detector on an already smoothed image: Sobel, non-maximum suppression along
/// the quantised gradient direction, hysteresis. Returns a 0/1 edge map.
pub fn canny(smoothed: &ImageF32, opts: &CannyOptions) -> ImageF32 {
    canny_edges(smoothed, opts).edges
}

/// Canny's result with the gradient it came from, for [`CannyEdges::soft`].
#[derive(Debug, Clone)]
pub struct CannyEdges {
    /// 0/1 edge map.
    pub edges: ImageF32,
    /// Sobel gradient magnitude per pixel (row-major, the image's size).
    pub magnitude: Vec<f32>,
    /// Canny's high threshold on the magnitude (0 where the image has no gradient).
    pub high: f32,
}

impl CannyEdges {
    /// A soft edge image: `m / (m + high)` of the gradient magnitude `m` on pixels within
    /// `near` px of a Canny edge, 0 elsewhere. It keeps the edges Canny selected but places
    /// them to sub-pixel precision, which a 0/1 map (quantised to whole pixels in each
    /// camera) cannot; the saturating form never clips, so a strong edge keeps its profile
    /// (a clamp at `high` flattened it into a whole-pixel stripe).
    pub fn soft(&self, near: usize) -> ImageF32 {
        let mask = dilate(&self.edges, near);
        let high = self.high;
        ImageF32 {
            width: self.edges.width,
            height: self.edges.height,
            data: self
                .magnitude
                .iter()
                .zip(&mask)
                .map(|(&m, &n)| if n && high > 0.0 { m / (m + high) } else { 0.0 })
                .collect(),
        }
    }
}

/// Canny edges plus the gradient magnitude and threshold (see [`CannyEdges`]).
pub fn canny_edges(smoothed: &ImageF32, opts: &CannyOptions) -> CannyEdges {
    let (w, h) = (smoothed.width as usize, smoothed.height as usize);
    let mut edges = ImageF32::filled(smoothed.width, smoothed.height, 0.0);
    let empty = |edges: ImageF32| CannyEdges {
        magnitude: vec![0.0; edges.data.len()],
        edges,
        high: 0.0,
    };
    if w < 3 || h < 3 {
        return empty(edges);
    }
    let (gx, gy) = sobel(smoothed);
    let mag: Vec<f32> = gx.iter().zip(&gy).map(|(a, b)| a.hypot(*b)).collect();
    // Quantile over the pixels with any gradient at all, so mostly flat images (a thermal
    // scene of a few objects) still get their edges.
    let peak = mag.iter().copied().fold(0.0f32, f32::max);
    let active: Vec<f32> = mag.iter().copied().filter(|&m| m > 1e-3 * peak).collect();
    let high = match quantile_range(&active, 0.0, opts.high_quantile) {
        Some((_, hi)) if hi > 0.0 => hi,
        _ => return empty(edges),
    };
    let low = high * opts.low_ratio;
    // 0 = none, 1 = weak, 2 = strong.
    let mut class = vec![0u8; w * h];
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let i = y * w + x;
            let m = mag[i];
            if m < low {
                continue;
            }
            let (ax, ay) = (gx[i], gy[i]);
            // Quantise the gradient direction to 0, 45, 90, 135 degrees (tan 22.5° = 0.4142).
            let (o1, o2) = if ay.abs() <= 0.4142 * ax.abs() {
                (i - 1, i + 1)
            } else if ax.abs() <= 0.4142 * ay.abs() {
                (i - w, i + w)
            } else if (ax > 0.0) == (ay > 0.0) {
                (i - w - 1, i + w + 1)
            } else {
                (i - w + 1, i + w - 1)
            };
            // Ties broken one-sided so a plateau keeps one pixel instead of none.
            if m > mag[o1] && m >= mag[o2] {
                class[i] = if m >= high { 2 } else { 1 };
            }
        }
    }
    let mut stack: Vec<usize> = (0..w * h).filter(|&i| class[i] == 2).collect();
    for &i in &stack {
        edges.data[i] = 1.0;
    }
    while let Some(i) = stack.pop() {
        let (x, y) = (i % w, i / w);
        for dy in -1isize..=1 {
            for dx in -1isize..=1 {
                let (nx, ny) = (x as isize + dx, y as isize + dy);
                if nx < 0 || ny < 0 || nx >= w as isize || ny >= h as isize {
                    continue;
                }
                let j = ny as usize * w + nx as usize;
                if class[j] == 1 && edges.data[j] == 0.0 {
                    edges.data[j] = 1.0;
                    stack.push(j);
                }
            }
        }
    }
    CannyEdges {
        edges,
        magnitude: mag,
        high,
    }
}

/// Halves an image by averaging 2x2 blocks; coarse pixel `(i, j)` is centred on fine
/// `(2i + 0.5, 2j + 0.5)`. An odd last row/column is dropped.
pub fn downsample2(img: &ImageF32) -> ImageF32 {
    let (w, h) = (img.width as usize / 2, img.height as usize / 2);
    let fw = img.width as usize;
    let mut out = Vec::with_capacity(w * h);
    for y in 0..h {
        for x in 0..w {
            let i = 2 * y * fw + 2 * x;
            out.push(
                0.25 * (img.data[i] + img.data[i + 1] + img.data[i + fw] + img.data[i + fw + 1]),
            );
        }
    }
    ImageF32 {
        width: w as u32,
        height: h as u32,
        data: out,
    }
}

/// Binary dilation of `mask > 0` by a square of half-width `r` (separable max filter).
pub fn dilate(mask: &ImageF32, r: usize) -> Vec<bool> {
    let (w, h) = (mask.width as usize, mask.height as usize);
    let on: Vec<bool> = mask.data.iter().map(|&v| v > 0.0).collect();
    let mut tmp = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            let (a, b) = (x.saturating_sub(r), (x + r).min(w.saturating_sub(1)));
            tmp[y * w + x] = (a..=b).any(|xx| on[y * w + xx]);
        }
    }
    let mut out = vec![false; w * h];
    for y in 0..h {
        let (a, b) = (y.saturating_sub(r), (y + r).min(h.saturating_sub(1)));
        for x in 0..w {
            out[y * w + x] = (a..=b).any(|yy| tmp[yy * w + x]);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaussian_kernel_is_normalised_and_symmetric() {
        let k = gaussian_kernel(9, 1.85);
        assert_eq!(k.len(), 9);
        assert!((k.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert!((k[0] - k[8]).abs() < 1e-9 && k[4] > k[3]);
        // By formula: exp(-16 / (2 * 1.85²)) relative to the centre.
        let rel = (-16.0f64 / (2.0 * 1.85 * 1.85)).exp();
        assert!((f64::from(k[0] / k[4]) - rel).abs() < 1e-6);
    }

    #[test]
    fn canny_finds_a_step_once() {
        let (w, h) = (40u32, 30u32);
        let data = (0..w * h)
            .map(|i| if i % w < 20 { 10.0 } else { 50.0 })
            .collect();
        let img = gaussian_9x9(&ImageF32::new(w, h, data).unwrap());
        let e = canny(&img, &CannyOptions::default());
        for y in 2..h as usize - 2 {
            let row: Vec<usize> = (0..w as usize)
                .filter(|&x| e.data[y * w as usize + x] > 0.0)
                .collect();
            assert_eq!(row.len(), 1, "row {y}: {row:?}");
            assert!(row[0] == 19 || row[0] == 20);
        }
    }

    /// A row image with an anti-aliased step from 10 to `10 + rise` at `x = edge`.
    fn step(edge: f64, rise: f32) -> ImageF32 {
        let (w, h) = (40u32, 12u32);
        let data = (0..w * h)
            .map(|i| {
                let x = f64::from(i % w);
                10.0 + rise * (x - edge + 0.5).clamp(0.0, 1.0) as f32
            })
            .collect();
        gaussian_9x9(&ImageF32::new(w, h, data).unwrap())
    }

    #[test]
    fn soft_edges_keep_the_profile_of_a_strong_edge() {
        // Canny's high threshold is a quantile of the image's own gradients, so most of a
        // dominant edge's profile lies above it: a clamp at it flattened the profile into a
        // whole-pixel plateau of 1s.
        let c = canny_edges(&step(20.0, 40.0), &CannyOptions::default());
        let soft = c.soft(2);
        let row: Vec<f32> = (16..25).map(|x| soft.at(x, 6)).collect();
        let peak = (0..row.len())
            .max_by(|&a, &b| row[a].total_cmp(&row[b]))
            .unwrap();
        assert!(peak + 16 == 19 || peak + 16 == 20, "{row:?}");
        assert!(row.iter().all(|&v| (0.0..1.0).contains(&v)), "{row:?}");
        // Falls off on both sides of the peak, and is 0 beyond the mask.
        assert!(
            row[peak - 1] < row[peak] && row[peak + 1] <= row[peak],
            "{row:?}"
        );
        assert!(row[peak - 2] < row[peak - 1], "{row:?}");
        assert_eq!(soft.at(10, 6), 0.0);
    }

    #[test]
    fn soft_edge_values_follow_a_subpixel_shift() {
        // The edge between pixels 19 and 20 moved right by d: the profile's balance
        // (pixel 20 and 21 against 18 and 19) must grow with d, and by a visible amount.
        let balance = |d: f64| {
            let soft = canny_edges(&step(20.0 + d, 40.0), &CannyOptions::default()).soft(2);
            let v = |x| f64::from(soft.at(x, 6));
            v(20) + v(21) - v(18) - v(19)
        };
        let b: Vec<f64> = [0.0, 0.1, 0.2, 0.3, 0.4]
            .iter()
            .map(|&d| balance(d))
            .collect();
        assert!(b.windows(2).all(|w| w[1] > w[0] + 0.005), "{b:?}");
    }

    #[test]
    fn tiny_images_do_not_panic() {
        for (w, h) in [(0, 0), (1, 1), (2, 1), (3, 3)] {
            let img = ImageF32::filled(w, h, 1.0);
            let _ = canny(&gaussian_9x9(&img), &CannyOptions::default());
            let _ = canny_edges(&gaussian_9x9(&img), &CannyOptions::default()).soft(2);
            let _ = downsample2(&img);
            let _ = dilate(&img, 2);
        }
    }
}
