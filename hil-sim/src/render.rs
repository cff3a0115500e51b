//! Synthetic cameras: renders a scene as the RGB-D camera (16-bit z-depth PNG in mm, RGB
//! PNG, per-pixel surface labels) and the thermal camera (16-bit PNG, Optris PI convention
//! °C = (raw − 1000) / 10), and writes the calibration beside them (OpenCV FileStorage YAML
//! for both intrinsics, `T_thermal_depth` extrinsics, and each view's camera pose), so the
//! fusion pipeline has ground truth for every step.
//!
//! Both cameras use OpenCV's plumb_bob distortion; pixel rays are found by inverting it
//! (Newton). The thermal image gives each surface kind a temperature and cools pipe surfaces
//! near every Gaussian gas volume (a leak: escaping gas expands and cools the pipe, Kroll's
//! principle) by a Gaussian dip; sealed sphere cells do not cool anything. Sensor noise is
//! seeded and so deterministic. Nothing here panics on any scene or configuration.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Matrix4, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use thiserror::Error;

use apache_analysis::fusion::calib::{
    camera_to_opencv_yaml, extrinsics_to_opencv_yaml, opencv_number, rigid_to_opencv_yaml_entry,
    OPENCV_YAML_HEADER,
};
use apache_analysis::fusion::camera::UndistortOptions;
use apache_analysis::fusion::{CameraModel, Distortion};

use crate::scene::{beam_dir_world, GasVolume, HitKind, Scene};

/// The label codes of the label PNGs are the fusion's own, so its leak detector reads them.
pub use apache_analysis::fusion::leak::{LABEL_BOX, LABEL_NONE, LABEL_PIPE, LABEL_PLANE};

/// Errors of the renderer.
#[derive(Debug, Error)]
pub enum RenderError {
    /// The configuration cannot describe a camera or a noise model.
    #[error("invalid render configuration: {0}")]
    Config(String),
    /// A file could not be written.
    #[error("{path}: {source}")]
    Io {
        /// File.
        path: String,
        /// Underlying error.
        source: std::io::Error,
    },
    /// The PNG encoder failed.
    #[error("{path}: {message}")]
    Image {
        /// File.
        path: String,
        /// Encoder message.
        message: String,
    },
}

/// A pinhole camera with plumb_bob distortion `[k1, k2, p1, p2, k3]`.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraSpec {
    /// Image width, px.
    pub width: u32,
    /// Image height, px.
    pub height: u32,
    /// Focal length x, px.
    pub fx: f64,
    /// Focal length y, px.
    pub fy: f64,
    /// Principal point x, px (origin at the centre of the top-left pixel).
    pub cx: f64,
    /// Principal point y, px.
    pub cy: f64,
    /// Distortion `[k1, k2, p1, p2, k3]`.
    pub distortion: [f64; 5],
}

impl CameraSpec {
    fn validate(&self, name: &str) -> Result<(), RenderError> {
        let v = [self.fx, self.fy, self.cx, self.cy];
        if self.width == 0
            || self.height == 0
            || self.width > 8192
            || self.height > 8192
            || !v
                .iter()
                .chain(self.distortion.iter())
                .all(|x| x.is_finite())
            || self.fx <= 0.0
            || self.fy <= 0.0
        {
            return Err(RenderError::Config(format!("{name} camera: {self:?}")));
        }
        Ok(())
    }

    fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        let [k1, k2, p1, p2, k3] = self.distortion;
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        (
            x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
        )
    }

    /// Normalised undistorted ray `(x, y, 1)` of pixel `(u, v)`; `None` where the inverse
    /// distortion does not converge (outside the lens model's valid region).
    pub fn pixel_ray(&self, u: f64, v: f64) -> Option<Vector3<f64>> {
        let (xd, yd) = ((u - self.cx) / self.fx, (v - self.cy) / self.fy);
        let (mut x, mut y) = (xd, yd);
        for _ in 0..50 {
            let (fx, fy) = self.distort(x, y);
            let (ex, ey) = (fx - xd, fy - yd);
            if ex.hypot(ey) < 1e-12 {
                return Some(Vector3::new(x, y, 1.0));
            }
            // Numerical Jacobian: this runs once per pixel, clarity beats speed.
            let h = 1e-7;
            let (ax, ay) = self.distort(x + h, y);
            let (bx, by) = self.distort(x, y + h);
            let j = Matrix3::new(
                (ax - fx) / h,
                (bx - fx) / h,
                0.0,
                (ay - fy) / h,
                (by - fy) / h,
                0.0,
                0.0,
                0.0,
                1.0,
            );
            let inv = j.try_inverse()?;
            let d = inv * Vector3::new(ex, ey, 0.0);
            x -= d[0];
            y -= d[1];
            if !(x.is_finite() && y.is_finite()) {
                return None;
            }
        }
        None
    }

    /// The same intrinsics as the fusion's camera model. Only the calibration files are
    /// written through it: the renderer projects with its own model above, so the fusion's
    /// undistortion is checked against an independent implementation.
    pub fn to_camera_model(&self) -> CameraModel {
        let [k1, k2, p1, p2, k3] = self.distortion;
        CameraModel {
            width: self.width,
            height: self.height,
            fx: self.fx,
            fy: self.fy,
            cx: self.cx,
            cy: self.cy,
            skew: 0.0,
            distortion: Distortion {
                k1,
                k2,
                p1,
                p2,
                k3,
                ..Distortion::NONE
            },
            undistort_options: UndistortOptions::default(),
        }
    }

    /// OpenCV FileStorage YAML of this camera, as the fusion writes and reads it.
    pub fn to_opencv_yaml(&self) -> String {
        camera_to_opencv_yaml(&self.to_camera_model())
    }
}

/// Where the cameras look: a PTU pose of the head (degrees, docs/contracts.md convention).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraPose {
    /// Pan, degrees (positive left).
    pub pan_deg: f64,
    /// Tilt, degrees (positive up).
    pub tilt_deg: f64,
}

/// Temperatures and the leak cold spot of the thermal rendering.
#[derive(Debug, Clone, PartialEq)]
pub struct ThermalModel {
    /// Planes (walls, floor), °C.
    pub plane_c: f64,
    /// Cylinders (pipes), °C.
    pub pipe_c: f64,
    /// Boxes, °C.
    pub box_c: f64,
    /// Where nothing is hit (sky, far background), °C.
    pub background_c: f64,
    /// Depth of the cold spot on a pipe surface at a leak centre, K.
    pub leak_dip_k: f64,
    /// Width (σ) of the cold spot, m, around the leak centre.
    pub leak_sigma_m: f64,
    /// Pipe surface farther than this from a leak centre is not cooled, m.
    pub leak_radius_m: f64,
    /// Sensor noise (NETD), K.
    pub noise_k: f64,
}

impl Default for ThermalModel {
    fn default() -> Self {
        Self {
            plane_c: 20.0,
            pipe_c: 24.0,
            box_c: 27.0,
            background_c: 12.0,
            leak_dip_k: 4.0,
            leak_sigma_m: 0.08,
            leak_radius_m: 0.3,
            noise_k: 0.08,
        }
    }
}

/// Settings of [`render_scene`].
#[derive(Debug, Clone, PartialEq)]
pub struct RenderConfig {
    /// The RGB-D camera (the RGB image is registered to the depth image).
    pub depth_camera: CameraSpec,
    /// The thermal camera.
    pub thermal_camera: CameraSpec,
    /// `p_T = T · p_D` (depth-camera optical frame to thermal-camera optical frame).
    pub t_thermal_depth: Matrix4<f64>,
    /// Depth-camera optical centre relative to the head origin, head frame (m).
    pub camera_offset_head_m: [f64; 3],
    /// Views to render; empty means one view at the centre of the inspection aperture.
    pub poses: Vec<CameraPose>,
    /// Depth range of the RGB-D camera (m); outside it the depth is 0.
    pub depth_range_m: [f64; 2],
    /// Depth noise σ = `depth_noise_per_m2 · z²` (m); 0 for exact ground truth.
    pub depth_noise_per_m2: f64,
    /// Thermal model.
    pub thermal: ThermalModel,
    /// Supersampling of the thermal image (n x n rays per pixel).
    pub thermal_supersample: u32,
    /// Seed of the sensor noise.
    pub seed: u64,
}

impl Default for RenderConfig {
    fn default() -> Self {
        // Thermal camera 5 cm to the right of and 3 cm above the depth camera, parallel:
        // p_T = p_D − c with c = (0.05, −0.03, 0) in the depth optical frame.
        let mut t = Matrix4::identity();
        t[(0, 3)] = -0.05;
        t[(1, 3)] = 0.03;
        Self {
            // Asus Xtion PRO LIVE-like.
            depth_camera: CameraSpec {
                width: 640,
                height: 480,
                fx: 570.3,
                fy: 570.3,
                cx: 319.5,
                cy: 239.5,
                distortion: [0.02, -0.05, 0.0, 0.0, 0.0],
            },
            // Optris PI450 with its 38° lens-like, with a barrel distortion to invert.
            thermal_camera: CameraSpec {
                width: 382,
                height: 288,
                fx: 555.0,
                fy: 555.0,
                cx: 190.5,
                cy: 143.5,
                distortion: [-0.2, 0.1, 0.001, -0.0005, 0.0],
            },
            t_thermal_depth: t,
            camera_offset_head_m: [0.0, 0.0, 0.0],
            poses: Vec::new(),
            depth_range_m: [0.4, 8.0],
            depth_noise_per_m2: 0.0,
            thermal: ThermalModel::default(),
            thermal_supersample: 2,
            seed: 1,
        }
    }
}

/// Files written for one view.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderedView {
    /// The pose rendered.
    pub pose: CameraPose,
    /// 16-bit z-depth PNG (mm).
    pub depth: PathBuf,
    /// 8-bit RGB PNG (registered to the depth image).
    pub rgb: PathBuf,
    /// 8-bit label PNG ([`LABEL_PLANE`], [`LABEL_PIPE`], [`LABEL_BOX`], 0 = nothing).
    pub labels: PathBuf,
    /// 16-bit Optris thermal PNG.
    pub thermal: PathBuf,
    /// YAML with `T_head_depth` and `T_world_depth` (4x4, depth optical frame to head/world).
    pub pose_file: PathBuf,
    /// `T_head_depth` of this view.
    pub t_head_depth: Matrix4<f64>,
}

/// What [`render_scene`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderOutput {
    /// Depth (and RGB) camera intrinsics, OpenCV FileStorage YAML.
    pub depth_camera: PathBuf,
    /// Thermal camera intrinsics, OpenCV FileStorage YAML.
    pub thermal_camera: PathBuf,
    /// `T_thermal_depth`, OpenCV FileStorage YAML.
    pub extrinsics: PathBuf,
    /// The views.
    pub views: Vec<RenderedView>,
}

/// Rotation from the depth optical frame (x right, y down, z forward) to the frame in which
/// the head's beam for (yaw + pan, tilt) is `beam_dir_world`.
fn optical_rotation(yaw_deg: f64, pose: &CameraPose) -> Matrix3<f64> {
    let f = beam_dir_world(yaw_deg, pose.pan_deg, pose.tilt_deg);
    let a = (yaw_deg + pose.pan_deg).to_radians();
    let left = Vector3::new(-a.sin(), a.cos(), 0.0);
    let up = f.cross(&left);
    Matrix3::from_columns(&[-left, -up, f])
}

fn io_err(path: &Path, source: std::io::Error) -> RenderError {
    RenderError::Io {
        path: path.display().to_string(),
        source,
    }
}

fn write(path: &Path, text: &str) -> Result<(), RenderError> {
    std::fs::write(path, text).map_err(|e| io_err(path, e))
}

/// Albedo (RGB, 0..1) of an object: a fixed palette per kind, varied per object index.
fn albedo(kind: HitKind, object: usize) -> [f64; 3] {
    let base = match kind {
        HitKind::Plane => [0.75, 0.72, 0.65],
        HitKind::Cylinder => [0.85, 0.75, 0.15],
        HitKind::Box => [0.35, 0.45, 0.75],
    };
    let k = 0.8 + 0.2 * ((object * 7 % 5) as f64 / 4.0);
    [base[0] * k, base[1] * k, base[2] * k]
}

/// Surface temperature at a hit (°C), including the leak cold spots on pipes.
fn surface_temp(scene: &Scene, m: &ThermalModel, kind: HitKind, point: &Vector3<f64>) -> f64 {
    match kind {
        HitKind::Plane => m.plane_c,
        HitKind::Box => m.box_c,
        HitKind::Cylinder => {
            let mut t = m.pipe_c;
            for g in &scene.gas {
                if let GasVolume::Gaussian { center, .. } = g {
                    let d = (point - center).norm();
                    if d < m.leak_radius_m {
                        t -= m.leak_dip_k * (-0.5 * (d / m.leak_sigma_m).powi(2)).exp();
                    }
                }
            }
            t
        }
    }
}

fn label(kind: HitKind) -> u8 {
    match kind {
        HitKind::Plane => LABEL_PLANE,
        HitKind::Cylinder => LABEL_PIPE,
        HitKind::Box => LABEL_BOX,
    }
}

/// Renders every configured view of `scene` into `dir` (created if missing).
pub fn render_scene(
    scene: &Scene,
    dir: &Path,
    cfg: &RenderConfig,
) -> Result<RenderOutput, RenderError> {
    cfg.depth_camera.validate("depth")?;
    cfg.thermal_camera.validate("thermal")?;
    let tm = &cfg.thermal;
    let finite = [
        tm.plane_c,
        tm.pipe_c,
        tm.box_c,
        tm.background_c,
        tm.leak_dip_k,
        tm.leak_sigma_m,
        tm.leak_radius_m,
        tm.noise_k,
        cfg.depth_noise_per_m2,
    ];
    if !finite.iter().all(|v| v.is_finite())
        || tm.noise_k < 0.0
        || tm.leak_sigma_m <= 0.0
        || cfg.depth_noise_per_m2 < 0.0
        || !(cfg.depth_range_m[0] >= 0.0 && cfg.depth_range_m[1] > cfg.depth_range_m[0])
        || !cfg.t_thermal_depth.iter().all(|v| v.is_finite())
        || !(1..=8).contains(&cfg.thermal_supersample)
    {
        return Err(RenderError::Config(
            "temperatures, noise, ranges or supersampling out of range".into(),
        ));
    }
    let t_depth_thermal = cfg
        .t_thermal_depth
        .try_inverse()
        .ok_or_else(|| RenderError::Config("T_thermal_depth is singular".into()))?;
    std::fs::create_dir_all(dir).map_err(|e| io_err(dir, e))?;
    let out_depth_cam = dir.join("depth_camera.yaml");
    let out_thermal_cam = dir.join("thermal_camera.yaml");
    let out_extr = dir.join("extrinsics.yaml");
    write(&out_depth_cam, &cfg.depth_camera.to_opencv_yaml())?;
    write(&out_thermal_cam, &cfg.thermal_camera.to_opencv_yaml())?;
    write(&out_extr, &extrinsics_to_opencv_yaml(&cfg.t_thermal_depth))?;

    let poses = if cfg.poses.is_empty() {
        let i = &scene.inspection;
        vec![CameraPose {
            pan_deg: 0.5 * (i.pan_deg[0] + i.pan_deg[1]),
            tilt_deg: 0.5 * (i.tilt_deg[0] + i.tilt_deg[1]),
        }]
    } else {
        cfg.poses.clone()
    };
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let thermal_noise =
        Normal::new(0.0, tm.noise_k.max(1e-12)).map_err(|e| RenderError::Config(e.to_string()))?;
    let unit = Normal::new(0.0, 1.0).map_err(|e| RenderError::Config(e.to_string()))?;
    let light = Vector3::new(-0.4, 0.3, 0.85).normalize();

    let dc = &cfg.depth_camera;
    let tc = &cfg.thermal_camera;
    let depth_rays: Vec<Option<Vector3<f64>>> = (0..dc.height)
        .flat_map(|v| (0..dc.width).map(move |u| (u, v)))
        .map(|(u, v)| dc.pixel_ray(f64::from(u), f64::from(v)))
        .collect();
    let ss = cfg.thermal_supersample;
    let mut views = Vec::new();
    for (vi, pose) in poses.iter().enumerate() {
        if !(pose.pan_deg.is_finite() && pose.tilt_deg.is_finite()) {
            return Err(RenderError::Config(format!("pose {vi}: {pose:?}")));
        }
        let _span = tracing::debug_span!(
            "render_view",
            view = vi,
            pan = pose.pan_deg,
            tilt = pose.tilt_deg
        )
        .entered();
        let r_head = optical_rotation(0.0, pose);
        let r_world = optical_rotation(scene.head.yaw_deg, pose);
        let off = Vector3::from(cfg.camera_offset_head_m);
        let yaw = nalgebra::Rotation3::from_axis_angle(
            &Vector3::z_axis(),
            scene.head.yaw_deg.to_radians(),
        );
        let origin = scene.head.position + yaw * off;
        let mut t_head = Matrix4::identity();
        t_head.fixed_view_mut::<3, 3>(0, 0).copy_from(&r_head);
        t_head.fixed_view_mut::<3, 1>(0, 3).copy_from(&off);
        let mut t_world = Matrix4::identity();
        t_world.fixed_view_mut::<3, 3>(0, 0).copy_from(&r_world);
        t_world.fixed_view_mut::<3, 1>(0, 3).copy_from(&origin);

        // RGB-D.
        let n = (dc.width * dc.height) as usize;
        let mut depth = vec![0u16; n];
        let mut rgb = vec![0u8; 3 * n];
        let mut labels = vec![LABEL_NONE; n];
        for (i, ray) in depth_rays.iter().enumerate() {
            let Some(ray) = ray else { continue };
            let dir = r_world * ray;
            let Some(hit) = scene.cast(origin, dir) else {
                continue;
            };
            // z-depth: distance along the optical axis, as RGB-D cameras report.
            let mut z = hit.range_m / ray.norm();
            if cfg.depth_noise_per_m2 > 0.0 {
                z += cfg.depth_noise_per_m2 * z * z * unit.sample(&mut rng);
            }
            if z >= cfg.depth_range_m[0] && z <= cfg.depth_range_m[1] {
                depth[i] = (z * 1000.0).round().clamp(1.0, 65535.0) as u16;
            }
            labels[i] = label(hit.kind);
            let a = albedo(hit.kind, hit.object);
            let p = hit.point;
            let checker =
                ((p.x / 0.25).floor() + (p.y / 0.25).floor() + (p.z / 0.25).floor()) as i64;
            let tex = if checker.rem_euclid(2) == 0 {
                1.0
            } else {
                0.82
            };
            let shade = 0.3 + 0.7 * hit.normal.dot(&light).max(0.0);
            for c in 0..3 {
                rgb[3 * i + c] = (255.0 * (a[c] * tex * shade).clamp(0.0, 1.0)).round() as u8;
            }
        }

        // Thermal camera: its own rays from its own centre.
        let r_td = t_depth_thermal.fixed_view::<3, 3>(0, 0).into_owned();
        let c_td = t_depth_thermal.fixed_view::<3, 1>(0, 3).into_owned();
        let t_origin = origin + r_world * c_td;
        let tn = (tc.width * tc.height) as usize;
        let mut thermal = vec![0u16; tn];
        for v in 0..tc.height {
            for u in 0..tc.width {
                let mut acc = 0.0;
                let mut cnt = 0.0;
                for sy in 0..ss {
                    for sx in 0..ss {
                        let du = (f64::from(sx) + 0.5) / f64::from(ss) - 0.5;
                        let dv = (f64::from(sy) + 0.5) / f64::from(ss) - 0.5;
                        let Some(ray) = tc.pixel_ray(f64::from(u) + du, f64::from(v) + dv) else {
                            continue;
                        };
                        let dir = r_world * (r_td * ray);
                        acc += match scene.cast(t_origin, dir) {
                            Some(h) => surface_temp(scene, tm, h.kind, &h.point),
                            None => tm.background_c,
                        };
                        cnt += 1.0;
                    }
                }
                let t = if cnt > 0.0 {
                    acc / cnt
                } else {
                    tm.background_c
                };
                let noisy = t + if tm.noise_k > 0.0 {
                    thermal_noise.sample(&mut rng)
                } else {
                    0.0
                };
                thermal[(v * tc.width + u) as usize] =
                    (noisy * 10.0 + 1000.0).round().clamp(0.0, 65535.0) as u16;
            }
        }

        let stem = format!("view{vi}");
        let p_depth = dir.join(format!("{stem}_depth.png"));
        let p_rgb = dir.join(format!("{stem}_rgb.png"));
        let p_labels = dir.join(format!("{stem}_labels.png"));
        let p_thermal = dir.join(format!("{stem}_thermal.png"));
        let p_pose = dir.join(format!("{stem}_pose.yaml"));
        let img_err = |p: &Path, e: image::ImageError| RenderError::Image {
            path: p.display().to_string(),
            message: e.to_string(),
        };
        let size_err = |p: &Path| RenderError::Image {
            path: p.display().to_string(),
            message: "buffer size".into(),
        };
        image::ImageBuffer::<image::Luma<u16>, _>::from_raw(dc.width, dc.height, depth)
            .ok_or_else(|| size_err(&p_depth))?
            .save(&p_depth)
            .map_err(|e| img_err(&p_depth, e))?;
        image::RgbImage::from_raw(dc.width, dc.height, rgb)
            .ok_or_else(|| size_err(&p_rgb))?
            .save(&p_rgb)
            .map_err(|e| img_err(&p_rgb, e))?;
        image::GrayImage::from_raw(dc.width, dc.height, labels)
            .ok_or_else(|| size_err(&p_labels))?
            .save(&p_labels)
            .map_err(|e| img_err(&p_labels, e))?;
        image::ImageBuffer::<image::Luma<u16>, _>::from_raw(tc.width, tc.height, thermal)
            .ok_or_else(|| size_err(&p_thermal))?
            .save(&p_thermal)
            .map_err(|e| img_err(&p_thermal, e))?;
        let mut pose_yaml = String::from(OPENCV_YAML_HEADER);
        let _ = writeln!(
            pose_yaml,
            "pan_deg: {}\ntilt_deg: {}",
            opencv_number(pose.pan_deg),
            opencv_number(pose.tilt_deg)
        );
        pose_yaml += &rigid_to_opencv_yaml_entry("T_head_depth", &t_head);
        pose_yaml += &rigid_to_opencv_yaml_entry("T_world_depth", &t_world);
        write(&p_pose, &pose_yaml)?;
        views.push(RenderedView {
            pose: *pose,
            depth: p_depth,
            rgb: p_rgb,
            labels: p_labels,
            thermal: p_thermal,
            pose_file: p_pose,
            t_head_depth: t_head,
        });
    }
    Ok(RenderOutput {
        depth_camera: out_depth_cam,
        thermal_camera: out_thermal_cam,
        extrinsics: out_extr,
        views,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pixel_ray_inverts_the_distortion() {
        let c = RenderConfig::default().thermal_camera;
        let ray = c.pixel_ray(10.0, 270.0).unwrap();
        let (xd, yd) = c.distort(ray[0], ray[1]);
        assert!((c.fx * xd + c.cx - 10.0).abs() < 1e-6 && (c.fy * yd + c.cy - 270.0).abs() < 1e-6);
    }

    #[test]
    fn optical_frame_looks_along_the_beam() {
        let r = optical_rotation(
            0.0,
            &CameraPose {
                pan_deg: 0.0,
                tilt_deg: 0.0,
            },
        );
        // z forward = +x world, x right = −y world, y down = −z world.
        assert!((r * Vector3::z() - Vector3::x()).norm() < 1e-12);
        assert!((r * Vector3::x() + Vector3::y()).norm() < 1e-12);
        assert!((r * Vector3::y() + Vector3::z()).norm() < 1e-12);
    }

    #[test]
    fn renders_depth_with_z_convention() {
        let scene = Scene::from_toml_str(
            "name = \"wall\"\n[head]\nposition = [0.0, 0.0, 1.0]\nyaw_deg = 0.0\n[inspection]\npan_deg = [-5.0, 5.0]\ntilt_deg = [-5.0, 5.0]\n[[plane]]\ncenter = [3.0, 0.0, 1.0]\nnormal = [-1.0, 0.0, 0.0]\nup = [0.0, 0.0, 1.0]\nsize = [20.0, 20.0]\n",
            "wall.toml",
        )
        .unwrap();
        let dir = std::env::temp_dir().join(format!("render-test-{}", std::process::id()));
        let cfg = RenderConfig {
            depth_camera: CameraSpec {
                width: 64,
                height: 48,
                fx: 57.0,
                fy: 57.0,
                cx: 31.5,
                cy: 23.5,
                distortion: [0.0; 5],
            },
            thermal_camera: CameraSpec {
                width: 38,
                height: 28,
                fx: 55.0,
                fy: 55.0,
                cx: 18.5,
                cy: 13.5,
                distortion: [0.0; 5],
            },
            thermal: ThermalModel {
                noise_k: 0.0,
                ..ThermalModel::default()
            },
            ..RenderConfig::default()
        };
        let out = render_scene(&scene, &dir, &cfg).unwrap();
        let d = image::open(&out.views[0].depth).unwrap().into_luma16();
        // A wall facing the camera at 3 m has z = 3000 mm everywhere, corners included.
        assert_eq!(d.get_pixel(0, 0)[0], 3000);
        assert_eq!(d.get_pixel(32, 24)[0], 3000);
        let t = image::open(&out.views[0].thermal).unwrap().into_luma16();
        assert_eq!(t.get_pixel(5, 5)[0], 1200);
        assert!(std::fs::read_to_string(&out.extrinsics)
            .unwrap()
            .contains("T_thermal_depth: !!opencv-matrix"));
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn written_calibration_reads_back_through_the_fusion_loader() {
        use apache_analysis::fusion::calib::{load_camera, load_extrinsics, load_rigid};
        let scene = Scene::from_toml_str(
            "name = \"wall\"\n[head]\nposition = [0.0, 0.0, 1.0]\nyaw_deg = 0.0\n[inspection]\npan_deg = [-5.0, 5.0]\ntilt_deg = [-5.0, 5.0]\n[[plane]]\ncenter = [3.0, 0.0, 1.0]\nnormal = [-1.0, 0.0, 0.0]\nup = [0.0, 0.0, 1.0]\nsize = [20.0, 20.0]\n",
            "wall.toml",
        )
        .unwrap();
        let dir = std::env::temp_dir().join(format!("render-calib-{}", std::process::id()));
        let small = |c: CameraSpec| CameraSpec {
            width: c.width / 8,
            height: c.height / 8,
            fx: c.fx / 8.0,
            fy: c.fy / 8.0,
            cx: c.cx / 8.0,
            cy: c.cy / 8.0,
            ..c
        };
        let def = RenderConfig::default();
        let cfg = RenderConfig {
            depth_camera: small(def.depth_camera.clone()),
            thermal_camera: small(def.thermal_camera.clone()),
            poses: vec![CameraPose {
                pan_deg: 1.25,
                tilt_deg: -2.5,
            }],
            ..def
        };
        let out = render_scene(&scene, &dir, &cfg).unwrap();
        // Every value comes back exactly (17 significant digits are written).
        for (path, spec) in [
            (&out.depth_camera, &cfg.depth_camera),
            (&out.thermal_camera, &cfg.thermal_camera),
        ] {
            assert_eq!(load_camera(path).unwrap(), spec.to_camera_model());
        }
        assert_eq!(
            load_extrinsics(&out.extrinsics).unwrap(),
            cfg.t_thermal_depth
        );
        let v = &out.views[0];
        assert_eq!(
            load_rigid(&v.pose_file, "T_head_depth").unwrap(),
            v.t_head_depth
        );
        assert!(load_rigid(&v.pose_file, "T_world_depth").is_ok());
        std::fs::remove_dir_all(&dir).ok();
    }
}
