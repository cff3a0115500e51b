//! Depth -> thermal mapping (the paper's equations 1-3) with a z-buffer.
//!
//! For every valid depth pixel `(u_d, v_d)` with depth `z`:
//! `p_D = z · dist_D⁻¹(K_D⁻¹ (u_d, v_d, 1))` (eq. 1), `p_T = T_thermal_depth · p_D` (eq. 2),
//! `(u_t, v_t) = K_T · dist_T(p_T / z_T)` (eq. 3). The inverse distortion of the depth camera
//! is the expensive part and depends only on the pixel, so [`DepthToThermal::new`] computes
//! the ray of every depth pixel once. Points that project behind another surface (a z-buffer
//! over the thermal image at each point's nearest thermal pixel) take no temperature,
//! which keeps the hot pipe's colour off the wall behind it.

use std::io::Write;
use std::path::Path;

use nalgebra::Matrix4;
use thiserror::Error;

use super::camera::{CameraError, CameraModel};
use super::images::{ironbow, quantile_range, DepthImage, ImageF32};

/// Errors of the depth -> thermal mapping.
#[derive(Debug, Error)]
pub enum MappingError {
    /// A camera model is unusable.
    #[error("camera model: {0}")]
    Camera(#[from] CameraError),
    /// An image does not have the size its camera model states.
    #[error("{which} image is {got_w}x{got_h} but its camera model is {want_w}x{want_h}")]
    SizeMismatch {
        /// "depth" or "thermal".
        which: &'static str,
        /// Image width.
        got_w: u32,
        /// Image height.
        got_h: u32,
        /// Model width.
        want_w: u32,
        /// Model height.
        want_h: u32,
    },
    /// The extrinsics are not a rigid transform.
    #[error("T_thermal_depth: {0}")]
    Extrinsics(String),
    /// Writing a product failed.
    #[error("{path}: {source}")]
    Io {
        /// File.
        path: String,
        /// Underlying error.
        source: std::io::Error,
    },
}

/// Tuning of the occlusion test.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MappingOptions {
    /// A point is visible if its thermal-frame depth is within this of the z-buffer (m) ...
    pub occlusion_abs_m: f64,
    /// ... plus this fraction of its depth (depth noise grows with range).
    pub occlusion_rel: f64,
}

impl Default for MappingOptions {
    fn default() -> Self {
        Self {
            occlusion_abs_m: 0.02,
            occlusion_rel: 0.015,
        }
    }
}

/// Result of mapping one depth image; all vectors are indexed by depth pixel (row-major).
#[derive(Debug, Clone, Default)]
pub struct ThermalMapping {
    /// Depth image width.
    pub width: u32,
    /// Depth image height.
    pub height: u32,
    /// Point in the depth camera frame (m); NaN where the depth is invalid.
    pub point_d: Vec<[f32; 3]>,
    /// Thermal pixel coordinates; NaN where invalid or behind the thermal camera.
    pub uv_t: Vec<[f32; 2]>,
    /// Depth of the point in the thermal frame (m); NaN where invalid.
    pub z_t: Vec<f32>,
    /// Temperature (°C); NaN if invalid, outside the thermal image or occluded.
    pub temp_c: Vec<f32>,
    /// Z-buffer over the thermal image (scratch, kept to avoid reallocating).
    zbuf: Vec<f32>,
}

impl ThermalMapping {
    /// Number of depth pixels that received a temperature.
    pub fn mapped_count(&self) -> usize {
        self.temp_c.iter().filter(|t| t.is_finite()).count()
    }

    /// Number of valid depth pixels.
    pub fn valid_count(&self) -> usize {
        self.z_t.iter().filter(|z| z.is_finite()).count()
    }

    /// Temperatures as an image the size of the depth image (NaN = none).
    pub fn temperature_image(&self) -> ImageF32 {
        ImageF32 {
            width: self.width,
            height: self.height,
            data: self.temp_c.clone(),
        }
    }

    /// Writes `u_d,v_d,depth_m,u_t,v_t,temp_c` for every valid depth pixel; unknown values
    /// (outside the thermal image, occluded) are written as `nan`.
    pub fn write_csv(&self, depth: &DepthImage, w: &mut impl Write) -> std::io::Result<()> {
        writeln!(w, "u_d,v_d,depth_m,u_t,v_t,temp_c")?;
        let width = self.width as usize;
        for (i, &d) in depth.data.iter().enumerate() {
            if d == 0 {
                continue;
            }
            let [ut, vt] = self.uv_t[i];
            let f = |x: f32, prec: usize| {
                if x.is_finite() {
                    format!("{x:.prec$}")
                } else {
                    "nan".to_string()
                }
            };
            writeln!(
                w,
                "{},{},{:.3},{},{},{}",
                i % width,
                i / width,
                f64::from(d) / 1000.0,
                f(ut, 4),
                f(vt, 4),
                f(self.temp_c[i], 2)
            )?;
        }
        Ok(())
    }

    /// Writes the points that have a temperature as a binary PLY coloured by temperature
    /// (iron-bow over the 1-99 % range), with the temperature as an extra `temperature`
    /// property (°C).
    pub fn write_ply(&self, path: &Path) -> Result<(), MappingError> {
        let io = |source| MappingError::Io {
            path: path.display().to_string(),
            source,
        };
        let (lo, hi) = quantile_range(&self.temp_c, 0.01, 0.99).unwrap_or((0.0, 1.0));
        let span = (hi - lo).max(1e-3);
        let n = self.mapped_count();
        let f = std::fs::File::create(path).map_err(io)?;
        let mut w = std::io::BufWriter::new(f);
        write!(
            w,
            "ply\nformat binary_little_endian 1.0\ncomment apache-head project: depth camera frame, metres\nelement vertex {n}\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nproperty float temperature\nend_header\n"
        )
        .map_err(io)?;
        for (p, &t) in self.point_d.iter().zip(&self.temp_c) {
            if !t.is_finite() {
                continue;
            }
            for c in p {
                w.write_all(&c.to_le_bytes()).map_err(io)?;
            }
            w.write_all(&ironbow((t - lo) / span)).map_err(io)?;
            w.write_all(&t.to_le_bytes()).map_err(io)?;
        }
        w.flush().map_err(io)
    }

    /// An RGB overlay the size of the depth image: iron-bow temperature blended over depth
    /// shading where a temperature is known, grey depth elsewhere, black where invalid.
    pub fn overlay_rgb(&self, depth: &DepthImage) -> Vec<u8> {
        let (lo, hi) = quantile_range(&self.temp_c, 0.01, 0.99).unwrap_or((0.0, 1.0));
        let span = (hi - lo).max(1e-3);
        let depths: Vec<f32> = depth
            .data
            .iter()
            .map(|&d| if d == 0 { f32::NAN } else { f32::from(d) })
            .collect();
        let (dlo, dhi) = quantile_range(&depths, 0.01, 0.99).unwrap_or((0.0, 1.0));
        let dspan = (dhi - dlo).max(1.0);
        let mut out = Vec::with_capacity(depths.len() * 3);
        for (i, &d) in depths.iter().enumerate() {
            if !d.is_finite() {
                out.extend_from_slice(&[0, 0, 0]);
                continue;
            }
            // Near is bright so shapes read at a glance.
            let shade = 60.0 + 160.0 * (1.0 - ((d - dlo) / dspan).clamp(0.0, 1.0));
            let t = self.temp_c[i];
            if t.is_finite() {
                let c = ironbow((t - lo) / span);
                for ch in c {
                    out.push((0.75 * f32::from(ch) + 0.25 * shade) as u8);
                }
            } else {
                out.extend_from_slice(&[shade as u8; 3]);
            }
        }
        out
    }
}

/// The precomputed depth -> thermal mapping for one camera pair.
#[derive(Debug, Clone)]
pub struct DepthToThermal {
    depth_cam: CameraModel,
    thermal_cam: CameraModel,
    /// Row-major 3x4 of `T_thermal_depth`.
    t: [[f64; 4]; 3],
    /// Normalised ray (x, y, 1) of every depth pixel (f32: 1e-7 relative is ~1e-4 px).
    rays: Vec<[f32; 2]>,
    /// The same rays rotated into the thermal frame, `R · (x, y, 1)`, so eq. 2 per pixel is
    /// `z · ray_t + t`.
    rays_t: Vec<[f32; 3]>,
    opts: MappingOptions,
}

impl DepthToThermal {
    /// Precomputes the depth camera's rays (the inverse distortion) once.
    pub fn new(
        depth_cam: &CameraModel,
        thermal_cam: &CameraModel,
        t_thermal_depth: &Matrix4<f64>,
        opts: MappingOptions,
    ) -> Result<Self, MappingError> {
        depth_cam.validate()?;
        thermal_cam.validate()?;
        super::calib::rigid_check(t_thermal_depth).map_err(MappingError::Extrinsics)?;
        let mut t = [[0.0; 4]; 3];
        for (r, row) in t.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                *v = t_thermal_depth[(r, c)];
            }
        }
        let table = depth_cam.ray_table()?;
        let rays = table.iter().map(|r| [r[0] as f32, r[1] as f32]).collect();
        let rays_t = table
            .iter()
            .map(|&[x, y]| {
                let row = |r: usize| (t[r][0] * x + t[r][1] * y + t[r][2]) as f32;
                [row(0), row(1), row(2)]
            })
            .collect();
        Ok(Self {
            depth_cam: depth_cam.clone(),
            thermal_cam: thermal_cam.clone(),
            t,
            rays,
            rays_t,
            opts,
        })
    }

    /// The depth camera.
    pub fn depth_camera(&self) -> &CameraModel {
        &self.depth_cam
    }

    /// The thermal camera.
    pub fn thermal_camera(&self) -> &CameraModel {
        &self.thermal_cam
    }

    /// Maps a depth image and samples the thermal image (°C); allocates the result.
    pub fn map(
        &self,
        depth: &DepthImage,
        thermal: &ImageF32,
    ) -> Result<ThermalMapping, MappingError> {
        let mut out = ThermalMapping::default();
        self.map_into(depth, thermal, &mut out)?;
        Ok(out)
    }

    /// Maps into `out`, reusing its buffers (the form the benchmark and a live loop use).
    pub fn map_into(
        &self,
        depth: &DepthImage,
        thermal: &ImageF32,
        out: &mut ThermalMapping,
    ) -> Result<(), MappingError> {
        let check = |which, gw, gh, c: &CameraModel| {
            if gw != c.width || gh != c.height {
                Err(MappingError::SizeMismatch {
                    which,
                    got_w: gw,
                    got_h: gh,
                    want_w: c.width,
                    want_h: c.height,
                })
            } else {
                Ok(())
            }
        };
        check("depth", depth.width, depth.height, &self.depth_cam)?;
        check("thermal", thermal.width, thermal.height, &self.thermal_cam)?;
        if thermal.data.len() != thermal.width as usize * thermal.height as usize {
            return Err(MappingError::SizeMismatch {
                which: "thermal",
                got_w: thermal.width,
                got_h: thermal.height,
                want_w: self.thermal_cam.width,
                want_h: self.thermal_cam.height,
            });
        }
        let n = self.rays.len();
        if depth.data.len() != n {
            return Err(MappingError::SizeMismatch {
                which: "depth",
                got_w: depth.width,
                got_h: depth.height,
                want_w: self.depth_cam.width,
                want_h: self.depth_cam.height,
            });
        }
        out.width = depth.width;
        out.height = depth.height;
        out.point_d.resize(n, [0.0; 3]);
        out.uv_t.resize(n, [0.0; 2]);
        out.z_t.resize(n, 0.0);
        out.temp_c.resize(n, 0.0);
        let tw = thermal.width as usize;
        let th = thermal.height as usize;
        out.zbuf.clear();
        out.zbuf.resize(tw * th, f32::INFINITY);

        let tc = &self.thermal_cam;
        let d = tc.distortion;
        // The hot loop runs in f32: at these magnitudes its rounding is ~1e-4 px.
        let (k1, k2, k3, p1, p2) = (
            d.k1 as f32,
            d.k2 as f32,
            d.k3 as f32,
            d.p1 as f32,
            d.p2 as f32,
        );
        let (fx, fy, cx, cy, skew) = (
            tc.fx as f32,
            tc.fy as f32,
            tc.cx as f32,
            tc.cy as f32,
            tc.skew as f32,
        );
        let (t0, t1, t2) = (
            self.t[0][3] as f32,
            self.t[1][3] as f32,
            self.t[2][3] as f32,
        );
        let (umax, vmax) = ((tw - 1) as f32, (th - 1) as f32);
        // Pass 1a: transform and project, branch-free over zipped slices so it vectorises;
        // invalid depth (0) becomes NaN through the arithmetic rather than a branch.
        for (((((&raw, ray), ray_t), pd), uv), zo) in depth
            .data
            .iter()
            .zip(&self.rays)
            .zip(&self.rays_t)
            .zip(out.point_d.iter_mut())
            .zip(out.uv_t.iter_mut())
            .zip(out.z_t.iter_mut())
        {
            let z = if raw == 0 {
                f32::NAN
            } else {
                f32::from(raw) * 1e-3
            };
            *pd = [ray[0] * z, ray[1] * z, z];
            let (xt, yt, zt) = (ray_t[0] * z + t0, ray_t[1] * z + t1, ray_t[2] * z + t2);
            *zo = zt;
            // Behind the thermal camera: NaN as well.
            let inv = if zt > 1e-6 { 1.0 / zt } else { f32::NAN };
            let (xn, yn) = (xt * inv, yt * inv);
            let r2 = xn * xn + yn * yn;
            let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
            let xy2 = 2.0 * xn * yn;
            let xd = xn * radial + p1 * xy2 + p2 * (r2 + 2.0 * xn * xn);
            let yd = yn * radial + p1 * (r2 + 2.0 * yn * yn) + p2 * xy2;
            *uv = [fx * xd + skew * yd + cx, fy * yd + cy];
        }
        // Pass 1b: the z-buffer at each point's nearest thermal pixel.
        for (uv, &zt) in out.uv_t.iter().zip(&out.z_t) {
            let [u, v] = *uv;
            if u >= 0.0 && v >= 0.0 && u <= umax && v <= vmax {
                let j = (v + 0.5) as usize * tw + (u + 0.5) as usize;
                if let Some(b) = out.zbuf.get_mut(j) {
                    if zt < *b {
                        *b = zt;
                    }
                }
            }
        }
        // Pass 2: sample the temperature where the point is the nearest surface.
        let (abs, rel) = (
            self.opts.occlusion_abs_m as f32,
            self.opts.occlusion_rel as f32,
        );
        for i in 0..n {
            let [u, v] = out.uv_t[i];
            out.temp_c[i] = f32::NAN;
            // NaN fails these comparisons too.
            if !(u >= 0.0 && v >= 0.0 && u <= umax && v <= vmax) {
                continue;
            }
            // The nearest surface seen by this thermal pixel; a point well behind it is
            // occluded. (A wider footprint would also reject grazing-angle floors.)
            let zmin = out.zbuf[(v + 0.5) as usize * tw + (u + 0.5) as usize];
            let zt = out.z_t[i];
            if zt > zmin + abs + rel * zt {
                continue;
            }
            out.temp_c[i] = thermal
                .bilinear(f64::from(u), f64::from(v))
                .unwrap_or(f32::NAN);
        }
        Ok(())
    }
}
