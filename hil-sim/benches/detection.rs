//! Detection benchmark: randomised plant-like scenes with one gas source each (compact cells
//! and Gaussian plumes on pipes, boxes, walls or in free air) and gas-free scenes, each scanned
//! by the raster, the risk strategy without refinement, the adaptive risk strategy, and the
//! adaptive risk strategy with the low-risk level as dense as the medium one (2°, 20 °/s).
//!
//! It runs the analysis chain, not whole daemon jobs (a job per scene takes minutes of wall
//! time here): a depth grid cast from the scene at 1° (2 mm range noise), the risk plan,
//! then readings along the planned sweeps at the RMLD rate from the simulator's own footprint
//! model ([`Rmld::footprint`]: the cone of rays, ambient + gas column) averaged over five
//! poses across each reading interval (motion blur), with its noise σ = a + b·column. The
//! adaptive strategy feeds every reading to the [`Refiner`] and flies the fine raster it asks
//! for, then the rest of the interrupted line. Gas-scan time is the planner's estimate of the
//! segments flown (refinements included). The report's gas image gives the leaks.
//!
//! A source is *detectable* when a noise-free reading of the raster exceeds its background by
//! 5 σ. A leak *matches* a source when it lies within 1.5° plus the source's angular radius.
//!
//! `cargo bench -p apache-hil-sim --bench detection` runs 120 gas scenes and 30 gas-free
//! scenes over 3 seeds; `-- --quick` runs 40 + 10 over one seed (under two minutes).

use std::time::Instant;

use apache_analysis::planning::{
    self, GasImage, LevelParams, PlannerConfig, PtuLimits, Refiner, Risk, Segment, Window,
};
use apache_hil_sim::rmld::{Rmld, RmldConfig};
use apache_hil_sim::scene::{HitKind, Scene};
use apache_hil_sim::survey::{depth_grid, fly};
use nalgebra::Vector3;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The inspected window (head frame, degrees).
const WINDOW: Window = Window {
    pan_deg: [-20.0, 20.0],
    tilt_deg: [-20.0, 15.0],
};

/// Where a source sits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Place {
    Pipe,
    Box,
    Wall,
    FreeAir,
}

impl Place {
    fn name(self) -> &'static str {
        match self {
            Place::Pipe => "pipe",
            Place::Box => "box",
            Place::Wall => "wall/floor",
            Place::FreeAir => "free air",
        }
    }
}

/// The gas source of a scene.
#[derive(Debug, Clone, Copy)]
struct Source {
    center: Vector3<f64>,
    /// Angular radius seen from the head, degrees.
    radius_deg: f64,
    place: Place,
    pan_deg: f64,
    tilt_deg: f64,
    range_m: f64,
    /// A compact cell (else a Gaussian plume).
    compact: bool,
    /// Column through the centre, ppm·m.
    column_ppm_m: f64,
}

/// A plant-like scene: back wall, floor, horizontal pipes, risers and boxes, as TOML.
fn plant_toml(rng: &mut ChaCha8Rng) -> String {
    let mut s = String::from(
        "name = \"bench\"\ndescription = \"random plant\"\n[head]\nposition = [0.0, 0.0, 1.5]\n\
         [inspection]\npan_deg = [-20.0, 20.0]\ntilt_deg = [-20.0, 15.0]\nambient_ppm = 1.9\n",
    );
    let wall_x = rng.random_range(7.0..14.0);
    s += &format!(
        "[[plane]]\ncenter = [{wall_x}, 0.0, 3.0]\nnormal = [-1.0, 0.0, 0.0]\nup = [0.0, 0.0, 1.0]\nsize = [30.0, 8.0]\n"
    );
    s += "[[plane]]\ncenter = [8.0, 0.0, 0.0]\nnormal = [0.0, 0.0, 1.0]\nup = [1.0, 0.0, 0.0]\nsize = [30.0, 30.0]\n";
    for _ in 0..rng.random_range(2..6) {
        let x = rng.random_range(2.5..wall_x - 0.3);
        let z = rng.random_range(0.4..3.2);
        let r = rng.random_range(0.03..0.15);
        s += &format!(
            "[[cylinder]]\nstart = [{x}, -8.0, {z}]\nend = [{x}, 8.0, {z}]\nradius = {r}\n"
        );
    }
    for _ in 0..rng.random_range(0..3) {
        let x = rng.random_range(2.5..wall_x - 0.5);
        let y = rng.random_range(-0.35 * x..0.35 * x);
        let r = rng.random_range(0.05..0.4);
        s += &format!(
            "[[cylinder]]\nstart = [{x}, {y}, 0.0]\nend = [{x}, {y}, 3.5]\nradius = {r}\n"
        );
    }
    for _ in 0..rng.random_range(1..5) {
        let x = rng.random_range(2.5..wall_x - 0.7);
        let y = rng.random_range(-0.35 * x..0.35 * x);
        let (a, b, c) = (
            rng.random_range(0.15..1.2),
            rng.random_range(0.15..1.2),
            rng.random_range(0.15..1.5),
        );
        let z = rng.random_range(c / 2.0..2.5);
        let yaw = rng.random_range(-40.0..40.0);
        s += &format!(
            "[[box]]\ncenter = [{x}, {y}, {z}]\nsize = [{a}, {b}, {c}]\nyaw_deg = {yaw}\n"
        );
    }
    s
}

fn dir(pan: f64, tilt: f64) -> Vector3<f64> {
    let (p, t) = (pan.to_radians(), tilt.to_radians());
    Vector3::new(t.cos() * p.cos(), t.cos() * p.sin(), t.sin())
}

/// Places one source in `scene` (compact cell or Gaussian plume), or `None` after too many
/// tries.
fn add_source(scene: &mut Scene, rng: &mut ChaCha8Rng) -> Option<Source> {
    let head = scene.head.position;
    let want = match rng.random_range(0..4) {
        0 => Place::Pipe,
        1 => Place::Box,
        2 => Place::Wall,
        _ => Place::FreeAir,
    };
    for _ in 0..400 {
        let pan = rng.random_range(WINDOW.pan_deg[0] + 3.0..WINDOW.pan_deg[1] - 3.0);
        let tilt = rng.random_range(WINDOW.tilt_deg[0] + 3.0..WINDOW.tilt_deg[1] - 3.0);
        let d = dir(pan, tilt);
        let Some(hit) = scene.cast(head, d) else {
            continue;
        };
        let size = (0.03f64.ln() + rng.random_range(0.0..1.0) * (0.5f64 / 0.03).ln()).exp();
        let range = match (want, hit.kind) {
            (Place::Pipe, HitKind::Cylinder)
            | (Place::Box, HitKind::Box)
            | (Place::Wall, HitKind::Plane) => hit.range_m - size / 2.0,
            (Place::FreeAir, _) if hit.range_m > 3.5 => {
                rng.random_range(2.0..(hit.range_m - 1.5).min(12.0))
            }
            _ => continue,
        };
        if !(2.0..=12.0).contains(&range) {
            continue;
        }
        let center = head + d * range;
        let column = (200f64.ln() + rng.random_range(0.0..1.0) * 100f64.ln()).exp();
        let compact = rng.random_bool(0.5);
        let gas = if compact {
            let radius = size / 2.0;
            planning_gas_sphere(center, radius, column / (2.0 * radius))
        } else {
            let sigma = size / 2.0;
            let peak = column / (sigma * (std::f64::consts::TAU).sqrt());
            apache_hil_sim::scene::GasVolume::Gaussian {
                center,
                sigma: Vector3::new(sigma, sigma, sigma),
                peak_ppm: peak,
            }
        };
        scene.gas.push(gas);
        return Some(Source {
            center,
            radius_deg: (size / 2.0 / range).atan().to_degrees(),
            place: want,
            pan_deg: pan,
            tilt_deg: tilt,
            range_m: range,
            compact,
            column_ppm_m: column,
        });
    }
    None
}

fn planning_gas_sphere(
    center: Vector3<f64>,
    radius: f64,
    ppm: f64,
) -> apache_hil_sim::scene::GasVolume {
    apache_hil_sim::scene::GasVolume::Sphere {
        center,
        radius,
        ppm,
    }
}

/// Distance from `p` to the nearest sweep of `segments`, degrees, and that sweep's level.
fn nearest_sweep(segments: &[Segment], p: [f64; 2]) -> Option<(f64, Risk)> {
    segments
        .iter()
        .filter_map(|s| match *s {
            Segment::Sweep { from, to, risk, .. } => {
                let d = [to[0] - from[0], to[1] - from[1]];
                let l2 = d[0] * d[0] + d[1] * d[1];
                let f = if l2 > 0.0 {
                    (((p[0] - from[0]) * d[0] + (p[1] - from[1]) * d[1]) / l2).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                let q = [from[0] + f * d[0], from[1] + f * d[1]];
                Some(((q[0] - p[0]).hypot(q[1] - p[1]), risk))
            }
            _ => None,
        })
        .min_by(|a, b| a.0.total_cmp(&b.0))
}

/// What one strategy found in one scene.
#[derive(Debug, Clone, Default)]
struct Outcome {
    matched: usize,
    false_leaks: usize,
    loc_err_m: Option<f64>,
    /// Angle between the leak's direction and the source's centre, °.
    angle_err_deg: f64,
    ambiguous: bool,
    honest_interval: bool,
}

fn judge(leaks: &[planning::Leak], src: Option<&Source>, head: Vector3<f64>) -> Outcome {
    let mut o = Outcome::default();
    for l in leaks {
        let hit = src.is_some_and(|s| {
            (l.pan_deg - s.pan_deg).hypot(l.tilt_deg - s.tilt_deg) <= 1.5 + s.radius_deg
        });
        if !hit {
            o.false_leaks += 1;
            continue;
        }
        o.matched += 1;
        let Some(s) = src else { continue };
        if o.matched == 1 {
            o.angle_err_deg = (l.pan_deg - s.pan_deg).hypot(l.tilt_deg - s.tilt_deg);
            o.ambiguous = l.ambiguous;
            o.honest_interval = l
                .range_m
                .is_some_and(|[a, b]| a - 0.3 <= s.range_m && s.range_m <= b + 0.3);
            o.loc_err_m = l
                .position_m
                .map(|p| (head + Vector3::new(p[0], p[1], p[2]) - s.center).norm());
        }
    }
    o
}

#[derive(Default)]
struct Tally {
    detectable: usize,
    detected: usize,
    detected_and_raster: usize,
    raster_detected: usize,
    exactly_one: usize,
    found_sources: usize,
    false_gas_free: usize,
    false_with_gas: usize,
    gas_free: usize,
    errors: Vec<f64>,
    angle_errors: Vec<f64>,
    ambiguous: usize,
    honest: usize,
    time: Vec<f64>,
    reduction: Vec<f64>,
    refinements: usize,
    refinements_gas_free: usize,
    /// Fine rasters stopped once they had bounded their source.
    stopped_early: usize,
    /// Gas-scan time the refinements added (this strategy's time minus the same plan flown
    /// without refinement), s.
    refine_time_s: f64,
    /// Raster finds this strategy's lines never saw above the trigger threshold (noise-free).
    unseen: usize,
    by_place: [(usize, usize); 4],
}

fn pct(a: usize, b: usize) -> f64 {
    if b == 0 {
        f64::NAN
    } else {
        100.0 * a as f64 / b as f64
    }
}

fn quantile(v: &[f64], q: f64) -> f64 {
    let mut v = v.to_vec();
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// Why a gas-free scene gave leaks (`DETECTION_FALSE=1`): per leak, the readings near it that
/// the report's scoring found significant, with their true (noise-free, gas-free) column, the
/// predicted background and σ, and the noise the simulator drew in its own σ.
fn explain_false_leaks(
    name: &str,
    seed: u64,
    k: usize,
    scan: &apache_hil_sim::survey::Scan,
    leaks: &[planning::Leak],
    grid: &planning::DepthGrid,
    c: &PlannerConfig,
) {
    let scores = planning::detect::score_all(
        &c.detect,
        &scan.readings,
        Some(grid),
        c.beam_full_angle_deg,
        c.ambient_ppm,
    );
    let rmld = RmldConfig::default();
    for l in leaks {
        eprintln!(
            "false leak {name} scene {seed}/{k}: ({:.2}, {:.2}) peak {:.1} ppm·m, {:.1} σ, {} readings",
            l.pan_deg, l.tilt_deg, l.peak_ppm_m, l.significance_sigma, l.readings
        );
        for (j, (r, s)) in scan.readings.iter().zip(&scores).enumerate() {
            let d = (r.pan_deg - l.pan_deg).hypot(r.tilt_deg - l.tilt_deg);
            if d > c.detect.cluster_link_deg + 1.0 || s.z < 2.0 {
                continue;
            }
            let prev = j.checked_sub(1).and_then(|i| scan.readings.get(i));
            let from = prev
                .filter(|q| (r.time_s - q.time_s).abs() <= 0.5)
                .map_or([r.pan_deg, r.tilt_deg], |q| [q.pan_deg, q.tilt_deg]);
            let to = [r.pan_deg, r.tilt_deg];
            let swept = planning::detect::swept_footprint(grid, from, to, c.beam_full_angle_deg);
            let next = scan.readings.get(j + 1);
            eprintln!(
                "    prev {:?} next {:?}",
                prev.map(|q| (q.time_s - r.time_s, q.pan_deg, q.tilt_deg)),
                next.map(|q| (q.time_s - r.time_s, q.pan_deg, q.tilt_deg))
            );
            let bg = scan.background_ppm_m[j];
            let true_sigma = rmld.noise_abs_ppm_m + rmld.noise_rel * bg;
            eprintln!(
                "  #{j} ({:.2}, {:.2}) from ({:.2}, {:.2}): {:.1} ppm·m, true bg {:.1}, \
                 predicted {:.1} ± σ {:.1} -> z {:.1}; noise drawn {:.1} true σ; {:?}",
                r.pan_deg,
                r.tilt_deg,
                from[0],
                from[1],
                r.ppm_m,
                bg,
                s.background_ppm_m,
                s.sigma_ppm_m,
                s.z,
                (r.ppm_m - bg) / true_sigma,
                swept,
            );
        }
    }
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let (n_gas, n_free, seeds): (usize, usize, &[u64]) = if quick {
        (40, 10, &[1])
    } else {
        (40, 10, &[1, 2, 3])
    };
    let t0 = Instant::now();
    let cfg = PlannerConfig::default();
    let limits = PtuLimits::default();
    let names = [
        "raster 1°",
        "risk, no refinement",
        "risk + refinement",
        "risk + refinement, low 2° at 20 °/s",
    ];
    let mut tally: [Tally; 4] = Default::default();
    // The same strategy with the low-risk level as dense as the medium one: coverage bought
    // with time.
    let mut dense = cfg.clone();
    dense.low = dense.medium;
    let rmld = Rmld::new(RmldConfig::default(), 0);
    let hi = cfg.level(Risk::High).unwrap_or(LevelParams {
        spacing_deg: 1.0,
        velocity_deg_s: 10.0,
    });
    let raster = planning::plan_raster(&WINDOW, &hi, &limits).expect("raster plan");
    let mut scenes = 0;
    for &seed in seeds {
        for k in 0..n_gas + n_free {
            let mut rng = ChaCha8Rng::seed_from_u64(seed * 1_000_003 + k as u64);
            let toml = plant_toml(&mut rng);
            let Ok(clean) = Scene::from_toml_str(&toml, "bench.toml") else {
                eprintln!("scene {seed}/{k} did not load");
                continue;
            };
            let mut scene = clean.clone();
            let src = if k < n_gas {
                match add_source(&mut scene, &mut rng) {
                    Some(s) => Some(s),
                    None => continue,
                }
            } else {
                None
            };
            scenes += 1;
            let head = scene.head.position;
            let grid = depth_grid(&scene, &WINDOW, 1.0, 0.002, &mut rng);
            let Ok(rp) = planning::plan_risk(&grid, &cfg, &limits) else {
                eprintln!("scene {seed}/{k}: no risk plan");
                continue;
            };
            let Ok(rp_dense) = planning::plan_risk(&grid, &dense, &limits) else {
                eprintln!("scene {seed}/{k}: no dense risk plan");
                continue;
            };
            let plans: [(&[Segment], bool); 4] = [
                (&raster.segments, false),
                (&rp.plan.segments, false),
                (&rp.plan.segments, true),
                (&rp_dense.plan.segments, true),
            ];
            let mut raster_hit = false;
            let mut raster_z = 0.0;
            let mut raster_time = 0.0;
            let mut plain_time = 0.0;
            let mut detectable = false;
            for (i, (segs, adaptive)) in plans.into_iter().enumerate() {
                let (c, p) = if i == 3 {
                    (&dense, &rp_dense)
                } else {
                    (&cfg, &rp)
                };
                let refiner = adaptive.then(|| Refiner::new(c, p, Some(&grid), &limits));
                let scan = fly(&scene, &clean, &rmld, segs, refiner, &limits, &mut rng);
                let img = GasImage::build(&scan.readings, &WINDOW, c, Some(&grid));
                let o = judge(img.leaks(), src.as_ref(), head);
                if src.is_none()
                    && o.false_leaks > 0
                    && std::env::var_os("DETECTION_FALSE").is_some()
                {
                    explain_false_leaks(names[i], seed, k, &scan, img.leaks(), &grid, c);
                }
                let t = &mut tally[i];
                t.time.push(scan.time_s);
                t.refinements += scan.refinements;
                t.stopped_early += scan.stopped_early;
                if i == 1 {
                    plain_time = scan.time_s;
                } else if i == 2 {
                    t.refine_time_s += scan.time_s - plain_time;
                }
                if src.is_none() {
                    t.refinements_gas_free += scan.refinements;
                }
                if i == 0 {
                    raster_time = scan.time_s;
                    detectable = scan.best_z >= 5.0;
                    raster_z = scan.best_z;
                    raster_hit = o.matched > 0;
                } else {
                    t.reduction.push(100.0 * (1.0 - scan.time_s / raster_time));
                }
                // `DETECTION_MISSES=1` explains the misses of the adaptive strategy (row 2) among
                // the raster's finds; `DETECTION_MISSES=raster` the raster's misses of
                // detectable sources.
                let explain = std::env::var("DETECTION_MISSES").ok();
                let missed = match explain.as_deref() {
                    Some("raster") => i == 0 && detectable && o.matched == 0,
                    Some(_) => i == 2 && raster_hit && o.matched == 0,
                    None => false,
                };
                if let Some(s) = src.filter(|_| missed) {
                    let at = [s.pan_deg, s.tilt_deg];
                    let (line_deg, line_risk) =
                        nearest_sweep(segs, at).unwrap_or((f64::NAN, Risk::Out));
                    // The reading that saw most of the source (noise-free), and where.
                    let seen = scan
                        .readings
                        .iter()
                        .zip(&scan.clean_z)
                        .max_by(|a, b| a.1.total_cmp(b.1))
                        .map(|(r, z)| (*z, (r.pan_deg - at[0]).hypot(r.tilt_deg - at[1])));
                    // What the online detector made of the readings near the source: its
                    // best own z and neighbourhood score there (the trigger is at
                    // `alarm_z`).
                    let mut det = planning::detect::OnlineDetector::new(
                        &cfg.detect,
                        Some(&grid),
                        cfg.beam_full_angle_deg,
                        cfg.ambient_ppm,
                        cfg.alarm_ppm_m,
                    );
                    let (mut seen_z, mut seen_nz) = (f64::NEG_INFINITY, f64::NEG_INFINITY);
                    for r in &scan.readings {
                        let v = det.observe(r);
                        if (r.pan_deg - at[0]).hypot(r.tilt_deg - at[1]) <= 2.5 + s.radius_deg {
                            seen_z = seen_z.max(v.score.z);
                            seen_nz = seen_nz.max(v.neighbourhood_z);
                        }
                    }
                    let near_refinements = scan
                        .refined
                        .iter()
                        .filter(|q| (q[0] - at[0]).hypot(q[1] - at[1]) <= 6.0)
                        .count();
                    eprintln!(
                        "missed {} {} r {:.2}° {:.0} ppm·m at ({:.1}, {:.1}) {:.1} m, risk {:?}, \
                         nearest line {:.2}° ({:?}), raster best {:.1} σ, risk best {:.1} σ \
                         {:.1}° away, detector z {:.1} / neighbourhood {:.1}, \
                         refinements within 6°: {}, leaks {}",
                        s.place.name(),
                        if s.compact { "cell" } else { "plume" },
                        s.radius_deg,
                        s.column_ppm_m,
                        s.pan_deg,
                        s.tilt_deg,
                        s.range_m,
                        rp.risk_map.risk_at(s.pan_deg, s.tilt_deg),
                        line_deg,
                        line_risk,
                        raster_z,
                        seen.map_or(0.0, |x| x.0),
                        seen.map_or(f64::NAN, |x| x.1),
                        seen_z,
                        seen_nz,
                        near_refinements,
                        img.leaks().len()
                    );
                }
                if raster_hit && scan.best_z < cfg.detect.alarm_z() {
                    t.unseen += 1;
                }
                match src {
                    None => {
                        t.gas_free += 1;
                        t.false_gas_free += o.false_leaks;
                    }
                    Some(s) => {
                        t.false_with_gas += o.false_leaks;
                        if detectable {
                            t.detectable += 1;
                            let place = s.place as usize;
                            t.by_place[place].0 += 1;
                            if o.matched > 0 {
                                t.by_place[place].1 += 1;
                            }
                        }
                        if raster_hit {
                            t.raster_detected += 1;
                        }
                        if o.matched > 0 {
                            t.found_sources += 1;
                            t.exactly_one += usize::from(o.matched == 1);
                            if detectable {
                                t.detected += 1;
                            }
                            if raster_hit {
                                t.detected_and_raster += 1;
                            }
                            t.ambiguous += usize::from(o.ambiguous);
                            t.honest += usize::from(o.ambiguous && o.honest_interval);
                            if let Some(e) = o.loc_err_m {
                                t.errors.push(e);
                            }
                            t.angle_errors.push(o.angle_err_deg);
                        }
                    }
                }
            }
        }
    }
    println!(
        "{scenes} scenes ({} gas, {} gas-free per seed, seeds {seeds:?}), {:.0} s\n",
        n_gas,
        n_free,
        t0.elapsed().as_secs_f64()
    );
    println!(
        "| strategy | detectable found | of raster's finds | false leaks / gas-free scene | false leaks, gas scenes | exactly 1 leak per found source | loc. error median / p90, m | direction error median / p90, ° | ambiguous (range holds truth) | gas scan mean, s | median reduction vs raster | refinements |"
    );
    println!(
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
    );
    for (name, t) in names.iter().zip(&tally) {
        let found = t.found_sources;
        println!(
            "| {name} | {}/{} ({:.1} %) | {}/{} ({:.1} %) | {:.3} ({} in {}) | {} | {:.1} % | {:.2} / {:.2} | {:.2} / {:.2} | {} ({}) | {:.1} | {} | {} |",
            t.detected,
            t.detectable,
            pct(t.detected, t.detectable),
            t.detected_and_raster,
            t.raster_detected,
            pct(t.detected_and_raster, t.raster_detected),
            t.false_gas_free as f64 / t.gas_free.max(1) as f64,
            t.false_gas_free,
            t.gas_free,
            t.false_with_gas,
            pct(t.exactly_one, found),
            quantile(&t.errors, 0.5),
            quantile(&t.errors, 0.9),
            quantile(&t.angle_errors, 0.5),
            quantile(&t.angle_errors, 0.9),
            t.ambiguous,
            t.honest,
            t.time.iter().sum::<f64>() / t.time.len().max(1) as f64,
            if t.reduction.is_empty() {
                "-".to_owned()
            } else {
                format!("{:.1} %", quantile(&t.reduction, 0.5))
            },
            t.refinements
        );
    }
    println!("\nrefinements in gas-free scenes; raster finds never seen above the trigger's {:.2} σ (noise-free):", cfg.detect.alarm_z());
    for (name, t) in names.iter().zip(&tally) {
        println!(
            "  {name}: {} refinements in {} gas-free scenes; {} of {} raster finds unseen",
            t.refinements_gas_free, t.gas_free, t.unseen, t.raster_detected
        );
    }
    let t = &tally[2];
    println!(
        "\nrisk + refinement: {} fine rasters, {} stopped once they had bounded their source, \
         {:.1} s of gas scan per refinement on average",
        t.refinements,
        t.stopped_early,
        t.refine_time_s / t.refinements.max(1) as f64
    );
    println!("\ndetectable sources found, by place:");
    for (name, t) in names.iter().zip(&tally) {
        let parts: Vec<String> = [Place::Pipe, Place::Box, Place::Wall, Place::FreeAir]
            .iter()
            .map(|p| {
                let (n, f) = t.by_place[*p as usize];
                format!("{} {f}/{n}", p.name())
            })
            .collect();
        println!("  {name}: {}", parts.join(", "));
    }
}
