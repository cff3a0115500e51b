//! Fusion on synthetic images: depth→thermal mapping against independent evaluations and
//! thermal↔visual registration, in one test binary.

mod mapping;
mod register;
