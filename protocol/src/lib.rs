//! Wire formats of the Apache gas-inspection head: the one place where every message that
//! crosses a wire is defined (the interface-control crate).
//!
//! - [`frame`]: COBS + CRC-32 framing of postcard messages for serial byte streams.
//! - [`planner`]: mission planner <-> host daemon (requests, responses, events).
//! - [`ptu`]: host <-> PTU firmware (commands, replies, telemetry).
//! - [`can`]: the PTU link mapped onto classic CAN 2.0 frames.
//! - [`lrf`], [`rmld`]: the ASCII line protocols of the laser range finder and the methane
//!   detector.
//! - [`depthcam`]: the depth camera's grab request and binary depth frame.
//! - [`units`]: the fixed-point wire units and their conversions.
//! - [`sign`]: HMAC-SHA256 frame signatures against forged and replayed frames.
//!
//! `no_std`, no allocator; no decoder or parser in this crate panics on any input. Outside
//! tests, clippy denies `unwrap`, `expect`, `panic!`, indexing and unchecked arithmetic here,
//! as in the firmware, so that promise is checked rather than hoped for.
#![no_std]
#![deny(missing_docs)]
#![cfg_attr(
    not(test),
    deny(
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::panic,
        clippy::indexing_slicing,
        clippy::arithmetic_side_effects
    )
)]

#[macro_use]
mod macros;

pub mod can;
pub mod depthcam;
pub mod frame;
pub mod line;
pub mod lrf;
pub mod planner;
pub mod ptu;
pub mod rmld;
pub mod sign;
pub mod units;
