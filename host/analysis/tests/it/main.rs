//! Fusion on synthetic images: depth→thermal mapping against independent evaluations and
//! thermal↔visual registration, in one test binary.

mod calib_layouts;
mod mapping;
mod register;
