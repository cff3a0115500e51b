//! Thermal, visual and depth fusion (issue 7): camera models and calibration files, the
//! depth -> thermal mapping, thermal <-> visual registration by edge-based mutual
//! information, and thermal leak indication.
//!
//! Pure computation on in-memory images; file I/O is limited to the readers and writers in
//! [`images`] and [`calib`] that the CLI calls.

pub mod calib;
pub mod camera;
pub mod filters;
pub mod images;
pub mod leak;
pub mod mapping;
pub mod mi;
pub mod powell;
pub mod register;
pub mod synth;

pub use camera::{CameraError, CameraModel, Distortion};
pub use images::{DepthImage, ImageF32};
pub use leak::LeakCandidate;
pub use mapping::{DepthToThermal, ThermalMapping};
