//! The PTU time model: trapezoidal slews, constant-velocity sweeps with their ramps.

use crate::planning::{PtuLimits, Segment};

/// Time for one axis to move `d` degrees from rest to rest (trapezoid or triangle profile).
pub fn axis_time(d: f64, vmax: f64, amax: f64) -> f64 {
    let d = d.abs();
    if d < 1e-12 {
        return 0.0;
    }
    if d >= vmax * vmax / amax {
        d / vmax + vmax / amax
    } else {
        2.0 * (d / amax).sqrt()
    }
}

/// Slew time between two pan/tilt points at full PTU speed (axes move together).
pub fn slew_time(from: [f64; 2], to: [f64; 2], limits: &PtuLimits) -> f64 {
    axis_time(to[0] - from[0], limits.max_vel_deg_s, limits.max_acc_deg_s2).max(axis_time(
        to[1] - from[1],
        limits.max_vel_deg_s,
        limits.max_acc_deg_s2,
    ))
}

fn sub(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    [a[0] - b[0], a[1] - b[1]]
}

fn norm(a: [f64; 2]) -> f64 {
    (a[0] * a[0] + a[1] * a[1]).sqrt()
}

/// Unit direction and length of a sweep; a zero-length sweep points along +pan.
pub(super) fn sweep_dir(from: [f64; 2], to: [f64; 2]) -> ([f64; 2], f64) {
    let d = sub(to, from);
    let l = norm(d);
    if l < 1e-12 {
        ([1.0, 0.0], 0.0)
    } else {
        ([d[0] / l, d[1] / l], l)
    }
}

/// Ramp length `v²/(2a)` of a sweep at velocity `v`.
pub fn ramp_deg(v: f64, limits: &PtuLimits) -> f64 {
    v * v / (2.0 * limits.max_acc_deg_s2)
}

/// Ramp-in and ramp-out points of a sweep.
pub fn ramp_points(
    from: [f64; 2],
    to: [f64; 2],
    v: f64,
    limits: &PtuLimits,
) -> ([f64; 2], [f64; 2]) {
    let (dir, _) = sweep_dir(from, to);
    let r = ramp_deg(v, limits);
    (
        [from[0] - dir[0] * r, from[1] - dir[1] * r],
        [to[0] + dir[0] * r, to[1] + dir[1] * r],
    )
}

/// Predicted execution time of `segments` starting at rest at `start`.
pub fn estimate_time(segments: &[Segment], start: [f64; 2], limits: &PtuLimits) -> f64 {
    let mut pos = start;
    let mut t = 0.0;
    for s in segments {
        match *s {
            Segment::Slew { to } => {
                t += slew_time(pos, to, limits);
                pos = to;
            }
            Segment::Sweep {
                from,
                to,
                velocity_deg_s,
                ..
            } => {
                let v = velocity_deg_s.max(1e-6);
                let (pre, post) = ramp_points(from, to, v, limits);
                let (_, len) = sweep_dir(from, to);
                t += slew_time(pos, pre, limits) + len / v + 2.0 * v / limits.max_acc_deg_s2;
                pos = post;
            }
        }
    }
    t
}
