//! Methane volumes and their exact path integrals along a ray segment.
//!
//! Both kinds integrate analytically: a uniform [`GasVolume::Sphere`] gives chord length ×
//! concentration, an axis-aligned anisotropic [`GasVolume::Gaussian`] gives a difference of
//! error functions (`libm`'s `erf`/`erfc`, the fdlibm/musl implementations, accurate to about
//! one ulp; the A&S 7.1.26 approximation's 1.5e-7 absolute error would swamp faint plumes).
//!
//! Vectors are `nalgebra::Vector3<f64>` in the world frame (metres); `dir` must be a unit
//! vector (the callers in [`crate::scene`] normalise it).

use nalgebra::Vector3;

/// A methane volume; transparent to the beams.
#[derive(Debug, Clone, PartialEq)]
pub enum GasVolume {
    /// Uniform concentration inside a sphere (a sealed sample cell).
    Sphere {
        /// Centre, world frame, m.
        center: Vector3<f64>,
        /// Radius, m (> 0).
        radius: f64,
        /// Concentration inside, ppm.
        ppm: f64,
    },
    /// A leak cloud `c(x) = peak_ppm · exp(-½ Σ ((x - center)_i / sigma_i)²)`.
    Gaussian {
        /// Centre (the leak's ground truth), world frame, m.
        center: Vector3<f64>,
        /// Standard deviations along world x, y, z, m (> 0).
        sigma: Vector3<f64>,
        /// Concentration at the centre, ppm.
        peak_ppm: f64,
    },
}

impl GasVolume {
    /// The volume's centre: the ground truth a detected leak is compared with.
    pub fn center(&self) -> Vector3<f64> {
        match self {
            GasVolume::Sphere { center, .. } | GasVolume::Gaussian { center, .. } => *center,
        }
    }

    /// Exact integral of the concentration (ppm·m) along `origin + t·dir`, `t ∈ [0, length]`.
    ///
    /// `dir` must have unit length; a non-positive or non-finite `length` gives 0.
    pub fn column_ppm_m(&self, origin: &Vector3<f64>, dir: &Vector3<f64>, length: f64) -> f64 {
        if !(length.is_finite() && length > 0.0) {
            return 0.0;
        }
        match self {
            GasVolume::Sphere {
                center,
                radius,
                ppm,
            } => sphere_chord(origin, dir, center, *radius, length) * ppm,
            GasVolume::Gaussian {
                center,
                sigma,
                peak_ppm,
            } => gaussian_line_integral(origin, dir, center, sigma, length) * peak_ppm,
        }
    }
}

/// Length of the part of the segment `[0, length]` of the ray that lies inside the sphere.
fn sphere_chord(o: &Vector3<f64>, d: &Vector3<f64>, c: &Vector3<f64>, r: f64, length: f64) -> f64 {
    let w = o - c;
    let b = w.dot(d);
    let disc = b * b - (w.norm_squared() - r * r);
    if disc <= 0.0 {
        return 0.0;
    }
    let s = disc.sqrt();
    let t0 = (-b - s).max(0.0);
    let t1 = (-b + s).min(length);
    (t1 - t0).max(0.0)
}

/// `∫₀^L exp(-½ Σ ((o + t d - c)_i / σ_i)²) dt`, exactly, for a unit `d`.
fn gaussian_line_integral(
    o: &Vector3<f64>,
    d: &Vector3<f64>,
    c: &Vector3<f64>,
    sigma: &Vector3<f64>,
    length: f64,
) -> f64 {
    let w = o - c;
    // Exponent -½ (a t² + 2 b t + q), completed to -½ a (t - t0)² - ½ (q - b²/a).
    let (mut a, mut b, mut q) = (0.0, 0.0, 0.0);
    for i in 0..3 {
        let inv = 1.0 / (sigma[i] * sigma[i]);
        a += d[i] * d[i] * inv;
        b += w[i] * d[i] * inv;
        q += w[i] * w[i] * inv;
    }
    if a <= 0.0 {
        return 0.0;
    }
    let t0 = -b / a;
    let offset = (q - b * b / a).max(0.0);
    let k = (-0.5 * offset).exp();
    if k == 0.0 {
        return 0.0;
    }
    let s = (0.5 * a).sqrt();
    let x0 = s * (0.0 - t0);
    let x1 = s * (length - t0);
    k * (std::f64::consts::PI / (2.0 * a)).sqrt() * erf_diff(x0, x1)
}

/// `erf(x1) - erf(x0)` for `x0 <= x1`, without the cancellation of two values near ±1.
fn erf_diff(x0: f64, x1: f64) -> f64 {
    if x0 >= 0.0 {
        libm::erfc(x0) - libm::erfc(x1)
    } else if x1 <= 0.0 {
        libm::erfc(-x1) - libm::erfc(-x0)
    } else {
        libm::erf(x1) - libm::erf(x0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn v(x: f64, y: f64, z: f64) -> Vector3<f64> {
        Vector3::new(x, y, z)
    }

    #[test]
    fn sphere_chord_through_centre_and_offset() {
        let g = GasVolume::Sphere {
            center: v(3.0, 0.0, 0.0),
            radius: 0.05,
            ppm: 15000.0,
        };
        let c = g.column_ppm_m(&v(0.0, 0.0, 0.0), &v(1.0, 0.0, 0.0), 10.0);
        assert!((c - 1500.0).abs() < 1e-9, "{c}");
        // Offset by half the radius: chord = 2·sqrt(r² - (r/2)²) = r·sqrt(3).
        let c = g.column_ppm_m(&v(0.0, 0.025, 0.0), &v(1.0, 0.0, 0.0), 10.0);
        assert!((c - 0.05 * 3f64.sqrt() * 15000.0).abs() < 1e-9, "{c}");
        // Segment ends in the middle of the sphere: half the chord.
        let c = g.column_ppm_m(&v(0.0, 0.0, 0.0), &v(1.0, 0.0, 0.0), 3.0);
        assert!((c - 750.0).abs() < 1e-9, "{c}");
        // Behind the origin: nothing.
        let c = g.column_ppm_m(&v(0.0, 0.0, 0.0), &v(-1.0, 0.0, 0.0), 10.0);
        assert_eq!(c, 0.0);
    }

    #[test]
    fn gaussian_through_centre_along_each_axis() {
        let sigma = v(0.15, 0.2, 0.1);
        let g = GasVolume::Gaussian {
            center: v(0.0, 0.0, 0.0),
            sigma,
            peak_ppm: 3000.0,
        };
        let root_2pi = (2.0 * std::f64::consts::PI).sqrt();
        for (axis, s) in [
            (v(1.0, 0.0, 0.0), 0.15),
            (v(0.0, 1.0, 0.0), 0.2),
            (v(0.0, 0.0, 1.0), 0.1),
        ] {
            let o = -axis * 5.0;
            let c = g.column_ppm_m(&o, &axis, 10.0);
            let want = 3000.0 * s * root_2pi;
            assert!((c - want).abs() < 1e-9 * want, "{c} vs {want}");
            // Stopping at the centre gives exactly half.
            let c = g.column_ppm_m(&o, &axis, 5.0);
            assert!((c - want / 2.0).abs() < 1e-9 * want, "{c} vs {want}");
        }
    }

    #[test]
    fn gaussian_offset_ray_and_diagonal() {
        let g = GasVolume::Gaussian {
            center: v(0.0, 0.0, 0.0),
            sigma: v(0.1, 0.1, 0.1),
            peak_ppm: 1000.0,
        };
        // A ray along x offset by one sigma in y: peak · exp(-½) · σ √(2π).
        let c = g.column_ppm_m(&v(-3.0, 0.1, 0.0), &v(1.0, 0.0, 0.0), 6.0);
        let want = 1000.0 * (-0.5f64).exp() * 0.1 * (2.0 * std::f64::consts::PI).sqrt();
        assert!((c - want).abs() < 1e-9 * want, "{c} vs {want}");
        // Far in the tail (both erf arguments large): erfc keeps relative precision.
        let c = g.column_ppm_m(&v(1.0, 0.0, 0.0), &v(1.0, 0.0, 0.0), 1.0);
        assert!(c > 0.0 && c < 1e-15, "{c}");
    }
}
