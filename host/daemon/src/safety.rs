//! Soft limits and keep-out zones: every target, slew path and sweep (ramps included) is
//! checked here before it reaches the PTU. Slews that would cross a keep-out box are routed
//! around it through the box's corners (a small visibility graph); sweeps are clipped to the
//! parts outside the boxes.

use apache_analysis::planning::{PtuLimits, Segment, Window};

use super::config::KeepOut;

/// Clearance kept around keep-out boxes when routing and clipping, degrees.
const CLEARANCE_DEG: f64 = 0.5;

/// Why a motion was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SafetyError {
    /// A point lies outside the soft limits.
    #[error("[{0:.3}, {1:.3}] deg is outside the soft limits")]
    OutsideLimits(f64, f64),
    /// A point lies inside a keep-out zone.
    #[error("[{0:.3}, {1:.3}] deg is inside a keep-out zone")]
    InKeepOut(f64, f64),
    /// No path around the keep-out zones exists within the limits.
    #[error("no path around the keep-out zones")]
    NoRoute,
    /// A value is not finite.
    #[error("non-finite angle")]
    NotFinite,
}

/// The limits and keep-out zones of the head.
#[derive(Debug, Clone)]
pub struct Safety {
    /// Soft limits and dynamics.
    pub limits: PtuLimits,
    /// Keep-out boxes.
    pub keep_out: Vec<KeepOut>,
}

fn in_box(k: &KeepOut, p: [f64; 2], grow: f64) -> bool {
    p[0] > k.pan_deg[0] - grow
        && p[0] < k.pan_deg[1] + grow
        && p[1] > k.tilt_deg[0] - grow
        && p[1] < k.tilt_deg[1] + grow
}

/// Parameter interval `(t0, t1)` of segment `a`→`b` inside the open box grown by `grow`
/// (Liang–Barsky), if any.
fn clip_box(k: &KeepOut, a: [f64; 2], b: [f64; 2], grow: f64) -> Option<(f64, f64)> {
    let d = [b[0] - a[0], b[1] - a[1]];
    let lo = [k.pan_deg[0] - grow, k.tilt_deg[0] - grow];
    let hi = [k.pan_deg[1] + grow, k.tilt_deg[1] + grow];
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for i in 0..2 {
        if d[i].abs() < 1e-12 {
            if a[i] <= lo[i] || a[i] >= hi[i] {
                return None;
            }
        } else {
            let (mut u, mut v) = ((lo[i] - a[i]) / d[i], (hi[i] - a[i]) / d[i]);
            if u > v {
                std::mem::swap(&mut u, &mut v);
            }
            t0 = t0.max(u);
            t1 = t1.min(v);
        }
    }
    (t1 - t0 > 1e-9).then_some((t0, t1))
}

fn lerp(a: [f64; 2], b: [f64; 2], t: f64) -> [f64; 2] {
    [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t]
}

/// The straight-line distance between two poses, degrees.
pub(crate) fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

impl Safety {
    /// Checks one pose against the limits and the keep-out zones.
    pub fn check_point(&self, p: [f64; 2]) -> Result<(), SafetyError> {
        if !(p[0].is_finite() && p[1].is_finite()) {
            return Err(SafetyError::NotFinite);
        }
        let l = &self.limits;
        let eps = 1e-6;
        if p[0] < l.pan_deg[0] - eps
            || p[0] > l.pan_deg[1] + eps
            || p[1] < l.tilt_deg[0] - eps
            || p[1] > l.tilt_deg[1] + eps
        {
            return Err(SafetyError::OutsideLimits(p[0], p[1]));
        }
        if self.keep_out.iter().any(|k| in_box(k, p, 0.0)) {
            return Err(SafetyError::InKeepOut(p[0], p[1]));
        }
        Ok(())
    }

    /// Whether the straight pan/tilt path `a`→`b` stays inside the limits and out of every box.
    pub fn path_clear(&self, a: [f64; 2], b: [f64; 2]) -> bool {
        self.check_point(a).is_ok()
            && self.check_point(b).is_ok()
            && self
                .keep_out
                .iter()
                .all(|k| clip_box(k, a, b, 0.0).is_none())
    }

    /// Whether the straight path `a`→`b` crosses no keep-out box, boxes that contain `a`
    /// excepted (a head already inside one may leave it). Limits are not checked.
    pub fn leg_clear(&self, a: [f64; 2], b: [f64; 2]) -> bool {
        self.keep_out
            .iter()
            .filter(|k| !in_box(k, a, 0.0))
            .all(|k| clip_box(k, a, b, 0.0).is_none())
    }

    /// Whether `p` lies inside the soft limits (keep-outs not considered).
    pub fn within_limits(&self, p: [f64; 2]) -> bool {
        !matches!(
            self.check_point(p),
            Err(SafetyError::OutsideLimits(..) | SafetyError::NotFinite)
        )
    }

    /// Waypoints from `a` to `b` (excluding `a`, ending at `b`) whose straight legs avoid every
    /// keep-out zone: `[b]` when the direct path is clear, else a shortest route through the
    /// boxes' (slightly grown) corners.
    ///
    /// ```
    /// use apache_daemon::{KeepOut, Safety};
    /// use apache_analysis::planning::PtuLimits;
    /// let s = Safety {
    ///     limits: PtuLimits::default(),
    ///     keep_out: vec![KeepOut { pan_deg: [-5.0, 5.0], tilt_deg: [-5.0, 5.0] }],
    /// };
    /// let route = s.route([-10.0, 0.0], [10.0, 0.0]).unwrap();
    /// assert!(route.len() > 1); // around the box, not through it
    /// assert_eq!(route.last(), Some(&[10.0, 0.0]));
    /// assert!(s.route([-10.0, 0.0], [0.0, 0.0]).is_err()); // the target is inside the box
    /// ```
    pub fn route(&self, a: [f64; 2], b: [f64; 2]) -> Result<Vec<[f64; 2]>, SafetyError> {
        self.check_point(b)?;
        if !(a[0].is_finite() && a[1].is_finite()) {
            return Err(SafetyError::NotFinite);
        }
        // Clear already — or the head is inside a box (the config changed): leave by the
        // straight path rather than refuse to move at all.
        if self
            .keep_out
            .iter()
            .all(|k| clip_box(k, a, b, 0.0).is_none())
            || self.keep_out.iter().any(|k| in_box(k, a, 0.0))
        {
            return Ok(vec![b]);
        }
        // Visibility graph over start, goal and the grown corners of every box.
        let g = CLEARANCE_DEG;
        let mut nodes = vec![a, b];
        for k in &self.keep_out {
            for p in [k.pan_deg[0] - g, k.pan_deg[1] + g] {
                for t in [k.tilt_deg[0] - g, k.tilt_deg[1] + g] {
                    if self.check_point([p, t]).is_ok() {
                        nodes.push([p, t]);
                    }
                }
            }
        }
        let n = nodes.len();
        let mut best = vec![f64::INFINITY; n];
        let mut prev = vec![usize::MAX; n];
        let mut done = vec![false; n];
        best[0] = 0.0;
        for _ in 0..n {
            let Some(u) = (0..n)
                .filter(|&i| !done[i] && best[i].is_finite())
                .min_by(|&i, &j| best[i].total_cmp(&best[j]))
            else {
                break;
            };
            done[u] = true;
            if u == 1 {
                break;
            }
            for v in 0..n {
                if done[v] || !self.path_clear(nodes[u], nodes[v]) {
                    continue;
                }
                let c = best[u] + dist(nodes[u], nodes[v]);
                if c < best[v] {
                    best[v] = c;
                    prev[v] = u;
                }
            }
        }
        if !best[1].is_finite() {
            return Err(SafetyError::NoRoute);
        }
        let mut path = vec![];
        let mut v = 1;
        while v != 0 {
            path.push(nodes[v]);
            v = prev[v];
        }
        path.reverse();
        Ok(path)
    }

    /// The parts of the sweep `from`→`to` whose flight, ramps of length `ramp` included, stays
    /// out of every keep-out box and inside the limits; shorter than `min_len` parts dropped.
    pub fn clip_sweep(
        &self,
        from: [f64; 2],
        to: [f64; 2],
        ramp: f64,
        min_len: f64,
    ) -> Vec<([f64; 2], [f64; 2])> {
        let len = dist(from, to);
        if !(len.is_finite() && ramp.is_finite()) {
            return Vec::new();
        }
        let dir = if len > 1e-12 {
            [(to[0] - from[0]) / len, (to[1] - from[1]) / len]
        } else {
            [1.0, 0.0]
        };
        // Forbidden parameter intervals along the line (in degrees from `from`), each box
        // grown by the ramp so a ramp never reaches into it.
        let mut bad: Vec<(f64, f64)> = Vec::new();
        for k in &self.keep_out {
            if let Some((t0, t1)) = clip_box(k, from, to, CLEARANCE_DEG.min(ramp.max(0.05))) {
                bad.push((t0 * len - ramp, t1 * len + ramp));
            }
        }
        bad.sort_by(|x, y| x.0.total_cmp(&y.0));
        let mut parts = Vec::new();
        let mut s = 0.0;
        for (b0, b1) in bad {
            if b0 > s {
                parts.push((s, b0.min(len)));
            }
            s = s.max(b1);
        }
        if s < len {
            parts.push((s, len));
        }
        // The ramps must stay inside the soft limits: shrink each part so they do.
        let (la, lb) = self.line_in_limits(from, dir);
        parts
            .into_iter()
            .map(|(a, b)| (a.max(la + ramp), b.min(lb - ramp)))
            .filter(|(a, b)| b - a >= min_len.max(1e-6) || (len < 1e-9 && b >= a))
            .map(|(a, b)| {
                (
                    [from[0] + dir[0] * a, from[1] + dir[1] * a],
                    [from[0] + dir[0] * b, from[1] + dir[1] * b],
                )
            })
            .collect()
    }

    /// The interval of `s` (degrees along unit `dir` from `p`) that lies inside the limits.
    fn line_in_limits(&self, p: [f64; 2], dir: [f64; 2]) -> (f64, f64) {
        let l = &self.limits;
        let lo = [l.pan_deg[0], l.tilt_deg[0]];
        let hi = [l.pan_deg[1], l.tilt_deg[1]];
        let (mut a, mut b) = (f64::NEG_INFINITY, f64::INFINITY);
        for i in 0..2 {
            if dir[i].abs() < 1e-12 {
                if p[i] < lo[i] || p[i] > hi[i] {
                    return (1.0, 0.0);
                }
            } else {
                let (mut u, mut v) = ((lo[i] - p[i]) / dir[i], (hi[i] - p[i]) / dir[i]);
                if u > v {
                    std::mem::swap(&mut u, &mut v);
                }
                a = a.max(u);
                b = b.min(v);
            }
        }
        (a, b)
    }

    /// Makes a plan safe: sweeps clipped to their allowed parts (ramps included), every
    /// slew and every gap between motions routed around the keep-out zones. `start` is where
    /// the head is when the plan begins. Returns the safe segments.
    pub fn secure_plan(
        &self,
        segments: &[Segment],
        start: [f64; 2],
    ) -> Result<Vec<Segment>, SafetyError> {
        let mut out = Vec::new();
        let mut pos = start;
        for s in segments {
            match *s {
                Segment::Slew { to } => {
                    if self.check_point(to).is_err() {
                        // An unreachable waypoint is skipped; the next motion routes from here.
                        continue;
                    }
                    for w in self.route(pos, to)? {
                        out.push(Segment::Slew { to: w });
                    }
                    pos = to;
                }
                Segment::Sweep {
                    from,
                    to,
                    velocity_deg_s,
                    risk,
                    region,
                } => {
                    let v = velocity_deg_s.min(self.limits.max_vel_deg_s);
                    let ramp = v * v / (2.0 * self.limits.max_acc_deg_s2);
                    for (a, b) in self.clip_sweep(from, to, ramp, 0.05) {
                        let len = dist(a, b).max(1e-9);
                        let dir = [(b[0] - a[0]) / len, (b[1] - a[1]) / len];
                        let ramp_in = [a[0] - dir[0] * ramp, a[1] - dir[1] * ramp];
                        if dist(pos, ramp_in) > 1e-6 {
                            for w in self.route(pos, ramp_in)? {
                                out.push(Segment::Slew { to: w });
                            }
                        }
                        out.push(Segment::Sweep {
                            from: a,
                            to: b,
                            velocity_deg_s: v,
                            risk,
                            region,
                        });
                        pos = [b[0] + dir[0] * ramp, b[1] + dir[1] * ramp];
                    }
                }
            }
        }
        Ok(out)
    }

    /// Checks that a window lies inside the limits and is not entirely forbidden.
    pub fn check_window(&self, w: &Window) -> Result<(), SafetyError> {
        for p in [[w.pan_deg[0], w.tilt_deg[0]], [w.pan_deg[1], w.tilt_deg[1]]] {
            if !(p[0].is_finite() && p[1].is_finite()) {
                return Err(SafetyError::NotFinite);
            }
            let l = &self.limits;
            if p[0] < l.pan_deg[0]
                || p[0] > l.pan_deg[1]
                || p[1] < l.tilt_deg[0]
                || p[1] > l.tilt_deg[1]
            {
                return Err(SafetyError::OutsideLimits(p[0], p[1]));
            }
        }
        let covered = self.keep_out.iter().any(|k| {
            k.pan_deg[0] <= w.pan_deg[0]
                && k.pan_deg[1] >= w.pan_deg[1]
                && k.tilt_deg[0] <= w.tilt_deg[0]
                && k.tilt_deg[1] >= w.tilt_deg[1]
        });
        if covered {
            let c = lerp(
                [w.pan_deg[0], w.tilt_deg[0]],
                [w.pan_deg[1], w.tilt_deg[1]],
                0.5,
            );
            return Err(SafetyError::InKeepOut(c[0], c[1]));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use apache_analysis::planning::Risk;
    use proptest::prelude::*;

    fn safety() -> Safety {
        Safety {
            limits: PtuLimits::default(),
            keep_out: vec![KeepOut {
                pan_deg: [-5.0, 5.0],
                tilt_deg: [-5.0, 5.0],
            }],
        }
    }

    #[test]
    fn routes_around_a_box() {
        let s = safety();
        assert_eq!(
            s.route([-10.0, 8.0], [10.0, 8.0]).unwrap(),
            vec![[10.0, 8.0]]
        );
        let r = s.route([-10.0, 0.0], [10.0, 0.0]).unwrap();
        assert!(r.len() >= 3);
        let mut p = [-10.0, 0.0];
        for w in r {
            assert!(s.path_clear(p, w));
            p = w;
        }
        assert!(s.route([0.0, 0.0], [1.0, 1.0]).is_err());
        assert!(s.route([0.0, 0.0], [200.0, 1.0]).is_err());
    }

    #[test]
    fn legs_may_leave_a_box_but_never_cross_one() {
        let s = safety();
        assert!(!s.leg_clear([-10.0, 0.0], [10.0, 0.0]));
        assert!(s.leg_clear([-10.0, 8.0], [10.0, 8.0]));
        // Inside the box (the configuration changed): leaving it is allowed.
        assert!(s.leg_clear([0.0, 0.0], [0.0, 10.0]));
        assert!(s.within_limits([0.0, 0.0]), "a keep-out is not a limit");
        assert!(!s.within_limits([200.0, 0.0]));
        assert!(!s.within_limits([f64::NAN, 0.0]));
    }

    #[test]
    fn sweeps_are_clipped_with_their_ramps() {
        let s = safety();
        let parts = s.clip_sweep([-20.0, 0.0], [20.0, 0.0], 1.0, 0.1);
        assert_eq!(parts.len(), 2);
        assert!(parts[0].1[0] <= -6.0 && parts[1].0[0] >= 6.0);
    }

    proptest! {
        #[test]
        fn secured_plans_never_enter_keep_out(
            y in -20.0f64..20.0, x0 in -30.0f64..-6.0, x1 in 6.0f64..30.0, start in -20.0f64..20.0
        ) {
            let s = safety();
            let plan = vec![
                Segment::Sweep { from: [x0, y], to: [x1, y], velocity_deg_s: 10.0, risk: Risk::Low, region: 0 },
                Segment::Slew { to: [x0, -y] },
            ];
            let segs = s.secure_plan(&plan, [start, 10.0]).unwrap();
            let mut pos = [start, 10.0];
            for seg in segs {
                match seg {
                    Segment::Slew { to } => { prop_assert!(s.path_clear(pos, to)); pos = to; }
                    Segment::Sweep { from, to, velocity_deg_s, .. } => {
                        let r = velocity_deg_s * velocity_deg_s / (2.0 * s.limits.max_acc_deg_s2);
                        let l = dist(from, to);
                        let d = [(to[0] - from[0]) / l, (to[1] - from[1]) / l];
                        let a = [from[0] - d[0] * r, from[1] - d[1] * r];
                        let b = [to[0] + d[0] * r, to[1] + d[1] * r];
                        prop_assert!((dist(pos, a)) < 1e-6);
                        prop_assert!(s.path_clear(a, b));
                        pos = b;
                    }
                }
            }
        }
    }
}
