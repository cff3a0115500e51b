//! Hardware-in-the-loop simulator of the Apache head: scenes, ray casting, gas, the PTU plant
//! (with the real firmware in the loop), the LRF, the RMLD and the cameras.
//!
//! - [`scene`]: the TOML scene format, validation, ray casting, gas columns; [`gas`]: the
//!   exact path integrals of the gas volumes.
#![warn(missing_docs)]

pub mod gas;
pub mod scene;
pub mod lrf;
pub mod rmld;
pub mod plant;
pub mod ptu;
pub mod faults;
pub mod world;
pub mod ports;
