//! The hot loops of the depth -> thermal mapping: pass 1 (project a block of depth pixels
//! and lower the z-buffer) and pass 2 (sample the thermal image where the point is the
//! nearest surface), each as one body compiled twice, baseline and with AVX2, and chosen at
//! run time. They stay together: both passes share the block layout, the rounding tricks and
//! the dispatch, and must agree bit for bit.

/// Pixels per block of the hot loop (two SSE / one AVX register of f32).
pub(super) const LANES: usize = 8;

// Pass 1's z-buffer update order lists the eight lanes by hand.
const _: () = assert!(LANES == 8);

/// Precomputed rays of [`LANES`] consecutive depth pixels. Only the depth-frame ray is
/// stored (8 bytes a pixel, so a 640x480 table fits in L2): rotating it into the thermal
/// frame in the loop is cheaper than reading a second, rotated copy from memory.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct RayBlock {
    /// Normalised ray `(x, y, 1)` in the depth frame (f32: 1e-7 relative is ~1e-4 px).
    pub(super) x: [f32; LANES],
    /// See `x`.
    pub(super) y: [f32; LANES],
}

/// Per-call constants of [`project_block`] (extrinsics and thermal camera, f32).
pub(super) struct ProjectConsts {
    /// Rotation of `T_thermal_depth`, row-major.
    pub(super) r: [[f32; 3]; 3],
    /// Translation of `T_thermal_depth`.
    pub(super) t: [f32; 3],
    /// Radial numerator k1, k2, k3.
    pub(super) k: [f32; 3],
    /// Rational denominator k4, k5, k6 (zero for plumb_bob: the division is then by 1.0,
    /// which is exact, so plumb_bob results are unchanged).
    pub(super) kd: [f32; 3],
    pub(super) p: [f32; 2],
    pub(super) f: [f32; 2],
    pub(super) c: [f32; 2],
    pub(super) skew: f32,
    /// Where a thermal pixel index is defined.
    pub(super) grid: ThermalGrid,
    /// Run the AVX2 build of the passes.
    pub(super) avx2: bool,
}

/// 1.5 · 2^23: adding it to an `|x| < 2^22` leaves `x` rounded to an integer (ties to
/// even) in the low mantissa bits.
const ROUND_MAGIC: f32 = 12_582_912.0;

/// Largest coordinate [`round_i32`] is exact for; thermal pixels beyond it count as
/// outside the image (no thermal camera is 4 million pixels wide).
pub(super) const ROUND_LIMIT: f32 = 4_194_303.0;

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
pub(super) struct ThermalGrid {
    /// Largest valid thermal pixel coordinates (at most [`ROUND_LIMIT`]).
    pub(super) max: [f32; 2],
    pub(super) width: i32,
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
    let [k4, k5, k6] = c.kd;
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
        let radial =
            (1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1.0 + r2 * (k4 + r2 * (k5 + r2 * k6)));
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
pub(super) struct Pass1Part<'a> {
    pub(super) blocks: &'a [RayBlock],
    pub(super) depth: &'a [u16],
    pub(super) point_d: &'a mut [[f32; 3]],
    pub(super) uv_t: &'a mut [[f32; 2]],
    pub(super) z_t: &'a mut [f32],
    pub(super) pix: &'a mut [u32],
    /// This part's own z-buffer over the whole thermal image.
    pub(super) zbuf: &'a mut [f32],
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
pub(super) fn has_avx2() -> bool {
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
pub(super) fn project_part(part: Pass1Part<'_>, c: &ProjectConsts) {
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
pub(super) struct SampleConsts<'a> {
    /// Thermal image (°C), row-major.
    pub(super) thermal: &'a [f32],
    /// Thermal image width.
    pub(super) tw: i32,
    /// Largest top-left corner of a bilinear cell (clamped at the last column/row, as
    /// `ImageF32::bilinear` does).
    pub(super) u0max: f32,
    /// See `u0max`.
    pub(super) v0max: f32,
    /// Offset of the right and lower neighbours (0 on a one-pixel-wide/high image).
    pub(super) du: usize,
    /// See `du`.
    pub(super) dv: usize,
    /// Occlusion tolerance: absolute (m) and relative to depth.
    pub(super) abs: f32,
    /// See `abs`.
    pub(super) rel: f32,
    /// Run the AVX2 build of the passes.
    pub(super) avx2: bool,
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
pub(super) fn sample_part(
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
