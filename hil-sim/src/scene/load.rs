//! The scene file format (a raw view of the TOML) and its validation into a [`Scene`].

use std::ops::Range;

use nalgebra::Vector3;
use serde::Deserialize;
use toml::Spanned;

use super::{
    BoxObj, Cylinder, GasVolume, Head, Hole, Inspection, Plane, Scene, SceneError,
    DEFAULT_AMBIENT_PPM, MAX_HOLES, MAX_OBJECTS,
};

type S<T> = Spanned<T>;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawScene {
    name: S<String>,
    description: Option<String>,
    head: S<RawHead>,
    inspection: S<RawInspection>,
    #[serde(default)]
    plane: Vec<RawPlane>,
    #[serde(default)]
    cylinder: Vec<RawCylinder>,
    #[serde(default, rename = "box")]
    boxes: Vec<RawBox>,
    #[serde(default)]
    gas: Vec<RawGas>,
    depth_camera: Option<S<crate::depthcam::DepthCamConfig>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawHead {
    position: S<[f64; 3]>,
    yaw_deg: Option<S<f64>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawInspection {
    pan_deg: S<[f64; 2]>,
    tilt_deg: S<[f64; 2]>,
    ambient_ppm: Option<S<f64>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPlane {
    center: S<[f64; 3]>,
    normal: S<[f64; 3]>,
    up: S<[f64; 3]>,
    size: S<[f64; 2]>,
    #[serde(default)]
    holes: Vec<S<RawHole>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawHole {
    offset: [f64; 2],
    size: [f64; 2],
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCylinder {
    start: S<[f64; 3]>,
    end: S<[f64; 3]>,
    radius: S<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawBox {
    center: S<[f64; 3]>,
    size: S<[f64; 3]>,
    yaw_deg: Option<S<f64>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawGas {
    kind: S<String>,
    center: S<[f64; 3]>,
    radius: Option<S<f64>>,
    ppm: Option<S<f64>>,
    sigma: Option<S<[f64; 3]>>,
    peak_ppm: Option<S<f64>>,
}

fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(text.len());
    let before = text.get(..offset).unwrap_or(text);
    let line = before.matches('\n').count() + 1;
    let column = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, column)
}

fn parse_error(text: &str, file: &str, e: &toml::de::Error) -> SceneError {
    let span = e.span().unwrap_or(0..0);
    let (line, column) = line_col(text, span.start);
    let message = e.message().trim().to_string();
    // The key: the one serde names (unknown/missing field), else the key on the error's line.
    let named = message
        .split('`')
        .nth(1)
        .filter(|_| message.contains("field `"))
        .map(str::to_string);
    let on_line = text.lines().nth(line - 1).and_then(|l| {
        let (k, _) = l.split_once('=')?;
        let k = k.trim();
        (!k.is_empty() && !k.starts_with('#')).then(|| k.to_string())
    });
    SceneError::Parse {
        file: file.to_string(),
        line,
        column,
        key: named.or(on_line),
        message,
    }
}

struct Validator<'a> {
    text: &'a str,
    file: &'a str,
}

impl Validator<'_> {
    fn err(
        &self,
        span: Range<usize>,
        key: impl Into<String>,
        message: impl Into<String>,
    ) -> SceneError {
        SceneError::Invalid {
            file: self.file.to_string(),
            line: line_col(self.text, span.start).0,
            key: key.into(),
            message: message.into(),
        }
    }

    fn finite<const N: usize>(&self, v: &S<[f64; N]>, key: &str) -> Result<[f64; N], SceneError> {
        if v.get_ref().iter().all(|x| x.is_finite()) {
            Ok(*v.get_ref())
        } else {
            Err(self.err(v.span(), key, "values must be finite"))
        }
    }

    /// An optional finite number, 0 when absent.
    fn finite_opt(&self, v: &Option<S<f64>>, key: &str) -> Result<f64, SceneError> {
        match v {
            Some(x) if !x.get_ref().is_finite() => Err(self.err(x.span(), key, "must be finite")),
            Some(x) => Ok(*x.get_ref()),
            None => Ok(0.0),
        }
    }

    fn vec3(&self, v: &S<[f64; 3]>, key: &str) -> Result<Vector3<f64>, SceneError> {
        self.finite(v, key).map(Vector3::from)
    }

    fn positive(&self, v: &S<f64>, key: &str) -> Result<f64, SceneError> {
        let x = *v.get_ref();
        if x.is_finite() && x > 0.0 {
            Ok(x)
        } else {
            Err(self.err(
                v.span(),
                key,
                format!("must be positive and finite, got {x}"),
            ))
        }
    }

    fn non_negative(&self, v: &S<f64>, key: &str) -> Result<f64, SceneError> {
        let x = *v.get_ref();
        if x.is_finite() && x >= 0.0 {
            Ok(x)
        } else {
            Err(self.err(
                v.span(),
                key,
                format!("must be non-negative and finite, got {x}"),
            ))
        }
    }

    fn positive_n<const N: usize>(
        &self,
        v: &S<[f64; N]>,
        key: &str,
    ) -> Result<[f64; N], SceneError> {
        let a = self.finite(v, key)?;
        if a.iter().all(|&x| x > 0.0) {
            Ok(a)
        } else {
            Err(self.err(
                v.span(),
                key,
                format!("every component must be positive, got {a:?}"),
            ))
        }
    }

    fn range(&self, v: &S<[f64; 2]>, key: &str, limit: f64) -> Result<[f64; 2], SceneError> {
        let [lo, hi] = self.finite(v, key)?;
        if lo < hi && lo >= -limit && hi <= limit {
            Ok([lo, hi])
        } else {
            Err(self.err(
                v.span(),
                key,
                format!("must be [min, max] with min < max within ±{limit}°"),
            ))
        }
    }

    /// Refuses a list of more than `max` `what`.
    fn count(&self, what: &str, n: usize, max: usize) -> Result<(), SceneError> {
        if n <= max {
            return Ok(());
        }
        Err(SceneError::TooLarge {
            file: self.file.to_string(),
            what: format!("{n} {what}, at most {max}"),
        })
    }

    fn scene(&self, raw: RawScene) -> Result<Scene, SceneError> {
        self.count("[[plane]] tables", raw.plane.len(), MAX_OBJECTS)?;
        self.count("[[cylinder]] tables", raw.cylinder.len(), MAX_OBJECTS)?;
        self.count("[[box]] tables", raw.boxes.len(), MAX_OBJECTS)?;
        self.count("[[gas]] tables", raw.gas.len(), MAX_OBJECTS)?;
        let name = raw.name.get_ref().trim().to_string();
        if name.is_empty() {
            return Err(self.err(raw.name.span(), "name", "must not be empty"));
        }
        let head = raw.head.get_ref();
        let yaw = self.finite_opt(&head.yaw_deg, "head.yaw_deg")?;
        let head = Head {
            position: self.vec3(&head.position, "head.position")?,
            yaw_deg: yaw,
        };
        let ins = raw.inspection.get_ref();
        let inspection = Inspection {
            pan_deg: self.range(&ins.pan_deg, "inspection.pan_deg", 360.0)?,
            tilt_deg: self.range(&ins.tilt_deg, "inspection.tilt_deg", 90.0)?,
            ambient_ppm: match &ins.ambient_ppm {
                Some(a) => self.non_negative(a, "inspection.ambient_ppm")?,
                None => DEFAULT_AMBIENT_PPM,
            },
        };
        let planes = raw
            .plane
            .iter()
            .enumerate()
            .map(|(i, p)| self.plane(i, p))
            .collect::<Result<_, _>>()?;
        let cylinders = raw
            .cylinder
            .iter()
            .enumerate()
            .map(|(i, c)| self.cylinder(i, c))
            .collect::<Result<_, _>>()?;
        let boxes = raw
            .boxes
            .iter()
            .enumerate()
            .map(|(i, b)| self.boxed(i, b))
            .collect::<Result<_, _>>()?;
        let gas = raw
            .gas
            .iter()
            .enumerate()
            .map(|(i, g)| self.gas(i, g))
            .collect::<Result<_, _>>()?;
        let depth_camera = match &raw.depth_camera {
            Some(c) => {
                let cam = c.get_ref();
                let objects = [
                    ("plane", raw.plane.len()),
                    ("cylinder", raw.cylinder.len()),
                    ("box", raw.boxes.len()),
                ];
                cam.validate(&objects)
                    .map_err(|(key, m)| self.err(c.span(), format!("depth_camera.{key}"), m))?;
                Some(cam.clone())
            }
            None => None,
        };
        Ok(Scene {
            name,
            description: raw.description,
            head,
            inspection,
            planes,
            cylinders,
            boxes,
            gas,
            depth_camera,
        })
    }

    fn plane(&self, i: usize, p: &RawPlane) -> Result<Plane, SceneError> {
        let k = |f: &str| format!("plane[{i}].{f}");
        let center = self.vec3(&p.center, &k("center"))?;
        let normal = self
            .vec3(&p.normal, &k("normal"))?
            .try_normalize(1e-12)
            .ok_or_else(|| self.err(p.normal.span(), k("normal"), "must be non-zero"))?;
        let up_raw = self.vec3(&p.up, &k("up"))?;
        // Gram-Schmidt: keep only the part of `up` orthogonal to the normal.
        let up = (up_raw - normal * up_raw.dot(&normal))
            .try_normalize(1e-9 * up_raw.norm().max(1e-300))
            .ok_or_else(|| {
                self.err(
                    p.up.span(),
                    k("up"),
                    "must be non-zero and not parallel to the normal",
                )
            })?;
        let right = up.cross(&normal);
        let size = self.positive_n(&p.size, &k("size"))?;
        self.count(
            &format!("holes in {}", k("holes")),
            p.holes.len(),
            MAX_HOLES,
        )?;
        let mut holes = Vec::with_capacity(p.holes.len());
        for (j, h) in p.holes.iter().enumerate() {
            let key = k(&format!("holes[{j}]"));
            let raw = h.get_ref();
            let ok = raw.offset.iter().chain(&raw.size).all(|x| x.is_finite());
            if !ok || raw.size.iter().any(|&s| s <= 0.0) {
                return Err(self.err(h.span(), key, "offset must be finite and size positive"));
            }
            let inside =
                (0..2).all(|a| raw.offset[a].abs() + raw.size[a] / 2.0 <= size[a] / 2.0 + 1e-9);
            if !inside {
                return Err(self.err(h.span(), key, "the hole must lie inside the plane"));
            }
            holes.push(Hole {
                offset: raw.offset,
                size: raw.size,
            });
        }
        Ok(Plane {
            center,
            normal,
            up,
            right,
            size,
            holes,
        })
    }

    fn cylinder(&self, i: usize, c: &RawCylinder) -> Result<Cylinder, SceneError> {
        let k = |f: &str| format!("cylinder[{i}].{f}");
        let start = self.vec3(&c.start, &k("start"))?;
        let end = self.vec3(&c.end, &k("end"))?;
        if (end - start).norm() < 1e-9 {
            return Err(self.err(c.end.span(), k("end"), "must differ from start"));
        }
        let radius = self.positive(&c.radius, &k("radius"))?;
        Ok(Cylinder { start, end, radius })
    }

    fn boxed(&self, i: usize, b: &RawBox) -> Result<BoxObj, SceneError> {
        let k = |f: &str| format!("box[{i}].{f}");
        let center = self.vec3(&b.center, &k("center"))?;
        let size = Vector3::from(self.positive_n(&b.size, &k("size"))?);
        let yaw_deg = self.finite_opt(&b.yaw_deg, &k("yaw_deg"))?;
        Ok(BoxObj {
            center,
            size,
            yaw_deg,
        })
    }

    fn gas(&self, i: usize, g: &RawGas) -> Result<GasVolume, SceneError> {
        let k = |f: &str| format!("gas[{i}].{f}");
        let center = self.vec3(&g.center, &k("center"))?;
        let forbid = |v: Option<Range<usize>>, f: &str, kind: &str| match v {
            Some(span) => Err(self.err(span, k(f), format!("not a key of kind \"{kind}\""))),
            None => Ok(()),
        };
        let require = |f: &str| {
            self.err(
                g.kind.span(),
                k(f),
                format!("required for kind \"{}\"", g.kind.get_ref()),
            )
        };
        match g.kind.get_ref().as_str() {
            "sphere" => {
                forbid(g.sigma.as_ref().map(S::span), "sigma", "sphere")?;
                forbid(g.peak_ppm.as_ref().map(S::span), "peak_ppm", "sphere")?;
                let radius = self.positive(
                    g.radius.as_ref().ok_or_else(|| require("radius"))?,
                    &k("radius"),
                )?;
                let ppm =
                    self.non_negative(g.ppm.as_ref().ok_or_else(|| require("ppm"))?, &k("ppm"))?;
                Ok(GasVolume::Sphere {
                    center,
                    radius,
                    ppm,
                })
            }
            "gaussian" => {
                forbid(g.radius.as_ref().map(S::span), "radius", "gaussian")?;
                forbid(g.ppm.as_ref().map(S::span), "ppm", "gaussian")?;
                let sigma = g.sigma.as_ref().ok_or_else(|| require("sigma"))?;
                let sigma = Vector3::from(self.positive_n(sigma, &k("sigma"))?);
                let peak = g.peak_ppm.as_ref().ok_or_else(|| require("peak_ppm"))?;
                let peak_ppm = self.non_negative(peak, &k("peak_ppm"))?;
                Ok(GasVolume::Gaussian {
                    center,
                    sigma,
                    peak_ppm,
                })
            }
            other => Err(self.err(
                g.kind.span(),
                k("kind"),
                format!("unknown gas kind \"{other}\" (expected \"sphere\" or \"gaussian\")"),
            )),
        }
    }
}

/// Parses `text` and validates it into a scene; `file_name` appears in errors.
pub(super) fn parse(text: &str, file_name: &str) -> Result<Scene, SceneError> {
    let raw: RawScene = toml::from_str(text).map_err(|e| parse_error(text, file_name, &e))?;
    Validator {
        text,
        file: file_name,
    }
    .scene(raw)
}
