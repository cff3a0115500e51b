//! Planner on synthetic depth scans with known geometry (a small analytic ray caster here, so
//! these tests do not depend on the simulator's scene code).

use crate::planning::{
    cloud_from_grid, direction, plan_raster, plan_risk, DepthGrid, PlannerConfig, PtuLimits, Risk,
    Segment, Window,
};
use proptest::prelude::*;

use crate::planning::synthetic::{dot, paper_lab, scale, scan as scan_seeded, sub, unit, Shape, V};

fn scan(shapes: &[Shape], w: &Window, step: f64, noise_m: f64) -> DepthGrid {
    scan_seeded(shapes, w, step, noise_m, 7)
}

fn lab_window() -> Window {
    Window {
        pan_deg: [-25.0, 25.0],
        tilt_deg: [-25.0, 25.0],
    }
}

fn angle_deg(a: V, b: V) -> f64 {
    dot(unit(a), unit(b))
        .abs()
        .clamp(0.0, 1.0)
        .acos()
        .to_degrees()
}

#[test]
fn planes_found_with_accurate_normals() {
    let g = scan(&paper_lab(), &lab_window(), 1.0, 0.003);
    let cfg = PlannerConfig::default();
    let rp = plan_risk(&g, &cfg, &PtuLimits::default()).unwrap();
    let planes = &rp.segmentation.planes;
    for (truth, d) in [([-1.0, 0.0, 0.0], 4.5), ([0.0, 0.0, 1.0], 1.0)] {
        let best = planes
            .iter()
            .min_by(|a, b| angle_deg(a.normal, truth).total_cmp(&angle_deg(b.normal, truth)))
            .expect("a plane");
        assert!(angle_deg(best.normal, truth) < 1.0, "{best:?}");
        assert!((best.d.abs() - d).abs() < 0.05, "{best:?}");
    }
}

#[test]
fn pipe_and_tank_found_at_fine_resolution() {
    let w = Window {
        pan_deg: [-30.0, 30.0],
        tilt_deg: [-20.0, 5.0],
    };
    let g = scan(&paper_lab(), &w, 0.25, 0.001);
    let cfg = PlannerConfig::default();
    let rp = plan_risk(&g, &cfg, &PtuLimits::default()).unwrap();
    let cyl = &rp.segmentation.cylinders;
    for (axis, r) in [([0.0, 1.0, 0.0], 0.06), ([0.0, 0.0, 1.0], 0.35)] {
        let found = cyl
            .iter()
            .any(|c| (c.radius - r).abs() < 0.1 * r && angle_deg(c.axis, axis) < 2.0);
        assert!(found, "radius {r}: {cyl:#?}");
    }
}

#[test]
fn occluded_tank_and_pipe_are_one_cylinder_each() {
    // A 0.1 m pipe (six cells across at 0.5 deg) in front of a 0.5 m tank cuts the tank in
    // two; normals on the pipe are smoothed over much of its arc. Once, this gave a second
    // "pipe" of twice the radius, the tank as two cylinders and slivers of the pipe's rims.
    let shapes = vec![
        Shape::Rect(
            [7.0, 0.0, 0.5],
            [-1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0],
            [12.0, 4.0],
        ),
        Shape::Rect(
            [4.0, 0.0, -1.0],
            [0.0, 0.0, 1.0],
            [1.0, 0.0, 0.0],
            [6.0, 12.0],
        ),
        Shape::Cyl([5.0, -1.5, -1.0], [5.0, -1.5, 1.5], 0.5),
        Shape::Cyl([4.0, -2.5, 0.2], [4.0, 2.5, 0.2], 0.1),
    ];
    let w = Window {
        pan_deg: [-40.0, 40.0],
        tilt_deg: [-30.0, 20.0],
    };
    let g = scan(&shapes, &w, 0.5, 0.005);
    let rp = plan_risk(&g, &PlannerConfig::default(), &PtuLimits::default()).unwrap();
    let cyl = &rp.segmentation.cylinders;
    assert_eq!(cyl.len(), 2, "{cyl:#?}");
    for (axis, r) in [([0.0, 0.0, 1.0], 0.5), ([0.0, 1.0, 0.0], 0.1)] {
        let found = cyl
            .iter()
            .filter(|c| (c.radius - r).abs() < 0.05 * r && angle_deg(c.axis, axis) < 2.0)
            .count();
        assert_eq!(found, 1, "radius {r}: {cyl:#?}");
    }
}

#[test]
fn thin_pipe_at_coarse_resolution_is_high_risk() {
    let g = scan(&paper_lab(), &lab_window(), 1.0, 0.002);
    let rp = plan_risk(&g, &PlannerConfig::default(), &PtuLimits::default()).unwrap();
    // The pipe's centre line at pan 0: direction to (3.5, 0, -0.3).
    let tilt = (-0.3f64).atan2(3.5).to_degrees();
    assert_eq!(rp.risk_map.risk_at(0.0, tilt), Risk::High);
    assert_eq!(rp.risk_map.risk_at(0.0, 10.0), Risk::Low, "wall");
}

#[test]
fn risk_plan_is_at_least_half_faster_than_raster() {
    let g = scan(&paper_lab(), &lab_window(), 1.0, 0.003);
    let cfg = PlannerConfig::default();
    let limits = PtuLimits::default();
    let rp = plan_risk(&g, &cfg, &limits).unwrap();
    let raster = plan_raster(&g.window(), &cfg.level(Risk::High).unwrap(), &limits).unwrap();
    let red = 1.0 - rp.plan.estimated_time_s / raster.estimated_time_s;
    assert!(
        red >= 0.5,
        "risk {} s vs raster {} s",
        rp.plan.estimated_time_s,
        raster.estimated_time_s
    );
    assert!(cloud_from_grid(&g, &cfg).points.len() > 1000);
}

fn check_plan_invariants(g: &DepthGrid, cfg: &PlannerConfig, limits: &PtuLimits) {
    let w = g.window();
    // A window wholly outside the soft limits is a typed error, not a plan.
    if w.clipped_to(limits).is_err() {
        assert_eq!(
            plan_risk(g, cfg, limits).err(),
            Some(crate::planning::PlanError::OutsideLimits)
        );
        return;
    }
    let rp = plan_risk(g, cfg, limits).unwrap();
    let eps = 1e-6;
    for s in &rp.plan.segments {
        match *s {
            Segment::Sweep {
                from,
                to,
                velocity_deg_s,
                ..
            } => {
                // Inside the window, or moved inwards by at most a ramp where the ramp had no
                // room beyond a soft limit (the ramp then sweeps the window's edge).
                let r = crate::planning::path::ramp_deg(velocity_deg_s, limits) + eps;
                assert!(
                    w.contains(from, r) && w.contains(to, r),
                    "{s:?} outside {w:?}"
                );
            }
            Segment::Slew { to } => {
                assert!(to[0] >= limits.pan_deg[0] - eps && to[0] <= limits.pan_deg[1] + eps);
                assert!(to[1] >= limits.tilt_deg[0] - eps && to[1] <= limits.tilt_deg[1] + eps);
            }
        }
    }
    // Coverage: every cell of a scanned region within half a spacing of one of its sweeps'
    // flown paths (ramps included: a ramp moved inside a line still sweeps its end).
    let m = &rp.risk_map;
    for reg in &m.regions {
        let Some(lp) = cfg.level(reg.risk) else {
            continue;
        };
        let sweeps: Vec<([f64; 2], [f64; 2])> = rp
            .plan
            .segments
            .iter()
            .filter_map(|s| match *s {
                Segment::Sweep {
                    from,
                    to,
                    risk,
                    velocity_deg_s,
                    ..
                } if risk == reg.risk => Some(crate::planning::path::ramp_points(
                    from,
                    to,
                    velocity_deg_s,
                    limits,
                )),
                _ => None,
            })
            .collect();
        for &c in &reg.cells {
            let p = m.angles(c);
            let lim = Window {
                pan_deg: limits.pan_deg,
                tilt_deg: limits.tilt_deg,
            };
            if !lim.contains(p, 0.0) {
                continue; // beyond the soft limits: cannot be scanned
            }
            let d = sweeps
                .iter()
                .map(|&(a, b)| seg_dist(p, a, b))
                .fold(f64::INFINITY, f64::min);
            assert!(
                d <= lp.spacing_deg / 2.0 + 1e-6,
                "cell {p:?} ({:?}) {d}° from its lines",
                reg.risk
            );
        }
    }
}

fn seg_dist(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let l2 = dx * dx + dy * dy;
    let t = if l2 < 1e-18 {
        0.0
    } else {
        (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / l2).clamp(0.0, 1.0)
    };
    (p[0] - a[0] - t * dx).hypot(p[1] - a[1] - t * dy)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    #[test]
    fn plans_stay_inside_and_cover(
        pan0 in -175.0f64..150.0, width in 2.0f64..40.0,
        tilt0 in -65.0f64..50.0, height in 2.0f64..30.0,
        step in prop::sample::select(vec![0.5f64, 1.0, 2.0]),
        wall in 1.0f64..40.0, pipe_y in -2.0f64..2.0,
    ) {
        let w = Window { pan_deg: [pan0, pan0 + width], tilt_deg: [tilt0, tilt0 + height] };
        // A wall at distance `wall` in the window's central direction and a pipe in front.
        let mid = direction(pan0 + width / 2.0, tilt0 + height / 2.0);
        let n = scale(mid, -1.0);
        let up = if n[2].abs() > 0.9 { [1.0, 0.0, 0.0] } else { [0.0, 0.0, 1.0] };
        let shapes = vec![
            Shape::Rect(scale(mid, wall), n, unit(sub(up, scale(n, dot(up, n)))), [wall * 0.6, wall * 0.4]),
            Shape::Cyl(
                [mid[0] * 3.0 + pipe_y, mid[1] * 3.0 - 1.0, mid[2] * 3.0],
                [mid[0] * 3.0 + pipe_y, mid[1] * 3.0 + 1.0, mid[2] * 3.0],
                0.08,
            ),
        ];
        let g = scan(&shapes, &w, step, 0.002);
        check_plan_invariants(&g, &PlannerConfig::default(), &PtuLimits::default());
    }
}

/// Irregular, dense cloud (random surface samples, as a recorded or resampled cloud is), not
/// from a grid: segmentation must work on the raw points.
#[test]
fn irregular_cloud_planes_and_pipe() {
    use crate::planning::{grid_from_points, segment_cloud};
    use rand::{RngExt, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let mut pts = Vec::new();
    let noise = 0.003;
    let jitter = |rng: &mut rand_chacha::ChaCha8Rng| rng.random_range(-noise..noise);
    // Wall x = 4.5 (y -3..3, z -1..1.5) and floor z = -1 (x 1..4.5, y -2..2).
    for _ in 0..30_000 {
        let (y, z) = (rng.random_range(-3.0..3.0), rng.random_range(-1.0..1.5));
        let j = jitter(&mut rng);
        pts.push([4.5 + j, y, z]);
    }
    for _ in 0..20_000 {
        let (x, y) = (rng.random_range(1.0..4.5), rng.random_range(-2.0..2.0));
        let j = jitter(&mut rng);
        pts.push([x, y, -1.0 + j]);
    }
    // Pipe along y at (3.5, ·, -0.3), r = 5 cm: the half facing the sensor.
    let r = 0.05;
    while pts.len() < 56_000 {
        let (y, a) = (
            rng.random_range(-1.5..1.5),
            rng.random_range(0.0..std::f64::consts::TAU),
        );
        let n = [a.cos(), 0.0, a.sin()];
        let p = [3.5 + r * n[0], y, -0.3 + r * n[2]];
        if dot(n, p) < 0.0 {
            let j = jitter(&mut rng) / 3.0;
            pts.push([p[0] + n[0] * j, p[1], p[2] + n[2] * j]);
        }
    }
    let cfg = PlannerConfig::default();
    let (g, cloud) = grid_from_points(&pts, None, None, &cfg).unwrap();
    let seg = segment_cloud(&cloud, &g, &cfg);
    for truth in [[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]] {
        assert!(
            seg.planes.iter().any(|p| angle_deg(p.normal, truth) < 1.0),
            "plane {truth:?} in {:#?}",
            seg.planes
        );
    }
    assert!(
        seg.cylinders
            .iter()
            .any(|c| (c.radius - r).abs() < 0.1 * r && angle_deg(c.axis, [0.0, 1.0, 0.0]) < 2.0),
        "pipe in {:#?} (grid step {})",
        seg.cylinders,
        g.step_deg
    );
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    /// The raster baseline stays inside the window (ramps inside the soft limits), flies every
    /// line at the level's velocity, and its flown path (ramps included: a ramp that has no
    /// room beyond a soft limit runs over the line's end) covers every point of the window
    /// within half a spacing.
    #[test]
    fn raster_inside_and_covering(
        pan0 in -180.0f64..170.0, width in 0.0f64..60.0,
        tilt0 in -70.0f64..60.0, height in 0.0f64..40.0,
        spacing in 0.2f64..5.0, v in 1.0f64..60.0,
    ) {
        let limits = PtuLimits::default();
        let w = Window { pan_deg: [pan0, pan0 + width], tilt_deg: [tilt0, tilt0 + height] };
        let lp = crate::planning::LevelParams { spacing_deg: spacing, velocity_deg_s: v };
        let Ok(p) = plan_raster(&w, &lp, &limits) else {
            // Only a window entirely outside the soft limits may be refused.
            prop_assert!(w.clipped_to(&limits).is_err());
            return Ok(());
        };
        let b = w.clipped_to(&limits).unwrap();
        let mut sweeps = Vec::new();
        for s in &p.segments {
            match *s {
                Segment::Sweep { from, to, velocity_deg_s, .. } => {
                    let r = crate::planning::path::ramp_deg(velocity_deg_s, &limits) + 1e-9;
                    prop_assert!(b.contains(from, r) && b.contains(to, r));
                    let (pre, post) = crate::planning::path::ramp_points(from, to, velocity_deg_s, &limits);
                    let lim = Window { pan_deg: limits.pan_deg, tilt_deg: limits.tilt_deg };
                    prop_assert!(lim.contains(pre, 1e-6) && lim.contains(post, 1e-6), "{pre:?} {post:?}");
                    prop_assert!((velocity_deg_s - v).abs() < 1e-12, "velocity {velocity_deg_s} for {v}");
                    sweeps.push((pre, post));
                }
                Segment::Slew { to } => {
                    prop_assert!(to[0].abs() <= 170.0 + 1e-6 && to[1].abs() <= 60.0 + 1e-6);
                }
            }
        }
        for i in 0..=10 {
            for j in 0..=10 {
                let q = [
                    b.pan_deg[0] + (b.pan_deg[1] - b.pan_deg[0]) * i as f64 / 10.0,
                    b.tilt_deg[0] + (b.tilt_deg[1] - b.tilt_deg[0]) * j as f64 / 10.0,
                ];
                let d = sweeps.iter().map(|&(a, c)| seg_dist(q, a, c)).fold(f64::INFINITY, f64::min);
                prop_assert!(d <= spacing / 2.0 + 1e-6, "{q:?} {d}");
            }
        }
    }
}

#[test]
fn pictures_are_written() {
    use crate::planning::{render, GasImage, Reading};
    let g = scan(&paper_lab(), &lab_window(), 1.0, 0.002);
    let cfg = PlannerConfig::default();
    let rp = plan_risk(&g, &cfg, &PtuLimits::default()).unwrap();
    // Gas-free readings are ambient × range, as the detector expects (no return, no reading).
    let readings: Vec<Reading> = (0..2000)
        .filter_map(|k| {
            let (pan, tilt) = (-25.0 + (k % 50) as f64, -25.0 + (k / 50) as f64 * 1.25);
            let hot = (pan - 2.0f64).hypot(tilt + 5.0) < 2.0;
            let range = crate::planning::gas::range_at(&g, pan, tilt)?;
            Some(Reading::at(
                k as f64 * 0.1,
                pan,
                tilt,
                1.9 * range + if hot { 900.0 } else { 0.0 },
            ))
        })
        .collect();
    let img = GasImage::build(&readings, &lab_window(), &cfg, Some(&g));
    assert_eq!(img.leaks().len(), 1);
    assert!(img.leaks()[0].position_m.is_some());
    let dir = std::env::temp_dir().join(format!("apache-plan-pics-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let ctx = render::PictureContext::default();
    render::write_risk_map_png(&dir.join("r.png"), &rp, &ctx).unwrap();
    render::write_gas_image_png(&dir.join("g.png"), &img, &ctx).unwrap();
    render::write_labelled_ply(&dir.join("l.ply"), &rp).unwrap();
    // Scan lines are black, slews dashed blue: the middle of the first sweep is black.
    let (pic, geo) = render::draw_risk_map(&rp, &ctx, 1000).unwrap();
    assert_eq!(pic.width(), 1000);
    let sweep = rp
        .plan
        .segments
        .iter()
        .find_map(|s| match *s {
            crate::planning::Segment::Sweep { from, to, .. } => Some((from, to)),
            _ => None,
        })
        .unwrap();
    let mid = [
        (sweep.0[0] + sweep.1[0]) / 2.0,
        (sweep.0[1] + sweep.1[1]) / 2.0,
    ];
    let (x, y) = geo.pixel_of(mid[0], mid[1]).unwrap();
    assert_eq!(pic.get_pixel(x, y), &image::Rgb([0, 0, 0]));
    if let Ok(p) = std::env::var("APACHE_PICTURE_OUT") {
        pic.save(p).unwrap();
    }
    for f in ["r.png", "g.png", "l.ply"] {
        assert!(std::fs::metadata(dir.join(f)).unwrap().len() > 100);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_inputs_are_errors() {
    let cfg = PlannerConfig::default();
    let l = PtuLimits::default();
    let mut g = DepthGrid::for_window(&lab_window(), 1.0);
    g.ranges_m.pop();
    assert!(matches!(
        plan_risk(&g, &cfg, &l),
        Err(crate::planning::PlanError::GridShape { .. })
    ));
    let mut g = DepthGrid::for_window(&lab_window(), 1.0);
    g.step_deg = f64::NAN;
    assert!(plan_risk(&g, &cfg, &l).is_err());
    let g = DepthGrid::for_window(&lab_window(), 1.0);
    let bad = PlannerConfig {
        rmld_rate_hz: 0.0,
        ..cfg.clone()
    };
    assert!(plan_risk(&g, &bad, &l).is_err());
    let far = DepthGrid::for_window(
        &Window {
            pan_deg: [175.0, 179.0],
            tilt_deg: [0.0, 1.0],
        },
        1.0,
    );
    assert!(
        plan_risk(&far, &cfg, &l).is_err(),
        "window outside the soft limits"
    );
    // All no-return: an empty plan, not an error.
    let rp = plan_risk(&g, &cfg, &l).unwrap();
    assert_eq!(rp.plan.lines, 0);
    assert_eq!(rp.risk_map.unknown, g.cols * g.rows);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 32, ..ProptestConfig::default() })]

    /// Garbage ranges (NaN, infinite, negative, huge) never panic the planner.
    #[test]
    fn garbage_ranges_never_panic(vals in prop::collection::vec(
        prop_oneof![Just(None), Just(Some(f64::NAN)), Just(Some(f64::INFINITY)), Just(Some(-1.0)),
                    (0.0f64..50.0).prop_map(Some)], 400)) {
        let mut g = DepthGrid::for_window(&Window { pan_deg: [0.0, 19.0], tilt_deg: [0.0, 19.0] }, 1.0);
        g.ranges_m = vals;
        let rp = plan_risk(&g, &PlannerConfig::default(), &PtuLimits::default()).unwrap();
        prop_assert!(rp.plan.estimated_time_s.is_finite());
    }
}
