//! The segmentation's labels against the truth on scenes a new user would try: a box, an
//! I-beam and a wall corner next to one pipe (edges are not pipes), a 5 cm pipe resolved well
//! enough for its radius, and an unorganised cloud sampled like Open3D's
//! `sample_points_uniformly`.

use apache_analysis::planning::{PlannerConfig, PtuLimits};
use apache_hil_sim::corpus::clouds::{lrf_scan, uniform_samples, LrfScan};
use apache_hil_sim::corpus::score::{samples_across, score_lrf, score_points};
use apache_hil_sim::corpus::{self, CorpusEntry, CorpusScene, Role, Truth};
use apache_hil_sim::scene::{BoxObj, Cylinder, Head, Inspection, Plane, Scene};
use nalgebra::Vector3;

fn v3(x: f64, y: f64, z: f64) -> Vector3<f64> {
    Vector3::new(x, y, z)
}

fn plane(center: Vector3<f64>, normal: Vector3<f64>, size: [f64; 2]) -> Plane {
    let up = if normal.z.abs() > 0.9 {
        v3(1.0, 0.0, 0.0)
    } else {
        v3(0.0, 0.0, 1.0)
    };
    Plane {
        center,
        normal,
        up,
        right: up.cross(&normal),
        size,
        holes: Vec::new(),
    }
}

/// Floor 1.5 m below the head, a back wall at 6 m and a side wall meeting it (a corner),
/// plus the given cylinders and boxes.
fn room(cylinders: Vec<(Cylinder, Role)>, boxes: Vec<(BoxObj, Role)>) -> CorpusScene {
    let planes = vec![
        plane(v3(3.25, 0.0, -1.5), v3(0.0, 0.0, 1.0), [12.0, 5.5]),
        plane(v3(6.0, 0.0, 0.5), v3(-1.0, 0.0, 0.0), [12.0, 4.0]),
        plane(v3(3.5, 3.0, 0.5), v3(0.0, -1.0, 0.0), [5.0, 4.0]),
    ];
    CorpusScene {
        entry: CorpusEntry {
            name: "test-room".into(),
            seed: 1,
        },
        truth: Truth {
            planes: vec![Role::Floor, Role::Wall, Role::Wall],
            cylinders: cylinders.iter().map(|c| c.1).collect(),
            boxes: boxes.iter().map(|b| b.1).collect(),
        },
        scene: Scene {
            name: "test-room".into(),
            description: None,
            head: Head {
                position: Vector3::zeros(),
                yaw_deg: 0.0,
            },
            inspection: Inspection {
                pan_deg: [-35.0, 35.0],
                tilt_deg: [-30.0, 25.0],
                ambient_ppm: 1.9,
            },
            planes,
            cylinders: cylinders.into_iter().map(|c| c.0).collect(),
            boxes: boxes.into_iter().map(|b| b.0).collect(),
            gas: Vec::new(),
            depth_camera: None,
        },
    }
}

fn cfg() -> PlannerConfig {
    PlannerConfig {
        threads: 1,
        ..PlannerConfig::default()
    }
}

#[test]
fn box_beam_and_wall_corner_are_not_pipes() {
    let pipe = Cylinder {
        start: v3(4.0, -2.0, 0.3),
        end: v3(4.0, 1.0, 0.3),
        radius: 0.08,
    };
    let b = |c: Vector3<f64>, s: Vector3<f64>, yaw: f64| BoxObj {
        center: c,
        size: s,
        yaw_deg: yaw,
    };
    // A cabinet yawed 30° and an I-beam column (web and two flanges) yawed 20°.
    let (s, c) = 20f64.to_radians().sin_cos();
    let off = |d: f64| v3(-s * d, c * d, 0.0);
    let beam_c = v3(3.5, 1.8, -0.5);
    let boxes = vec![
        (b(v3(4.5, -1.5, -0.9), v3(0.8, 0.6, 1.2), 30.0), Role::Box),
        (b(beam_c, v3(0.012, 0.2, 2.0), 20.0), Role::Beam),
        (
            b(beam_c + off(0.11), v3(0.15, 0.018, 2.0), 20.0),
            Role::Beam,
        ),
        (
            b(beam_c + off(-0.11), v3(0.15, 0.018, 2.0), 20.0),
            Role::Beam,
        ),
    ];
    let cs = room(vec![(pipe, Role::Pipe)], boxes);
    let scan = lrf_scan(
        &cs.scene,
        &LrfScan {
            step_deg: 0.25,
            ..LrfScan::default()
        },
    );
    let (_, s) = score_lrf(&cs, &scan, &cfg(), &PtuLimits::default()).unwrap();
    assert!(s.boxy_points > 1000, "{s:?}");
    assert!(
        s.boxy_cylinder() <= 0.03,
        "{:.3}: {:?}",
        s.boxy_cylinder(),
        s.notes
    );
    assert_eq!(s.found_correct, s.found, "wrong cylinders: {:?}", s.notes);
    assert_eq!(
        (s.cylinders_found, s.cylinders_resolved),
        (1, 1),
        "{:?}",
        s.notes
    );
    assert_eq!(s.planes_found, s.planes_seen, "{:?}", s.notes);
}

#[test]
fn five_centimetre_pipe_radius_within_ten_percent() {
    let pipe = Cylinder {
        start: v3(3.0, -1.5, -0.2),
        end: v3(3.0, 1.5, -0.2),
        radius: 0.05,
    };
    let cs = room(vec![(pipe.clone(), Role::Pipe)], Vec::new());
    let step = 0.25;
    assert!(samples_across(&pipe, step) >= 6.0);
    let scan = lrf_scan(
        &cs.scene,
        &LrfScan {
            step_deg: step,
            ..LrfScan::default()
        },
    );
    let (_, s) = score_lrf(&cs, &scan, &cfg(), &PtuLimits::default()).unwrap();
    assert_eq!(s.cylinders_found, 1, "{:?}", s.notes);
    assert_eq!(s.radius_errors.len(), 1, "{s:?}");
    assert!(s.radius_errors[0].abs() <= 0.1, "{:?}", s.radius_errors);
}

/// Segmented on a grid at the samples' own spacing with k-NN normals (the planning grid of
/// such a cloud is 2°, at which boxes and beams would pass for thin pipes).
#[test]
fn unorganised_80k_samples_segment_sensibly() {
    let cs = corpus::build(&corpus::entries()[0]);
    let pts = uniform_samples(&cs.scene, 80_000, 0.0, 30.0, 7);
    let (rp, s) = score_points(&cs, &pts, &cfg(), &PtuLimits::default()).unwrap();
    assert!(s.points > 70_000, "{}", s.points);
    assert!(
        s.planes_seen >= 2 && s.planes_found == s.planes_seen,
        "{:?}",
        s.notes
    );
    // Measured 0.167 on this scene with the merged cylinder and k-NN normal layers (a large
    // cylinder fitted over an I-beam's web and flanges, thin fits along a beam's flange
    // edges); 0.83 before the cloud got its own grid. The target (0.03) is not met: this
    // bound only holds the gain.
    assert!(
        s.boxy_cylinder() <= 0.2,
        "{:.3}: {:?}",
        s.boxy_cylinder(),
        s.notes
    );
    assert!(s.cylinder_high() >= 0.9, "{:.3}", s.cylinder_high());
    assert!(rp.plan.estimated_time_s.is_finite() && rp.plan.lines > 0);
}

#[test]
fn flange_on_a_pipe_is_found() {
    // A 6 cm pipe at 4 m with a flange of 15 cm radius, 8 cm long: at 0.2° the flange is
    // about 20 samples across but only about 6 along its axis.
    let pipe = Cylinder {
        start: v3(4.0, -1.8, 0.2),
        end: v3(4.0, 1.2, 0.2),
        radius: 0.06,
    };
    let flange = Cylinder {
        start: v3(4.0, -0.34, 0.2),
        end: v3(4.0, -0.26, 0.2),
        radius: 0.15,
    };
    let cs = room(vec![(pipe, Role::Pipe), (flange, Role::Flange)], Vec::new());
    let scan = lrf_scan(
        &cs.scene,
        &LrfScan {
            step_deg: 0.2,
            ..LrfScan::default()
        },
    );
    let (_, s) = score_lrf(&cs, &scan, &cfg(), &PtuLimits::default()).unwrap();
    assert_eq!(
        (s.cylinders_found, s.cylinders_resolved),
        (2, 2),
        "{:?}",
        s.notes
    );
    assert_eq!(s.found_correct, s.found, "wrong cylinders: {:?}", s.notes);
}

#[test]
fn pipe_four_samples_across_is_found() {
    // A 2.5 cm pipe at 3.5 m in front of the wall: 4.1 samples across at 0.2°.
    let pipe = Cylinder {
        start: v3(3.5, -1.5, 0.4),
        end: v3(3.5, 1.5, 0.4),
        radius: 0.025,
    };
    let step = 0.2;
    let across = samples_across(&pipe, step);
    assert!((4.0..4.5).contains(&across), "{across}");
    let cs = room(vec![(pipe, Role::Pipe)], Vec::new());
    let scan = lrf_scan(
        &cs.scene,
        &LrfScan {
            step_deg: step,
            ..LrfScan::default()
        },
    );
    let (_, s) = score_lrf(&cs, &scan, &cfg(), &PtuLimits::default()).unwrap();
    assert_eq!(
        (s.cylinders_found, s.cylinders_resolved),
        (1, 1),
        "{:?}",
        s.notes
    );
    assert_eq!(s.found_correct, s.found, "wrong cylinders: {:?}", s.notes);
}

#[test]
fn box_edge_bands_at_a_coarse_step_are_not_pipes() {
    // At 0.6° a cabinet's and a beam's edges are bands too few samples wide for normals:
    // the thin-pipe fallback must not take them (a face continues beside the band).
    let b = |c: Vector3<f64>, s: Vector3<f64>, yaw: f64| BoxObj {
        center: c,
        size: s,
        yaw_deg: yaw,
    };
    let boxes = vec![
        (b(v3(4.5, -1.2, -0.9), v3(0.8, 0.6, 1.2), 35.0), Role::Box),
        (b(v3(4.0, 1.0, -0.4), v3(0.3, 0.3, 2.2), 45.0), Role::Box),
        (b(v3(3.8, 0.0, 1.2), v3(0.15, 2.5, 0.15), 0.0), Role::Beam),
    ];
    let cs = room(Vec::new(), boxes);
    let scan = lrf_scan(
        &cs.scene,
        &LrfScan {
            step_deg: 0.6,
            ..LrfScan::default()
        },
    );
    let (_, s) = score_lrf(&cs, &scan, &cfg(), &PtuLimits::default()).unwrap();
    assert!(s.boxy_points > 300, "{s:?}");
    assert_eq!(s.found, 0, "wrong cylinders: {:?}", s.notes);
    assert!(s.boxy_cylinder() <= 0.03, "{:.3}", s.boxy_cylinder());
}
