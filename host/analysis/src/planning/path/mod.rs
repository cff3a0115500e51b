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
//!
//! The parts: `timing` is the time model, `sweeps` turns a region's cells into scan lines
//! and their traversal variants, `tour` orders the regions; the region planning and the two
//! planners are here.

use super::{
    check_positive, LevelParams, Plan, PlanError, PlannerConfig, PtuLimits, RegionSummary, Risk,
    RiskMap, Segment, Window,
};
use sweeps::{build_lines, fit_ramps, rows_of_cells, variants, Traversal};
use tour::order_regions;

mod sweeps;
mod timing;
mod tour;

use timing::sweep_dir;
pub use timing::{
    axis_time, blend_duration, estimate_time, ramp_deg, ramp_points, slew_time, time_breakdown,
    turn_time, RegionTime,
};

#[derive(Clone)]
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
    // Both line directions' variants are kept: the tour picks the direction together with
    // the entry corner and the region order.
    let mut all = Vec::new();
    for horizontal in [true, false] {
        let rows = rows_of_cells(map, cells, horizontal, bounds);
        let lines = build_lines(&rows, lp.spacing_deg, risk == Risk::High);
        all.extend(variants(
            &lines,
            horizontal,
            lp.velocity_deg_s,
            limits,
            bounds,
        ));
    }
    if all.is_empty() {
        return None;
    }
    Some(RegionPlan {
        summary: RegionSummary {
            risk,
            spacing_deg: lp.spacing_deg,
            velocity_deg_s: lp.velocity_deg_s,
            cells: cells.len(),
            area_deg2: cells.len() as f64 * map.step_deg * map.step_deg,
        },
        variants: all,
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
/// either direction holds under a tenth of the cells (a riser on a long pipe is worth its
/// own tilt sweeps; the planner keeps the split only when the toured plan is faster).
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
    if minor * 10 < cells.len() {
        return Vec::new();
    }
    out
}

/// Lower bound of the time of a region's sweeps (see [`Plan::lower_bound_s`]) without the
/// plan's one ramp in and out: the line time and the unavoidable turn per change of line.
fn region_bound(sweeps: &[([f64; 2], [f64; 2], f64)], spacing: f64, limits: &PtuLimits) -> f64 {
    let a = limits.max_acc_deg_s2;
    let mut t = 0.0;
    for w in sweeps.windows(2) {
        let ((a0, b0, v0), (a1, _, v1)) = (w[0], w[1]);
        // Lines of one direction share their across coordinate; a change of line steps
        // across by a spacing at least.
        let horizontal = (b0[1] - a0[1]).abs() < 1e-9;
        let across = |p: [f64; 2]| if horizontal { p[1] } else { p[0] };
        if (across(a1) - across(b0)).abs() > 1e-9 {
            let v = v0.min(v1);
            t += (2.0 * v / a).max(2.0 * (spacing / a).sqrt());
        }
    }
    t + sweeps
        .iter()
        .map(|&(f, to, v)| sweep_dir(f, to).1 / v)
        .sum::<f64>()
}

fn assemble(regs: Vec<RegionPlan>, start: [f64; 2], limits: &PtuLimits) -> Plan {
    let (order, choice) = order_regions(&regs, start, limits);
    let mut segments = Vec::new();
    let mut summaries = Vec::with_capacity(order.len());
    let mut lines = 0;
    let mut lower_bound_s = 0.0;
    let mut first_last_v: Option<(f64, f64)> = None;
    for (k, &r) in order.iter().enumerate() {
        let reg = &regs[r];
        let id = summaries.len();
        summaries.push(reg.summary.clone());
        let mut flown = Vec::new();
        for &(from, to) in &reg.variants[choice[k]].sweeps {
            let v = reg.v;
            let Some((from, to)) = fit_ramps(from, to, v, limits) else {
                continue;
            };
            // Sweeps follow each other directly: the PTU queues them and blends each line
            // into the next; only the first one needs a slew to its ramp-in.
            if segments.is_empty() {
                let (pre, _) = ramp_points(from, to, v, limits);
                segments.push(Segment::Slew { to: pre });
            }
            segments.push(Segment::Sweep {
                from,
                to,
                velocity_deg_s: v,
                risk: reg.risk,
                region: id,
            });
            flown.push((from, to, v));
            lines += 1;
        }
        lower_bound_s += region_bound(&flown, reg.summary.spacing_deg, limits);
        if let (Some(f), Some(l)) = (flown.first(), flown.last()) {
            first_last_v = Some((first_last_v.map_or(f.2, |p| p.0), l.2));
        }
    }
    if let Some((v0, v1)) = first_last_v {
        lower_bound_s += (v0 + v1) / limits.max_acc_deg_s2;
    }
    let line_time_s = segments
        .iter()
        .map(|s| match *s {
            Segment::Sweep {
                from,
                to,
                velocity_deg_s,
                ..
            } => sweep_dir(from, to).1 / velocity_deg_s,
            Segment::Slew { .. } => 0.0,
        })
        .sum();
    let estimated_time_s = estimate_time(&segments, start, limits);
    Plan {
        segments,
        regions: summaries,
        lines,
        estimated_time_s,
        start,
        line_time_s,
        lower_bound_s,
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
    // Two candidate region sets: every region whole, and the regions split by line direction
    // where the split's own rasters look faster. The split's estimate counts one typical
    // transfer per piece, the tour may find better or worse ones, so both sets are toured and
    // the faster plan is kept: a split never makes the plan slower.
    let mut whole_regs = Vec::new();
    let mut regs = Vec::new();
    let mut any_split = false;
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
                whole_regs.push(whole);
                any_split = true;
                continue;
            }
        }
        regs.push(whole.clone());
        whole_regs.push(whole);
    }
    let start = [bounds.pan_deg[0], bounds.tilt_deg[0]];
    let plan = assemble(regs, start, limits);
    if !any_split {
        return Ok(plan);
    }
    let unsplit = assemble(whole_regs, start, limits);
    Ok(if unsplit.estimated_time_s < plan.estimated_time_s {
        unsplit
    } else {
        plan
    })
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
    let mut all = Vec::new();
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
        all.extend(variants(
            &lines,
            horizontal,
            params.velocity_deg_s,
            limits,
            &bounds,
        ));
    }
    let variants = all;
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
    fn a_window_at_the_soft_limit_is_swept_at_its_velocity_not_crawled() {
        // 2°×2° in the corner of the soft limits: no room for a 40 °/s ramp beyond it.
        let w = Window {
            pan_deg: [-170.0, -168.0],
            tilt_deg: [-60.0, -58.0],
        };
        let l = PtuLimits::default();
        for v in [10.0, 40.0] {
            let lp = LevelParams {
                spacing_deg: 1.0,
                velocity_deg_s: v,
            };
            let p = plan_raster(&w, &lp, &l).unwrap();
            assert!(p.lines >= 2);
            for s in &p.segments {
                if let Segment::Sweep {
                    from,
                    to,
                    velocity_deg_s,
                    ..
                } = *s
                {
                    assert_eq!(velocity_deg_s, v);
                    let (pre, post) = ramp_points(from, to, v, &l);
                    for q in [pre, post] {
                        assert!(q[0] >= -170.0 - 1e-9 && q[1] >= -60.0 - 1e-9, "{q:?}");
                    }
                }
            }
            // A few lines with their ramps and turns, not the 4000 s of a crawl.
            assert!(p.estimated_time_s < 10.0, "{} s", p.estimated_time_s);
        }
    }

    #[test]
    fn queued_lines_are_blended_in_the_time_model() {
        let l = PtuLimits::default();
        let sweep = |from, to| Segment::Sweep {
            from,
            to,
            velocity_deg_s: 10.0,
            risk: Risk::High,
            region: 0,
        };
        let segs = [
            sweep([0.0, 0.0], [20.0, 0.0]),
            sweep([20.0, 1.0], [0.0, 1.0]),
        ];
        let pre = ramp_points([0.0, 0.0], [20.0, 0.0], 10.0, &l).0;
        let t = estimate_time(&segs, pre, &l);
        // Two 2 s lines, a ramp in and out, and the turn: the tilt step's bang-bang binds.
        let turn = 2.0 * (1.0f64 / 120.0).sqrt();
        assert!((t - (4.0 + 2.0 * 10.0 / 120.0 + turn)).abs() < 1e-6, "{t}");
        // The slew straight to the next ramp-in that securing adds is the PTU's: blended.
        let post = ramp_points([0.0, 0.0], [20.0, 0.0], 10.0, &l).1;
        let pre2 = ramp_points([20.0, 1.0], [0.0, 1.0], 10.0, &l).0;
        let direct = [segs[0], Segment::Slew { to: pre2 }, segs[1]];
        assert!((estimate_time(&direct, pre, &l) - t).abs() < 1e-12);
        // A detour between them stops the head: ramp out, slews, ramp in.
        let w = [pre2[0] + 2.0, pre2[1] + 0.5];
        let stop = [segs[0], Segment::Slew { to: w }, segs[1]];
        let t2 = estimate_time(&stop, pre, &l);
        let expect = 4.0 + 4.0 * 10.0 / 120.0 + slew_time(post, w, &l) + slew_time(w, pre2, &l);
        assert!((t2 - expect).abs() < 1e-6, "{t2}");
        assert!(t < t2);
    }

    /// A map of `cols`×`rows` 1° cells starting at (0, 0), high risk where `high` says.
    fn map_of(cols: usize, rows: usize, high: impl Fn(usize, usize) -> bool) -> RiskMap {
        let cells = (0..rows)
            .flat_map(|r| (0..cols).map(move |c| (c, r)))
            .map(|(c, r)| if high(c, r) { Risk::High } else { Risk::Out })
            .collect();
        RiskMap::from_levels(0.0, 0.0, 1.0, cols, rows, cells)
    }

    fn sweeps_of(p: &Plan) -> Vec<([f64; 2], [f64; 2])> {
        p.segments
            .iter()
            .filter_map(|s| match *s {
                Segment::Sweep { from, to, .. } => Some((from, to)),
                Segment::Slew { .. } => None,
            })
            .collect()
    }

    #[test]
    fn a_tall_region_is_swept_along_tilt_and_its_time_parts_add_up() {
        // A riser 3 cells wide and 30 high: three tilt lines, not thirty pan lines.
        let map = map_of(10, 30, |c, _| (4..7).contains(&c));
        let l = PtuLimits::default();
        let p = plan_regions(&map, &PlannerConfig::default(), &l).unwrap();
        let sw = sweeps_of(&p);
        assert_eq!(sw.len(), 3, "{sw:?}");
        assert!(sw.iter().all(|(a, b)| a[0] == b[0]), "{sw:?}");
        let parts = time_breakdown(&p.segments, p.start, &l);
        assert_eq!(parts.len(), 1);
        let r = parts[0];
        assert_eq!((r.lines, r.turns, r.stops), (3, 2, 0));
        assert!((r.line_s - p.line_time_s).abs() < 1e-9);
        let total = r.line_s + r.turn_s + r.stop_s + r.transfer_s;
        assert!(
            (total - p.estimated_time_s).abs() < 1e-9,
            "{total} {}",
            p.estimated_time_s
        );
        // The bound holds and is close: lines, two tilt steps, a ramp in and out.
        assert!(p.lower_bound_s <= p.estimated_time_s + 1e-9);
        assert!(p.estimated_time_s < 1.1 * p.lower_bound_s, "{p:?}");
    }

    #[test]
    fn a_riser_on_a_long_pipe_gets_its_own_tilt_lines_when_that_is_faster() {
        // A pipe 60 cells long and 3 high with a riser 3 wide and 20 high on it (12 % of the
        // region): pan lines over the pipe, tilt lines up the riser.
        let map = map_of(60, 23, |c, r| r < 3 || (10..13).contains(&c));
        let l = PtuLimits::default();
        let cfg = PlannerConfig::default();
        let p = plan_regions(&map, &cfg, &l).unwrap();
        let sw = sweeps_of(&p);
        let along_tilt = sw.iter().filter(|(a, b)| a[0] == b[0]).count();
        let along_pan = sw.iter().filter(|(a, b)| a[1] == b[1]).count();
        assert!(along_tilt >= 3 && along_pan >= 3, "{sw:?}");
        // Every cell of the region still has a line through it (spacing = grid step).
        for &c in &map.regions[0].cells {
            let q = map.angles(c);
            assert!(
                sw.iter().any(|&(a, b)| {
                    let lo = [a[0].min(b[0]), a[1].min(b[1])];
                    let hi = [a[0].max(b[0]), a[1].max(b[1])];
                    (0..2).all(|k| q[k] >= lo[k] - 0.5 - 1e-9 && q[k] <= hi[k] + 0.5 + 1e-9)
                        && ((a[0] == b[0] && (q[0] - a[0]).abs() <= 0.5)
                            || (a[1] == b[1] && (q[1] - a[1]).abs() <= 0.5))
                }),
                "cell {q:?} not swept"
            );
        }
        // Faster than one line direction for all of it, and the parts add up.
        let whole = plan_one_region(
            &map,
            &map.regions[0].cells,
            Risk::High,
            cfg.high,
            &l,
            &map.window(),
        )
        .unwrap();
        let one = assemble(vec![whole], p.start, &l);
        assert!(
            p.estimated_time_s < one.estimated_time_s,
            "{} {}",
            p.estimated_time_s,
            one.estimated_time_s
        );
        let total: f64 = time_breakdown(&p.segments, p.start, &l)
            .iter()
            .map(|r| r.line_s + r.turn_s + r.stop_s + r.transfer_s)
            .sum();
        assert!((total - p.estimated_time_s).abs() < 1e-9);
        assert!(p.lower_bound_s <= p.estimated_time_s + 1e-9);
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
