//! Calibration files: intrinsics from ROS CameraInfo (echoed by ROS 1 or ROS 2), the
//! `camera_calibration` ost.yaml, OpenCV FileStorage or a Kalibr camchain, and extrinsics
//! as a 4x4 matrix, R/T or a ROS TF (docs/contracts.md "Images and calibration").
//!
//! OpenCV writes `%YAML:1.0` (not a valid YAML directive) and `!!opencv-matrix` tags; we drop
//! the directive line before parsing and unwrap tagged values after parsing, so a tag inside
//! a quoted string is never touched. Numbers OpenCV writes as `.Nan`/`.Inf` or quoted are
//! accepted wherever a number is expected. Nothing here panics on any input.

use std::path::Path;

use nalgebra::Matrix4;
use serde_norway::Value;
use thiserror::Error;

use super::camera::{CameraError, CameraModel, Distortion, UndistortOptions, MAX_IMAGE_SIDE};

/// Errors while reading calibration files.
#[derive(Debug, Error)]
pub enum CalibError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// File that failed.
        path: String,
        /// Underlying error.
        source: std::io::Error,
    },
    /// The text is not YAML.
    #[error("{context}: YAML syntax: {source}")]
    Yaml {
        /// File (or `"<string>"`).
        context: String,
        /// Parser error.
        source: serde_norway::Error,
    },
    /// A required key is missing.
    #[error("{context}: missing key `{key}`")]
    MissingKey {
        /// File (or `"<string>"`).
        context: String,
        /// Key.
        key: String,
    },
    /// A key has a value of the wrong shape.
    #[error("{context}: key `{key}`: {message}")]
    BadValue {
        /// File (or `"<string>"`).
        context: String,
        /// Key.
        key: String,
        /// What is wrong.
        message: String,
    },
    /// The file is larger, or nests deeper, than any calibration file does (a corrupt or
    /// hostile file: the YAML parser's time grows with the nesting).
    #[error("{context}: {what}")]
    TooLarge {
        /// File (or `"<string>"`).
        context: String,
        /// What is too large.
        what: String,
    },
    /// The keys match no calibration layout this reader knows.
    #[error("{context}: not a calibration layout this reader knows; expected {expected}; found keys: {found}")]
    UnknownLayout {
        /// File (or `"<string>"`).
        context: String,
        /// The layouts and keys looked for.
        expected: &'static str,
        /// The file's top-level keys.
        found: String,
    },
    /// The values parse but do not describe a camera.
    #[error("{context}: {source}")]
    Camera {
        /// File (or `"<string>"`).
        context: String,
        /// Camera-model error.
        source: CameraError,
    },
}

/// Largest calibration file read, bytes (real ones are a few kB).
pub const MAX_CALIB_BYTES: usize = 1 << 20;

/// Deepest nesting of mappings and sequences accepted (real files nest two or three deep).
pub const MAX_CALIB_NESTING: usize = 32;

/// How deep `text` nests: block levels by indentation and `- ` items, plus flow levels
/// (`[`, `{`) outside quotes. A linear scan, so a hostile file is refused before the
/// parser spends time on it.
fn nesting_depth(text: &str) -> usize {
    let mut max = 0;
    let mut indents: Vec<usize> = Vec::new();
    let mut flow = 0usize;
    for line in text.lines() {
        let body = line.trim_start();
        if flow == 0 && (body.is_empty() || body.starts_with('#')) {
            continue;
        }
        let indent = line.len() - body.len();
        if flow == 0 {
            while indents.last().is_some_and(|&i| i >= indent) {
                indents.pop();
            }
            indents.push(indent);
        }
        let mut dashes = 0;
        let mut rest = body;
        while let Some(r) = rest.strip_prefix("- ") {
            dashes += 1;
            rest = r.trim_start();
        }
        let (mut quote, mut line_max) = (None, flow);
        for c in rest.chars() {
            match (quote, c) {
                (None, '\'' | '"') => quote = Some(c),
                (Some(q), c) if c == q => quote = None,
                (None, '#') => break,
                (None, '[' | '{') => {
                    flow += 1;
                    line_max = line_max.max(flow);
                }
                (None, ']' | '}') => flow = flow.saturating_sub(1),
                _ => {}
            }
        }
        max = max.max(indents.len() + dashes + line_max);
    }
    max
}

/// Parses YAML that may be OpenCV FileStorage flavoured.
fn parse_yaml(text: &str, context: &str) -> Result<Value, CalibError> {
    let too_large = |what: String| CalibError::TooLarge {
        context: context.to_string(),
        what,
    };
    if text.len() > MAX_CALIB_BYTES {
        return Err(too_large(format!(
            "{} bytes is above the limit of {MAX_CALIB_BYTES}",
            text.len()
        )));
    }
    let depth = nesting_depth(text);
    if depth > MAX_CALIB_NESTING {
        return Err(too_large(format!(
            "nests {depth} levels deep, above the limit of {MAX_CALIB_NESTING}"
        )));
    }
    // Only the directive line goes; everything else is parsed as written. `ros2 topic echo`
    // separates messages by `---`: the first document is the calibration.
    let mut started = false;
    let mut kept = Vec::new();
    for l in text.lines() {
        let t = l.trim_end();
        if t.trim_start().starts_with("%YAML") {
            kept.push("");
            continue;
        }
        if t == "---" || t == "..." {
            if started {
                break;
            }
            kept.push("");
            continue;
        }
        if !t.trim().is_empty() && !t.trim_start().starts_with('#') {
            started = true;
        }
        kept.push(l);
    }
    let cleaned = kept.join("\n");
    let v: Value = serde_norway::from_str(&cleaned).map_err(|source| CalibError::Yaml {
        context: context.to_string(),
        source,
    })?;
    Ok(untag(v))
}

/// Replaces every tagged value (`!!opencv-matrix {...}`) by its content.
fn untag(v: Value) -> Value {
    match v {
        Value::Tagged(t) => untag(t.value),
        Value::Mapping(m) => Value::Mapping(m.into_iter().map(|(k, v)| (k, untag(v))).collect()),
        Value::Sequence(s) => Value::Sequence(s.into_iter().map(untag).collect()),
        other => other,
    }
}

fn number(v: &Value) -> Option<f64> {
    match v {
        Value::Number(n) => n.as_f64(),
        Value::String(s) => {
            let t = s.trim();
            match t.to_ascii_lowercase().as_str() {
                ".nan" => Some(f64::NAN),
                ".inf" | "+.inf" => Some(f64::INFINITY),
                "-.inf" => Some(f64::NEG_INFINITY),
                _ => t.parse().ok(),
            }
        }
        _ => None,
    }
}

/// A matrix value: `{rows, cols, data}` (opencv-matrix or ROS), a flat list, or a list of
/// rows. Returns (rows, cols, row-major data); flat lists report rows = 0.
fn matrix(v: &Value, key: &str, context: &str) -> Result<(usize, usize, Vec<f64>), CalibError> {
    let bad = |message: String| CalibError::BadValue {
        context: context.to_string(),
        key: key.to_string(),
        message,
    };
    let list = |v: &Value| -> Result<Vec<f64>, CalibError> {
        let seq = v
            .as_sequence()
            .ok_or_else(|| bad("expected a list of numbers".into()))?;
        seq.iter()
            .map(|x| number(x).ok_or_else(|| bad(format!("not a number: {x:?}"))))
            .collect()
    };
    match v {
        Value::Mapping(m) => {
            let data = m
                .get("data")
                .ok_or_else(|| bad("matrix without `data`".into()))?;
            let data = list(data)?;
            let dim = |k: &str| -> Result<Option<usize>, CalibError> {
                match m.get(k) {
                    None => Ok(None),
                    Some(x) => number(x)
                        .filter(|n| *n >= 0.0 && n.fract() == 0.0)
                        .map(|n| Some(n as usize))
                        .ok_or_else(|| bad(format!("`{k}` is not a count"))),
                }
            };
            let (rows, cols) = (dim("rows")?, dim("cols")?);
            if let (Some(r), Some(c)) = (rows, cols) {
                // Checked: `rows`/`cols` come from the file and their product can wrap.
                if r.checked_mul(c) != Some(data.len()) {
                    return Err(bad(format!(
                        "rows x cols = {r}x{c} but data has {} entries",
                        data.len()
                    )));
                }
                Ok((r, c, data))
            } else {
                Ok((0, data.len(), data))
            }
        }
        Value::Sequence(s) if s.iter().all(|x| x.is_sequence()) && !s.is_empty() => {
            let rows: Vec<Vec<f64>> = s.iter().map(list).collect::<Result<_, _>>()?;
            let c = rows[0].len();
            if rows.iter().any(|r| r.len() != c) {
                return Err(bad("rows of different lengths".into()));
            }
            Ok((rows.len(), c, rows.concat()))
        }
        Value::Sequence(_) => {
            let d = list(v)?;
            Ok((0, d.len(), d))
        }
        _ => Err(bad("expected a matrix".into())),
    }
}

fn get<'a>(root: &'a Value, key: &str, context: &str) -> Result<&'a Value, CalibError> {
    root.get(key).ok_or_else(|| CalibError::MissingKey {
        context: context.to_string(),
        key: key.to_string(),
    })
}

/// An image side: a whole number in `1..=MAX_IMAGE_SIDE`, checked before any buffer of
/// that size exists (the product is checked by the camera's validation).
fn dimension(root: &Value, key: &str, context: &str) -> Result<u32, CalibError> {
    let v = get(root, key, context)?;
    let bad = |message: String| CalibError::BadValue {
        context: context.to_string(),
        key: key.to_string(),
        message,
    };
    let n = number(v)
        .filter(|n| *n >= 1.0 && n.fract() == 0.0)
        .ok_or_else(|| bad(format!("expected a positive integer, got {v:?}")))?;
    if n > f64::from(MAX_IMAGE_SIDE) {
        return Err(bad(format!(
            "{n} pixels is above the limit of {MAX_IMAGE_SIDE}"
        )));
    }
    Ok(n as u32)
}

/// What [`CalibError::UnknownLayout`] lists.
const CAMERA_LAYOUTS: &str = "ROS CameraInfo as echoed (`width`, `height`, `K`/`k`, `D`/`d`, `distortion_model`; `R`/`r`, `P`/`p` optional), camera_calibration ost.yaml or OpenCV FileStorage (`image_width`, `image_height`, `camera_matrix`/`K`/`cameraMatrix`, `distortion_coefficients`/`dist_coeffs`/`distCoeffs`/`D`, optional `distortion_model`), or a Kalibr camchain (`cam0` with `intrinsics`, `resolution`, `distortion_model`, `distortion_coeffs`)";

/// The first of `keys` present in `root`.
fn get_any<'a>(
    root: &'a Value,
    keys: &[&'static str],
    context: &str,
) -> Result<(&'static str, &'a Value), CalibError> {
    keys.iter()
        .find_map(|&k| root.get(k).map(|v| (k, v)))
        .ok_or_else(|| CalibError::MissingKey {
            context: context.to_string(),
            key: keys.join("` or `"),
        })
}

fn top_keys(root: &Value) -> String {
    root.as_mapping()
        .map(|m| {
            m.keys()
                .map(|k| k.as_str().map_or_else(|| format!("{k:?}"), str::to_string))
                .collect::<Vec<_>>()
                .join(", ")
        })
        .unwrap_or_default()
}

/// The intrinsics' parts, however the file spells them.
struct Intrinsics {
    width: u32,
    height: u32,
    k: Vec<f64>,
    k_key: &'static str,
    model: Option<String>,
    dist: Vec<f64>,
}

/// ROS CameraInfo, ost.yaml, OpenCV FileStorage: a 3x3 `K` and a coefficient list.
fn pinhole_layout(root: &Value, ros: bool, context: &str) -> Result<Intrinsics, CalibError> {
    let (wk, hk): (&[&str], &[&str]) = if ros {
        (&["width"], &["height"])
    } else {
        (&["image_width"], &["image_height"])
    };
    let width = dimension(root, get_any(root, wk, context)?.0, context)?;
    let height = dimension(root, get_any(root, hk, context)?.0, context)?;
    let k_keys: &[&str] = if ros {
        &["K", "k"]
    } else {
        &["camera_matrix", "K", "cameraMatrix"]
    };
    let (k_key, kv) = get_any(root, k_keys, context)?;
    let (_, _, k) = matrix(kv, k_key, context)?;
    let d_keys: &[&str] = &[
        "distortion_coefficients",
        "dist_coeffs",
        "distCoeffs",
        "D",
        "d",
    ];
    let dist = match get_any(root, d_keys, context) {
        Ok((key, v)) => matrix(v, key, context)?.2,
        Err(_) => Vec::new(),
    };
    // R and P are read only to check their shape: the head works on raw images, so K and
    // D describe them; a rectified stream would need P instead.
    for (keys, n) in [(["R", "r"], 9), (["P", "p"], 12)] {
        if let Ok((key, v)) = get_any(root, &keys, context) {
            let (_, _, m) = matrix(v, key, context)?;
            if !m.is_empty() && m.len() != n {
                return Err(CalibError::BadValue {
                    context: context.to_string(),
                    key: key.into(),
                    message: format!("expected {n} entries, got {}", m.len()),
                });
            }
        }
    }
    Ok(Intrinsics {
        width,
        height,
        k,
        k_key,
        model: root
            .get("distortion_model")
            .and_then(Value::as_str)
            .map(str::to_string),
        dist,
    })
}

/// A Kalibr camchain: the first camera (`cam0`), pinhole projection.
fn kalibr_layout(cam: &Value, context: &str) -> Result<Intrinsics, CalibError> {
    let bad = |key: &str, message: String| CalibError::BadValue {
        context: context.to_string(),
        key: key.to_string(),
        message,
    };
    if let Some(m) = cam.get("camera_model").and_then(Value::as_str) {
        if m.trim() != "pinhole" {
            return Err(bad(
                "camera_model",
                format!("`{m}` is not supported (pinhole only)"),
            ));
        }
    }
    let (_, _, i) = matrix(get(cam, "intrinsics", context)?, "intrinsics", context)?;
    let [fx, fy, cx, cy] = i[..] else {
        return Err(bad(
            "intrinsics",
            format!("expected [fu, fv, pu, pv], got {} entries", i.len()),
        ));
    };
    let (_, _, r) = matrix(get(cam, "resolution", context)?, "resolution", context)?;
    let side = |v: f64| -> Result<u32, CalibError> {
        if v >= 1.0 && v.fract() == 0.0 && v <= f64::from(MAX_IMAGE_SIDE) {
            Ok(v as u32)
        } else {
            Err(bad(
                "resolution",
                format!("{v} is not a side of at most {MAX_IMAGE_SIDE} pixels"),
            ))
        }
    };
    let [w, h] = r[..] else {
        return Err(bad(
            "resolution",
            format!("expected [width, height], got {} entries", r.len()),
        ));
    };
    let dist = match cam.get("distortion_coeffs") {
        Some(v) => matrix(v, "distortion_coeffs", context)?.2,
        None => Vec::new(),
    };
    Ok(Intrinsics {
        width: side(w)?,
        height: side(h)?,
        k: vec![fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
        k_key: "intrinsics",
        model: cam
            .get("distortion_model")
            .and_then(Value::as_str)
            .map(str::to_string),
        dist,
    })
}

/// Reads intrinsics from YAML text: ROS 1 / ROS 2 CameraInfo as `rostopic echo` /
/// `ros2 topic echo` print it, the `camera_calibration` ost.yaml, OpenCV FileStorage
/// (`camera_matrix`, `K` or `cameraMatrix`) or a Kalibr camchain (`cam0`); distortion
/// plumb_bob, rational_polynomial or equidistant (docs/contracts.md).
///
/// ```
/// use apache_analysis::fusion::calib::camera_from_yaml_str;
/// let echo = "height: 480\nwidth: 640\ndistortion_model: plumb_bob\nD: [0.1, 0.0, 0.0, 0.0, 0.0]\nK: [500.0, 0.0, 319.5, 0.0, 500.0, 239.5, 0.0, 0.0, 1.0]\n";
/// let cam = camera_from_yaml_str(echo, "camera_info").unwrap();
/// assert_eq!((cam.width, cam.fx, cam.distortion.k1), (640, 500.0, 0.1));
/// ```
pub fn camera_from_yaml_str(text: &str, context: &str) -> Result<CameraModel, CalibError> {
    let root = parse_yaml(text, context)?;
    if !root.is_mapping() {
        return Err(CalibError::BadValue {
            context: context.to_string(),
            key: "<root>".into(),
            message: "expected a mapping".into(),
        });
    }
    let has = |k: &str| root.get(k).is_some();
    let kalibr = root
        .as_mapping()
        .and_then(|m| {
            m.iter()
                .filter(|(k, _)| k.as_str().is_some_and(|k| k.starts_with("cam")))
                .map(|(_, v)| v)
                .find(|v| v.get("intrinsics").is_some())
        })
        .or_else(|| has("intrinsics").then_some(&root));
    let parts = if [
        "image_width",
        "image_height",
        "camera_matrix",
        "cameraMatrix",
    ]
    .iter()
    .any(|k| has(k))
    {
        pinhole_layout(&root, false, context)?
    } else if ["width", "height", "K", "k"].iter().any(|k| has(k)) {
        pinhole_layout(&root, true, context)?
    } else if let Some(cam) = kalibr {
        kalibr_layout(cam, context)?
    } else {
        return Err(CalibError::UnknownLayout {
            context: context.to_string(),
            expected: CAMERA_LAYOUTS,
            found: top_keys(&root),
        });
    };
    let k = &parts.k;
    if k.len() != 9 {
        return Err(CalibError::BadValue {
            context: context.to_string(),
            key: parts.k_key.into(),
            message: format!("expected 9 entries, got {}", k.len()),
        });
    }
    if k[3] != 0.0 || k[6] != 0.0 || k[7] != 0.0 || (k[8] - 1.0).abs() > 1e-9 {
        return Err(CalibError::BadValue {
            context: context.to_string(),
            key: parts.k_key.into(),
            message: "not an upper-triangular camera matrix with K[2][2] = 1".into(),
        });
    }
    let distortion = Distortion::from_model(parts.model.as_deref().unwrap_or(""), &parts.dist)
        .map_err(|source| CalibError::Camera {
            context: context.to_string(),
            source,
        })?;
    let cam = CameraModel {
        width: parts.width,
        height: parts.height,
        fx: k[0],
        fy: k[4],
        cx: k[2],
        cy: k[5],
        skew: k[1],
        distortion,
        undistort_options: UndistortOptions::default(),
    };
    cam.validate().map_err(|source| CalibError::Camera {
        context: context.to_string(),
        source,
    })?;
    Ok(cam)
}

fn read(path: &Path) -> Result<String, CalibError> {
    let io = |source| CalibError::Io {
        path: path.display().to_string(),
        source,
    };
    // Refused before it is read: a calibration file is a few kB.
    let len = std::fs::metadata(path).map_err(io)?.len();
    if len > MAX_CALIB_BYTES as u64 {
        return Err(CalibError::TooLarge {
            context: path.display().to_string(),
            what: format!("{len} bytes is above the limit of {MAX_CALIB_BYTES}"),
        });
    }
    std::fs::read_to_string(path).map_err(io)
}

/// Reads intrinsics from a YAML file.
pub fn load_camera(path: &Path) -> Result<CameraModel, CalibError> {
    camera_from_yaml_str(&read(path)?, &path.display().to_string())
}

/// Reads `T_thermal_depth` (depth-camera points to thermal-camera points) from YAML text in
/// the forms [`rigid_from_yaml_str`] takes, and checks it is a rigid transform.
pub fn extrinsics_from_yaml_str(text: &str, context: &str) -> Result<Matrix4<f64>, CalibError> {
    rigid_from_yaml_str(text, "T_thermal_depth", context)
}

/// Reads the rigid transform under `key` (e.g. `T_head_depth` of a hil-sim pose file) in
/// any of the forms the field writes:
/// - a 4x4 matrix (opencv-matrix, a row-major list of 16, or 4 rows of 4);
/// - `R` (3x3) and `T` (3), as OpenCV's `stereoCalibrate` files hold them;
/// - a ROS TF: `translation: {x, y, z}` and `rotation: {x, y, z, w}` (a
///   `geometry_msgs/Transform`, also nested under `transform:` as `TransformStamped`
///   echoes it).
///
/// Without `key`, the file's top level is read in the last two forms, and a Kalibr
/// camchain's `cam1.T_cn_cnm1` (camera 0 to camera 1) is taken.
///
/// ```
/// use apache_analysis::fusion::calib::rigid_from_yaml_str;
/// let tf = "transform:\n  translation: {x: 0.05, y: 0.0, z: 0.0}\n  rotation: {x: 0.0, y: 0.0, z: 0.0, w: 1.0}\n";
/// let t = rigid_from_yaml_str(tf, "T_thermal_depth", "tf").unwrap();
/// assert_eq!(t[(0, 3)], 0.05);
/// ```
pub fn rigid_from_yaml_str(
    text: &str,
    key: &str,
    context: &str,
) -> Result<Matrix4<f64>, CalibError> {
    let root = parse_yaml(text, context)?;
    let (v, name) = match root.get(key) {
        Some(v) => (v, key.to_string()),
        None => {
            let kalibr = root.get("cam1").and_then(|c| c.get("T_cn_cnm1"));
            if let Some(v) = kalibr {
                (v, "cam1.T_cn_cnm1".to_string())
            } else if is_rt(&root) || is_tf(&root) {
                (&root, key.to_string())
            } else {
                return Err(CalibError::MissingKey {
                    context: context.to_string(),
                    key: format!(
                        "{key}` (a 4x4 matrix, `R` + `T`, or a TF `translation` + `rotation`), top-level `R` + `T`, `transform`, or a Kalibr `cam1.T_cn_cnm1"
                    ),
                });
            }
        }
    };
    rigid_value(v, &name, context)
}

fn is_rt(v: &Value) -> bool {
    v.get("R").is_some() && (v.get("T").is_some() || v.get("t").is_some())
}

fn is_tf(v: &Value) -> bool {
    v.get("transform").is_some() || (v.get("translation").is_some() && v.get("rotation").is_some())
}

/// Three or four numbers from `{x, y, z[, w]}` or a list.
fn vector(v: &Value, key: &str, names: &[&str], context: &str) -> Result<Vec<f64>, CalibError> {
    let bad = |message: String| CalibError::BadValue {
        context: context.to_string(),
        key: key.to_string(),
        message,
    };
    let out: Vec<f64> = if v.is_mapping() {
        names
            .iter()
            .map(|n| {
                v.get(*n)
                    .and_then(number)
                    .ok_or_else(|| bad(format!("missing number `{n}`")))
            })
            .collect::<Result<_, _>>()?
    } else {
        matrix(v, key, context)?.2
    };
    if out.len() != names.len() {
        return Err(bad(format!(
            "expected {} numbers ({}), got {}",
            names.len(),
            names.join(", "),
            out.len()
        )));
    }
    Ok(out)
}

fn rigid_value(v: &Value, key: &str, context: &str) -> Result<Matrix4<f64>, CalibError> {
    let bad = |message: String| CalibError::BadValue {
        context: context.to_string(),
        key: key.to_string(),
        message,
    };
    let t = if let Some(inner) = v.get("transform") {
        return rigid_value(inner, &format!("{key}.transform"), context);
    } else if is_tf(v) {
        let tr = vector(
            get(v, "translation", context)?,
            "translation",
            &["x", "y", "z"],
            context,
        )?;
        let q = vector(
            get(v, "rotation", context)?,
            "rotation",
            &["x", "y", "z", "w"],
            context,
        )?;
        let n = q.iter().map(|c| c * c).sum::<f64>().sqrt();
        if !n.is_finite() || (n - 1.0).abs() > 1e-3 {
            return Err(bad(format!("rotation quaternion has norm {n}, not 1")));
        }
        let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            q[3], q[0], q[1], q[2],
        ));
        let mut m = q.to_homogeneous();
        m[(0, 3)] = tr[0];
        m[(1, 3)] = tr[1];
        m[(2, 3)] = tr[2];
        m
    } else if is_rt(v) {
        let (_, _, r) = matrix(get(v, "R", context)?, "R", context)?;
        let tk = if v.get("T").is_some() { "T" } else { "t" };
        let (_, _, tr) = matrix(get(v, tk, context)?, tk, context)?;
        if r.len() != 9 || tr.len() != 3 {
            return Err(bad(format!(
                "expected R with 9 entries and {tk} with 3, got {} and {}",
                r.len(),
                tr.len()
            )));
        }
        Matrix4::new(
            r[0], r[1], r[2], tr[0], r[3], r[4], r[5], tr[1], r[6], r[7], r[8], tr[2], 0.0, 0.0,
            0.0, 1.0,
        )
    } else {
        let (r, c, d) = matrix(v, key, context)?;
        if d.len() != 16 || !(r == 0 || (r == 4 && c == 4)) {
            return Err(bad(format!(
                "expected a 4x4 matrix, got {} entries",
                d.len()
            )));
        }
        Matrix4::from_row_slice(&d)
    };
    if t.iter().any(|v| !v.is_finite()) {
        return Err(bad("non-finite entry".into()));
    }
    rigid_check(&t).map_err(bad)?;
    Ok(t)
}

/// Checks that `t` is a rotation plus translation with last row `[0, 0, 0, 1]`.
pub fn rigid_check(t: &Matrix4<f64>) -> Result<(), String> {
    let last = [t[(3, 0)], t[(3, 1)], t[(3, 2)], t[(3, 3)]];
    if (last[0].abs() + last[1].abs() + last[2].abs() + (last[3] - 1.0).abs()) > 1e-6 {
        return Err(format!("last row must be [0, 0, 0, 1], got {last:?}"));
    }
    let r = t.fixed_view::<3, 3>(0, 0).into_owned();
    let err = (r.transpose() * r - nalgebra::Matrix3::identity()).amax();
    if err > 1e-3 || r.determinant() < 0.0 {
        return Err(format!(
            "rotation part is not a rotation (|RᵀR − I| = {err:.2e}, det = {:.4})",
            r.determinant()
        ));
    }
    Ok(())
}

/// Reads `T_thermal_depth` from a YAML file.
pub fn load_extrinsics(path: &Path) -> Result<Matrix4<f64>, CalibError> {
    extrinsics_from_yaml_str(&read(path)?, &path.display().to_string())
}

/// Reads the rigid transform under `key` from a YAML file.
pub fn load_rigid(path: &Path, key: &str) -> Result<Matrix4<f64>, CalibError> {
    rigid_from_yaml_str(&read(path)?, key, &path.display().to_string())
}

/// The line OpenCV FileStorage YAML files start with, and the document start.
pub const OPENCV_YAML_HEADER: &str = "%YAML:1.0\n---\n";

/// Formats a number as OpenCV does (`3.8e+02`): a mantissa with a dot and a signed exponent,
/// which YAML 1.1 readers (PyYAML) also take as a float; 17 digits so it round-trips.
pub fn opencv_number(f: f64) -> String {
    if !f.is_finite() {
        return if f.is_nan() {
            ".Nan".into()
        } else if f > 0.0 {
            ".Inf".into()
        } else {
            "-.Inf".into()
        };
    }
    let s = format!("{f:.16e}");
    match s.split_once('e') {
        Some((m, e)) => {
            let exp: i32 = e.parse().unwrap_or(0);
            format!("{m}e{exp:+03}")
        }
        None => s,
    }
}

/// Writes a camera as OpenCV FileStorage YAML (what `cv::FileStorage` writes), with its
/// `distortion_model` and that model's coefficients (5 for plumb_bob).
pub fn camera_to_opencv_yaml(cam: &CameraModel) -> String {
    let d = cam.distortion.coefficients();
    format!(
        "%YAML:1.0\n---\nimage_width: {}\nimage_height: {}\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ {}, {}, {}, 0., {}, {}, 0., 0., 1. ]\ndistortion_model: {}\ndistortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: {}\n   dt: d\n   data: [ {} ]\n",
        cam.width,
        cam.height,
        opencv_number(cam.fx),
        opencv_number(cam.skew),
        opencv_number(cam.cx),
        opencv_number(cam.fy),
        opencv_number(cam.cy),
        cam.distortion.model.name(),
        d.len(),
        d.iter().map(|&c| opencv_number(c)).collect::<Vec<_>>().join(", ")
    )
}

/// Writes extrinsics as OpenCV FileStorage YAML with `T_thermal_depth`.
pub fn extrinsics_to_opencv_yaml(t: &Matrix4<f64>) -> String {
    format!(
        "{OPENCV_YAML_HEADER}{}",
        rigid_to_opencv_yaml_entry("T_thermal_depth", t)
    )
}

/// One `key: !!opencv-matrix` entry of a 4x4 transform, without the file header, for files
/// that hold several (a view's pose file); [`rigid_from_yaml_str`] reads it back.
///
/// ```
/// use apache_analysis::fusion::calib::{rigid_from_yaml_str, rigid_to_opencv_yaml_entry};
/// use apache_analysis::fusion::calib::OPENCV_YAML_HEADER;
/// let t = nalgebra::Matrix4::new_translation(&nalgebra::Vector3::new(0.1, -0.2, 0.3));
/// let text = format!("{OPENCV_YAML_HEADER}{}", rigid_to_opencv_yaml_entry("T_head_depth", &t));
/// assert_eq!(rigid_from_yaml_str(&text, "T_head_depth", "pose").unwrap(), t);
/// ```
pub fn rigid_to_opencv_yaml_entry(key: &str, t: &Matrix4<f64>) -> String {
    let mut data = Vec::with_capacity(16);
    for r in 0..4 {
        for c in 0..4 {
            data.push(opencv_number(t[(r, c)]));
        }
    }
    format!(
        "{key}: !!opencv-matrix\n   rows: 4\n   cols: 4\n   dt: d\n   data: [ {} ]\n",
        data.join(", ")
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    const OPENCV: &str = "%YAML:1.0\n---\nimage_width: 382\nimage_height: 288\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 3.8e+02, 0., 1.905e+02, 0., 3.81e+02,\n       1.435e+02, 0., 0., 1. ]\ndistortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n   data: [ -2.1e-01, 1.2e-01, 1.e-03, -5.e-04, -2.e-02 ]\n";

    const ROS: &str = "image_width: 640\nimage_height: 480\ncamera_name: depth\ncamera_matrix:\n  rows: 3\n  cols: 3\n  data: [570.3, 0.0, 319.5, 0.0, 570.3, 239.5, 0.0, 0.0, 1.0]\ndistortion_model: plumb_bob\ndistortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [0.05, -0.1, 0.0, 0.0, 0.0]\nrectification_matrix:\n  rows: 3\n  cols: 3\n  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]\n";

    #[test]
    fn reads_opencv_filestorage() {
        let c = camera_from_yaml_str(OPENCV, "t").unwrap();
        assert_eq!((c.width, c.height), (382, 288));
        assert_eq!((c.fx, c.fy, c.cx, c.cy), (380.0, 381.0, 190.5, 143.5));
        assert_eq!(c.distortion.k3, -0.02);
        assert_eq!(c.distortion.p2, -5e-4);
    }

    #[test]
    fn deep_or_huge_yaml_is_refused_before_it_is_parsed() {
        assert!(nesting_depth(OPENCV) <= 3, "{}", nesting_depth(OPENCV));
        assert!(nesting_depth(ROS) <= 3, "{}", nesting_depth(ROS));
        let flow = format!("a: {}1{}\n", "[".repeat(100_000), "]".repeat(100_000));
        let block: String = (0..5_000)
            .map(|i| format!("{}k{i}:\n", " ".repeat(i)))
            .collect();
        let dashes = format!("{}x\n", "- ".repeat(10_000));
        for text in [flow, block, dashes] {
            let e = camera_from_yaml_str(&text, "t").unwrap_err();
            assert!(matches!(e, CalibError::TooLarge { .. }), "{e}");
        }
        let big = format!("image_width: 1\n# {}\n", "x".repeat(MAX_CALIB_BYTES));
        assert!(matches!(
            camera_from_yaml_str(&big, "t"),
            Err(CalibError::TooLarge { .. })
        ));
        let quoted = "name: \"[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[\"\n";
        assert!(nesting_depth(quoted) <= 1);
    }

    #[test]
    fn reads_ros_camera_info() {
        let c = camera_from_yaml_str(ROS, "t").unwrap();
        assert_eq!((c.width, c.fx, c.cy), (640, 570.3, 239.5));
        assert_eq!(c.distortion.k2, -0.1);
    }

    #[test]
    fn round_trips_written_yaml() {
        let c = camera_from_yaml_str(OPENCV, "t").unwrap();
        let back = camera_from_yaml_str(&camera_to_opencv_yaml(&c), "t").unwrap();
        assert_eq!(c, back);
        let t = Matrix4::new(
            0.0, -1.0, 0.0, 0.1, 1.0, 0.0, 0.0, -0.02, 0.0, 0.0, 1.0, 0.003, 0.0, 0.0, 0.0, 1.0,
        );
        let back = extrinsics_from_yaml_str(&extrinsics_to_opencv_yaml(&t), "t").unwrap();
        assert_eq!(t, back);
    }

    #[test]
    fn reads_plain_list_extrinsics() {
        let y = "T_thermal_depth: [1, 0, 0, 0.05, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]\n";
        let t = extrinsics_from_yaml_str(y, "t").unwrap();
        assert_eq!(t[(0, 3)], 0.05);
        let y = "T_thermal_depth: [[1, 0, 0, 0.05], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]\n";
        assert_eq!(extrinsics_from_yaml_str(y, "t").unwrap(), t);
    }

    #[test]
    fn typed_errors_on_bad_files() {
        assert!(matches!(
            camera_from_yaml_str("image_width: 640\n", "t"),
            Err(CalibError::MissingKey { .. })
        ));
        assert!(matches!(
            camera_from_yaml_str("a: [1, 2", "t"),
            Err(CalibError::Yaml { .. })
        ));
        let bad = OPENCV.replace("rows: 3\n   cols: 3", "rows: 2\n   cols: 3");
        assert!(matches!(
            camera_from_yaml_str(&bad, "t"),
            Err(CalibError::BadValue { .. })
        ));
        let y = "T_thermal_depth: [2, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]\n";
        assert!(extrinsics_from_yaml_str(y, "t").is_err());
        let y = "T_thermal_depth: [1, 0, 0]\n";
        assert!(extrinsics_from_yaml_str(y, "t").is_err());
    }

    #[test]
    fn image_sizes_are_bounded_before_allocation() {
        // 4294967295 per side used to panic ("capacity overflow"), 40000 to abort on a
        // 25.6 GB ray table: both are refused naming the file and the key.
        for (w, h, key) in [
            ("4294967295", "4294967295", "image_width"),
            ("40000", "40000", "image_width"),
            ("640", "16385", "image_height"),
            ("1e300", "480", "image_width"),
        ] {
            let y = OPENCV
                .replace("image_width: 382", &format!("image_width: {w}"))
                .replace("image_height: 288", &format!("image_height: {h}"));
            match camera_from_yaml_str(&y, "cam.yaml") {
                Err(e @ CalibError::BadValue { .. }) => {
                    let m = e.to_string();
                    assert!(m.contains("cam.yaml") && m.contains(key), "{m}");
                }
                other => panic!("{w}x{h}: {other:?}"),
            }
        }
        // Both sides allowed, the product not.
        let y = OPENCV
            .replace("image_width: 382", "image_width: 16384")
            .replace("image_height: 288", "image_height: 16384");
        assert!(matches!(
            camera_from_yaml_str(&y, "cam.yaml"),
            Err(CalibError::Camera { .. })
        ));
        // rows x cols that wraps in usize is a mismatch, not a match by accident.
        let wrap = OPENCV.replace(
            "rows: 1\n   cols: 5",
            "rows: 4294967296\n   cols: 4294967296",
        );
        assert!(matches!(
            camera_from_yaml_str(&wrap, "cam.yaml"),
            Err(CalibError::BadValue { .. })
        ));
    }
}
