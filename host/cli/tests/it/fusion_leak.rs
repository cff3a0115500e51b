//! End to end on synthetic ground truth: hil-sim renders a pipe with and without a leak, the
//! host maps depth onto thermal and looks for cold spots on pipe pixels.

use apache_analysis::fusion::calib::{load_camera, load_extrinsics};
use apache_analysis::fusion::images::{load_depth_png, load_thermal};
use apache_analysis::fusion::leak::{detect_leaks, LeakInput, LeakOptions};
use apache_analysis::fusion::mapping::{DepthToThermal, MappingOptions};
use apache_hil_sim::render::{render_scene, RenderConfig, RenderOutput};
use apache_hil_sim::scene::Scene;
use nalgebra::Vector3;

const SCENE: &str = r#"
name = "pipe-leak"
[head]
position = [0.0, 0.0, 1.0]
yaw_deg = 20.0
[inspection]
pan_deg = [-30.0, -10.0]
tilt_deg = [-10.0, 10.0]
[[plane]]
center = [5.0, 0.0, 1.0]
normal = [-1.0, 0.0, 0.0]
up = [0.0, 0.0, 1.0]
size = [12.0, 6.0]
[[cylinder]]
start = [3.0, -1.5, 1.1]
end = [3.0, 1.5, 1.0]
radius = 0.06
[[cylinder]]
start = [3.2, -1.0, 0.6]
end = [3.2, 1.0, 0.6]
radius = 0.05
[[box]]
center = [2.5, 0.8, 0.5]
size = [0.4, 0.4, 0.4]
"#;

const LEAKS: &str = r#"
[[gas]]
kind = "gaussian"
center = [2.95, -0.4, 1.14]
sigma = [0.15, 0.15, 0.10]
peak_ppm = 3000.0
[[gas]]
kind = "gaussian"
center = [3.17, 0.3, 0.64]
sigma = [0.15, 0.15, 0.10]
peak_ppm = 3000.0
[[gas]]
kind = "sphere"
center = [3.0, 0.6, 1.6]
radius = 0.05
ppm = 15000.0
"#;

fn run(scene: &Scene, name: &str) -> (RenderOutput, Vec<apache_analysis::fusion::LeakCandidate>) {
    let dir = crate::scratch(&format!("fusion-leak-{name}"));
    let out = render_scene(scene, &dir, &RenderConfig::default()).unwrap();
    let view = &out.views[0];
    let dc = load_camera(&out.depth_camera).unwrap();
    let tc = load_camera(&out.thermal_camera).unwrap();
    let t = load_extrinsics(&out.extrinsics).unwrap();
    let depth = load_depth_png(&view.depth).unwrap();
    let thermal = load_thermal(&view.thermal).unwrap();
    let labels = image::open(&view.labels).unwrap().into_luma8().into_raw();
    let m = DepthToThermal::new(&dc, &tc, &t, MappingOptions::default())
        .unwrap()
        .map(&depth, &thermal)
        .unwrap();
    assert!(m.mapped_count() > 100_000);
    let opts = LeakOptions {
        camera_pose_head: view.t_head_depth,
        ..LeakOptions::default()
    };
    let c = detect_leaks(&LeakInput::from_mapping(&m, &labels), &opts).unwrap();
    std::fs::remove_dir_all(&dir).ok();
    (out, c)
}

#[test]
fn finds_every_pipe_leak_and_nothing_on_a_clean_scene() {
    let leaky = Scene::from_toml_str(&format!("{SCENE}{LEAKS}"), "leaky.toml").unwrap();
    let (_, cands) = run(&leaky, "leaky");
    let yaw =
        nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), -leaky.head.yaw_deg.to_radians());
    for g in leaky
        .gas
        .iter()
        .filter(|g| matches!(g, apache_hil_sim::scene::GasVolume::Gaussian { .. }))
    {
        let p = yaw * (g.center() - leaky.head.position);
        let best = cands
            .iter()
            .map(|c| (Vector3::from(c.position_head_m) - p).norm())
            .fold(f64::INFINITY, f64::min);
        assert!(
            best < 0.2,
            "leak at {p:?}: nearest candidate {best:.3} m; {cands:?}"
        );
    }
    assert_eq!(cands.len(), 2, "{cands:?}");
    for c in &cands {
        assert!(c.delta_k > 1.5 && c.area_px >= 20);
        // Pan/tilt point at the candidate (docs/contracts.md convention, head frame).
        let [x, y, z] = c.position_head_m;
        assert!((c.pan_deg - y.atan2(x).to_degrees()).abs() < 1e-9);
        assert!((c.tilt_deg - z.atan2(x.hypot(y)).to_degrees()).abs() < 1e-9);
    }
    let clean = Scene::from_toml_str(SCENE, "clean.toml").unwrap();
    let (_, cands) = run(&clean, "clean");
    assert!(cands.is_empty(), "{cands:?}");
}
