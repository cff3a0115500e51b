//! Thermal, visual and depth fusion: camera models and calibration files, the
//! depth -> thermal mapping, thermal <-> visual registration by edge-based mutual
//! information, and thermal leak indication.
//!
//! Pure computation on in-memory images; file I/O is limited to the readers and writers in
//! [`images`] and [`calib`] that the CLI calls. [`synth`] is test support: seeded synthetic
//! thermal/visual pairs with known ground truth for the registration tests and benchmark.
//!
//! ```
//! use apache_analysis::fusion::{CameraModel, DepthImage, DepthToThermal, Distortion, ImageF32};
//! use apache_analysis::fusion::mapping::MappingOptions;
//!
//! let d = Distortion { k1: -0.2, k2: 0.1, ..Distortion::NONE };
//! let depth_cam = CameraModel::new(64, 48, 57.0, 57.0, 31.5, 23.5, d).unwrap();
//! let thermal_cam = CameraModel::new(38, 28, 38.0, 38.0, 18.5, 13.5, d).unwrap();
//! // A pixel's ray re-projects onto the same pixel (inverse distortion, then forward).
//! let [x, y] = depth_cam.pixel_to_normalized(3.0, 40.0).unwrap();
//! let [u, v] = depth_cam.project([x * 2.0, y * 2.0, 2.0]).unwrap();
//! assert!((u - 3.0).abs() < 1e-9 && (v - 40.0).abs() < 1e-9);
//!
//! // Same optical centre: a wall at 2 m takes the thermal image's uniform 30 °C.
//! let map = DepthToThermal::new(&depth_cam, &thermal_cam, &nalgebra::Matrix4::identity(),
//!     MappingOptions::default()).unwrap();
//! let depth = DepthImage::new(64, 48, vec![2000; 64 * 48]).unwrap();
//! let m = map.map(&depth, &ImageF32::filled(38, 28, 30.0)).unwrap();
//! assert_eq!(m.temp_c[24 * 64 + 32], 30.0);
//! ```

pub mod calib;
pub mod camera;
pub mod filters;
pub mod images;
pub mod labels;
pub mod leak;
pub mod mapping;
pub mod mi;
pub mod pictures;
pub mod powell;
pub mod register;
pub mod synth;

pub use camera::{CameraError, CameraModel, Distortion, DistortionModel};
pub use images::{DepthImage, ImageF32};
pub use leak::LeakCandidate;
pub use mapping::{DepthToThermal, ThermalMapping};
