//! The thermal "leak suspected" chain end to end: segmentation labels against hil-sim's
//! ground-truth label images, cold spots found on segmented pipes (and none on a clean
//! scene), `apache-head project --candidates`, and `apache-head demo`'s thermal stage with
//! its confirming gas scans on a scene whose pipe leaks.

use std::path::{Path, PathBuf};
use std::process::Command;

use apache_analysis::fusion::calib::{load_camera, load_extrinsics};
use apache_analysis::fusion::images::{load_depth_png, load_thermal};
use apache_analysis::fusion::labels::{agreement, labels_from_depth, SegmentLabelOptions};
use apache_analysis::fusion::leak::{detect_leaks, LeakInput, LeakOptions, LABEL_PIPE};
use apache_analysis::fusion::mapping::{DepthToThermal, MappingOptions};
use apache_analysis::fusion::LeakCandidate;
use apache_hil_sim::render::{render_scene, RenderConfig, RenderOutput};
use apache_hil_sim::scene::{GasVolume, Scene};
use serde_json::Value;

/// A leak on the front of paper-lab's lower pipe (x 4.1, z 0.7, r 5 cm), 20 cm right of the
/// centre line: the only pipe leak of this test scene. paper-lab's own gas is a sealed
/// sample cell, which cools nothing.
const LEAK: &str = r#"
[[gas]]
kind = "gaussian"
center = [4.03, -0.2, 0.72]
sigma = [0.15, 0.15, 0.10]
peak_ppm = 3000.0
"#;
const LEAK_CENTER: [f64; 3] = [4.03, -0.2, 0.72];

fn scene_path(name: &str) -> PathBuf {
    apache_tests::sim_scene(&format!("{name}.toml"))
}

fn scratch(name: &str) -> PathBuf {
    crate::scratch(&format!("thermal-confirm-{name}"))
}

/// paper-lab with [`LEAK`] added, as a scene file in `dir`.
fn leaky_lab(dir: &Path) -> (PathBuf, Scene) {
    let text = std::fs::read_to_string(scene_path("paper-lab")).unwrap();
    let text = text.replacen("name = \"paper-lab\"", "name = \"paper-lab-leak\"", 1) + LEAK;
    let path = dir.join("paper-lab-leak.toml");
    std::fs::write(&path, &text).unwrap();
    (path.clone(), Scene::load(&path).unwrap())
}

/// Renders the scene's default view, maps it and labels it by segmentation; returns the
/// candidates and the pipe agreement with the ground-truth label image.
fn chain(scene: &Scene, dir: &Path) -> (RenderOutput, Vec<LeakCandidate>, (f64, f64)) {
    let out = render_scene(scene, dir, &RenderConfig::default()).unwrap();
    let v = &out.views[0];
    let dc = load_camera(&out.depth_camera).unwrap();
    let tc = load_camera(&out.thermal_camera).unwrap();
    let t = load_extrinsics(&out.extrinsics).unwrap();
    let depth = load_depth_png(&v.depth).unwrap();
    let thermal = load_thermal(&v.thermal).unwrap();
    let gt = image::open(&v.labels).unwrap().into_luma8().into_raw();
    let (labels, summary) = labels_from_depth(
        &depth,
        &dc,
        &v.t_head_depth,
        &SegmentLabelOptions::default(),
    )
    .unwrap();
    let a = agreement(&labels, &gt, |i| depth.data[i] > 0, LABEL_PIPE).unwrap();
    eprintln!("{}: {summary:?} {a:?}", scene.name);
    let m = DepthToThermal::new(&dc, &tc, &t, MappingOptions::default())
        .unwrap()
        .map(&depth, &thermal)
        .unwrap();
    let opts = LeakOptions {
        camera_pose_head: v.t_head_depth,
        ..LeakOptions::default()
    };
    let c = detect_leaks(&LeakInput::from_mapping(&m, &labels), &opts).unwrap();
    (out, c, (a.recall, a.precision))
}

#[test]
fn segmentation_labels_pipes_like_the_ground_truth() {
    // Measured (default options: stride 2, grid step twice the sample pitch): paper-lab
    // 1.000 / 0.966, plant-corner 0.978 / 0.998, clean-room 1.000 / 0.999 (recall /
    // precision of pipe pixels). paper-lab's precision loss is the instrument box's front
    // face, fitted as a wide cylinder.
    for (name, min_recall, min_precision) in [
        ("paper-lab", 0.98, 0.94),
        ("plant-corner", 0.96, 0.97),
        ("clean-room", 0.98, 0.97),
    ] {
        let scene = Scene::load(scene_path(name)).unwrap();
        let dir = scratch(name);
        let (_, _, (recall, precision)) = chain(&scene, &dir);
        assert!(
            recall >= min_recall && precision >= min_precision,
            "{name}: pipe recall {recall:.3} (>= {min_recall}), precision {precision:.3} (>= {min_precision})"
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}

#[test]
fn cold_spot_on_a_segmented_pipe_and_none_on_clean_scenes() {
    let dir = scratch("leaky");
    let (_, scene) = leaky_lab(&dir);
    let (_, cands, _) = chain(&scene, &dir.join("render"));
    assert_eq!(cands.len(), 1, "{cands:?}");
    // Head frame: yaw 0, head at (0, 0, 1).
    let p = cands[0].position_head_m;
    let d = ((p[0] - LEAK_CENTER[0]).powi(2)
        + (p[1] - LEAK_CENTER[1]).powi(2)
        + (p[2] + 1.0 - LEAK_CENTER[2]).powi(2))
    .sqrt();
    assert!(d < 0.1, "candidate {d:.3} m from the leak: {cands:?}");
    assert!(cands[0].delta_k > 2.0, "{cands:?}");
    // No Gaussian leak: neither the sealed cell of paper-lab nor clean-room cools a pipe.
    for name in ["clean-room", "paper-lab"] {
        let scene = Scene::load(scene_path(name)).unwrap();
        assert!(
            !scene
                .gas
                .iter()
                .any(|g| matches!(g, GasVolume::Gaussian { .. })),
            "{name} has a leak now; this check needs another scene"
        );
        let sub = dir.join(name);
        let (_, cands, _) = chain(&scene, &sub);
        assert!(cands.is_empty(), "{name}: {cands:?}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn project_writes_candidates_from_segmentation_or_given_labels() {
    let dir = scratch("project");
    let (_, scene) = leaky_lab(&dir);
    let out = render_scene(&scene, &dir.join("render"), &RenderConfig::default()).unwrap();
    let v = &out.views[0];
    let run = |extra: &[&std::ffi::OsStr], file: &Path| -> Value {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_apache-head"));
        cmd.arg("project")
            .arg("--depth")
            .arg(&v.depth)
            .arg("--thermal")
            .arg(&v.thermal)
            .arg("--depth-camera")
            .arg(&out.depth_camera)
            .arg("--thermal-camera")
            .arg(&out.thermal_camera)
            .arg("--extrinsics")
            .arg(&out.extrinsics)
            .arg("--candidates")
            .arg(file)
            .args(extra);
        apache_tests::output_ok(&mut cmd);
        serde_json::from_str(&std::fs::read_to_string(file).unwrap()).unwrap()
    };
    let pose = v.pose_file.as_os_str();
    let seg = run(&["--camera-pose".as_ref(), pose], &dir.join("seg.json"));
    let gt = run(
        &[
            "--camera-pose".as_ref(),
            pose,
            "--labels".as_ref(),
            v.labels.as_os_str(),
        ],
        &dir.join("gt.json"),
    );
    for c in [&seg, &gt] {
        let list = c["candidates"].as_array().unwrap();
        assert_eq!(list.len(), 1, "{c}");
        let p: Vec<f64> = list[0]["position_head_m"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        // Head at (0, 0, 1), yaw 0.
        let d = ((p[0] - LEAK_CENTER[0]).powi(2)
            + (p[1] - LEAK_CENTER[1]).powi(2)
            + (p[2] + 1.0 - LEAK_CENTER[2]).powi(2))
        .sqrt();
        assert!(d < 0.1, "{c}");
        let (pan, tilt) = (
            list[0]["pan_deg"].as_f64().unwrap(),
            list[0]["tilt_deg"].as_f64().unwrap(),
        );
        assert!((pan - p[1].atan2(p[0]).to_degrees()).abs() < 1e-9, "{c}");
        assert!(tilt < 0.0, "{c}");
    }
    // Without the pose the camera is taken as looking along pan = tilt = 0; the view was
    // rendered at the inspection centre (pan 0, tilt 0), so the answer is the same.
    let nopose = run(&[], &dir.join("nopose.json"));
    let a = nopose["candidates"][0]["pan_deg"].as_f64().unwrap();
    let b = seg["candidates"][0]["pan_deg"].as_f64().unwrap();
    assert!((a - b).abs() < 1e-6, "{nopose} vs {seg}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn demo_confirms_the_thermal_candidate_on_the_leaking_pipe() {
    let dir = scratch("demo");
    let (path, scene) = leaky_lab(&dir);
    let out = dir.join("out");
    let o = apache_tests::output_ok(
        Command::new(env!("CARGO_BIN_EXE_apache-head"))
            .arg("demo")
            .arg("--json")
            .arg("--scene")
            .arg(&path)
            .arg("--out")
            .arg(&out),
    );
    let v: Value = apache_tests::json_stdout(&o);
    assert_eq!(v["scene"], "paper-lab-leak");
    let th = &v["thermal"];
    let cands = th["candidates"].as_array().unwrap();
    assert_eq!(cands.len(), 1, "{th}");
    let c = &cands[0];
    assert_eq!(c["confirmed"], true, "{th}");
    assert!(c["peak_ppm_m"].as_f64().unwrap() > 200.0, "{th}");
    // nearest_gas_m is to the nearest gas volume; the leak is the nearest here.
    let p: Vec<f64> = c["position_m"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    let d = (0..3)
        .map(|k| (p[k] - LEAK_CENTER[k]).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(d < 0.2, "{d:.3} m from the leak: {th}");
    assert!((c["nearest_gas_m"].as_f64().unwrap() - d).abs() < 1e-9);
    assert!(th["confirm_scan_time_s"].as_f64().unwrap() > 0.0, "{th}");
    assert!(scene
        .gas
        .iter()
        .any(|g| matches!(g, GasVolume::Gaussian { .. })));
    for f in [
        "thermal/view0_overlay.png",
        "thermal/view0_segmentation.png",
        "thermal/view0_thermal_ironbow.png",
        "thermal/candidates.json",
        "thermal/confirm1/report.json",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    // The plotted pictures are 1000 px wide and carry the candidate's marker colour.
    for f in [
        "thermal/view0_overlay.png",
        "thermal/view0_thermal_ironbow.png",
    ] {
        let img = image::open(out.join(f)).unwrap().into_rgb8();
        assert_eq!(img.width(), 1000, "{f}");
        let marker = img.pixels().filter(|p| p.0 == [80, 200, 255]).count();
        assert!(marker > 20, "{f}: {marker} marker pixels");
    }
    std::fs::remove_dir_all(&dir).ok();
}
