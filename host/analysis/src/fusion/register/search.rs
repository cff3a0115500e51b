//! The search: starting guesses, their scoring at the coarsest level, and Powell
//! optimisation of the best candidates carried down the pyramid.

use nalgebra::Matrix3;

use super::evaluator::make_evaluator;
use super::pyramid::{build_levels, Level};
use super::{
    apply_homography, homography_from_points, RegisterError, RegisterOptions, Registration,
    Similarity, TransformModel, MAX_THREADS,
};
use crate::fusion::images::ImageF32;
use crate::fusion::powell::{axis_directions, minimize, PowellOptions, PowellResult};
use crate::parallel::par_map;

/// Similarity parameters used by the optimiser: translation of the thermal centre (px) and
/// rotation / log-scale multiplied by the thermal half-diagonal, so one unit of every
/// parameter moves the thermal corners by about one full-resolution pixel.
#[derive(Debug, Clone, Copy)]
struct SimParam {
    /// Thermal image centre (full-res px).
    c: [f64; 2],
    /// Thermal half-diagonal (px).
    radius: f64,
}

impl SimParam {
    fn to_h(self, p: &[f64]) -> Matrix3<f64> {
        let th = p[2] / self.radius;
        let k = (p[3] / self.radius).exp();
        let (s, c) = th.sin_cos();
        let (a, b) = (k * c, k * s);
        // u_v = k R (u − c) + c + t
        let tx = self.c[0] + p[0] - (a * self.c[0] - b * self.c[1]);
        let ty = self.c[1] + p[1] - (b * self.c[0] + a * self.c[1]);
        Matrix3::new(a, -b, tx, b, a, ty, 0.0, 0.0, 1.0)
    }

    fn params_of(self, s: &Similarity) -> [f64; 4] {
        let th = s.rot_deg.to_radians();
        let (sn, cs) = th.sin_cos();
        let (a, b) = (s.scale * cs, s.scale * sn);
        // Centre maps to k R c + t; the parameter is its offset from c.
        let cx = a * self.c[0] - b * self.c[1] + s.tx;
        let cy = b * self.c[0] + a * self.c[1] + s.ty;
        [
            cx - self.c[0],
            cy - self.c[1],
            th * self.radius,
            s.scale.ln() * self.radius,
        ]
    }

    fn to_similarity(self, p: &[f64]) -> Similarity {
        let h = self.to_h(p);
        Similarity {
            tx: h[(0, 2)],
            ty: h[(1, 2)],
            rot_deg: (p[2] / self.radius).to_degrees(),
            scale: (p[3] / self.radius).exp(),
        }
    }
}

/// The best `keep` of `scored` (sorted best first) that differ from every better pick by at
/// least `sep` in some parameter: neighbours of a better start mostly climb the same hill.
fn distinct_best(scored: &[(f64, [f64; 4])], keep: usize, sep: f64) -> Vec<Vec<f64>> {
    let mut picked: Vec<Vec<f64>> = Vec::new();
    for (_, p) in scored {
        if picked.len() == keep {
            break;
        }
        if picked
            .iter()
            .all(|q| p.iter().zip(q).any(|(a, b)| (a - b).abs() >= sep))
        {
            picked.push(p.to_vec());
        }
    }
    picked
}

/// Registers `thermal` onto `visual`; see the module docs.
pub fn register(
    visual: &ImageF32,
    thermal: &ImageF32,
    opts: &RegisterOptions,
) -> Result<Registration, RegisterError> {
    if let Some(init) = &opts.init {
        init.validate()?;
    }
    let span = tracing::debug_span!("register", model = ?opts.model, objective = ?opts.objective);
    let _g = span.enter();
    let pyr = build_levels(visual, thermal, opts)?;

    let (tw, th) = (f64::from(thermal.width), f64::from(thermal.height));
    let (vw, vh) = (f64::from(visual.width), f64::from(visual.height));
    let sp = SimParam {
        c: [(tw - 1.0) / 2.0, (th - 1.0) / 2.0],
        radius: 0.5 * tw.hypot(th),
    };
    // Starting guesses.
    let mut bases = Vec::new();
    match opts.init {
        Some(s) => bases.push(s),
        None => {
            bases.push(Similarity::IDENTITY);
            let ratio = (vw / tw + vh / th) / 2.0;
            for k in [1.0, ratio] {
                // Centres aligned: the cameras look the same way.
                let centred = Similarity {
                    tx: (vw - 1.0) / 2.0 - k * sp.c[0],
                    ty: (vh - 1.0) / 2.0 - k * sp.c[1],
                    rot_deg: 0.0,
                    scale: k,
                };
                if (centred.tx.abs() + centred.ty.abs() > 2.0) || (k - 1.0).abs() > 0.02 {
                    bases.push(centred);
                }
            }
        }
    }
    let mut starts: Vec<[f64; 4]> = Vec::new();
    for b in &bases {
        let p = sp.params_of(b);
        if opts.multistart {
            let g = opts.grid_px * b.scale;
            let dr = opts.grid_rot_deg.to_radians() * sp.radius;
            let ds = (1.0 + opts.grid_scale).ln() * sp.radius;
            // Translations to ±2 grid steps: rotation and scale about the pixel origin move
            // the thermal centre by up to ~45 px on their own, beyond a ±1-step grid's basin.
            // Scoring a start at the coarsest level is cheap; only the best few are refined.
            let t_grid = [-2.0 * g, -g, 0.0, g, 2.0 * g];
            for dy in t_grid {
                for dx in t_grid {
                    for da in [-dr, 0.0, dr] {
                        for dk in [-ds, 0.0, ds] {
                            starts.push([p[0] + dx, p[1] + dy, p[2] + da, p[3] + dk]);
                        }
                    }
                }
            }
        } else {
            starts.push(p);
        }
    }

    let threads = match opts.threads {
        0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
        n => n,
    }
    .clamp(1, MAX_THREADS);
    let mut iterations = 0;
    let mut evaluations = 0;
    let coarse = pyr.len() - 1;
    // `split`: threads for each evaluation, where the candidates are not already spread
    // over the threads.
    let powell_at = |lv: &Level, p0: &[f64], iters: usize, split: usize| {
        let mut ev = make_evaluator(lv, opts, split);
        let f = lv.factor;
        minimize(
            |p: &[f64]| -ev.value(&sp.to_h(p)),
            p0,
            axis_directions(&[f, f, f, f]),
            &PowellOptions {
                line_tol: 0.05 * f.max(1.0),
                max_step: 12.0 * f,
                max_iterations: iters,
                max_line_evals: 25,
                ftol: 1e-5,
            },
        )
    };
    // Optimises every candidate at `lv`: one candidate uses the threads inside its
    // evaluations, several are spread over the threads.
    let optimise_all = |lv: &Level, from: &[Vec<f64>], iters: usize| {
        let split = if from.len() == 1 { threads } else { 1 };
        par_map(from, threads, |p| powell_at(lv, p, iters, split))
    };

    // Coarsest level: score every start (best first; stable, so ties keep the starts'
    // order), optimise the best few, keep the winner.
    let chunk = starts.len().div_ceil(threads).max(1);
    let mut scored: Vec<(f64, [f64; 4])> =
        par_map(&starts.chunks(chunk).collect::<Vec<_>>(), threads, |part| {
            let mut ev = make_evaluator(&pyr[coarse], opts, 1);
            part.iter()
                .map(|p| (ev.value(&sp.to_h(p)), *p))
                .collect::<Vec<_>>()
        })
        .into_iter()
        .flatten()
        .collect();
    scored.sort_by(|a, b| b.0.total_cmp(&a.0));
    evaluations += scored.len();
    let keep = if opts.multistart { 4 } else { 1 };
    // Distinct starts only (see `distinct_best`).
    let sep = 0.75 * opts.grid_px;
    let picked = distinct_best(&scored, keep, sep);
    let mut tally = |rs: Vec<PowellResult>| -> Vec<(f64, Vec<f64>)> {
        rs.into_iter()
            .map(|r| {
                evaluations += r.evaluations;
                iterations += r.iterations;
                (r.f, r.x)
            })
            .collect()
    };
    let mut cands = tally(optimise_all(&pyr[coarse], &picked, 6));
    // Several results go finer before one is chosen: the three best coarse ones one level,
    // the two best of those every further level but the last. At coarse levels near-equal
    // optima are common (one of them a few px off the truth) and only a finer level, with
    // its narrower peaks, tells them apart.
    for l in (0..coarse).rev() {
        cands.sort_by(|a, b| a.0.total_cmp(&b.0));
        cands.truncate(match l {
            0 => 1,
            _ if l + 1 == coarse => 3,
            _ => 2,
        });
        let from: Vec<Vec<f64>> = cands.into_iter().map(|c| c.1).collect();
        cands = tally(optimise_all(&pyr[l], &from, 8));
    }
    cands.sort_by(|a, b| a.0.total_cmp(&b.0));
    let p = cands
        .into_iter()
        .next()
        .map(|c| c.1)
        .unwrap_or_else(|| starts[0].to_vec());
    let similarity = sp.to_similarity(&p);
    let mut homography = sp.to_h(&p);
    let mut value = make_evaluator(&pyr[0], opts, threads).value(&homography);

    if opts.model == TransformModel::Perspective {
        let corners = [
            [0.0, 0.0],
            [tw - 1.0, 0.0],
            [tw - 1.0, th - 1.0],
            [0.0, th - 1.0],
        ];
        let base: Vec<[f64; 2]> = corners
            .iter()
            .map(|c| apply_homography(&homography, *c))
            .collect();
        let to_h = |d: &[f64]| {
            let mut dst = [[0.0; 2]; 4];
            for k in 0..4 {
                dst[k] = [base[k][0] + d[2 * k], base[k][1] + d[2 * k + 1]];
            }
            homography_from_points(&corners, &dst)
        };
        let mut d = vec![0.0; 8];
        for l in (0..pyr.len().min(2)).rev() {
            let lv = &pyr[l];
            let mut ev = make_evaluator(lv, opts, threads);
            let f = lv.factor;
            let r = minimize(
                |x: &[f64]| to_h(x).map_or(0.0, |h| -ev.value(&h)),
                &d,
                axis_directions(&[f; 8]),
                &PowellOptions {
                    line_tol: 0.05 * f,
                    max_step: 8.0 * f,
                    max_iterations: 6,
                    max_line_evals: 25,
                    ftol: 1e-5,
                },
            );
            evaluations += r.evaluations;
            iterations += r.iterations;
            d = r.x;
        }
        if let Some(h) = to_h(&d) {
            let v = make_evaluator(&pyr[0], opts, threads).value(&h);
            if v >= value {
                homography = h;
                value = v;
            }
        }
    }
    let h22 = homography[(2, 2)];
    if h22.abs() > 1e-12 {
        homography /= h22;
    }
    tracing::debug!(value, iterations, evaluations, "registered");
    Ok(Registration {
        homography,
        similarity,
        mi: value,
        iterations,
        evaluations,
    })
}
