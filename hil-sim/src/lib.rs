//! Hardware-in-the-loop simulator of the Apache head: scenes, ray casting, gas, the PTU plant
//! (with the real firmware in the loop), the LRF, the RMLD and the cameras.
//!
//! - [`scene`]: the TOML scene format of `docs/contracts.md`, validation with file/key/line
//!   errors, ray casting (planes with holes, open cylinders, yawed boxes), gas columns, the
//!   built-in reference scene [`scene::Scene::paper_lab`]; [`gas`]: the exact path integrals
//!   of the gas volumes.
//! - [`plant`], [`ptu`]: the PTU's motors and mechanics, and [`ptu::SimPtu`], the real
//!   `apache-firmware` controller running on them.
//! - [`lrf`], [`rmld`]: the range finder and the methane detector, speaking the line
//!   protocols of `apache_protocol::{lrf, rmld}`.
//! - [`depthcam`]: the RGB-D camera's depth stream (a RealSense D435's behaviour), answering
//!   grab requests of `apache_protocol::depthcam`.
//! - [`faults`]: seeded fault injection per port and device.
//! - [`world`]: all of it advanced together in simulated time, with a byte queue per port.
//! - [`ports`]: a world behind real pseudo-terminals or in-memory streams driven by tokio
//!   time (works under `tokio::time::pause()`), plus a virtual CAN bus to the PTU.
//! - [`survey`]: a gas survey along a plan without the daemon (benchmarks of detection).
//! - [`render`]: synthetic depth, RGB, label and thermal camera views of a scene.
//! - [`corpus`]: generated plant-like scenes with ground truth, their LRF, depth-camera and
//!   sampled clouds, and the scorer of a segmentation against the truth.
//!
//! Vectors are `nalgebra::Vector3<f64>` in the world frame (m; x forward, y left, z up);
//! angles are degrees at every public interface.
#![warn(missing_docs)]

pub mod corpus;
pub mod depthcam;
pub mod faults;
pub mod gas;
pub mod lrf;
pub mod plant;
pub mod ports;
pub mod ptu;
pub mod render;
pub mod rmld;
pub mod scene;
pub mod survey;
pub mod world;
