//! The image pyramid of a registration: grey and edge levels of both images, and the capped
//! sample of thermal pixels each level is scored on.

use nalgebra::Matrix3;

use super::{Objective, RegisterError, RegisterOptions};
use crate::fusion::filters::{
    canny_edges, convolve_separable, dilate, downsample2, gaussian_9x9, gaussian_kernel,
};
use crate::fusion::images::{quantile_range, ImageF32};

/// One image's pyramid level: per pixel grey scaled to `[0, bins − 1]` and edge strength
/// scaled to `[0, edge_bins − 1]`, interleaved so one bilinear lookup reads both from the
/// same cache lines.
pub(super) struct ImgLevel {
    pub(super) w: usize,
    pub(super) h: usize,
    pub(super) px: Vec<[f32; 2]>,
}

/// Fixed (thermal) samples of one level.
struct Samples {
    uv: Vec<[f32; 2]>,
    grey_bin: Vec<u8>,
    /// Grey value in [0, 1] (before binning).
    grey01: Vec<f32>,
    edge_bin: Vec<u8>,
    band: Vec<bool>,
}

/// One fixed sample as the evaluator reads it: position and the offsets of its fixed bins'
/// rows in the grey and edge histograms (precomputed: the inner loop only adds).
#[derive(Debug, Clone, Copy)]
pub(super) struct Pt {
    pub(super) u: f32,
    pub(super) v: f32,
    pub(super) grey_row: u32,
    pub(super) edge_row: u32,
}

pub(super) struct Level {
    /// Grey-value bins at this level (fewer where there are few samples).
    pub(super) bins: usize,
    /// Full-resolution pixels per level pixel.
    pub(super) factor: f64,
    pub(super) moving: ImgLevel,
    /// Samples that enter the grey histogram (EMI: those in the edge band; plain MI: all).
    pub(super) grey_pts: Vec<Pt>,
    /// EMI only: the other samples, which enter the edge histogram alone.
    pub(super) edge_only_pts: Vec<Pt>,
}

impl Level {
    /// Splits the samples for `objective` (raster order kept within each list, so the
    /// moving image is still read in cache-friendly order).
    fn pack(
        samples: &Samples,
        bins: usize,
        edge_bins: usize,
        objective: Objective,
    ) -> (Vec<Pt>, Vec<Pt>) {
        let grey_stride = (bins + 1) as u32;
        let edge_stride = (edge_bins.max(2) + 1) as u32;
        let mut grey_pts = Vec::new();
        let mut edge_only_pts = Vec::new();
        for (k, &[u, v]) in samples.uv.iter().enumerate() {
            let g = u32::from(samples.grey_bin.get(k).copied().unwrap_or(0)).min(bins as u32 - 1);
            let e = u32::from(samples.edge_bin.get(k).copied().unwrap_or(0))
                .min(edge_bins.max(1) as u32 - 1);
            let pt = Pt {
                u,
                v,
                grey_row: g * grey_stride,
                edge_row: e * edge_stride,
            };
            let in_band =
                objective == Objective::Mi || samples.band.get(k).copied().unwrap_or(false);
            if in_band {
                grey_pts.push(pt);
            } else {
                edge_only_pts.push(pt);
            }
        }
        (grey_pts, edge_only_pts)
    }
}

/// One image at one pyramid level.
struct LevelImages {
    /// Smoothed grey in [0, 1].
    grey: ImageF32,
    /// Edge image.
    edges: ImageF32,
    /// Pixels near a Canny edge (0/1), which the edge band is grown from.
    band_src: ImageF32,
}

/// One image made ready for the pyramid.
struct Prepared {
    /// The finest level.
    finest: LevelImages,
    /// Edge image the coarser levels are downsampled from.
    coarse_edges: ImageF32,
}

fn prepare(
    img: &ImageF32,
    which: &'static str,
    opts: &RegisterOptions,
) -> Result<Prepared, RegisterError> {
    if img.width < 16 || img.height < 16 {
        return Err(RegisterError::TooSmall {
            which,
            width: img.width,
            height: img.height,
        });
    }
    // Non-finite pixels (dead thermal pixels, NaN from TIFFs) become the median so the
    // filters stay finite.
    let (_, med) = quantile_range(&img.data, 0.0, 0.5).ok_or(RegisterError::Flat { which })?;
    let clean = ImageF32 {
        width: img.width,
        height: img.height,
        data: img
            .data
            .iter()
            .map(|&v| if v.is_finite() { v } else { med })
            .collect(),
    };
    let smooth = gaussian_9x9(&clean);
    let (lo, hi) = quantile_range(&smooth.data, 0.01, 0.99).ok_or(RegisterError::Flat { which })?;
    let (lo, hi) = if hi - lo > 1e-6 {
        (lo, hi)
    } else {
        let (a, b) = quantile_range(&smooth.data, 0.0, 1.0).ok_or(RegisterError::Flat { which })?;
        if b - a <= 1e-6 {
            return Err(RegisterError::Flat { which });
        }
        (a, b)
    };
    // Grey in [0, 1]; each level scales it to its own bin count.
    let top = 1.0f32;
    let grey = ImageF32 {
        width: img.width,
        height: img.height,
        data: smooth
            .data
            .iter()
            .map(|&v| ((v - lo) / (hi - lo) * top).clamp(0.0, top))
            .collect(),
    };
    let canny = canny_edges(&smooth, &opts.canny);
    if !opts.soft_edges {
        return Ok(Prepared {
            coarse_edges: canny.edges.clone(),
            finest: LevelImages {
                grey,
                edges: canny.edges.clone(),
                band_src: canny.edges,
            },
        });
    }
    let near = dilate(&canny.edges, 1);
    Ok(Prepared {
        // The coarser levels set the basin: twice the width (the mask at 2 px), then
        // area-averaged, so a start several coarse pixels off still sees the edge.
        coarse_edges: canny.soft(2),
        finest: LevelImages {
            grey,
            // The finest level sets the precision: the profile within a pixel of the edge,
            // blurred (σ = 1 px) so the mask's border is no step (a step in the moving
            // image made the objective bumpy at the sub-pixel scale, with local optima
            // 1-2 px apart).
            edges: convolve_separable(&canny.soft(1), &gaussian_kernel(5, 1.0)),
            band_src: ImageF32 {
                width: canny.edges.width,
                height: canny.edges.height,
                data: near.iter().map(|&n| if n { 1.0 } else { 0.0 }).collect(),
            },
        },
    })
}

/// The levels of one image, finest first.
fn pyramid(base: Prepared, levels: usize) -> Vec<LevelImages> {
    let mut out = Vec::with_capacity(levels);
    let coarse = base.coarse_edges;
    out.push(base.finest);
    for l in 1..levels {
        let prev = &out[l - 1];
        let next = LevelImages {
            grey: downsample2(&prev.grey),
            edges: downsample2(if l == 1 { &coarse } else { &prev.edges }),
            band_src: downsample2(&prev.band_src),
        };
        out.push(next);
    }
    out
}

fn make_samples(img: &LevelImages, opts: &RegisterOptions, cap: usize) -> Samples {
    let (grey, edge, band_src) = (&img.grey, &img.edges, &img.band_src);
    let (w, h) = (grey.width as usize, grey.height as usize);
    let band = dilate(band_src, opts.band_radius.max(1));
    let n = w * h;
    let cap = cap.max(1);
    let stride = ((n as f64 / cap as f64).sqrt().ceil() as usize).max(1);
    let etop = (opts.edge_bins.max(2) - 1) as f32;
    let mut s = Samples {
        uv: Vec::new(),
        grey_bin: Vec::new(),
        grey01: Vec::new(),
        edge_bin: Vec::new(),
        band: Vec::new(),
    };
    for (row, y) in (0..h).step_by(stride).enumerate() {
        // Stagger alternate rows so the sample grid does not alias with image structure.
        let x0 = if row % 2 == 1 { stride / 2 } else { 0 };
        for x in (x0..w).step_by(stride) {
            let i = y * w + x;
            s.uv.push([x as f32, y as f32]);
            s.grey01.push(grey.data[i]);
            s.edge_bin
                .push((edge.data[i].clamp(0.0, 1.0) * etop).round() as u8);
            s.band.push(band[i]);
        }
    }
    s
}

/// Grey bins for a level: a joint histogram needs several samples per occupied cell, or
/// its MI rewards sparsity rather than alignment (a coarse level's few hundred band samples
/// in 32x33 cells made wrong optima win), so the count follows the square root of the
/// grey samples (a third of them, an empirical fit), between 8 and `opts.bins`.
fn level_bins(s: &Samples, opts: &RegisterOptions) -> usize {
    let n = match opts.objective {
        Objective::Emi => s.band.iter().filter(|b| **b).count(),
        Objective::Mi => s.band.len(),
    }
    .max(1) as f64;
    let top = opts.bins.clamp(2, 255);
    ((n / 3.0).sqrt().round() as usize).clamp(8.min(top), top)
}

/// Level-to-full-resolution pixel map for a pyramid factor `f` (pixel-centre origin).
pub(super) fn level_to_full(f: f64) -> Matrix3<f64> {
    let o = (f - 1.0) / 2.0;
    Matrix3::new(f, 0.0, o, 0.0, f, o, 0.0, 0.0, 1.0)
}

/// The pyramid of both images, finest first.
pub(super) fn build_levels(
    visual: &ImageF32,
    thermal: &ImageF32,
    opts: &RegisterOptions,
) -> Result<Vec<Level>, RegisterError> {
    let vis = prepare(visual, "visual", opts)?;
    let the = prepare(thermal, "thermal", opts)?;
    let levels = opts
        .levels
        .unwrap_or_else(|| {
            let mut l = 1;
            while l < 4
                && (thermal.height.min(thermal.width) >> l) >= 32
                && (visual.height.min(visual.width) >> l) >= 32
            {
                l += 1;
            }
            l
        })
        .clamp(1, 6);
    let vp = pyramid(vis, levels);
    let tp = pyramid(the, levels);
    let pyr: Vec<Level> = vp
        .into_iter()
        .zip(tp)
        .enumerate()
        .filter(|(_, (v, t))| {
            v.grey.width >= 4 && v.grey.height >= 4 && t.grey.width >= 4 && t.grey.height >= 4
        })
        .map(|(l, (v, t))| {
            // The finest level sets the precision: it gets five times the samples.
            let mut samples = make_samples(
                &t,
                opts,
                if l == 0 {
                    opts.max_samples
                } else {
                    opts.max_samples / 5
                },
            );
            let bins = level_bins(&samples, opts);
            let top = (bins - 1) as f32;
            let etop = (opts.edge_bins.max(2) - 1) as f32;
            samples.grey_bin = samples
                .grey01
                .iter()
                .map(|g| (g * top).round() as u8)
                .collect();
            let (grey_pts, edge_only_pts) =
                Level::pack(&samples, bins, opts.edge_bins, opts.objective);
            Level {
                bins,
                grey_pts,
                edge_only_pts,
                factor: f64::from(1u32 << l),
                moving: ImgLevel {
                    w: v.grey.width as usize,
                    h: v.grey.height as usize,
                    px: v
                        .grey
                        .data
                        .iter()
                        .zip(&v.edges.data)
                        .map(|(g, e)| [g * top, e.clamp(0.0, 1.0) * etop])
                        .collect(),
                },
            }
        })
        .collect();
    Ok(pyr)
}
