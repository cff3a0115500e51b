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
    /// Nearest thermal pixel index of each depth pixel, `u32::MAX` outside (scratch).
    pix: Vec<u32>,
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

/// Pixels per block of the hot loop (two SSE / one AVX register of f32).
const LANES: usize = 8;

/// Precomputed rays of [`LANES`] consecutive depth pixels.
#[derive(Debug, Clone, Copy, Default)]
struct RayBlock {
    /// Normalised ray `(x, y, 1)` in the depth frame (f32: 1e-7 relative is ~1e-4 px).
    x: [f32; LANES],
    /// See `x`.
    y: [f32; LANES],
    /// The same ray rotated into the thermal frame, `R · (x, y, 1)`, so eq. 2 per pixel is
    /// `z · ray_t + t`.
    tx: [f32; LANES],
    /// See `tx`.
    ty: [f32; LANES],
    /// See `tx`.
    tz: [f32; LANES],
}

/// Per-call constants of [`project_block`] (the thermal camera and the translation, f32).
struct ProjectConsts {
    t: [f32; 3],
    k: [f32; 3],
    p: [f32; 2],
    f: [f32; 2],
    c: [f32; 2],
    skew: f32,
    /// Largest valid thermal pixel coordinates.
    max: [f32; 2],
    width: i32,
}

/// Outputs of [`project_block`].
struct ProjectedBlock {
    /// Depth in the depth frame (m), NaN if invalid.
    z_d: [f32; LANES],
    /// Depth in the thermal frame (m).
    z_t: [f32; LANES],
    /// Thermal pixel coordinates.
    u: [f32; LANES],
    /// See `u`.
    v: [f32; LANES],
    /// Nearest thermal pixel index, -1 outside the thermal image.
    pix: [i32; LANES],
}

/// Eqs. 2-3 for one block. Branch-free on purpose (selects, non-short-circuit `&`, signed
/// casts) so LLVM turns the loop into SIMD: invalid depth (0) and points behind the thermal
/// camera become NaN, and NaN fails the bounds test.
#[inline(always)]
fn project_block(blk: &RayBlock, raw: &[u16; LANES], c: &ProjectConsts) -> ProjectedBlock {
    let mut o = ProjectedBlock {
        z_d: [0.0; LANES],
        z_t: [0.0; LANES],
        u: [0.0; LANES],
        v: [0.0; LANES],
        pix: [0; LANES],
    };
    let [k1, k2, k3] = c.k;
    let [p1, p2] = c.p;
    // One counted loop indexing eight fixed-size arrays is the form LLVM vectorises best.
    #[allow(clippy::needless_range_loop)]
    for i in 0..LANES {
        let zr = f32::from(raw[i]);
        let zm = if zr == 0.0 { f32::NAN } else { zr * 1e-3 };
        o.z_d[i] = zm;
        let xt = blk.tx[i] * zm + c.t[0];
        let yt = blk.ty[i] * zm + c.t[1];
        let zt = blk.tz[i] * zm + c.t[2];
        o.z_t[i] = zt;
        let inv = if zt > 1e-6 { 1.0 / zt } else { f32::NAN };
        let (xn, yn) = (xt * inv, yt * inv);
        let r2 = xn * xn + yn * yn;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        let xy2 = 2.0 * xn * yn;
        let xd = xn * radial + p1 * xy2 + p2 * (r2 + 2.0 * xn * xn);
        let yd = yn * radial + p1 * (r2 + 2.0 * yn * yn) + p2 * xy2;
        let (u, v) = (c.f[0] * xd + c.skew * yd + c.c[0], c.f[1] * yd + c.c[1]);
        o.u[i] = u;
        o.v[i] = v;
        let inside = (u >= 0.0) & (v >= 0.0) & (u <= c.max[0]) & (v <= c.max[1]);
        // Wrapping: the value outside the image is discarded by the select.
        let j = ((v + 0.5) as i32)
            .wrapping_mul(c.width)
            .wrapping_add((u + 0.5) as i32);
        o.pix[i] = if inside { j } else { -1 };
    }
    o
}

/// The precomputed depth -> thermal mapping for one camera pair.
#[derive(Debug, Clone)]
pub struct DepthToThermal {
    depth_cam: CameraModel,
    thermal_cam: CameraModel,
    /// Row-major 3x4 of `T_thermal_depth`.
    t: [[f64; 4]; 3],
    /// Number of depth pixels.
    n: usize,
    /// The rays of every depth pixel in blocks of [`LANES`] consecutive pixels (the last one
    /// zero-padded), component-major inside a block so the hot loop vectorises.
    blocks: Vec<RayBlock>,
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
        let blocks = table
            .chunks(LANES)
            .map(|chunk| {
                let mut b = RayBlock::default();
                for (k, &[x, y]) in chunk.iter().enumerate() {
                    let row = |r: usize| (t[r][0] * x + t[r][1] * y + t[r][2]) as f32;
                    b.x[k] = x as f32;
                    b.y[k] = y as f32;
                    b.tx[k] = row(0);
                    b.ty[k] = row(1);
                    b.tz[k] = row(2);
                }
                b
            })
            .collect();
        Ok(Self {
            depth_cam: depth_cam.clone(),
            thermal_cam: thermal_cam.clone(),
            t,
            n: table.len(),
            blocks,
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
        let n = self.n;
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
        out.pix.resize(n, u32::MAX);
        let k = ProjectConsts {
            t: [t0, t1, t2],
            k: [k1, k2, k3],
            p: [p1, p2],
            f: [fx, fy],
            c: [cx, cy],
            skew,
            max: [umax, vmax],
            width: thermal.width as i32,
        };
        // Pass 1: transform and project, one block of LANES pixels at a time through
        // fixed-size arrays so `project_block` vectorises.
        for (((((blk, raw), pd), uvo), zo), po) in self
            .blocks
            .iter()
            .zip(depth.data.chunks(LANES))
            .zip(out.point_d.chunks_mut(LANES))
            .zip(out.uv_t.chunks_mut(LANES))
            .zip(out.z_t.chunks_mut(LANES))
            .zip(out.pix.chunks_mut(LANES))
        {
            let mut r = [0u16; LANES];
            for (a, &b) in r.iter_mut().zip(raw) {
                *a = b;
            }
            let o = project_block(blk, &r, &k);
            for (i, (((pd, uv), zo), po)) in pd
                .iter_mut()
                .zip(uvo.iter_mut())
                .zip(zo.iter_mut())
                .zip(po.iter_mut())
                .enumerate()
            {
                let zm = o.z_d[i];
                *pd = [blk.x[i] * zm, blk.y[i] * zm, zm];
                *uv = [o.u[i], o.v[i]];
                *zo = o.z_t[i];
                // -1 (outside) becomes u32::MAX.
                *po = o.pix[i] as u32;
            }
        }
        // The z-buffer at each point's nearest thermal pixel (a scatter: scalar).
        for (&p, &zt) in out.pix.iter().zip(&out.z_t) {
            if let Some(b) = out.zbuf.get_mut(p as usize) {
                if zt < *b {
                    *b = zt;
                }
            }
        }
        // Pass 2: sample the temperature (bilinear, f32) where the point is the nearest
        // surface seen by its thermal pixel; a point well behind it is occluded. (A wider
        // footprint would also reject grazing-angle floors.)
        let (abs, rel) = (
            self.opts.occlusion_abs_m as f32,
            self.opts.occlusion_rel as f32,
        );
        let tdata = &thermal.data;
        // Neighbour offsets clamp at the last column/row, as `ImageF32::bilinear` does.
        let (u0max, v0max) = (tw.saturating_sub(2), th.saturating_sub(2));
        let (du, dv) = (usize::from(tw > 1), if th > 1 { tw } else { 0 });
        for (((&p, uv), &zt), t) in out
            .pix
            .iter()
            .zip(&out.uv_t)
            .zip(&out.z_t)
            .zip(out.temp_c.iter_mut())
        {
            *t = f32::NAN;
            let Some(&zmin) = out.zbuf.get(p as usize) else {
                continue;
            };
            if zt > zmin + abs + rel * zt {
                continue;
            }
            let [u, v] = *uv;
            let u0 = (u as usize).min(u0max);
            let v0 = (v as usize).min(v0max);
            let (fu, fv) = (u - u0 as f32, v - v0 as f32);
            let i = v0 * tw + u0;
            if let (Some(&a), Some(&b), Some(&c), Some(&d)) = (
                tdata.get(i),
                tdata.get(i + du),
                tdata.get(i + dv),
                tdata.get(i + dv + du),
            ) {
                let top = a + (b - a) * fu;
                let bottom = c + (d - c) * fu;
                *t = top + (bottom - top) * fv;
            }
        }
        Ok(())
    }
}
