//! Pure computation of the Apache gas-inspection head: risk-based scan planning and gas
//! imaging ([`planning`]) and thermal/visual/depth fusion ([`fusion`]).
//!
//! No async runtime and no device I/O: every function takes its data (a depth grid, a
//! point cloud, images, readings) and returns results, so it can be tested and benchmarked
//! alone. The only I/O is reading and writing the files a caller names (PLY clouds, PNG/TIFF
//! images, calibration YAML, pictures).
pub mod fusion;
mod parallel;
pub mod planning;
pub mod plot;
