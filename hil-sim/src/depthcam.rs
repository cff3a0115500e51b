//! The simulated depth camera: an active-stereo RGB-D sensor on the PTU's tilt stage, beside
//! the beams, answering grab requests of [`apache_protocol::depthcam`] with depth frames.
//!
//! Defaults are those of an Intel RealSense D435 (datasheet rev. 0.9 / 2023): 87° × 58°
//! depth field of view, 848 × 480 native depth pixels, here after the SDK's decimation filter
//! (factor 4) to 212 × 120; 50 mm stereo baseline; min Z 0.28 m; ranges reported up to 10 m;
//! 30 frames per second. The sensor behaviour modelled:
//!
//! - **Range noise growing with distance squared**, the stereo RMS error
//!   `σz = z² · subpixel / (f_native · baseline)` (datasheet: 0.08 subpixel, so 1.4 cm at
//!   2 m, 23 cm at 8 m), Gaussian per pixel.
//! - **Minimum and maximum range**: no return closer than `min_range_m` or beyond
//!   `max_range_m` (the window of the lab shows nothing).
//! - **Grazing angles**: no return beyond `grazing_max_deg` of incidence.
//! - **Dark and shiny surfaces**: objects the scene lists under `[depth_camera] dark` /
//!   `shiny` drop returns (dark: with probability `dark_dropout`; shiny: specular, so
//!   everywhere except near head-on incidence, within `shiny_lobe_deg`).
//! - **Depth edges**: a pixel whose neighbour is more than `edge_jump_m` nearer loses its
//!   return with probability `edge_dropout` (the stereo occlusion band), and a pixel on
//!   either side of such an edge becomes a **flying pixel** with probability `flying_prob`: a
//!   depth blended between the near and the far surface.
//!
//! The camera's optical centre is `mount_m` (x forward along the beam, y left, z up) from
//! the PTU's axes' intersection, on the tilt stage, so it turns and tilts with the beams and
//! its optical axis stays parallel to them. A grab request is exposed at the next frame
//! instant (`1 / fps`), at the PTU's actual pose then, and the frame leaves `latency_s`
//! later. Everything is seeded: equal seeds give equal frames.
//!
//! Faults (from the fault schedule, `crate::faults`): a **sensor fault** makes the camera
//! answer every request with the frame's FAULT status bit set and no depths, as a real
//! camera reports a failed imager; a **silent** camera drops the requests it gets (a hung
//! firmware or a pulled cable).

use apache_protocol::depthcam::{
    emit_frame, DepthStatus, FrameHeader, GrabRequest, Intrinsics, REQUEST_LEN, REQUEST_MAGIC,
};
use nalgebra::Vector3;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::scene::{HitKind, Scene};

/// Parameters of the simulated depth camera (the scene's `[depth_camera]` table).
#[derive(Debug, Clone, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct DepthCamConfig {
    /// Whether the head carries the camera.
    pub enabled: bool,
    /// Horizontal field of view, degrees.
    pub hfov_deg: f64,
    /// Vertical field of view, degrees.
    pub vfov_deg: f64,
    /// Image width, pixels (after decimation).
    pub width: u16,
    /// Image height, pixels.
    pub height: u16,
    /// Native (undecimated) focal length, pixels: the stereo noise scales with it.
    pub native_focal_px: f64,
    /// Stereo baseline, m.
    pub baseline_m: f64,
    /// RMS disparity error, pixels.
    pub subpixel: f64,
    /// No return nearer than this, m.
    pub min_range_m: f64,
    /// No return beyond this, m.
    pub max_range_m: f64,
    /// No return beyond this angle of incidence, degrees.
    pub grazing_max_deg: f64,
    /// Depth jump between neighbours that makes an edge, m.
    pub edge_jump_m: f64,
    /// Probability that the far pixel at an edge has no return.
    pub edge_dropout: f64,
    /// Probability that a pixel at an edge is a flying pixel.
    pub flying_prob: f64,
    /// Probability that a pixel on a dark object has no return.
    pub dark_dropout: f64,
    /// Half-angle of the specular lobe within which a shiny object still returns, degrees.
    pub shiny_lobe_deg: f64,
    /// Frame rate, Hz.
    pub fps: f64,
    /// Exposure to the frame's last byte leaving the camera, s.
    pub latency_s: f64,
    /// Optical centre from the PTU axes, on the tilt stage: `[forward, left, up]`, m.
    pub mount_m: [f64; 3],
    /// Objects with dark (absorbing) surfaces, e.g. `"box[0]"`.
    pub dark: Vec<String>,
    /// Objects with shiny (specular) surfaces, e.g. `"cylinder[1]"`.
    pub shiny: Vec<String>,
}

impl Default for DepthCamConfig {
    fn default() -> Self {
        DepthCamConfig {
            enabled: true,
            hfov_deg: 87.0,
            vfov_deg: 58.0,
            width: 212,
            height: 120,
            native_focal_px: 424.0 / (43.5f64).to_radians().tan(),
            baseline_m: 0.050,
            subpixel: 0.08,
            min_range_m: 0.28,
            max_range_m: 10.0,
            grazing_max_deg: 80.0,
            edge_jump_m: 0.15,
            edge_dropout: 0.5,
            flying_prob: 0.3,
            dark_dropout: 0.7,
            shiny_lobe_deg: 25.0,
            fps: 30.0,
            latency_s: 0.04,
            mount_m: [0.05, 0.09, 0.06],
            dark: Vec::new(),
            shiny: Vec::new(),
        }
    }
}

impl DepthCamConfig {
    /// The pinhole intrinsics of the image.
    pub fn intrinsics(&self) -> Intrinsics {
        let (w, h) = (f64::from(self.width), f64::from(self.height));
        Intrinsics {
            fx: (w / 2.0 / (self.hfov_deg / 2.0).to_radians().tan()) as f32,
            fy: (h / 2.0 / (self.vfov_deg / 2.0).to_radians().tan()) as f32,
            cx: (w / 2.0) as f32,
            cy: (h / 2.0) as f32,
        }
    }

    /// Checks the parameters; `objects` are the scene's `(kind, count)` for the `dark` and
    /// `shiny` lists. The error names the key and what is wrong.
    pub fn validate(&self, objects: &[(&str, usize)]) -> Result<(), (&'static str, String)> {
        let pos = |k: &'static str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err((k, format!("must be positive and finite, not {v}")))
            }
        };
        let prob = |k: &'static str, v: f64| {
            if (0.0..=1.0).contains(&v) {
                Ok(())
            } else {
                Err((k, format!("must be a probability in 0..1, not {v}")))
            }
        };
        for (k, v) in [("hfov_deg", self.hfov_deg), ("vfov_deg", self.vfov_deg)] {
            pos(k, v)?;
            if v >= 170.0 {
                return Err((
                    k,
                    format!("a pinhole camera sees less than 170 degrees, not {v}"),
                ));
            }
        }
        let max = apache_protocol::depthcam::MAX_WIDTH;
        let maxh = apache_protocol::depthcam::MAX_HEIGHT;
        if self.width == 0 || self.width > max {
            return Err(("width", format!("must be 1..={max}")));
        }
        if self.height == 0 || self.height > maxh {
            return Err(("height", format!("must be 1..={maxh}")));
        }
        pos("native_focal_px", self.native_focal_px)?;
        pos("baseline_m", self.baseline_m)?;
        pos("fps", self.fps)?;
        pos("max_range_m", self.max_range_m)?;
        pos("edge_jump_m", self.edge_jump_m)?;
        for (k, v) in [
            ("subpixel", self.subpixel),
            ("min_range_m", self.min_range_m),
            ("latency_s", self.latency_s),
            ("grazing_max_deg", self.grazing_max_deg),
            ("shiny_lobe_deg", self.shiny_lobe_deg),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err((k, format!("must be finite and not negative, not {v}")));
            }
        }
        if self.min_range_m >= self.max_range_m {
            return Err(("min_range_m", "must be below max_range_m".into()));
        }
        prob("edge_dropout", self.edge_dropout)?;
        prob("flying_prob", self.flying_prob)?;
        prob("dark_dropout", self.dark_dropout)?;
        if !self.mount_m.iter().all(|v| v.is_finite() && v.abs() < 2.0) {
            return Err((
                "mount_m",
                "must be finite and within 2 m of the axes".into(),
            ));
        }
        for (key, list) in [("dark", &self.dark), ("shiny", &self.shiny)] {
            for name in list {
                let ok = name
                    .trim()
                    .strip_suffix(']')
                    .and_then(|s| s.split_once('['))
                    .and_then(|(kind, i)| {
                        let i: usize = i.parse().ok()?;
                        objects
                            .iter()
                            .find(|(k, _)| *k == kind)
                            .map(|(_, n)| i < *n)
                    })
                    .unwrap_or(false);
                if !ok {
                    return Err((
                        key,
                        format!("{name:?} is not an object of the scene (e.g. \"box[0]\")"),
                    ));
                }
            }
        }
        Ok(())
    }

    /// The range noise σ at depth `z`, m.
    pub fn sigma_m(&self, z: f64) -> f64 {
        z * z * self.subpixel / (self.native_focal_px * self.baseline_m)
    }

    fn listed(list: &[String], kind: HitKind, object: usize) -> bool {
        let name = format!("{}[{object}]", kind.name());
        list.iter().any(|s| s.trim() == name)
    }
}

/// The surface a noise-free camera ray met.
#[derive(Debug, Clone, Copy)]
struct Px {
    z: f64,
    cos_inc: f64,
    kind: HitKind,
    object: usize,
}

/// The simulated depth camera.
#[derive(Debug, Clone)]
pub struct DepthCam {
    cfg: DepthCamConfig,
    rng: ChaCha8Rng,
    seq: u32,
    rx: Vec<u8>,
    tx: Vec<u8>,
    /// Request ids waiting for the next frame instant.
    pending: Vec<u32>,
    /// Frames exposed, with the time they are sent.
    outgoing: Vec<(f64, Vec<u8>)>,
    next_k: u64,
    fault: bool,
    silent: bool,
}

impl DepthCam {
    /// A camera with the given parameters and noise seed.
    pub fn new(cfg: DepthCamConfig, seed: u64) -> Self {
        DepthCam {
            cfg,
            rng: ChaCha8Rng::seed_from_u64(seed),
            seq: 0,
            rx: Vec::new(),
            tx: Vec::new(),
            pending: Vec::new(),
            outgoing: Vec::new(),
            next_k: 1,
            fault: false,
            silent: false,
        }
    }

    /// Switches the sensor fault on or off: while on, frames carry the FAULT bit and no
    /// depths.
    pub fn set_fault(&mut self, on: bool) {
        self.fault = on;
    }

    /// Switches silence on or off: while on, requests are dropped unanswered (including
    /// those waiting for the next frame instant).
    pub fn set_silent(&mut self, on: bool) {
        self.silent = on;
        if on {
            self.pending.clear();
        }
    }

    /// The parameters.
    pub fn config(&self) -> &DepthCamConfig {
        &self.cfg
    }

    /// Bytes from the host: grab requests (anything else is skipped up to the next magic).
    pub fn push_rx(&mut self, bytes: &[u8]) {
        self.rx.extend_from_slice(bytes);
        loop {
            let Some(start) = self.rx.windows(4).position(|w| w == REQUEST_MAGIC) else {
                // Keep a possible partial magic at the end.
                let keep = self.rx.len().min(3);
                self.rx.drain(..self.rx.len() - keep);
                return;
            };
            self.rx.drain(..start);
            if self.rx.len() < REQUEST_LEN {
                return;
            }
            match GrabRequest::parse(&self.rx) {
                Ok(r) => {
                    if self.cfg.enabled && !self.silent && self.pending.len() < 16 {
                        self.pending.push(r.id);
                    }
                    self.rx.drain(..REQUEST_LEN);
                }
                Err(e) => {
                    tracing::debug!(error = %e, "depthcam: bad request");
                    self.rx.drain(..1);
                }
            }
        }
    }

    /// Moves the bytes the camera has sent into `out`.
    pub fn drain_tx(&mut self, out: &mut Vec<u8>) {
        out.append(&mut self.tx);
    }

    /// Advances to `t_s` with the PTU at `(pan_deg, tilt_deg)`: exposes pending requests at
    /// frame instants and sends the frames whose latency has passed.
    pub fn step(&mut self, t_s: f64, pan_deg: f64, tilt_deg: f64, scene: &Scene) {
        let period = 1.0 / self.cfg.fps.max(1.0);
        while self.next_k as f64 * period <= t_s + 1e-12 {
            self.next_k += 1;
            if self.pending.is_empty() {
                continue;
            }
            let ids = std::mem::take(&mut self.pending);
            let (depth, status) = if self.fault {
                let n = usize::from(self.cfg.width) * usize::from(self.cfg.height);
                (vec![0u16; n], DepthStatus(DepthStatus::FAULT))
            } else {
                (
                    self.render(pan_deg, tilt_deg, scene),
                    DepthStatus::default(),
                )
            };
            for id in ids {
                let h = FrameHeader {
                    request_id: id,
                    seq: self.seq,
                    time_us: (t_s * 1e6).round() as u64,
                    width: self.cfg.width,
                    height: self.cfg.height,
                    intrinsics: self.cfg.intrinsics(),
                    status,
                };
                self.seq = self.seq.wrapping_add(1);
                let mut out = vec![0u8; h.frame_len()];
                match emit_frame(&h, &depth, &mut out) {
                    Ok(()) => self.outgoing.push((t_s + self.cfg.latency_s, out)),
                    Err(e) => tracing::warn!(error = %e, "depthcam: frame not emitted"),
                }
            }
        }
        let mut k = 0;
        while k < self.outgoing.len() {
            if self.outgoing[k].0 <= t_s + 1e-12 {
                let (_, bytes) = self.outgoing.remove(k);
                self.tx.extend_from_slice(&bytes);
            } else {
                k += 1;
            }
        }
    }

    /// The camera's optical centre and axes in the world for a PTU pose: (origin, forward,
    /// left, up).
    pub fn pose_world(
        &self,
        scene: &Scene,
        pan_deg: f64,
        tilt_deg: f64,
    ) -> (Vector3<f64>, [Vector3<f64>; 3]) {
        let f = scene.beam_dir(pan_deg, tilt_deg);
        let a = (scene.head.yaw_deg + pan_deg).to_radians();
        let l = Vector3::new(-a.sin(), a.cos(), 0.0);
        let u = f.cross(&l);
        let m = self.cfg.mount_m;
        let o = scene.head.position + f * m[0] + l * m[1] + u * m[2];
        (o, [f, l, u])
    }

    /// One depth image (mm, 0 = no return) at a PTU pose, with the sensor's artefacts.
    pub fn render(&mut self, pan_deg: f64, tilt_deg: f64, scene: &Scene) -> Vec<u16> {
        let truth = self.truth(pan_deg, tilt_deg, scene);
        self.expose(&truth)
    }

    /// What the camera's pixels see at a PTU pose, before any noise: cast once, exposed as
    /// many times as frames are taken there ([`DepthCam::expose`]).
    pub fn truth(&self, pan_deg: f64, tilt_deg: f64, scene: &Scene) -> FrameTruth {
        let c = &self.cfg;
        let (w, h) = (usize::from(c.width), usize::from(c.height));
        let k = c.intrinsics();
        let (fx, fy, cx, cy) = (
            f64::from(k.fx),
            f64::from(k.fy),
            f64::from(k.cx),
            f64::from(k.cy),
        );
        let (o, [f, l, u]) = self.pose_world(scene, pan_deg, tilt_deg);
        let mut px: Vec<Option<Px>> = Vec::with_capacity(w * h);
        for v in 0..h {
            for x in 0..w {
                let xr = (x as f64 + 0.5 - cx) / fx;
                let yd = (v as f64 + 0.5 - cy) / fy;
                let d = (f - l * xr - u * yd).normalize();
                px.push(scene.cast(o, d).map(|hit| Px {
                    z: hit.range_m * d.dot(&f),
                    cos_inc: hit.cos_incidence(&d),
                    kind: hit.kind,
                    object: hit.object,
                }));
            }
        }
        FrameTruth {
            width: w,
            height: h,
            origin: o,
            axes: [f, l, u],
            px,
        }
    }

    /// One depth image (mm, 0 = no return) of `truth` with the sensor's artefacts drawn
    /// afresh (noise, dropouts, flying pixels).
    pub fn expose(&mut self, truth: &FrameTruth) -> Vec<u16> {
        let mut out = vec![0u16; truth.px.len()];
        self.expose_into(truth, &mut out, None);
        out
    }

    /// [`DepthCam::expose`] into `out`, marking in `flying` (when given) the pixels whose
    /// depth was blended across an edge.
    pub fn expose_into(
        &mut self,
        truth: &FrameTruth,
        out: &mut [u16],
        mut flying: Option<&mut [bool]>,
    ) {
        let c = &self.cfg;
        let (w, h) = (truth.width, truth.height);
        let truth = &truth.px;
        out.iter_mut().for_each(|m| *m = 0);
        if let Some(f) = flying.as_deref_mut() {
            f.iter_mut().for_each(|b| *b = false);
        }
        if out.len() < w * h || truth.len() < w * h {
            return;
        }
        let cos_graze = c.grazing_max_deg.to_radians().cos();
        let cos_lobe = c.shiny_lobe_deg.to_radians().cos();
        for v in 0..h {
            for x in 0..w {
                let i = v * w + x;
                let Some(p) = truth[i] else { continue };
                if p.z < c.min_range_m || p.z > c.max_range_m || p.cos_inc < cos_graze {
                    continue;
                }
                if DepthCamConfig::listed(&c.dark, p.kind, p.object)
                    && self.rng.random_bool(c.dark_dropout.clamp(0.0, 1.0))
                {
                    continue;
                }
                if DepthCamConfig::listed(&c.shiny, p.kind, p.object) && p.cos_inc < cos_lobe {
                    continue;
                }
                // Nearest neighbour across a depth edge (4-neighbourhood; no hit = far away).
                let mut near: Option<f64> = None;
                let mut far: Option<f64> = None;
                let nb = [
                    (x > 0).then(|| i - 1),
                    (x + 1 < w).then(|| i + 1),
                    (v > 0).then(|| i - w),
                    (v + 1 < h).then(|| i + w),
                ];
                for j in nb.into_iter().flatten() {
                    let zj = truth[j].map_or(f64::INFINITY, |q| q.z);
                    if zj < p.z - c.edge_jump_m {
                        near = Some(near.map_or(zj, |n: f64| n.min(zj)));
                    } else if zj > p.z + c.edge_jump_m && zj.is_finite() {
                        far = Some(far.map_or(zj, |n: f64| n.max(zj)));
                    }
                }
                let mut z = p.z;
                if near.is_some() && self.rng.random_bool(c.edge_dropout.clamp(0.0, 1.0)) {
                    continue;
                }
                let mut blended = false;
                if let Some(other) = near.or(far) {
                    if self.rng.random_bool(c.flying_prob.clamp(0.0, 1.0)) {
                        let t: f64 = self.rng.random_range(0.1..0.9);
                        z = p.z + t * (other - p.z);
                        blended = true;
                    }
                }
                let n: f64 = StandardNormal.sample(&mut self.rng);
                let z = z + n * c.sigma_m(z);
                if z < c.min_range_m || z > c.max_range_m {
                    continue;
                }
                out[i] = (z * 1000.0).round().clamp(1.0, 65535.0) as u16;
                if let Some(f) = flying.as_deref_mut() {
                    f[i] = blended;
                }
            }
        }
    }
}

/// What each pixel of a camera pose sees before the sensor's artefacts (from
/// [`DepthCam::truth`]).
#[derive(Debug, Clone)]
pub struct FrameTruth {
    /// Image width, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
    /// Optical centre, world frame.
    pub origin: Vector3<f64>,
    /// Forward, left and up axes of the camera, world frame.
    pub axes: [Vector3<f64>; 3],
    px: Vec<Option<Px>>,
}

impl FrameTruth {
    /// The object pixel `i` (row-major) sees, if any.
    pub fn object(&self, i: usize) -> Option<(HitKind, usize)> {
        self.px
            .get(i)
            .copied()
            .flatten()
            .map(|p| (p.kind, p.object))
    }

    /// The world point of pixel `i` (row-major) at depth `z` along the optical axis, m, as
    /// a receiver reprojects it through the pixel's centre.
    pub fn point(&self, intrinsics: &Intrinsics, i: usize, z: f64) -> Vector3<f64> {
        let (x, y) = (
            (i % self.width.max(1)) as f64,
            (i / self.width.max(1)) as f64,
        );
        let xr = (x + 0.5 - f64::from(intrinsics.cx)) / f64::from(intrinsics.fx);
        let yd = (y + 0.5 - f64::from(intrinsics.cy)) / f64::from(intrinsics.fy);
        let [f, l, u] = self.axes;
        self.origin + (f - l * xr - u * yd) * z
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use apache_protocol::depthcam::{depth_at, parse_frame};

    fn wall(x: f64) -> Scene {
        Scene::from_toml_str(
            &format!(
                "name = \"w\"\n[head]\nposition = [0.0, 0.0, 1.0]\n[inspection]\npan_deg = [-10.0, 10.0]\n\
                 tilt_deg = [-10.0, 10.0]\n[[plane]]\ncenter = [{x}, 0.0, 1.0]\nnormal = [-1.0, 0.0, 0.0]\n\
                 up = [0.0, 0.0, 1.0]\nsize = [40.0, 40.0]\n"
            ),
            "w.toml",
        )
        .unwrap()
    }

    #[test]
    fn frame_answers_a_request_with_noise_growing_with_distance() {
        let mut cam = DepthCam::new(DepthCamConfig::default(), 1);
        let scene = wall(3.0);
        cam.push_rx(&GrabRequest { id: 5 }.emit());
        let mut out = Vec::new();
        let mut t = 0.0;
        while out.is_empty() && t < 1.0 {
            t += 0.001;
            cam.step(t, 0.0, 0.0, &scene);
            cam.drain_tx(&mut out);
        }
        let (h, raw) = parse_frame(&out).unwrap();
        assert_eq!(h.request_id, 5);
        assert!(t >= cam.config().latency_s && t < 0.1, "{t}");
        let centre = usize::from(h.height / 2) * usize::from(h.width) + usize::from(h.width / 2);
        let z = f64::from(depth_at(raw, centre).unwrap()) / 1000.0;
        // The optical centre is 5 cm ahead of the axes.
        assert!((z - 2.95).abs() < 0.1, "{z}");
        let spread = |x: f64| {
            let mut c = DepthCam::new(DepthCamConfig::default(), 2);
            let d = c.render(0.0, 0.0, &wall(x));
            let v: Vec<f64> = d
                .iter()
                .filter(|&&m| m > 0)
                .map(|&m| f64::from(m) / 1000.0)
                .collect();
            let mean = v.iter().sum::<f64>() / v.len() as f64;
            (v.iter().map(|z| (z - mean).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
        };
        // Off-axis pixels are farther: compare ratios loosely, noise dominates at 8 m.
        assert!(spread(8.0) > 3.0 * spread(2.0));
        // Beyond the maximum range there is no return at all.
        let mut c = DepthCam::new(DepthCamConfig::default(), 3);
        assert!(c.render(0.0, 0.0, &wall(12.0)).iter().all(|&m| m == 0));
    }

    /// The first frame the camera sends within a simulated second, if any.
    fn grab(cam: &mut DepthCam, scene: &Scene, id: u32) -> Option<Vec<u8>> {
        cam.push_rx(&GrabRequest { id }.emit());
        let mut out = Vec::new();
        for k in 1..=1000 {
            cam.step(f64::from(k) * 0.001 + f64::from(id), 0.0, 0.0, scene);
            cam.drain_tx(&mut out);
            if !out.is_empty() {
                return Some(out);
            }
        }
        None
    }

    #[test]
    fn a_faulted_camera_says_so_and_a_silent_one_says_nothing() {
        let scene = wall(3.0);
        let mut cam = DepthCam::new(DepthCamConfig::default(), 6);
        let good = grab(&mut cam, &scene, 1).unwrap();
        let (h, raw) = parse_frame(&good).unwrap();
        assert!(h.status.usable());
        assert!((0..h.pixels()).any(|k| depth_at(raw, k).unwrap() > 0));
        cam.set_fault(true);
        let bad = grab(&mut cam, &scene, 2).unwrap();
        let (h, raw) = parse_frame(&bad).unwrap();
        assert_eq!(h.request_id, 2);
        assert!(h.status.has(DepthStatus::FAULT) && !h.status.usable());
        assert!((0..h.pixels()).all(|k| depth_at(raw, k) == Some(0)));
        cam.set_fault(false);
        cam.set_silent(true);
        assert!(grab(&mut cam, &scene, 3).is_none());
        cam.set_silent(false);
        let back = grab(&mut cam, &scene, 4).unwrap();
        assert_eq!(parse_frame(&back).unwrap().0.request_id, 4);
    }

    #[test]
    fn scene_table_is_read_and_checked() {
        let base = "name = \"w\"\n[head]\nposition = [0.0, 0.0, 1.0]\n[inspection]\n\
                    pan_deg = [-10.0, 10.0]\ntilt_deg = [-10.0, 10.0]\n[[box]]\n\
                    center = [3.0, 0.0, 1.0]\nsize = [1.0, 1.0, 1.0]\n";
        let ok = Scene::from_toml_str(
            &format!("{base}[depth_camera]\nmax_range_m = 6.0\ndark = [\"box[0]\"]\n"),
            "ok.toml",
        )
        .unwrap();
        let cam = ok.depth_camera.unwrap();
        assert_eq!(cam.max_range_m, 6.0);
        assert_eq!(cam.hfov_deg, 87.0);
        for bad in [
            "dark = [\"box[1]\"]",
            "shiny = [\"pipe[0]\"]",
            "min_range_m = 12.0",
            "flying_prob = 1.5",
            "width = 0",
            "bogus = 1",
        ] {
            let e = Scene::from_toml_str(&format!("{base}[depth_camera]\n{bad}\n"), "bad.toml");
            assert!(e.is_err(), "{bad}");
        }
        let plant = Scene::load(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/scenes/plant-corner.toml"
        ))
        .unwrap();
        assert_eq!(plant.depth_camera.unwrap().dark, vec!["box[1]".to_string()]);
        assert!(Scene::paper_lab().depth_camera.is_none());
    }

    #[test]
    fn dark_and_shiny_objects_drop_returns() {
        let scene = wall(3.0);
        let count = |cfg: DepthCamConfig| {
            let mut c = DepthCam::new(cfg, 4);
            c.render(20.0, 0.0, &scene)
                .iter()
                .filter(|&&m| m > 0)
                .count()
        };
        let plain = count(DepthCamConfig::default());
        let dark = count(DepthCamConfig {
            dark: vec!["plane[0]".into()],
            ..Default::default()
        });
        let shiny = count(DepthCamConfig {
            shiny: vec!["plane[0]".into()],
            ..Default::default()
        });
        assert!(dark < plain / 2, "{dark} {plain}");
        assert!(shiny < plain && shiny > 0, "{shiny} {plain}");
    }
}
