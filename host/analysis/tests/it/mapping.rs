//! Depth -> thermal mapping against an independent evaluation of the OpenCV model: the
//! expected pixels are computed here from the plumb_bob formulas and OpenCV's own
//! fixed-point `undistortPoints` iteration, not from the library.

use apache_analysis::fusion::camera::{CameraModel, Distortion};
use apache_analysis::fusion::images::{DepthImage, ImageF32};
use apache_analysis::fusion::mapping::{DepthToThermal, MappingOptions};
use nalgebra::Matrix4;

const KD: [f64; 4] = [570.3, 568.9, 318.2, 241.7];
const DD: [f64; 5] = [0.06, -0.14, 0.0012, -0.0007, 0.03];
const KT: [f64; 4] = [381.5, 382.2, 189.6, 144.1];
const DT: [f64; 5] = [-0.23, 0.14, 0.0009, -0.0011, -0.025];

fn cams() -> (CameraModel, CameraModel, Matrix4<f64>) {
    let mk = |w, h, k: [f64; 4], d: [f64; 5]| {
        CameraModel::new(
            w,
            h,
            k[0],
            k[1],
            k[2],
            k[3],
            Distortion::from_coefficients(&d).unwrap(),
        )
        .unwrap()
    };
    let (c, s) = (0.03f64.cos(), 0.03f64.sin());
    // Rotation of 0.03 rad about y, then a 4.5 cm baseline.
    let t = Matrix4::new(
        c, 0.0, s, 0.045, 0.0, 1.0, 0.0, -0.012, -s, 0.0, c, 0.004, 0.0, 0.0, 0.0, 1.0,
    );
    (mk(640, 480, KD, DD), mk(382, 288, KT, DT), t)
}

/// OpenCV plumb_bob forward model written out term by term.
fn opencv_distort(x: f64, y: f64, d: [f64; 5]) -> (f64, f64) {
    let [k1, k2, p1, p2, k3] = d;
    let r2 = x * x + y * y;
    let r4 = r2 * r2;
    let r6 = r4 * r2;
    let radial = 1.0 + k1 * r2 + k2 * r4 + k3 * r6;
    (
        x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
        y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
    )
}

/// OpenCV's `undistortPoints` fixed-point iteration (cvUndistortPointsInternal), run long.
fn opencv_undistort(u: f64, v: f64, k: [f64; 4], d: [f64; 5]) -> (f64, f64) {
    let [k1, k2, p1, p2, k3] = d;
    let (x0, y0) = ((u - k[2]) / k[0], (v - k[3]) / k[1]);
    let (mut x, mut y) = (x0, y0);
    for _ in 0..500 {
        let r2 = x * x + y * y;
        let icdist = 1.0 / (1.0 + ((k3 * r2 + k2) * r2 + k1) * r2);
        let dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
        let dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
        x = (x0 - dx) * icdist;
        y = (y0 - dy) * icdist;
    }
    (x, y)
}

/// The full chain of the paper's equations 1-3, independently.
fn expected(ud: f64, vd: f64, z: f64, t: &Matrix4<f64>) -> (f64, f64, f64) {
    let (x, y) = opencv_undistort(ud, vd, KD, DD);
    let p = [x * z, y * z, z];
    let q: Vec<f64> = (0..3)
        .map(|r| t[(r, 0)] * p[0] + t[(r, 1)] * p[1] + t[(r, 2)] * p[2] + t[(r, 3)])
        .collect();
    let (xd, yd) = opencv_distort(q[0] / q[2], q[1] / q[2], DT);
    (KT[0] * xd + KT[2], KT[1] * yd + KT[3], q[2])
}

#[test]
fn hand_vector_of_the_forward_model() {
    // x = 0.25, y = -0.1 through the thermal distortion, evaluated by hand:
    // r2 = 0.0725; radial = 1 - 0.23·0.0725 + 0.14·0.0725² - 0.025·0.0725³ = 0.98406...
    let (x, y) = (0.25, -0.1);
    let r2: f64 = 0.0725;
    let radial = 1.0 - 0.23 * r2 + 0.14 * r2.powi(2) - 0.025 * r2.powi(3);
    let xd = x * radial + 2.0 * 0.0009 * x * y + -0.0011 * (r2 + 2.0 * x * x);
    let yd = y * radial + 0.0009 * (r2 + 2.0 * y * y) + 2.0 * -0.0011 * x * y;
    let (_, tc, _) = cams();
    let [u, v] = tc.project([x * 2.0, y * 2.0, 2.0]).unwrap();
    assert!((u - (KT[0] * xd + KT[2])).abs() < 1e-9);
    assert!((v - (KT[1] * yd + KT[3])).abs() < 1e-9);
}

#[test]
fn mapping_matches_independent_opencv_evaluation() {
    let (dc, tc, t) = cams();
    let map = DepthToThermal::new(&dc, &tc, &t, MappingOptions::default()).unwrap();
    // A smooth slanted surface so every pixel is visible.
    let depth = DepthImage::new(
        640,
        480,
        (0..640 * 480)
            .map(|i| (2000 + (i % 640) + (i / 640) / 2) as u16)
            .collect(),
    )
    .unwrap();
    let thermal = ImageF32::new(
        382,
        288,
        (0..382 * 288).map(|i| (i % 382) as f32 * 0.1).collect(),
    )
    .unwrap();
    let m = map.map(&depth, &thermal).unwrap();
    let mut worst: f64 = 0.0;
    for &(ud, vd) in &[
        (0usize, 0usize),
        (639, 0),
        (0, 479),
        (639, 479),
        (320, 240),
        (17, 401),
        (600, 33),
        (250, 300),
    ] {
        let i = vd * 640 + ud;
        let z = f64::from(depth.data[i]) / 1000.0;
        let (eu, ev, ez) = expected(ud as f64, vd as f64, z, &t);
        let [u, v] = m.uv_t[i];
        worst = worst
            .max((f64::from(u) - eu).abs())
            .max((f64::from(v) - ev).abs());
        assert!((f64::from(m.z_t[i]) - ez).abs() < 1e-5);
        // Inside the thermal image the temperature is the bilinear sample (0.1 °C per u).
        if eu >= 0.0 && ev >= 0.0 && eu <= 381.0 && ev <= 287.0 {
            assert!(
                (f64::from(m.temp_c[i]) - 0.1 * eu).abs() < 0.002,
                "{ud},{vd}"
            );
        } else {
            assert!(m.temp_c[i].is_nan());
        }
    }
    assert!(worst < 0.01, "worst deviation {worst} px");
}

#[test]
fn occluded_points_take_no_temperature() {
    let (dc, tc, t) = cams();
    let map = DepthToThermal::new(&dc, &tc, &t, MappingOptions::default()).unwrap();
    // A box 1 m away in front of a wall 4 m away; the thermal camera sits 4.5 cm to the side,
    // so a sliver of wall next to the box is hidden from it.
    let depth = DepthImage::new(
        640,
        480,
        (0..640 * 480)
            .map(|i| {
                if (200..400).contains(&(i % 640)) && (150..330).contains(&(i / 640)) {
                    1000
                } else {
                    4000
                }
            })
            .collect(),
    )
    .unwrap();
    let thermal = ImageF32::filled(382, 288, 25.0);
    let m = map.map(&depth, &thermal).unwrap();
    let row = 240 * 640;
    // Every box pixel is seen.
    assert!((200..400).all(|u| m.temp_c[row + u].is_finite()));
    // Wall pixels that project onto the box in the thermal image are occluded.
    let hidden: Vec<usize> = (0..640)
        .filter(|u| {
            !(200..400).contains(u)
                && m.temp_c[row + u].is_nan()
                && m.uv_t[row + u][0] > 5.0
                && m.uv_t[row + u][0] < 376.0
        })
        .collect();
    assert!(!hidden.is_empty(), "no occlusion found");
    for &u in &hidden {
        let [ut, _] = m.uv_t[row + u];
        let box_min = m.uv_t[row + 200][0] - 1.0;
        let box_max = m.uv_t[row + 399][0] + 1.0;
        assert!(ut >= box_min && ut <= box_max, "u_d {u} hidden at u_t {ut}");
    }
    // Depth 0 is invalid.
    let mut d2 = depth.clone();
    d2.data[5] = 0;
    let m2 = map.map(&d2, &thermal).unwrap();
    assert!(m2.temp_c[5].is_nan() && m2.point_d[5][2].is_nan());
}

/// Bit patterns of every output, so NaNs compare too.
fn bits(m: &apache_analysis::fusion::mapping::ThermalMapping) -> Vec<u32> {
    m.point_d
        .iter()
        .flatten()
        .chain(m.uv_t.iter().flatten())
        .chain(&m.z_t)
        .chain(&m.temp_c)
        .map(|v| v.to_bits())
        .collect()
}

#[test]
fn threads_and_simd_builds_give_the_same_result_bit_for_bit() {
    let (_, tc, t) = cams();
    // An odd size, so neither the 8-pixel blocks nor the thread bands divide the image and
    // every tail path runs.
    let dc = CameraModel::new(
        637,
        481,
        KD[0],
        KD[1],
        KD[2],
        KD[3],
        Distortion::from_coefficients(&DD).unwrap(),
    )
    .unwrap();
    let single = DepthToThermal::new(&dc, &tc, &t, MappingOptions::default())
        .unwrap()
        .with_threads(1);
    assert_eq!(single.threads(), 1);
    // A box in front of a slanted wall (occlusion), with holes of invalid depth.
    let (w, h) = (637usize, 481usize);
    let depth = DepthImage::new(
        w as u32,
        h as u32,
        (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                if i % 13 == 0 || ((40..90).contains(&y) && x < 100) {
                    0
                } else if (200..400).contains(&x) && (150..330).contains(&y) {
                    1000 + x as u16
                } else {
                    4000 + 3 * y as u16
                }
            })
            .collect(),
    )
    .unwrap();
    let thermal = ImageF32::new(
        382,
        288,
        (0..382 * 288)
            .map(|i| 20.0 + (i % 382) as f32 * 0.07 + (i / 382) as f32 * 0.01)
            .collect(),
    )
    .unwrap();
    let reference = single.map(&depth, &thermal).unwrap();
    // The image really has each kind of pixel: invalid, occluded, mapped.
    let valid = reference.valid_count();
    assert!(valid < w * h && reference.mapped_count() > valid / 2);
    let occluded = (0..w * h)
        .filter(|&i| {
            let [u, v] = reference.uv_t[i];
            (5.0..376.0).contains(&u) && (5.0..282.0).contains(&v) && reference.temp_c[i].is_nan()
        })
        .count();
    assert!(occluded > 100, "{occluded} occluded pixels");
    // The last pixel (in the partial last block) against the independent model.
    let last = w * h - 1;
    let (eu, ev, _) = expected(
        (w - 1) as f64,
        (h - 1) as f64,
        f64::from(depth.data[last]) / 1000.0,
        &t,
    );
    let [u, v] = reference.uv_t[last];
    assert!((f64::from(u) - eu).abs() < 0.01 && (f64::from(v) - ev).abs() < 0.01);
    let want = bits(&reference);
    // One result reused across thread counts: its scratch buffers change size each time.
    let mut out = apache_analysis::fusion::mapping::ThermalMapping::default();
    for threads in [2, 3, 7, 2, 1] {
        let multi = single.clone().with_threads(threads);
        assert_eq!(multi.threads(), threads);
        multi.map_into(&depth, &thermal, &mut out).unwrap();
        assert!(bits(&out) == want, "{threads} threads differ");
        // The SSE2 build where the default picked AVX2 (the same build on a CPU without it).
        multi
            .clone()
            .with_avx2(false)
            .map_into(&depth, &thermal, &mut out)
            .unwrap();
        assert!(bits(&out) == want, "{threads} threads, SSE2 build, differ");
    }
}

#[test]
fn rational_thermal_camera_maps_as_its_model_projects() {
    // The kernel's rational denominator against the f64 model (itself checked against
    // OpenCV's projectPoints in calib_layouts.rs), and an equidistant thermal camera refused.
    let (dc, _, t) = cams();
    let d =
        Distortion::from_coefficients(&[0.9, 0.3, 0.001, -0.002, 0.01, 1.2, 0.5, 0.05]).unwrap();
    let tc = CameraModel::new(382, 288, KT[0], KT[1], KT[2], KT[3], d).unwrap();
    let map = DepthToThermal::new(&dc, &tc, &t, MappingOptions::default()).unwrap();
    let depth = DepthImage::new(640, 480, vec![2500; 640 * 480]).unwrap();
    let thermal = ImageF32::filled(382, 288, 20.0);
    let m = map.map(&depth, &thermal).unwrap();
    let mut worst: f64 = 0.0;
    for i in (0..640 * 480).step_by(997) {
        let p = m.point_d[i].map(f64::from);
        let q: Vec<f64> = (0..3)
            .map(|r| t[(r, 0)] * p[0] + t[(r, 1)] * p[1] + t[(r, 2)] * p[2] + t[(r, 3)])
            .collect();
        let [eu, ev] = tc.project([q[0], q[1], q[2]]).unwrap();
        let [u, v] = m.uv_t[i];
        worst = worst
            .max((f64::from(u) - eu).abs())
            .max((f64::from(v) - ev).abs());
    }
    assert!(worst < 0.01, "worst deviation {worst} px");
    let fisheye = Distortion::from_model("equidistant", &[0.01, 0.0, 0.0, 0.0]).unwrap();
    let fc = CameraModel::new(382, 288, KT[0], KT[1], KT[2], KT[3], fisheye).unwrap();
    assert!(DepthToThermal::new(&dc, &fc, &t, MappingOptions::default()).is_err());
}
