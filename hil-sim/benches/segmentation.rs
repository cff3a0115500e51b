//! Segmentation and planning on the generated scene corpus, scored against its truth: per
//! scene and overall cylinder precision/recall, radius error, plane recall, the fraction of
//! true cylinder area planned high risk and of box/beam area labelled cylinder, for the LRF
//! scan, the depth camera (its frames fused onto the LRF's grid as the daemon's depth scan
//! fuses them) and uniformly sampled clouds; then segmentation + planning time of
//! ~10k and ~100k points on one thread (median of 5 runs).
//!
//! Run: `cargo bench -p apache-hil-sim --bench segmentation` (whole corpus) or
//! `cargo bench -p apache-hil-sim --bench segmentation -- --quick` (one scene per theme).
//! Add `--verbose` for the misses and wrong cylinders of every scene, and
//! `--open3d PYTHON` to write each scene's LRF and sampled clouds with their true plane per
//! point into `target/segmentation-bench/` and run `scripts/open3d_planes.py` with that
//! Python (which must have `open3d`) on them: Open3D's `segment_plane` against the same truth.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use apache_analysis::planning::{
    cloud_from_grid, grid_from_points, plan_risk, segment_cloud_timed, PlannerConfig, PtuLimits,
    StageTimes, Window,
};
use apache_hil_sim::corpus::clouds::Tag;
use apache_hil_sim::corpus::clouds::{
    depth_camera, lrf_scan, uniform_samples, DepthCamera, LrfScan,
};
use apache_hil_sim::corpus::score::{score_lrf, score_points, SceneScore};
use apache_hil_sim::corpus::{self, CorpusScene};
use apache_hil_sim::scene::HitKind;

/// LRF steps the scenes cycle through, degrees.
const STEPS: [f64; 4] = [0.15, 0.2, 0.25, 0.3];

fn line(name: &str, s: &SceneScore) -> String {
    let (med, max, within) = s.radius_summary();
    format!(
        "{name:<22} {:>7} {:>5.2} {:>4}/{:<4} {:>6.3} {:>6.3} {:>6.1}/{:<6.1} {:>5.0}% {:>5.3} {:>6.3} {:>6.3} {:>6.3}",
        s.points,
        s.step_deg,
        s.cylinders_found,
        s.cylinders_resolved,
        s.recall(),
        s.precision(),
        100.0 * med,
        100.0 * max,
        100.0 * within,
        s.plane_recall(),
        s.cylinder_high(),
        s.boxy_cylinder(),
        s.boxy_high(),
    )
}

fn header() -> String {
    format!(
        "{:<22} {:>7} {:>5} {:>9} {:>6} {:>6} {:>13} {:>6} {:>5} {:>6} {:>6} {:>6}",
        "scene/cloud",
        "points",
        "step",
        "found/res",
        "recall",
        "prec",
        "r err med/max%",
        "r<10%",
        "plane",
        "cylHi",
        "boxCyl",
        "boxHi"
    )
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let quick = args.iter().any(|a| a == "--quick");
    let verbose = args.iter().any(|a| a == "--verbose");
    let open3d = args
        .iter()
        .position(|a| a == "--open3d")
        .and_then(|k| args.get(k + 1).cloned());
    let export_dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/segmentation-bench");
    let mut exported: Vec<PathBuf> = Vec::new();
    let cfg = PlannerConfig {
        threads: 1,
        ..PlannerConfig::default()
    };
    let limits = PtuLimits::default();
    let entries = if quick {
        corpus::quick_entries()
    } else {
        corpus::entries()
    };
    let mut totals = [
        SceneScore::default(),
        SceneScore::default(),
        SceneScore::default(),
    ];
    let kinds = ["lrf", "depth-camera", "uniform-80k"];
    println!("{}", header());
    let t0 = Instant::now();
    for (k, e) in entries.iter().enumerate() {
        let cs = corpus::build(e);
        let step = STEPS[k % STEPS.len()];
        let scan = lrf_scan(
            &cs.scene,
            &LrfScan {
                step_deg: step,
                seed: e.seed,
                ..LrfScan::default()
            },
        );
        // The camera's frames fused onto the same grid the LRF scans (as the daemon's depth
        // scan fuses them), so both kinds meet the same scorer at the same step.
        let cam = depth_camera(
            &cs.scene,
            &DepthCamera {
                seed: e.seed,
                step_deg: step,
                ..DepthCamera::default()
            },
        );
        let uni = uniform_samples(&cs.scene, 80_000, 0.0, cfg.max_range_m, e.seed);
        if open3d.is_some() {
            let _ = std::fs::create_dir_all(&export_dir);
            let lrf_pts = apache_analysis::planning::cloud_from_grid(&scan.grid, &cfg);
            let tags: Vec<Option<Tag>> = lrf_pts
                .cells
                .iter()
                .map(|&c| scan.tags.get(c).copied().flatten())
                .collect();
            for (kind, pts, tags) in [
                ("lrf", &lrf_pts.points, &tags),
                ("uniform", &uni.points, &uni.tags),
            ] {
                let path = export_dir.join(format!("{}-{kind}.txt", e.name));
                if export(&path, pts, tags).is_ok() {
                    exported.push(path);
                }
            }
        }
        let results = [
            score_lrf(&cs, &scan, &cfg, &limits),
            score_lrf(&cs, &cam, &cfg, &limits),
            score_points(&cs, &uni, &cfg, &limits),
        ];
        for (i, r) in results.into_iter().enumerate() {
            match r {
                Ok((_, s)) => {
                    println!("{}", line(&format!("{}/{}", e.name, kinds[i]), &s));
                    if verbose {
                        for n in &s.notes {
                            println!("    {n}");
                        }
                    }
                    totals[i].add(&s);
                }
                Err(err) => println!("{}/{}: plan failed: {err}", e.name, kinds[i]),
            }
        }
    }
    println!();
    println!("{}", header());
    let mut all = SceneScore::default();
    for (i, t) in totals.iter().enumerate() {
        println!("{}", line(&format!("ALL {}", kinds[i]), t));
        all.add(t);
    }
    println!("{}", line("ALL", &all));
    for (i, t) in totals.iter().enumerate() {
        let [own, near_ok, near_wrong, other] = t.boxy_high_sources.map(|k| {
            if t.boxy_points == 0 {
                0.0
            } else {
                k as f64 / t.boxy_points as f64
            }
        });
        println!(
            "box/beam area high, {}: {own:.3} labelled cylinder, {near_ok:.3} margin of a matched cylinder, {near_wrong:.3} margin of a wrong one, {other:.3} other",
            kinds[i]
        );
    }
    for (i, t) in totals.iter().enumerate() {
        let [own, near_ok, near_wrong, other] = t.cylinder_high_sources.map(|k| {
            if t.cylinder_points == 0 {
                0.0
            } else {
                k as f64 / t.cylinder_points as f64
            }
        });
        println!(
            "true cylinder area high, {}: {own:.3} labelled cylinder, {near_ok:.3} margin of a matched cylinder, {near_wrong:.3} margin of a wrong one, {other:.3} other",
            kinds[i]
        );
    }
    println!(
        "({} scenes, {:.1} s)",
        entries.len(),
        t0.elapsed().as_secs_f64()
    );
    timing(&cfg, &limits);
    if verbose {
        stage_timing(&cfg);
    }
    if let Some(python) = open3d {
        let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scripts/open3d_planes.py");
        match std::process::Command::new(&python)
            .arg(&script)
            .args(&exported)
            .output()
        {
            Ok(out) => {
                print!("{}", String::from_utf8_lossy(&out.stdout));
                eprint!("{}", String::from_utf8_lossy(&out.stderr));
            }
            Err(err) => println!("open3d comparison: cannot run {python}: {err}"),
        }
    }
}

/// Writes `x y z truth_plane` per point (`-1` off the true planes).
fn export(path: &Path, pts: &[[f64; 3]], tags: &[Option<Tag>]) -> std::io::Result<()> {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    for (p, t) in pts.iter().zip(tags) {
        let plane = match t {
            Some((HitKind::Plane, i)) => *i as i64,
            _ => -1,
        };
        writeln!(f, "{} {} {} {plane}", p[0], p[1], p[2])?;
    }
    f.flush()
}

/// Segmentation + planning time of ~10k and ~100k LRF points on one thread.
fn timing(cfg: &PlannerConfig, limits: &PtuLimits) {
    let cs: CorpusScene = corpus::build(&corpus::entries()[4]);
    for (label, step) in [("10k", 0.62), ("100k", 0.196)] {
        let scan = lrf_scan(
            &cs.scene,
            &LrfScan {
                window: Window {
                    pan_deg: [-35.0, 35.0],
                    tilt_deg: [-30.0, 25.0],
                },
                step_deg: step,
                ..LrfScan::default()
            },
        );
        let n = scan.grid.ranges_m.iter().filter(|r| r.is_some()).count();
        let mut times: Vec<f64> = (0..5)
            .map(|_| {
                let t = Instant::now();
                let rp = plan_risk(&scan.grid, cfg, limits);
                let dt = t.elapsed().as_secs_f64() * 1e3;
                std::hint::black_box(rp.is_ok());
                dt
            })
            .collect();
        times.sort_by(f64::total_cmp);
        println!(
            "segmentation + planning {label} ({n} points, {} scene, 1 thread): median {:.1} ms (min {:.1}, max {:.1})",
            cs.entry.name, times[2], times[0], times[4]
        );
    }
}

/// Per-stage segmentation times (median of 5 per stage) of the timing clouds and of one
/// 80 000-point sampled cloud (`--verbose`).
fn stage_timing(cfg: &PlannerConfig) {
    let cs: CorpusScene = corpus::build(&corpus::entries()[4]);
    let mut clouds = Vec::new();
    for (label, step) in [("10k lrf", 0.62), ("100k lrf", 0.196)] {
        let scan = lrf_scan(
            &cs.scene,
            &LrfScan {
                window: Window {
                    pan_deg: [-35.0, 35.0],
                    tilt_deg: [-30.0, 25.0],
                },
                step_deg: step,
                ..LrfScan::default()
            },
        );
        let cloud = cloud_from_grid(&scan.grid, cfg);
        clouds.push((label, scan.grid, cloud));
    }
    let uni = uniform_samples(&cs.scene, 80_000, 0.0, cfg.max_range_m, cs.entry.seed);
    if let Ok((grid, cloud)) = grid_from_points(&uni.points, None, None, cfg) {
        clouds.push(("80k uniform", grid, cloud));
    }
    for (label, grid, cloud) in &clouds {
        let runs: Vec<StageTimes> = (0..5)
            .map(|_| segment_cloud_timed(cloud, grid, cfg).1)
            .collect();
        let med = |f: fn(&StageTimes) -> f64| {
            let mut v: Vec<f64> = runs.iter().map(f).collect();
            v.sort_by(f64::total_cmp);
            v[2]
        };
        println!(
            "stages {label} ({} points{}, step {:.2}°): prepare {:.1} ms, normals {:.1}, noise {:.1}, planes {:.1}, cylinders {:.1}",
            cloud.points.len(),
            if runs[0].unorganised { ", unorganised" } else { "" },
            runs[0].step_deg,
            med(|t| t.prepare_ms),
            med(|t| t.normals_ms),
            med(|t| t.noise_ms),
            med(|t| t.planes_ms),
            med(|t| t.cylinders_ms),
        );
    }
}
