//! Test support: seeded synthetic thermal/visual pairs with a known similarity, for the
//! registration tests and benchmark.
//!
//! A random planar scene (wall gradient, plates, discs, pipes) is rendered twice: the visual
//! image (640x480) from per-object albedo, texture and shading plus noise; the thermal image
//! (382x288) from per-object temperatures that are unrelated to the albedo (a different,
//! non-monotone intensity mapping of the same structure), smooth heat gradients, optical blur
//! and NETD-like noise, seen through the known similarity. Both are anti-aliased by 2x2
//! supersampling.

use rand::{Rng, RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::filters::{convolve_separable, gaussian_kernel};
use super::images::ImageF32;
use super::register::Similarity;

/// A synthetic pair and its ground truth.
#[derive(Debug, Clone)]
pub struct SynthPair {
    /// Visual grey image (0..1).
    pub visual: ImageF32,
    /// Thermal image (°C).
    pub thermal: ImageF32,
    /// True map from thermal to visual pixel coordinates.
    pub truth: Similarity,
}

#[derive(Debug, Clone)]
enum Shape {
    /// Rotated rectangle: centre, half sizes, angle.
    Rect {
        c: [f64; 2],
        half: [f64; 2],
        ang: f64,
    },
    /// Ellipse: centre, radii, angle.
    Ellipse { c: [f64; 2], r: [f64; 2], ang: f64 },
    /// Thick segment (pipe): ends, half width.
    Pipe { a: [f64; 2], b: [f64; 2], hw: f64 },
}

#[derive(Debug, Clone)]
struct Object {
    shape: Shape,
    albedo: f64,
    texture: f64,
    tex_freq: [f64; 2],
    temp: f64,
    temp_grad: [f64; 2],
}

impl Shape {
    /// Local coordinates (along, across) normalised to the shape, and inside test.
    fn local(&self, p: [f64; 2]) -> Option<[f64; 2]> {
        match *self {
            Shape::Rect { c, half, ang } => {
                let (s, co) = ang.sin_cos();
                let (dx, dy) = (p[0] - c[0], p[1] - c[1]);
                let (x, y) = (co * dx + s * dy, -s * dx + co * dy);
                (x.abs() <= half[0] && y.abs() <= half[1]).then_some([x / half[0], y / half[1]])
            }
            Shape::Ellipse { c, r, ang } => {
                let (s, co) = ang.sin_cos();
                let (dx, dy) = (p[0] - c[0], p[1] - c[1]);
                let (x, y) = ((co * dx + s * dy) / r[0], (-s * dx + co * dy) / r[1]);
                (x * x + y * y <= 1.0).then_some([x, y])
            }
            Shape::Pipe { a, b, hw } => {
                let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
                let len2 = ex * ex + ey * ey;
                let t = ((p[0] - a[0]) * ex + (p[1] - a[1]) * ey) / len2;
                if !(0.0..=1.0).contains(&t) {
                    return None;
                }
                let len = len2.sqrt();
                let d = ((p[0] - a[0]) * ey - (p[1] - a[1]) * ex) / len;
                (d.abs() <= hw).then_some([2.0 * t - 1.0, d / hw])
            }
        }
    }
}

struct Scene {
    objects: Vec<Object>,
    wall_albedo: [f64; 3],
    wall_temp: [f64; 3],
}

impl Scene {
    fn random(rng: &mut ChaCha8Rng, extent: [f64; 2]) -> Self {
        let mut objects = Vec::new();
        let n = rng.random_range(10..18);
        for _ in 0..n {
            let c = [
                rng.random_range(-40.0..extent[0] + 40.0),
                rng.random_range(-40.0..extent[1] + 40.0),
            ];
            let shape = match rng.random_range(0..3) {
                0 => Shape::Rect {
                    c,
                    half: [rng.random_range(20.0..110.0), rng.random_range(15.0..80.0)],
                    ang: rng.random_range(-0.6..0.6),
                },
                1 => Shape::Ellipse {
                    c,
                    r: [rng.random_range(15.0..70.0), rng.random_range(15.0..70.0)],
                    ang: rng.random_range(0.0..3.1),
                },
                _ => {
                    let ang: f64 = rng.random_range(0.0..std::f64::consts::PI);
                    let l = rng.random_range(120.0..400.0);
                    let (s, co) = ang.sin_cos();
                    Shape::Pipe {
                        a: [c[0] - co * l / 2.0, c[1] - s * l / 2.0],
                        b: [c[0] + co * l / 2.0, c[1] + s * l / 2.0],
                        hw: rng.random_range(5.0..16.0),
                    }
                }
            };
            objects.push(Object {
                shape,
                albedo: rng.random_range(0.08..0.92),
                texture: if rng.random_bool(0.5) {
                    rng.random_range(0.02..0.1)
                } else {
                    0.0
                },
                tex_freq: [rng.random_range(-0.4..0.4), rng.random_range(-0.4..0.4)],
                temp: rng.random_range(12.0..65.0),
                temp_grad: [rng.random_range(-2.0..2.0), rng.random_range(-2.0..2.0)],
            });
        }
        Self {
            objects,
            wall_albedo: [
                rng.random_range(0.3..0.7),
                rng.random_range(-0.2..0.2),
                rng.random_range(-0.2..0.2),
            ],
            wall_temp: [
                rng.random_range(18.0..24.0),
                rng.random_range(-2.0..2.0),
                rng.random_range(-2.0..2.0),
            ],
        }
    }

    /// Topmost object at `p` and its local coordinates.
    fn hit(&self, p: [f64; 2]) -> Option<(&Object, [f64; 2])> {
        self.objects
            .iter()
            .rev()
            .find_map(|o| o.shape.local(p).map(|l| (o, l)))
    }

    fn visual(&self, p: [f64; 2], extent: [f64; 2]) -> f64 {
        let (nx, ny) = (p[0] / extent[0] - 0.5, p[1] / extent[1] - 0.5);
        match self.hit(p) {
            Some((o, l)) => {
                // Lambert-like shading across pipes and discs, texture in world coordinates.
                let shade = match o.shape {
                    Shape::Pipe { .. } => 0.55 + 0.45 * (1.0 - l[1] * l[1]).max(0.0).sqrt(),
                    _ => 0.9 + 0.1 * l[0],
                };
                let tex = o.texture * (o.tex_freq[0] * p[0] + o.tex_freq[1] * p[1]).sin();
                (o.albedo * shade + tex).clamp(0.0, 1.0)
            }
            None => self.wall_albedo[0] + self.wall_albedo[1] * nx + self.wall_albedo[2] * ny,
        }
    }

    fn thermal(&self, p: [f64; 2], extent: [f64; 2]) -> f64 {
        let (nx, ny) = (p[0] / extent[0] - 0.5, p[1] / extent[1] - 0.5);
        match self.hit(p) {
            Some((o, l)) => o.temp + o.temp_grad[0] * l[0] + o.temp_grad[1] * l[1],
            None => self.wall_temp[0] + self.wall_temp[1] * nx + self.wall_temp[2] * ny,
        }
    }
}

/// A random similarity within the bounds: rotation ±5°, translation ±20 px,
/// scale 0.9-1.1 (about the pixel origin, from identity).
pub fn random_similarity(rng: &mut impl Rng) -> Similarity {
    Similarity {
        tx: rng.random_range(-20.0..20.0),
        ty: rng.random_range(-20.0..20.0),
        rot_deg: rng.random_range(-5.0..5.0),
        scale: rng.random_range(0.9..1.1),
    }
}

/// Renders the seeded pair: visual `vw x vh`, thermal `tw x th` related by `truth`.
pub fn synth_pair_with(
    seed: u64,
    vw: u32,
    vh: u32,
    tw: u32,
    th: u32,
    truth: Similarity,
) -> SynthPair {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let extent = [f64::from(vw), f64::from(vh)];
    let scene = Scene::random(&mut rng, extent);
    const SS: [f64; 2] = [-0.25, 0.25];
    let mut vis = Vec::with_capacity((vw * vh) as usize);
    for y in 0..vh {
        for x in 0..vw {
            let mut acc = 0.0;
            for dy in SS {
                for dx in SS {
                    acc += scene.visual([f64::from(x) + dx, f64::from(y) + dy], extent);
                }
            }
            let noise: f64 = rng.random_range(-1.0..1.0) + rng.random_range(-1.0..1.0);
            vis.push((acc / 4.0 + 0.01 * noise) as f32);
        }
    }
    let h = truth.homography();
    let mut ther = Vec::with_capacity((tw * th) as usize);
    for v in 0..th {
        for u in 0..tw {
            let mut acc = 0.0;
            for dy in SS {
                for dx in SS {
                    let (uu, vv) = (f64::from(u) + dx, f64::from(v) + dy);
                    let p = [
                        h[(0, 0)] * uu + h[(0, 1)] * vv + h[(0, 2)],
                        h[(1, 0)] * uu + h[(1, 1)] * vv + h[(1, 2)],
                    ];
                    acc += scene.thermal(p, extent);
                }
            }
            ther.push((acc / 4.0) as f32);
        }
    }
    // Thermal optics blur more than visual ones; then NETD ~0.1 K.
    let blurred = convolve_separable(
        &ImageF32 {
            width: tw,
            height: th,
            data: ther,
        },
        &gaussian_kernel(5, 0.8),
    );
    let thermal = ImageF32 {
        width: tw,
        height: th,
        data: blurred
            .data
            .iter()
            .map(|&t| t + 0.1 * (rng.random_range(-1.0f32..1.0) + rng.random_range(-1.0f32..1.0)))
            .collect(),
    };
    SynthPair {
        visual: ImageF32 {
            width: vw,
            height: vh,
            data: vis,
        },
        thermal,
        truth,
    }
}

/// The seeded pair of the benchmark: 640x480 visual, 382x288 thermal, random similarity.
pub fn synth_pair(seed: u64) -> SynthPair {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_7e57);
    let truth = random_similarity(&mut rng);
    synth_pair_with(seed, 640, 480, 382, 288, truth)
}
