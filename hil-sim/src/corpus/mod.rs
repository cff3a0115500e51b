//! A corpus of generated plant-like scenes with ground truth, for benchmarking and testing the
//! segmentation and the planner on scenes we did not draw by hand.
//!
//! Each scene is built from a [`CorpusEntry`] (a name and a seed) and is deterministic for it:
//! pipe racks at 2-12 m with pipes of 0.02-0.3 m radius (horizontal, vertical, inclined), tees
//! and elbows, flanges and valves (short fat cylinders on the pipes), tanks and vessels, boxes
//! and cabinets, I-beams (three boxes each), railings, walls with windows and doors, floors,
//! and the occlusions that come with them. The head sits at the world origin with yaw 0, so
//! the world frame is the planner's head frame (x forward, y left, z up).
//!
//! [`clouds`] turns a scene into the three kinds of cloud the planner meets (the LRF's
//! organised pan/tilt scan, a depth camera's organised cloud, unorganised surface samples as a
//! mesh sampler makes them), each point tagged with the object it came from; [`score`]
//! matches a segmentation to the truth.
//!
//! ```
//! use apache_hil_sim::corpus;
//! let list = corpus::entries();
//! assert!(list.len() >= 30);
//! let scene = corpus::build(&list[0]);
//! assert!(!scene.scene.cylinders.is_empty());
//! assert_eq!(scene.truth.cylinders.len(), scene.scene.cylinders.len());
//! ```

use nalgebra::Vector3;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::scene::{BoxObj, Cylinder, Head, Hole, Inspection, Plane, Scene};

pub mod clouds;
pub mod score;

/// One scene of the corpus: its name and the seed it is generated from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CorpusEntry {
    /// Unique name, `<theme>-<nn>`.
    pub name: String,
    /// Generator seed.
    pub seed: u64,
}

/// What a scene object is in the plant (the truth the scorer compares labels with).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Role {
    /// A wall (plane).
    Wall,
    /// The floor (plane).
    Floor,
    /// A pipe (cylinder).
    Pipe,
    /// A flange or valve body: a short fat cylinder on a pipe.
    Flange,
    /// A tank or vessel (large cylinder).
    Tank,
    /// A railing tube (thin cylinder).
    Railing,
    /// A box or cabinet (many edges, no cylinder).
    Box,
    /// A part of an I-beam or a column (box).
    Beam,
}

impl Role {
    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Role::Wall => "wall",
            Role::Floor => "floor",
            Role::Pipe => "pipe",
            Role::Flange => "flange",
            Role::Tank => "tank",
            Role::Railing => "railing",
            Role::Box => "box",
            Role::Beam => "beam",
        }
    }

    /// Whether the object is gas-carrying and cylindrical (should be high risk).
    pub fn is_cylinder(self) -> bool {
        matches!(self, Role::Pipe | Role::Flange | Role::Tank | Role::Railing)
    }

    /// Whether the object is boxy (edges that must not come out as pipes).
    pub fn is_boxy(self) -> bool {
        matches!(self, Role::Box | Role::Beam)
    }
}

/// The role of every object of a scene, indexed like the scene's lists.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Truth {
    /// Role of each `scene.planes[i]`.
    pub planes: Vec<Role>,
    /// Role of each `scene.cylinders[i]`.
    pub cylinders: Vec<Role>,
    /// Role of each `scene.boxes[i]`.
    pub boxes: Vec<Role>,
}

/// A generated scene and its truth.
#[derive(Debug, Clone)]
pub struct CorpusScene {
    /// The entry it was built from.
    pub entry: CorpusEntry,
    /// The scene (head at the origin, yaw 0, no gas).
    pub scene: Scene,
    /// Roles of its objects.
    pub truth: Truth,
}

/// The themes, in the order the entries cycle through them.
const THEMES: [&str; 6] = ["rack", "tanks", "cabinets", "beams", "mixed", "far"];

/// Scenes in the corpus.
pub const CORPUS_SIZE: usize = 36;

/// The whole corpus, [`CORPUS_SIZE`] entries cycling through the themes.
pub fn entries() -> Vec<CorpusEntry> {
    (0..CORPUS_SIZE)
        .map(|i| CorpusEntry {
            name: format!("{}-{:02}", THEMES[i % THEMES.len()], i / THEMES.len()),
            seed: 0xC0_0000 + i as u64 * 7919,
        })
        .collect()
}

/// A smaller subset (one entry of each theme), for quick runs.
pub fn quick_entries() -> Vec<CorpusEntry> {
    entries().into_iter().take(THEMES.len()).collect()
}

/// Builds the scene of an entry (deterministic for its name and seed).
pub fn build(entry: &CorpusEntry) -> CorpusScene {
    let theme = entry.name.split('-').next().unwrap_or("mixed");
    let mut b = Builder::new(entry.seed);
    b.room(theme);
    match theme {
        "rack" => {
            b.rack();
            if b.coin(0.5) {
                b.vertical_pipes(2);
            }
            b.boxes(1);
        }
        "tanks" => {
            b.tanks(2);
            b.vertical_pipes(2);
            b.elbow();
            b.boxes(1);
        }
        "cabinets" => {
            b.boxes(5);
            b.rack_small();
            b.railing();
        }
        "beams" => {
            b.ibeams(3);
            b.rack();
            b.boxes(1);
        }
        "far" => {
            let x = b.range(7.0, 11.0);
            b.rack_at(x);
            b.tanks(1);
            b.ibeams(1);
        }
        _ => {
            b.rack();
            b.tanks(1);
            b.boxes(2);
            b.ibeams(1);
            b.inclined_pipe();
            b.railing();
        }
    }
    CorpusScene {
        entry: entry.clone(),
        scene: Scene {
            name: entry.name.clone(),
            description: Some(format!("generated corpus scene ({theme})")),
            head: Head {
                position: Vector3::zeros(),
                yaw_deg: 0.0,
            },
            inspection: Inspection {
                pan_deg: [-35.0, 35.0],
                tilt_deg: [-30.0, 25.0],
                ambient_ppm: crate::scene::DEFAULT_AMBIENT_PPM,
            },
            planes: b.planes,
            cylinders: b.cylinders,
            boxes: b.boxes,
            gas: Vec::new(),
            depth_camera: None,
        },
        truth: b.truth,
    }
}

/// Accumulates the objects of a scene as they are drawn.
struct Builder {
    rng: ChaCha8Rng,
    planes: Vec<Plane>,
    cylinders: Vec<Cylinder>,
    boxes: Vec<BoxObj>,
    truth: Truth,
    /// Floor height (negative: below the head), m.
    floor_z: f64,
    /// Distance of the back wall, m.
    wall_x: f64,
}

fn v3(x: f64, y: f64, z: f64) -> Vector3<f64> {
    Vector3::new(x, y, z)
}

impl Builder {
    fn new(seed: u64) -> Self {
        Builder {
            rng: ChaCha8Rng::seed_from_u64(seed),
            planes: Vec::new(),
            cylinders: Vec::new(),
            boxes: Vec::new(),
            truth: Truth::default(),
            floor_z: -1.5,
            wall_x: 10.0,
        }
    }

    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        self.rng.random_range(lo..hi)
    }

    fn coin(&mut self, p: f64) -> bool {
        self.rng.random_bool(p)
    }

    /// A pipe radius, log-uniform over 0.02-0.3 m so thin pipes are as common as fat ones.
    fn pipe_radius(&mut self) -> f64 {
        (self.range(0.02f64.ln(), 0.3f64.ln())).exp()
    }

    fn plane(&mut self, role: Role, center: Vector3<f64>, normal: Vector3<f64>, up: Vector3<f64>) {
        self.plane_holes(role, center, normal, up, [0.0; 2], Vec::new());
    }

    fn plane_holes(
        &mut self,
        role: Role,
        center: Vector3<f64>,
        normal: Vector3<f64>,
        up: Vector3<f64>,
        size: [f64; 2],
        holes: Vec<Hole>,
    ) {
        let (normal, up) = (normal.normalize(), up.normalize());
        self.planes.push(Plane {
            center,
            normal,
            up,
            right: up.cross(&normal),
            size,
            holes,
        });
        self.truth.planes.push(role);
    }

    fn cyl(&mut self, role: Role, start: Vector3<f64>, end: Vector3<f64>, radius: f64) {
        self.cylinders.push(Cylinder { start, end, radius });
        self.truth.cylinders.push(role);
    }

    fn boxed(&mut self, role: Role, center: Vector3<f64>, size: Vector3<f64>, yaw_deg: f64) {
        self.boxes.push(BoxObj {
            center,
            size,
            yaw_deg,
        });
        self.truth.boxes.push(role);
    }

    /// Floor, back wall with windows and a door, sometimes a side wall (a wall corner).
    fn room(&mut self, theme: &str) {
        self.floor_z = -self.range(1.2, 2.0);
        self.wall_x = if theme == "far" {
            self.range(12.0, 14.0)
        } else {
            self.range(6.0, 12.0)
        };
        let (fz, wx) = (self.floor_z, self.wall_x);
        let half_w = wx * 0.8 + 2.0;
        let floor_len = wx - 0.5;
        let i = self.planes.len();
        self.plane(
            Role::Floor,
            v3(0.5 + floor_len / 2.0, 0.0, fz),
            v3(0.0, 0.0, 1.0),
            v3(1.0, 0.0, 0.0),
        );
        self.planes[i].size = [2.0 * half_w, floor_len];
        let height = self.range(4.0, 6.0);
        let mut holes = Vec::new();
        for _ in 0..self.rng.random_range(1..4usize) {
            let w = self.range(0.8, 2.0);
            let h = self.range(0.8, 1.5);
            let y = self.range(-half_w + 2.0, half_w - 2.0);
            holes.push(Hole {
                offset: [y, self.range(1.0, 1.6)],
                size: [w, h],
            });
        }
        // A door: reaches the floor.
        holes.push(Hole {
            offset: [self.range(-3.0, 3.0), -height / 2.0 + 1.0],
            size: [1.0, 2.0],
        });
        self.plane_holes(
            Role::Wall,
            v3(wx, 0.0, fz + height / 2.0),
            v3(-1.0, 0.0, 0.0),
            v3(0.0, 0.0, 1.0),
            [2.0 * half_w, height],
            holes,
        );
        if self.coin(0.6) {
            // A side wall meeting the back wall: a 90° corner in view.
            let side = if self.coin(0.5) { 1.0 } else { -1.0 };
            let y = side * self.range(3.0, 5.0);
            self.plane_holes(
                Role::Wall,
                v3(wx / 2.0 + 0.5, y, fz + height / 2.0),
                v3(0.0, -side, 0.0),
                v3(0.0, 0.0, 1.0),
                [wx - 1.0, height],
                Vec::new(),
            );
        }
    }

    /// A pipe with its flanges or valves (short fat coaxial cylinders).
    fn pipe_with_fittings(&mut self, a: Vector3<f64>, b: Vector3<f64>, r: f64) {
        self.cyl(Role::Pipe, a, b, r);
        let len = (b - a).norm();
        let u = (b - a) / len;
        if len > 1.5 && r < 0.2 && self.coin(0.6) {
            for _ in 0..self.rng.random_range(1..3usize) {
                let s = self.range(0.3, len - 0.3);
                let fr = r * self.range(1.5, 2.2) + 0.02;
                let fl = self.range(0.04, 0.12).max(0.6 * r);
                let c = a + u * s;
                self.cyl(Role::Flange, c - u * (fl / 2.0), c + u * (fl / 2.0), fr);
            }
        }
    }

    /// A pipe rack: 2-5 parallel horizontal pipes across the view, on two column supports.
    fn rack(&mut self) {
        let x = self.range(2.5, (self.wall_x - 1.5).min(9.0));
        self.rack_at(x);
    }

    fn rack_at(&mut self, x: f64) {
        let fz = self.floor_z;
        let z0 = self.range(fz + 0.6, 0.8);
        let n = self.rng.random_range(2..6usize);
        let half = self.range(2.0, 4.0);
        let mut z = z0;
        let mut last = None;
        for _ in 0..n {
            let r = self.pipe_radius();
            let xr = x + self.range(-0.3, 0.3);
            z += r + 0.08;
            let (a, b) = (v3(xr, -half, z), v3(xr, half, z));
            self.pipe_with_fittings(a, b, r);
            last = Some((xr, z, r));
            z += r;
        }
        // A tee off the top pipe: a branch going up.
        if let Some((xr, z, r)) = last {
            if r < 0.2 && self.coin(0.6) {
                let y = self.range(-half + 0.5, half - 0.5);
                let br = (r * self.range(0.4, 0.9)).max(0.02);
                self.cyl(Role::Pipe, v3(xr, y, z + r), v3(xr, y, z + r + 1.5), br);
            }
        }
        // Supports: I-beam columns at both ends.
        for y in [-half - 0.2, half + 0.2] {
            self.ibeam_column(v3(x, y, 0.0), fz, z + 0.2, 0.0);
        }
    }

    /// A small rack of 2 pipes in front of cabinets.
    fn rack_small(&mut self) {
        let x = self.range(2.0, 4.0);
        let fz = self.floor_z;
        for k in 0..2 {
            let r = self.pipe_radius().min(0.12);
            let z = fz + 1.0 + k as f64 * 0.35;
            let half = self.range(1.0, 2.5);
            self.pipe_with_fittings(v3(x, -half, z), v3(x, half, z), r);
        }
    }

    fn vertical_pipes(&mut self, n: usize) {
        let fz = self.floor_z;
        for _ in 0..n {
            let x = self.range(2.0, self.wall_x - 1.0);
            let y = self.range(-0.6 * x, 0.6 * x);
            let r = self.pipe_radius();
            let top = self.range(0.5, 2.5);
            self.pipe_with_fittings(v3(x, y, fz), v3(x, y, top), r);
        }
    }

    fn inclined_pipe(&mut self) {
        let x = self.range(2.5, self.wall_x - 1.5);
        let fz = self.floor_z;
        let r = self.pipe_radius().min(0.15);
        let y0 = self.range(-2.0, 0.0);
        let a = v3(x, y0, fz + 0.3);
        let b = v3(
            x + self.range(-1.0, 1.0),
            y0 + self.range(1.5, 3.0),
            self.range(0.3, 1.5),
        );
        self.pipe_with_fittings(a, b, r);
    }

    /// An elbow: a vertical pipe turning horizontal (two pipes meeting at a corner).
    fn elbow(&mut self) {
        let x = self.range(2.5, self.wall_x - 2.0);
        let y = self.range(-2.0, 2.0);
        let fz = self.floor_z;
        let r = self.pipe_radius().min(0.15);
        let top = self.range(0.0, 1.2);
        self.cyl(Role::Pipe, v3(x, y, fz), v3(x, y, top), r);
        let side = if self.coin(0.5) { 1.0 } else { -1.0 };
        let reach = self.range(1.0, 2.5);
        self.cyl(
            Role::Pipe,
            v3(x, y - side * r, top),
            v3(x, y + side * reach, top),
            r,
        );
    }

    fn tanks(&mut self, n: usize) {
        let fz = self.floor_z;
        for _ in 0..n {
            let x = self.range(3.5, self.wall_x - 1.5);
            let y = self.range(-0.5 * x, 0.5 * x);
            let r = self.range(0.4, 1.4);
            if self.coin(0.6) {
                // A vertical tank, taller than the head (no open top in view).
                let top = self.range(1.0, 3.0);
                self.cyl(Role::Tank, v3(x, y, fz), v3(x, y, top), r);
            } else {
                // A horizontal vessel on the floor.
                let len = self.range(2.0, 4.0);
                let z = fz + r + 0.3;
                self.cyl(
                    Role::Tank,
                    v3(x, y - len / 2.0, z),
                    v3(x, y + len / 2.0, z),
                    r,
                );
            }
        }
    }

    fn boxes(&mut self, n: usize) {
        let fz = self.floor_z;
        for _ in 0..n {
            let x = self.range(2.0, self.wall_x - 1.0);
            let y = self.range(-0.5 * x, 0.5 * x);
            let size = v3(
                self.range(0.3, 1.2),
                self.range(0.3, 1.5),
                self.range(0.4, 2.0),
            );
            let yaw = self.range(-45.0, 45.0);
            self.boxed(Role::Box, v3(x, y, fz + size.z / 2.0), size, yaw);
        }
    }

    /// A vertical I-beam column: web and two flanges, yawed about z.
    fn ibeam_column(&mut self, base: Vector3<f64>, fz: f64, top: f64, yaw_deg: f64) {
        let h = (top - fz).max(0.5);
        let depth = self.range(0.15, 0.3);
        let width = self.range(0.1, 0.2);
        let (tw, tf) = (0.012, 0.018);
        let zc = fz + h / 2.0;
        let (s, c) = yaw_deg.to_radians().sin_cos();
        let rot = |x: f64, y: f64| v3(c * x - s * y, s * x + c * y, 0.0);
        let centre = v3(base.x, base.y, zc);
        self.boxed(Role::Beam, centre, v3(tw, depth - 2.0 * tf, h), yaw_deg);
        for side in [-1.0, 1.0] {
            let off = rot(0.0, side * (depth - tf) / 2.0);
            self.boxed(Role::Beam, centre + off, v3(width, tf, h), yaw_deg);
        }
    }

    /// I-beams: columns and a horizontal beam between two of them.
    fn ibeams(&mut self, n: usize) {
        let fz = self.floor_z;
        for _ in 0..n {
            let x = self.range(2.0, self.wall_x - 1.0);
            let y = self.range(-0.5 * x, 0.5 * x);
            let yaw = if self.coin(0.5) {
                0.0
            } else {
                self.range(-60.0, 60.0)
            };
            let top = self.range(0.5, 2.5);
            self.ibeam_column(v3(x, y, 0.0), fz, top, yaw);
        }
        // A horizontal I-beam across the view (web vertical, flanges horizontal).
        let x = self.range(2.5, self.wall_x - 1.5);
        let z = self.range(0.6, 1.8);
        let len = self.range(2.0, 5.0);
        let y = self.range(-1.0, 1.0);
        let (depth, width) = (self.range(0.15, 0.3), self.range(0.1, 0.2));
        self.boxed(Role::Beam, v3(x, y, z), v3(0.012, len, depth - 0.036), 0.0);
        for side in [-1.0, 1.0] {
            self.boxed(
                Role::Beam,
                v3(x, y, z + side * (depth - 0.018) / 2.0),
                v3(width, len, 0.018),
                0.0,
            );
        }
    }

    /// A railing: two horizontal tubes on vertical posts.
    fn railing(&mut self) {
        let x = self.range(2.0, 5.0);
        let fz = self.floor_z;
        let half = self.range(1.5, 3.0);
        let r = self.range(0.02, 0.03);
        for h in [0.5, 1.0] {
            self.cyl(Role::Railing, v3(x, -half, fz + h), v3(x, half, fz + h), r);
        }
        let posts = 3;
        for k in 0..posts {
            let y = -half + 2.0 * half * k as f64 / (posts - 1) as f64;
            self.cyl(Role::Railing, v3(x, y, fz), v3(x, y, fz + 1.0 + r), r);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn corpus_is_deterministic_and_varied() {
        let list = entries();
        assert!(list.len() >= 30);
        let names: std::collections::HashSet<_> = list.iter().map(|e| e.name.clone()).collect();
        assert_eq!(names.len(), list.len());
        let a = build(&list[4]);
        let b = build(&list[4]);
        assert_eq!(a.scene, b.scene);
        let mut roles = std::collections::HashSet::new();
        for e in &list {
            let s = build(e);
            assert_eq!(s.truth.planes.len(), s.scene.planes.len());
            assert_eq!(s.truth.cylinders.len(), s.scene.cylinders.len());
            assert_eq!(s.truth.boxes.len(), s.scene.boxes.len());
            roles.extend(s.truth.cylinders.iter().copied());
            roles.extend(s.truth.boxes.iter().copied());
            for c in &s.scene.cylinders {
                assert!(c.radius > 0.0 && (c.end - c.start).norm() > 0.0);
            }
        }
        for r in [
            Role::Pipe,
            Role::Flange,
            Role::Tank,
            Role::Railing,
            Role::Box,
            Role::Beam,
        ] {
            assert!(roles.contains(&r), "{r:?}");
        }
    }
}
