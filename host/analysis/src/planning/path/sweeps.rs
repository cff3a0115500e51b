//! Scan lines of a region: rows of its cells, spans merged across short gaps, and the
//! four ways (direction of the first line, of the first sweep) to fly them.

use super::timing::{axis_time, estimate_time, ramp_deg, ramp_points, sweep_dir, turn_time};
use crate::planning::{PtuLimits, Risk, RiskMap, Segment, Window};

/// One scan line: its coordinate across the sweep direction and its intervals along it.
#[derive(Debug, Clone)]
pub(super) struct Line {
    across: f64,
    spans: Vec<[f64; 2]>,
}

/// Groups rows (coordinate across, intervals along) into lines `spacing` apart so that every
/// row lies within half a spacing of its line; each line covers the union of its rows.
/// With `on_rows` the first line lies on the first row, so when the spacing equals the grid
/// step every row gets a line through its cell centres (one more line at most): a pipe one
/// cell across then never falls between two lines half a spacing off its axis.
pub(super) fn build_lines(rows: &[(f64, Vec<[f64; 2]>)], spacing: f64, on_rows: bool) -> Vec<Line> {
    if rows.is_empty() {
        return Vec::new();
    }
    let a0 = rows.iter().map(|r| r.0).fold(f64::INFINITY, f64::min);
    let a1 = rows.iter().map(|r| r.0).fold(f64::NEG_INFINITY, f64::max);
    let (n, first) = if on_rows {
        ((((a1 - a0) / spacing) + 1e-9).floor() as usize + 1, a0)
    } else {
        let n = (((a1 - a0) / spacing) - 1e-9).ceil().max(1.0) as usize;
        (n, (a0 + a1) / 2.0 - (n as f64 - 1.0) * spacing / 2.0)
    };
    let mut lines: Vec<Line> = (0..n)
        .map(|k| Line {
            across: first + k as f64 * spacing,
            spans: Vec::new(),
        })
        .collect();
    for (y, spans) in rows {
        let k = ((y - first) / spacing).round().clamp(0.0, (n - 1) as f64) as usize;
        lines[k].spans.extend_from_slice(spans);
    }
    for l in &mut lines {
        l.spans.sort_by(|a, b| a[0].total_cmp(&b[0]));
        let mut merged: Vec<[f64; 2]> = Vec::new();
        for s in l.spans.drain(..) {
            match merged.last_mut() {
                Some(m) if s[0] <= m[1] + 1e-9 => m[1] = m[1].max(s[1]),
                _ => merged.push(s),
            }
        }
        l.spans = merged;
    }
    lines.retain(|l| !l.spans.is_empty());
    lines
}

/// Joins spans on a line when sweeping through the gap is faster than stopping and starting.
fn merge_gaps(spans: &[[f64; 2]], v: f64, limits: &PtuLimits) -> Vec<[f64; 2]> {
    let mut out: Vec<[f64; 2]> = Vec::new();
    let r = ramp_deg(v, limits);
    for &s in spans {
        if let Some(m) = out.last_mut() {
            let gap = s[0] - m[1];
            let split = 2.0 * v / limits.max_acc_deg_s2
                + axis_time(gap - 2.0 * r, limits.max_vel_deg_s, limits.max_acc_deg_s2);
            if gap / v <= split {
                m[1] = s[1];
                continue;
            }
        }
        out.push(s);
    }
    out
}

/// A region's sweeps in one traversal order, with entry/exit points and internal time.
#[derive(Debug, Clone)]
pub(super) struct Traversal {
    pub(super) sweeps: Vec<([f64; 2], [f64; 2])>,
    pub(super) entry: [f64; 2],
    pub(super) exit: [f64; 2],
    pub(super) time: f64,
    /// Line velocity.
    pub(super) v: f64,
}

impl Traversal {
    /// Time from the end of `self`'s last line to the start of `next`'s first, on top of
    /// the two traversals' own times (which start and end at rest): a blended turn in place
    /// of the ramp-out, the slew and the ramp-in where the PTU flies one (the same rule as
    /// `estimate_time`), else the slew between the ramp points.
    pub(super) fn junction(&self, next: &Traversal, limits: &PtuLimits) -> f64 {
        let (Some(&(a0, b0)), Some(&(a1, b1))) = (self.sweeps.last(), next.sweeps.first()) else {
            return super::slew_time(self.exit, next.entry, limits);
        };
        match turn_time((a0, b0, self.v), (a1, b1, next.v), limits) {
            Some(t) => t - (self.v + next.v) / limits.max_acc_deg_s2,
            None => super::slew_time(self.exit, next.entry, limits),
        }
    }
}

/// The four boustrophedon variants (line order × first direction) of a region.
pub(super) fn variants(
    lines: &[Line],
    horizontal: bool,
    v: f64,
    limits: &PtuLimits,
    bounds: &Window,
) -> Vec<Traversal> {
    let pt = |along: f64, across: f64| {
        if horizontal {
            [along, across]
        } else {
            [across, along]
        }
    };
    let merged: Vec<(f64, Vec<[f64; 2]>)> = lines
        .iter()
        .map(|l| (l.across, merge_gaps(&l.spans, v, limits)))
        .collect();
    let mut out = Vec::with_capacity(4);
    for rev_lines in [false, true] {
        for first_fwd in [true, false] {
            let mut sweeps = Vec::new();
            let order: Vec<usize> = if rev_lines {
                (0..merged.len()).rev().collect()
            } else {
                (0..merged.len()).collect()
            };
            for (k, &li) in order.iter().enumerate() {
                let fwd = first_fwd == (k % 2 == 0);
                let (across, spans) = (&merged[li].0, &merged[li].1);
                let mut segs: Vec<([f64; 2], [f64; 2])> = spans
                    .iter()
                    .map(|s| (pt(s[0], *across), pt(s[1], *across)))
                    .collect();
                if !fwd {
                    segs.reverse();
                    for s in &mut segs {
                        *s = (s.1, s.0);
                    }
                }
                sweeps.extend(
                    segs.into_iter()
                        .map(|(a, b)| (bounds.clamp(a), bounds.clamp(b))),
                );
            }
            let Some(first) = sweeps.first() else {
                continue;
            };
            let last = sweeps[sweeps.len() - 1];
            let entry = ramp_points(first.0, first.1, v, limits).0;
            let exit = ramp_points(last.0, last.1, v, limits).1;
            let segs: Vec<Segment> = sweeps
                .iter()
                .map(|&(from, to)| Segment::Sweep {
                    from,
                    to,
                    velocity_deg_s: v,
                    risk: Risk::High,
                    region: 0,
                })
                .collect();
            let time = estimate_time(&segs, entry, limits);
            out.push(Traversal {
                sweeps,
                entry,
                exit,
                time,
                v,
            });
        }
    }
    out
}

/// Rows (across coordinate, spans along) of a set of grid cells, for one sweep orientation;
/// spans reach the cell edges (clamped to `bounds`), so a single cell still gets a sweep.
pub(super) fn rows_of_cells(
    map: &RiskMap,
    cells: &[usize],
    horizontal: bool,
    bounds: &Window,
) -> Vec<(f64, Vec<[f64; 2]>)> {
    let g = map.step_deg;
    // Cells bucketed by row (a dense vector over the region's key range, not a tree: this
    // runs for both line directions of every region and of every split piece).
    let layout = map.layout();
    let key_along = |c: usize| {
        let (col, row) = layout.col_row(c);
        if horizontal {
            (row, col)
        } else {
            (col, row)
        }
    };
    let k0 = cells.iter().map(|&c| key_along(c).0).min().unwrap_or(0);
    let k1 = cells.iter().map(|&c| key_along(c).0).max().unwrap_or(0);
    let mut buckets: Vec<Vec<usize>> =
        vec![Vec::new(); if cells.is_empty() { 0 } else { k1 - k0 + 1 }];
    for &c in cells {
        let (key, along) = key_along(c);
        buckets[key - k0].push(along);
    }
    let by_row = buckets
        .into_iter()
        .enumerate()
        .filter(|(_, idx)| !idx.is_empty())
        .map(|(k, idx)| (k + k0, idx));
    let (lo_b, hi_b) = if horizontal {
        (bounds.pan_deg[0], bounds.pan_deg[1])
    } else {
        (bounds.tilt_deg[0], bounds.tilt_deg[1])
    };
    let (along0, across0) = if horizontal {
        (map.pan0_deg, map.tilt0_deg)
    } else {
        (map.tilt0_deg, map.pan0_deg)
    };
    by_row
        .map(|(key, mut idx)| {
            idx.sort_unstable();
            let mut spans = Vec::new();
            let mut start = idx[0];
            let mut prev = idx[0];
            for &i in idx.iter().skip(1).chain(std::iter::once(&usize::MAX)) {
                if i != prev + 1 {
                    let a = (along0 + start as f64 * g - g / 2.0).clamp(lo_b, hi_b);
                    let b = (along0 + prev as f64 * g + g / 2.0).clamp(lo_b, hi_b);
                    spans.push([a, b]);
                    start = i;
                }
                prev = i;
            }
            (across0 + key as f64 * g, spans)
        })
        .collect()
}

/// Shortest constant-velocity part a sweep keeps when its ramps are moved inside it.
const MIN_SWEEP_DEG: f64 = 0.01;

/// Keeps a sweep's ramps inside the soft limits at its own velocity: an end whose ramp has
/// no room beyond it is moved inwards until the ramp fits (the ramp then runs over the
/// line's end, which is still swept, only not at constant speed). A line shorter than what
/// remains keeps [`MIN_SWEEP_DEG`] of constant speed just inside the moved end. The
/// velocity is never lowered: a line flown slower than its level would crawl (a ramp that
/// cannot fit at all, the soft limits narrower than two ramps, gives `None`).
pub(super) fn fit_ramps(
    from: [f64; 2],
    to: [f64; 2],
    v: f64,
    limits: &PtuLimits,
) -> Option<([f64; 2], [f64; 2])> {
    let (dir, len) = sweep_dir(from, to);
    let room = |p: [f64; 2], sign: f64| -> f64 {
        let mut r = f64::INFINITY;
        for ax in 0..2 {
            let d = dir[ax] * sign;
            let lim = if ax == 0 {
                limits.pan_deg
            } else {
                limits.tilt_deg
            };
            if d > 1e-12 {
                r = r.min((lim[1] - p[ax]) / d);
            } else if d < -1e-12 {
                r = r.min((p[ax] - lim[0]) / -d);
            }
        }
        r.max(0.0)
    };
    let ramp = ramp_deg(v, limits);
    // Ramp plus a hair, so the ramp's end lands inside the limits after rounding.
    let need = ramp + 1e-6;
    let in_from = (need - room(from, -1.0)).max(0.0);
    let in_to = (need - room(to, 1.0)).max(0.0);
    if in_from == 0.0 && in_to == 0.0 {
        return Some((from, to));
    }
    let at = |s: f64| [from[0] + dir[0] * s, from[1] + dir[1] * s];
    let (mut s0, mut s1) = (in_from, len - in_to);
    if s1 - s0 < MIN_SWEEP_DEG {
        if in_to > 0.0 && in_from > 0.0 {
            return None;
        }
        if in_from > 0.0 {
            s1 = s0 + MIN_SWEEP_DEG;
        } else {
            s0 = s1 - MIN_SWEEP_DEG;
        }
    }
    let (a, b) = (at(s0), at(s1));
    (room(a, -1.0) >= ramp && room(b, 1.0) >= ramp).then_some((a, b))
}
