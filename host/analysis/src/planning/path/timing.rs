//! The PTU time model: trapezoidal slews, constant-velocity sweeps with their ramps, and the
//! blended turns the firmware flies between sweeps queued back to back.
//!
//! It follows the firmware's planner (`apache-firmware`'s `plan` and `trajectory`) formula
//! for formula: a sweep directly followed by another (no slew between them) is queued on the
//! PTU, which joins the two lines with a blended turn when one fits inside the soft limits
//! (each axis two constant-acceleration halves of a common duration, as short as the
//! acceleration limit allows) and otherwise stops at the ramp-out and approaches the next
//! line from rest.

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

/// The two accelerations of a blend over `d` from `v0` to `v1` with half duration `h`.
fn blend_acc(d: f64, v0: f64, v1: f64, h: f64) -> (f64, f64) {
    (
        d / (h * h) - (3.0 * v0 + v1) / (2.0 * h),
        -d / (h * h) + (v0 + 3.0 * v1) / (2.0 * h),
    )
}

/// Relative slack of the blend's acceleration check (as the firmware's).
const BLEND_SLACK: f64 = 1e-4;

/// Shortest duration of a blended turn, per axis `(distance, start velocity, end
/// velocity)`: every axis runs constant acceleration `a1` for the first half and `a2` for
/// the second, both within `acc` (see the firmware's `blend_duration`). `None` if none fits.
pub fn blend_duration(axes: &[(f64, f64, f64)], acc: f64) -> Option<f64> {
    if !(acc.is_finite() && acc > 0.0) {
        return None;
    }
    let lim = acc * (1.0 + BLEND_SLACK);
    let fits = |h: f64| {
        h.is_finite()
            && h > 0.0
            && axes.iter().all(|&(d, v0, v1)| {
                let (a1, a2) = blend_acc(d, v0, v1, h);
                a1.abs() <= lim && a2.abs() <= lim
            })
    };
    let mut best: Option<f64> = None;
    for &(d, v0, v1) in axes {
        for k in [0.5 * (3.0 * v0 + v1), 0.5 * (v0 + 3.0 * v1)] {
            for s in [1.0f64, -1.0] {
                let disc = k * k + 4.0 * s * acc * d;
                if disc < 0.0 {
                    continue;
                }
                let r = disc.sqrt();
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

/// Extremes of one axis's blend from `(p0, v0)` with accelerations `a1`, `a2` over halves
/// of `h`: lowest position, highest position, peak speed.
fn blend_extent(p0: f64, v0: f64, (a1, a2): (f64, f64), h: f64) -> (f64, f64, f64) {
    let at = |t: f64| {
        if t < h {
            p0 + t * (v0 + 0.5 * a1 * t)
        } else {
            let vm = v0 + a1 * h;
            let r = t - h;
            p0 + h * (v0 + 0.5 * a1 * h) + r * (vm + 0.5 * a2 * r)
        }
    };
    let mut ts = vec![0.0, h, 2.0 * h];
    if a1 != 0.0 && (-v0 / a1) > 0.0 && (-v0 / a1) < h {
        ts.push(-v0 / a1);
    }
    let vm = v0 + a1 * h;
    if a2 != 0.0 && (-vm / a2) > 0.0 && (-vm / a2) < h {
        ts.push(h - vm / a2);
    }
    let (lo, hi) = ts
        .iter()
        .map(|&t| at(t))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p), hi.max(p))
        });
    let peak = v0.abs().max(vm.abs()).max((vm + a2 * h).abs());
    (lo, hi, peak)
}

/// Duration of the blended turn the firmware flies from the end of sweep `prev` into the
/// start of sweep `next` (each `(from, to, velocity)`), or `None` when it would stop
/// between them instead: no duration keeps the accelerations in bounds, an axis would
/// exceed the speed limit, or the turn would leave the soft limits.
pub fn turn_time(
    prev: ([f64; 2], [f64; 2], f64),
    next: ([f64; 2], [f64; 2], f64),
    limits: &PtuLimits,
) -> Option<f64> {
    let (u0, _) = sweep_dir(prev.0, prev.1);
    let (u1, _) = sweep_dir(next.0, next.1);
    let v0 = [u0[0] * prev.2, u0[1] * prev.2];
    let v1 = [u1[0] * next.2, u1[1] * next.2];
    let axes = [0, 1].map(|i| (next.0[i] - prev.1[i], v0[i], v1[i]));
    let t = blend_duration(&axes, limits.max_acc_deg_s2)?;
    let h = 0.5 * t;
    for (i, lim) in [limits.pan_deg, limits.tilt_deg].into_iter().enumerate() {
        let (d, a, b) = axes[i];
        let (lo, hi, peak) = blend_extent(prev.1[i], a, blend_acc(d, a, b, h), h);
        if peak > limits.max_vel_deg_s * 1.0001 || lo < lim[0] || hi > lim[1] {
            return None;
        }
    }
    Some(t)
}

/// Predicted execution time of `segments` starting at rest at `start`. A sweep right after
/// a sweep is joined to it by a blended turn where the firmware would fly one.
pub fn estimate_time(segments: &[Segment], start: [f64; 2], limits: &PtuLimits) -> f64 {
    let mut pos = start;
    let mut t = 0.0;
    let mut prev: Option<([f64; 2], [f64; 2], f64)> = None;
    for (i, s) in segments.iter().enumerate() {
        match *s {
            Segment::Slew { to } => {
                // A slew straight from a sweep to the next sweep's ramp-in (what securing a
                // plan adds) is left to the PTU, which has that sweep queued: the lines are
                // blended as if the slew were not there (or, with no turn, the PTU flies this
                // same slew).
                if let (
                    Some(_),
                    Some(Segment::Sweep {
                        from,
                        to: end,
                        velocity_deg_s,
                        ..
                    }),
                ) = (prev, segments.get(i + 1))
                {
                    let pre = ramp_points(*from, *end, velocity_deg_s.max(1e-6), limits).0;
                    if (pre[0] - to[0]).hypot(pre[1] - to[1]) < 1e-6 {
                        continue;
                    }
                }
                t += slew_time(pos, to, limits);
                pos = to;
                prev = None;
            }
            Segment::Sweep {
                from,
                to,
                velocity_deg_s,
                ..
            } => {
                let v = velocity_deg_s.max(1e-6);
                let ramp_t = v / limits.max_acc_deg_s2;
                let (pre, post) = ramp_points(from, to, v, limits);
                let (_, len) = sweep_dir(from, to);
                let line = (from, to, v);
                match prev.and_then(|p| turn_time(p, line, limits).map(|tt| (p, tt))) {
                    // The previous line's ramp-out (counted already) is replaced by the turn.
                    Some((p, tt)) => t += tt - p.2 / limits.max_acc_deg_s2 + len / v + ramp_t,
                    None => t += slew_time(pos, pre, limits) + len / v + 2.0 * ramp_t,
                }
                pos = post;
                prev = Some(line);
            }
        }
    }
    t
}

/// Where the predicted time of one region's sweeps goes (see [`time_breakdown`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RegionTime {
    /// Index of the region (`Segment::Sweep::region`).
    pub region: usize,
    /// Number of sweeps.
    pub lines: usize,
    /// Σ length / velocity of its sweeps, s.
    pub line_s: f64,
    /// Blended turns between two of its sweeps: how many.
    pub turns: usize,
    /// Their time, s.
    pub turn_s: f64,
    /// Changes of line inside the region where the PTU stops (ramp-out, slew, ramp-in).
    pub stops: usize,
    /// Their time, s.
    pub stop_s: f64,
    /// Getting into the region from the plan's start or the previous region (a blended turn,
    /// or ramp-out, slews and ramp-in), and for the plan's last region its final ramp-out, s.
    pub transfer_s: f64,
}

/// Splits [`estimate_time`] of `segments` by region: line time, blended turns and stops
/// inside each region, and the transfers into it. The parts add up to `estimate_time`
/// (up to rounding). Regions appear in the order the plan first enters them.
pub fn time_breakdown(
    segments: &[Segment],
    start: [f64; 2],
    limits: &PtuLimits,
) -> Vec<RegionTime> {
    let mut out: Vec<RegionTime> = Vec::new();
    let mut pos = start;
    // Time since the last sweep (slews), attributed to the next sweep's approach.
    let mut pending = 0.0;
    // The last sweep (from, to, velocity) and its region.
    type Line = ([f64; 2], [f64; 2], f64);
    let mut prev: Option<(Line, usize)> = None;
    let slot = |out: &mut Vec<RegionTime>, region: usize| -> usize {
        match out.iter().position(|r| r.region == region) {
            Some(i) => i,
            None => {
                out.push(RegionTime {
                    region,
                    ..RegionTime::default()
                });
                out.len() - 1
            }
        }
    };
    for (i, s) in segments.iter().enumerate() {
        match *s {
            Segment::Slew { to } => {
                // The same rule as `estimate_time`: a slew straight to the next sweep's
                // ramp-in after a sweep is the PTU's (blended or flown as this slew).
                if let (
                    Some(_),
                    Some(Segment::Sweep {
                        from,
                        to: end,
                        velocity_deg_s,
                        ..
                    }),
                ) = (prev, segments.get(i + 1))
                {
                    let pre = ramp_points(*from, *end, velocity_deg_s.max(1e-6), limits).0;
                    if (pre[0] - to[0]).hypot(pre[1] - to[1]) < 1e-6 {
                        continue;
                    }
                }
                pending += slew_time(pos, to, limits);
                pos = to;
                if let Some((p, r)) = prev.take() {
                    // The PTU stops after that sweep: its ramp-out.
                    let k = slot(&mut out, r);
                    out[k].transfer_s += p.2 / limits.max_acc_deg_s2;
                }
            }
            Segment::Sweep {
                from,
                to,
                velocity_deg_s,
                region,
                ..
            } => {
                let v = velocity_deg_s.max(1e-6);
                let ramp_t = v / limits.max_acc_deg_s2;
                let (pre, post) = ramp_points(from, to, v, limits);
                let (_, len) = sweep_dir(from, to);
                let line = (from, to, v);
                let k = slot(&mut out, region);
                let same = prev.is_some_and(|(_, r)| r == region);
                match prev.and_then(|(p, _)| turn_time(p, line, limits)) {
                    Some(tt) if same => {
                        out[k].turns += 1;
                        out[k].turn_s += tt;
                    }
                    Some(tt) => out[k].transfer_s += tt,
                    None => {
                        let approach = pending + slew_time(pos, pre, limits) + ramp_t;
                        let ramp_out = prev.map_or(0.0, |(p, _)| p.2 / limits.max_acc_deg_s2);
                        if same {
                            out[k].stops += 1;
                            out[k].stop_s += approach + ramp_out;
                        } else {
                            if let Some((_, r)) = prev {
                                let j = slot(&mut out, r);
                                out[j].transfer_s += ramp_out;
                            }
                            out[k].transfer_s += approach;
                        }
                    }
                }
                pending = 0.0;
                out[k].lines += 1;
                out[k].line_s += len / v;
                pos = post;
                prev = Some((line, region));
            }
        }
    }
    if let Some((p, r)) = prev {
        let k = slot(&mut out, r);
        out[k].transfer_s += p.2 / limits.max_acc_deg_s2;
    }
    // Slews after the last sweep.
    if pending > 0.0 {
        if let Some(last) = out.last_mut() {
            last.transfer_s += pending;
        }
    }
    out
}
