//! COBS framing of postcard messages for byte streams (serial links).
//!
//! # Wire format
//!
//! ```text
//! frame    = COBS(raw) ++ [0x00]
//! raw      = version:u8 ++ seq:u16 LE ++ payload ++ crc:u32 LE
//! payload  = postcard(message)
//! crc      = CRC-32/ISO-HDLC (the zlib/Ethernet CRC-32) over version ++ seq ++ payload
//! ```
//!
//! COBS removes every 0x00 from `raw`, so the single 0x00 after each frame is an unambiguous
//! delimiter: a receiver that joins mid-stream, or loses bytes, resynchronises at the next
//! 0x00 and loses at most the damaged frame. An empty frame (two delimiters in a row) is
//! padding and ignored, so a sender may emit a lone 0x00 to flush a receiver's partial
//! frame after a reset.
//!
//! # Panics
//!
//! Nothing in this module panics on any input: [`encode`], [`FrameDecoder::push`],
//! [`FrameDecoder::feed`], [`decode`] and [`Decoder::push`] report every problem as a
//! [`FrameError`]. Nothing allocates.
//!
//! ```
//! use apache_protocol::frame::{encode, Decoder};
//!
//! let mut buf = [0u8; 32];
//! let n = encode(7, &(1u8, -2i32), &mut buf).unwrap();
//! let mut dec: Decoder<(u8, i32), 64> = Decoder::new();
//! let got: Vec<_> = buf[..n].iter().filter_map(|b| dec.push(*b)).collect();
//! assert_eq!(got, vec![Ok((7, (1u8, -2i32)))]);
//! ```

use core::fmt;
use core::marker::PhantomData;

use crc::{Crc, CRC_32_ISO_HDLC};
use postcard::experimental::max_size::MaxSize;
use serde::{de::DeserializeOwned, Serialize};

/// Version byte carried in every frame header; a decoder rejects any other value.
pub const PROTOCOL_VERSION: u8 = 1;

/// Bytes of the header: version (1) + sequence number (2).
pub const HEADER_LEN: usize = 3;

/// Bytes of the trailing CRC-32.
pub const CRC_LEN: usize = 4;

/// The CRC used by the framing (CRC-32/ISO-HDLC, as zlib's `crc32`).
pub static FRAME_CRC: Crc<u32> = Crc::<u32>::new(&CRC_32_ISO_HDLC);

/// Upper bound of a complete frame (COBS overhead and the 0x00 delimiter included) whose
/// postcard payload is at most `payload_max` bytes.
pub const fn max_encoded_len(payload_max: usize) -> usize {
    // Saturating: a bound for an absurd `payload_max` stays a (useless) bound, not a panic.
    let raw = HEADER_LEN
        .saturating_add(payload_max)
        .saturating_add(CRC_LEN);
    // COBS: one code byte up front plus one per full 254-byte block; then the delimiter.
    raw.saturating_add(raw / 254).saturating_add(2)
}

/// Largest frame on the PTU serial link (host <-> firmware), delimiter included.
pub const MAX_PTU_FRAME: usize = max_encoded_len(max_payload(
    crate::ptu::PtuCommand::POSTCARD_MAX_SIZE,
    crate::ptu::PtuReply::POSTCARD_MAX_SIZE,
));

/// Largest frame on the planner link (mission planner <-> host daemon), delimiter included.
pub const MAX_PLANNER_FRAME: usize = max_encoded_len(max_payload(
    crate::planner::Request::POSTCARD_MAX_SIZE,
    crate::planner::HeadToPlanner::POSTCARD_MAX_SIZE,
));

const fn max_payload(a: usize, b: usize) -> usize {
    if a > b {
        a
    } else {
        b
    }
}

/// Everything that can go wrong while framing or unframing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum FrameError {
    /// A frame grew beyond the decoder's capacity; bytes are dropped until the next 0x00.
    Overflow,
    /// The bytes between two delimiters are not valid COBS.
    BadCobs,
    /// The CRC-32 does not match the header and payload.
    BadCrc,
    /// The payload is not a valid postcard encoding of the expected message (or has trailing
    /// bytes), or the message could not be serialised.
    BadPayload,
    /// The header names a protocol version this crate does not speak (the value is given).
    UnsupportedVersion(u8),
    /// The decoded frame is shorter than header plus CRC.
    TooShort,
    /// The caller's output buffer cannot hold the encoded frame.
    BufferTooSmall,
}

impl fmt::Display for FrameError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FrameError::Overflow => f.write_str("frame exceeds the decoder's buffer"),
            FrameError::BadCobs => f.write_str("invalid COBS encoding"),
            FrameError::BadCrc => f.write_str("CRC mismatch"),
            FrameError::BadPayload => f.write_str("invalid postcard payload"),
            FrameError::UnsupportedVersion(v) => {
                write!(
                    f,
                    "unsupported protocol version {v} (expected {PROTOCOL_VERSION})"
                )
            }
            FrameError::TooShort => f.write_str("frame shorter than header and CRC"),
            FrameError::BufferTooSmall => f.write_str("output buffer too small for the frame"),
        }
    }
}

impl core::error::Error for FrameError {}

/// Streaming COBS encoder and CRC-32 over the caller's buffer; doubles as a postcard flavor
/// so a message is serialised, checksummed and stuffed in one pass without scratch space.
///
/// Every write goes through `put`, which records a too-small buffer instead of indexing out
/// of bounds; the failure surfaces once, in `finish`.
struct CobsWriter<'a> {
    out: &'a mut [u8],
    /// Where the next data byte goes.
    pos: usize,
    /// Index of the pending code byte of the current block.
    code_idx: usize,
    /// Current block's code (1 + data bytes so far).
    code: u8,
    crc: crc::Digest<'static, u32>,
    full: bool,
}

impl<'a> CobsWriter<'a> {
    fn new(out: &'a mut [u8]) -> Self {
        CobsWriter {
            out,
            pos: 1,
            code_idx: 0,
            code: 1,
            crc: FRAME_CRC.digest(),
            full: false,
        }
    }

    fn put(&mut self, idx: usize, b: u8) {
        match self.out.get_mut(idx) {
            Some(slot) => *slot = b,
            None => self.full = true,
        }
    }

    /// Writes the pending code byte and opens a new block after it.
    fn close_block(&mut self) {
        self.put(self.code_idx, self.code);
        self.code_idx = self.pos;
        // `pos` stops growing once the output is full, so it stays near `out.len()`.
        self.pos = self.pos.saturating_add(1);
        self.code = 1;
    }

    /// Stuffs one raw byte (no CRC update); returns false once the buffer is known full.
    fn stuff(&mut self, b: u8) -> bool {
        if self.full {
            return false;
        }
        if b == 0 {
            self.close_block();
        } else {
            self.put(self.pos, b);
            self.pos = self.pos.saturating_add(1);
            // `code` is reset to 1 when it reaches 0xFF, so it never overflows.
            self.code = self.code.saturating_add(1);
            // A full block (254 data bytes) carries no implied zero.
            if self.code == 0xFF {
                self.close_block();
            }
        }
        !self.full
    }

    fn push_raw(&mut self, b: u8) -> bool {
        self.crc.update(&[b]);
        self.stuff(b)
    }

    /// Appends the CRC, closes the last COBS block and writes the delimiter.
    fn finish(mut self) -> Result<usize, FrameError> {
        let crc = core::mem::replace(&mut self.crc, FRAME_CRC.digest()).finalize();
        for b in crc.to_le_bytes() {
            self.stuff(b);
        }
        self.put(self.code_idx, self.code);
        self.put(self.pos, 0);
        if self.full {
            Err(FrameError::BufferTooSmall)
        } else {
            // `pos` indexed the delimiter inside `out`, so `pos + 1 <= out.len()`.
            Ok(self.pos.saturating_add(1))
        }
    }
}

impl postcard::ser_flavors::Flavor for CobsWriter<'_> {
    type Output = Self;

    fn try_push(&mut self, data: u8) -> postcard::Result<()> {
        if self.push_raw(data) {
            Ok(())
        } else {
            Err(postcard::Error::SerializeBufferFull)
        }
    }

    fn finalize(self) -> postcard::Result<Self> {
        Ok(self)
    }
}

/// Encodes `msg` with sequence number `seq` as one complete frame (trailing 0x00 included)
/// into `out` and returns the frame's length.
///
/// Size `out` with [`max_encoded_len`] (or [`MAX_PTU_FRAME`] / [`MAX_PLANNER_FRAME`]); a
/// too-small buffer yields [`FrameError::BufferTooSmall`], never a partial frame.
pub fn encode<T: Serialize + ?Sized>(
    seq: u16,
    msg: &T,
    out: &mut [u8],
) -> Result<usize, FrameError> {
    let mut w = CobsWriter::new(out);
    let [lo, hi] = seq.to_le_bytes();
    for b in [PROTOCOL_VERSION, lo, hi] {
        w.push_raw(b);
    }
    match postcard::serialize_with_flavor(msg, w) {
        Ok(w) => w.finish(),
        Err(postcard::Error::SerializeBufferFull) => Err(FrameError::BufferTooSmall),
        Err(_) => Err(FrameError::BadPayload),
    }
}

/// One validated frame: version checked, CRC checked, payload not yet deserialised.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RawFrame<'a> {
    /// Sequence number from the header.
    pub seq: u16,
    /// Postcard payload (header and CRC stripped).
    pub payload: &'a [u8],
}

impl<'a> RawFrame<'a> {
    /// Validates one decoded (un-stuffed) frame: length, CRC, then version.
    pub fn parse(raw: &'a [u8]) -> Result<Self, FrameError> {
        let Some((body, crc)) = raw.split_last_chunk::<CRC_LEN>() else {
            return Err(FrameError::TooShort);
        };
        let Some((&[version, seq_lo, seq_hi], payload)) = body.split_first_chunk::<HEADER_LEN>()
        else {
            return Err(FrameError::TooShort);
        };
        if FRAME_CRC.checksum(body) != u32::from_le_bytes(*crc) {
            return Err(FrameError::BadCrc);
        }
        if version != PROTOCOL_VERSION {
            return Err(FrameError::UnsupportedVersion(version));
        }
        Ok(RawFrame {
            seq: u16::from_le_bytes([seq_lo, seq_hi]),
            payload,
        })
    }
}

/// Deserialises the payload of a validated frame; trailing bytes are an error.
pub fn decode<T: DeserializeOwned>(raw: RawFrame<'_>) -> Result<(u16, T), FrameError> {
    match postcard::take_from_bytes::<T>(raw.payload) {
        Ok((msg, [])) => Ok((raw.seq, msg)),
        _ => Err(FrameError::BadPayload),
    }
}

/// Un-stuffs COBS in place; returns the decoded bytes (a prefix of `buf`).
///
/// Decoding never writes ahead of reading (`write <= read`), so every `get_mut(write)`
/// below finds its slot; the sums stay below `buf.len() + 256` and cannot overflow.
fn cobs_decode_in_place(buf: &mut [u8]) -> Result<&[u8], FrameError> {
    let mut read = 0usize;
    let mut write = 0usize;
    while let Some(&code) = buf.get(read) {
        if code == 0 {
            return Err(FrameError::BadCobs);
        }
        let start = read.saturating_add(1);
        let end = read.saturating_add(usize::from(code));
        if end > buf.len() {
            return Err(FrameError::BadCobs);
        }
        for i in start..end {
            let b = buf.get(i).copied().ok_or(FrameError::BadCobs)?;
            if b == 0 {
                return Err(FrameError::BadCobs);
            }
            *buf.get_mut(write).ok_or(FrameError::BadCobs)? = b;
            write = write.saturating_add(1);
        }
        read = end;
        // A block shorter than 254 bytes implies a zero, except at the very end.
        if code != 0xFF && read < buf.len() {
            *buf.get_mut(write).ok_or(FrameError::BadCobs)? = 0;
            write = write.saturating_add(1);
        }
    }
    buf.get(..write).ok_or(FrameError::BadCobs)
}

/// Result of [`FrameDecoder::feed`]: what the first complete frame (if any) in a chunk was.
#[derive(Debug, PartialEq, Eq)]
pub enum FeedResult<'a, 'b> {
    /// The whole chunk was consumed without completing a frame.
    Consumed,
    /// A frame was completed; `remaining` is the unconsumed rest of the chunk.
    Frame {
        /// The validated frame.
        frame: RawFrame<'a>,
        /// Bytes of the chunk after the frame's delimiter.
        remaining: &'b [u8],
    },
    /// A damaged frame ended (or overflowed the buffer); `remaining` is the rest of the chunk.
    Error {
        /// Why the frame was dropped.
        error: FrameError,
        /// Bytes of the chunk after the point where the error was reported.
        remaining: &'b [u8],
    },
}

/// Fixed-capacity frame accumulator: holds up to `N` COBS bytes of one frame (delimiter
/// excluded), so `N = MAX_PTU_FRAME` (or `MAX_PLANNER_FRAME`) suffices for every message.
#[derive(Debug, Clone)]
pub struct FrameDecoder<const N: usize> {
    buf: [u8; N],
    len: usize,
    /// Set after an overflow: drop bytes until the next delimiter.
    discarding: bool,
}

impl<const N: usize> Default for FrameDecoder<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> FrameDecoder<N> {
    /// An empty decoder.
    pub const fn new() -> Self {
        FrameDecoder {
            buf: [0; N],
            len: 0,
            discarding: false,
        }
    }

    /// Forgets any partial frame (e.g. after reopening the port).
    pub fn reset(&mut self) {
        self.len = 0;
        self.discarding = false;
    }

    /// Feeds one byte; returns a frame or an error when a frame ends (or overflows).
    ///
    /// An overflow is reported once, at the byte that did not fit; the rest of that frame is
    /// then dropped silently up to its delimiter. Empty frames are ignored.
    pub fn push(&mut self, byte: u8) -> Option<Result<RawFrame<'_>, FrameError>> {
        if byte != 0 {
            if self.discarding {
                return None;
            }
            if let Some(slot) = self.buf.get_mut(self.len) {
                *slot = byte;
                // `len < N` here, so this cannot saturate.
                self.len = self.len.saturating_add(1);
                return None;
            }
            self.len = 0;
            self.discarding = true;
            return Some(Err(FrameError::Overflow));
        }
        let len = core::mem::replace(&mut self.len, 0);
        if core::mem::replace(&mut self.discarding, false) || len == 0 {
            return None;
        }
        // `len <= N` always; an impossible longer length would decode as an empty frame.
        let frame = self.buf.get_mut(..len).unwrap_or_default();
        Some(cobs_decode_in_place(frame).and_then(RawFrame::parse))
    }

    /// Feeds a chunk, stopping at the first completed frame or error (postcard accumulator
    /// style); call again with `remaining` to continue.
    pub fn feed<'a, 'b>(&'a mut self, bytes: &'b [u8]) -> FeedResult<'a, 'b> {
        let mut rest = bytes;
        while let Some((&b, remaining)) = rest.split_first() {
            rest = remaining;
            // A completed frame is handled here rather than through `push`: returning a
            // borrow of `self` from inside the loop is only accepted when it is made here.
            if b == 0 && self.len > 0 && !self.discarding {
                let len = core::mem::replace(&mut self.len, 0);
                let frame = self.buf.get_mut(..len).unwrap_or_default();
                return match cobs_decode_in_place(frame).and_then(RawFrame::parse) {
                    Ok(frame) => FeedResult::Frame { frame, remaining },
                    Err(error) => FeedResult::Error { error, remaining },
                };
            }
            if let Some(Err(error)) = self.push(b) {
                return FeedResult::Error { error, remaining };
            }
        }
        FeedResult::Consumed
    }
}

/// Typed convenience over [`FrameDecoder`]: yields `(seq, message)` pairs.
#[derive(Debug, Clone)]
pub struct Decoder<T, const N: usize> {
    inner: FrameDecoder<N>,
    _msg: PhantomData<fn() -> T>,
}

impl<T: DeserializeOwned, const N: usize> Default for Decoder<T, N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<T: DeserializeOwned, const N: usize> Decoder<T, N> {
    /// An empty decoder.
    pub const fn new() -> Self {
        Decoder {
            inner: FrameDecoder::new(),
            _msg: PhantomData,
        }
    }

    /// Forgets any partial frame.
    pub fn reset(&mut self) {
        self.inner.reset();
    }

    /// Feeds one byte; returns a decoded message or an error when a frame ends.
    pub fn push(&mut self, byte: u8) -> Option<Result<(u16, T), FrameError>> {
        self.inner.push(byte).map(|r| r.and_then(decode::<T>))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frames(bytes: &[u8]) -> heapless::Vec<Result<(u16, u32), FrameError>, 16> {
        let mut dec: Decoder<u32, 32> = Decoder::new();
        let mut out = heapless::Vec::new();
        for &b in bytes {
            if let Some(r) = dec.push(b) {
                let _ = out.push(r);
            }
        }
        out
    }

    #[test]
    fn round_trip_and_padding() {
        let mut buf = [0u8; 32];
        let n = encode(0x1234, &0xdead_beefu32, &mut buf).unwrap();
        assert_eq!(buf[n - 1], 0);
        assert!(!buf[..n - 1].contains(&0));
        let mut stream = [0u8; 40];
        stream[2..2 + n].copy_from_slice(&buf[..n]);
        assert_eq!(frames(&stream[..]).as_slice(), &[Ok((0x1234, 0xdead_beef))]);
    }

    #[test]
    fn small_buffer_is_an_error() {
        let mut full = [0u8; 32];
        let n = encode(1, &7u32, &mut full).unwrap();
        for len in 0..n {
            let mut buf = [0u8; 32];
            assert_eq!(
                encode(1, &7u32, &mut buf[..len]),
                Err(FrameError::BufferTooSmall)
            );
        }
    }

    #[test]
    fn overflow_then_resync() {
        let mut buf = [0u8; 32];
        let n = encode(5, &9u32, &mut buf).unwrap();
        let mut stream = [0xAAu8; 80];
        stream[40] = 0;
        stream[41..41 + n].copy_from_slice(&buf[..n]);
        let got = frames(&stream[..41 + n]);
        assert_eq!(got.as_slice(), &[Err(FrameError::Overflow), Ok((5, 9))]);
    }

    #[test]
    fn cobs_long_runs() {
        // 254-byte runs exercise the 0xFF code path, on both sides of a zero.
        let mut data = [0x11u8; 600];
        data[254] = 0;
        data[509] = 0;
        let mut out = [0u8; 700];
        let mut w = CobsWriter::new(&mut out);
        for &b in &data {
            assert!(w.stuff(b));
        }
        let (pos, code_idx, code) = (w.pos, w.code_idx, w.code);
        out[code_idx] = code;
        let decoded = cobs_decode_in_place(&mut out[..pos]).unwrap();
        assert_eq!(decoded, &data[..]);
    }

    #[test]
    fn long_frames_round_trip() {
        // Frames beyond 254 bytes cross COBS block boundaries, with and without zeros.
        for zero_every in [0usize, 1, 7, 254, 255] {
            let mut v = heapless::Vec::<u8, 600>::new();
            for i in 0..600 {
                let z = zero_every != 0 && i % zero_every == 0;
                v.push(if z { 0 } else { (i % 251) as u8 + 1 }).unwrap();
            }
            let mut buf = [0u8; max_encoded_len(603)];
            let n = encode(9, &v, &mut buf).unwrap();
            assert!(!buf[..n - 1].contains(&0));
            let mut dec: Decoder<heapless::Vec<u8, 600>, 700> = Decoder::new();
            let got: heapless::Vec<_, 2> = buf[..n].iter().filter_map(|b| dec.push(*b)).collect();
            assert_eq!(got.as_slice(), &[Ok((9, v))]);
        }
    }
}
