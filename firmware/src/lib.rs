//! no_std two-axis PTU servo controller (being written).
#![no_std]
