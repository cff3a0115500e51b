//! The order of the regions: a small travelling-salesman search over region orders, each
//! region flown in its best traversal variant given its neighbours.

use super::timing::slew_time;
use super::RegionPlan;
use crate::planning::PtuLimits;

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
