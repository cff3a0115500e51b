//! `apache-head plan` end to end: synthetic scan -> binary PLY -> JSON summary and output files.

use std::io::Write;
use std::process::Command;

use apache_tests::{json_stdout, output_err, output_ok};

use apache_analysis::planning::synthetic::{paper_lab, scan};
use apache_analysis::planning::{cloud_from_grid, PlannerConfig, Window};

fn write_binary_ply(path: &std::path::Path, pts: &[[f64; 3]]) {
    let mut f = std::fs::File::create(path).unwrap();
    write!(
        f,
        "ply\nformat binary_little_endian 1.0\ncomment test\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nproperty uchar intensity\nend_header\n",
        pts.len()
    )
    .unwrap();
    for p in pts {
        for c in p {
            f.write_all(&(*c as f32).to_le_bytes()).unwrap();
        }
        f.write_all(&[7u8]).unwrap();
    }
}

#[test]
fn plan_json_from_binary_ply() {
    let dir = crate::scratch("plan-cli");
    let w = Window {
        pan_deg: [-25.0, 25.0],
        tilt_deg: [-25.0, 25.0],
    };
    let g = scan(&paper_lab(), &w, 1.0, 0.002, 5);
    let cloud = cloud_from_grid(&g, &PlannerConfig::default());
    let ply = dir.join("lab.ply");
    write_binary_ply(&ply, &cloud.points);
    let out = dir.join("out");
    let o = output_ok(
        Command::new(env!("CARGO_BIN_EXE_apache-head"))
            .args(["plan", "--json", "--cloud"])
            .arg(&ply)
            .arg("--out")
            .arg(&out)
            .args(["--window", "-25,25,-25,25", "--step", "1"]),
    );
    let j = json_stdout(&o);
    for key in [
        "planes",
        "cylinders",
        "out_of_range",
        "unknown",
        "regions",
        "plan",
        "raster",
        "timing_ms",
    ] {
        assert!(j.get(key).is_some(), "missing {key} in {j}");
    }
    let planes = j["planes"].as_array().unwrap();
    assert!(planes
        .iter()
        .any(|p| p["normal"][0].as_f64().unwrap() < -0.999));
    assert!(!j["cylinders"].as_array().unwrap().is_empty());
    let plan_t = j["plan"]["estimated_time_s"].as_f64().unwrap();
    let raster_t = j["raster"]["estimated_time_s"].as_f64().unwrap();
    assert!(plan_t < 0.5 * raster_t, "{plan_t} vs {raster_t}");
    assert!(j["regions"][0]["risk"].is_string());
    for f in [
        "risk_map.png",
        "labelled.ply",
        "plan.json",
        "report.json",
        "raster_plan.json",
    ] {
        assert!(out.join(f).exists(), "{f}");
    }
    // The labelled cloud reads back with the same number of points.
    let back = apache_analysis::planning::ply::read_ply(&out.join("labelled.ply")).unwrap();
    assert_eq!(back.len(), cloud.points.len());

    // The plan carries its lower bound (never above the plan) and efficiency; a window beside the cloud or beyond the soft limits is a clear error.
    let lb = j["plan"]["lower_bound_s"].as_f64().unwrap();
    let eff = j["plan"]["plan_efficiency"].as_f64().unwrap();
    assert!(lb > 0.0 && lb <= plan_t + 1e-9, "{lb} vs {plan_t}");
    assert!(eff > 0.5 && eff <= 1.0, "{eff}");
    assert!(j.get("fallback").is_none(), "{j}");
    for (window, says) in [
        ("100,120,0,5", "holds no point of the cloud"),
        ("175,178,0,5", "outside the PTU's soft limits"),
    ] {
        let err = output_err(
            Command::new(env!("CARGO_BIN_EXE_apache-head"))
                .args(["plan", "--cloud"])
                .arg(&ply)
                .args(["--window", window]),
        );
        assert!(err.contains(says), "{window}: {err}");
        assert!(!err.contains("% less"), "{err}");
    }

    // A corrupt file is a clean error, not a panic.
    std::fs::write(dir.join("bad.ply"), b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n").unwrap();
    let err = output_err(
        Command::new(env!("CARGO_BIN_EXE_apache-head"))
            .args(["plan", "--cloud"])
            .arg(dir.join("bad.ply")),
    );
    assert!(err.contains("truncated"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
