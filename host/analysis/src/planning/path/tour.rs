//! The order of the regions: a small travelling-salesman search over region orders, each
//! region flown in its best traversal variant given its neighbours.
//!
//! The search evaluates thousands of candidate orders, each a Viterbi pass over the
//! regions' variants; the junction between two variants (a blended turn or a slew) is the
//! expensive part of the time model, so it is computed once per ordered pair of regions, on
//! first use, and every candidate's cost is then table lookups only.

use std::collections::HashMap;

use super::timing::slew_time;
use super::RegionPlan;
use crate::planning::PtuLimits;

/// Junction costs between the variants of ordered region pairs, each pair's block computed
/// the first time a candidate order puts the two regions next to each other (a 2-opt or
/// Or-opt search on many regions touches only a fraction of the n² pairs).
struct Junctions<'a> {
    regs: &'a [RegionPlan],
    limits: &'a PtuLimits,
    /// Per region: slew from the start to each variant's entry plus the variant's time.
    first: Vec<Vec<f64>>,
    /// Offset in `costs` of the block of an ordered region pair, row-major over
    /// (variant of the first, variant of the second).
    block: HashMap<(usize, usize), usize>,
    costs: Vec<f64>,
}

impl<'a> Junctions<'a> {
    fn new(regs: &'a [RegionPlan], start: [f64; 2], limits: &'a PtuLimits) -> Self {
        let first = regs
            .iter()
            .map(|r| {
                r.variants
                    .iter()
                    .map(|t| slew_time(start, t.entry, limits) + t.time)
                    .collect()
            })
            .collect();
        Self {
            regs,
            limits,
            first,
            block: HashMap::new(),
            costs: Vec::new(),
        }
    }

    /// The junction block of `a` followed by `b`: entry `ia * variants(b) + ib`.
    fn pair(&mut self, a: usize, b: usize) -> &[f64] {
        let (ra, rb) = (&self.regs[a], &self.regs[b]);
        let len = ra.variants.len() * rb.variants.len();
        let off = match self.block.get(&(a, b)) {
            Some(&off) => off,
            None => {
                let off = self.costs.len();
                for ta in &ra.variants {
                    for tb in &rb.variants {
                        self.costs.push(ta.junction(tb, self.limits));
                    }
                }
                self.block.insert((a, b), off);
                off
            }
        };
        &self.costs[off..off + len]
    }
}

/// Reusable buffers of the Viterbi pass (no allocation per candidate order).
#[derive(Default)]
struct Scratch {
    cost: Vec<f64>,
    next: Vec<f64>,
    /// Back pointers, one row of `stride` per position of the order.
    back: Vec<usize>,
}

/// Tour cost of a region order with the best variant per region (Viterbi over the
/// variants), and with `choice` the variant per position of the order.
fn tour_cost(
    order: &[usize],
    jn: &mut Junctions,
    s: &mut Scratch,
    choice: Option<&mut Vec<usize>>,
) -> f64 {
    let Some(&r0) = order.first() else {
        if let Some(c) = choice {
            c.clear();
        }
        return 0.0;
    };
    let keep_back = choice.is_some();
    let stride = jn.regs.iter().map(|r| r.variants.len()).max().unwrap_or(0);
    if keep_back {
        s.back.clear();
        s.back.resize(order.len() * stride, 0);
    }
    s.cost.clear();
    s.cost.extend_from_slice(&jn.first[r0]);
    for (k, w) in order.windows(2).enumerate() {
        let (a, b) = (w[0], w[1]);
        let nb = jn.regs[b].variants.len();
        let times = &jn.regs[b].variants;
        let block = jn.pair(a, b);
        s.next.clear();
        for (ib, tb) in times.iter().enumerate() {
            let (mut bi, mut bc) = (0, f64::INFINITY);
            for (ia, &ca) in s.cost.iter().enumerate() {
                let c = ca + block[ia * nb + ib];
                if c < bc {
                    bc = c;
                    bi = ia;
                }
            }
            s.next.push(bc + tb.time);
            if keep_back {
                s.back[(k + 1) * stride + ib] = bi;
            }
        }
        std::mem::swap(&mut s.cost, &mut s.next);
    }
    let (mut vi, total) =
        s.cost.iter().enumerate().fold(
            (0, f64::INFINITY),
            |acc, (i, &c)| if c < acc.1 { (i, c) } else { acc },
        );
    if let Some(choice) = choice {
        choice.clear();
        choice.resize(order.len(), 0);
        for k in (0..order.len()).rev() {
            choice[k] = vi;
            vi = s.back[k * stride + vi];
        }
    }
    total
}

/// Orders regions: nearest neighbour, then 2-opt and Or-opt on the Viterbi tour cost.
pub(super) fn order_regions(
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
    let mut jn = Junctions::new(regs, start, limits);
    let mut s = Scratch::default();
    let mut cost = tour_cost(&order, &mut jn, &mut s, None);
    // Budget the local search so large, fragmented maps stay within the planning time bar.
    let mut budget: i64 = 400_000 / (16 * n as i64 + 1);
    let mut improved = true;
    let mut cand = Vec::with_capacity(n);
    while improved && budget > 0 {
        improved = false;
        'two_opt: for i in 0..n {
            for j in i + 1..n {
                budget -= 1;
                if budget <= 0 {
                    break 'two_opt;
                }
                cand.clear();
                cand.extend_from_slice(&order);
                cand[i..=j].reverse();
                let c = tour_cost(&cand, &mut jn, &mut s, None);
                if c < cost - 1e-9 {
                    std::mem::swap(&mut order, &mut cand);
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
                    // The block order[i..i + len] moved to position j of the rest.
                    cand.clear();
                    let rest = order[..i].iter().chain(&order[i + len..]);
                    let at = j.min(n - len);
                    cand.extend(rest.clone().take(at));
                    cand.extend_from_slice(&order[i..i + len]);
                    cand.extend(rest.skip(at));
                    let c = tour_cost(&cand, &mut jn, &mut s, None);
                    if c < cost - 1e-9 {
                        std::mem::swap(&mut order, &mut cand);
                        cost = c;
                        improved = true;
                    }
                }
            }
        }
    }
    let mut choice = Vec::new();
    tour_cost(&order, &mut jn, &mut s, Some(&mut choice));
    (order, choice)
}

#[cfg(test)]
mod tests {
    use super::super::{plan_one_region, RegionPlan};
    use super::*;
    use crate::planning::{PlannerConfig, Risk, RiskMap};
    use rand::{RngExt, SeedableRng};

    /// The tour cost as it was before the table: every junction evaluated directly.
    fn direct_cost(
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
            let mut nc = Vec::new();
            let mut nb = Vec::new();
            for tb in &b.variants {
                let (mut bi, mut bc) = (0, f64::INFINITY);
                for (ia, ta) in a.variants.iter().enumerate() {
                    let c = cost[ia] + ta.junction(tb, limits);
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

    /// The search as it was before the table (same moves, same budget, direct costs).
    fn direct_order(
        regs: &[RegionPlan],
        start: [f64; 2],
        limits: &PtuLimits,
    ) -> (Vec<usize>, Vec<usize>) {
        let n = regs.len();
        let mut order = Vec::new();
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
        let (mut cost, _) = direct_cost(&order, regs, start, limits);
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
                    let (c, _) = direct_cost(&cand, regs, start, limits);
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
                        let (c, _) = direct_cost(&cand, regs, start, limits);
                        if c < cost - 1e-9 {
                            order = cand;
                            cost = c;
                            improved = true;
                        }
                    }
                }
            }
        }
        let (_, choice) = direct_cost(&order, regs, start, limits);
        (order, choice)
    }

    /// Regions of a random map: rectangles and blobs of random levels on a grid of random
    /// step, each planned as the planner does (both line directions, so up to 8 variants).
    fn random_regions(rng: &mut impl RngExt) -> (Vec<RegionPlan>, [f64; 2], PtuLimits) {
        let (cols, rows) = (rng.random_range(20..70), rng.random_range(15..50));
        let step = rng.random_range(0.3..1.5);
        let levels = [Risk::High, Risk::Medium, Risk::Low];
        let mut cells = vec![Risk::Out; cols * rows];
        for _ in 0..rng.random_range(2..25) {
            let risk = levels[rng.random_range(0..3)];
            let (c0, r0) = (rng.random_range(0..cols), rng.random_range(0..rows));
            let (w, h) = (rng.random_range(1..12), rng.random_range(1..12));
            for r in r0..(r0 + h).min(rows) {
                for c in c0..(c0 + w).min(cols) {
                    // Ragged edges, so spans have gaps and lines differ in length.
                    if rng.random_bool(0.9) {
                        cells[r * cols + c] = risk;
                    }
                }
            }
        }
        let pan0 = rng.random_range(-160.0..100.0);
        let tilt0 = rng.random_range(-55.0..20.0);
        let map = RiskMap::from_levels(pan0, tilt0, step, cols, rows, cells);
        let limits = PtuLimits {
            max_acc_deg_s2: rng.random_range(40.0..200.0),
            ..PtuLimits::default()
        };
        let cfg = PlannerConfig::default();
        let bounds = map.window().clipped_to(&limits).expect("window in limits");
        let regs = map
            .regions
            .iter()
            .filter_map(|r| {
                let lp = cfg.level(r.risk)?;
                plan_one_region(&map, &r.cells, r.risk, lp, &limits, &bounds)
            })
            .collect();
        (regs, [bounds.pan_deg[0], bounds.tilt_deg[0]], limits)
    }

    #[test]
    fn the_junction_table_gives_the_direct_tour_to_the_bit() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(16);
        let mut checked = 0;
        for _ in 0..16 {
            let (regs, start, limits) = random_regions(&mut rng);
            let n = regs.len();
            // Random orders: the same cost (bit for bit) and the same variants.
            let mut jn = Junctions::new(&regs, start, &limits);
            let mut s = Scratch::default();
            let mut choice = Vec::new();
            for _ in 0..20 {
                let mut order: Vec<usize> = (0..n).collect();
                for i in (1..n).rev() {
                    order.swap(i, rng.random_range(0..=i));
                }
                let (want, want_choice) = direct_cost(&order, &regs, start, &limits);
                let got = tour_cost(&order, &mut jn, &mut s, Some(&mut choice));
                assert_eq!(got.to_bits(), want.to_bits(), "{order:?}");
                assert_eq!(choice, want_choice);
                assert_eq!(
                    tour_cost(&order, &mut jn, &mut s, None).to_bits(),
                    want.to_bits()
                );
            }
            // The whole search: the same order and variants as with direct costs.
            assert_eq!(
                order_regions(&regs, start, &limits),
                direct_order(&regs, start, &limits)
            );
            checked += n;
        }
        assert!(checked > 80, "only {checked} regions");
    }
}
