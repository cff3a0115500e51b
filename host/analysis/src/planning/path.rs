//! Regional boustrophedon rasters, region ordering (small TSP) and the PTU time model.
//!
//! Time model: each axis moves on a trapezoidal velocity profile (`max_vel_deg_s`,
//! `max_acc_deg_s2`), both axes at once, so a slew takes the longer axis' time. A sweep is
//! flown at constant velocity between `from` and `to`; the firmware ramps up before `from` and
//! down after `to` over `v²/(2a)` each, which costs `2v/a` on top of `length/v`. Every sweep is
//! preceded by a `Slew` to its ramp-in point `from - dir·v²/(2a)` (inside the soft limits; the
//! sweep itself lies inside the window).
//!
//! A region whose cells run partly along pan (pipes) and partly along tilt (risers, tanks) is
//! split into those parts when that is faster, so each is swept along its longer extent.
//! High-risk lines sit on the grid rows, so a pipe one cell across always gets a line through it.

use super::{
    check_positive, LevelParams, Plan, PlanError, PlannerConfig, PtuLimits, RegionSummary, Risk,
    RiskMap, Segment, Window,
};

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
fn sweep_dir(from: [f64; 2], to: [f64; 2]) -> ([f64; 2], f64) {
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

/// One scan line: its coordinate across the sweep direction and its intervals along it.
#[derive(Debug, Clone)]
struct Line {
    across: f64,
    spans: Vec<[f64; 2]>,
}

/// Groups rows (coordinate across, intervals along) into lines `spacing` apart so that every
/// row lies within half a spacing of its line; each line covers the union of its rows.
/// With `on_rows` the first line lies on the first row, so when the spacing equals the grid
/// step every row gets a line through its cell centres (one more line at most): a pipe one
/// cell across then never falls between two lines half a spacing off its axis.
fn build_lines(rows: &[(f64, Vec<[f64; 2]>)], spacing: f64, on_rows: bool) -> Vec<Line> {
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
struct Traversal {
    sweeps: Vec<([f64; 2], [f64; 2])>,
    entry: [f64; 2],
    exit: [f64; 2],
    time: f64,
}

/// The four boustrophedon variants (line order × first direction) of a region.
fn variants(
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
            });
        }
    }
    out
}

/// Rows (across coordinate, spans along) of a set of grid cells, for one sweep orientation;
/// spans reach the cell edges (clamped to `bounds`), so a single cell still gets a sweep.
fn rows_of_cells(
    map: &RiskMap,
    cells: &[usize],
    horizontal: bool,
    bounds: &Window,
) -> Vec<(f64, Vec<[f64; 2]>)> {
    use std::collections::BTreeMap;
    let g = map.step_deg;
    let mut by_row: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
    for &c in cells {
        let (col, row) = map.layout().col_row(c);
        let (key, along) = if horizontal { (row, col) } else { (col, row) };
        by_row.entry(key).or_default().push(along);
    }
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
        .into_iter()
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

/// Keeps a sweep's ramps inside the soft limits by lowering its velocity where needed.
fn fit_ramps(from: [f64; 2], to: [f64; 2], v: f64, limits: &PtuLimits) -> f64 {
    let (dir, _) = sweep_dir(from, to);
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
    let room = room(from, -1.0).min(room(to, 1.0));
    let vmax = (2.0 * limits.max_acc_deg_s2 * room).sqrt();
    v.min(vmax).max(1e-3)
}

struct RegionPlan {
    summary: RegionSummary,
    variants: Vec<Traversal>,
    v: f64,
    risk: Risk,
}

fn plan_one_region(
    map: &RiskMap,
    cells: &[usize],
    risk: Risk,
    lp: LevelParams,
    limits: &PtuLimits,
    bounds: &Window,
) -> Option<RegionPlan> {
    let mut best: Option<Vec<Traversal>> = None;
    for horizontal in [true, false] {
        let rows = rows_of_cells(map, cells, horizontal, bounds);
        let lines = build_lines(&rows, lp.spacing_deg, risk == Risk::High);
        let vs = variants(&lines, horizontal, lp.velocity_deg_s, limits, bounds);
        let t = vs.iter().map(|t| t.time).fold(f64::INFINITY, f64::min);
        if best
            .as_ref()
            .is_none_or(|b| t < b.iter().map(|t| t.time).fold(f64::INFINITY, f64::min))
        {
            best = Some(vs);
        }
    }
    let variants = best.filter(|v| !v.is_empty())?;
    Some(RegionPlan {
        summary: RegionSummary {
            risk,
            spacing_deg: lp.spacing_deg,
            velocity_deg_s: lp.velocity_deg_s,
            cells: cells.len(),
            area_deg2: cells.len() as f64 * map.step_deg * map.step_deg,
        },
        variants,
        v: lp.velocity_deg_s,
        risk,
    })
}

/// Most pieces a region is split into by line direction (see [`split_by_extent`]).
const MAX_SPLIT_PIECES: usize = 8;

fn best_time(r: &RegionPlan) -> f64 {
    r.variants
        .iter()
        .map(|t| t.time)
        .fold(f64::INFINITY, f64::min)
}

/// Splits a region's cells into the parts that extend further along pan than along tilt (their
/// run of region cells in the row is at least the run in the column) and the rest, each part
/// then into 4-connected pieces. Every cell lands in exactly one piece; no pieces (empty) when
/// either direction holds under a fifth of the cells.
/// `mask` is scratch of one flag per map cell, all false on entry and on return.
fn split_by_extent(map: &RiskMap, cells: &[usize], mask: &mut [u8]) -> Vec<Vec<usize>> {
    // 0 = not in the region, 1 = runs along tilt, 2 = runs along pan, |4 = visited.
    let cols = map.cols.max(1);
    for &c in cells {
        mask[c] = 1;
    }
    // Length of the horizontal and the vertical run of region cells through each cell, from
    // one pass over the rows and one over the columns (O(cells), not O(cells × run length)).
    let rows = map.rows;
    let mut run_pan = vec![0u32; mask.len()];
    let mut run_tilt = vec![0u32; mask.len()];
    let fill_runs = |line: &mut dyn Iterator<Item = usize>, out: &mut [u32]| {
        let mut current: Vec<usize> = Vec::new();
        for c in line.chain(std::iter::once(usize::MAX)) {
            if c != usize::MAX && mask.get(c).is_some_and(|&m| m != 0) {
                current.push(c);
            } else {
                let n = current.len() as u32;
                for &k in &current {
                    out[k] = n;
                }
                current.clear();
            }
        }
    };
    for row in 0..rows {
        fill_runs(&mut (row * cols..(row + 1) * cols), &mut run_pan);
    }
    for col in 0..cols {
        fill_runs(&mut (0..rows).map(|r| r * cols + col), &mut run_tilt);
    }
    let kinds: Vec<u8> = cells
        .iter()
        .map(|&c| if run_pan[c] >= run_tilt[c] { 2 } else { 1 })
        .collect();
    for (&c, &k) in cells.iter().zip(&kinds) {
        mask[c] = k;
    }
    let mut out = Vec::new();
    for &start in cells {
        if mask[start] & 4 != 0 {
            continue;
        }
        let kind = mask[start];
        mask[start] |= 4;
        let mut piece = vec![start];
        let mut stack = vec![start];
        while let Some(c) = stack.pop() {
            let (col, row) = (c % cols, c / cols);
            let mut nb = Vec::with_capacity(4);
            if col > 0 {
                nb.push(c - 1);
            }
            if col + 1 < cols {
                nb.push(c + 1);
            }
            if row > 0 {
                nb.push(c - cols);
            }
            if row + 1 < map.rows {
                nb.push(c + cols);
            }
            for n in nb {
                if mask[n] == kind {
                    mask[n] |= 4;
                    piece.push(n);
                    stack.push(n);
                }
            }
        }
        piece.sort_unstable();
        out.push(piece);
    }
    // Worth trying only when both directions hold a sizeable share of the region.
    let along_pan = kinds.iter().filter(|&&k| k == 2).count();
    let minor = along_pan.min(cells.len() - along_pan);
    for &c in cells {
        mask[c] = 0;
    }
    if minor * 5 < cells.len() {
        return Vec::new();
    }
    out
}

/// Tour cost of a region order with the best variant per region (Viterbi over 4 variants).
fn tour_cost(
    order: &[usize],
    regs: &[RegionPlan],
    start: [f64; 2],
    limits: &PtuLimits,
) -> (f64, Vec<usize>) {
    if order.is_empty() {
        return (0.0, Vec::new());
    }
    let mut cost: Vec<f64> = regs[order[0]]
        .variants
        .iter()
        .map(|t| slew_time(start, t.entry, limits) + t.time)
        .collect();
    let mut back: Vec<Vec<usize>> = vec![vec![0; cost.len()]];
    for w in order.windows(2) {
        let (a, b) = (&regs[w[0]], &regs[w[1]]);
        let mut nc = Vec::with_capacity(b.variants.len());
        let mut nb = Vec::with_capacity(b.variants.len());
        for tb in &b.variants {
            let (mut bi, mut bc) = (0, f64::INFINITY);
            for (ia, ta) in a.variants.iter().enumerate() {
                let c = cost[ia] + slew_time(ta.exit, tb.entry, limits);
                if c < bc {
                    bc = c;
                    bi = ia;
                }
            }
            nc.push(bc + tb.time);
            nb.push(bi);
        }
        cost = nc;
        back.push(nb);
    }
    let (mut vi, total) =
        cost.iter().enumerate().fold(
            (0, f64::INFINITY),
            |acc, (i, &c)| if c < acc.1 { (i, c) } else { acc },
        );
    let mut choice = vec![0; order.len()];
    for k in (0..order.len()).rev() {
        choice[k] = vi;
        vi = back[k][vi];
    }
    (total, choice)
}

/// Orders regions: nearest neighbour, then 2-opt and Or-opt on the Viterbi tour cost.
fn order_regions(
    regs: &[RegionPlan],
    start: [f64; 2],
    limits: &PtuLimits,
) -> (Vec<usize>, Vec<usize>) {
    let n = regs.len();
    let mut order = Vec::with_capacity(n);
    let mut used = vec![false; n];
    let mut pos = start;
    for _ in 0..n {
        let mut best = (f64::INFINITY, 0, 0);
        for (r, reg) in regs.iter().enumerate() {
            if used[r] {
                continue;
            }
            for (vi, t) in reg.variants.iter().enumerate() {
                let c = slew_time(pos, t.entry, limits);
                if c < best.0 {
                    best = (c, r, vi);
                }
            }
        }
        used[best.1] = true;
        order.push(best.1);
        pos = regs[best.1].variants[best.2].exit;
    }
    let (mut cost, _) = tour_cost(&order, regs, start, limits);
    // Budget the local search so large, fragmented maps stay within the planning time bar.
    let mut budget: i64 = 400_000 / (16 * n as i64 + 1);
    let mut improved = true;
    while improved && budget > 0 {
        improved = false;
        'two_opt: for i in 0..n {
            for j in i + 1..n {
                budget -= 1;
                if budget <= 0 {
                    break 'two_opt;
                }
                let mut cand = order.clone();
                cand[i..=j].reverse();
                let (c, _) = tour_cost(&cand, regs, start, limits);
                if c < cost - 1e-9 {
                    order = cand;
                    cost = c;
                    improved = true;
                }
            }
        }
        'or_opt: for len in 1..=3usize.min(n) {
            for i in 0..=n - len {
                for j in 0..=n - len {
                    if j == i {
                        continue;
                    }
                    budget -= 1;
                    if budget <= 0 {
                        break 'or_opt;
                    }
                    let mut cand = order.clone();
                    let block: Vec<usize> = cand.drain(i..i + len).collect();
                    let at = j.min(cand.len());
                    for (k, b) in block.into_iter().enumerate() {
                        cand.insert(at + k, b);
                    }
                    let (c, _) = tour_cost(&cand, regs, start, limits);
                    if c < cost - 1e-9 {
                        order = cand;
                        cost = c;
                        improved = true;
                    }
                }
            }
        }
    }
    let (_, choice) = tour_cost(&order, regs, start, limits);
    (order, choice)
}

fn assemble(regs: Vec<RegionPlan>, start: [f64; 2], limits: &PtuLimits) -> Plan {
    let (order, choice) = order_regions(&regs, start, limits);
    let mut segments = Vec::new();
    let mut summaries = Vec::with_capacity(order.len());
    let mut lines = 0;
    for (k, &r) in order.iter().enumerate() {
        let reg = &regs[r];
        let id = summaries.len();
        summaries.push(reg.summary.clone());
        for &(from, to) in &reg.variants[choice[k]].sweeps {
            let v = fit_ramps(from, to, reg.v, limits);
            let (pre, _) = ramp_points(from, to, v, limits);
            segments.push(Segment::Slew { to: pre });
            segments.push(Segment::Sweep {
                from,
                to,
                velocity_deg_s: v,
                risk: reg.risk,
                region: id,
            });
            lines += 1;
        }
    }
    let estimated_time_s = estimate_time(&segments, start, limits);
    Plan {
        segments,
        regions: summaries,
        lines,
        estimated_time_s,
        start,
    }
}

/// Plans the regional rasters of a risk map (levels from `cfg`, `Out` skipped), ordered by the
/// TSP heuristic, starting at the window's (min pan, min tilt) corner.
pub fn plan_regions(
    map: &RiskMap,
    cfg: &PlannerConfig,
    limits: &PtuLimits,
) -> Result<Plan, PlanError> {
    cfg.validate()?;
    limits.validate()?;
    let window = map.window();
    let bounds = window.clipped_to(limits)?;
    let mut regs = Vec::new();
    let mut mask = vec![0u8; map.cells.len()];
    for reg in &map.regions {
        let Some(lp) = cfg.level(reg.risk) else {
            continue;
        };
        // Cells outside the soft limits cannot be scanned.
        let cells: Vec<usize> = reg
            .cells
            .iter()
            .copied()
            .filter(|&c| bounds.contains(map.angles(c), 1e-9))
            .collect();
        if cells.is_empty() {
            continue;
        }
        let Some(whole) = plan_one_region(map, &cells, reg.risk, lp, limits, &bounds) else {
            continue;
        };
        // A pipe network is one region (risers cross the horizontal pipes): one line direction
        // for all of it sweeps risers across and pipes along. Splitting it into the parts that
        // run along pan and along tilt is kept when its rasters are faster, counting one
        // typical inter-part transfer (a slew plus a ramp) per extra part.
        // Only a few large pieces pay off (each costs a transfer), and the region tour's cost
        // grows with the number of regions, so fragmented splits are not tried.
        let parts = if cells.len() >= 32 {
            split_by_extent(map, &cells, &mut mask)
        } else {
            Vec::new()
        };
        if parts.len() > 1 && parts.len() <= MAX_SPLIT_PIECES {
            let split: Vec<RegionPlan> = parts
                .iter()
                .filter_map(|c| plan_one_region(map, c, reg.risk, lp, limits, &bounds))
                .collect();
            let transfer = 2.0 * lp.velocity_deg_s / limits.max_acc_deg_s2
                + slew_time([0.0, 0.0], [2.0 * lp.spacing_deg, 0.0], limits);
            let t_split: f64 =
                split.iter().map(best_time).sum::<f64>() + transfer * (split.len() as f64 - 1.0);
            if split.len() == parts.len() && t_split < best_time(&whole) {
                regs.extend(split);
                continue;
            }
        }
        regs.push(whole);
    }
    let start = [bounds.pan_deg[0], bounds.tilt_deg[0]];
    Ok(assemble(regs, start, limits))
}

/// The plain raster baseline over the whole window with one level's spacing and velocity,
/// planned and timed with the same machinery as the risk plan.
pub fn plan_raster(
    window: &Window,
    params: &LevelParams,
    limits: &PtuLimits,
) -> Result<Plan, PlanError> {
    limits.validate()?;
    check_positive("spacing_deg", params.spacing_deg)?;
    check_positive("velocity_deg_s", params.velocity_deg_s)?;
    let bounds = window.clipped_to(limits)?;
    let mut best: Option<Vec<Traversal>> = None;
    for horizontal in [true, false] {
        let (across, along) = if horizontal {
            (bounds.tilt_deg, bounds.pan_deg)
        } else {
            (bounds.pan_deg, bounds.tilt_deg)
        };
        // Rows every quarter spacing (and both edges) so the line grouping sees the full span.
        let q = params.spacing_deg / 4.0;
        let n = ((across[1] - across[0]) / q).ceil().max(0.0) as usize;
        let mut rows: Vec<(f64, Vec<[f64; 2]>)> = (0..n)
            .map(|k| (across[0] + k as f64 * q, vec![along]))
            .collect();
        rows.push((across[1], vec![along]));
        let lines = build_lines(&rows, params.spacing_deg, false);
        let vs = variants(&lines, horizontal, params.velocity_deg_s, limits, &bounds);
        let t = vs.iter().map(|t| t.time).fold(f64::INFINITY, f64::min);
        if best
            .as_ref()
            .is_none_or(|b| t < b.iter().map(|t| t.time).fold(f64::INFINITY, f64::min))
        {
            best = Some(vs);
        }
    }
    let variants = best.unwrap_or_default();
    let area = (bounds.pan_deg[1] - bounds.pan_deg[0]) * (bounds.tilt_deg[1] - bounds.tilt_deg[0]);
    let reg = RegionPlan {
        summary: RegionSummary {
            risk: Risk::High,
            spacing_deg: params.spacing_deg,
            velocity_deg_s: params.velocity_deg_s,
            cells: 0,
            area_deg2: area,
        },
        variants,
        v: params.velocity_deg_s,
        risk: Risk::High,
    };
    let start = [bounds.pan_deg[0], bounds.tilt_deg[0]];
    let regs = if reg.variants.is_empty() {
        vec![]
    } else {
        vec![reg]
    };
    Ok(assemble(regs, start, limits))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trapezoid_and_triangle() {
        // 60°/s, 120°/s²: ramp reaches full speed after 15°.
        assert!((axis_time(60.0, 60.0, 120.0) - 1.5).abs() < 1e-12);
        assert!((axis_time(15.0, 60.0, 120.0) - 2.0 * (15.0f64 / 120.0).sqrt()).abs() < 1e-12);
        assert_eq!(axis_time(0.0, 60.0, 120.0), 0.0);
    }

    #[test]
    fn sweep_time_includes_ramps() {
        let l = PtuLimits::default();
        let s = [Segment::Sweep {
            from: [0.0, 0.0],
            to: [10.0, 0.0],
            velocity_deg_s: 10.0,
            risk: Risk::High,
            region: 0,
        }];
        let pre = ramp_points([0.0, 0.0], [10.0, 0.0], 10.0, &l).0;
        let t = estimate_time(&s, pre, &l);
        assert!((t - (1.0 + 2.0 * 10.0 / 120.0)).abs() < 1e-9, "{t}");
    }

    #[test]
    fn raster_lines_cover_window() {
        let w = Window {
            pan_deg: [-20.0, 20.0],
            tilt_deg: [-10.0, 10.0],
        };
        let lp = LevelParams {
            spacing_deg: 1.0,
            velocity_deg_s: 10.0,
        };
        let p = plan_raster(&w, &lp, &PtuLimits::default()).unwrap();
        assert_eq!(p.lines, 20);
        assert!(p.estimated_time_s > 80.0 && p.estimated_time_s < 120.0);
        assert!(plan_raster(
            &Window {
                pan_deg: [1.0, 0.0],
                tilt_deg: [0.0, 1.0]
            },
            &lp,
            &PtuLimits::default()
        )
        .is_err());
    }
}
