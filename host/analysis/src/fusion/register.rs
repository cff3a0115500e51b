//! Thermal <-> visual registration by edge-based mutual information (EMI), as in the paper:
//! both images are smoothed with the 9x9 Gaussian (σ = 1.85), Canny edges are taken without a
//! second blur, and the objective is the product of the *region-separated* MI (grey values
//! only in a band around the thermal edges) and the MI of the two edge images. Powell's
//! method with Brent line searches maximises it over a similarity (tx, ty, rotation,
//! log-scale) or, optionally, a perspective transform (8 parameters).
//!
//! The paper found EMI slow and sensitive to the start. Here it runs coarse-to-fine over a
//! pyramid (edge maps are area-averaged, which widens the basin at coarse levels; the
//! coarser levels are built from soft edges twice as wide as the finest level's, whose
//! profile is slightly blurred so the objective has no sub-pixel bumps), starts from a
//! small grid of translations (and, without `--init`, from both "same pixel scale"
//! and "same field of view" guesses), carries several candidates down the pyramid before
//! choosing, and evaluates the MI from histograms with linear Parzen binning on a capped
//! sample of thermal pixels. The grey bins follow the samples a level has (up to 32 at the
//! finest, as few as 8 at the coarsest): a sparse joint histogram rewards sparsity, not
//! alignment, and let wrong coarse optima win.
//!
//! The start scoring and the candidates' optimisations are spread over up to four threads,
//! and the finest level's evaluations are split in two halves with histograms of their
//! own, summed in a fixed order: the result is the same, bit for bit, on any number of
//! threads.
//!
//! The result maps thermal pixel coordinates (u, v, 1) to visual pixel coordinates, origin at
//! the centre of the top-left pixel. Nothing here panics on any input image.

use nalgebra::{Matrix3, SMatrix, SVector};
use thiserror::Error;

use super::filters::{
    canny_edges, convolve_separable, dilate, downsample2, gaussian_9x9, gaussian_kernel,
    CannyOptions,
};
use super::images::{quantile_range, ImageF32};
use super::mi::JointHistogram;
use super::powell::{axis_directions, minimize, PowellOptions, PowellResult};
use crate::parallel::par_map;

/// Errors of the registration.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum RegisterError {
    /// An image is too small to register.
    #[error("{which} image is {width}x{height}; at least 16x16 is needed")]
    TooSmall {
        /// "visual" or "thermal".
        which: &'static str,
        /// Width.
        width: u32,
        /// Height.
        height: u32,
    },
    /// An image has no contrast (or only non-finite values).
    #[error("{which} image has no contrast")]
    Flat {
        /// "visual" or "thermal".
        which: &'static str,
    },
    /// The initial guess is unusable (non-positive scale, NaN).
    #[error("invalid initial transform: {0}")]
    BadInit(String),
}

/// Transform family to estimate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum TransformModel {
    /// Rotation, translation and uniform scale (4 parameters).
    #[default]
    Similarity,
    /// Full homography (8 parameters), refined from the similarity.
    Perspective,
}

/// What is maximised.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Objective {
    /// The paper's EMI: region-separated MI × edge-image MI.
    #[default]
    Emi,
    /// Plain grey-value MI over all pixels (the baseline).
    Mi,
}

/// A similarity `u_visual = scale · R(rot_deg) · u_thermal + (tx, ty)` about the pixel origin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Similarity {
    /// Translation x (visual px).
    pub tx: f64,
    /// Translation y (visual px).
    pub ty: f64,
    /// Rotation, degrees (positive turns +u towards +v).
    pub rot_deg: f64,
    /// Uniform scale.
    pub scale: f64,
}

impl Similarity {
    /// The identity.
    pub const IDENTITY: Self = Self {
        tx: 0.0,
        ty: 0.0,
        rot_deg: 0.0,
        scale: 1.0,
    };

    /// The 3x3 matrix of this similarity.
    pub fn homography(&self) -> Matrix3<f64> {
        let (s, c) = self.rot_deg.to_radians().sin_cos();
        let k = self.scale;
        Matrix3::new(k * c, -k * s, self.tx, k * s, k * c, self.ty, 0.0, 0.0, 1.0)
    }

    fn validate(&self) -> Result<(), RegisterError> {
        let ok = [self.tx, self.ty, self.rot_deg, self.scale]
            .iter()
            .all(|v| v.is_finite())
            && self.scale > 0.0;
        if ok {
            Ok(())
        } else {
            Err(RegisterError::BadInit(format!("{self:?}")))
        }
    }
}

/// Settings of [`register`].
#[derive(Debug, Clone, PartialEq)]
pub struct RegisterOptions {
    /// Transform family.
    pub model: TransformModel,
    /// Objective.
    pub objective: Objective,
    /// Initial guess; `None` tries identity and a same-field-of-view guess.
    pub init: Option<Similarity>,
    /// Pyramid levels; `None` picks so the coarsest thermal image is at least 32 px high.
    pub levels: Option<usize>,
    /// Start from a grid of translations around each guess.
    pub multistart: bool,
    /// Half-width of the translation grid (full-resolution visual px).
    pub grid_px: f64,
    /// Histogram bins for grey values at the finest level (coarse levels use fewer).
    pub bins: usize,
    /// Histogram bins for edge images.
    pub edge_bins: usize,
    /// Half-width of the band around thermal edges for the region-separated MI (px).
    pub band_radius: usize,
    /// At most this many thermal pixels are sampled at the finest level, a fifth of it at
    /// coarser ones (the sample grid's stride is a whole number of pixels).
    pub max_samples: usize,
    /// Canny thresholds.
    pub canny: CannyOptions,
    /// Edge images carry the gradient strength near Canny edges instead of 0/1 (sub-pixel
    /// precision; see [`CannyEdges::soft`](super::filters::CannyEdges::soft)).
    pub soft_edges: bool,
    /// Also start from rotations ±`grid_rot_deg` and scales ×(1 ± `grid_scale`).
    pub grid_rot_deg: f64,
    /// Relative scale step of the start grid.
    pub grid_scale: f64,
    /// Threads for the start scoring, the candidates' optimisations and the finest level's
    /// evaluations (0 = the machine's parallelism, at most [`MAX_THREADS`]). The result does
    /// not depend on it.
    pub threads: usize,
}

/// Most threads [`register`] uses.
pub const MAX_THREADS: usize = 4;

impl Default for RegisterOptions {
    fn default() -> Self {
        Self {
            model: TransformModel::Similarity,
            objective: Objective::Emi,
            init: None,
            levels: None,
            multistart: true,
            grid_px: 16.0,
            bins: 32,
            edge_bins: 6,
            band_radius: 3,
            max_samples: 60_000,
            canny: CannyOptions::default(),
            soft_edges: true,
            grid_rot_deg: 3.0,
            grid_scale: 0.06,
            threads: 0,
        }
    }
}

impl RegisterOptions {
    /// The baseline: single-level plain MI from the initial guess, no edges, no grid.
    pub fn plain_mi() -> Self {
        Self {
            objective: Objective::Mi,
            levels: Some(1),
            multistart: false,
            max_samples: 80_000,
            ..Self::default()
        }
    }
}

/// Result of [`register`].
#[derive(Debug, Clone, PartialEq)]
pub struct Registration {
    /// Maps thermal (u, v, 1) to visual pixel coordinates; `H[2][2] = 1`.
    pub homography: Matrix3<f64>,
    /// The best similarity (before any perspective refinement).
    pub similarity: Similarity,
    /// Objective at the result on the full-resolution level (EMI product or plain MI, nats²
    /// or nats).
    pub mi: f64,
    /// Powell iterations over all levels and starts.
    pub iterations: usize,
    /// Objective evaluations over all levels and starts.
    pub evaluations: usize,
}

/// One image's pyramid level: per pixel grey scaled to `[0, bins − 1]` and edge strength
/// scaled to `[0, edge_bins − 1]`, interleaved so one bilinear lookup reads both from the
/// same cache lines.
struct ImgLevel {
    w: usize,
    h: usize,
    px: Vec<[f32; 2]>,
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
struct Pt {
    u: f32,
    v: f32,
    grey_row: u32,
    edge_row: u32,
}

struct Level {
    /// Grey-value bins at this level (fewer where there are few samples).
    bins: usize,
    /// Full-resolution pixels per level pixel.
    factor: f64,
    moving: ImgLevel,
    /// Samples that enter the grey histogram (EMI: those in the edge band; plain MI: all).
    grey_pts: Vec<Pt>,
    /// EMI only: the other samples, which enter the edge histogram alone.
    edge_only_pts: Vec<Pt>,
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
fn level_to_full(f: f64) -> Matrix3<f64> {
    let o = (f - 1.0) / 2.0;
    Matrix3::new(f, 0.0, o, 0.0, f, o, 0.0, 0.0, 1.0)
}

fn make_evaluator<'a>(lv: &'a Level, opts: &RegisterOptions, threads: usize) -> Evaluator<'a> {
    // One extra moving bin each for samples that fall outside the visual image.
    let grey_hist = JointHistogram::new(lv.bins, lv.bins + 1);
    let edge_hist = JointHistogram::new(opts.edge_bins, opts.edge_bins.max(2) + 1);
    Evaluator {
        level: lv,
        objective: opts.objective,
        threads: if lv.grey_pts.len() + lv.edge_only_pts.len() >= MIN_SAMPLES_TO_SPLIT {
            threads
        } else {
            1
        },
        grey: vec![0.0; COPIES * lv.bins.max(1) * (lv.bins + 1)],
        edge: vec![0.0; COPIES * opts.edge_bins.max(1) * (opts.edge_bins.max(2) + 1)],
        grey_hist,
        edge_hist,
    }
}

/// Copies of each histogram: each half of the samples has two, which its loop alternates
/// between (neighbouring samples mostly fall in the same bins, and consecutive additions to
/// one memory cell serialise on the store-to-load latency). The halves can run on two
/// threads; the copies are summed in a fixed order, so the value does not depend on that.
const COPIES: usize = 4;

/// An evaluation with at least this many samples is split over two threads (a thread
/// start costs some 20 µs; the finest level's ~28k samples take ~500 µs).
const MIN_SAMPLES_TO_SPLIT: usize = 16_384;

struct Evaluator<'a> {
    level: &'a Level,
    objective: Objective,
    /// 2 to run the two halves of a large evaluation on two threads.
    threads: usize,
    /// `COPIES` grey histograms' counts, back to back.
    grey: Vec<f64>,
    /// `COPIES` edge histograms' counts, back to back.
    edge: Vec<f64>,
    grey_hist: JointHistogram,
    edge_hist: JointHistogram,
}

/// What one pass of the inner loop adds to: two copies of a histogram's counts, the length
/// of one copy, the top moving value inside the image and the "outside" bin.
struct Target<'a> {
    counts: &'a mut [f64],
    copy_len: usize,
    top: f32,
    outside: usize,
}

impl Target<'_> {
    /// Linear Parzen split of moving value `m` into row `row` of copy `copy`.
    #[inline(always)]
    fn add(&mut self, copy: usize, row: usize, m: f32) {
        // max/min rather than clamp: NaN lands in bin 0 instead of poisoning the counts.
        let m = m.max(0.0).min(self.top);
        // Through i32: a single conversion instruction (m is in [0, top], top < 256).
        let m0 = (m as i32 as usize).min(self.outside.saturating_sub(1));
        let w1 = f64::from(m - m0 as f32);
        let i = copy * self.copy_len + row + m0;
        if let Some(c) = self.counts.get_mut(i) {
            *c += 1.0 - w1;
        }
        if let Some(c) = self.counts.get_mut(i + 1) {
            *c += w1;
        }
    }

    /// One count in the "outside the moving image" bin of row `row`.
    #[inline(always)]
    fn add_outside(&mut self, copy: usize, row: usize) {
        if let Some(c) = self
            .counts
            .get_mut(copy * self.copy_len + row + self.outside)
        {
            *c += 1.0;
        }
    }
}

/// Adds `pts` mapped by `h` (row-major 3x3; affine unless `PERSP`) into `grey` (if `GREY`,
/// moving channel 0) and `edge` (if `EDGE`, channel 1); returns how many fell inside.
#[inline(always)]
fn accumulate<const PERSP: bool, const GREY: bool, const EDGE: bool>(
    pts: &[Pt],
    m: &ImgLevel,
    h: &[f64; 9],
    grey: &mut Target<'_>,
    edge: &mut Target<'_>,
) -> usize {
    let [h00, h01, h02, h10, h11, h12, h20, h21, h22] = *h;
    let (umax, vmax) = ((m.w - 1) as f64, (m.h - 1) as f64);
    let mut valid = 0usize;
    for (k, p) in pts.iter().enumerate() {
        let (u, v) = (f64::from(p.u), f64::from(p.v));
        let (x, y) = if PERSP {
            let wz = h20 * u + h21 * v + h22;
            if wz <= 1e-9 {
                (-1.0, -1.0)
            } else {
                (
                    (h00 * u + h01 * v + h02) / wz,
                    (h10 * u + h11 * v + h12) / wz,
                )
            }
        } else {
            (h00 * u + h01 * v + h02, h10 * u + h11 * v + h12)
        };
        let copy = k % 2;
        let (grow, erow) = (p.grey_row as usize, p.edge_row as usize);
        if !(x >= 0.0 && y >= 0.0 && x <= umax && y <= vmax) {
            if GREY {
                grey.add_outside(copy, grow);
            }
            if EDGE {
                edge.add_outside(copy, erow);
            }
            continue;
        }
        valid += 1;
        // Through i32 (one instruction): 0 <= x, y and the images are far below 2^31 px.
        let x0 = (x as i32 as usize).min(m.w - 2);
        let y0 = (y as i32 as usize).min(m.h - 2);
        let fx = (x - x0 as f64) as f32;
        let fy = (y - y0 as f64) as f32;
        let i = y0 * m.w + x0;
        // In bounds: x0 + 1 < w and y0 + 1 < h, checked above.
        let (Some(top), Some(bottom)) = (m.px.get(i..i + 2), m.px.get(i + m.w..i + m.w + 2)) else {
            continue;
        };
        let lerp = |c: usize| {
            let a = top[0][c] + (top[1][c] - top[0][c]) * fx;
            let b = bottom[0][c] + (bottom[1][c] - bottom[0][c]) * fx;
            a + (b - a) * fy
        };
        if GREY {
            grey.add(copy, grow, lerp(0));
        }
        if EDGE {
            edge.add(copy, erow, lerp(1));
        }
    }
    valid
}

impl Evaluator<'_> {
    /// Objective for a full-resolution homography (higher is better).
    fn value(&mut self, h_full: &Matrix3<f64>) -> f64 {
        let lv = self.level;
        let s = level_to_full(lv.factor);
        let s_inv = Matrix3::new(
            1.0 / lv.factor,
            0.0,
            -(lv.factor - 1.0) / (2.0 * lv.factor),
            0.0,
            1.0 / lv.factor,
            -(lv.factor - 1.0) / (2.0 * lv.factor),
            0.0,
            0.0,
            1.0,
        );
        let h = s_inv * h_full * s;
        if h.iter().any(|v| !v.is_finite()) {
            return 0.0;
        }
        let m = &lv.moving;
        if m.w < 2 || m.h < 2 || m.px.len() != m.w * m.h {
            return 0.0;
        }
        self.grey.iter_mut().for_each(|c| *c = 0.0);
        self.edge.iter_mut().for_each(|c| *c = 0.0);
        let use_edges = self.objective == Objective::Emi;
        let coeffs = [
            h[(0, 0)],
            h[(0, 1)],
            h[(0, 2)],
            h[(1, 0)],
            h[(1, 1)],
            h[(1, 2)],
            h[(2, 0)],
            h[(2, 1)],
            h[(2, 2)],
        ];
        let affine = coeffs[6] == 0.0 && coeffs[7] == 0.0 && coeffs[8] == 1.0;
        let (gp, ep) = (&lv.grey_pts, &lv.edge_only_pts);
        let (gh, eh) = (gp.len() / 2, ep.len() / 2);
        let e_moving = self.edge_hist.moving_bins();
        let (g_len, e_len) = (self.grey.len() / COPIES, self.edge.len() / COPIES);
        let (g0, g1) = self.grey.split_at_mut(2 * g_len);
        let (e0, e1) = self.edge.split_at_mut(2 * e_len);
        let half = |g: &mut [f64], e: &mut [f64], gp: &[Pt], ep: &[Pt]| {
            let mut grey = Target {
                counts: g,
                copy_len: g_len,
                top: (lv.bins.max(1) - 1) as f32,
                outside: lv.bins,
            };
            let mut edge = Target {
                counts: e,
                copy_len: e_len,
                top: e_moving.saturating_sub(2) as f32,
                outside: e_moving - 1,
            };
            let (g, e) = (&mut grey, &mut edge);
            match (affine, use_edges) {
                (true, true) => {
                    accumulate::<false, true, true>(gp, m, &coeffs, g, e)
                        + accumulate::<false, false, true>(ep, m, &coeffs, g, e)
                }
                (false, true) => {
                    accumulate::<true, true, true>(gp, m, &coeffs, g, e)
                        + accumulate::<true, false, true>(ep, m, &coeffs, g, e)
                }
                (true, false) => accumulate::<false, true, false>(gp, m, &coeffs, g, e),
                (false, false) => accumulate::<true, true, false>(gp, m, &coeffs, g, e),
            }
        };
        let (gp0, gp1) = gp.split_at(gh);
        let (ep0, ep1) = ep.split_at(eh);
        let valid = if self.threads >= 2 {
            let (first, second) = std::thread::scope(|sc| {
                let second = std::thread::Builder::new()
                    .spawn_scoped(sc, || half(&mut *g1, &mut *e1, gp1, ep1));
                let first = half(&mut *g0, &mut *e0, gp0, ep0);
                (first, second.ok().and_then(|t| t.join().ok()))
            });
            // A thread the OS refused (or that died): the second half runs here, afresh.
            let second = second.unwrap_or_else(|| {
                g1.iter_mut().for_each(|c| *c = 0.0);
                e1.iter_mut().for_each(|c| *c = 0.0);
                half(g1, e1, gp1, ep1)
            });
            first + second
        } else {
            half(g0, e0, gp0, ep0) + half(g1, e1, gp1, ep1)
        };
        let n = gp.len() + if use_edges { ep.len() } else { 0 };
        self.grey_hist.set_from_copies(&self.grey, gp.len() as f64);
        let value = if use_edges {
            self.edge_hist.set_from_copies(&self.edge, n as f64);
            self.grey_hist.mutual_information() * self.edge_hist.mutual_information()
        } else {
            self.grey_hist.mutual_information()
        };
        // Shrinking the overlap to a lucky corner must not pay: below half the samples the
        // objective fades out.
        let frac = valid as f64 / n.max(1) as f64;
        if frac < 0.5 {
            value * (frac / 0.5).powi(2)
        } else {
            value
        }
    }
}

/// Similarity parameters used by the optimiser: translation of the thermal centre (px) and
/// rotation / log-scale multiplied by the thermal half-diagonal, so one unit of every
/// parameter moves the thermal corners by about one full-resolution pixel.
#[derive(Debug, Clone, Copy)]
struct SimParam {
    /// Thermal image centre (full-res px).
    c: [f64; 2],
    /// Thermal half-diagonal (px).
    radius: f64,
}

impl SimParam {
    fn to_h(self, p: &[f64]) -> Matrix3<f64> {
        let th = p[2] / self.radius;
        let k = (p[3] / self.radius).exp();
        let (s, c) = th.sin_cos();
        let (a, b) = (k * c, k * s);
        // u_v = k R (u − c) + c + t
        let tx = self.c[0] + p[0] - (a * self.c[0] - b * self.c[1]);
        let ty = self.c[1] + p[1] - (b * self.c[0] + a * self.c[1]);
        Matrix3::new(a, -b, tx, b, a, ty, 0.0, 0.0, 1.0)
    }

    fn params_of(self, s: &Similarity) -> [f64; 4] {
        let th = s.rot_deg.to_radians();
        let (sn, cs) = th.sin_cos();
        let (a, b) = (s.scale * cs, s.scale * sn);
        // Centre maps to k R c + t; the parameter is its offset from c.
        let cx = a * self.c[0] - b * self.c[1] + s.tx;
        let cy = b * self.c[0] + a * self.c[1] + s.ty;
        [
            cx - self.c[0],
            cy - self.c[1],
            th * self.radius,
            s.scale.ln() * self.radius,
        ]
    }

    fn to_similarity(self, p: &[f64]) -> Similarity {
        let h = self.to_h(p);
        Similarity {
            tx: h[(0, 2)],
            ty: h[(1, 2)],
            rot_deg: (p[2] / self.radius).to_degrees(),
            scale: (p[3] / self.radius).exp(),
        }
    }
}

/// Homography mapping four source points to four destination points (DLT with h33 = 1).
pub fn homography_from_points(src: &[[f64; 2]; 4], dst: &[[f64; 2]; 4]) -> Option<Matrix3<f64>> {
    let mut a = SMatrix::<f64, 8, 8>::zeros();
    let mut b = SVector::<f64, 8>::zeros();
    for k in 0..4 {
        let ([x, y], [u, v]) = (src[k], dst[k]);
        let r = 2 * k;
        a.set_row(
            r,
            &nalgebra::RowSVector::<f64, 8>::from_row_slice(&[
                x,
                y,
                1.0,
                0.0,
                0.0,
                0.0,
                -u * x,
                -u * y,
            ]),
        );
        a.set_row(
            r + 1,
            &nalgebra::RowSVector::<f64, 8>::from_row_slice(&[
                0.0,
                0.0,
                0.0,
                x,
                y,
                1.0,
                -v * x,
                -v * y,
            ]),
        );
        b[r] = u;
        b[r + 1] = v;
    }
    let h = a.lu().solve(&b)?;
    let m = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], 1.0);
    m.iter().all(|v| v.is_finite()).then_some(m)
}

/// Applies a homography to a point.
pub fn apply_homography(h: &Matrix3<f64>, p: [f64; 2]) -> [f64; 2] {
    let w = h[(2, 0)] * p[0] + h[(2, 1)] * p[1] + h[(2, 2)];
    [
        (h[(0, 0)] * p[0] + h[(0, 1)] * p[1] + h[(0, 2)]) / w,
        (h[(1, 0)] * p[0] + h[(1, 1)] * p[1] + h[(1, 2)]) / w,
    ]
}

/// The pyramid of both images, finest first.
fn build_levels(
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

/// The best `keep` of `scored` (sorted best first) that differ from every better pick by at
/// least `sep` in some parameter: neighbours of a better start mostly climb the same hill.
fn distinct_best(scored: &[(f64, [f64; 4])], keep: usize, sep: f64) -> Vec<Vec<f64>> {
    let mut picked: Vec<Vec<f64>> = Vec::new();
    for (_, p) in scored {
        if picked.len() == keep {
            break;
        }
        if picked
            .iter()
            .all(|q| p.iter().zip(q).any(|(a, b)| (a - b).abs() >= sep))
        {
            picked.push(p.to_vec());
        }
    }
    picked
}

/// Registers `thermal` onto `visual`; see the module docs.
pub fn register(
    visual: &ImageF32,
    thermal: &ImageF32,
    opts: &RegisterOptions,
) -> Result<Registration, RegisterError> {
    if let Some(init) = &opts.init {
        init.validate()?;
    }
    let span = tracing::debug_span!("register", model = ?opts.model, objective = ?opts.objective);
    let _g = span.enter();
    let pyr = build_levels(visual, thermal, opts)?;

    let (tw, th) = (f64::from(thermal.width), f64::from(thermal.height));
    let (vw, vh) = (f64::from(visual.width), f64::from(visual.height));
    let sp = SimParam {
        c: [(tw - 1.0) / 2.0, (th - 1.0) / 2.0],
        radius: 0.5 * tw.hypot(th),
    };
    // Starting guesses.
    let mut bases = Vec::new();
    match opts.init {
        Some(s) => bases.push(s),
        None => {
            bases.push(Similarity::IDENTITY);
            let ratio = (vw / tw + vh / th) / 2.0;
            for k in [1.0, ratio] {
                // Centres aligned: the cameras look the same way.
                let centred = Similarity {
                    tx: (vw - 1.0) / 2.0 - k * sp.c[0],
                    ty: (vh - 1.0) / 2.0 - k * sp.c[1],
                    rot_deg: 0.0,
                    scale: k,
                };
                if (centred.tx.abs() + centred.ty.abs() > 2.0) || (k - 1.0).abs() > 0.02 {
                    bases.push(centred);
                }
            }
        }
    }
    let mut starts: Vec<[f64; 4]> = Vec::new();
    for b in &bases {
        let p = sp.params_of(b);
        if opts.multistart {
            let g = opts.grid_px * b.scale;
            let dr = opts.grid_rot_deg.to_radians() * sp.radius;
            let ds = (1.0 + opts.grid_scale).ln() * sp.radius;
            // Translations to ±2 grid steps: rotation and scale about the pixel origin move
            // the thermal centre by up to ~45 px on their own, beyond a ±1-step grid's basin.
            // Scoring a start at the coarsest level is cheap; only the best few are refined.
            let t_grid = [-2.0 * g, -g, 0.0, g, 2.0 * g];
            for dy in t_grid {
                for dx in t_grid {
                    for da in [-dr, 0.0, dr] {
                        for dk in [-ds, 0.0, ds] {
                            starts.push([p[0] + dx, p[1] + dy, p[2] + da, p[3] + dk]);
                        }
                    }
                }
            }
        } else {
            starts.push(p);
        }
    }

    let threads = match opts.threads {
        0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
        n => n,
    }
    .clamp(1, MAX_THREADS);
    let mut iterations = 0;
    let mut evaluations = 0;
    let coarse = pyr.len() - 1;
    // `split`: threads for each evaluation, where the candidates are not already spread
    // over the threads.
    let powell_at = |lv: &Level, p0: &[f64], iters: usize, split: usize| {
        let mut ev = make_evaluator(lv, opts, split);
        let f = lv.factor;
        minimize(
            |p: &[f64]| -ev.value(&sp.to_h(p)),
            p0,
            axis_directions(&[f, f, f, f]),
            &PowellOptions {
                line_tol: 0.05 * f.max(1.0),
                max_step: 12.0 * f,
                max_iterations: iters,
                max_line_evals: 25,
                ftol: 1e-5,
            },
        )
    };
    // Optimises every candidate at `lv`: one candidate uses the threads inside its
    // evaluations, several are spread over the threads.
    let optimise_all = |lv: &Level, from: &[Vec<f64>], iters: usize| {
        let split = if from.len() == 1 { threads } else { 1 };
        par_map(from, threads, |p| powell_at(lv, p, iters, split))
    };

    // Coarsest level: score every start (best first; stable, so ties keep the starts'
    // order), optimise the best few, keep the winner.
    let chunk = starts.len().div_ceil(threads).max(1);
    let mut scored: Vec<(f64, [f64; 4])> =
        par_map(&starts.chunks(chunk).collect::<Vec<_>>(), threads, |part| {
            let mut ev = make_evaluator(&pyr[coarse], opts, 1);
            part.iter()
                .map(|p| (ev.value(&sp.to_h(p)), *p))
                .collect::<Vec<_>>()
        })
        .into_iter()
        .flatten()
        .collect();
    scored.sort_by(|a, b| b.0.total_cmp(&a.0));
    evaluations += scored.len();
    let keep = if opts.multistart { 4 } else { 1 };
    // Distinct starts only (see `distinct_best`).
    let sep = 0.75 * opts.grid_px;
    let picked = distinct_best(&scored, keep, sep);
    let mut tally = |rs: Vec<PowellResult>| -> Vec<(f64, Vec<f64>)> {
        rs.into_iter()
            .map(|r| {
                evaluations += r.evaluations;
                iterations += r.iterations;
                (r.f, r.x)
            })
            .collect()
    };
    let mut cands = tally(optimise_all(&pyr[coarse], &picked, 6));
    // Several results go finer before one is chosen: the three best coarse ones one level,
    // the two best of those every further level but the last. At coarse levels near-equal
    // optima are common (one of them a few px off the truth) and only a finer level, with
    // its narrower peaks, tells them apart.
    for l in (0..coarse).rev() {
        cands.sort_by(|a, b| a.0.total_cmp(&b.0));
        cands.truncate(match l {
            0 => 1,
            _ if l + 1 == coarse => 3,
            _ => 2,
        });
        let from: Vec<Vec<f64>> = cands.into_iter().map(|c| c.1).collect();
        cands = tally(optimise_all(&pyr[l], &from, 8));
    }
    cands.sort_by(|a, b| a.0.total_cmp(&b.0));
    let p = cands
        .into_iter()
        .next()
        .map(|c| c.1)
        .unwrap_or_else(|| starts[0].to_vec());
    let similarity = sp.to_similarity(&p);
    let mut homography = sp.to_h(&p);
    let mut value = make_evaluator(&pyr[0], opts, threads).value(&homography);

    if opts.model == TransformModel::Perspective {
        let corners = [
            [0.0, 0.0],
            [tw - 1.0, 0.0],
            [tw - 1.0, th - 1.0],
            [0.0, th - 1.0],
        ];
        let base: Vec<[f64; 2]> = corners
            .iter()
            .map(|c| apply_homography(&homography, *c))
            .collect();
        let to_h = |d: &[f64]| {
            let mut dst = [[0.0; 2]; 4];
            for k in 0..4 {
                dst[k] = [base[k][0] + d[2 * k], base[k][1] + d[2 * k + 1]];
            }
            homography_from_points(&corners, &dst)
        };
        let mut d = vec![0.0; 8];
        for l in (0..pyr.len().min(2)).rev() {
            let lv = &pyr[l];
            let mut ev = make_evaluator(lv, opts, threads);
            let f = lv.factor;
            let r = minimize(
                |x: &[f64]| to_h(x).map_or(0.0, |h| -ev.value(&h)),
                &d,
                axis_directions(&[f; 8]),
                &PowellOptions {
                    line_tol: 0.05 * f,
                    max_step: 8.0 * f,
                    max_iterations: 6,
                    max_line_evals: 25,
                    ftol: 1e-5,
                },
            );
            evaluations += r.evaluations;
            iterations += r.iterations;
            d = r.x;
        }
        if let Some(h) = to_h(&d) {
            let v = make_evaluator(&pyr[0], opts, threads).value(&h);
            if v >= value {
                homography = h;
                value = v;
            }
        }
    }
    let h22 = homography[(2, 2)];
    if h22.abs() > 1e-12 {
        homography /= h22;
    }
    tracing::debug!(value, iterations, evaluations, "registered");
    Ok(Registration {
        homography,
        similarity,
        mi: value,
        iterations,
        evaluations,
    })
}

/// Mean distance (thermal px) between the four thermal corners mapped by `estimate` and by
/// `truth`, measured back in the thermal image through `truth⁻¹`.
pub fn corner_error(estimate: &Matrix3<f64>, truth: &Matrix3<f64>, width: u32, height: u32) -> f64 {
    let Some(inv) = truth.try_inverse() else {
        return f64::INFINITY;
    };
    let (w, h) = (f64::from(width) - 1.0, f64::from(height) - 1.0);
    let corners = [[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]];
    corners
        .iter()
        .map(|c| {
            let back = apply_homography(&inv, apply_homography(estimate, *c));
            (back[0] - c[0]).hypot(back[1] - c[1])
        })
        .sum::<f64>()
        / 4.0
}

/// A blended overlay the size of the visual image: visual grey in green/blue, the thermal
/// image warped by `h` in red, so misregistration shows as colour fringes.
pub fn overlay_rgb(visual: &ImageF32, thermal: &ImageF32, h: &Matrix3<f64>) -> Vec<u8> {
    let norm = |img: &ImageF32| quantile_range(&img.data, 0.01, 0.99).unwrap_or((0.0, 1.0));
    let (vl, vh) = norm(visual);
    let (tl, th) = norm(thermal);
    let inv = h.try_inverse().unwrap_or_else(Matrix3::identity);
    let (w, hh) = (visual.width as usize, visual.height as usize);
    let mut out = Vec::with_capacity(w * hh * 3);
    for y in 0..hh {
        for x in 0..w {
            let g = ((visual.data[y * w + x] - vl) / (vh - vl).max(1e-6)).clamp(0.0, 1.0);
            let [u, v] = apply_homography(&inv, [x as f64, y as f64]);
            let t = thermal
                .bilinear(u, v)
                .map(|t| ((t - tl) / (th - tl).max(1e-6)).clamp(0.0, 1.0));
            match t {
                Some(t) => out.extend_from_slice(&[
                    (255.0 * t) as u8,
                    (255.0 * g) as u8,
                    (200.0 * g) as u8,
                ]),
                None => out.extend_from_slice(&[(90.0 * g) as u8; 3]),
            }
        }
    }
    out
}
