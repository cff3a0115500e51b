//! The PTU link ([`crate::ptu`]) mapped onto classic CAN 2.0 data frames (11-bit ids, at most
//! 8 data bytes).
//!
//! # Identifier layout
//!
//! In the spirit of CANopen's predefined connection set, an id is
//! `function code (4 bits) << 7 | node id (7 bits)`; the node id names the PTU, whichever
//! direction the frame travels. A lower function code wins arbitration, so `Stop` pre-empts
//! everything and telemetry yields to commands. Function code 0 (CANopen's NMT) is never
//! sent by this mapping and, like any code not listed, decodes to [`CanMessage::Unknown`].
//!
//! | fc | name        | dir | data (little-endian)                                  | len |
//! |----|-------------|-----|-------------------------------------------------------|-----|
//! | 1  | `STOP`      | h>p | seq u16 (Stop), or seq u16 + 0x01 (EStop)             | 2 / 3 |
//! | 2  | `MOVE_A`    | h>p | seq u16, target pan i24, target tilt i24              | 8   |
//! | 3  | `MOVE_B`    | h>p | tag u8, max_vel u24, max_acc u24, flags u8 (bit0 sync)| 8   |
//! | 4  | `SWEEP_A`   | h>p | seq u16, from pan i24, from tilt i24                  | 8   |
//! | 5  | `SWEEP_B`   | h>p | tag u8, to pan i24, to tilt i24                       | 7   |
//! | 6  | `SWEEP_C`   | h>p | tag u8, velocity u32 (Sweep), + 0x01 (QueueSweep)      | 5 / 6 |
//! | 7  | `VELOCITY`  | h>p | seq u16, pan rate i24, tilt rate i24                  | 8   |
//! | 8  | `LIMITS_A`  | h>p | seq u16, min pan i24, min tilt i24                    | 8   |
//! | 9  | `LIMITS_B`  | h>p | tag u8, max pan i24, max tilt i24                     | 7   |
//! | 10 | `LIMITS_C`  | h>p | tag u8, max_vel u24, max_acc u24                      | 7   |
//! | 11 | `CONTROL`   | h>p | seq u16, op u8 (1 Home, 2 ClearFault, 3 Heartbeat, 4 GetState, 5 SetTelemetryRate, 6 ClearEStop, 7 SetKeepOut), then: op 3 session u32; op 5 hz u16; op 7 slot u8, present u8 (0/1) | 3, 5 or 7 |
//! | 12 | `ACK`       | p>h | seq u16 (Ack), or seq u16 + NackCode u8 (Nack)        | 2 / 3 |
//! | 13 | `STATE_A`   | p>h | time_us u32, flags u16, FaultCode u8                  | 7   |
//! | 14 | `STATE_B`   | p>h | position pan i32, position tilt i32                   | 8   |
//! | 15 | `STATE_C`   | p>h | velocity pan i32, velocity tilt i32                   | 8   |
//!
//! `EStop` shares the `STOP` id, the highest-priority one, so it pre-empts everything on
//! the bus; `ClearEStop` is a `CONTROL` op of ordinary priority. `SetKeepOut` with a box
//! is `CONTROL` op 7 (present = 1) followed by two `LIMITS_B`-shaped frames (tag u8, pan
//! i24, tilt i24): the box's min, then its max; with present = 0 it is the one frame.
//!
//! # Units and ranges
//!
//! The units are those of [`crate::ptu`] (millidegrees, millidegrees per second and per
//! second squared, microseconds). Commands carry angles and rates as 24-bit integers to fit
//! 8 bytes: angles and signed rates in ±8 388 607 (±8388.607°), unsigned rates up to
//! 16 777 215. A command outside these ranges is refused by [`encode_command`] with
//! [`CanError::OutOfRange`]; within them the mapping is lossless. Telemetry is lossless
//! (full `i32`).
//!
//! # Multi-frame sequences
//!
//! `MoveTo` (A, B), `Sweep` and `QueueSweep` (A, B, C), `SetLimits` (A, B, C), `SetKeepOut` with a box
//! (`CONTROL`, `LIMITS_B`, `LIMITS_B`) and `State` (A, B, C) span
//! several frames sent back to back in that order by one sender; CAN keeps the order of one
//! sender's frames. Continuation frames of commands carry `tag` = the low byte of the
//! command's `seq`, so a continuation is never joined to a stale first frame. A
//! [`Reassembler`] keeps one partial sequence per node: a continuation without its
//! predecessor is [`CanError::UnexpectedFrame`], a first frame that interrupts a pending
//! sequence drops the old one ([`CanError::Interrupted`], the new frame is kept).
//!
//! # Panics
//!
//! Nothing in this module panics on any input.
//!
//! ```
//! use apache_protocol::can::{encode_command, CanMessage, Reassembler};
//! use apache_protocol::ptu::{PanTilt, PtuCommand};
//!
//! let cmd = PtuCommand::MoveTo { target: PanTilt::new(10_000, -5_000), max_vel: 30_000,
//!                                max_acc: 60_000, sync: true };
//! let frames = encode_command(5, 42, &cmd).unwrap();
//! assert_eq!(frames.len(), 2);
//! let mut rx: Reassembler<4> = Reassembler::new();
//! assert_eq!(rx.push(&frames[0]), Ok(None));
//! assert_eq!(rx.push(&frames[1]), Ok(Some(CanMessage::Command { node: 5, seq: 42, command: cmd })));
//! ```

use core::fmt;

use embedded_can::{Id, StandardId};

use crate::ptu::{PanTilt, PtuCommand, PtuReply};

/// Highest node id (7 bits).
pub const MAX_NODE: u8 = 0x7F;

/// Most frames one message needs.
pub const MAX_FRAMES: usize = 3;

/// Smallest value of a 24-bit signed field.
pub const I24_MIN: i32 = -(1 << 23);
/// Largest value of a 24-bit signed field.
pub const I24_MAX: i32 = (1 << 23) - 1;
/// Largest value of a 24-bit unsigned field.
pub const U24_MAX: u32 = (1 << 24) - 1;

/// Function codes (the high 4 bits of the 11-bit id).
#[allow(missing_docs)] // the names are documented in the module's table
pub mod function {
    pub const STOP: u8 = 1;
    pub const MOVE_A: u8 = 2;
    pub const MOVE_B: u8 = 3;
    pub const SWEEP_A: u8 = 4;
    pub const SWEEP_B: u8 = 5;
    pub const SWEEP_C: u8 = 6;
    pub const VELOCITY: u8 = 7;
    pub const LIMITS_A: u8 = 8;
    pub const LIMITS_B: u8 = 9;
    pub const LIMITS_C: u8 = 10;
    pub const CONTROL: u8 = 11;
    pub const ACK: u8 = 12;
    pub const STATE_A: u8 = 13;
    pub const STATE_B: u8 = 14;
    pub const STATE_C: u8 = 15;
}

/// `CONTROL` op codes.
mod op {
    pub const HOME: u8 = 1;
    pub const CLEAR_FAULT: u8 = 2;
    pub const HEARTBEAT: u8 = 3;
    pub const GET_STATE: u8 = 4;
    pub const SET_TELEMETRY_RATE: u8 = 5;
    pub const CLEAR_ESTOP: u8 = 6;
    pub const SET_KEEP_OUT: u8 = 7;
}

/// The last byte of a six-byte `SWEEP_C` frame: the sweep is a `QueueSweep`.
const SWEEP_QUEUED: u8 = 1;

/// The `STOP` frame's kind byte of an `EStop`.
const STOP_KIND_ESTOP: u8 = 1;

/// Everything that can go wrong mapping the PTU link onto CAN.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum CanError {
    /// A node id above 127 was given to an encoder.
    BadNode,
    /// A value does not fit its CAN field (24-bit angles and rates).
    OutOfRange,
    /// A frame has the wrong data length for its function code.
    BadLength,
    /// A field holds an invalid value (reserved flag bits set, ...).
    BadData,
    /// A continuation frame arrived without its predecessor, or with another command's tag.
    UnexpectedFrame,
    /// A first frame arrived while a sequence was pending; the pending one was dropped.
    Interrupted,
    /// The frame uses an extended (29-bit) id or is a remote frame.
    NotStandardData,
    /// The reassembler tracks as many nodes as it can hold.
    TooManyNodes,
}

impl fmt::Display for CanError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            CanError::BadNode => "node id above 127",
            CanError::OutOfRange => "value does not fit its CAN field",
            CanError::BadLength => "wrong data length for the function code",
            CanError::BadData => "invalid field value",
            CanError::UnexpectedFrame => "continuation frame without its first frame",
            CanError::Interrupted => "multi-frame sequence interrupted by a new one",
            CanError::NotStandardData => "not a standard-id data frame",
            CanError::TooManyNodes => "reassembler full",
        })
    }
}

impl core::error::Error for CanError {}

/// A classic CAN data frame with an 11-bit id; converts to and from any
/// [`embedded_can::Frame`] (socketcan's, a firmware HAL's).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct CanFrame {
    /// The 11-bit identifier.
    pub id: u16,
    /// Number of valid bytes in `data` (0..=8).
    pub len: u8,
    /// Payload; bytes past `len` are zero when built by this crate.
    pub data: [u8; 8],
}

impl CanFrame {
    /// A frame from an id (`function << 7 | node`) and up to 8 bytes; `None` otherwise.
    pub fn from_parts(id: u16, data: &[u8]) -> Option<Self> {
        if id > StandardId::MAX.as_raw() || data.len() > 8 {
            return None;
        }
        let mut buf = [0; 8];
        buf.get_mut(..data.len())?.copy_from_slice(data);
        Some(CanFrame {
            id,
            len: data.len() as u8,
            data: buf,
        })
    }

    /// The id for a function code and node.
    pub const fn make_id(function: u8, node: u8) -> u16 {
        ((function as u16 & 0xF) << 7) | (node as u16 & 0x7F)
    }

    /// The function code (high 4 bits of the id).
    pub const fn function(&self) -> u8 {
        ((self.id >> 7) & 0xF) as u8
    }

    /// The node id (low 7 bits of the id).
    pub const fn node(&self) -> u8 {
        (self.id & 0x7F) as u8
    }

    /// The valid data bytes (`len` clamped to 8).
    pub fn payload(&self) -> &[u8] {
        self.data.get(..usize::from(self.len)).unwrap_or(&self.data)
    }

    /// Converts from any `embedded_can` frame; extended ids and remote frames are refused.
    pub fn from_frame<F: embedded_can::Frame>(f: &F) -> Result<Self, CanError> {
        match f.id() {
            Id::Standard(id) if f.is_data_frame() => {
                CanFrame::from_parts(id.as_raw(), f.data()).ok_or(CanError::BadLength)
            }
            _ => Err(CanError::NotStandardData),
        }
    }

    /// Converts to any `embedded_can` frame type.
    pub fn to_frame<F: embedded_can::Frame>(&self) -> Option<F> {
        F::new(StandardId::new(self.id)?, self.payload())
    }
}

impl embedded_can::Frame for CanFrame {
    fn new(id: impl Into<Id>, data: &[u8]) -> Option<Self> {
        match id.into() {
            Id::Standard(id) => CanFrame::from_parts(id.as_raw(), data),
            Id::Extended(_) => None,
        }
    }

    /// Remote frames are not part of this mapping.
    fn new_remote(_id: impl Into<Id>, _dlc: usize) -> Option<Self> {
        None
    }

    fn is_extended(&self) -> bool {
        false
    }

    fn is_remote_frame(&self) -> bool {
        false
    }

    fn id(&self) -> Id {
        // `id` is public and may hold garbage; mask to 11 bits rather than panic.
        Id::Standard(StandardId::new(self.id & 0x7FF).unwrap_or(StandardId::ZERO))
    }

    fn dlc(&self) -> usize {
        usize::from(self.len).min(8)
    }

    fn data(&self) -> &[u8] {
        self.payload()
    }
}

/// A decoded PTU-link message, or an unmapped frame kept verbatim.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CanMessage {
    /// A host -> PTU command for `node`, with the sequence number Acks refer to.
    Command {
        /// PTU node id.
        node: u8,
        /// Sequence number of the command.
        seq: u16,
        /// The command.
        command: PtuCommand,
    },
    /// A PTU -> host reply or telemetry from `node`.
    Reply {
        /// PTU node id.
        node: u8,
        /// The reply.
        reply: PtuReply,
    },
    /// A frame with a function code (or `CONTROL` op) this mapping does not define.
    Unknown {
        /// The function code.
        function: u8,
        /// The node id.
        node: u8,
        /// The frame's data.
        data: heapless::Vec<u8, 8>,
    },
}

/// Up to [`MAX_FRAMES`] frames of one message, in sending order.
pub type Frames = heapless::Vec<CanFrame, MAX_FRAMES>;

/// Little-endian field writer over one frame's 8 bytes.
struct W {
    buf: [u8; 8],
    len: usize,
}

impl W {
    fn new() -> Self {
        W {
            buf: [0; 8],
            len: 0,
        }
    }

    fn bytes(&mut self, b: &[u8]) {
        // Every layout in this module is at most 8 bytes; `get_mut` keeps that unpanicking.
        let end = self.len.saturating_add(b.len());
        if let Some(dst) = self.buf.get_mut(self.len..end) {
            dst.copy_from_slice(b);
            self.len = end;
        }
    }

    fn u8(mut self, v: u8) -> Self {
        self.bytes(&[v]);
        self
    }

    fn u16(mut self, v: u16) -> Self {
        self.bytes(&v.to_le_bytes());
        self
    }

    fn u32(mut self, v: u32) -> Self {
        self.bytes(&v.to_le_bytes());
        self
    }

    fn i32(mut self, v: i32) -> Self {
        self.bytes(&v.to_le_bytes());
        self
    }

    fn i24(mut self, v: i32) -> Result<Self, CanError> {
        if !(I24_MIN..=I24_MAX).contains(&v) {
            return Err(CanError::OutOfRange);
        }
        self.bytes(&v.to_le_bytes()[..3]);
        Ok(self)
    }

    fn u24(mut self, v: u32) -> Result<Self, CanError> {
        if v > U24_MAX {
            return Err(CanError::OutOfRange);
        }
        self.bytes(&v.to_le_bytes()[..3]);
        Ok(self)
    }

    fn frame(self, function: u8, node: u8) -> CanFrame {
        CanFrame {
            id: CanFrame::make_id(function, node),
            len: self.len as u8,
            data: self.buf,
        }
    }
}

/// Little-endian field reader over a frame's data; the length is checked up front.
struct R<'a> {
    data: &'a [u8],
}

impl<'a> R<'a> {
    fn new(data: &'a [u8], len: usize) -> Result<Self, CanError> {
        if data.len() == len {
            Ok(R { data })
        } else {
            Err(CanError::BadLength)
        }
    }

    fn take<const K: usize>(&mut self) -> [u8; K] {
        let mut out = [0; K];
        if let Some((head, rest)) = self.data.split_at_checked(K) {
            out.copy_from_slice(head);
            self.data = rest;
        }
        out
    }

    fn u8(&mut self) -> u8 {
        self.take::<1>()[0]
    }

    fn u16(&mut self) -> u16 {
        u16::from_le_bytes(self.take())
    }

    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }

    fn i32(&mut self) -> i32 {
        i32::from_le_bytes(self.take())
    }

    fn i24(&mut self) -> i32 {
        let [a, b, c] = self.take();
        // Sign-extend by placing the 24 bits high and shifting back arithmetically.
        i32::from_le_bytes([0, a, b, c]) >> 8
    }

    fn u24(&mut self) -> u32 {
        let [a, b, c] = self.take();
        u32::from_le_bytes([a, b, c, 0])
    }

    fn pan_tilt24(&mut self) -> PanTilt {
        let pan = self.i24();
        PanTilt::new(pan, self.i24())
    }
}

fn check_node(node: u8) -> Result<(), CanError> {
    if node > MAX_NODE {
        Err(CanError::BadNode)
    } else {
        Ok(())
    }
}

fn frames<const K: usize>(list: [CanFrame; K]) -> Frames {
    let mut v = Frames::new();
    for f in list {
        // K <= MAX_FRAMES at every call site, so this never drops a frame.
        let _ = v.push(f);
    }
    v
}

/// Encodes a command for PTU `node` as its frame sequence.
pub fn encode_command(node: u8, seq: u16, cmd: &PtuCommand) -> Result<Frames, CanError> {
    use function::*;
    check_node(node)?;
    let tag = seq as u8; // the low byte links continuation frames to their first frame
    let first = |t: PanTilt| W::new().u16(seq).i24(t.pan)?.i24(t.tilt);
    let control = |op: u8| frames([W::new().u16(seq).u8(op).frame(CONTROL, node)]);
    Ok(match *cmd {
        PtuCommand::Stop => frames([W::new().u16(seq).frame(STOP, node)]),
        PtuCommand::EStop => frames([W::new().u16(seq).u8(STOP_KIND_ESTOP).frame(STOP, node)]),
        PtuCommand::ClearEStop => control(op::CLEAR_ESTOP),
        PtuCommand::SetKeepOut { slot, area } => {
            let head = W::new()
                .u16(seq)
                .u8(op::SET_KEEP_OUT)
                .u8(slot)
                .u8(u8::from(area.is_some()))
                .frame(CONTROL, node);
            match area {
                None => frames([head]),
                Some(k) => {
                    let point = |p: PanTilt| -> Result<CanFrame, CanError> {
                        Ok(W::new()
                            .u8(tag)
                            .i24(p.pan)?
                            .i24(p.tilt)?
                            .frame(LIMITS_B, node))
                    };
                    frames([head, point(k.min)?, point(k.max)?])
                }
            }
        }
        PtuCommand::MoveTo {
            target,
            max_vel,
            max_acc,
            sync,
        } => frames([
            first(target)?.frame(MOVE_A, node),
            W::new()
                .u8(tag)
                .u24(max_vel)?
                .u24(max_acc)?
                .u8(u8::from(sync))
                .frame(MOVE_B, node),
        ]),
        PtuCommand::Sweep { from, to, velocity } => frames([
            first(from)?.frame(SWEEP_A, node),
            W::new()
                .u8(tag)
                .i24(to.pan)?
                .i24(to.tilt)?
                .frame(SWEEP_B, node),
            W::new().u8(tag).u32(velocity).frame(SWEEP_C, node),
        ]),
        PtuCommand::QueueSweep { from, to, velocity } => frames([
            first(from)?.frame(SWEEP_A, node),
            W::new()
                .u8(tag)
                .i24(to.pan)?
                .i24(to.tilt)?
                .frame(SWEEP_B, node),
            W::new()
                .u8(tag)
                .u32(velocity)
                .u8(SWEEP_QUEUED)
                .frame(SWEEP_C, node),
        ]),
        PtuCommand::Velocity { pan, tilt } => {
            frames([first(PanTilt::new(pan, tilt))?.frame(VELOCITY, node)])
        }
        PtuCommand::SetLimits(l) => frames([
            first(l.min)?.frame(LIMITS_A, node),
            W::new()
                .u8(tag)
                .i24(l.max.pan)?
                .i24(l.max.tilt)?
                .frame(LIMITS_B, node),
            W::new()
                .u8(tag)
                .u24(l.max_vel)?
                .u24(l.max_acc)?
                .frame(LIMITS_C, node),
        ]),
        PtuCommand::Home => control(op::HOME),
        PtuCommand::ClearFault => control(op::CLEAR_FAULT),
        PtuCommand::Heartbeat { session } => frames([W::new()
            .u16(seq)
            .u8(op::HEARTBEAT)
            .u32(session)
            .frame(CONTROL, node)]),
        PtuCommand::GetState => control(op::GET_STATE),
        PtuCommand::SetTelemetryRate { hz } => frames([W::new()
            .u16(seq)
            .u8(op::SET_TELEMETRY_RATE)
            .u16(hz)
            .frame(CONTROL, node)]),
    })
}

/// Encodes a reply or telemetry from PTU `node` as its frame sequence.
pub fn encode_reply(node: u8, reply: &PtuReply) -> Result<Frames, CanError> {
    use function::*;
    check_node(node)?;
    Ok(match *reply {
        PtuReply::Ack { seq } => frames([W::new().u16(seq).frame(ACK, node)]),
        PtuReply::Nack { seq, code } => {
            frames([W::new().u16(seq).u8(code.to_u8()).frame(ACK, node)])
        }
        PtuReply::State(s) => frames([
            W::new()
                .u32(s.time_us)
                .u16(s.flags.0)
                .u8(s.fault.to_u8())
                .frame(STATE_A, node),
            W::new()
                .i32(s.position.pan)
                .i32(s.position.tilt)
                .frame(STATE_B, node),
            W::new()
                .i32(s.velocity.pan)
                .i32(s.velocity.tilt)
                .frame(STATE_C, node),
        ]),
    })
}

mod reassemble;

pub use reassemble::Reassembler;

#[cfg(test)]
mod tests;
