//! Depth -> thermal mapping (the paper's equations 1-3) with a z-buffer.
//!
//! For every valid depth pixel `(u_d, v_d)` with depth `z`:
//! `p_D = z · dist_D⁻¹(K_D⁻¹ (u_d, v_d, 1))` (eq. 1), `p_T = T_thermal_depth · p_D` (eq. 2),
//! `(u_t, v_t) = K_T · dist_T(p_T / z_T)` (eq. 3). The inverse distortion of the depth camera
//! is the expensive part and depends only on the pixel, so [`DepthToThermal::new`] computes
//! the ray of every depth pixel once. Points that project behind another surface (a z-buffer
//! over the thermal image at each point's nearest thermal pixel) take no temperature,
//! which keeps the hot pipe's colour off the wall behind it.
//!
//! [`DepthToThermal::map_into`] runs in two passes: project and z-buffer, then sample. A
//! large image is cut into row bands mapped on scoped threads, each band with its own
//! z-buffer, merged by `min` between the passes, so the result does not depend on the
//! number of threads. Both passes also have an AVX2 build (pass 2 with gathers), chosen at
//! run time where the CPU has it (the binary itself stays baseline x86_64).

//!
//! The per-pixel kernels of both passes (scalar and AVX2 builds of the same code) are in
//! `kernel`; this module holds the mapping's types and drives the passes.

use std::io::Write;
use std::path::Path;

use nalgebra::Matrix4;
use thiserror::Error;

use super::camera::{CameraError, CameraModel};
use super::images::{ironbow, quantile_range, DepthImage, ImageF32};
use crate::parallel::run_parallel;

mod kernel;

use kernel::{
    has_avx2, project_part, sample_part, Pass1Part, ProjectConsts, RayBlock, SampleConsts,
    ThermalGrid, LANES, ROUND_LIMIT,
};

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
    /// The thermal camera's distortion model is one the projection kernel has no form of
    /// (fisheye); the depth camera may have any model.
    #[error("thermal camera: the {0} model is not supported by the depth-to-thermal mapping (plumb_bob and rational_polynomial are); undistort the thermal image first")]
    ThermalModel(&'static str),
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
    /// Z-buffers over the thermal image, one per thread (scratch, kept to avoid
    /// reallocating).
    zbuf: Vec<f32>,
    /// Nearest thermal pixel index of each depth pixel, `u32::MAX` outside (scratch):
    /// storing it costs less than recomputing it in pass 2.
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

/// Most threads [`DepthToThermal::map_into`] uses by default: each one costs a thread spawn
/// per pass and its own z-buffer to fill and merge, which stops paying off beyond this.
const MAX_THREADS: usize = 8;

/// Fewest depth pixels a thread is given (~0.1 ms of work): below that the spawn costs
/// more than it saves, so small images run on the calling thread alone.
const MIN_PIXELS_PER_THREAD: usize = 1 << 15;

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
    /// Most threads one [`DepthToThermal::map_into`] call uses.
    threads: usize,
    /// Use the AVX2 build of the passes where the CPU has AVX2.
    avx2: bool,
}

impl DepthToThermal {
    /// Precomputes the depth camera's rays (the inverse distortion) once: ~35 ms for
    /// 640x480, so build one per camera pair and reuse it for every frame.
    pub fn new(
        depth_cam: &CameraModel,
        thermal_cam: &CameraModel,
        t_thermal_depth: &Matrix4<f64>,
        opts: MappingOptions,
    ) -> Result<Self, MappingError> {
        depth_cam.validate()?;
        thermal_cam.validate()?;
        if thermal_cam.distortion.model == super::camera::DistortionModel::Equidistant {
            return Err(MappingError::ThermalModel(
                thermal_cam.distortion.model.name(),
            ));
        }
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
                    b.x[k] = x as f32;
                    b.y[k] = y as f32;
                }
                b
            })
            .collect();
        let threads = std::thread::available_parallelism()
            .map_or(1, std::num::NonZeroUsize::get)
            .min(MAX_THREADS);
        Ok(Self {
            depth_cam: depth_cam.clone(),
            thermal_cam: thermal_cam.clone(),
            t,
            n: table.len(),
            blocks,
            opts,
            threads,
            avx2: true,
        })
    }

    /// The same mapping using at most `threads` threads per call (0 counts as 1; the default
    /// is the machine's parallelism, up to 8). The result does not depend on it.
    pub fn with_threads(mut self, threads: usize) -> Self {
        self.threads = threads.max(1);
        self
    }

    /// Most threads one [`DepthToThermal::map_into`] call uses.
    pub fn threads(&self) -> usize {
        self.threads
    }

    /// The same mapping with the AVX2 build of its passes allowed (the default, used where
    /// the CPU has AVX2) or not (the SSE2 build everywhere). The result does not depend on
    /// it: both builds compute the same operations in the same order.
    pub fn with_avx2(mut self, allow: bool) -> Self {
        self.avx2 = allow;
        self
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
    /// Large images are split into row bands mapped on several threads; each band has its
    /// own z-buffer and the buffers are merged by `min`, so the result is bit for bit the
    /// single-threaded one.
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
        out.pix.resize(n, u32::MAX);
        let tw = thermal.width as usize;
        let th = thermal.height as usize;
        let grid = ThermalGrid {
            max: [
                ((tw - 1) as f32).min(ROUND_LIMIT),
                ((th - 1) as f32).min(ROUND_LIMIT),
            ],
            width: thermal.width as i32,
        };
        let tc = &self.thermal_cam;
        let d = tc.distortion;
        let t = &self.t;
        // The hot loop runs in f32: at these magnitudes its rounding is ~1e-4 px.
        let k = ProjectConsts {
            r: [0, 1, 2].map(|r| [t[r][0] as f32, t[r][1] as f32, t[r][2] as f32]),
            t: [t[0][3] as f32, t[1][3] as f32, t[2][3] as f32],
            k: [d.k1 as f32, d.k2 as f32, d.k3 as f32],
            kd: [d.k4 as f32, d.k5 as f32, d.k6 as f32],
            p: [d.p1 as f32, d.p2 as f32],
            f: [tc.fx as f32, tc.fy as f32],
            c: [tc.cx as f32, tc.cy as f32],
            skew: tc.skew as f32,
            grid,
            avx2: self.avx2 && has_avx2(),
        };
        let s = SampleConsts {
            thermal: &thermal.data,
            tw: thermal.width as i32,
            u0max: tw.saturating_sub(2) as f32,
            v0max: th.saturating_sub(2) as f32,
            du: usize::from(tw > 1),
            dv: if th > 1 { tw } else { 0 },
            abs: self.opts.occlusion_abs_m as f32,
            rel: self.opts.occlusion_rel as f32,
            avx2: k.avx2,
        };
        let cells = tw * th;
        let threads = self.threads.min(n / MIN_PIXELS_PER_THREAD).max(1);
        if !self.run(out, depth, cells, threads, &k, &s) {
            // A thread could not be started: do it all again on this one, which gives the
            // same result.
            self.run(out, depth, cells, 1, &k, &s);
        }
        Ok(())
    }

    /// Both passes with the image cut into `parts` bands of whole blocks. False if a
    /// thread could not be started (the result is then incomplete).
    fn run(
        &self,
        out: &mut ThermalMapping,
        depth: &DepthImage,
        cells: usize,
        parts: usize,
        k: &ProjectConsts,
        s: &SampleConsts<'_>,
    ) -> bool {
        let per_band = self.blocks.len().div_ceil(parts.max(1)).max(1);
        let band = per_band * LANES;
        // Rounding the bands to whole blocks may leave fewer than asked for.
        let parts = self.blocks.len().div_ceil(per_band).max(1);
        // Every part fills its own buffer, so stale contents do not matter.
        out.zbuf.resize(cells * parts, f32::INFINITY);
        out.zbuf.truncate(cells * parts);
        let ThermalMapping {
            point_d,
            uv_t,
            z_t,
            temp_c,
            zbuf,
            pix,
            ..
        } = out;
        if parts == 1 {
            project_part(
                Pass1Part {
                    blocks: &self.blocks,
                    depth: &depth.data,
                    point_d,
                    uv_t,
                    z_t,
                    pix,
                    zbuf,
                },
                k,
            );
            sample_part((uv_t, z_t, pix), temp_c, zbuf, s);
            return true;
        }
        let work: Vec<Pass1Part<'_>> = self
            .blocks
            .chunks(band / LANES)
            .zip(depth.data.chunks(band))
            .zip(point_d.chunks_mut(band))
            .zip(uv_t.chunks_mut(band))
            .zip(z_t.chunks_mut(band))
            .zip(pix.chunks_mut(band))
            .zip(zbuf.chunks_mut(cells.max(1)))
            .map(
                |((((((blocks, depth), point_d), uv_t), z_t), pix), zbuf)| Pass1Part {
                    blocks,
                    depth,
                    point_d,
                    uv_t,
                    z_t,
                    pix,
                    zbuf,
                },
            )
            .collect();
        if !run_parallel(work, |p| project_part(p, k)) {
            return false;
        }
        // Min is exact and order-free, so the merged buffer does not depend on the split.
        let len = zbuf.len();
        let (merged, rest) = zbuf.split_at_mut(cells.min(len));
        for other in rest.chunks_exact(cells.max(1)) {
            for (m, &o) in merged.iter_mut().zip(other) {
                *m = if o < *m { o } else { *m };
            }
        }
        let merged = &*merged;
        let work: Vec<_> = uv_t
            .chunks(band)
            .zip(z_t.chunks(band))
            .zip(pix.chunks(band))
            .zip(temp_c.chunks_mut(band))
            .collect();
        run_parallel(work, |(((uv, z), p), t)| {
            sample_part((uv, z, p), t, merged, s)
        })
    }
}
