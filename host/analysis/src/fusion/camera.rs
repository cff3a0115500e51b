//! Camera with OpenCV's distortion models: plumb_bob (Brown-Conrady), the 8-coefficient
//! rational model and the equidistant fisheye of `cv::fisheye`.
//!
//! Written here rather than taken from `opencv-ros-camera` / `cam-geom` because the fusion
//! needs three things those crates do not give together: OpenCV's exact plumb_bob formula
//! including `k3` (as `cv::projectPoints` evaluates it), an inverse distortion whose
//! convergence tolerance and iteration budget are explicit and whose failure is a typed
//! error instead of a silently wrong point, and plain `f64` arithmetic that the per-pixel
//! mapping can inline in its hot loop.
//!
//! Conventions: camera (optical) frame x right, y down, z forward; pixel coordinates with
//! the origin at the centre of the top-left pixel (OpenCV).
//!
//! No function here panics on any input.

use thiserror::Error;

/// Largest image side a camera may have, pixels (the largest thermal and depth sensors
/// are a few thousand pixels wide).
pub const MAX_IMAGE_SIDE: u32 = 16_384;

/// Most pixels a camera image may have (64 Mpx: the ray table is then 1 GiB).
pub const MAX_IMAGE_PIXELS: usize = 1 << 26;

/// Checks an image size before anything of that size is allocated: both sides in
/// `1..=MAX_IMAGE_SIDE` and at most [`MAX_IMAGE_PIXELS`] pixels; returns the pixel count.
pub fn check_image_size(width: u32, height: u32) -> Result<usize, CameraError> {
    let too_large = || CameraError::ImageTooLarge { width, height };
    if width == 0 || height == 0 {
        return Err(CameraError::InvalidIntrinsics("zero image size".into()));
    }
    if width > MAX_IMAGE_SIDE || height > MAX_IMAGE_SIDE {
        return Err(too_large());
    }
    let n = usize::try_from(width)
        .ok()
        .zip(usize::try_from(height).ok())
        .and_then(|(w, h)| w.checked_mul(h))
        .ok_or_else(too_large)?;
    if n > MAX_IMAGE_PIXELS {
        return Err(too_large());
    }
    Ok(n)
}

/// Errors of the camera model.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum CameraError {
    /// The inverse distortion did not reach the tolerance within the iteration budget.
    #[error("inverse distortion did not converge at ({x}, {y}) after {iterations} iterations (residual {residual:e})")]
    NoConvergence {
        /// Distorted normalised x that was being inverted.
        x: f64,
        /// Distorted normalised y that was being inverted.
        y: f64,
        /// Iterations spent.
        iterations: usize,
        /// Remaining residual in normalised units.
        residual: f64,
    },
    /// Intrinsic parameters that cannot describe a camera (zero focal length, NaN, ...).
    #[error("invalid intrinsics: {0}")]
    InvalidIntrinsics(String),
    /// The image size is beyond [`MAX_IMAGE_SIDE`] per side or [`MAX_IMAGE_PIXELS`] in all.
    #[error(
        "image size {width}x{height} is too large (at most {MAX_IMAGE_SIDE} per side and {MAX_IMAGE_PIXELS} pixels)"
    )]
    ImageTooLarge {
        /// Width, pixels.
        width: u32,
        /// Height, pixels.
        height: u32,
    },
}

/// Lens distortion models, by their ROS `distortion_model` names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DistortionModel {
    /// Brown-Conrady: radial k1, k2, k3 and tangential p1, p2 (OpenCV's 5 coefficients).
    #[default]
    PlumbBob,
    /// OpenCV's rational model: plumb_bob with the radial factor divided by
    /// `1 + k4 r² + k5 r⁴ + k6 r⁶` (8 coefficients).
    RationalPolynomial,
    /// Equidistant fisheye (`cv::fisheye`, Kannala-Brandt): `θd = θ (1 + k1 θ² + k2 θ⁴ +
    /// k3 θ⁶ + k4 θ⁸)` with θ the angle from the optical axis (4 coefficients).
    Equidistant,
}

impl DistortionModel {
    /// The ROS `distortion_model` name.
    pub fn name(self) -> &'static str {
        match self {
            Self::PlumbBob => "plumb_bob",
            Self::RationalPolynomial => "rational_polynomial",
            Self::Equidistant => "equidistant",
        }
    }
}

/// Distortion coefficients in OpenCV's order. For plumb_bob and rational_polynomial
/// `[k1, k2, p1, p2, k3, k4, k5, k6]` (k4..k6 zero for plumb_bob); for equidistant the four
/// fisheye coefficients are `k1..k4` and `p1`, `p2`, `k5`, `k6` are zero.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Distortion {
    /// Which formula the coefficients belong to.
    pub model: DistortionModel,
    /// Radial r² (fisheye: θ³) coefficient.
    pub k1: f64,
    /// Radial r⁴ (fisheye: θ⁵) coefficient.
    pub k2: f64,
    /// First tangential coefficient.
    pub p1: f64,
    /// Second tangential coefficient.
    pub p2: f64,
    /// Radial r⁶ (fisheye: θ⁷) coefficient.
    pub k3: f64,
    /// Rational denominator r² (fisheye: θ⁹) coefficient.
    pub k4: f64,
    /// Rational denominator r⁴ coefficient.
    pub k5: f64,
    /// Rational denominator r⁶ coefficient.
    pub k6: f64,
}

/// Settings of the iterative inverse distortion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UndistortOptions {
    /// Stop when the re-distorted point is this close to the input (normalised units).
    pub tolerance: f64,
    /// Give up (with [`CameraError::NoConvergence`]) after this many Newton steps.
    pub max_iterations: usize,
}

impl Default for UndistortOptions {
    fn default() -> Self {
        // 1e-12 normalised is ~1e-9 px at f = 1000 px: far below any bar we are held to.
        Self {
            tolerance: 1e-12,
            max_iterations: 50,
        }
    }
}

impl Distortion {
    /// No distortion.
    pub const NONE: Self = Self {
        model: DistortionModel::PlumbBob,
        k1: 0.0,
        k2: 0.0,
        p1: 0.0,
        p2: 0.0,
        k3: 0.0,
        k4: 0.0,
        k5: 0.0,
        k6: 0.0,
    };

    /// Builds from an OpenCV coefficient vector `[k1, k2, p1, p2, k3, k4, k5, k6]`: 4 or 5
    /// entries are plumb_bob, 8 the rational model (plumb_bob when k4..k6 are zero); 12 or
    /// 14 (thin prism, tilt) only with the terms beyond the eighth zero.
    pub fn from_coefficients(c: &[f64]) -> Result<Self, CameraError> {
        let get = |i: usize| c.get(i).copied().unwrap_or(0.0);
        match c.len() {
            0 | 4 | 5 | 8 => {}
            12 | 14 if c[8..].iter().all(|v| *v == 0.0) => {}
            n => {
                return Err(CameraError::InvalidIntrinsics(format!(
                    "{n} distortion coefficients: plumb_bob takes 4 or 5 (k1, k2, p1, p2, k3), rational_polynomial 8 (k4, k5, k6 added); thin-prism and tilt terms are not supported"
                )))
            }
        }
        if c.iter().any(|v| !v.is_finite()) {
            return Err(CameraError::InvalidIntrinsics(
                "non-finite distortion coefficient".into(),
            ));
        }
        let rational = get(5) != 0.0 || get(6) != 0.0 || get(7) != 0.0;
        Ok(Self {
            model: if rational {
                DistortionModel::RationalPolynomial
            } else {
                DistortionModel::PlumbBob
            },
            k1: get(0),
            k2: get(1),
            p1: get(2),
            p2: get(3),
            k3: get(4),
            k4: get(5),
            k5: get(6),
            k6: get(7),
        })
    }

    /// Builds from a ROS `distortion_model` name and its coefficients: `plumb_bob`
    /// (also `radtan`, Kalibr's name), `rational_polynomial`, `equidistant` (also
    /// `fisheye`, `equi`; exactly 4 coefficients); an empty name reads as plumb_bob.
    pub fn from_model(name: &str, c: &[f64]) -> Result<Self, CameraError> {
        match name.trim().to_ascii_lowercase().as_str() {
            "" | "plumb_bob" | "radtan" | "rational_polynomial" => Self::from_coefficients(c),
            "equidistant" | "fisheye" | "equi" => {
                if c.len() != 4 {
                    return Err(CameraError::InvalidIntrinsics(format!(
                        "equidistant takes 4 coefficients (k1..k4), got {}",
                        c.len()
                    )));
                }
                if c.iter().any(|v| !v.is_finite()) {
                    return Err(CameraError::InvalidIntrinsics(
                        "non-finite distortion coefficient".into(),
                    ));
                }
                Ok(Self {
                    model: DistortionModel::Equidistant,
                    k1: c[0],
                    k2: c[1],
                    k3: c[2],
                    k4: c[3],
                    ..Self::NONE
                })
            }
            other => Err(CameraError::InvalidIntrinsics(format!(
                "unsupported distortion model `{other}` (plumb_bob, radtan, rational_polynomial, equidistant)"
            ))),
        }
    }

    /// The coefficients in the order the model's files list them (5, 8 or 4).
    pub fn coefficients(&self) -> Vec<f64> {
        match self.model {
            DistortionModel::PlumbBob => vec![self.k1, self.k2, self.p1, self.p2, self.k3],
            DistortionModel::RationalPolynomial => vec![
                self.k1, self.k2, self.p1, self.p2, self.k3, self.k4, self.k5, self.k6,
            ],
            DistortionModel::Equidistant => vec![self.k1, self.k2, self.k3, self.k4],
        }
    }

    /// True when every coefficient is zero.
    pub fn is_zero(&self) -> bool {
        [
            self.k1, self.k2, self.p1, self.p2, self.k3, self.k4, self.k5, self.k6,
        ]
        .iter()
        .all(|v| *v == 0.0)
            && self.model != DistortionModel::Equidistant
    }

    /// Radial factor of the pinhole models and its derivative by r².
    #[inline]
    fn radial(&self, r2: f64) -> (f64, f64) {
        let num = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        let dnum = self.k1 + r2 * (2.0 * self.k2 + 3.0 * self.k3 * r2);
        if self.model == DistortionModel::PlumbBob {
            return (num, dnum);
        }
        let den = 1.0 + r2 * (self.k4 + r2 * (self.k5 + r2 * self.k6));
        let dden = self.k4 + r2 * (2.0 * self.k5 + 3.0 * self.k6 * r2);
        (num / den, (dnum * den - num * dden) / (den * den))
    }

    /// Fisheye θd(θ) and its derivative.
    #[inline]
    fn theta_d(&self, t: f64) -> (f64, f64) {
        let t2 = t * t;
        let poly = 1.0 + t2 * (self.k1 + t2 * (self.k2 + t2 * (self.k3 + t2 * self.k4)));
        let dpoly =
            t2 * (3.0 * self.k1 + t2 * (5.0 * self.k2 + t2 * (7.0 * self.k3 + t2 * 9.0 * self.k4)));
        (t * poly, 1.0 + dpoly)
    }

    /// Applies the distortion to a normalised point (x/z, y/z), as OpenCV's
    /// `projectPoints` (pinhole models) and `fisheye::projectPoints` (equidistant) do.
    #[inline]
    pub fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        let r2 = x * x + y * y;
        if self.model == DistortionModel::Equidistant {
            let r = r2.sqrt();
            // OpenCV's own guard for the optical axis.
            let scale = if r > 1e-8 {
                self.theta_d(r.atan()).0 / r
            } else {
                1.0
            };
            return (x * scale, y * scale);
        }
        let (radial, _) = self.radial(r2);
        let xy2 = 2.0 * x * y;
        (
            x * radial + self.p1 * xy2 + self.p2 * (r2 + 2.0 * x * x),
            y * radial + self.p1 * (r2 + 2.0 * y * y) + self.p2 * xy2,
        )
    }

    /// Jacobian of [`Distortion::distort`] (pinhole models) as
    /// `[[dxd/dx, dxd/dy], [dyd/dx, dyd/dy]]`.
    fn jacobian(&self, x: f64, y: f64) -> [[f64; 2]; 2] {
        let r2 = x * x + y * y;
        let (radial, dradial) = self.radial(r2);
        [
            [
                radial + 2.0 * x * x * dradial + 2.0 * self.p1 * y + 6.0 * self.p2 * x,
                2.0 * x * y * dradial + 2.0 * self.p1 * x + 2.0 * self.p2 * y,
            ],
            [
                2.0 * x * y * dradial + 2.0 * self.p1 * x + 2.0 * self.p2 * y,
                radial + 2.0 * y * y * dradial + 6.0 * self.p1 * y + 2.0 * self.p2 * x,
            ],
        ]
    }

    /// Inverts the distortion by Newton's method (OpenCV's fixed-point iteration converges
    /// slowly or not at all for strong distortion; Newton converges quadratically and the
    /// residual check makes failure explicit).
    pub fn undistort(
        &self,
        xd: f64,
        yd: f64,
        opts: &UndistortOptions,
    ) -> Result<(f64, f64), CameraError> {
        if self.is_zero() {
            return Ok((xd, yd));
        }
        if self.model == DistortionModel::Equidistant {
            return self.undistort_fisheye(xd, yd, opts);
        }
        let (mut x, mut y) = (xd, yd);
        let mut residual = f64::INFINITY;
        for it in 0..=opts.max_iterations {
            let (fx, fy) = self.distort(x, y);
            let (ex, ey) = (fx - xd, fy - yd);
            residual = ex.hypot(ey);
            if !residual.is_finite() {
                break;
            }
            if residual <= opts.tolerance {
                // A root where the model folds over (negative radial factor or Jacobian)
                // is a ray from behind the lens, not the one the pixel saw.
                let j = self.jacobian(x, y);
                let (radial, _) = self.radial(x * x + y * y);
                if radial > 0.0 && j[0][0] * j[1][1] - j[0][1] * j[1][0] > 0.0 {
                    return Ok((x, y));
                }
                break;
            }
            if it == opts.max_iterations {
                break;
            }
            let j = self.jacobian(x, y);
            let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
            if det.abs() < 1e-12 || !det.is_finite() {
                break;
            }
            let dx = (j[1][1] * ex - j[0][1] * ey) / det;
            let dy = (-j[1][0] * ex + j[0][0] * ey) / det;
            // Damp huge steps: they mean we left the region where the model is monotone.
            let step = dx.hypot(dy);
            let scale = if step > 0.5 { 0.5 / step } else { 1.0 };
            x -= dx * scale;
            y -= dy * scale;
        }
        Err(CameraError::NoConvergence {
            x: xd,
            y: yd,
            iterations: opts.max_iterations,
            residual,
        })
    }

    /// Fisheye inverse: θ from θd by Newton (1-D, monotone where valid), then the pinhole
    /// radius tan θ. Rays at or beyond 90° from the axis have no pinhole point.
    fn undistort_fisheye(
        &self,
        xd: f64,
        yd: f64,
        opts: &UndistortOptions,
    ) -> Result<(f64, f64), CameraError> {
        let rd = xd.hypot(yd);
        if rd <= 1e-12 {
            return Ok((xd, yd));
        }
        let fail = |residual: f64| CameraError::NoConvergence {
            x: xd,
            y: yd,
            iterations: opts.max_iterations,
            residual,
        };
        let mut t = rd.min(1.5);
        let mut residual = f64::INFINITY;
        for _ in 0..=opts.max_iterations {
            let (f, df) = self.theta_d(t);
            residual = (f - rd).abs();
            if !residual.is_finite() {
                break;
            }
            if residual <= opts.tolerance {
                if df > 0.0 && t > 0.0 && t < std::f64::consts::FRAC_PI_2 {
                    let s = t.tan() / rd;
                    return Ok((xd * s, yd * s));
                }
                break;
            }
            if df.abs() < 1e-12 {
                break;
            }
            let step = ((f - rd) / df).clamp(-0.25, 0.25);
            t -= step;
        }
        Err(fail(residual))
    }
}

/// A camera (pinhole intrinsics and a distortion model) and its image size.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraModel {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Focal length in x, pixels.
    pub fx: f64,
    /// Focal length in y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// Skew (`K[0][1]`); zero for every real calibration we read.
    pub skew: f64,
    /// Lens distortion.
    pub distortion: Distortion,
    /// Settings of the inverse distortion.
    pub undistort_options: UndistortOptions,
}

impl CameraModel {
    /// Builds a camera from its intrinsics, checking that they are usable.
    pub fn new(
        width: u32,
        height: u32,
        fx: f64,
        fy: f64,
        cx: f64,
        cy: f64,
        distortion: Distortion,
    ) -> Result<Self, CameraError> {
        let cam = Self {
            width,
            height,
            fx,
            fy,
            cx,
            cy,
            skew: 0.0,
            distortion,
            undistort_options: UndistortOptions::default(),
        };
        cam.validate()?;
        Ok(cam)
    }

    /// Checks focal lengths, principal point and size.
    pub fn validate(&self) -> Result<(), CameraError> {
        let vals = [self.fx, self.fy, self.cx, self.cy, self.skew];
        if vals.iter().any(|v| !v.is_finite()) {
            return Err(CameraError::InvalidIntrinsics("non-finite value".into()));
        }
        if self.fx <= 0.0 || self.fy <= 0.0 {
            return Err(CameraError::InvalidIntrinsics(format!(
                "focal lengths must be positive (fx = {}, fy = {})",
                self.fx, self.fy
            )));
        }
        check_image_size(self.width, self.height)?;
        Ok(())
    }

    /// The 3x3 camera matrix K.
    pub fn k_matrix(&self) -> nalgebra::Matrix3<f64> {
        nalgebra::Matrix3::new(
            self.fx, self.skew, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0,
        )
    }

    /// Projects a point in the camera frame to pixel coordinates; `None` behind the camera.
    #[inline]
    pub fn project(&self, p: [f64; 3]) -> Option<[f64; 2]> {
        if p[2] <= 0.0 || !p[2].is_finite() {
            return None;
        }
        let inv = 1.0 / p[2];
        Some(self.normalized_to_pixel(p[0] * inv, p[1] * inv))
    }

    /// Distorts a normalised point and applies K.
    #[inline]
    pub fn normalized_to_pixel(&self, x: f64, y: f64) -> [f64; 2] {
        let (xd, yd) = self.distortion.distort(x, y);
        [
            self.fx * xd + self.skew * yd + self.cx,
            self.fy * yd + self.cy,
        ]
    }

    /// Back-projects a pixel to the normalised ray `(x, y)` with z = 1 (K⁻¹ then dist⁻¹).
    pub fn pixel_to_normalized(&self, u: f64, v: f64) -> Result<[f64; 2], CameraError> {
        let yd = (v - self.cy) / self.fy;
        let xd = (u - self.cx - self.skew * yd) / self.fx;
        let (x, y) = self.distortion.undistort(xd, yd, &self.undistort_options)?;
        Ok([x, y])
    }

    /// Normalised rays of every pixel, row-major; computed once per camera because the
    /// inverse distortion is the expensive part of the depth mapping.
    pub fn ray_table(&self) -> Result<Vec<[f64; 2]>, CameraError> {
        let mut out = Vec::with_capacity(check_image_size(self.width, self.height)?);
        for v in 0..self.height {
            for u in 0..self.width {
                out.push(self.pixel_to_normalized(f64::from(u), f64::from(v))?);
            }
        }
        Ok(out)
    }

    /// A copy with the image size and intrinsics scaled by `s` (for pyramids and tests);
    /// respects the pixel-centre origin convention.
    pub fn scaled(&self, s: f64) -> Self {
        let mut c = self.clone();
        c.width = ((f64::from(self.width) * s).round() as u32).max(1);
        c.height = ((f64::from(self.height) * s).round() as u32).max(1);
        c.fx *= s;
        c.fy *= s;
        c.skew *= s;
        c.cx = (self.cx + 0.5) * s - 0.5;
        c.cy = (self.cy + 0.5) * s - 0.5;
        c
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn strong() -> Distortion {
        Distortion {
            k1: -0.28,
            k2: 0.09,
            p1: 0.001,
            p2: -0.0015,
            k3: -0.012,
            ..Distortion::NONE
        }
    }

    #[test]
    fn undistort_inverts_rational_and_fisheye() {
        let o = UndistortOptions::default();
        let rational =
            Distortion::from_coefficients(&[0.9, 0.3, 0.001, -0.002, 0.01, 1.2, 0.5, 0.05])
                .unwrap();
        let fisheye =
            Distortion::from_model("equidistant", &[-0.02, 0.004, -0.001, 0.0002]).unwrap();
        for d in [rational, fisheye] {
            for i in -6..=6 {
                for j in -5..=5 {
                    let (x, y) = (f64::from(i) * 0.15, f64::from(j) * 0.15);
                    let (xd, yd) = d.distort(x, y);
                    let (ux, uy) = d.undistort(xd, yd, &o).unwrap();
                    assert!(
                        (ux - x).abs() < 1e-9 && (uy - y).abs() < 1e-9,
                        "{d:?} {x} {y}"
                    );
                }
            }
        }
    }

    #[test]
    fn distort_matches_formula_by_hand() {
        // x = 0.3, y = -0.2: r2 = 0.13, radial = 1 - 0.0364 + 0.001521 - 0.000026364
        let d = strong();
        let (x, y) = (0.3_f64, -0.2_f64);
        let r2 = 0.13_f64;
        let radial = 1.0 - 0.28 * r2 + 0.09 * r2 * r2 - 0.012 * r2 * r2 * r2;
        let xd = x * radial + 2.0 * 0.001 * x * y + -0.0015 * (r2 + 2.0 * x * x);
        let yd = y * radial + 0.001 * (r2 + 2.0 * y * y) + 2.0 * -0.0015 * x * y;
        let got = d.distort(x, y);
        assert!((got.0 - xd).abs() < 1e-15 && (got.1 - yd).abs() < 1e-15);
    }

    #[test]
    fn undistort_inverts_distort() {
        let d = strong();
        let o = UndistortOptions::default();
        for i in -6..=6 {
            for j in -5..=5 {
                let (x, y) = (f64::from(i) * 0.1, f64::from(j) * 0.1);
                let (xd, yd) = d.distort(x, y);
                let (ux, uy) = d.undistort(xd, yd, &o).unwrap();
                assert!((ux - x).abs() < 1e-9 && (uy - y).abs() < 1e-9, "{x} {y}");
            }
        }
    }

    #[test]
    fn image_size_is_checked_before_the_ray_table() {
        assert_eq!(check_image_size(640, 480), Ok(640 * 480));
        assert!(check_image_size(0, 480).is_err());
        for (w, h) in [
            (u32::MAX, u32::MAX),
            (40_000, 40_000),
            (16_385, 1),
            (16_384, 16_384),
        ] {
            assert_eq!(
                check_image_size(w, h),
                Err(CameraError::ImageTooLarge {
                    width: w,
                    height: h
                })
            );
        }
        // A model built field by field is checked too, before the allocation.
        let mut cam =
            CameraModel::new(64, 48, 50.0, 50.0, 31.5, 23.5, Distortion::default()).unwrap();
        assert_eq!(cam.ray_table().unwrap().len(), 64 * 48);
        cam.width = u32::MAX;
        cam.height = u32::MAX;
        assert!(matches!(
            cam.ray_table(),
            Err(CameraError::ImageTooLarge { .. })
        ));
        assert!(cam.validate().is_err());
    }

    #[test]
    fn undistort_reports_non_convergence() {
        // Barrel distortion this strong folds over: points far out have no preimage.
        let d = Distortion {
            k1: -0.9,
            ..Distortion::NONE
        };
        let err = d.undistort(3.0, 3.0, &UndistortOptions::default());
        assert!(matches!(err, Err(CameraError::NoConvergence { .. })));
        // A fisheye point 90° or more off the axis has no pinhole point either.
        let f = Distortion::from_model("equidistant", &[0.0; 4]).unwrap();
        let err = f.undistort(1.7, 0.0, &UndistortOptions::default());
        assert!(matches!(err, Err(CameraError::NoConvergence { .. })));
        let err = d.undistort(3.0, 3.0, &UndistortOptions::default());
        assert!(matches!(err, Err(CameraError::NoConvergence { .. })));
    }

    #[test]
    fn rejects_bad_intrinsics() {
        assert!(CameraModel::new(640, 480, 0.0, 500.0, 320.0, 240.0, Distortion::NONE).is_err());
        assert!(
            CameraModel::new(640, 480, f64::NAN, 500.0, 320.0, 240.0, Distortion::NONE).is_err()
        );
        assert!(Distortion::from_coefficients(&[0.1, 0.0, 0.0]).is_err());
        let r = Distortion::from_coefficients(&[0.1, 0.0, 0.0, 0.0, 0.0, 0.3, 0.0, 0.0]).unwrap();
        assert_eq!(r.model, DistortionModel::RationalPolynomial);
        assert!(Distortion::from_coefficients(&[
            0.1, 0.0, 0.0, 0.0, 0.0, 0.3, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0
        ])
        .is_err());
        assert!(Distortion::from_model("equidistant", &[0.1, 0.0, 0.0]).is_err());
        assert!(Distortion::from_model("kannala_brandt_9", &[0.1]).is_err());
    }
}
