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
    // The ends, the middle and the stationary points inside each half (a fixed array, not
    // a vector: this runs for every candidate junction of the region tour).
    let mut ts = [0.0, h, 2.0 * h, f64::NAN, f64::NAN];
    if a1 != 0.0 && (-v0 / a1) > 0.0 && (-v0 / a1) < h {
        ts[3] = -v0 / a1;
    }
    let vm = v0 + a1 * h;
    if a2 != 0.0 && (-vm / a2) > 0.0 && (-vm / a2) < h {
        ts[4] = h - vm / a2;
    }
    let (lo, hi) = ts
        .iter()
        .filter(|t| !t.is_nan())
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

/// How a sweep of the walk (see [`walk`]) is reached.
#[derive(Debug, Clone, Copy)]
enum Join {
    /// A blended turn from the previous sweep, of this duration (it replaces the previous
    /// sweep's ramp-out and this one's ramp-in).
    Turn(f64),
    /// From rest: the slew from where the head is to the sweep's ramp-in.
    Approach(f64),
}

/// One step of the time model's walk over a plan's segments.
#[derive(Debug, Clone, Copy)]
enum Step {
    /// A slew flown on its own; `stopped` is the region and ramp-out time of the sweep it
    /// follows (the head stops after that sweep), if one.
    Slew {
        time: f64,
        stopped: Option<(usize, f64)>,
    },
    /// A sweep of `region`: its line time, its ramp time (each of ramp-in and ramp-out),
    /// the region and ramp time of the sweep right before it (no slew between), and how
    /// it is reached.
    Sweep {
        region: usize,
        line_s: f64,
        ramp_s: f64,
        prev: Option<(usize, f64)>,
        join: Join,
    },
}

/// Walks `segments` from rest at `start` as the firmware flies them, handing each step to
/// `f`; returns the last sweep's region and ramp-out time when no slew follows it. A sweep
/// right after a sweep is joined to it by a blended turn where the firmware would fly one.
/// The one walk behind [`estimate_time`] and [`time_breakdown`].
fn walk(
    segments: &[Segment],
    start: [f64; 2],
    limits: &PtuLimits,
    mut f: impl FnMut(Step),
) -> Option<(usize, f64)> {
    /// A sweep's (from, to, velocity) and its region.
    type Line = (([f64; 2], [f64; 2], f64), usize);
    let mut pos = start;
    // The last sweep, while no slew followed it.
    let mut prev: Option<Line> = None;
    let ramp_of = |p: Option<Line>| p.map(|(l, r)| (r, l.2 / limits.max_acc_deg_s2));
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
                f(Step::Slew {
                    time: slew_time(pos, to, limits),
                    stopped: ramp_of(prev.take()),
                });
                pos = to;
            }
            Segment::Sweep {
                from,
                to,
                velocity_deg_s,
                region,
                ..
            } => {
                let v = velocity_deg_s.max(1e-6);
                let (pre, post) = ramp_points(from, to, v, limits);
                let (_, len) = sweep_dir(from, to);
                let line = (from, to, v);
                let join = match prev.and_then(|(p, _)| turn_time(p, line, limits)) {
                    Some(tt) => Join::Turn(tt),
                    None => Join::Approach(slew_time(pos, pre, limits)),
                };
                f(Step::Sweep {
                    region,
                    line_s: len / v,
                    ramp_s: v / limits.max_acc_deg_s2,
                    prev: ramp_of(prev),
                    join,
                });
                pos = post;
                prev = Some((line, region));
            }
        }
    }
    ramp_of(prev)
}

/// Predicted execution time of `segments` starting at rest at `start`. A sweep right after
/// a sweep is joined to it by a blended turn where the firmware would fly one.
pub fn estimate_time(segments: &[Segment], start: [f64; 2], limits: &PtuLimits) -> f64 {
    let mut t = 0.0;
    walk(segments, start, limits, |step| match step {
        Step::Slew { time, .. } => t += time,
        Step::Sweep {
            line_s,
            ramp_s,
            prev,
            join,
            ..
        } => match join {
            // The previous line's ramp-out (counted already) is replaced by the turn (a turn
            // always has a previous line).
            Join::Turn(tt) => t += tt - prev.map_or(0.0, |(_, ramp)| ramp) + line_s + ramp_s,
            Join::Approach(slew) => t += slew + line_s + 2.0 * ramp_s,
        },
    });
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
    // Time since the last sweep (slews), attributed to the next sweep's approach.
    let mut pending = 0.0;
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
    let last = walk(segments, start, limits, |step| match step {
        Step::Slew { time, stopped } => {
            pending += time;
            if let Some((r, ramp_out)) = stopped {
                // The PTU stops after that sweep: its ramp-out.
                let k = slot(&mut out, r);
                out[k].transfer_s += ramp_out;
            }
        }
        Step::Sweep {
            region,
            line_s,
            ramp_s,
            prev,
            join,
        } => {
            let k = slot(&mut out, region);
            let same = prev.is_some_and(|(r, _)| r == region);
            match join {
                Join::Turn(tt) if same => {
                    out[k].turns += 1;
                    out[k].turn_s += tt;
                }
                Join::Turn(tt) => out[k].transfer_s += tt,
                Join::Approach(slew) => {
                    let approach = pending + slew + ramp_s;
                    let ramp_out = prev.map_or(0.0, |(_, ramp)| ramp);
                    if same {
                        out[k].stops += 1;
                        out[k].stop_s += approach + ramp_out;
                    } else {
                        if let Some((r, _)) = prev {
                            let j = slot(&mut out, r);
                            out[j].transfer_s += ramp_out;
                        }
                        out[k].transfer_s += approach;
                    }
                }
            }
            pending = 0.0;
            out[k].lines += 1;
            out[k].line_s += line_s;
        }
    });
    if let Some((r, ramp_out)) = last {
        let k = slot(&mut out, r);
        out[k].transfer_s += ramp_out;
    }
    // Slews after the last sweep.
    if pending > 0.0 {
        if let Some(last) = out.last_mut() {
            last.transfer_s += pending;
        }
    }
    out
}
