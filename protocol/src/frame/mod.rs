//! COBS framing of postcard messages for byte streams (serial links).
//!
//! # Wire format
//!
//! ```text
//! frame    = COBS(raw) ++ [0x00]
//! raw      = version:u8 ++ seq:u16 LE ++ payload ++ crc:u32 LE          (version 1)
//! raw      = version:u8 ++ seq:u16 LE ++ payload ++ signature ++ crc    (version 2, signed)
//! payload  = postcard(message)
//! crc      = CRC-32/ISO-HDLC (the zlib/Ethernet CRC-32) over everything before it
//! ```
//!
//! A signed frame ([`encode_signed`], version [`SIGNED_VERSION`]) carries a
//! [`crate::sign::Signature`] whose tag covers `version ++ seq ++ payload`; a decoder reports
//! it in [`RawFrame::signature`] and the receiver checks it with [`RawFrame::verify`] (or
//! [`Decoder::push_verified`]). Unsigned frames are unchanged, byte for byte.
//!
//! COBS removes every 0x00 from `raw`, so the single 0x00 after each frame is an unambiguous
//! delimiter: a receiver that joins mid-stream, or loses bytes, resynchronises at the next
//! 0x00 and loses at most the damaged frame. An empty frame (two delimiters in a row) is
//! padding and ignored, so a sender may emit a lone 0x00 to flush a receiver's partial
//! frame after a reset.
//!
//! # Panics
//!
//! Nothing in this module panics on any input: [`encode`], [`encode_signed`],
//! [`FrameDecoder::push`],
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

use crate::sign::{SignError, Signature, Signer, Tagger, Verifier, SIGNATURE_LEN};
use postcard::experimental::max_size::MaxSize;
use serde::{de::DeserializeOwned, Serialize};

/// Version byte of an unsigned frame; a decoder rejects versions other than this and
/// [`SIGNED_VERSION`].
pub const PROTOCOL_VERSION: u8 = 1;

/// Version byte of a signed frame (a signature between payload and CRC).
pub const SIGNED_VERSION: u8 = 2;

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

/// Upper bound of a complete signed frame whose postcard payload is at most `payload_max`
/// bytes.
pub const fn max_signed_encoded_len(payload_max: usize) -> usize {
    max_encoded_len(payload_max.saturating_add(SIGNATURE_LEN))
}

/// Largest frame on the PTU serial link (host <-> firmware), delimiter included; signed
/// frames included.
pub const MAX_PTU_FRAME: usize = max_signed_encoded_len(max_payload(
    crate::ptu::PtuCommand::POSTCARD_MAX_SIZE,
    crate::ptu::PtuReply::POSTCARD_MAX_SIZE,
));

/// Largest frame on the planner link (mission planner <-> host daemon), delimiter included;
/// signed frames included.
pub const MAX_PLANNER_FRAME: usize = max_signed_encoded_len(max_payload(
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
    /// The frame's signature was refused (absent, forged, replayed).
    Unauthenticated(SignError),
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
                    "unsupported protocol version {v} (expected {PROTOCOL_VERSION} or {SIGNED_VERSION})"
                )
            }
            FrameError::TooShort => f.write_str("frame shorter than header and CRC"),
            FrameError::BufferTooSmall => f.write_str("output buffer too small for the frame"),
            FrameError::Unauthenticated(e) => write!(f, "unauthenticated frame: {e}"),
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
    /// The signature being computed over the same bytes as the CRC (signed frames).
    tag: Option<Tagger>,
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
            tag: None,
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
        if let Some(t) = &mut self.tag {
            t.update(&[b]);
        }
        self.stuff(b)
    }

    /// Appends the CRC (after the signature, for a signed frame), closes the last COBS block
    /// and writes the delimiter.
    fn finish(mut self) -> Result<usize, FrameError> {
        if let Some(t) = self.tag.take() {
            for b in t.finish().to_bytes() {
                self.push_raw(b);
            }
        }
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
    encode_with(CobsWriter::new(out), PROTOCOL_VERSION, seq, msg)
}

/// Encodes `msg` as one signed frame (version [`SIGNED_VERSION`]), signed by `signer` with
/// its next counter, into `out`; returns the frame's length.
///
/// Size `out` with [`max_signed_encoded_len`] (or [`MAX_PLANNER_FRAME`]). A failed encoding
/// still uses up a counter, which a verifier tolerates (counters need only increase).
///
/// ```
/// use apache_protocol::frame::{encode_signed, Decoder};
/// use apache_protocol::sign::{Key, Signer, Verifier};
///
/// let key = Key::new([5; 32]);
/// let mut signer = Signer::new(key.clone(), 1, 1_000);
/// let mut buf = [0u8; 64];
/// let n = encode_signed(7, &42u32, &mut signer, &mut buf).unwrap();
/// let mut dec: Decoder<u32, 64> = Decoder::new();
/// let mut verifier: Verifier<2> = Verifier::new(key, 0);
/// let got: Vec<_> = buf[..n].iter().filter_map(|b| dec.push_verified(*b, &mut verifier)).collect();
/// assert_eq!(got, vec![Ok((7, 42u32))]);
/// // The same bytes again are a replay.
/// let again: Vec<_> = buf[..n].iter().filter_map(|b| dec.push_verified(*b, &mut verifier)).collect();
/// assert!(again[0].is_err());
/// ```
pub fn encode_signed<T: Serialize + ?Sized>(
    seq: u16,
    msg: &T,
    signer: &mut Signer,
    out: &mut [u8],
) -> Result<usize, FrameError> {
    let mut w = CobsWriter::new(out);
    w.tag = Some(signer.begin());
    encode_with(w, SIGNED_VERSION, seq, msg)
}

/// Frames `payload`, bytes already serialised (or any bytes: fuzzers and tests build
/// frames around arbitrary content this way), with sequence number `seq`: version 1, or
/// version 2 signed by `signer`; returns the frame's length in `out`.
///
/// ```
/// use apache_protocol::frame::{encode, encode_payload};
///
/// let (mut a, mut b) = ([0u8; 32], [0u8; 32]);
/// let n = encode(7, &42u32, &mut a).unwrap();
/// let m = encode_payload(7, &postcard::to_slice(&42u32, &mut [0u8; 8]).unwrap(), None, &mut b);
/// assert_eq!(a[..n], b[..m.unwrap()]);
/// ```
pub fn encode_payload(
    seq: u16,
    payload: &[u8],
    signer: Option<&mut Signer>,
    out: &mut [u8],
) -> Result<usize, FrameError> {
    let mut w = CobsWriter::new(out);
    let version = match signer {
        Some(s) => {
            w.tag = Some(s.begin());
            SIGNED_VERSION
        }
        None => PROTOCOL_VERSION,
    };
    let [lo, hi] = seq.to_le_bytes();
    for b in [version, lo, hi].into_iter().chain(payload.iter().copied()) {
        w.push_raw(b);
    }
    w.finish()
}

fn encode_with<T: Serialize + ?Sized>(
    mut w: CobsWriter<'_>,
    version: u8,
    seq: u16,
    msg: &T,
) -> Result<usize, FrameError> {
    let [lo, hi] = seq.to_le_bytes();
    for b in [version, lo, hi] {
        w.push_raw(b);
    }
    match postcard::serialize_with_flavor(msg, w) {
        Ok(w) => w.finish(),
        Err(postcard::Error::SerializeBufferFull) => Err(FrameError::BufferTooSmall),
        Err(_) => Err(FrameError::BadPayload),
    }
}

/// One validated frame: version checked, CRC checked, payload not yet deserialised, the
/// signature (if any) not yet verified.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RawFrame<'a> {
    /// Sequence number from the header.
    pub seq: u16,
    /// Postcard payload (header, signature and CRC stripped).
    pub payload: &'a [u8],
    /// The signature of a signed frame (version [`SIGNED_VERSION`]); `None` for version 1.
    pub signature: Option<Signature>,
}

impl<'a> RawFrame<'a> {
    /// Validates one decoded (un-stuffed) frame: length, CRC, then version.
    pub fn parse(raw: &'a [u8]) -> Result<Self, FrameError> {
        let Some((body, crc)) = raw.split_last_chunk::<CRC_LEN>() else {
            return Err(FrameError::TooShort);
        };
        let Some((&[version, seq_lo, seq_hi], rest)) = body.split_first_chunk::<HEADER_LEN>()
        else {
            return Err(FrameError::TooShort);
        };
        if FRAME_CRC.checksum(body) != u32::from_le_bytes(*crc) {
            return Err(FrameError::BadCrc);
        }
        let seq = u16::from_le_bytes([seq_lo, seq_hi]);
        match version {
            PROTOCOL_VERSION => Ok(RawFrame {
                seq,
                payload: rest,
                signature: None,
            }),
            SIGNED_VERSION => {
                let Some((payload, sig)) = rest.split_last_chunk::<SIGNATURE_LEN>() else {
                    return Err(FrameError::TooShort);
                };
                Ok(RawFrame {
                    seq,
                    payload,
                    signature: Signature::from_bytes(sig),
                })
            }
            v => Err(FrameError::UnsupportedVersion(v)),
        }
    }

    /// The version byte this frame was sent with.
    pub fn version(&self) -> u8 {
        if self.signature.is_some() {
            SIGNED_VERSION
        } else {
            PROTOCOL_VERSION
        }
    }

    /// Checks the signature (or its absence) with `verifier`: the tag over
    /// `version ++ seq ++ payload`, then the counter. An accepted frame moves the verifier's
    /// counter of its link.
    pub fn verify<const LINKS: usize>(
        &self,
        verifier: &mut Verifier<LINKS>,
    ) -> Result<(), SignError> {
        let [lo, hi] = self.seq.to_le_bytes();
        let header = [self.version(), lo, hi];
        verifier.verify_parts(&[&header, self.payload], self.signature.as_ref())
    }
}

/// Deserialises the payload of a validated frame; trailing bytes are an error. The signature
/// is not looked at (see [`decode_verified`]).
pub fn decode<T: DeserializeOwned>(raw: RawFrame<'_>) -> Result<(u16, T), FrameError> {
    match postcard::take_from_bytes::<T>(raw.payload) {
        Ok((msg, [])) => Ok((raw.seq, msg)),
        _ => Err(FrameError::BadPayload),
    }
}

/// Verifies a validated frame's signature with `verifier`, then deserialises its payload; a
/// refused signature is [`FrameError::Unauthenticated`] and the payload is not looked at.
pub fn decode_verified<T: DeserializeOwned, const LINKS: usize>(
    raw: RawFrame<'_>,
    verifier: &mut Verifier<LINKS>,
) -> Result<(u16, T), FrameError> {
    raw.verify(verifier).map_err(FrameError::Unauthenticated)?;
    decode(raw)
}

/// The readable header of a frame that failed its CRC ([`FrameDecoder::damaged`]): nothing
/// in it is trustworthy, but it lets a receiver answer "resend" to the right sender.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DamagedFrame<'a> {
    /// The version byte (1 or 2; other values give no `DamagedFrame`).
    pub version: u8,
    /// The sequence number as received.
    pub seq: u16,
    /// The bytes where the payload would be, as received.
    pub payload: &'a [u8],
}

impl<'a> DamagedFrame<'a> {
    fn parse(raw: &'a [u8]) -> Option<Self> {
        let (body, _crc) = raw.split_last_chunk::<CRC_LEN>()?;
        let (&[version, lo, hi], rest) = body.split_first_chunk::<HEADER_LEN>()?;
        let payload = match version {
            PROTOCOL_VERSION => rest,
            SIGNED_VERSION => rest.split_last_chunk::<SIGNATURE_LEN>()?.0,
            _ => return None,
        };
        Some(Self {
            version,
            seq: u16::from_le_bytes([lo, hi]),
            payload,
        })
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
    /// Decoded length of the last frame if it failed its CRC (0 otherwise): its bytes stay
    /// in `buf` until the next byte arrives.
    damaged: usize,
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
            damaged: 0,
        }
    }

    /// Forgets any partial frame (e.g. after reopening the port).
    pub fn reset(&mut self) {
        self.len = 0;
        self.discarding = false;
        self.damaged = 0;
    }

    /// The header of the frame just reported as [`FrameError::BadCrc`], if its version byte
    /// and length are plausible; `None` once another byte was fed.
    pub fn damaged(&self) -> Option<DamagedFrame<'_>> {
        if self.damaged == 0 {
            return None;
        }
        DamagedFrame::parse(self.buf.get(..self.damaged)?)
    }

    /// Un-stuffs and validates the `len` bytes accumulated, remembering a bad-CRC frame.
    fn complete(&mut self, len: usize) -> Result<RawFrame<'_>, FrameError> {
        // `len <= N` always; an impossible longer length would decode as an empty frame.
        let frame = self.buf.get_mut(..len).unwrap_or_default();
        let decoded = cobs_decode_in_place(frame)?;
        let decoded_len = decoded.len();
        let parsed = RawFrame::parse(decoded);
        if parsed == Err(FrameError::BadCrc) {
            self.damaged = decoded_len;
        }
        parsed
    }

    /// Feeds one byte; returns a frame or an error when a frame ends (or overflows).
    ///
    /// An overflow is reported once, at the byte that did not fit; the rest of that frame is
    /// then dropped silently up to its delimiter. Empty frames are ignored.
    pub fn push(&mut self, byte: u8) -> Option<Result<RawFrame<'_>, FrameError>> {
        self.damaged = 0;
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
        Some(self.complete(len))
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
                return match self.complete(len) {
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

    /// Feeds one byte; returns a decoded message or an error when a frame ends. Signatures
    /// are not checked (see [`Decoder::push_verified`]).
    pub fn push(&mut self, byte: u8) -> Option<Result<(u16, T), FrameError>> {
        self.inner.push(byte).map(|r| r.and_then(decode::<T>))
    }

    /// Feeds one byte; returns a message whose signature `verifier` accepted, or an error
    /// ([`FrameError::Unauthenticated`] for an unsigned, forged or replayed frame).
    pub fn push_verified<const LINKS: usize>(
        &mut self,
        byte: u8,
        verifier: &mut Verifier<LINKS>,
    ) -> Option<Result<(u16, T), FrameError>> {
        self.inner
            .push(byte)
            .map(|r| r.and_then(|raw| decode_verified::<T, LINKS>(raw, verifier)))
    }

    /// The frame decoder underneath (for [`FrameDecoder::damaged`]).
    pub fn frames(&self) -> &FrameDecoder<N> {
        &self.inner
    }
}

#[cfg(test)]
mod tests;
