//! Motion planning of the PTU commands: rest-to-rest moves and sweeps, from [`Trapezoid`]
//! profiles shared by both axes, checked against the soft limits.

use apache_protocol::ptu::{Limits, NackCode, PanTilt, AXES};
use libm::{fabsf, sqrtf};

use crate::config::{axis_limits, mdeg, umdeg};
use crate::trajectory::{ScaledProfile, Trapezoid};

/// A planned motion of both axes, started from the reference positions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Plan {
    pub(crate) axes: [Option<ScaledProfile>; AXES],
    /// Constant-velocity window `(start, end)` in seconds of plan time (sweeps).
    pub(crate) segment: Option<(f32, f32)>,
}

impl Plan {
    /// No motion at all.
    const STILL: Plan = Plan {
        axes: [None, None],
        segment: None,
    };
}

/// Plans a rest-to-rest move from `from` to `to`: one shared profile scaled per axis when
/// `sync` (a straight line, both arrive together), else one profile per axis.
pub(crate) fn rest_to_rest(
    from: [f32; AXES],
    to: [f32; AXES],
    v: f32,
    a: f32,
    sync: bool,
) -> Option<Plan> {
    let d = [to[0] - from[0], to[1] - from[1]];
    let dmax = fabsf(d[0]).max(fabsf(d[1]));
    if dmax <= 0.0 {
        return Some(Plan::STILL);
    }
    let mut axes = [None, None];
    if sync {
        let profile = Trapezoid::new(dmax, v, a)?;
        for (slot, (&di, &f)) in axes.iter_mut().zip(d.iter().zip(from.iter())) {
            if di != 0.0 {
                *slot = Some(ScaledProfile {
                    start: f,
                    scale: di / dmax,
                    profile,
                });
            }
        }
    } else {
        for (slot, (&di, &f)) in axes.iter_mut().zip(d.iter().zip(from.iter())) {
            if di != 0.0 {
                let profile = Trapezoid::new(fabsf(di), v, a)?;
                *slot = Some(ScaledProfile {
                    start: f,
                    scale: if di > 0.0 { 1.0 } else { -1.0 },
                    profile,
                });
            }
        }
    }
    Some(Plan {
        axes,
        segment: None,
    })
}

/// Validates a sweep from `a` to `b` at path speed `velocity` (millidegrees per second)
/// within `limits`, and plans its approach (from the resting references `from`) and its
/// pass, whose cruise phase is exactly the segment.
pub(crate) fn sweep(
    a: PanTilt,
    b: PanTilt,
    velocity: u32,
    from: [f32; AXES],
    limits: &Limits,
) -> Result<(Plan, Plan), NackCode> {
    if velocity == 0 {
        return Err(NackCode::InvalidArgument);
    }
    if !limits.contains(a) || !limits.contains(b) {
        return Err(NackCode::OutOfLimits);
    }
    let max_vel = umdeg(limits.max_vel);
    let max_acc = umdeg(limits.max_acc);
    let pa = [mdeg(a.pan), mdeg(a.tilt)];
    let pb = [mdeg(b.pan), mdeg(b.tilt)];
    let [dx, dy] = [pb[0] - pa[0], pb[1] - pa[1]];
    let len = sqrtf(dx * dx + dy * dy);
    if len <= 0.0 {
        return Err(NackCode::InvalidArgument);
    }
    let u = [dx / len, dy / len];
    let umax = fabsf(u[0]).max(fabsf(u[1]));
    let v = umdeg(velocity);
    // Path speed and acceleration such that no single axis exceeds its limits.
    if v * umax > max_vel * 1.0001 {
        return Err(NackCode::InvalidArgument);
    }
    let acc = max_acc / umax;
    let ramp = v * v / (2.0 * acc);
    let p0 = [pa[0] - u[0] * ramp, pa[1] - u[1] * ramp];
    let p3 = [pb[0] + u[0] * ramp, pb[1] + u[1] * ramp];
    // The box of soft limits is convex, so the straight ramps stay inside iff their
    // ends do; the approach runs between two inside points likewise.
    let inside = |p: [f32; AXES]| {
        p.iter().enumerate().all(|(i, &x)| {
            let (lo, hi) = axis_limits(limits, i);
            x >= lo && x <= hi
        })
    };
    if !inside(p0) || !inside(p3) {
        return Err(NackCode::OutOfLimits);
    }
    let approach = rest_to_rest(from, p0, max_vel, max_acc, true).unwrap_or(Plan::STILL);
    let prof = Trapezoid::new(len + 2.0 * ramp, v, acc).ok_or(NackCode::InvalidArgument)?;
    let window = (prof.cruise_start(), prof.cruise_end());
    let pass = Plan {
        axes: [
            Some(ScaledProfile {
                start: p0[0],
                scale: u[0],
                profile: prof,
            }),
            Some(ScaledProfile {
                start: p0[1],
                scale: u[1],
                profile: prof,
            }),
        ],
        segment: Some(window),
    };
    Ok((approach, pass))
}
