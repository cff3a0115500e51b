//! A gas survey without the daemon: the depth grid an LRF scan gives and RMLD readings along
//! a plan's sweeps, from the RMLD's own footprint model, for benchmarks and tests of the
//! detection chain on many scenes (a whole simulated job per scene takes minutes of wall
//! time; this takes a fraction of a second).
//!
//! Readings come at the RMLD rate along every sweep, each the footprint column
//! ([`Rmld::footprint`]: the cone of rays, ambient + gas) averaged over the configured blur
//! poses across its interval and tagged with the pose at its end (as the daemon tags a
//! sub-reading with the pose at its time stamp, the end of its interval), plus noise of
//! σ = a + b·column. Readings of different lines are more than half a second apart (the
//! turn between them takes that long; the survey reads along the lines only). The last
//! reading of a line covers what is left of it. A [`Refiner`] may interrupt a line: its fine
//! raster is flown at once and the rest of the line afterwards, as the daemon does; a fine
//! raster that has bounded its source stops there and the head slews back.

use apache_analysis::planning::{path, DepthGrid, PtuLimits, Reading, Refiner, Segment, Window};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::rmld::Rmld;
use crate::scene::Scene;

/// The depth grid an LRF scan of `window` at `step_deg` would give (Gaussian range noise of
/// `noise_m`, returns up to 30 m).
pub fn depth_grid(
    scene: &Scene,
    window: &Window,
    step_deg: f64,
    noise_m: f64,
    rng: &mut ChaCha8Rng,
) -> DepthGrid {
    let mut g = DepthGrid::for_window(window, step_deg);
    for r in 0..g.rows {
        for c in 0..g.cols {
            let (p, t) = g.angles(c, r);
            let hit = scene
                .cast(scene.head.position, scene.beam_dir(p, t))
                .filter(|h| h.range_m <= 30.0);
            let n: f64 = StandardNormal.sample(rng);
            g.set(c, r, hit.map(|h| h.range_m + noise_m * n));
        }
    }
    g
}

/// Time between the last reading of one line and the first of the next, s (a turn takes at
/// least that; more than the half second within which the detector takes two readings to be
/// on one line).
const LINE_GAP_S: f64 = 1.0;

/// A simulated gas scan.
#[derive(Debug, Clone)]
pub struct Scan {
    /// The readings, in the order taken.
    pub readings: Vec<Reading>,
    /// The planner's estimate of the segments flown (refinements included), s.
    pub time_s: f64,
    /// Fine rasters flown.
    pub refinements: usize,
    /// Largest noise-free excess of a reading over its gas-free column, in σ.
    pub best_z: f64,
    /// Where the refiner flew its fine rasters, `[pan, tilt]` degrees.
    pub refined: Vec<[f64; 2]>,
    /// Fine rasters stopped once they had bounded their source ([`Refiner::take_stop`]).
    pub stopped_early: usize,
    /// Noise-free excess of each reading over its gas-free column, in σ (parallel to
    /// `readings`).
    pub clean_z: Vec<f64>,
    /// Noise-free column of each reading over the scene without gas (its true background),
    /// ppm·m (parallel to `readings`).
    pub background_ppm_m: Vec<f64>,
}

/// Flies `segments` from pan = tilt = 0 over `scene` (`clean`: the same scene without gas, for
/// the noise-free excess) (readings at the RMLD rate along every sweep, blurred over the reading
/// interval, noise of the RMLD model); with a refiner, fine rasters it asks for are flown at
/// once and the interrupted line is finished afterwards.
pub fn fly(
    scene: &Scene,
    clean: &Scene,
    rmld: &Rmld,
    segments: &[Segment],
    mut refiner: Option<Refiner>,
    limits: &PtuLimits,
    rng: &mut ChaCha8Rng,
) -> Scan {
    let cfg = rmld.config();
    let dt = 1.0 / cfg.rate_hz;
    let mut queue: Vec<Segment> = segments.iter().rev().copied().collect();
    let mut flown = Vec::new();
    let mut readings = Vec::new();
    let mut best_z = 0.0f64;
    let mut clean_z = Vec::new();
    let mut background_ppm_m = Vec::new();
    let mut refinements = 0;
    let mut t = 0.0;
    // Segments of the fine raster in flight still queued before its slew back.
    let mut fine_left = 0usize;
    let mut stopped_early = 0;
    while let Some(seg) = queue.pop() {
        fine_left = fine_left.saturating_sub(1);
        let Segment::Sweep {
            from,
            to,
            velocity_deg_s,
            risk,
            region,
        } = seg
        else {
            flown.push(seg);
            continue;
        };
        let len = (to[0] - from[0]).hypot(to[1] - from[1]);
        let v = velocity_deg_s.min(limits.max_vel_deg_s).max(1e-3);
        // The RMLD reads on through the end of a line (the daemon keeps the readings it
        // takes as the head turns): the last, partial interval is read too, its later poses
        // held at the line's end where the head slows and turns.
        let n = (len / v / dt - 1e-9).ceil().max(0.0) as usize;
        let mut interrupted = false;
        for k in 0..n {
            // The reading integrates over [k dt, (k+1) dt]; it is tagged at the end.
            let at = |f: f64| {
                let s = ((k as f64 + f) * dt * v / len.max(1e-9)).min(1.0);
                [
                    from[0] + s * (to[0] - from[0]),
                    from[1] + s * (to[1] - from[1]),
                ]
            };
            let blur = cfg.blur_samples.max(1);
            let mut sum = (0.0, 0.0, 0usize);
            for b in 0..blur {
                let p = at((b as f64 + 0.5) / blur as f64);
                let (g, c) = (
                    rmld.footprint(p[0], p[1], scene).column_ppm_m,
                    rmld.footprint(p[0], p[1], clean).column_ppm_m,
                );
                if let (Some(g), Some(c)) = (g, c) {
                    sum = (sum.0 + g, sum.1 + c, sum.2 + 1);
                }
            }
            if sum.2 == 0 {
                continue;
            }
            let (col, bg) = (sum.0 / sum.2 as f64, sum.1 / sum.2 as f64);
            let sigma = cfg.noise_abs_ppm_m + cfg.noise_rel * col;
            let z = (col - bg) / sigma;
            best_z = best_z.max(z);
            let noise: f64 = StandardNormal.sample(rng);
            let p = at(1.0);
            let r = Reading::at(t, p[0], p[1], col + sigma * noise);
            t += dt;
            readings.push(r);
            clean_z.push(z);
            background_ppm_m.push(bg);
            if let Some(rf) = refiner.as_mut() {
                let fine = rf.on_reading(&r, risk);
                if !fine.is_empty() {
                    refinements += 1;
                    let here = at(1.0);
                    flown.push(Segment::Sweep {
                        from,
                        to: here,
                        velocity_deg_s,
                        risk,
                        region,
                    });
                    queue.push(Segment::Sweep {
                        from: here,
                        to,
                        velocity_deg_s,
                        risk,
                        region,
                    });
                    fine_left = fine.len().saturating_sub(1);
                    queue.extend(fine.into_iter().rev());
                    interrupted = true;
                    break;
                }
                if rf.take_stop() {
                    // The fine raster has bounded its source: the rest of it is skipped and
                    // the head slews back to the interrupted line, as the daemon does.
                    stopped_early += 1;
                    flown.push(Segment::Sweep {
                        from,
                        to: at(1.0),
                        velocity_deg_s,
                        risk,
                        region,
                    });
                    for _ in 0..fine_left {
                        queue.pop();
                    }
                    fine_left = 0;
                    interrupted = true;
                    break;
                }
            }
        }
        if !interrupted {
            flown.push(seg);
        }
        // The turn or slew to the next line: its first reading is not on this one.
        t += LINE_GAP_S;
    }
    Scan {
        readings,
        time_s: path::estimate_time(&flown, [0.0, 0.0], limits),
        refinements,
        best_z,
        refined: refiner.map(|r| r.refined().to_vec()).unwrap_or_default(),
        stopped_early,
        clean_z,
        background_ppm_m,
    }
}
