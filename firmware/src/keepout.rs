//! Keep-out boxes in joint space and the geometry the controller checks paths with.
//!
//! A box's edges are allowed; "inside" means more than [`EDGE_TOL_DEG`] inside, so a
//! reference that stops on an edge (within float noise and the wire's millidegree
//! resolution) is not inside.

use apache_protocol::ptu::{KeepOut, AXES};

use crate::config::mdeg;

/// Depth inside a box's edge that still counts as on the edge, degrees (one millidegree).
pub(crate) const EDGE_TOL_DEG: f32 = 1e-3;

/// A keep-out box in degrees, shrunk by [`EDGE_TOL_DEG`] on every side.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Zone {
    lo: [f32; AXES],
    hi: [f32; AXES],
}

impl Zone {
    /// The zone of a wire box; `None` if the box is empty (thinner than the tolerance).
    pub(crate) fn new(k: &KeepOut) -> Option<Self> {
        let lo = [
            mdeg(k.min.pan) + EDGE_TOL_DEG,
            mdeg(k.min.tilt) + EDGE_TOL_DEG,
        ];
        let hi = [
            mdeg(k.max.pan) - EDGE_TOL_DEG,
            mdeg(k.max.tilt) - EDGE_TOL_DEG,
        ];
        (lo[0] <= hi[0] && lo[1] <= hi[1]).then_some(Self { lo, hi })
    }

    /// Whether `p` is inside the zone.
    pub(crate) fn contains(&self, p: [f32; AXES]) -> bool {
        (0..AXES).all(|i| {
            let (x, lo, hi) = (at(p, i), at(self.lo, i), at(self.hi, i));
            x >= lo && x <= hi
        })
    }

    /// Whether the straight segment `a`..`b` meets the zone (Liang–Barsky clipping).
    pub(crate) fn meets_segment(&self, a: [f32; AXES], b: [f32; AXES]) -> bool {
        let (mut t0, mut t1) = (0.0f32, 1.0f32);
        for i in 0..AXES {
            let (ai, d) = (at(a, i), at(b, i) - at(a, i));
            let (lo, hi) = (at(self.lo, i), at(self.hi, i));
            if d == 0.0 {
                if ai < lo || ai > hi {
                    return false;
                }
                continue;
            }
            let (mut ta, mut tb) = ((lo - ai) / d, (hi - ai) / d);
            if ta > tb {
                core::mem::swap(&mut ta, &mut tb);
            }
            t0 = t0.max(ta);
            t1 = t1.min(tb);
            if t0 > t1 {
                return false;
            }
        }
        true
    }

    /// Whether the axis-aligned rectangle spanned by `a` and `b`, grown by `margin` on
    /// every side, meets the zone.
    pub(crate) fn meets_rect(&self, a: [f32; AXES], b: [f32; AXES], margin: f32) -> bool {
        (0..AXES).all(|i| {
            let (x, y) = (at(a, i), at(b, i));
            let (rlo, rhi) = (x.min(y) - margin, x.max(y) + margin);
            rlo <= at(self.hi, i) && rhi >= at(self.lo, i)
        })
    }
}

/// Component `i` of a pair (0 = pan, anything else = tilt), without indexing.
pub(crate) fn at(p: [f32; AXES], i: usize) -> f32 {
    let [pan, tilt] = p;
    if i == 0 {
        pan
    } else {
        tilt
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use apache_protocol::ptu::PanTilt;

    fn zone() -> Zone {
        Zone::new(&KeepOut {
            min: PanTilt::new(10_000, -5_000),
            max: PanTilt::new(20_000, 5_000),
        })
        .unwrap()
    }

    #[test]
    fn segments_through_past_and_along_the_box() {
        let z = zone();
        assert!(z.meets_segment([0.0, 0.0], [30.0, 0.0]));
        assert!(z.meets_segment([15.0, 10.0], [15.0, -10.0]));
        // Diagonal passing just above the top-left corner.
        assert!(!z.meets_segment([0.0, 4.0], [10.0, 6.0]));
        // Along the top edge: allowed.
        assert!(!z.meets_segment([0.0, 5.0], [30.0, 5.0]));
        // Stopping on the left edge: allowed.
        assert!(!z.meets_segment([0.0, 0.0], [10.0, 0.0]));
        assert!(z.meets_segment([0.0, 0.0], [10.01, 0.0]));
        assert!(z.contains([15.0, 0.0]) && !z.contains([10.0, 0.0]));
        assert!(z.meets_rect([0.0, -20.0], [9.0, 20.0], 1.5));
        assert!(!z.meets_rect([0.0, -20.0], [9.0, 20.0], 0.5));
    }

    #[test]
    fn empty_boxes_are_no_zone() {
        let k = KeepOut {
            min: PanTilt::new(0, 0),
            max: PanTilt::new(1, 10_000),
        };
        assert!(Zone::new(&k).is_none());
    }
}
