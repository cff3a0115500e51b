//! Scenes: the TOML scene format of `docs/contracts.md`, its validation, ray casting and the gas
//! column along a beam.
//!
//! Every vector is a `nalgebra::Vector3<f64>` in the world frame (metres, x forward, y left,
//! z up). Functions taking points or directions accept anything `Into<Vector3<f64>>`, so
//! `[f64; 3]` works too. Object indices in a [`Hit`] index the list of that kind
//! ([`Scene::planes`], [`Scene::cylinders`], [`Scene::boxes`]).
//!
//! Loading never panics: malformed files give a [`SceneError`] naming the file, the key and
//! the line. Sizes are bounded before they cost anything: a scene file is at most
//! [`MAX_SCENE_BYTES`], each kind of object at most [`MAX_OBJECTS`] (every beam is cast
//! against every object) and each plane at most [`MAX_HOLES`] holes. Keys are exactly those of `docs/contracts.md`; `head.yaw_deg` and `box.yaw_deg` may
//! be omitted (0), as may `inspection.ambient_ppm` (1.9 ppm) and `plane.holes` (none).
//! `[[gas]]` tables take `radius` + `ppm` for `kind = "sphere"` and `sigma` + `peak_ppm` for
//! `kind = "gaussian"`; a key of the other kind is an error.
//!
//! ```
//! use apache_hil_sim::scene::{HitKind, Scene};
//!
//! let scene = Scene::paper_lab();
//! let dir = scene.beam_dir(0.0, 0.0);
//! let hit = scene.cast(scene.head.position, dir).expect("the wall is in front");
//! assert_eq!(hit.kind, HitKind::Plane);
//! let column = scene.column_ppm_m(scene.head.position, dir, hit.range_m);
//! assert!(column >= scene.inspection.ambient_ppm * hit.range_m);
//! ```

use std::fmt;
use std::path::Path;

use nalgebra::Vector3;

pub use crate::gas::GasVolume;

mod load;

/// Largest scene file read, bytes.
pub const MAX_SCENE_BYTES: u64 = 4 << 20;

/// Most objects of one kind (`plane`, `cylinder`, `box`, `gas`) in a scene.
pub const MAX_OBJECTS: usize = 1024;

/// Most holes in one plane.
pub const MAX_HOLES: usize = 64;

/// Default maximum range of the beams (LRF and RMLD), m.
pub const DEFAULT_MAX_RANGE_M: f64 = 30.0;

/// Default background methane concentration, ppm.
pub const DEFAULT_AMBIENT_PPM: f64 = 1.9;

/// Hits closer than this (m) are ignored, so a ray leaving a surface does not hit it again.
const MIN_T: f64 = 1e-9;

/// The reference scene, shipped as `hil-sim/scenes/paper-lab.toml`.
const PAPER_LAB_TOML: &str = include_str!("../../scenes/paper-lab.toml");

/// Why a scene could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    /// The file could not be read.
    #[error("{file}: cannot read scene: {source}")]
    Io {
        /// The file.
        file: String,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The TOML is malformed, has an unknown key or a value of the wrong type.
    #[error("{file}:{line}:{column}: {}{message}", key_prefix(.key))]
    Parse {
        /// The file.
        file: String,
        /// 1-based line of the offending text.
        line: usize,
        /// 1-based column of the offending text.
        column: usize,
        /// The key involved, where it could be told.
        key: Option<String>,
        /// What is wrong.
        message: String,
    },
    /// The file, or a list in it, is larger than a scene may be.
    #[error("{file}: {what}")]
    TooLarge {
        /// The file.
        file: String,
        /// What is too large, and the limit.
        what: String,
    },
    /// The values parse but make no physical sense (zero normal, negative radius, ...).
    #[error("{file}:{line}: key `{key}`: {message}")]
    Invalid {
        /// The file.
        file: String,
        /// 1-based line of the offending value.
        line: usize,
        /// Path of the key, e.g. `plane[1].normal`.
        key: String,
        /// What is wrong.
        message: String,
    },
}

fn key_prefix(key: &Option<String>) -> String {
    key.as_ref()
        .map(|k| format!("key `{k}`: "))
        .unwrap_or_default()
}

/// Where the head (the PTU's axes, the beams' origin) is in the world.
#[derive(Debug, Clone, PartialEq)]
pub struct Head {
    /// Position of the pan/tilt axes' intersection, world frame, m.
    pub position: Vector3<f64>,
    /// World heading of pan = 0, degrees about +z.
    pub yaw_deg: f64,
}

/// The aperture to inspect and the background gas.
#[derive(Debug, Clone, PartialEq)]
pub struct Inspection {
    /// Pan range `[min, max]`, degrees.
    pub pan_deg: [f64; 2],
    /// Tilt range `[min, max]`, degrees.
    pub tilt_deg: [f64; 2],
    /// Background methane, ppm.
    pub ambient_ppm: f64,
}

/// A rectangular opening in a [`Plane`].
#[derive(Debug, Clone, PartialEq)]
pub struct Hole {
    /// `[right, up]` of the hole's centre from the plane's centre, m.
    pub offset: [f64; 2],
    /// `[width, height]`, m.
    pub size: [f64; 2],
}

/// An opaque finite rectangle, possibly with holes.
#[derive(Debug, Clone, PartialEq)]
pub struct Plane {
    /// Centre, m.
    pub center: Vector3<f64>,
    /// Unit normal; the side it points to is the front.
    pub normal: Vector3<f64>,
    /// Unit in-plane "up", orthogonal to `normal`.
    pub up: Vector3<f64>,
    /// Unit in-plane "right" = `up × normal` (right for a viewer facing the front).
    pub right: Vector3<f64>,
    /// `[width, height]`, m.
    pub size: [f64; 2],
    /// Openings the beams pass through.
    pub holes: Vec<Hole>,
}

/// An opaque finite cylinder with open ends (pipe, tank).
#[derive(Debug, Clone, PartialEq)]
pub struct Cylinder {
    /// Centre of one end, m.
    pub start: Vector3<f64>,
    /// Centre of the other end, m.
    pub end: Vector3<f64>,
    /// Radius, m.
    pub radius: f64,
}

/// An opaque box, yawed about the world z axis.
#[derive(Debug, Clone, PartialEq)]
pub struct BoxObj {
    /// Centre, m.
    pub center: Vector3<f64>,
    /// Edge lengths along its own x, y, z, m.
    pub size: Vector3<f64>,
    /// Rotation about +z, degrees.
    pub yaw_deg: f64,
}

/// A validated scene.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// Scene name.
    pub name: String,
    /// Free text.
    pub description: Option<String>,
    /// The head's pose in the world.
    pub head: Head,
    /// The aperture and background.
    pub inspection: Inspection,
    /// Planes, in file order.
    pub planes: Vec<Plane>,
    /// Cylinders, in file order.
    pub cylinders: Vec<Cylinder>,
    /// Boxes, in file order.
    pub boxes: Vec<BoxObj>,
    /// Gas volumes, in file order.
    pub gas: Vec<GasVolume>,
    /// The depth camera's parameters (`[depth_camera]`), `None` for the defaults.
    pub depth_camera: Option<crate::depthcam::DepthCamConfig>,
}

/// Which kind of object a ray hit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum HitKind {
    /// A [`Plane`].
    Plane,
    /// A [`Cylinder`].
    Cylinder,
    /// A [`BoxObj`].
    Box,
}

impl HitKind {
    /// The lower-case name used in JSON (`plane`, `cylinder`, `box`).
    pub const fn name(self) -> &'static str {
        match self {
            HitKind::Plane => "plane",
            HitKind::Cylinder => "cylinder",
            HitKind::Box => "box",
        }
    }
}

impl fmt::Display for HitKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The first surface a ray meets.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Distance from the origin along the (unit) direction, m.
    pub range_m: f64,
    /// The hit point, world frame.
    pub point: Vector3<f64>,
    /// Unit surface normal at the hit, facing the ray (`normal · dir <= 0`).
    pub normal: Vector3<f64>,
    /// Which kind of object.
    pub kind: HitKind,
    /// Index into the list of that kind.
    pub object: usize,
}

impl Hit {
    /// Cosine of the angle of incidence (1 = head-on).
    pub fn cos_incidence(&self, dir: &Vector3<f64>) -> f64 {
        (-self.normal.dot(dir)).clamp(0.0, 1.0)
    }
}

/// Beam direction in the world frame for head yaw `yaw_deg` and pan/tilt (degrees):
/// `Rz(ψ) · (cos t cos p, cos t sin p, sin t)`.
pub fn beam_dir_world(yaw_deg: f64, pan_deg: f64, tilt_deg: f64) -> Vector3<f64> {
    let (sp, cp) = (yaw_deg + pan_deg).to_radians().sin_cos();
    let (st, ct) = tilt_deg.to_radians().sin_cos();
    Vector3::new(ct * cp, ct * sp, st)
}

impl Scene {
    /// Parses and validates a scene; `file_name` appears in errors.
    pub fn from_toml_str(text: &str, file_name: &str) -> Result<Scene, SceneError> {
        if text.len() as u64 > MAX_SCENE_BYTES {
            return Err(SceneError::TooLarge {
                file: file_name.to_string(),
                what: format!("the scene file is larger than {MAX_SCENE_BYTES} bytes"),
            });
        }
        load::parse(text, file_name)
    }

    /// Reads a scene file; the name `paper-lab` (no such file) means [`Scene::paper_lab`].
    pub fn load(path: impl AsRef<Path>) -> Result<Scene, SceneError> {
        let path = path.as_ref();
        let file = path.display().to_string();
        if file == "paper-lab" && !path.exists() {
            return Ok(Scene::paper_lab());
        }
        let io = |source| SceneError::Io {
            file: file.clone(),
            source,
        };
        let f = std::fs::File::open(path).map_err(io)?;
        let mut text = String::new();
        // One byte past the limit tells a file at the limit from a longer one.
        std::io::Read::read_to_string(&mut std::io::Read::take(f, MAX_SCENE_BYTES + 1), &mut text)
            .map_err(io)?;
        Scene::from_toml_str(&text, &file)
    }

    /// The built-in reference scene reproducing the paper's lab test.
    pub fn paper_lab() -> Scene {
        // The file is part of the crate and covered by a unit test, so this cannot fail.
        #[allow(clippy::expect_used)]
        Scene::from_toml_str(PAPER_LAB_TOML, "paper-lab.toml")
            .expect("built-in paper-lab scene is valid")
    }

    /// World-frame beam direction for a PTU pose, including the head's yaw.
    pub fn beam_dir(&self, pan_deg: f64, tilt_deg: f64) -> Vector3<f64> {
        beam_dir_world(self.head.yaw_deg, pan_deg, tilt_deg)
    }

    /// The first opaque surface along the ray, at any distance (callers apply a max range).
    ///
    /// `dir` need not be normalised; a zero or non-finite direction hits nothing.
    pub fn cast(
        &self,
        origin: impl Into<Vector3<f64>>,
        dir: impl Into<Vector3<f64>>,
    ) -> Option<Hit> {
        let o = origin.into();
        let d = dir.into().try_normalize(0.0)?;
        if !o.iter().chain(d.iter()).all(|v| v.is_finite()) {
            return None;
        }
        let mut best: Option<Hit> = None;
        let mut keep = |h: Option<Hit>| {
            if let Some(h) = h {
                if best.is_none_or(|b| h.range_m < b.range_m) {
                    best = Some(h);
                }
            }
        };
        for (i, p) in self.planes.iter().enumerate() {
            keep(p.intersect(&o, &d, i));
        }
        for (i, c) in self.cylinders.iter().enumerate() {
            keep(c.intersect(&o, &d, i));
        }
        for (i, b) in self.boxes.iter().enumerate() {
            keep(b.intersect(&o, &d, i));
        }
        best
    }

    /// Exact path integral (ppm·m) of every gas volume along `origin + t·dir`,
    /// `t ∈ [0, length_m]`, plus the ambient background × `length_m`.
    pub fn column_ppm_m(
        &self,
        origin: impl Into<Vector3<f64>>,
        dir: impl Into<Vector3<f64>>,
        length_m: f64,
    ) -> f64 {
        let o = origin.into();
        let Some(d) = dir.into().try_normalize(0.0) else {
            return 0.0;
        };
        if !(length_m.is_finite() && length_m > 0.0) {
            return 0.0;
        }
        let gas: f64 = self
            .gas
            .iter()
            .map(|g| g.column_ppm_m(&o, &d, length_m))
            .sum();
        gas + self.inspection.ambient_ppm * length_m
    }

    /// The noise-free centre ray of a PTU pose from the head: first hit within `max_range_m`
    /// and the column up to that hit (or up to `max_range_m` when nothing is hit).
    pub fn probe(&self, pan_deg: f64, tilt_deg: f64, max_range_m: f64) -> Probe {
        let d = self.beam_dir(pan_deg, tilt_deg);
        let hit = self
            .cast(self.head.position, d)
            .filter(|h| h.range_m <= max_range_m);
        let length = hit.map_or(max_range_m, |h| h.range_m);
        Probe {
            hit,
            column_ppm_m: self.column_ppm_m(self.head.position, d, length),
        }
    }
}

/// Result of [`Scene::probe`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Probe {
    /// The first hit within range, if any.
    pub hit: Option<Hit>,
    /// Gas + ambient column from the head to the hit (or to max range), ppm·m.
    pub column_ppm_m: f64,
}

impl Plane {
    fn intersect(&self, o: &Vector3<f64>, d: &Vector3<f64>, object: usize) -> Option<Hit> {
        let denom = d.dot(&self.normal);
        if denom.abs() < 1e-12 {
            return None;
        }
        let t = (self.center - o).dot(&self.normal) / denom;
        if t.is_nan() || t <= MIN_T {
            return None;
        }
        let p = o + d * t;
        let rel = p - self.center;
        let (u, v) = (rel.dot(&self.right), rel.dot(&self.up));
        if u.abs() > self.size[0] / 2.0 || v.abs() > self.size[1] / 2.0 {
            return None;
        }
        let in_hole = self.holes.iter().any(|h| {
            (u - h.offset[0]).abs() < h.size[0] / 2.0 && (v - h.offset[1]).abs() < h.size[1] / 2.0
        });
        if in_hole {
            return None;
        }
        let normal = if denom > 0.0 {
            -self.normal
        } else {
            self.normal
        };
        Some(Hit {
            range_m: t,
            point: p,
            normal,
            kind: HitKind::Plane,
            object,
        })
    }
}

impl Cylinder {
    fn intersect(&self, o: &Vector3<f64>, d: &Vector3<f64>, object: usize) -> Option<Hit> {
        let axis = self.end - self.start;
        let len = axis.norm();
        let u = axis / len;
        let w = o - self.start;
        let d_perp = d - u * d.dot(&u);
        let w_perp = w - u * w.dot(&u);
        let a = d_perp.norm_squared();
        if a < 1e-15 {
            // Parallel to the axis: the open-ended lateral surface is never crossed.
            return None;
        }
        let b = w_perp.dot(&d_perp);
        let c = w_perp.norm_squared() - self.radius * self.radius;
        let disc = b * b - a * c;
        if disc < 0.0 {
            return None;
        }
        let s = disc.sqrt();
        // Nearer root first; the far root is the inside wall seen through an open end.
        for t in [(-b - s) / a, (-b + s) / a] {
            if t.is_nan() || t <= MIN_T {
                continue;
            }
            let along = (w + d * t).dot(&u);
            if (0.0..=len).contains(&along) {
                let p = o + d * t;
                let radial = (p - self.start) - u * along;
                let mut normal = radial.try_normalize(0.0).unwrap_or(-d);
                if normal.dot(d) > 0.0 {
                    normal = -normal;
                }
                return Some(Hit {
                    range_m: t,
                    point: p,
                    normal,
                    kind: HitKind::Cylinder,
                    object,
                });
            }
        }
        None
    }
}

impl BoxObj {
    fn intersect(&self, o: &Vector3<f64>, d: &Vector3<f64>, object: usize) -> Option<Hit> {
        let (s, c) = self.yaw_deg.to_radians().sin_cos();
        // World -> box frame: rotate by -yaw about z.
        let to_local = |v: Vector3<f64>| Vector3::new(c * v.x + s * v.y, -s * v.x + c * v.y, v.z);
        let lo = to_local(o - self.center);
        let ld = to_local(*d);
        let half = self.size / 2.0;
        let (mut t_near, mut t_far) = (f64::NEG_INFINITY, f64::INFINITY);
        let (mut near_axis, mut far_axis) = (0usize, 0usize);
        for i in 0..3 {
            if ld[i].abs() < 1e-15 {
                if lo[i].abs() > half[i] {
                    return None;
                }
                continue;
            }
            let t1 = (-half[i] - lo[i]) / ld[i];
            let t2 = (half[i] - lo[i]) / ld[i];
            let (ta, tb) = if t1 < t2 { (t1, t2) } else { (t2, t1) };
            if ta > t_near {
                t_near = ta;
                near_axis = i;
            }
            if tb < t_far {
                t_far = tb;
                far_axis = i;
            }
        }
        if t_near > t_far {
            return None;
        }
        let (t, axis) = if t_near > MIN_T {
            (t_near, near_axis)
        } else if t_far > MIN_T {
            (t_far, far_axis) // origin inside the box: its inside wall
        } else {
            return None;
        };
        let mut ln = Vector3::zeros();
        ln[axis] = -ld[axis].signum();
        // Box frame -> world: rotate by +yaw.
        let normal = Vector3::new(c * ln.x - s * ln.y, s * ln.x + c * ln.y, ln.z);
        Some(Hit {
            range_m: t,
            point: o + d * t,
            normal,
            kind: HitKind::Box,
            object,
        })
    }
}
