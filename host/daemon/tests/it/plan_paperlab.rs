//! The planner alone (no daemon) on the simulator's paper-lab scene: its exact columns
//! flown along the plans' sweeps.

use apache_analysis::planning::{
    plan_raster, plan_risk, DepthGrid, GasImage, PlannerConfig, PtuLimits, Risk, Segment, Window,
};

/// Readings along the sweeps of a plan at the RMLD rate, from the simulator's exact columns.
fn fly(
    scene: &apache_hil_sim::scene::Scene,
    segs: &[Segment],
    rate_hz: f64,
) -> Vec<apache_analysis::planning::Reading> {
    let mut out = Vec::new();
    let mut t = 0.0;
    for s in segs {
        if let Segment::Sweep {
            from,
            to,
            velocity_deg_s,
            ..
        } = *s
        {
            let len = (to[0] - from[0]).hypot(to[1] - from[1]);
            let n = (len / (velocity_deg_s / rate_hz)).ceil().max(1.0) as usize;
            for k in 0..=n {
                let f = k as f64 / n as f64;
                let (pan, tilt) = (
                    from[0] + (to[0] - from[0]) * f,
                    from[1] + (to[1] - from[1]) * f,
                );
                let p = scene.probe(pan, tilt, 30.0);
                // No surface, no reading (the RMLD needs a return: the window shows nothing).
                if p.hit.is_none() {
                    t += 1.0 / rate_hz;
                    continue;
                }
                out.push(apache_analysis::planning::Reading::at(
                    t,
                    pan,
                    tilt,
                    p.column_ppm_m,
                ));
                t += 1.0 / rate_hz;
            }
        }
    }
    out
}

/// On the simulator's paper-lab scene: the risk plan is at least 50 % faster than the raster
/// and finds the sample cell the raster finds, at the same place.
#[test]
fn paper_lab_risk_beats_raster_and_finds_the_leak() {
    let scene = apache_hil_sim::scene::Scene::paper_lab();
    let w = Window {
        pan_deg: scene.inspection.pan_deg,
        tilt_deg: scene.inspection.tilt_deg,
    };
    let mut g = DepthGrid::for_window(&w, 1.0);
    for row in 0..g.rows {
        for col in 0..g.cols {
            let (p, t) = g.angles(col, row);
            g.set(col, row, scene.probe(p, t, 30.0).hit.map(|h| h.range_m));
        }
    }
    let cfg = PlannerConfig::default();
    let limits = PtuLimits::default();
    let rp = plan_risk(&g, &cfg, &limits).unwrap();
    let raster = plan_raster(&w, &cfg.level(Risk::High).unwrap(), &limits).unwrap();
    let red = 1.0 - rp.plan.estimated_time_s / raster.estimated_time_s;
    assert!(
        red >= 0.5,
        "risk {:.1} s vs raster {:.1} s",
        rp.plan.estimated_time_s,
        raster.estimated_time_s
    );
    eprintln!(
        "paper-lab: risk {:.1} s ({} lines) vs raster {:.1} s ({} lines): {:.1} % less",
        rp.plan.estimated_time_s,
        rp.plan.lines,
        raster.estimated_time_s,
        raster.lines,
        100.0 * red
    );
    let truth = scene.gas[0].center() - nalgebra::Vector3::from(scene.head.position);
    let found = |segs: &[Segment]| {
        let img = GasImage::build(&fly(&scene, segs, cfg.rmld_rate_hz), &w, &cfg, Some(&g));
        img.leaks().to_vec()
    };
    let (lr, lk) = (found(&raster.segments), found(&rp.plan.segments));
    assert!(!lr.is_empty(), "raster finds the cell");
    assert_eq!(lk.len(), lr.len(), "risk {lk:?} raster {lr:?}");
    // The cell is transparent, so the depth at the peak is the wall behind it; the source is
    // put on the nearest cylinder surface near the peak (the pipe the cell rests on) instead.
    for l in &lk {
        let p = l.position_m.expect("depth known");
        let err = (nalgebra::Vector3::from(p) - truth).norm();
        assert!(
            err < 0.15,
            "leak 3-D position {p:?} is {err:.3} m from {truth:?}"
        );
    }
    let (tp, tt) = (
        truth.y.atan2(truth.x).to_degrees(),
        truth.z.atan2(truth.x.hypot(truth.y)).to_degrees(),
    );
    for l in &lk {
        assert!(l.position_m.is_some(), "depth known");
        let err = (l.pan_deg - tp).hypot(l.tilt_deg - tt);
        assert!(err < 1.0, "leak at {l:?}, truth pan {tp} tilt {tt}");
    }
}
