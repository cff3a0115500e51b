//! Calibration files: intrinsics from ROS `camera_info` YAML or OpenCV FileStorage YAML, and
//! the `T_thermal_depth` extrinsics (docs/contracts.md "Images and calibration").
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
    // Only the directive line goes; everything else is parsed as written.
    let cleaned: String = text
        .lines()
        .map(|l| {
            if l.trim_start().starts_with("%YAML") {
                ""
            } else {
                l
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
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

/// Reads intrinsics from YAML text (ROS `camera_info` or OpenCV FileStorage).
pub fn camera_from_yaml_str(text: &str, context: &str) -> Result<CameraModel, CalibError> {
    let root = parse_yaml(text, context)?;
    if !root.is_mapping() {
        return Err(CalibError::BadValue {
            context: context.to_string(),
            key: "<root>".into(),
            message: "expected a mapping".into(),
        });
    }
    let width = dimension(&root, "image_width", context)?;
    let height = dimension(&root, "image_height", context)?;
    let (_, _, k) = matrix(
        get(&root, "camera_matrix", context)?,
        "camera_matrix",
        context,
    )?;
    if k.len() != 9 {
        return Err(CalibError::BadValue {
            context: context.to_string(),
            key: "camera_matrix".into(),
            message: format!("expected 9 entries, got {}", k.len()),
        });
    }
    if k[3] != 0.0 || k[6] != 0.0 || k[7] != 0.0 || (k[8] - 1.0).abs() > 1e-9 {
        return Err(CalibError::BadValue {
            context: context.to_string(),
            key: "camera_matrix".into(),
            message: "not an upper-triangular camera matrix with K[2][2] = 1".into(),
        });
    }
    if let Some(model) = root.get("distortion_model").and_then(Value::as_str) {
        let m = model.trim().to_ascii_lowercase();
        if !matches!(
            m.as_str(),
            "plumb_bob" | "radtan" | "rational_polynomial" | ""
        ) {
            return Err(CalibError::BadValue {
                context: context.to_string(),
                key: "distortion_model".into(),
                message: format!("unsupported model `{model}` (plumb_bob only)"),
            });
        }
    }
    let dist = match root
        .get("distortion_coefficients")
        .or_else(|| root.get("D"))
    {
        Some(v) => matrix(v, "distortion_coefficients", context)?.2,
        None => Vec::new(),
    };
    let distortion = Distortion::from_coefficients(&dist).map_err(|source| CalibError::Camera {
        context: context.to_string(),
        source,
    })?;
    let cam = CameraModel {
        width,
        height,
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

/// Reads `T_thermal_depth` (4x4, opencv-matrix or row-major list of 16, or 4 rows) from YAML
/// text and checks it is a rigid transform.
pub fn extrinsics_from_yaml_str(text: &str, context: &str) -> Result<Matrix4<f64>, CalibError> {
    rigid_from_yaml_str(text, "T_thermal_depth", context)
}

/// Reads the rigid 4x4 transform under `key` (e.g. `T_head_depth` of a hil-sim pose file),
/// in the forms [`extrinsics_from_yaml_str`] takes.
pub fn rigid_from_yaml_str(
    text: &str,
    key: &str,
    context: &str,
) -> Result<Matrix4<f64>, CalibError> {
    let root = parse_yaml(text, context)?;
    let (r, c, d) = matrix(get(&root, key, context)?, key, context)?;
    let bad = |message: String| CalibError::BadValue {
        context: context.to_string(),
        key: key.to_string(),
        message,
    };
    if d.len() != 16 || !(r == 0 || (r == 4 && c == 4)) {
        return Err(bad(format!(
            "expected a 4x4 matrix, got {} entries",
            d.len()
        )));
    }
    if d.iter().any(|v| !v.is_finite()) {
        return Err(bad("non-finite entry".into()));
    }
    let t = Matrix4::from_row_slice(&d);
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

/// Writes a camera as OpenCV FileStorage YAML (what `cv::FileStorage` writes).
pub fn camera_to_opencv_yaml(cam: &CameraModel) -> String {
    let d = cam.distortion;
    format!(
        "%YAML:1.0\n---\nimage_width: {}\nimage_height: {}\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ {}, {}, {}, 0., {}, {}, 0., 0., 1. ]\ndistortion_model: plumb_bob\ndistortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n   data: [ {}, {}, {}, {}, {} ]\n",
        cam.width,
        cam.height,
        opencv_number(cam.fx),
        opencv_number(cam.skew),
        opencv_number(cam.cx),
        opencv_number(cam.fy),
        opencv_number(cam.cy),
        opencv_number(d.k1),
        opencv_number(d.k2),
        opencv_number(d.p1),
        opencv_number(d.p2),
        opencv_number(d.k3)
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
