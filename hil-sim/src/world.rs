//! The simulated world: a scene, the PTU (real firmware on the simulated plant), the LRF,
//! the RMLD and the depth camera, the fault injectors, and one byte queue per serial port, advanced together in
//! simulated time.
//!
//! [`World::step`] advances in fixed 1 ms substeps: host bytes enter the devices through the
//! link fault injectors, the PTU integrates, the LRF and RMLD sample the PTU's *actual* pose
//! (`ptu.pose_deg()`), and the devices' output leaves through the injectors towards the host.
//! Everything is seeded from [`WorldConfig::seed`]: equal seeds give byte-identical runs.
//!
//! ```
//! use apache_hil_sim::scene::Scene;
//! use apache_hil_sim::world::{Port, World, WorldConfig};
//!
//! let mut world = World::new(Scene::paper_lab(), WorldConfig::default());
//! world.host_write(Port::Lrf, b"$LRF,D*30\r\n");
//! world.step(0.05);
//! let mut out = Vec::new();
//! world.host_read(Port::Lrf, &mut out);
//! assert!(out.starts_with(b"$LRF,0,"));
//! ```

use std::collections::VecDeque;

use apache_protocol::can::CanFrame;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::depthcam::{DepthCam, DepthCamConfig};
use crate::faults::{DeviceFault, DeviceFaultSchedule, FaultConfig, LinkFaults, LinkInjector};
use crate::lrf::{Lrf, LrfConfig};
use crate::ptu::{SimPtu, SimPtuConfig, SimPtuError};
use crate::rmld::{Rmld, RmldConfig};
use crate::scene::Scene;

/// Length of one world substep, s (the firmware's timer period).
pub const STEP_S: f64 = 1e-3;

/// A serial port of the simulated head.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Port {
    /// The PTU controller's serial link (COBS frames of `apache_protocol::ptu`).
    Ptu,
    /// The laser range finder (`apache_protocol::lrf` lines).
    Lrf,
    /// The methane detector (`apache_protocol::rmld` lines).
    Rmld,
    /// The depth camera (binary frames of `apache_protocol::depthcam`).
    DepthCam,
}

impl Port {
    /// All ports, in index order.
    pub const ALL: [Port; 4] = [Port::Ptu, Port::Lrf, Port::Rmld, Port::DepthCam];

    /// Index 0..4.
    pub const fn index(self) -> usize {
        self as usize
    }

    /// Lower-case name (`ptu`, `lrf`, `rmld`, `depthcam`).
    pub const fn name(self) -> &'static str {
        match self {
            Port::Ptu => "ptu",
            Port::Lrf => "lrf",
            Port::Rmld => "rmld",
            Port::DepthCam => "depthcam",
        }
    }
}

/// Configuration of a [`World`].
#[derive(Debug, Clone, Default)]
pub struct WorldConfig {
    /// Master seed: the PTU plant, device noise and faults are all derived from it.
    pub seed: u64,
    /// The PTU (its `seed` is replaced by one derived from [`WorldConfig::seed`]).
    pub ptu: SimPtuConfig,
    /// The LRF.
    pub lrf: LrfConfig,
    /// The RMLD.
    pub rmld: RmldConfig,
    /// The depth camera; `None` takes the scene's `[depth_camera]` table (or its defaults).
    pub depthcam: Option<DepthCamConfig>,
    /// Injected faults.
    pub faults: FaultConfig,
}

/// SplitMix64: independent-looking seeds for each random stream from one master seed.
pub(crate) fn derive_seed(seed: u64, stream: u64) -> u64 {
    let mut z = seed ^ stream.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The fault injectors of a world.
#[derive(Debug, Clone)]
pub struct Faults {
    /// Host -> device injector per port (index [`Port::index`]).
    pub to_device: [LinkInjector; 4],
    /// Device -> host injector per port.
    pub to_host: [LinkInjector; 4],
    /// Scheduled device faults.
    pub schedule: DeviceFaultSchedule,
    can_rng: ChaCha8Rng,
}

impl Faults {
    fn new(cfg: &FaultConfig, world_seed: u64) -> Self {
        let seed = cfg.seed.unwrap_or_else(|| derive_seed(world_seed, 4));
        let links = [&cfg.ptu, &cfg.lrf, &cfg.rmld, &cfg.depthcam];
        let inj = |dir: u64| {
            std::array::from_fn(|i| {
                LinkInjector::new(links[i].clone(), derive_seed(seed, 16 + 2 * i as u64 + dir))
            })
        };
        Faults {
            to_device: inj(0),
            to_host: inj(1),
            schedule: DeviceFaultSchedule::new(cfg),
            can_rng: ChaCha8Rng::seed_from_u64(derive_seed(seed, 64)),
        }
    }

    /// Replaces the faults of one port, both directions (run-time injection).
    pub fn set_link(&mut self, port: Port, faults: LinkFaults) {
        self.to_device[port.index()].set_faults(faults.clone());
        self.to_host[port.index()].set_faults(faults);
    }

    /// Whether a CAN frame crossing the PTU link at `t_s` is lost.
    fn can_lost(&mut self, t_s: f64) -> bool {
        let f = self.to_device[Port::Ptu.index()].faults();
        f.disconnected(t_s) || (f.loss_rate > 0.0 && self.can_rng.random_bool(f.loss_rate))
    }
}

/// The simulated head in its scene.
pub struct World {
    /// The scene (ground truth).
    pub scene: Scene,
    /// The PTU: firmware plus plant.
    pub ptu: SimPtu,
    /// The laser range finder.
    pub lrf: Lrf,
    /// The methane detector.
    pub rmld: Rmld,
    /// The depth camera.
    pub depthcam: DepthCam,
    /// The fault injectors.
    pub faults: Faults,
    steps: u64,
    carry_s: f64,
    host_in: [Vec<u8>; 4],
    host_out: [Vec<u8>; 4],
    scratch: Vec<u8>,
    dev_in: Vec<u8>,
    can_in: VecDeque<CanFrame>,
    can_out: VecDeque<CanFrame>,
    can_scratch: Vec<CanFrame>,
}

impl std::fmt::Debug for World {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("World")
            .field("scene", &self.scene.name)
            .field("time_s", &self.time_s())
            .field("pose_deg", &self.pose_deg())
            .finish_non_exhaustive()
    }
}

impl World {
    /// A world at time 0 with the PTU at power-up (unhomed) and the devices idle.
    ///
    /// # Panics
    ///
    /// If `cfg.ptu.firmware` is invalid (as [`SimPtu::new`]); see [`World::try_new`].
    pub fn new(scene: Scene, cfg: WorldConfig) -> Self {
        match Self::try_new(scene, cfg) {
            Ok(w) => w,
            Err(e) => panic!("World::new: {e}"),
        }
    }

    /// A world at time 0, or why the PTU's firmware configuration is invalid.
    pub fn try_new(scene: Scene, cfg: WorldConfig) -> Result<Self, SimPtuError> {
        let ptu = SimPtu::try_new(SimPtuConfig {
            seed: derive_seed(cfg.seed, 3),
            ..cfg.ptu
        })?;
        Ok(World {
            lrf: Lrf::new(cfg.lrf, derive_seed(cfg.seed, 1)),
            rmld: Rmld::new(cfg.rmld, derive_seed(cfg.seed, 2)),
            depthcam: DepthCam::new(
                cfg.depthcam
                    .or_else(|| scene.depth_camera.clone())
                    .unwrap_or_default(),
                derive_seed(cfg.seed, 5),
            ),
            faults: Faults::new(&cfg.faults, cfg.seed),
            scene,
            ptu,
            steps: 0,
            carry_s: 0.0,
            host_in: Default::default(),
            host_out: Default::default(),
            scratch: Vec::with_capacity(4096),
            dev_in: Vec::with_capacity(4096),
            can_in: VecDeque::new(),
            can_out: VecDeque::new(),
            can_scratch: Vec::new(),
        })
    }

    /// Simulated time, s (a whole number of [`STEP_S`]).
    pub fn time_s(&self) -> f64 {
        self.steps as f64 * STEP_S
    }

    /// The PTU's actual mechanical pose `(pan, tilt)`, degrees (ground truth).
    pub fn pose_deg(&self) -> (f64, f64) {
        self.ptu.pose_deg()
    }

    /// The PTU's actual angular velocity `(pan, tilt)`, deg/s (ground truth).
    pub fn velocity_deg_s(&self) -> (f64, f64) {
        self.ptu.velocity_deg_s()
    }

    /// Bytes from the host to a device; they enter the link at the next substep.
    pub fn host_write(&mut self, port: Port, bytes: &[u8]) {
        self.host_in[port.index()].extend_from_slice(bytes);
    }

    /// Bytes onto a port's line toward the host, as a foreign device spliced into the line
    /// would send them (tests of the host's checks of what devices send).
    pub fn device_write(&mut self, port: Port, bytes: &[u8]) {
        self.host_out[port.index()].extend_from_slice(bytes);
    }

    /// Moves the bytes that have reached the host from a device into `out`.
    pub fn host_read(&mut self, port: Port, out: &mut Vec<u8>) {
        out.append(&mut self.host_out[port.index()]);
    }

    /// Whether bytes are waiting for the host on a port.
    pub fn has_output(&self, port: Port) -> bool {
        !self.host_out[port.index()].is_empty()
    }

    /// A CAN frame from the host to the PTU (in-process virtual bus).
    pub fn can_send(&mut self, frame: CanFrame) {
        self.can_in.push_back(frame);
    }

    /// Moves the CAN frames the PTU sent into `out`.
    pub fn can_recv(&mut self, out: &mut Vec<CanFrame>) {
        out.extend(self.can_out.drain(..));
    }

    /// Advances by `dt_s` in whole 1 ms substeps (fractions carry over to the next call).
    pub fn step(&mut self, dt_s: f64) {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return;
        }
        self.carry_s += dt_s;
        let n = ((self.carry_s + 1e-9) / STEP_S).floor();
        self.carry_s = (self.carry_s - n * STEP_S).max(0.0);
        for _ in 0..n as u64 {
            self.substep();
        }
    }

    /// Advances by exactly `n` substeps of [`STEP_S`].
    pub fn step_n(&mut self, n: u64) {
        for _ in 0..n {
            self.substep();
        }
    }

    fn substep(&mut self) {
        self.steps += 1;
        let t = self.time_s();
        // Host -> devices, through the link faults (also releases delayed bytes).
        for port in Port::ALL {
            let i = port.index();
            self.dev_in.clear();
            self.faults.to_device[i].pass(t, &self.host_in[i], &mut self.dev_in);
            self.host_in[i].clear();
            if !self.dev_in.is_empty() {
                match port {
                    Port::Ptu => self.ptu.push_rx(&self.dev_in),
                    Port::Lrf => self.lrf.push_rx(&self.dev_in),
                    Port::Rmld => self.rmld.push_rx(&self.dev_in),
                    Port::DepthCam => self.depthcam.push_rx(&self.dev_in),
                }
            }
        }
        while let Some(f) = self.can_in.pop_front() {
            if !self.faults.can_lost(t) {
                self.ptu.push_can_rx(f);
            }
        }
        let (ptu, rmld, cam) = (&mut self.ptu, &mut self.rmld, &mut self.depthcam);
        self.faults.schedule.update(t, |f| match f {
            DeviceFault::RmldSilent(on) => rmld.set_silent(on),
            DeviceFault::DepthCamFault(on) => cam.set_fault(on),
            DeviceFault::DepthCamSilent(on) => cam.set_silent(on),
            DeviceFault::Stall(axis, on) => ptu.set_stall(axis, on),
            DeviceFault::Encoder(axis, on) => ptu.set_encoder_fault(axis, on),
            DeviceFault::Estop(on) => ptu.set_estop(on),
            DeviceFault::Reset => ptu.reset(),
        });
        self.ptu.step(STEP_S);
        let (pan, tilt) = self.ptu.pose_deg();
        self.lrf.step(t, pan, tilt, &self.scene);
        self.rmld.step(t, pan, tilt, &self.scene);
        self.depthcam.step(t, pan, tilt, &self.scene);
        // Devices -> host.
        for port in Port::ALL {
            let i = port.index();
            self.scratch.clear();
            match port {
                Port::Ptu => self.ptu.drain_tx(&mut self.scratch),
                Port::Lrf => self.lrf.drain_tx(&mut self.scratch),
                Port::Rmld => self.rmld.drain_tx(&mut self.scratch),
                Port::DepthCam => self.depthcam.drain_tx(&mut self.scratch),
            }
            self.faults.to_host[i].pass(t, &self.scratch, &mut self.host_out[i]);
        }
        self.can_scratch.clear();
        self.ptu.drain_can_tx(&mut self.can_scratch);
        for k in 0..self.can_scratch.len() {
            if !self.faults.can_lost(t) {
                self.can_out.push_back(self.can_scratch[k]);
            }
        }
    }
}
