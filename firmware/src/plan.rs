//! Motion planning of the PTU commands: rest-to-rest moves and sweeps, from [`Trapezoid`]
//! profiles shared by both axes, checked against the soft limits; and the queue of sweeps
//! flown back to back, each joined to the one before by a blended turn ([`Blend`] per
//! axis) so the head does not stop between scan lines.

use apache_protocol::ptu::{Limits, NackCode, PanTilt, PtuCommand, AXES};
use heapless::Deque;
use libm::{fabsf, sqrtf};

use crate::config::{axis_limits, mdeg, umdeg};
use crate::keepout::at;
use crate::trajectory::{blend_duration, Blend, ScaledProfile, Trapezoid};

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

/// The geometry of a validated sweep, degrees and degrees per second.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Line {
    /// Start of the constant-velocity part.
    pub(crate) a: [f32; AXES],
    /// End of the constant-velocity part.
    pub(crate) b: [f32; AXES],
    /// Velocity along the line, per axis.
    pub(crate) vel: [f32; AXES],
    /// Ramp-in point (where the pass starts from rest).
    pub(crate) p0: [f32; AXES],
    /// Ramp-out point (where the pass comes to rest).
    pub(crate) p3: [f32; AXES],
    /// Path speed.
    v: f32,
    /// Path acceleration of the ramps (the faster axis at its limit).
    acc: f32,
    /// Length of the constant-velocity part.
    len: f32,
    /// Unit direction.
    u: [f32; AXES],
}

/// Validates a sweep from `a` to `b` at path speed `velocity` (millidegrees per second)
/// within `limits`: a positive speed no axis exceeds its limit at, and ramps that stay
/// inside the soft limits.
pub(crate) fn line(
    a: PanTilt,
    b: PanTilt,
    velocity: u32,
    limits: &Limits,
) -> Result<Line, NackCode> {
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
    Ok(Line {
        a: pa,
        b: pb,
        vel: [u[0] * v, u[1] * v],
        p0,
        p3,
        v,
        acc,
        len,
        u,
    })
}

impl Line {
    /// The pass over the line from its ramp-in point: a trapezoid whose cruise phase is
    /// exactly the line.
    pub(crate) fn pass(&self) -> Result<Plan, NackCode> {
        let prof = Trapezoid::new(self.len + 2.0 * self.ramp(), self.v, self.acc)
            .ok_or(NackCode::InvalidArgument)?;
        let window = (prof.cruise_start(), prof.cruise_end());
        Ok(Plan {
            axes: [
                Some(ScaledProfile {
                    start: self.p0[0],
                    scale: self.u[0],
                    profile: prof,
                }),
                Some(ScaledProfile {
                    start: self.p0[1],
                    scale: self.u[1],
                    profile: prof,
                }),
            ],
            segment: Some(window),
        })
    }

    fn ramp(&self) -> f32 {
        self.v * self.v / (2.0 * self.acc)
    }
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
    let l = line(a, b, velocity, limits)?;
    let approach = rest_to_rest(
        from,
        l.p0,
        umdeg(limits.max_vel),
        umdeg(limits.max_acc),
        true,
    )
    .unwrap_or(Plan::STILL);
    Ok((approach, l.pass()?))
}

/// A blended turn from the end of one line to the start of the next: per axis a blend
/// that leaves the first line at its velocity and joins the next at its own, as short as
/// the acceleration limit allows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Turn {
    /// Pan and tilt paths.
    pub(crate) axes: [Blend; AXES],
}

impl Turn {
    /// The box (lowest, highest corner) the turn stays in.
    pub(crate) fn bounds(&self) -> ([f32; AXES], [f32; AXES]) {
        let [p, t] = &self.axes;
        let ((p0, p1), (t0, t1)) = (p.bounds(), t.bounds());
        ([p0, t0], [p1, t1])
    }
}

/// Plans the blended turn from `prev` into `next`; `None` when none fits (no duration
/// keeps the acceleration in bounds, an axis would exceed its speed limit, or the turn
/// would leave the soft limits): the head then stops at `prev`'s ramp-out point and
/// approaches `next` from rest.
pub(crate) fn turn(prev: &Line, next: &Line, limits: &Limits) -> Option<Turn> {
    let max_vel = umdeg(limits.max_vel);
    let max_acc = umdeg(limits.max_acc);
    let axis = |i: usize| {
        (
            at(next.a, i) - at(prev.b, i),
            at(prev.vel, i),
            at(next.vel, i),
        )
    };
    let t = blend_duration(&[axis(0), axis(1)], max_acc)?;
    let blend = |i: usize| {
        Blend::new(
            at(prev.b, i),
            at(prev.vel, i),
            at(next.a, i),
            at(next.vel, i),
            t,
        )
    };
    let axes = [blend(0)?, blend(1)?];
    for (i, c) in axes.iter().enumerate() {
        let (lo, hi) = axis_limits(limits, i);
        let (clo, chi) = c.bounds();
        if c.peak_speed() > max_vel * 1.0001 || clo < lo || chi > hi {
            return None;
        }
    }
    Some(Turn { axes })
}

/// Most sweeps queued behind the one in flight.
pub(crate) const SWEEP_QUEUE: usize = 8;

/// A queued sweep: the command (flown from rest if the turn cannot be blended) and the
/// turn that joins it to the sweep before it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Queued {
    /// The sweep command (as a `Sweep`).
    pub(crate) cmd: PtuCommand,
    /// Its validated geometry.
    pub(crate) line: Line,
    /// The turn into it from the sweep before, if one fits.
    pub(crate) turn: Option<Turn>,
}

/// The sweeps flown back to back: the queue behind the sweep in flight, the last sweep
/// accepted (the next one is blended from it) and the pass a turn in flight leads into.
#[derive(Debug, Clone)]
pub(crate) struct Chain {
    /// Sweeps accepted, not yet started.
    pub(crate) queue: Deque<Queued, SWEEP_QUEUE>,
    /// The last sweep accepted while this chain runs.
    pub(crate) tail: Option<Line>,
    /// The pass the turn in flight leads into.
    pub(crate) after_turn: Option<Plan>,
}

impl Chain {
    /// An empty chain.
    pub(crate) const fn new() -> Self {
        Self {
            queue: Deque::new(),
            tail: None,
            after_turn: None,
        }
    }

    /// Forgets every sweep to come.
    pub(crate) fn clear(&mut self) {
        self.queue.clear();
        self.tail = None;
        self.after_turn = None;
    }

    /// Whether motion is still to come from the chain.
    pub(crate) fn busy(&self) -> bool {
        !self.queue.is_empty() || self.after_turn.is_some()
    }
}
