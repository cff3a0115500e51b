//! Fusion on synthetic images: depth→thermal mapping against independent evaluations and
//! thermal↔visual registration; cloud files written by other tools (Open3D's PCD and PLY),
//! in one test binary.

mod calib_layouts;
mod clouds;
mod mapping;
mod register;
