//! The detection chain on simulated surveys of paper-lab: a weak but significant excess on a
//! coarse low-risk line triggers a refinement and the cell is found once; so does a plume
//! midway between two low-risk lines whose tail only grazes them; a plume in free air is found
//! once and reported ambiguous along its beam.

use apache_analysis::planning::{
    self, GasImage, PlannerConfig, PtuLimits, Refiner, Risk, Segment, Window,
};
use apache_hil_sim::rmld::{Rmld, RmldConfig};
use apache_hil_sim::scene::{GasVolume, HitKind, Scene};
use apache_hil_sim::survey::{depth_grid, fly};
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn gas_free_lab() -> Scene {
    let mut s = Scene::paper_lab();
    s.gas.clear();
    s
}

#[test]
fn a_weak_excess_beside_a_low_risk_line_is_refined_and_found_once() {
    let clean = gas_free_lab();
    let w = Window {
        pan_deg: [-25.0, 25.0],
        tilt_deg: [-25.0, 25.0],
    };
    let (cfg, limits) = (PlannerConfig::default(), PtuLimits::default());
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let grid = depth_grid(&clean, &w, 1.0, 0.002, &mut rng);
    let rp = planning::plan_risk(&grid, &cfg, &limits).unwrap();
    // A spot 1.5° beside the middle of a low-risk line on the bare wall.
    let head = clean.head.position;
    let spot = rp
        .plan
        .segments
        .iter()
        .filter_map(|s| match *s {
            Segment::Sweep {
                from,
                to,
                risk: Risk::Low,
                ..
            } => Some((from, to)),
            _ => None,
        })
        .find_map(|(from, to)| {
            let m = [(from[0] + to[0]) / 2.0, (from[1] + to[1]) / 2.0];
            let along = [(to[0] - from[0]).signum(), (to[1] - from[1]).signum()];
            let p = [m[0] + 1.5 * along[1].abs(), m[1] + 1.5 * along[0].abs()];
            let hit = clean.cast(head, clean.beam_dir(p[0], p[1]))?;
            let wall = hit.kind == HitKind::Plane && hit.object == 0;
            (wall && rp.risk_map.risk_at(p[0], p[1]) == Risk::Low).then_some((p, hit))
        })
        .expect("a low-risk line on the wall");
    let (p, hit) = spot;
    let dir = clean.beam_dir(p[0], p[1]);
    let center = hit.point - dir * 0.11;
    let mut scene = clean.clone();
    scene.gas.push(GasVolume::Sphere {
        center,
        radius: 0.1,
        ppm: 1000.0,
    });
    let rmld = Rmld::new(RmldConfig::default(), 0);
    // Scale the cell so the coarse plan's best noise-free reading is 6 σ above background:
    // ~13 ppm·m, far below the old fixed 50 ppm·m alarm.
    let probe = fly(
        &scene,
        &clean,
        &rmld,
        &rp.plan.segments,
        None,
        &limits,
        &mut rng,
    );
    assert!(
        probe.best_z > 0.5,
        "the coarse lines graze the cell: {}",
        probe.best_z
    );
    scene.gas[0] = GasVolume::Sphere {
        center,
        radius: 0.1,
        ppm: 1000.0 * 6.0 / probe.best_z,
    };
    let refiner = Refiner::new(&cfg, &rp, Some(&grid), &limits);
    let scan = fly(
        &scene,
        &clean,
        &rmld,
        &rp.plan.segments,
        Some(refiner),
        &limits,
        &mut rng,
    );
    assert!(scan.refinements >= 1, "no refinement flown");
    let img = GasImage::build(&scan.readings, &w, &cfg, Some(&grid));
    let near: Vec<_> = img
        .leaks()
        .iter()
        .filter(|l| (l.pan_deg - p[0]).hypot(l.tilt_deg - p[1]) < 1.5)
        .collect();
    assert_eq!(near.len(), 1, "{:?}", img.leaks());
    assert_eq!(img.leaks().len(), 1, "{:?}", img.leaks());
}

#[test]
fn a_plume_grazing_low_risk_lines_is_refined_and_found_once() {
    let clean = gas_free_lab();
    let w = Window {
        pan_deg: [-25.0, 25.0],
        tilt_deg: [-25.0, 25.0],
    };
    let (cfg, limits) = (PlannerConfig::default(), PtuLimits::default());
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let grid = depth_grid(&clean, &w, 1.0, 0.002, &mut rng);
    let rp = planning::plan_risk(&grid, &cfg, &limits).unwrap();
    let spacing = cfg.level(Risk::Low).unwrap().spacing_deg;
    // Midway between two low-risk lines on the bare wall: the farthest a source can be from
    // the coarse lines.
    let head = clean.head.position;
    let (p, hit) = rp
        .plan
        .segments
        .iter()
        .filter_map(|s| match *s {
            Segment::Sweep {
                from,
                to,
                risk: Risk::Low,
                ..
            } => Some((from, to)),
            _ => None,
        })
        .find_map(|(from, to)| {
            let m = [(from[0] + to[0]) / 2.0, (from[1] + to[1]) / 2.0];
            let along = [(to[0] - from[0]).signum(), (to[1] - from[1]).signum()];
            let off = spacing / 2.0;
            let p = [m[0] + off * along[1].abs(), m[1] + off * along[0].abs()];
            let hit = clean.cast(head, clean.beam_dir(p[0], p[1]))?;
            let wall = hit.kind == HitKind::Plane && hit.object == 0;
            let low = [-1.0, 0.0, 1.0].iter().all(|k| {
                let q = [
                    p[0] + k * off * along[1].abs(),
                    p[1] + k * off * along[0].abs(),
                ];
                rp.risk_map.risk_at(q[0], q[1]) == Risk::Low
            });
            (wall && low).then_some((p, hit))
        })
        .expect("a low-risk stretch of the wall between two lines");
    let dir = clean.beam_dir(p[0], p[1]);
    let center = hit.point - dir * 0.3;
    // A plume of σ 0.12 m (about 1° at this range): only its tail reaches the lines 2° away.
    let plume = |peak_ppm: f64| GasVolume::Gaussian {
        center,
        sigma: Vector3::new(0.12, 0.12, 0.12),
        peak_ppm,
    };
    let mut scene = clean.clone();
    scene.gas.push(plume(2000.0));
    let rmld = Rmld::new(RmldConfig::default(), 0);
    let probe = fly(
        &scene,
        &clean,
        &rmld,
        &rp.plan.segments,
        None,
        &limits,
        &mut rng,
    );
    assert!(
        probe.best_z > 0.5,
        "the tail reaches the lines: {}",
        probe.best_z
    );
    // Scale it so the coarse lines' best noise-free reading is 4.5 σ: a weak excess, yet the
    // fine raster sees the plume's core at tens of σ.
    scene.gas[0] = plume(2000.0 * 4.5 / probe.best_z);
    let refiner = Refiner::new(&cfg, &rp, Some(&grid), &limits);
    let scan = fly(
        &scene,
        &clean,
        &rmld,
        &rp.plan.segments,
        Some(refiner),
        &limits,
        &mut rng,
    );
    assert!(scan.refinements >= 1, "no refinement flown");
    assert!(
        scan.refined
            .iter()
            .any(|q| (q[0] - p[0]).hypot(q[1] - p[1]) <= spacing),
        "refined elsewhere: {:?}",
        scan.refined
    );
    let img = GasImage::build(&scan.readings, &w, &cfg, Some(&grid));
    assert_eq!(img.leaks().len(), 1, "{:?}", img.leaks());
    let l = img.leaks()[0];
    assert!(
        (l.pan_deg - p[0]).hypot(l.tilt_deg - p[1]) < 1.0,
        "{l:?} vs {p:?}"
    );
}

#[test]
fn a_plume_in_free_air_is_one_ambiguous_leak() {
    let clean = gas_free_lab();
    let w = Window {
        pan_deg: [-27.0, -13.0],
        tilt_deg: [7.0, 21.0],
    };
    let (cfg, limits) = (PlannerConfig::default(), PtuLimits::default());
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let grid = depth_grid(&clean, &w, 1.0, 0.002, &mut rng);
    let d = clean.beam_dir(-20.0, 14.0);
    let hit = clean.cast(clean.head.position, d).unwrap();
    assert_eq!((hit.kind, hit.object), (HitKind::Plane, 0), "the bare wall");
    let mut scene = clean.clone();
    scene.gas.push(GasVolume::Gaussian {
        center: clean.head.position + d * 2.5,
        sigma: Vector3::new(0.1, 0.1, 0.1),
        peak_ppm: 4000.0,
    });
    let hi = cfg.level(Risk::High).unwrap();
    let raster = planning::plan_raster(&w, &hi, &limits).unwrap();
    let rmld = Rmld::new(RmldConfig::default(), 0);
    let scan = fly(
        &scene,
        &clean,
        &rmld,
        &raster.segments,
        None,
        &limits,
        &mut rng,
    );
    let img = GasImage::build(&scan.readings, &w, &cfg, Some(&grid));
    assert_eq!(img.leaks().len(), 1, "{:?}", img.leaks());
    let l = img.leaks()[0];
    assert!((l.pan_deg + 20.0).hypot(l.tilt_deg - 14.0) < 1.0, "{l:?}");
    assert!(l.ambiguous && l.position_m.is_none(), "{l:?}");
    let [near, far] = l.range_m.unwrap();
    assert!(near <= 2.5 && 2.5 <= far, "{l:?}");
    // Gas-free, the same raster reports nothing.
    let quiet = fly(
        &clean,
        &clean,
        &rmld,
        &raster.segments,
        None,
        &limits,
        &mut rng,
    );
    let img = GasImage::build(&quiet.readings, &w, &cfg, Some(&grid));
    assert!(img.leaks().is_empty(), "{:?}", img.leaks());
}
