//! The objective at one pyramid level: joint histograms of the sampled thermal pixels and
//! the visual images they map to, and the (edge) MI from them.

use nalgebra::Matrix3;

use super::pyramid::{level_to_full, ImgLevel, Level, Pt};
use super::{Objective, RegisterOptions};
use crate::fusion::mi::JointHistogram;

pub(super) fn make_evaluator<'a>(
    lv: &'a Level,
    opts: &RegisterOptions,
    threads: usize,
) -> Evaluator<'a> {
    // One extra moving bin each for samples that fall outside the visual image.
    let grey_hist = JointHistogram::new(lv.bins, lv.bins + 1);
    let edge_hist = JointHistogram::new(opts.edge_bins, opts.edge_bins.max(2) + 1);
    Evaluator {
        level: lv,
        objective: opts.objective,
        threads: if lv.grey_pts.len() + lv.edge_only_pts.len() >= MIN_SAMPLES_TO_SPLIT {
            threads
        } else {
            1
        },
        grey: vec![0.0; COPIES * lv.bins.max(1) * (lv.bins + 1)],
        edge: vec![0.0; COPIES * opts.edge_bins.max(1) * (opts.edge_bins.max(2) + 1)],
        grey_hist,
        edge_hist,
    }
}

/// Copies of each histogram: each half of the samples has two, which its loop alternates
/// between (neighbouring samples mostly fall in the same bins, and consecutive additions to
/// one memory cell serialise on the store-to-load latency). The halves can run on two
/// threads; the copies are summed in a fixed order, so the value does not depend on that.
const COPIES: usize = 4;

/// An evaluation with at least this many samples is split over two threads (a thread
/// start costs some 20 µs; the finest level's ~28k samples take ~500 µs).
const MIN_SAMPLES_TO_SPLIT: usize = 16_384;

pub(super) struct Evaluator<'a> {
    level: &'a Level,
    objective: Objective,
    /// 2 to run the two halves of a large evaluation on two threads.
    threads: usize,
    /// `COPIES` grey histograms' counts, back to back.
    grey: Vec<f64>,
    /// `COPIES` edge histograms' counts, back to back.
    edge: Vec<f64>,
    grey_hist: JointHistogram,
    edge_hist: JointHistogram,
}

/// What one pass of the inner loop adds to: two copies of a histogram's counts, the length
/// of one copy, the top moving value inside the image and the "outside" bin.
struct Target<'a> {
    counts: &'a mut [f64],
    copy_len: usize,
    top: f32,
    outside: usize,
}

impl Target<'_> {
    /// Linear Parzen split of moving value `m` into row `row` of copy `copy`.
    #[inline(always)]
    fn add(&mut self, copy: usize, row: usize, m: f32) {
        // max/min rather than clamp: NaN lands in bin 0 instead of poisoning the counts.
        let m = m.max(0.0).min(self.top);
        // Through i32: a single conversion instruction (m is in [0, top], top < 256).
        let m0 = (m as i32 as usize).min(self.outside.saturating_sub(1));
        let w1 = f64::from(m - m0 as f32);
        let i = copy * self.copy_len + row + m0;
        if let Some(c) = self.counts.get_mut(i) {
            *c += 1.0 - w1;
        }
        if let Some(c) = self.counts.get_mut(i + 1) {
            *c += w1;
        }
    }

    /// One count in the "outside the moving image" bin of row `row`.
    #[inline(always)]
    fn add_outside(&mut self, copy: usize, row: usize) {
        if let Some(c) = self
            .counts
            .get_mut(copy * self.copy_len + row + self.outside)
        {
            *c += 1.0;
        }
    }
}

/// Adds `pts` mapped by `h` (row-major 3x3; affine unless `PERSP`) into `grey` (if `GREY`,
/// moving channel 0) and `edge` (if `EDGE`, channel 1); returns how many fell inside.
#[inline(always)]
fn accumulate<const PERSP: bool, const GREY: bool, const EDGE: bool>(
    pts: &[Pt],
    m: &ImgLevel,
    h: &[f64; 9],
    grey: &mut Target<'_>,
    edge: &mut Target<'_>,
) -> usize {
    let [h00, h01, h02, h10, h11, h12, h20, h21, h22] = *h;
    let (umax, vmax) = ((m.w - 1) as f64, (m.h - 1) as f64);
    let mut valid = 0usize;
    for (k, p) in pts.iter().enumerate() {
        let (u, v) = (f64::from(p.u), f64::from(p.v));
        let (x, y) = if PERSP {
            let wz = h20 * u + h21 * v + h22;
            if wz <= 1e-9 {
                (-1.0, -1.0)
            } else {
                (
                    (h00 * u + h01 * v + h02) / wz,
                    (h10 * u + h11 * v + h12) / wz,
                )
            }
        } else {
            (h00 * u + h01 * v + h02, h10 * u + h11 * v + h12)
        };
        let copy = k % 2;
        let (grow, erow) = (p.grey_row as usize, p.edge_row as usize);
        if !(x >= 0.0 && y >= 0.0 && x <= umax && y <= vmax) {
            if GREY {
                grey.add_outside(copy, grow);
            }
            if EDGE {
                edge.add_outside(copy, erow);
            }
            continue;
        }
        valid += 1;
        // Through i32 (one instruction): 0 <= x, y and the images are far below 2^31 px.
        let x0 = (x as i32 as usize).min(m.w - 2);
        let y0 = (y as i32 as usize).min(m.h - 2);
        let fx = (x - x0 as f64) as f32;
        let fy = (y - y0 as f64) as f32;
        let i = y0 * m.w + x0;
        // In bounds: x0 + 1 < w and y0 + 1 < h, checked above.
        let (Some(top), Some(bottom)) = (m.px.get(i..i + 2), m.px.get(i + m.w..i + m.w + 2)) else {
            continue;
        };
        let lerp = |c: usize| {
            let a = top[0][c] + (top[1][c] - top[0][c]) * fx;
            let b = bottom[0][c] + (bottom[1][c] - bottom[0][c]) * fx;
            a + (b - a) * fy
        };
        if GREY {
            grey.add(copy, grow, lerp(0));
        }
        if EDGE {
            edge.add(copy, erow, lerp(1));
        }
    }
    valid
}

impl Evaluator<'_> {
    /// Objective for a full-resolution homography (higher is better).
    pub(super) fn value(&mut self, h_full: &Matrix3<f64>) -> f64 {
        let lv = self.level;
        let s = level_to_full(lv.factor);
        let s_inv = Matrix3::new(
            1.0 / lv.factor,
            0.0,
            -(lv.factor - 1.0) / (2.0 * lv.factor),
            0.0,
            1.0 / lv.factor,
            -(lv.factor - 1.0) / (2.0 * lv.factor),
            0.0,
            0.0,
            1.0,
        );
        let h = s_inv * h_full * s;
        if h.iter().any(|v| !v.is_finite()) {
            return 0.0;
        }
        let m = &lv.moving;
        if m.w < 2 || m.h < 2 || m.px.len() != m.w * m.h {
            return 0.0;
        }
        self.grey.iter_mut().for_each(|c| *c = 0.0);
        self.edge.iter_mut().for_each(|c| *c = 0.0);
        let use_edges = self.objective == Objective::Emi;
        let coeffs = [
            h[(0, 0)],
            h[(0, 1)],
            h[(0, 2)],
            h[(1, 0)],
            h[(1, 1)],
            h[(1, 2)],
            h[(2, 0)],
            h[(2, 1)],
            h[(2, 2)],
        ];
        let affine = coeffs[6] == 0.0 && coeffs[7] == 0.0 && coeffs[8] == 1.0;
        let (gp, ep) = (&lv.grey_pts, &lv.edge_only_pts);
        let (gh, eh) = (gp.len() / 2, ep.len() / 2);
        let e_moving = self.edge_hist.moving_bins();
        let (g_len, e_len) = (self.grey.len() / COPIES, self.edge.len() / COPIES);
        let (g0, g1) = self.grey.split_at_mut(2 * g_len);
        let (e0, e1) = self.edge.split_at_mut(2 * e_len);
        let half = |g: &mut [f64], e: &mut [f64], gp: &[Pt], ep: &[Pt]| {
            let mut grey = Target {
                counts: g,
                copy_len: g_len,
                top: (lv.bins.max(1) - 1) as f32,
                outside: lv.bins,
            };
            let mut edge = Target {
                counts: e,
                copy_len: e_len,
                top: e_moving.saturating_sub(2) as f32,
                outside: e_moving - 1,
            };
            let (g, e) = (&mut grey, &mut edge);
            match (affine, use_edges) {
                (true, true) => {
                    accumulate::<false, true, true>(gp, m, &coeffs, g, e)
                        + accumulate::<false, false, true>(ep, m, &coeffs, g, e)
                }
                (false, true) => {
                    accumulate::<true, true, true>(gp, m, &coeffs, g, e)
                        + accumulate::<true, false, true>(ep, m, &coeffs, g, e)
                }
                (true, false) => accumulate::<false, true, false>(gp, m, &coeffs, g, e),
                (false, false) => accumulate::<true, true, false>(gp, m, &coeffs, g, e),
            }
        };
        let (gp0, gp1) = gp.split_at(gh);
        let (ep0, ep1) = ep.split_at(eh);
        let valid = if self.threads >= 2 {
            let (first, second) = std::thread::scope(|sc| {
                let second = std::thread::Builder::new()
                    .spawn_scoped(sc, || half(&mut *g1, &mut *e1, gp1, ep1));
                let first = half(&mut *g0, &mut *e0, gp0, ep0);
                (first, second.ok().and_then(|t| t.join().ok()))
            });
            // A thread the OS refused (or that died): the second half runs here, afresh.
            let second = second.unwrap_or_else(|| {
                g1.iter_mut().for_each(|c| *c = 0.0);
                e1.iter_mut().for_each(|c| *c = 0.0);
                half(g1, e1, gp1, ep1)
            });
            first + second
        } else {
            half(g0, e0, gp0, ep0) + half(g1, e1, gp1, ep1)
        };
        let n = gp.len() + if use_edges { ep.len() } else { 0 };
        self.grey_hist.set_from_copies(&self.grey, gp.len() as f64);
        let value = if use_edges {
            self.edge_hist.set_from_copies(&self.edge, n as f64);
            self.grey_hist.mutual_information() * self.edge_hist.mutual_information()
        } else {
            self.grey_hist.mutual_information()
        };
        // Shrinking the overlap to a lucky corner must not pay: below half the samples the
        // objective fades out.
        let frac = valid as f64 / n.max(1) as f64;
        if frac < 0.5 {
            value * (frac / 0.5).powi(2)
        } else {
            value
        }
    }
}
