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

//!
//! The parts: `pyramid` prepares both images level by level, `evaluator` scores a
//! transform at one level from joint histograms, `search` runs the
//! multi-start coarse-to-fine Powell search.

use nalgebra::{Matrix3, SMatrix, SVector};
use thiserror::Error;

use super::filters::CannyOptions;
use super::images::{quantile_range, ImageF32};

mod evaluator;
mod pyramid;
mod search;

pub use search::register;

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
