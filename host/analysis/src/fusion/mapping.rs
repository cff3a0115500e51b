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

use std::io::Write;
use std::path::Path;

use nalgebra::Matrix4;
use thiserror::Error;

use super::camera::{CameraError, CameraModel};
use super::images::{ironbow, quantile_range, DepthImage, ImageF32};
use crate::parallel::run_parallel;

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

/// Pixels per block of the hot loop (two SSE / one AVX register of f32).
const LANES: usize = 8;

// Pass 1's z-buffer update order lists the eight lanes by hand.
const _: () = assert!(LANES == 8);

/// Most threads [`DepthToThermal::map_into`] uses by default: each one costs a thread spawn
/// per pass and its own z-buffer to fill and merge, which stops paying off beyond this.
const MAX_THREADS: usize = 8;

/// Fewest depth pixels a thread is given (~0.1 ms of work): below that the spawn costs
/// more than it saves, so small images run on the calling thread alone.
const MIN_PIXELS_PER_THREAD: usize = 1 << 15;

/// Precomputed rays of [`LANES`] consecutive depth pixels. Only the depth-frame ray is
/// stored (8 bytes a pixel, so a 640x480 table fits in L2): rotating it into the thermal
/// frame in the loop is cheaper than reading a second, rotated copy from memory.
#[derive(Debug, Clone, Copy, Default)]
struct RayBlock {
    /// Normalised ray `(x, y, 1)` in the depth frame (f32: 1e-7 relative is ~1e-4 px).
    x: [f32; LANES],
    /// See `x`.
    y: [f32; LANES],
}

/// Per-call constants of [`project_block`] (extrinsics and thermal camera, f32).
struct ProjectConsts {
    /// Rotation of `T_thermal_depth`, row-major.
    r: [[f32; 3]; 3],
    /// Translation of `T_thermal_depth`.
    t: [f32; 3],
    k: [f32; 3],
    p: [f32; 2],
    f: [f32; 2],
    c: [f32; 2],
    skew: f32,
    /// Where a thermal pixel index is defined.
    grid: ThermalGrid,
    /// Run the AVX2 build of the passes.
    avx2: bool,
}

/// 1.5 · 2^23: adding it to an `|x| < 2^22` leaves `x` rounded to an integer (ties to
/// even) in the low mantissa bits.
const ROUND_MAGIC: f32 = 12_582_912.0;

/// Largest coordinate [`round_i32`] is exact for; thermal pixels beyond it count as
/// outside the image (no thermal camera is 4 million pixels wide).
const ROUND_LIMIT: f32 = 4_194_303.0;

/// `x` rounded to the nearest integer (ties to even) for `|x| <= ROUND_LIMIT`, garbage
/// otherwise. A float add and integer ops, because `as i32` saturates and checks for NaN
/// per lane, which keeps LLVM from vectorising the loops it sits in (SSE2 has no
/// saturating conversion).
#[inline(always)]
fn round_i32(x: f32) -> i32 {
    ((x + ROUND_MAGIC).to_bits() as i32).wrapping_sub(ROUND_MAGIC.to_bits() as i32)
}

/// `x` rounded down, for `|x| <= ROUND_LIMIT` (see [`round_i32`]).
#[inline(always)]
fn floor_i32(x: f32) -> i32 {
    let r = round_i32(x);
    r.wrapping_sub(i32::from(r as f32 > x))
}

/// The thermal image's extent, shared by both passes so they agree on every point's
/// nearest thermal pixel. Indices are exact below 2^31 thermal pixels; past that (an 8 GiB
/// image) a point may land in a wrong cell, never outside the buffers.
#[derive(Clone, Copy)]
struct ThermalGrid {
    /// Largest valid thermal pixel coordinates (at most [`ROUND_LIMIT`]).
    max: [f32; 2],
    width: i32,
}

impl ThermalGrid {
    /// Whether `(u, v)` lies on the thermal image (false for NaN).
    #[inline(always)]
    fn inside(&self, u: f32, v: f32) -> bool {
        (u >= 0.0) & (v >= 0.0) & (u <= self.max[0]) & (v <= self.max[1])
    }

    /// Index of the nearest thermal pixel (ties to even), `u32::MAX` outside. Branch-free (a select and
    /// wrapping arithmetic on a value the select discards) so it vectorises.
    #[inline(always)]
    fn nearest(&self, u: f32, v: f32) -> u32 {
        let j = round_i32(v)
            .wrapping_mul(self.width)
            .wrapping_add(round_i32(u));
        if self.inside(u, v) {
            j as u32
        } else {
            u32::MAX
        }
    }
}

/// Outputs of [`project_block`].
struct ProjectedBlock {
    /// Point in the depth frame (m), NaN if invalid.
    p: [[f32; LANES]; 3],
    /// Depth in the thermal frame (m).
    z_t: [f32; LANES],
    /// Thermal pixel coordinates.
    u: [f32; LANES],
    /// See `u`.
    v: [f32; LANES],
    /// Nearest thermal pixel index, `u32::MAX` outside the thermal image.
    pix: [u32; LANES],
}

/// Eqs. 1-3 for one block. Branch-free on purpose (selects, non-short-circuit `&`, rounding
/// by a float add) so LLVM turns the loop into SIMD: invalid depth (0) and points behind
/// the thermal camera become NaN, and NaN fails the bounds test.
#[inline(always)]
fn project_block(blk: &RayBlock, raw: &[u16; LANES], c: &ProjectConsts) -> ProjectedBlock {
    let mut o = ProjectedBlock {
        p: [[0.0; LANES]; 3],
        z_t: [0.0; LANES],
        u: [0.0; LANES],
        v: [0.0; LANES],
        pix: [0; LANES],
    };
    let [k1, k2, k3] = c.k;
    let [p1, p2] = c.p;
    let r = &c.r;
    // One counted loop indexing fixed-size arrays is the form LLVM vectorises best.
    #[allow(clippy::needless_range_loop)]
    for i in 0..LANES {
        let zr = f32::from(raw[i]);
        let zm = if zr == 0.0 { f32::NAN } else { zr * 1e-3 };
        let (xd, yd) = (blk.x[i] * zm, blk.y[i] * zm);
        o.p[0][i] = xd;
        o.p[1][i] = yd;
        o.p[2][i] = zm;
        let xt = r[0][0] * xd + r[0][1] * yd + r[0][2] * zm + c.t[0];
        let yt = r[1][0] * xd + r[1][1] * yd + r[1][2] * zm + c.t[1];
        let zt = r[2][0] * xd + r[2][1] * yd + r[2][2] * zm + c.t[2];
        o.z_t[i] = zt;
        let inv = if zt > 1e-6 { 1.0 / zt } else { f32::NAN };
        let (xn, yn) = (xt * inv, yt * inv);
        let r2 = xn * xn + yn * yn;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        let xy2 = 2.0 * xn * yn;
        let xdd = xn * radial + p1 * xy2 + p2 * (r2 + 2.0 * xn * xn);
        let ydd = yn * radial + p1 * (r2 + 2.0 * yn * yn) + p2 * xy2;
        let (u, v) = (c.f[0] * xdd + c.skew * ydd + c.c[0], c.f[1] * ydd + c.c[1]);
        o.u[i] = u;
        o.v[i] = v;
        o.pix[i] = c.grid.nearest(u, v);
    }
    o
}

/// Output slices of one thread's share of pass 1 (equal lengths, whole blocks but for the
/// image's last one).
struct Pass1Part<'a> {
    blocks: &'a [RayBlock],
    depth: &'a [u16],
    point_d: &'a mut [[f32; 3]],
    uv_t: &'a mut [[f32; 2]],
    z_t: &'a mut [f32],
    pix: &'a mut [u32],
    /// This part's own z-buffer over the whole thermal image.
    zbuf: &'a mut [f32],
}

/// `zbuf[pix] = min(zbuf[pix], zt)`; nothing for `u32::MAX`. A scatter, so scalar; done
/// in pass 1 so its outputs are not read back for it. `zt` is finite wherever the index is
/// valid, and a select beats a branch on neighbours that keep hitting the same thermal
/// pixel.
#[inline(always)]
fn lower(zbuf: &mut [f32], pix: u32, zt: f32) {
    if let Some(b) = zbuf.get_mut(pix as usize) {
        *b = if zt < *b { zt } else { *b };
    }
}

/// Whether this CPU runs the AVX2 builds of the passes (checked once, then cached by std).
fn has_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Pass 1 (eqs. 1-3 and the z-buffer) over one part, in AVX2 (eight f32 lanes per
/// instruction instead of SSE2's four) where the CPU has it. Both builds compile the same
/// code without FMA contraction, so their results are bit-identical. The crate's `unsafe` is
/// here and in pass 2: calling a `#[target_feature]` function needs it, and the feature
/// check behind `c.avx2` is what makes the call sound.
#[allow(unsafe_code)]
fn project_part(part: Pass1Part<'_>, c: &ProjectConsts) {
    #[cfg(target_arch = "x86_64")]
    if c.avx2 {
        // SAFETY: `avx2` is only set where the CPU supports AVX2 (`has_avx2`), the only
        // feature the function is compiled for.
        unsafe { project_part_avx2(part, c) };
        return;
    }
    project_part_body(part, c);
}

/// [`project_part_body`] compiled for AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn project_part_avx2(part: Pass1Part<'_>, c: &ProjectConsts) {
    project_part_body(part, c);
}

/// Pass 1 over one part (inlined into each build of [`project_part`]).
#[inline(always)]
fn project_part_body(part: Pass1Part<'_>, c: &ProjectConsts) {
    let Pass1Part {
        blocks,
        depth,
        point_d,
        uv_t,
        z_t,
        pix,
        zbuf,
    } = part;
    zbuf.fill(f32::INFINITY);
    let mut blocks = blocks.iter();
    let n = depth
        .len()
        .min(point_d.len())
        .min(uv_t.len())
        .min(z_t.len())
        .min(pix.len());
    let full = n - n % LANES;
    let (raw, raw_tail) = depth.split_at(full);
    let (pd, pd_tail) = point_d.split_at_mut(full);
    let (uv, uv_tail) = uv_t.split_at_mut(full);
    let (zo, zo_tail) = z_t.split_at_mut(full);
    let (px, px_tail) = pix.split_at_mut(full);
    for (((((raw, pd), uv), zo), px), blk) in raw
        .chunks_exact(LANES)
        .zip(pd.chunks_exact_mut(LANES))
        .zip(uv.chunks_exact_mut(LANES))
        .zip(zo.chunks_exact_mut(LANES))
        .zip(px.chunks_exact_mut(LANES))
        .zip(blocks.by_ref())
    {
        // Fixed-size views let LLVM drop every bound check inside the block.
        let (Ok(raw), Ok(pd), Ok(uv), Ok(zo), Ok(px)) = (
            <&[u16; LANES]>::try_from(raw),
            <&mut [[f32; 3]; LANES]>::try_from(pd),
            <&mut [[f32; 2]; LANES]>::try_from(uv),
            <&mut [f32; LANES]>::try_from(zo),
            <&mut [u32; LANES]>::try_from(px),
        ) else {
            continue;
        };
        let o = project_block(blk, raw, c);
        // Each output in a loop of its own, which LLVM turns into vector shuffles.
        for (i, pd) in pd.iter_mut().enumerate() {
            *pd = [o.p[0][i], o.p[1][i], o.p[2][i]];
        }
        for (i, uv) in uv.iter_mut().enumerate() {
            *uv = [o.u[i], o.v[i]];
        }
        *zo = o.z_t;
        *px = o.pix;
        // Neighbouring depth pixels often share a thermal pixel, and each `lower` of one
        // cell waits for the store before it. Even lanes first, then odd, so back-to-back
        // updates hit different cells and overlap (min does not care about the order).
        for i in [0, 2, 4, 6, 1, 3, 5, 7] {
            lower(zbuf, o.pix[i], o.z_t[i]);
        }
    }
    // The image's last, partial block: zero depth (invalid) pads the missing lanes.
    if let Some(blk) = blocks.next() {
        let mut raw = [0u16; LANES];
        for (a, &b) in raw.iter_mut().zip(raw_tail) {
            *a = b;
        }
        let o = project_block(blk, &raw, c);
        let outs = pd_tail.iter_mut().zip(uv_tail).zip(zo_tail).zip(px_tail);
        for (i, (((pd, uv), zo), px)) in outs.enumerate() {
            *pd = [o.p[0][i], o.p[1][i], o.p[2][i]];
            *uv = [o.u[i], o.v[i]];
            *zo = o.z_t[i];
            *px = o.pix[i];
            lower(zbuf, o.pix[i], o.z_t[i]);
        }
    }
}

/// Per-call constants of pass 2.
struct SampleConsts<'a> {
    /// Thermal image (°C), row-major.
    thermal: &'a [f32],
    /// Thermal image width.
    tw: i32,
    /// Largest top-left corner of a bilinear cell (clamped at the last column/row, as
    /// `ImageF32::bilinear` does).
    u0max: f32,
    /// See `u0max`.
    v0max: f32,
    /// Offset of the right and lower neighbours (0 on a one-pixel-wide/high image).
    du: usize,
    /// See `du`.
    dv: usize,
    /// Occlusion tolerance: absolute (m) and relative to depth.
    abs: f32,
    /// See `abs`.
    rel: f32,
    /// Run the AVX2 build of the passes.
    avx2: bool,
}

/// Pixels per block of pass 2. Longer than [`LANES`] because its blocks are three loops
/// (index arithmetic, scalar loads, blending) that LLVM only vectorises as loops.
const SAMPLE: usize = 64;

/// The z-buffer entry of each point's thermal pixel and the four corners of its bilinear
/// cell (top-left index `base`), one scalar load at a time. Out-of-range indices (never
/// made for points inside the image) read as NaN.
#[inline(always)]
fn load_cells(
    base: &[u32; SAMPLE],
    pix: &[u32; SAMPLE],
    zbuf: &[f32],
    c: &SampleConsts<'_>,
    zmin: &mut [f32; SAMPLE],
    q: &mut [[f32; SAMPLE]; 4],
) {
    let t = c.thermal;
    let get = |j: usize| t.get(j).copied().unwrap_or(f32::NAN);
    for i in 0..SAMPLE {
        zmin[i] = zbuf.get(pix[i] as usize).copied().unwrap_or(f32::NAN);
        let j = base[i] as usize;
        q[0][i] = get(j);
        q[1][i] = get(j.wrapping_add(c.du));
        q[2][i] = get(j.wrapping_add(c.dv));
        q[3][i] = get(j.wrapping_add(c.dv + c.du));
    }
}

/// [`load_cells`] with AVX2 gathers, eight lanes per instruction: the scalar loads and
/// their bound checks are most of pass 2's time. Every index is clamped into its slice
/// first, which keeps the gathers in bounds whatever the indices hold; for points inside
/// the image (the only lanes whose values are used) the clamp changes nothing, so the
/// result is [`load_cells`]'s bit for bit. Slices too large for 32-bit gather indices take
/// the scalar path.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(unsafe_code)]
fn load_cells_avx2(
    base: &[u32; SAMPLE],
    pix: &[u32; SAMPLE],
    zbuf: &[f32],
    c: &SampleConsts<'_>,
    zmin: &mut [f32; SAMPLE],
    q: &mut [[f32; SAMPLE]; 4],
) {
    use std::arch::x86_64::{
        __m256i, _mm256_add_epi32, _mm256_i32gather_ps, _mm256_loadu_si256, _mm256_min_epu32,
        _mm256_set1_epi32, _mm256_storeu_ps,
    };
    let t = c.thermal;
    let reach = c.du + c.dv;
    let fits = |len: usize, least: usize| len >= least && len <= i32::MAX as usize;
    if !fits(t.len(), reach + 1) || !fits(zbuf.len(), 1) {
        load_cells(base, pix, zbuf, c, zmin, q);
        return;
    }
    // Largest top-left index whose cell lies in the image, largest z-buffer index; both
    // below 2^31 (checked above), so they are valid non-negative i32 gather indices.
    let tmax = _mm256_set1_epi32((t.len() - 1 - reach) as i32);
    let zmax = _mm256_set1_epi32((zbuf.len() - 1) as i32);
    let offsets = [0, c.du, c.dv, reach].map(|o| _mm256_set1_epi32(o as i32));
    for k in (0..SAMPLE).step_by(8) {
        // SAFETY: `k + 8 <= SAMPLE`, so every load and store stays inside its array; every
        // gather index is clamped to `0..=len - 1` of the slice it reads (`min` of unsigned
        // lanes, then `base + offset <= tmax + reach = len - 1`), and AVX2 is enabled.
        unsafe {
            let b = _mm256_loadu_si256(base.as_ptr().add(k).cast::<__m256i>());
            let b = _mm256_min_epu32(b, tmax);
            for (off, qc) in offsets.iter().zip(q.iter_mut()) {
                let g = _mm256_i32gather_ps::<4>(t.as_ptr(), _mm256_add_epi32(b, *off));
                _mm256_storeu_ps(qc.as_mut_ptr().add(k), g);
            }
            let p = _mm256_loadu_si256(pix.as_ptr().add(k).cast::<__m256i>());
            let p = _mm256_min_epu32(p, zmax);
            let g = _mm256_i32gather_ps::<4>(zbuf.as_ptr(), p);
            _mm256_storeu_ps(zmin.as_mut_ptr().add(k), g);
        }
    }
}

/// Pass 2 for one block: the temperature (bilinear, f32) where the point is the nearest
/// surface seen by its thermal pixel; a point well behind it is occluded. (A wider
/// footprint would also reject grazing-angle floors.) Index arithmetic and blending are
/// lane-parallel, and so are the loads from the z-buffer and the image in the AVX2 build
/// (gathers; scalar loads in the SSE2 build).
#[inline(always)]
fn sample_block<const GATHER: bool>(
    uv: &[[f32; 2]; SAMPLE],
    zt: &[f32; SAMPLE],
    pix: &[u32; SAMPLE],
    zbuf: &[f32],
    c: &SampleConsts<'_>,
    out: &mut [f32; SAMPLE],
) {
    let mut base = [0u32; SAMPLE];
    let mut fu = [0f32; SAMPLE];
    let mut fv = [0f32; SAMPLE];
    let mut inside = [false; SAMPLE];
    #[allow(clippy::needless_range_loop)]
    for i in 0..SAMPLE {
        let [u, v] = uv[i];
        let ins = pix[i] != u32::MAX;
        inside[i] = ins;
        // Outside lanes take the (harmless) cell 0 and are masked at the end.
        let (u, v) = (if ins { u } else { 0.0 }, if ins { v } else { 0.0 });
        let u0 = floor_i32(u.min(c.u0max));
        let v0 = floor_i32(v.min(c.v0max));
        fu[i] = u - u0 as f32;
        fv[i] = v - v0 as f32;
        base[i] = v0.wrapping_mul(c.tw).wrapping_add(u0) as u32;
    }
    let mut zmin = [0f32; SAMPLE];
    let mut q = [[0f32; SAMPLE]; 4];
    #[cfg(target_arch = "x86_64")]
    if GATHER {
        // SAFETY: `GATHER` is only set in the AVX2 build of pass 2 (`sample_part_avx2`),
        // which runs only where the CPU has AVX2.
        #[allow(unsafe_code)]
        unsafe {
            load_cells_avx2(&base, pix, zbuf, c, &mut zmin, &mut q)
        };
    } else {
        load_cells(&base, pix, zbuf, c, &mut zmin, &mut q);
    }
    #[cfg(not(target_arch = "x86_64"))]
    load_cells(&base, pix, zbuf, c, &mut zmin, &mut q);
    #[allow(clippy::needless_range_loop)]
    for i in 0..SAMPLE {
        let top = q[0][i] + (q[1][i] - q[0][i]) * fu[i];
        let bottom = q[2][i] + (q[3][i] - q[2][i]) * fu[i];
        let temp = top + (bottom - top) * fv[i];
        let z = zt[i];
        // `z` and `zmin` are finite on every lane inside the image.
        let visible = inside[i] & (z <= zmin[i] + c.abs + c.rel * z);
        out[i] = if visible { temp } else { f32::NAN };
    }
}

/// Pass 2 over one part, in AVX2 where the CPU has it (see [`project_part`]).
#[allow(unsafe_code)]
fn sample_part(
    inputs: (&[[f32; 2]], &[f32], &[u32]),
    temp_c: &mut [f32],
    zbuf: &[f32],
    c: &SampleConsts<'_>,
) {
    #[cfg(target_arch = "x86_64")]
    if c.avx2 {
        // SAFETY: as in `project_part`.
        unsafe { sample_part_avx2(inputs, temp_c, zbuf, c) };
        return;
    }
    sample_part_body::<false>(inputs, temp_c, zbuf, c);
}

/// [`sample_part_body`] compiled for AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn sample_part_avx2(
    inputs: (&[[f32; 2]], &[f32], &[u32]),
    temp_c: &mut [f32],
    zbuf: &[f32],
    c: &SampleConsts<'_>,
) {
    sample_part_body::<true>(inputs, temp_c, zbuf, c);
}

/// Pass 2 over one part (inlined into each build of [`sample_part`]).
#[inline(always)]
fn sample_part_body<const GATHER: bool>(
    (uv_t, z_t, pix): (&[[f32; 2]], &[f32], &[u32]),
    temp_c: &mut [f32],
    zbuf: &[f32],
    c: &SampleConsts<'_>,
) {
    let n = temp_c.len().min(uv_t.len()).min(z_t.len()).min(pix.len());
    let split = n - n % SAMPLE;
    let (tc, tc_tail) = temp_c.split_at_mut(split);
    let (uv, uv_tail) = uv_t.split_at(split);
    let (zo, zo_tail) = z_t.split_at(split);
    let (px, px_tail) = pix.split_at(split);
    for (((tc, uv), zo), px) in tc
        .chunks_exact_mut(SAMPLE)
        .zip(uv.chunks_exact(SAMPLE))
        .zip(zo.chunks_exact(SAMPLE))
        .zip(px.chunks_exact(SAMPLE))
    {
        if let (Ok(tc), Ok(uv), Ok(zo), Ok(px)) =
            (tc.try_into(), uv.try_into(), zo.try_into(), px.try_into())
        {
            sample_block::<GATHER>(uv, zo, px, zbuf, c, tc);
        }
    }
    // The partial last block, padded with points outside the thermal image.
    if !tc_tail.is_empty() {
        let mut uv = [[f32::NAN; 2]; SAMPLE];
        let mut zo = [f32::NAN; SAMPLE];
        let mut px = [u32::MAX; SAMPLE];
        for (((a, b), (y, &z)), (p, &q)) in uv
            .iter_mut()
            .zip(uv_tail)
            .zip(zo.iter_mut().zip(zo_tail))
            .zip(px.iter_mut().zip(px_tail))
        {
            *a = *b;
            *y = z;
            *p = q;
        }
        let mut o = [f32::NAN; SAMPLE];
        sample_block::<GATHER>(&uv, &zo, &px, zbuf, c, &mut o);
        for (t, &v) in tc_tail.iter_mut().zip(&o) {
            *t = v;
        }
    }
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
