//! Calibration files as the field writes them, read and projected against OpenCV's own
//! `projectPoints` / `fisheye.projectPoints` (golden CSVs from `tests/data/calib/make_golden.py`).

use std::path::PathBuf;

use apache_analysis::fusion::calib::{
    camera_from_yaml_str, load_camera, load_extrinsics, rigid_from_yaml_str, CalibError,
};
use apache_analysis::fusion::camera::DistortionModel;

fn data(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/calib")
        .join(name)
}

/// Largest |pixel − OpenCV's pixel| over the fixture's golden points.
fn worst_error(fixture: &str) -> (f64, usize, DistortionModel) {
    let cam =
        load_camera(&data(&format!("{fixture}.yaml"))).unwrap_or_else(|e| panic!("{fixture}: {e}"));
    let csv = std::fs::read_to_string(data(&format!("{fixture}.csv"))).unwrap();
    let mut worst = 0.0f64;
    let mut n = 0;
    for line in csv.lines().skip(1) {
        let v: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
        let uv = cam.project([v[0], v[1], v[2]]).unwrap();
        worst = worst.max((uv[0] - v[3]).hypot(uv[1] - v[4]));
        n += 1;
    }
    (worst, n, cam.distortion.model)
}

#[test]
fn every_layout_projects_as_opencv_does() {
    for (fixture, model) in [
        ("ros1_camera_info", DistortionModel::RationalPolynomial),
        ("ros2_camera_info", DistortionModel::PlumbBob),
        ("ost", DistortionModel::PlumbBob),
        ("opencv_camera_matrix", DistortionModel::RationalPolynomial),
        ("opencv_cameraMatrix", DistortionModel::PlumbBob),
        ("opencv_fisheye_K_D", DistortionModel::Equidistant),
        ("kalibr_camchain", DistortionModel::Equidistant),
    ] {
        let (worst, n, got) = worst_error(fixture);
        eprintln!("{fixture}: {n} points, worst {worst:.2e} px from OpenCV");
        assert_eq!(got, model, "{fixture}");
        assert!(n >= 50, "{fixture}: {n} points");
        assert!(worst < 0.01, "{fixture}: {worst} px from OpenCV");
    }
}

#[test]
fn undistorting_opencv_pixels_gives_back_the_rays() {
    for fixture in ["ros1_camera_info", "opencv_fisheye_K_D", "ost"] {
        let cam = load_camera(&data(&format!("{fixture}.yaml"))).unwrap();
        let csv = std::fs::read_to_string(data(&format!("{fixture}.csv"))).unwrap();
        for line in csv.lines().skip(1) {
            let v: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
            let [x, y] = cam.pixel_to_normalized(v[3], v[4]).unwrap();
            let (ex, ey) = (x - v[0] / v[2], y - v[1] / v[2]);
            assert!(ex.hypot(ey) * cam.fx < 0.01, "{fixture}: {line}");
        }
    }
}

#[test]
fn kalibr_camchain_gives_cam1_extrinsics() {
    let t = load_extrinsics(&data("kalibr_camchain.yaml")).unwrap();
    assert_eq!(t[(0, 3)], -0.1101);
    assert_eq!(t[(3, 3)], 1.0);
}

#[test]
fn extrinsics_as_matrix_rt_and_tf_agree() {
    // 90° about z, then (0.1, -0.02, 0.003).
    let m = "T_thermal_depth: [0, -1, 0, 0.1, 1, 0, 0, -0.02, 0, 0, 1, 0.003, 0, 0, 0, 1]\n";
    let rt = "R: [0, -1, 0, 1, 0, 0, 0, 0, 1]\nT: [0.1, -0.02, 0.003]\n";
    let nested =
        "T_thermal_depth:\n  R: [[0, -1, 0], [1, 0, 0], [0, 0, 1]]\n  T: [0.1, -0.02, 0.003]\n";
    let h = std::f64::consts::FRAC_1_SQRT_2;
    let tf = format!(
        "header:\n  frame_id: thermal\nchild_frame_id: depth\ntransform:\n  translation:\n    x: 0.1\n    y: -0.02\n    z: 0.003\n  rotation:\n    x: 0.0\n    y: 0.0\n    z: {h}\n    w: {h}\n"
    );
    let want = rigid_from_yaml_str(m, "T_thermal_depth", "m").unwrap();
    for text in [rt, nested, tf.as_str()] {
        let got = rigid_from_yaml_str(text, "T_thermal_depth", "t").unwrap();
        assert!((got - want).amax() < 1e-12, "{text}\n{got}");
    }
    let bad =
        "transform:\n  translation: {x: 0, y: 0, z: 0}\n  rotation: {x: 0, y: 0, z: 0, w: 2}\n";
    assert!(rigid_from_yaml_str(bad, "T_thermal_depth", "t").is_err());
    let missing = rigid_from_yaml_str("a: 1\n", "T_thermal_depth", "t").unwrap_err();
    let msg = missing.to_string();
    assert!(
        msg.contains("T_thermal_depth") && msg.contains("rotation"),
        "{msg}"
    );
}

#[test]
fn unknown_layout_lists_the_expected_keys() {
    let e = camera_from_yaml_str("fx: 500\nfy: 500\n", "cam.yaml").unwrap_err();
    assert!(matches!(e, CalibError::UnknownLayout { .. }), "{e}");
    let msg = e.to_string();
    for key in [
        "cam.yaml",
        "`K`/`k`",
        "camera_matrix",
        "cameraMatrix",
        "dist_coeffs",
        "image_width",
        "intrinsics",
        "found keys: fx, fy",
    ] {
        assert!(msg.contains(key), "{key} not in: {msg}");
    }
    // A model name with the wrong number of coefficients is refused, naming the model.
    let y = std::fs::read_to_string(data("ros2_camera_info.yaml"))
        .unwrap()
        .replace(
            "distortion_model: plumb_bob",
            "distortion_model: equidistant",
        );
    let msg = camera_from_yaml_str(&y, "t").unwrap_err().to_string();
    assert!(msg.contains("equidistant takes 4"), "{msg}");
}
