//! The `hil-sim` binary's probe against hand-computed path integrals (within 0.5 %).

use std::process::Command;
use std::time::Duration;

use apache_tests::{json_stdout, output_err, output_ok, sim_scene, Proc};

use crate::scratch;

fn hil_sim() -> Command {
    Command::new(env!("CARGO_BIN_EXE_hil-sim"))
}

fn probe(scene: &str, pan: f64, tilt: f64) -> serde_json::Value {
    let out = output_ok(hil_sim().args([
        "--scene",
        scene,
        "--probe",
        &pan.to_string(),
        &tilt.to_string(),
        "--json",
    ]));
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(text.lines().count(), 1, "{text}");
    json_stdout(&out)
}

fn scene(name: &str) -> String {
    sim_scene(name).to_string_lossy().into_owned()
}

fn within(got: &serde_json::Value, want: f64) {
    let got = got.as_f64().expect("a number");
    assert!((got - want).abs() <= 0.005 * want, "got {got}, want {want}");
}

#[test]
fn calibration_bench_by_hand() {
    let s = scene("calibration.toml");
    // On axis: wall at 5 m; cell 2 · 0.05 · 10000 = 1000; ambient 2 ppm · 5 m = 10.
    let v = probe(&s, 0.0, 0.0);
    assert_eq!(v["hit"], "plane");
    within(&v["range_m"], 5.0);
    within(&v["column_ppm_m"], 1010.0);
    // Pan 15: plume centre line, 2000 · 0.1 · sqrt(2π) = 501.33; wall at 5 / cos 15 = 5.1764.
    let v = probe(&s, 15.0, 0.0);
    within(&v["range_m"], 5.176_38);
    within(&v["column_ppm_m"], 501.326 + 2.0 * 5.176_38);
    // Pan -15: nothing but ambient.
    let v = probe(&s, -15.0, 0.0);
    within(&v["column_ppm_m"], 2.0 * 5.176_38);
}

#[test]
fn paper_lab_cell_window_and_pipe() {
    // Through the cell's centre (4.1, 0.4, 0.815) from (0, 0, 1): 1800 + ambient to the wall.
    let (dx, dy, dz) = (4.1f64, 0.4f64, -0.185f64);
    let pan = dy.atan2(dx).to_degrees();
    let tilt = (dz / dx.hypot(dy)).atan().to_degrees();
    let v = probe("paper-lab", pan, tilt);
    assert_eq!(v["hit"], "plane");
    let range = 4.5 / (dx / (dx * dx + dy * dy + dz * dz).sqrt());
    within(&v["range_m"], range);
    within(&v["column_ppm_m"], 1800.0 + 1.9 * range);
    // Window: nothing within 30 m, ambient over 30 m.
    let v = probe("paper-lab", 16.0, 15.0);
    assert_eq!(v["hit"], "none");
    assert!(v["range_m"].is_null());
    within(&v["column_ppm_m"], 1.9 * 30.0);
    // The lower pipe's front at pan -10 (left of the valve), straight down its centre
    // height: x = 4.1 - 0.05 ... the axis at z 0.7 seen from z 1.
    let tilt = (-0.3f64 / 4.1f64).atan().to_degrees();
    let v = probe("paper-lab", 0.0, tilt);
    assert_eq!(v["hit"], "cylinder");
    // Closest approach: the ray meets the circle x² + z² = r² around (4.1, 0.7) at
    // t = d·c - sqrt((d·c)² - |c|² + r²), c the axis point relative to the head.
    let (cx, cz, r) = (4.1f64, -0.3f64, 0.05f64);
    let t = tilt.to_radians();
    let dc = t.cos() * cx + t.sin() * cz;
    let want = dc - (dc * dc - (cx * cx + cz * cz) + r * r).sqrt();
    within(&v["range_m"], want);
}

#[test]
fn bad_scene_is_a_clear_error() {
    let dir = scratch("hil-sim-cli");
    let f = dir.join("bad.toml");
    std::fs::write(&f, "name = \"x\"\n[head]\nposition = [0.0, 0.0]\n").unwrap();
    let err = output_err(
        hil_sim()
            .args([
                "--scene",
                f.to_str().unwrap(),
                "--probe",
                "0",
                "0",
                "--json",
            ])
            .env("RUST_BACKTRACE", "0"),
    );
    assert!(err.contains("bad.toml:3"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn binary_prints_its_ptys_and_the_lrf_answers_on_one() {
    use std::io::{Read, Write};
    let dir = scratch("hil-sim-ptys");
    let mut cmd = hil_sim();
    cmd.args(["--scene", "paper-lab", "--seed", "4"]);
    // Killed when dropped, even when an assertion fails.
    let mut sim = Proc::spawn("hil-sim", cmd, &dir).expect("start hil-sim");
    let v = sim
        .json_line(Duration::from_secs(20))
        .unwrap_or_else(|e| panic!("{e}"));
    let line = &v;
    for key in ["ptu_serial", "lrf_serial", "rmld_serial"] {
        assert!(
            v[key].as_str().is_some_and(|p| p.starts_with("/dev/")),
            "{line}"
        );
    }
    let mut port = tokio_serial::new(v["lrf_serial"].as_str().unwrap(), 115_200)
        .timeout(std::time::Duration::from_millis(200))
        .open()
        .expect("open the LRF's PTY");
    port.write_all(b"$LRF,D*30\r\n").unwrap();
    let mut got = Vec::new();
    let mut buf = [0u8; 64];
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(5);
    while !got.contains(&b'\n') && std::time::Instant::now() < deadline {
        if let Ok(n) = port.read(&mut buf) {
            got.extend_from_slice(&buf[..n]);
        }
    }
    let reading = apache_protocol::lrf::LrfReading::parse(&got).expect("an LRF reading");
    assert!(reading.valid_range_m().is_some(), "{reading:?}");
    // The depth camera answers a grab request on its own PTY with a whole frame.
    use apache_protocol::depthcam::{parse_frame, FrameHeader, GrabRequest, HEADER_LEN};
    let path = v["depthcam_serial"].as_str().expect("a depth camera PTY");
    let mut cam = tokio_serial::new(path, 921_600)
        .timeout(std::time::Duration::from_millis(200))
        .open()
        .expect("open the depth camera's PTY");
    cam.write_all(&GrabRequest { id: 42 }.emit()).unwrap();
    let mut got = Vec::new();
    let mut buf = vec![0u8; 8192];
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    let mut want = usize::MAX;
    while got.len() < want && std::time::Instant::now() < deadline {
        if let Ok(n) = cam.read(&mut buf) {
            got.extend_from_slice(&buf[..n]);
        }
        if want == usize::MAX && got.len() >= HEADER_LEN {
            want = FrameHeader::parse(&got)
                .expect("a frame header")
                .frame_len();
        }
    }
    let (h, _) = parse_frame(&got).expect("a whole depth frame");
    assert_eq!((h.request_id, h.width, h.height), (42, 212, 120));
}

#[test]
fn render_writes_the_camera_views() {
    let dir = scratch("hil-sim-render");
    let out =
        output_ok(hil_sim().args(["--scene", "paper-lab", "--render", dir.to_str().unwrap()]));
    let v = json_stdout(&out);
    let depth = v["views"][0]["depth"].as_str().expect("a depth image");
    assert!(std::path::Path::new(depth).is_file());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_fault_file_is_a_clear_error() {
    let dir = scratch("hil-sim-faults");
    let f = dir.join("faults.toml");
    std::fs::write(&f, "[rmld]\nloss_rate = 2.0\n").unwrap();
    let err = output_err(
        hil_sim()
            .args(["--scene", "paper-lab", "--faults", f.to_str().unwrap()])
            .env("RUST_BACKTRACE", "0"),
    );
    assert!(err.contains("rmld.loss_rate"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
