//! Scene loading, ray casting and gas columns against hand-computed expectations.

use apache_hil_sim::scene::{HitKind, Scene, SceneError, DEFAULT_MAX_RANGE_M};

const ROOT_2PI: f64 = 2.506_628_274_631_000_2;

fn close(got: f64, want: f64, rel: f64) {
    assert!(
        (got - want).abs() <= rel * want.abs().max(1e-12),
        "got {got}, want {want}"
    );
}

fn scene(body: &str) -> Scene {
    let text = format!(
        "name = \"t\"\n[head]\nposition = [0.0, 0.0, 0.0]\n[inspection]\npan_deg = [-30.0, 30.0]\ntilt_deg = [-30.0, 30.0]\nambient_ppm = 2.0\n{body}"
    );
    Scene::from_toml_str(&text, "t.toml").unwrap_or_else(|e| panic!("{e}"))
}

const WALL_5M: &str = "[[plane]]\ncenter = [5.0, 0.0, 0.0]\nnormal = [-1.0, 0.0, 0.0]\nup = [0.0, 0.0, 1.0]\nsize = [20.0, 20.0]\n";

#[test]
fn sphere_cell_column_through_centre() {
    let s = scene(&format!(
        "{WALL_5M}[[gas]]\nkind = \"sphere\"\ncenter = [3.0, 0.0, 0.0]\nradius = 0.1\nppm = 10000.0\n"
    ));
    let p = s.probe(0.0, 0.0, DEFAULT_MAX_RANGE_M);
    let hit = p.hit.expect("wall");
    assert_eq!(hit.kind, HitKind::Plane);
    close(hit.range_m, 5.0, 1e-12);
    // 2 r ppm + ambient x range = 2000 + 10.
    close(p.column_ppm_m, 2010.0, 5e-3);
    close(p.column_ppm_m, 2010.0, 1e-9);
    // Half a radius off-centre (tilted so the closest approach is r/2): chord r sqrt(3).
    let tilt = (0.05f64 / 3.0).asin().to_degrees();
    let p = s.probe(0.0, tilt, DEFAULT_MAX_RANGE_M);
    let range = 5.0 / tilt.to_radians().cos();
    close(
        p.column_ppm_m,
        0.1 * 3f64.sqrt() * 10000.0 + 2.0 * range,
        1e-9,
    );
}

#[test]
fn gaussian_through_centre_and_off_axis() {
    let s = scene(&format!(
        "{WALL_5M}[[gas]]\nkind = \"gaussian\"\ncenter = [2.0, 0.0, 0.0]\nsigma = [0.2, 0.2, 0.2]\npeak_ppm = 1000.0\n"
    ));
    // Along x through the centre: peak sigma sqrt(2 pi) (tails beyond 10 sigma negligible).
    let p = s.probe(0.0, 0.0, DEFAULT_MAX_RANGE_M);
    close(p.column_ppm_m, 1000.0 * 0.2 * ROOT_2PI + 2.0 * 5.0, 1e-9);
    // Panned by 5 deg: the line passes rho = 2 sin 5deg from the centre.
    let pan: f64 = 5.0;
    let rho = 2.0 * pan.to_radians().sin();
    let p = s.probe(pan, 0.0, DEFAULT_MAX_RANGE_M);
    let want = 1000.0 * (-rho * rho / (2.0 * 0.04)).exp() * 0.2 * ROOT_2PI
        + 2.0 * 5.0 / pan.to_radians().cos();
    close(p.column_ppm_m, want, 1e-6);
}

#[test]
fn anisotropic_gaussian_along_each_axis() {
    let s = scene(
        "[[gas]]\nkind = \"gaussian\"\ncenter = [0.0, 0.0, 0.0]\nsigma = [0.1, 0.3, 0.5]\npeak_ppm = 500.0\n",
    );
    for (dir, sigma) in [
        ([1.0, 0.0, 0.0], 0.1),
        ([0.0, 1.0, 0.0], 0.3),
        ([0.0, 0.0, 1.0], 0.5),
    ] {
        let origin = [-dir[0] * 10.0, -dir[1] * 10.0, -dir[2] * 10.0];
        let col = s.column_ppm_m(origin, dir, 20.0);
        close(col, 500.0 * sigma * ROOT_2PI + 2.0 * 20.0, 1e-9);
    }
}

#[test]
fn window_shows_nothing_in_range() {
    let s = scene(
        "[[plane]]\ncenter = [5.0, 0.0, 0.0]\nnormal = [-1.0, 0.0, 0.0]\nup = [0.0, 0.0, 1.0]\nsize = [4.0, 4.0]\nholes = [{ offset = [0.0, 0.0], size = [1.0, 1.0] }]\n",
    );
    let p = s.probe(0.0, 0.0, DEFAULT_MAX_RANGE_M);
    assert!(p.hit.is_none());
    close(p.column_ppm_m, 2.0 * 30.0, 1e-12);
    // Just outside the hole (0.5 m right of centre is -y): the wall.
    let pan = -(0.6f64 / 5.0).atan().to_degrees();
    let h = s
        .probe(pan, 0.0, DEFAULT_MAX_RANGE_M)
        .hit
        .expect("wall beside the hole");
    close(h.range_m, (25.0f64 + 0.36).sqrt(), 1e-12);
    close(h.normal.x, -1.0, 1e-12);
}

#[test]
fn hole_offsets_use_right_equals_up_cross_normal() {
    // right = up x normal = z x (-x) = -y, so offset [1, 0] is at y = -1.
    let s = scene(
        "[[plane]]\ncenter = [5.0, 0.0, 0.0]\nnormal = [-1.0, 0.0, 0.0]\nup = [0.0, 0.0, 1.0]\nsize = [6.0, 4.0]\nholes = [{ offset = [1.0, 0.5], size = [0.4, 0.4] }]\n",
    );
    assert!(s.cast([0.0, 0.0, 0.0], [5.0, -1.0, 0.5]).is_none());
    assert!(s.cast([0.0, 0.0, 0.0], [5.0, 1.0, 0.5]).is_some());
}

#[test]
fn pipe_outside_and_tube_inside_through_open_end() {
    let s = scene(
        "[[cylinder]]\nstart = [3.0, -2.0, 0.0]\nend = [3.0, 2.0, 0.0]\nradius = 0.1\n[[cylinder]]\nstart = [-2.0, 0.0, 0.0]\nend = [-6.0, 0.0, 0.0]\nradius = 0.5\n",
    );
    let h = s.probe(0.0, 0.0, 30.0).hit.expect("pipe");
    assert_eq!((h.kind, h.object), (HitKind::Cylinder, 0));
    close(h.range_m, 2.9, 1e-12);
    close(h.normal.x, -1.0, 1e-12);
    // Looking backwards (pan 180) and 10 deg up into the tube along -x from x=-2:
    // the beam enters the open end (z = 2 tan 10deg = 0.35 < 0.5) and meets the inside wall
    // where z = 0.5, i.e. at x = -0.5 / tan 10deg.
    let t = 10f64.to_radians();
    let h = s.probe(180.0, 10.0, 30.0).hit.expect("inside of the tube");
    assert_eq!((h.kind, h.object), (HitKind::Cylinder, 1));
    close(h.range_m, 0.5 / t.tan() / t.cos(), 1e-9);
    close(h.normal.z, -1.0, 1e-9); // inner wall faces the axis, i.e. the ray
                                   // Parallel to the axis, straight through the open tube: nothing.
    assert!(s.probe(180.0, 0.0, 30.0).hit.is_none());
}

#[test]
fn yawed_box_edge_and_face() {
    let s = scene("[[box]]\ncenter = [3.0, 0.0, 0.0]\nsize = [1.0, 1.0, 1.0]\nyaw_deg = 45.0\n");
    // Turned 45 deg, its vertical edge points at the head: x = 3 - sqrt(2)/2.
    let h = s.probe(0.0, 0.0, 30.0).hit.expect("box");
    assert_eq!(h.kind, HitKind::Box);
    close(h.range_m, 3.0 - 0.5f64.sqrt(), 1e-9);
    // Slightly to the left (+y) the beam meets the face whose normal is (-1, 1)/sqrt 2.
    let h = s.cast([0.0, 0.0, 0.0], [1.0, 0.05, 0.0]).expect("face");
    close(h.normal.x, -(0.5f64.sqrt()), 1e-9);
    close(h.normal.y, 0.5f64.sqrt(), 1e-9);
    // On the face x - y = 3 - sqrt(2)/2 ... the point satisfies (p - c) . n = 0.5.
    let rel = h.point - nalgebra::Vector3::new(3.0, 0.0, 0.0);
    close(-rel.dot(&h.normal), -0.5, 1e-9);
}

#[test]
fn beam_dir_follows_the_contract_with_yaw() {
    let s = Scene::from_toml_str(
        "name = \"y\"\n[head]\nposition = [1.0, 2.0, 3.0]\nyaw_deg = 90.0\n[inspection]\npan_deg = [-10.0, 10.0]\ntilt_deg = [-5.0, 5.0]\n",
        "y.toml",
    )
    .unwrap();
    assert_eq!(s.inspection.ambient_ppm, 1.9);
    let d = s.beam_dir(0.0, 0.0);
    assert!((d.x).abs() < 1e-12 && (d.y - 1.0).abs() < 1e-12);
    let (p, t) = (30f64.to_radians(), 20f64.to_radians());
    let d = s.beam_dir(30.0, 20.0);
    // Rz(90) (ct cp, ct sp, st) = (-ct sp, ct cp, st)
    close(d.x, -t.cos() * p.sin(), 1e-12);
    close(d.y, t.cos() * p.cos(), 1e-12);
    close(d.z, t.sin(), 1e-12);
}

#[test]
fn paper_lab_is_a_lab_test() {
    let s = Scene::paper_lab();
    assert_eq!(s.name, "paper-lab");
    assert_eq!(s.inspection.pan_deg, [-25.0, 25.0]);
    let file = Scene::load(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/scenes/paper-lab.toml"
    ))
    .unwrap();
    assert_eq!(file, s);
    // The sample cell gives > 1000 ppm m through its centre.
    let cell = s.gas[0].center();
    let rel = cell - s.head.position;
    let pan = rel.y.atan2(rel.x).to_degrees();
    let tilt = (rel.z / rel.xy().norm()).atan().to_degrees();
    let p = s.probe(pan, tilt, DEFAULT_MAX_RANGE_M);
    assert!(p.column_ppm_m > 1000.0, "{}", p.column_ppm_m);
    assert!(p.hit.is_some());
    // Through the window (y 0.7..1.9, z 1.8..2.8 at x = 4.5): nothing within 30 m.
    let pan = (1.3f64 / 4.5).atan().to_degrees();
    let tilt = (1.3f64 / (4.5f64.powi(2) + 1.3f64.powi(2)).sqrt())
        .atan()
        .to_degrees();
    let p = s.probe(pan, tilt, DEFAULT_MAX_RANGE_M);
    assert!(p.hit.is_none(), "{:?}", p.hit);
    // Pipes, boxes and planes are all visible inside the aperture.
    let mut kinds = std::collections::HashSet::new();
    for pan in (-25..=25).step_by(1) {
        for tilt in (-25..=25).step_by(1) {
            if let Some(h) = s.probe(f64::from(pan), f64::from(tilt), 30.0).hit {
                kinds.insert(h.kind);
            }
        }
    }
    assert_eq!(kinds.len(), 3);
}

#[test]
fn shipped_scenes_load() {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/scenes");
    let mut n = 0;
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            Scene::load(&path).unwrap_or_else(|e| panic!("{e}"));
            n += 1;
        }
    }
    assert!(n >= 3, "only {n} scenes");
}

fn load_err(text: &str) -> SceneError {
    Scene::from_toml_str(text, "bad.toml").unwrap_err()
}

const HEADER: &str = "name = \"b\"\n[head]\nposition = [0.0, 0.0, 1.0]\n[inspection]\npan_deg = [-1.0, 1.0]\ntilt_deg = [-1.0, 1.0]\n";

#[test]
fn errors_name_file_key_and_line() {
    let e = load_err(&format!(
        "{HEADER}[[cylinder]]\nstart = [0.0, 0.0, 0.0]\nend = [1.0, 0.0, 0.0]\nradius = -0.1\n"
    ));
    match &e {
        SceneError::Invalid {
            file, line, key, ..
        } => {
            assert_eq!(
                (file.as_str(), *line, key.as_str()),
                ("bad.toml", 10, "cylinder[0].radius")
            );
        }
        other => panic!("{other:?}"),
    }
    assert!(
        e.to_string()
            .starts_with("bad.toml:10: key `cylinder[0].radius`"),
        "{e}"
    );

    let e = load_err(&format!("{HEADER}[[box]]\ncentre = [0.0, 0.0, 0.0]\n"));
    match &e {
        SceneError::Parse { line, key, .. } => {
            assert_eq!((*line, key.as_deref()), (8, Some("centre")))
        }
        other => panic!("{other:?}"),
    }
    let e = load_err(&format!("{HEADER}[[plane]]\ncenter = [0.0, 0.0, 0.0]\nnormal = [0.0, 0.0, 0.0]\nup = [0.0, 0.0, 1.0]\nsize = [1.0, 1.0]\n"));
    assert!(
        matches!(&e, SceneError::Invalid { line: 9, key, .. } if key == "plane[0].normal"),
        "{e:?}"
    );
    let e = load_err(&format!("{HEADER}[[plane]]\ncenter = [0.0, 0.0, 0.0]\nnormal = [1.0, 0.0, 0.0]\nup = [2.0, 0.0, 0.0]\nsize = [1.0, 1.0]\n"));
    assert!(
        matches!(&e, SceneError::Invalid { line: 10, key, .. } if key == "plane[0].up"),
        "{e:?}"
    );
    let e = load_err(&format!("{HEADER}[[plane]]\ncenter = [0.0, 0.0, 0.0]\nnormal = [1.0, 0.0, 0.0]\nup = [0.0, 0.0, 1.0]\nsize = [1.0, 1.0]\nholes = [{{ offset = [0.4, 0.0], size = [0.4, 0.4] }}]\n"));
    assert!(
        matches!(&e, SceneError::Invalid { line: 12, key, .. } if key == "plane[0].holes[0]"),
        "{e:?}"
    );
    let e = load_err(&format!("{HEADER}[[gas]]\nkind = \"gaussian\"\ncenter = [0.0, 0.0, 0.0]\nsigma = [0.1, 0.0, 0.1]\npeak_ppm = 1.0\n"));
    assert!(
        matches!(&e, SceneError::Invalid { line: 10, key, .. } if key == "gas[0].sigma"),
        "{e:?}"
    );
    let e = load_err(&format!(
        "{HEADER}[[gas]]\nkind = \"cloud\"\ncenter = [0.0, 0.0, 0.0]\n"
    ));
    assert!(
        matches!(&e, SceneError::Invalid { line: 8, key, .. } if key == "gas[0].kind"),
        "{e:?}"
    );
    let e = load_err(&format!(
        "{HEADER}[[gas]]\nkind = \"sphere\"\ncenter = [0.0, 0.0, 0.0]\nradius = 0.1\n"
    ));
    assert!(
        matches!(&e, SceneError::Invalid { key, .. } if key == "gas[0].ppm"),
        "{e:?}"
    );
    let e = load_err("name = \"b\"\n[head]\nposition = [0.0, \"x\", 1.0]\n");
    assert!(matches!(&e, SceneError::Parse { line: 3, .. }), "{e:?}");
    let e = load_err(&HEADER.replace("pan_deg = [-1.0, 1.0]", "pan_deg = [1.0, -1.0]"));
    assert!(
        matches!(&e, SceneError::Invalid { line: 5, key, .. } if key == "inspection.pan_deg"),
        "{e:?}"
    );
    assert!(matches!(
        Scene::load("/nonexistent/x.toml"),
        Err(SceneError::Io { .. })
    ));
}

#[test]
fn sizes_are_bounded() {
    use apache_hil_sim::scene::{MAX_HOLES, MAX_OBJECTS, MAX_SCENE_BYTES};
    let box_ = "[[box]]\ncenter = [3.0, 0.0, 1.0]\nsize = [0.1, 0.1, 0.1]\n";
    let at_limit = format!("{HEADER}{}", box_.repeat(MAX_OBJECTS));
    assert_eq!(
        Scene::from_toml_str(&at_limit, "ok.toml")
            .unwrap()
            .boxes
            .len(),
        MAX_OBJECTS
    );
    let e = load_err(&format!("{HEADER}{}", box_.repeat(MAX_OBJECTS + 1)));
    assert!(
        matches!(&e, SceneError::TooLarge { file, what } if file == "bad.toml" && what.contains("[[box]]")),
        "{e:?}"
    );
    let hole = "{ offset = [0.0, 0.0], size = [0.01, 0.01] }, ";
    let plane = |n: usize| {
        format!(
            "{HEADER}[[plane]]\ncenter = [3.0, 0.0, 1.0]\nnormal = [-1.0, 0.0, 0.0]\nup = [0.0, 0.0, 1.0]\nsize = [2.0, 2.0]\nholes = [{}]\n",
            hole.repeat(n)
        )
    };
    assert!(Scene::from_toml_str(&plane(MAX_HOLES), "ok.toml").is_ok());
    let e = load_err(&plane(MAX_HOLES + 1));
    assert!(
        matches!(&e, SceneError::TooLarge { what, .. } if what.contains("plane[0].holes")),
        "{e:?}"
    );
    // A file past the byte limit is refused before it is parsed (a comment is enough).
    let big = format!("{HEADER}#{}\n", "x".repeat(MAX_SCENE_BYTES as usize));
    assert!(matches!(load_err(&big), SceneError::TooLarge { .. }));
    let path = std::env::temp_dir().join(format!("big-scene-{}.toml", std::process::id()));
    std::fs::write(&path, &big).unwrap();
    let e = Scene::load(&path).unwrap_err();
    std::fs::remove_file(&path).ok();
    assert!(matches!(e, SceneError::TooLarge { .. }), "{e:?}");
}
