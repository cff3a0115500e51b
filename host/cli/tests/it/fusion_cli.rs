//! `apache-head project` and `apache-head register` as a user runs them: files in, the
//! contract's CSV/JSON and pictures out, bad inputs refused.

use apache_analysis::fusion::calib::{camera_to_opencv_yaml, extrinsics_to_opencv_yaml};
use apache_analysis::fusion::camera::{CameraModel, Distortion};
use apache_analysis::fusion::images::{
    save_depth_png, save_rgb_png, save_thermal_png, DepthImage, ImageF32,
};
use apache_analysis::fusion::register::{corner_error, Similarity};
use apache_analysis::fusion::synth::synth_pair_with;
use apache_tests::{json_stdout, output_err, output_ok};
use nalgebra::Matrix4;

fn apache_head() -> std::process::Command {
    std::process::Command::new(env!("CARGO_BIN_EXE_apache-head"))
}

/// A depth and a thermal camera 4.5 cm apart (distortion is the mapping tests' concern).
fn cams() -> (CameraModel, CameraModel, Matrix4<f64>) {
    let mk = |w, h, f, cx, cy| {
        CameraModel::new(
            w,
            h,
            f,
            f,
            cx,
            cy,
            Distortion::from_coefficients(&[0.0; 5]).unwrap(),
        )
        .unwrap()
    };
    let t = Matrix4::new(
        1.0, 0.0, 0.0, 0.045, 0.0, 1.0, 0.0, -0.012, 0.0, 0.0, 1.0, 0.004, 0.0, 0.0, 0.0, 1.0,
    );
    (
        mk(640, 480, 570.0, 319.5, 239.5),
        mk(382, 288, 381.0, 190.5, 143.5),
        t,
    )
}

#[test]
fn project_cli_writes_csv_and_products() {
    let dir = crate::scratch("fusion-project");
    let (dc, tc, t) = cams();
    std::fs::write(dir.join("dc.yaml"), camera_to_opencv_yaml(&dc)).unwrap();
    std::fs::write(dir.join("tc.yaml"), camera_to_opencv_yaml(&tc)).unwrap();
    std::fs::write(dir.join("e.yaml"), extrinsics_to_opencv_yaml(&t)).unwrap();
    let mut d = vec![0u16; 640 * 480];
    for (i, v) in d.iter_mut().enumerate() {
        if i % 7 != 0 {
            *v = 2500;
        }
    }
    let valid = d.iter().filter(|v| **v != 0).count();
    save_depth_png(&dir.join("d.png"), &DepthImage::new(640, 480, d).unwrap()).unwrap();
    save_thermal_png(&dir.join("t.png"), &ImageF32::filled(382, 288, 31.5)).unwrap();
    output_ok(
        apache_head()
            .args(["project", "--depth"])
            .arg(dir.join("d.png"))
            .arg("--depth-camera")
            .arg(dir.join("dc.yaml"))
            .arg("--thermal-camera")
            .arg(dir.join("tc.yaml"))
            .arg("--extrinsics")
            .arg(dir.join("e.yaml"))
            .arg("--thermal")
            .arg(dir.join("t.png"))
            .arg("--csv")
            .arg(dir.join("o.csv"))
            .arg("--out")
            .arg(dir.join("out")),
    );
    let csv = std::fs::read_to_string(dir.join("o.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next(), Some("u_d,v_d,depth_m,u_t,v_t,temp_c"));
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), valid);
    let centre = rows.iter().find(|r| r.starts_with("320,240,")).unwrap();
    let f: Vec<&str> = centre.split(',').collect();
    assert_eq!(f[2], "2.500");
    assert_eq!(f[5], "31.50");
    for name in ["cloud.ply", "overlay.png", "temperature.tiff"] {
        assert!(dir.join("out").join(name).exists(), "{name}");
    }
    // A bad calibration file is an error, not a panic.
    std::fs::write(dir.join("bad.yaml"), "image_width: 640\n").unwrap();
    let err = output_err(
        apache_head()
            .args(["project", "--depth"])
            .arg(dir.join("d.png"))
            .arg("--depth-camera")
            .arg(dir.join("bad.yaml"))
            .arg("--thermal-camera")
            .arg(dir.join("tc.yaml"))
            .arg("--extrinsics")
            .arg(dir.join("e.yaml"))
            .arg("--thermal")
            .arg(dir.join("t.png")),
    );
    assert!(err.contains("image_height"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn register_cli_prints_the_contract_json() {
    let truth = Similarity {
        tx: 130.0,
        ty: 95.0,
        rot_deg: 2.0,
        scale: 1.0,
    };
    let p = synth_pair_with(7, 640, 480, 382, 288, truth);
    let dir = crate::scratch("fusion-register");
    let to8 = |d: &[f32], lo: f32, hi: f32| -> Vec<u8> {
        d.iter()
            .flat_map(|v| [(((v - lo) / (hi - lo)).clamp(0.0, 1.0) * 255.0) as u8; 3])
            .collect()
    };
    save_rgb_png(&dir.join("v.png"), 640, 480, to8(&p.visual.data, 0.0, 1.0)).unwrap();
    apache_analysis::fusion::images::save_thermal_png(&dir.join("t.png"), &p.thermal).unwrap();
    let out = output_ok(
        apache_head()
            .args(["register", "--json", "--init", "128,93,0,1", "--visual"])
            .arg(dir.join("v.png"))
            .arg("--thermal")
            .arg(dir.join("t.png"))
            .arg("--out")
            .arg(&dir),
    );
    let v = json_stdout(&out);
    let h = v["homography"].as_array().unwrap();
    assert_eq!(h.len(), 3);
    let m = nalgebra::Matrix3::from_fn(|r, c| h[r][c].as_f64().unwrap());
    let e = corner_error(&m, &truth.homography(), 382, 288);
    assert!(e < 1.5, "corner error {e}");
    assert!(v["mi"].as_f64().unwrap() > 0.0);
    assert!(v["iterations"].as_u64().unwrap() > 0);
    assert!(v["time_ms"].as_f64().unwrap() > 0.0);
    assert!(dir.join("overlay.png").exists());
    // Bad --init is a clean error.
    output_err(
        apache_head()
            .args(["register", "--init", "1,2,3", "--visual"])
            .arg(dir.join("v.png"))
            .arg("--thermal")
            .arg(dir.join("t.png")),
    );
    std::fs::remove_dir_all(&dir).ok();
}
