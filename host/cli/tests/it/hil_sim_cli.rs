//! The `hil-sim` binary's probe against hand-computed path integrals (within 0.5 %).

use std::process::Command;

fn probe(scene: &str, pan: f64, tilt: f64) -> serde_json::Value {
    let out = Command::new(env!("CARGO_BIN_EXE_hil-sim"))
        .args([
            "--scene",
            scene,
            "--probe",
            &pan.to_string(),
            &tilt.to_string(),
            "--json",
        ])
        .output()
        .expect("run hil-sim");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    assert_eq!(text.lines().count(), 1, "{text}");
    serde_json::from_str(&text).unwrap()
}

fn scene(name: &str) -> String {
    format!("{}/../../hil-sim/scenes/{name}", env!("CARGO_MANIFEST_DIR"))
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
    let dir = std::env::temp_dir().join(format!("hil-sim-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let f = dir.join("bad.toml");
    std::fs::write(&f, "name = \"x\"\n[head]\nposition = [0.0, 0.0]\n").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_hil-sim"))
        .args([
            "--scene",
            f.to_str().unwrap(),
            "--probe",
            "0",
            "0",
            "--json",
        ])
        .env("RUST_BACKTRACE", "0")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad.toml:3"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Kills the simulator even when an assertion fails.
struct KillOnDrop(std::process::Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn binary_prints_its_ptys_and_the_lrf_answers_on_one() {
    use std::io::{BufRead, Read, Write};
    let child = Command::new(env!("CARGO_BIN_EXE_hil-sim"))
        .args(["--scene", "paper-lab", "--seed", "4"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("start hil-sim");
    let mut child = KillOnDrop(child);
    let mut line = String::new();
    let stdout = child.0.stdout.take().unwrap();
    std::io::BufReader::new(stdout)
        .read_line(&mut line)
        .unwrap();
    let v: serde_json::Value = serde_json::from_str(&line).expect("one JSON line");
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
}

#[test]
fn render_writes_the_camera_views() {
    let dir = std::env::temp_dir().join(format!("hil-sim-render-{}", std::process::id()));
    let out = Command::new(env!("CARGO_BIN_EXE_hil-sim"))
        .args(["--scene", "paper-lab", "--render", dir.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let depth = v["views"][0]["depth"].as_str().expect("a depth image");
    assert!(std::path::Path::new(depth).is_file());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_fault_file_is_a_clear_error() {
    let dir = std::env::temp_dir().join(format!("hil-sim-faults-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let f = dir.join("faults.toml");
    std::fs::write(&f, "[rmld]\nloss_rate = 2.0\n").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_hil-sim"))
        .args(["--scene", "paper-lab", "--faults", f.to_str().unwrap()])
        .env("RUST_BACKTRACE", "0")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("rmld.loss_rate"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
