//! Triangulation of a gas source seen from two or more head poses (inspection points).
//!
//! A TDLAS reading is a path integral, so one view gives a beam, not a point: the source lies
//! somewhere along it. Beams towards the same source from head poses a baseline apart cross
//! near it; the least-squares point closest to every beam is the source, with an uncertainty
//! that follows from each beam's angular uncertainty at its range and from the angle between
//! the beams. Beams that are near-parallel (the depth is not observable) or that pass each
//! other further apart than a plume's size (two different sources) are refused.
//!
//! Everything is in one frame (the world frame of `docs/contracts.md`), metres and degrees.

use nalgebra::{Matrix3, SymmetricEigen, Vector3};

/// One beam towards a source: where it starts, where it points and how well.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ray {
    /// Start of the beam (the head's pan/tilt axes), m.
    pub origin_m: [f64; 3],
    /// Direction of the beam (normalised here; need not be a unit vector).
    pub direction: [f64; 3],
    /// 1-σ angular uncertainty of the direction, degrees (> 0).
    pub sigma_deg: f64,
    /// Distance of the first return along the beam, m, if there was one: the gas cannot lie
    /// behind the surface the beam ended on.
    pub max_range_m: Option<f64>,
}

impl Ray {
    /// The beam from `origin_m` at head pan/tilt `pan_deg`/`tilt_deg` of a head turned by
    /// `yaw_deg` about +z: direction `Rz(yaw) · (cos t cos p, cos t sin p, sin t)`.
    pub fn from_pan_tilt(
        origin_m: [f64; 3],
        yaw_deg: f64,
        pan_deg: f64,
        tilt_deg: f64,
        sigma_deg: f64,
    ) -> Self {
        let (sp, cp) = pan_deg.to_radians().sin_cos();
        let (st, ct) = tilt_deg.to_radians().sin_cos();
        let (sy, cy) = yaw_deg.to_radians().sin_cos();
        let d = [ct * cp, ct * sp, st];
        Ray {
            origin_m,
            direction: [cy * d[0] - sy * d[1], sy * d[0] + cy * d[1], d[2]],
            sigma_deg,
            max_range_m: None,
        }
    }
}

/// When beams are accepted as views of one source.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TriangulationLimits {
    /// Smallest angle between two of the beams, degrees: below it the depth along the beams
    /// is not observable.
    pub min_angle_deg: f64,
    /// Size of a plume, m: beams at the same source pass within it of the triangulated point
    /// (plus three of their own σ at that range); a beam further away looks at another source.
    pub max_miss_m: f64,
}

impl Default for TriangulationLimits {
    fn default() -> Self {
        TriangulationLimits {
            min_angle_deg: 3.0,
            max_miss_m: 0.3,
        }
    }
}

/// A triangulated source.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Triangulation {
    /// The least-squares point closest to every beam, m.
    pub position_m: [f64; 3],
    /// 1-σ uncertainty along the worst direction (the largest semi-axis of the error
    /// ellipsoid; along the beams for a short baseline), m.
    pub sigma_m: f64,
    /// Largest distance between the point and one of the beams, m.
    pub miss_m: f64,
    /// Largest angle between two of the beams, degrees.
    pub angle_deg: f64,
    /// Largest distance between two of the beams' origins, m.
    pub baseline_m: f64,
}

/// Why beams were not triangulated.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum TriangulationError {
    /// Fewer than two beams.
    #[error("at least two beams are needed, {0} given")]
    TooFewRays(usize),
    /// A beam has a non-finite or zero direction, origin or uncertainty.
    #[error("beam {0} is not a finite beam with a positive uncertainty")]
    BadRay(usize),
    /// The beams are near-parallel: the depth along them is not observable.
    #[error("beams {angle_deg:.2} deg apart, at least {min_deg:.2} deg needed")]
    NearParallel {
        /// Largest angle between two beams, degrees.
        angle_deg: f64,
        /// The limit, degrees.
        min_deg: f64,
    },
    /// A beam passes the point further than a plume's size: not the same source.
    #[error("beam {ray} passes {miss_m:.3} m from the point, at most {allowed_m:.3} m allowed")]
    TooFarApart {
        /// The beam.
        ray: usize,
        /// Its distance from the point, m.
        miss_m: f64,
        /// What was allowed for it, m.
        allowed_m: f64,
    },
    /// The point lies behind a beam's origin or beyond its first return.
    #[error("the point lies outside beam {0} (behind the head or beyond the surface it hit)")]
    OutsideBeam(usize),
}

fn v(a: [f64; 3]) -> Vector3<f64> {
    Vector3::new(a[0], a[1], a[2])
}

/// The weighted least-squares point closest to the beams: minimises
/// `Σ w_i |(I − d_i d_iᵀ)(x − o_i)|²`; also returns the normal matrix `Σ w_i (I − d_i d_iᵀ)`.
fn closest_point(
    rays: &[(Vector3<f64>, Vector3<f64>)],
    weights: &[f64],
) -> Option<(Vector3<f64>, Matrix3<f64>)> {
    let mut a = Matrix3::zeros();
    let mut b = Vector3::zeros();
    for ((o, d), w) in rays.iter().zip(weights) {
        let p = (Matrix3::identity() - d * d.transpose()) * *w;
        a += p;
        b += p * o;
    }
    let x = a.try_inverse()? * b;
    x.iter().all(|c| c.is_finite()).then_some((x, a))
}

/// Triangulates one source from `rays` (two or more beams from different head poses).
///
/// The point is the least-squares point closest to the beams, each weighted by the inverse
/// variance of its cross-beam position at the point's range (`σ · range`), so a close, sharp
/// view counts more than a far, blurred one. Its uncertainty is the largest semi-axis of the
/// resulting error ellipsoid.
pub fn triangulate(
    rays: &[Ray],
    limits: &TriangulationLimits,
) -> Result<Triangulation, TriangulationError> {
    if rays.len() < 2 {
        return Err(TriangulationError::TooFewRays(rays.len()));
    }
    let mut lines = Vec::with_capacity(rays.len());
    for (i, r) in rays.iter().enumerate() {
        let (o, d) = (v(r.origin_m), v(r.direction));
        let n = d.norm();
        let finite = o.iter().chain(d.iter()).all(|c| c.is_finite());
        let usable = finite && n > 1e-12 && r.sigma_deg.is_finite() && r.sigma_deg > 0.0;
        if !usable {
            return Err(TriangulationError::BadRay(i));
        }
        lines.push((o, d / n));
    }
    let mut angle_deg: f64 = 0.0;
    let mut baseline_m: f64 = 0.0;
    for (i, (oi, di)) in lines.iter().enumerate() {
        for (oj, dj) in lines.iter().skip(i + 1) {
            angle_deg = angle_deg.max(di.dot(dj).clamp(-1.0, 1.0).acos().to_degrees());
            baseline_m = baseline_m.max((oi - oj).norm());
        }
    }
    // NaN angles (impossible for finite unit vectors) would be refused too.
    if angle_deg.is_nan() || angle_deg < limits.min_angle_deg.max(0.0) {
        return Err(TriangulationError::NearParallel {
            angle_deg,
            min_deg: limits.min_angle_deg,
        });
    }
    // First the unweighted point (for the ranges), then once more weighted by each beam's
    // cross-beam variance at that range.
    let sigma_rad: Vec<f64> = rays.iter().map(|r| r.sigma_deg.to_radians()).collect();
    let ones = vec![1.0; lines.len()];
    let (x0, _) = closest_point(&lines, &ones).ok_or(TriangulationError::NearParallel {
        angle_deg,
        min_deg: limits.min_angle_deg,
    })?;
    // A floor of 1 cm keeps a point at a beam's origin from taking all the weight.
    let perp = |x: &Vector3<f64>| -> Vec<f64> {
        lines
            .iter()
            .zip(&sigma_rad)
            .map(|((o, d), s)| (s * d.dot(&(x - o)).abs()).max(0.01))
            .collect()
    };
    let w: Vec<f64> = perp(&x0).iter().map(|s| 1.0 / (s * s)).collect();
    let (x, a) = closest_point(&lines, &w).ok_or(TriangulationError::NearParallel {
        angle_deg,
        min_deg: limits.min_angle_deg,
    })?;
    let sig = perp(&x);
    let mut miss_m: f64 = 0.0;
    for (i, ((o, d), r)) in lines.iter().zip(rays).enumerate() {
        let t = d.dot(&(x - o));
        let miss = ((x - o) - d * t).norm();
        let allowed = limits.max_miss_m.max(0.0) + 3.0 * sig[i];
        if miss.is_nan() || miss > allowed {
            return Err(TriangulationError::TooFarApart {
                ray: i,
                miss_m: miss,
                allowed_m: allowed,
            });
        }
        let beyond = r
            .max_range_m
            .is_some_and(|m| m.is_finite() && t > m + allowed);
        if t <= 0.0 || beyond {
            return Err(TriangulationError::OutsideBeam(i));
        }
        miss_m = miss_m.max(miss);
    }
    let cov = a.try_inverse().ok_or(TriangulationError::NearParallel {
        angle_deg,
        min_deg: limits.min_angle_deg,
    })?;
    let worst = SymmetricEigen::new(cov)
        .eigenvalues
        .iter()
        .fold(0.0f64, |m, e| m.max(*e));
    Ok(Triangulation {
        position_m: [x[0], x[1], x[2]],
        sigma_m: worst.max(0.0).sqrt(),
        miss_m,
        angle_deg,
        baseline_m,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The beam from `origin` through `target`, with `sigma_deg`.
    fn towards(origin: [f64; 3], target: [f64; 3], sigma_deg: f64) -> Ray {
        Ray {
            origin_m: origin,
            direction: [
                target[0] - origin[0],
                target[1] - origin[1],
                target[2] - origin[2],
            ],
            sigma_deg,
            max_range_m: None,
        }
    }

    /// The beam from `origin` aimed at `target` with pan/tilt rounded to `step_deg` (what a
    /// leak's peak on a gas image gives), through [`Ray::from_pan_tilt`] with `yaw_deg`.
    fn aimed(origin: [f64; 3], yaw_deg: f64, target: [f64; 3], step_deg: f64) -> Ray {
        let d = v(target) - v(origin);
        let pan = d[1].atan2(d[0]).to_degrees() - yaw_deg;
        let tilt = d[2].atan2(d[0].hypot(d[1])).to_degrees();
        let round = |a: f64| (a / step_deg).round() * step_deg;
        Ray::from_pan_tilt(origin, yaw_deg, round(pan), round(tilt), step_deg / 2.0)
    }

    fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
        (v(a) - v(b)).norm()
    }

    #[test]
    fn two_poses_3_m_apart_place_a_source_at_6_m_within_a_few_cm() {
        let src = [6.0, 1.5, 1.2];
        let (a, b) = ([0.0, 0.0, 1.0], [0.0, 3.0, 1.0]);
        // Aimed as a gas image would give it: pan/tilt on a 0.1° grid; head B turned 30°.
        let rays = [aimed(a, 0.0, src, 0.1), aimed(b, 30.0, src, 0.1)];
        let t = triangulate(&rays, &TriangulationLimits::default()).unwrap();
        let err = dist(t.position_m, src);
        assert!(err < 0.05, "{t:?} error {err}");
        assert!((t.baseline_m - 3.0).abs() < 1e-9);
        assert!(t.angle_deg > 25.0, "{t:?}");
        // The stated σ covers the error and is of the expected size (σ·r/sin(angle)).
        assert!(t.sigma_m > 0.005 && t.sigma_m < 0.1, "{t:?}");
        assert!(err < 3.0 * t.sigma_m, "{t:?} error {err}");
    }

    #[test]
    fn exact_beams_meet_at_the_source() {
        let src = [4.0, -1.0, 0.5];
        let rays = [
            towards([0.0, 0.0, 1.0], src, 0.2),
            towards([0.0, -2.0, 1.0], src, 0.2),
            towards([1.0, 1.0, 1.5], src, 0.2),
        ];
        let t = triangulate(&rays, &TriangulationLimits::default()).unwrap();
        assert!(dist(t.position_m, src) < 1e-9, "{t:?}");
        assert!(t.miss_m < 1e-9);
    }

    #[test]
    fn the_uncertainty_grows_as_the_baseline_shrinks() {
        let src = [6.0, 0.0, 1.0];
        let sigma = |baseline: f64| {
            let rays = [
                towards([0.0, 0.0, 1.0], src, 0.3),
                towards([0.0, baseline, 1.0], src, 0.3),
            ];
            triangulate(&rays, &TriangulationLimits::default())
                .unwrap()
                .sigma_m
        };
        let (wide, narrow) = (sigma(3.0), sigma(0.6));
        assert!(narrow > 3.0 * wide, "{wide} {narrow}");
    }

    #[test]
    fn parallel_and_near_parallel_beams_are_refused() {
        let limits = TriangulationLimits::default();
        let par = [
            towards([0.0, 0.0, 1.0], [6.0, 0.0, 1.0], 0.1),
            towards([0.0, 1.0, 1.0], [6.0, 1.0, 1.0], 0.1),
        ];
        assert!(matches!(
            triangulate(&par, &limits),
            Err(TriangulationError::NearParallel { .. })
        ));
        // 0.2 m apart at 10 m: about 1.1°, below the 3° limit.
        let near = [
            towards([0.0, 0.0, 1.0], [10.0, 0.0, 1.0], 0.1),
            towards([0.0, 0.2, 1.0], [10.0, 0.0, 1.0], 0.1),
        ];
        assert!(matches!(
            triangulate(&near, &limits),
            Err(TriangulationError::NearParallel { .. })
        ));
    }

    #[test]
    fn beams_at_two_different_sources_are_not_merged() {
        // Two leaks 1.5 m apart, each seen from one pose: the beams cross nowhere near.
        let rays = [
            towards([0.0, 0.0, 1.0], [6.0, 0.0, 1.0], 0.1),
            towards([0.0, 3.0, 1.0], [6.0, 1.5, 2.5], 0.1),
        ];
        assert!(matches!(
            triangulate(&rays, &TriangulationLimits::default()),
            Err(TriangulationError::TooFarApart { .. })
        ));
        // Beams crossing behind the heads, or beyond the wall one of them hit, are not a source.
        let behind = [
            towards([0.0, 0.0, 1.0], [-6.0, 0.0, 1.0], 0.1),
            towards([0.0, 3.0, 1.0], [-6.0, 0.0, 1.0], 0.1),
        ];
        let mut r = behind;
        r[0].direction = [1.0, 0.0, 0.0];
        r[1].direction = [1.0, 0.5, 0.0];
        assert!(triangulate(&r, &TriangulationLimits::default()).is_err());
        let mut walled = [
            towards([0.0, 0.0, 1.0], [6.0, 1.5, 1.0], 0.1),
            towards([0.0, 3.0, 1.0], [6.0, 1.5, 1.0], 0.1),
        ];
        walled[0].max_range_m = Some(3.0);
        assert_eq!(
            triangulate(&walled, &TriangulationLimits::default()),
            Err(TriangulationError::OutsideBeam(0))
        );
    }

    #[test]
    fn bad_input_is_an_error_not_a_panic() {
        let good = towards([0.0; 3], [1.0, 0.0, 0.0], 0.1);
        let limits = TriangulationLimits::default();
        assert_eq!(
            triangulate(&[good], &limits),
            Err(TriangulationError::TooFewRays(1))
        );
        for bad in [
            Ray {
                direction: [0.0; 3],
                ..good
            },
            Ray {
                origin_m: [f64::NAN, 0.0, 0.0],
                ..good
            },
            Ray {
                sigma_deg: 0.0,
                ..good
            },
        ] {
            assert_eq!(
                triangulate(&[good, bad], &limits),
                Err(TriangulationError::BadRay(1))
            );
        }
    }
}
