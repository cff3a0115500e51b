//! Trajectory generation: rest-to-rest trapezoidal profiles and limit-aware velocity ramps.
//!
//! A [`Trapezoid`] is a unit-free 1-D profile `s(t)` from 0 to `distance`. Several axes that
//! share one profile scaled by per-axis factors move on a straight line in joint space and
//! arrive together; this is how synchronised moves and sweeps are built (a sweep is a
//! trapezoid whose cruise phase is exactly the requested segment).

use libm::{fabsf, sqrtf};

/// Reference state of one axis at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Reference {
    /// Position, degrees.
    pub pos: f32,
    /// Velocity, degrees per second.
    pub vel: f32,
    /// Acceleration, degrees per second squared.
    pub acc: f32,
}

/// A rest-to-rest trapezoidal (or triangular) profile over `distance >= 0`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trapezoid {
    distance: f32,
    /// Peak velocity actually reached.
    v_peak: f32,
    acc: f32,
    /// End of the acceleration phase, s.
    t_acc: f32,
    /// End of the cruise phase, s.
    t_cruise_end: f32,
    /// Total duration, s.
    t_total: f32,
}

impl Trapezoid {
    /// Plans a profile over `distance` with speed limit `vel` and acceleration `acc`.
    ///
    /// Returns `None` if a parameter is not finite or not positive (a zero distance is a
    /// valid, empty profile).
    pub fn new(distance: f32, vel: f32, acc: f32) -> Option<Self> {
        let valid = distance.is_finite() && distance >= 0.0;
        if !(valid && vel.is_finite() && vel > 0.0 && acc.is_finite() && acc > 0.0) {
            return None;
        }
        // Below v²/a there is no room to reach `vel`: the profile is a triangle.
        let v_peak = if distance * acc < vel * vel {
            sqrtf(distance * acc)
        } else {
            vel
        };
        let t_acc = v_peak / acc;
        let d_acc = 0.5 * v_peak * t_acc;
        let t_cruise = if v_peak > 0.0 {
            (distance - 2.0 * d_acc).max(0.0) / v_peak
        } else {
            0.0
        };
        let t_cruise_end = t_acc + t_cruise;
        Some(Self {
            distance,
            v_peak,
            acc,
            t_acc,
            t_cruise_end,
            t_total: t_cruise_end + t_acc,
        })
    }

    /// Total duration, seconds.
    pub fn duration(&self) -> f32 {
        self.t_total
    }

    /// End of the acceleration phase (start of cruise), seconds.
    pub fn cruise_start(&self) -> f32 {
        self.t_acc
    }

    /// End of the cruise phase (start of deceleration), seconds.
    pub fn cruise_end(&self) -> f32 {
        self.t_cruise_end
    }

    /// Distance covered, velocity and acceleration at time `t` (clamped to the profile).
    pub fn sample(&self, t: f32) -> Reference {
        if t <= 0.0 || self.t_total <= 0.0 {
            return Reference::default();
        }
        if t >= self.t_total {
            return Reference {
                pos: self.distance,
                vel: 0.0,
                acc: 0.0,
            };
        }
        if t < self.t_acc {
            return Reference {
                pos: 0.5 * self.acc * t * t,
                vel: self.acc * t,
                acc: self.acc,
            };
        }
        let d_acc = 0.5 * self.v_peak * self.t_acc;
        if t < self.t_cruise_end {
            return Reference {
                pos: d_acc + self.v_peak * (t - self.t_acc),
                vel: self.v_peak,
                acc: 0.0,
            };
        }
        let r = self.t_total - t;
        Reference {
            pos: self.distance - 0.5 * self.acc * r * r,
            vel: self.acc * r,
            acc: -self.acc,
        }
    }
}

/// One axis following a shared [`Trapezoid`] scaled by `scale` from `start`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScaledProfile {
    /// Position at `t = 0`, degrees.
    pub start: f32,
    /// Degrees of this axis per unit of the profile's distance (signed).
    pub scale: f32,
    /// The shared profile.
    pub profile: Trapezoid,
}

impl ScaledProfile {
    /// The axis reference at time `t`.
    pub fn sample(&self, t: f32) -> Reference {
        let s = self.profile.sample(t);
        Reference {
            pos: self.start + self.scale * s.pos,
            vel: self.scale * s.vel,
            acc: self.scale * s.acc,
        }
    }
}

/// The path of one axis through a blended turn between two scan lines: from position
/// `start` at velocity `v0`, constant acceleration `a1` for the first half of `duration`
/// and `a2` for the second, reaching a given end position and velocity. A pan reversal
/// (same position, opposite velocity) comes out as one constant deceleration, a tilt step
/// from rest to rest as bang-bang: both time-optimal at the acceleration limit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Blend {
    /// Position at `t = 0`, degrees.
    pub start: f32,
    v0: f32,
    a1: f32,
    a2: f32,
    half: f32,
}

/// The two accelerations of a [`Blend`] over `d` degrees from `v0` to `v1` with half
/// duration `h`: `a1 = d/h² − (3v0 + v1)/(2h)`, `a2 = −d/h² + (v0 + 3v1)/(2h)`.
fn blend_acc(d: f32, v0: f32, v1: f32, h: f32) -> (f32, f32) {
    let a1 = d / (h * h) - (3.0 * v0 + v1) / (2.0 * h);
    let a2 = -d / (h * h) + (v0 + 3.0 * v1) / (2.0 * h);
    (a1, a2)
}

impl Blend {
    /// The blend from `(p0, v0)` to `(p1, v1)` in `duration` seconds (`None` unless the
    /// duration is finite and positive).
    pub fn new(p0: f32, v0: f32, p1: f32, v1: f32, duration: f32) -> Option<Self> {
        if !(duration.is_finite() && duration > 0.0) {
            return None;
        }
        let half = 0.5 * duration;
        let (a1, a2) = blend_acc(p1 - p0, v0, v1, half);
        Some(Self {
            start: p0,
            v0,
            a1,
            a2,
            half,
        })
    }

    /// Duration, seconds.
    pub fn duration(&self) -> f32 {
        2.0 * self.half
    }

    /// The reference at time `t`, clamped to the blend's span.
    pub fn sample(&self, t: f32) -> Reference {
        let t = t.clamp(0.0, self.duration());
        if t < self.half {
            return Reference {
                pos: self.start + t * (self.v0 + 0.5 * self.a1 * t),
                vel: self.v0 + self.a1 * t,
                acc: self.a1,
            };
        }
        let h = self.half;
        let pm = self.start + h * (self.v0 + 0.5 * self.a1 * h);
        let vm = self.v0 + self.a1 * h;
        let r = t - h;
        Reference {
            pos: pm + r * (vm + 0.5 * self.a2 * r),
            vel: vm + self.a2 * r,
            acc: self.a2,
        }
    }

    /// Largest speed over the span (the velocity is piecewise linear: at an end or at the
    /// switch).
    pub fn peak_speed(&self) -> f32 {
        let mid = self.v0 + self.a1 * self.half;
        let end = mid + self.a2 * self.half;
        fabsf(self.v0).max(fabsf(mid)).max(fabsf(end))
    }

    /// Lowest and highest position over the span (at an end, at the switch or where a
    /// half's velocity crosses zero).
    pub fn bounds(&self) -> (f32, f32) {
        let mut lo = f32::INFINITY;
        let mut hi = f32::NEG_INFINITY;
        let mut visit = |t: f32| {
            let p = self.sample(t).pos;
            lo = lo.min(p);
            hi = hi.max(p);
        };
        visit(0.0);
        visit(self.half);
        visit(self.duration());
        if self.a1 != 0.0 {
            let t = -self.v0 / self.a1;
            if t > 0.0 && t < self.half {
                visit(t);
            }
        }
        if self.a2 != 0.0 {
            let vm = self.v0 + self.a1 * self.half;
            let t = -vm / self.a2;
            if t > 0.0 && t < self.half {
                visit(self.half + t);
            }
        }
        (lo, hi)
    }
}

/// Relative slack of the blend's acceleration check (the shortest duration sits exactly on
/// a constraint, which rounding may put a hair outside).
const BLEND_SLACK: f32 = 1e-4;

/// Shortest duration of a blended turn: per axis `(distance, start velocity, end velocity)`,
/// each axis a [`Blend`] of the same duration whose accelerations never exceed `acc`.
///
/// A blend's accelerations are `(±d ∓ k·h)/h²` over the half duration `h`, with
/// `k = (3v0 + v1)/2` or `(v0 + 3v1)/2`, so each bound `|a| ≤ acc` holds outside the roots
/// of a quadratic in `h`; the shortest feasible duration is twice the smallest such root at
/// which every bound holds. `None` if no root works (the caller then stops between the
/// lines).
pub fn blend_duration(axes: &[(f32, f32, f32)], acc: f32) -> Option<f32> {
    if !(acc.is_finite() && acc > 0.0) {
        return None;
    }
    let lim = acc * (1.0 + BLEND_SLACK);
    let fits = |h: f32| {
        h.is_finite()
            && h > 0.0
            && axes.iter().all(|&(d, v0, v1)| {
                let (a1, a2) = blend_acc(d, v0, v1, h);
                fabsf(a1) <= lim && fabsf(a2) <= lim
            })
    };
    let mut best: Option<f32> = None;
    for &(d, v0, v1) in axes {
        for k in [0.5 * (3.0 * v0 + v1), 0.5 * (v0 + 3.0 * v1)] {
            for s in [1.0f32, -1.0] {
                // acc·h² + s·k·h − s·d ≥ 0: roots (−s·k ± √(k² + 4·s·acc·d)) / (2·acc).
                let disc = k * k + 4.0 * s * acc * d;
                if disc < 0.0 {
                    continue;
                }
                let r = sqrtf(disc);
                for h in [(-s * k - r) / (2.0 * acc), (-s * k + r) / (2.0 * acc)] {
                    if fits(h) && best.is_none_or(|b| h < b) {
                        best = Some(h);
                    }
                }
            }
        }
    }
    best.map(|h| 2.0 * h)
}

/// Advances a velocity-controlled reference by `dt` towards `target_vel` at `acc`, braking
/// so that it never passes `min`/`max` (the soft limits): the speed towards a limit is capped
/// at `sqrt(2 · acc · distance)`, and the position is clamped onto the limit.
///
/// Returns whether a limit is constraining the motion.
pub fn ramp_step(
    r: &mut Reference,
    target_vel: f32,
    acc: f32,
    min: f32,
    max: f32,
    dt: f32,
) -> bool {
    let mut target = target_vel;
    let mut limited = false;
    // The braking cap uses the deceleration available in one more step, so the discrete
    // ramp reaches zero speed at the limit rather than overshooting it.
    let room_hi = (max - r.pos).max(0.0);
    let room_lo = (r.pos - min).max(0.0);
    let cap_hi = sqrtf(2.0 * acc * room_hi);
    let cap_lo = sqrtf(2.0 * acc * room_lo);
    if target > cap_hi {
        target = cap_hi;
        limited = true;
    }
    if target < -cap_lo {
        target = -cap_lo;
        limited = true;
    }
    let dv_max = acc * dt;
    let dv = (target - r.vel).clamp(-dv_max, dv_max);
    let v0 = r.vel;
    // Near a limit the cap itself may fall faster than `acc` allows; follow the cap there
    // (the excess deceleration is at most one step's worth).
    let mut v1 = v0 + dv;
    if v1 > cap_hi {
        v1 = cap_hi;
    }
    if v1 < -cap_lo {
        v1 = -cap_lo;
    }
    r.acc = if dt > 0.0 { (v1 - v0) / dt } else { 0.0 };
    r.vel = v1;
    r.pos += 0.5 * (v0 + v1) * dt;
    if r.pos >= max && target_vel >= 0.0 {
        r.pos = max;
        if r.vel > 0.0 {
            r.vel = 0.0;
        }
        limited = true;
    }
    if r.pos <= min && target_vel <= 0.0 {
        r.pos = min;
        if r.vel < 0.0 {
            r.vel = 0.0;
        }
        limited = true;
    }
    if fabsf(r.vel) < 1e-6 && fabsf(target) < 1e-6 {
        r.vel = 0.0;
    }
    limited
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::indexing_slicing)]
mod tests {
    use super::*;

    #[test]
    fn trapezoid_reaches_distance_and_respects_limits() {
        for &(d, v, a) in &[
            (30.0f32, 60.0, 120.0),
            (0.5, 60.0, 120.0),
            (340.0, 10.0, 120.0),
        ] {
            let p = Trapezoid::new(d, v, a).unwrap();
            let mut prev = 0.0;
            let n = 10_000;
            for i in 0..=n {
                let t = p.duration() * i as f32 / n as f32;
                let s = p.sample(t);
                assert!(s.vel <= v * 1.0001 && s.vel >= 0.0);
                assert!(s.acc.abs() <= a * 1.0001);
                assert!(s.pos + 1e-3 >= prev, "monotonic");
                prev = s.pos;
            }
            assert!((p.sample(p.duration()).pos - d).abs() < 1e-4);
        }
        // 30° at 60°/s, 120°/s²: 0.5 s ramps, 0.5 s cruise.
        let p = Trapezoid::new(30.0, 60.0, 120.0).unwrap();
        assert!((p.duration() - 1.0).abs() < 1e-5);
    }

    #[test]
    fn bad_parameters_are_rejected() {
        assert!(Trapezoid::new(-1.0, 1.0, 1.0).is_none());
        assert!(Trapezoid::new(1.0, 0.0, 1.0).is_none());
        assert!(Trapezoid::new(1.0, 1.0, f32::NAN).is_none());
    }

    #[test]
    fn ramp_stops_at_the_limit() {
        let mut r = Reference::default();
        let dt = 1e-3;
        let mut max_pos = f32::MIN;
        for _ in 0..5000 {
            ramp_step(&mut r, 60.0, 120.0, -10.0, 10.0, dt);
            max_pos = max_pos.max(r.pos);
        }
        assert!(max_pos <= 10.0);
        assert!((r.pos - 10.0).abs() < 1e-3 && r.vel == 0.0);
        for _ in 0..5000 {
            ramp_step(&mut r, -60.0, 120.0, -10.0, 10.0, dt);
            assert!(r.pos >= -10.0);
        }
    }
}
