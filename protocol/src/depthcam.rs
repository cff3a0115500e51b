//! The depth camera's binary link: a grab request from the host and the depth frame the
//! camera answers it with.
//!
//! A frame is far larger than any other message (tens of kilobytes), so it is not COBS-framed
//! postcard but a fixed little-endian header, the raw depth image and a CRC-32:
//!
//! - Request, [`REQUEST_LEN`] bytes: `b"DCRQ"`, request id `u32`, CRC-32 of the first 8 bytes.
//! - Frame: `b"DCFR"`, request id `u32`, frame counter `u32`, exposure time `u64` (µs of the
//!   camera's clock), width `u16`, height `u16`, `fx fy cx cy` as `f32` (pixels; pinhole,
//!   depth optical frame: x right, y down, z forward), status bits `u8` ([`DepthStatus`]) and
//!   three reserved bytes (sent as 0, ignored) — [`HEADER_LEN`] bytes — then `width · height`
//!   depths `u16` in millimetres along the optical axis (0 = no return), row by row, then the
//!   CRC-32 of everything before it. Every integer is little-endian.
//!
//! A camera with a fault still answers every grab request, with its fault bits set (the
//! depths of such a frame are not measurements), so the host learns of the fault at once
//! instead of waiting out a timeout; a camera that cannot answer at all is silent.
//!
//! The CRC is [`crate::frame::FRAME_CRC`]. A reader resynchronises at the next magic.
//! Nothing here panics on any input; sizes are bounded by [`MAX_WIDTH`] × [`MAX_HEIGHT`].

use crate::frame::FRAME_CRC;

/// Magic of a grab request.
pub const REQUEST_MAGIC: [u8; 4] = *b"DCRQ";
/// Magic of a depth frame.
pub const FRAME_MAGIC: [u8; 4] = *b"DCFR";
/// Length of a grab request, bytes.
pub const REQUEST_LEN: usize = 12;
/// Length of a frame header, bytes.
pub const HEADER_LEN: usize = 44;
/// Length of the CRC after a frame's depths, bytes.
pub const CRC_LEN: usize = 4;
/// Widest image a frame may carry, pixels.
pub const MAX_WIDTH: u16 = 1280;
/// Tallest image a frame may carry, pixels.
pub const MAX_HEIGHT: u16 = 800;
/// Longest frame on the wire, bytes (derived from the largest image).
pub const MAX_FRAME_LEN: usize =
    HEADER_LEN + 2 * (MAX_WIDTH as usize) * (MAX_HEIGHT as usize) + CRC_LEN;

/// Why bytes are not a valid request or frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum DepthWireError {
    /// Fewer bytes than the message needs.
    Short,
    /// The magic is not the expected one.
    BadMagic,
    /// The CRC does not match.
    BadCrc,
    /// Width or height is zero or above the maximum.
    BadSize,
    /// An intrinsic is not finite or a focal length not positive.
    BadIntrinsics,
    /// The output buffer is too small or the depth slice does not match the size.
    Buffer,
}

impl core::fmt::Display for DepthWireError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            DepthWireError::Short => "depth message too short",
            DepthWireError::BadMagic => "bad depth message magic",
            DepthWireError::BadCrc => "depth message CRC mismatch",
            DepthWireError::BadSize => "depth frame size out of bounds",
            DepthWireError::BadIntrinsics => "depth frame intrinsics invalid",
            DepthWireError::Buffer => "depth message buffer of the wrong size",
        })
    }
}

impl core::error::Error for DepthWireError {}

fn u32_at(b: &[u8], at: usize) -> Option<u32> {
    let s = b.get(at..at.checked_add(4)?)?;
    Some(u32::from_le_bytes(s.try_into().ok()?))
}

fn u16_at(b: &[u8], at: usize) -> Option<u16> {
    let s = b.get(at..at.checked_add(2)?)?;
    Some(u16::from_le_bytes(s.try_into().ok()?))
}

fn u64_at(b: &[u8], at: usize) -> Option<u64> {
    let s = b.get(at..at.checked_add(8)?)?;
    Some(u64::from_le_bytes(s.try_into().ok()?))
}

fn f32_at(b: &[u8], at: usize) -> Option<f32> {
    u32_at(b, at).map(f32::from_bits)
}

fn put(out: &mut [u8], at: usize, bytes: &[u8]) -> Result<(), DepthWireError> {
    let end = at.checked_add(bytes.len()).ok_or(DepthWireError::Buffer)?;
    out.get_mut(at..end)
        .ok_or(DepthWireError::Buffer)?
        .copy_from_slice(bytes);
    Ok(())
}

/// A grab request: "expose the next frame and send it, tagged with `id`".
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GrabRequest {
    /// Chosen by the host; echoed in the frame.
    pub id: u32,
}

impl GrabRequest {
    /// The request's bytes.
    pub fn emit(&self) -> [u8; REQUEST_LEN] {
        let mut out = [0u8; REQUEST_LEN];
        let (head, crc) = out.split_at_mut(8);
        let (magic, id) = head.split_at_mut(4);
        magic.copy_from_slice(&REQUEST_MAGIC);
        id.copy_from_slice(&self.id.to_le_bytes());
        crc.copy_from_slice(&FRAME_CRC.checksum(head).to_le_bytes());
        out
    }

    /// Parses a request from the start of `b`.
    pub fn parse(b: &[u8]) -> Result<Self, DepthWireError> {
        let head = b.get(..8).ok_or(DepthWireError::Short)?;
        if head.get(..4) != Some(&REQUEST_MAGIC[..]) {
            return Err(DepthWireError::BadMagic);
        }
        let crc = u32_at(b, 8).ok_or(DepthWireError::Short)?;
        if crc != FRAME_CRC.checksum(head) {
            return Err(DepthWireError::BadCrc);
        }
        Ok(GrabRequest {
            id: u32_at(b, 4).ok_or(DepthWireError::Short)?,
        })
    }
}

/// Pinhole intrinsics of the depth image, pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    /// Focal length along x.
    pub fx: f32,
    /// Focal length along y.
    pub fy: f32,
    /// Principal point x.
    pub cx: f32,
    /// Principal point y.
    pub cy: f32,
}

/// Status bits of a frame, the way the LRF and RMLD readings carry theirs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct DepthStatus(pub u8);

impl DepthStatus {
    /// Sensor fault (imager or stereo processor): the frame's depths are not measurements.
    pub const FAULT: u8 = 0x01;
    /// The IR projector is off or failed: the depths are unreliable.
    pub const EMITTER_OFF: u8 = 0x02;
    /// The sensor is over its temperature limit: the depths are unreliable.
    pub const OVER_TEMPERATURE: u8 = 0x04;

    /// Whether every bit of `mask` is set.
    pub const fn has(self, mask: u8) -> bool {
        self.0 & mask == mask
    }

    /// Whether the frame's depths may be used: no fault bit is set (unknown bits count as
    /// faults, so a newer camera's fault is never taken for a good frame).
    pub const fn usable(self) -> bool {
        self.0 == 0
    }
}

/// The header of a depth frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameHeader {
    /// The request this frame answers.
    pub request_id: u32,
    /// The camera's frame counter.
    pub seq: u32,
    /// Mid-exposure time on the camera's clock, µs.
    pub time_us: u64,
    /// Image width, pixels.
    pub width: u16,
    /// Image height, pixels.
    pub height: u16,
    /// The intrinsics.
    pub intrinsics: Intrinsics,
    /// The camera's status when it took the frame.
    pub status: DepthStatus,
}

impl FrameHeader {
    /// Number of pixels.
    pub fn pixels(&self) -> usize {
        usize::from(self.width).saturating_mul(usize::from(self.height))
    }

    /// Length of the whole frame on the wire, bytes.
    pub fn frame_len(&self) -> usize {
        HEADER_LEN
            .saturating_add(self.pixels().saturating_mul(2))
            .saturating_add(CRC_LEN)
    }

    fn check(&self) -> Result<(), DepthWireError> {
        if self.width == 0 || self.height == 0 || self.width > MAX_WIDTH || self.height > MAX_HEIGHT
        {
            return Err(DepthWireError::BadSize);
        }
        let i = self.intrinsics;
        let finite = [i.fx, i.fy, i.cx, i.cy].iter().all(|v| v.is_finite());
        if !finite || i.fx <= 0.0 || i.fy <= 0.0 {
            return Err(DepthWireError::BadIntrinsics);
        }
        Ok(())
    }

    /// Writes the header into `out[..HEADER_LEN]`.
    pub fn emit(&self, out: &mut [u8]) -> Result<(), DepthWireError> {
        self.check()?;
        let i = self.intrinsics;
        put(out, 0, &FRAME_MAGIC)?;
        put(out, 4, &self.request_id.to_le_bytes())?;
        put(out, 8, &self.seq.to_le_bytes())?;
        put(out, 12, &self.time_us.to_le_bytes())?;
        put(out, 20, &self.width.to_le_bytes())?;
        put(out, 22, &self.height.to_le_bytes())?;
        put(out, 24, &i.fx.to_le_bytes())?;
        put(out, 28, &i.fy.to_le_bytes())?;
        put(out, 32, &i.cx.to_le_bytes())?;
        put(out, 36, &i.cy.to_le_bytes())?;
        put(out, 40, &[self.status.0, 0, 0, 0])
    }

    /// Parses a header from the start of `b` (magic, size and intrinsics checked; the CRC is
    /// checked by [`parse_frame`] once the whole frame is there).
    pub fn parse(b: &[u8]) -> Result<Self, DepthWireError> {
        if b.len() < HEADER_LEN {
            return Err(DepthWireError::Short);
        }
        if b.get(..4) != Some(&FRAME_MAGIC[..]) {
            return Err(DepthWireError::BadMagic);
        }
        let short = DepthWireError::Short;
        let h = FrameHeader {
            request_id: u32_at(b, 4).ok_or(short)?,
            seq: u32_at(b, 8).ok_or(short)?,
            time_us: u64_at(b, 12).ok_or(short)?,
            width: u16_at(b, 20).ok_or(short)?,
            height: u16_at(b, 22).ok_or(short)?,
            intrinsics: Intrinsics {
                fx: f32_at(b, 24).ok_or(short)?,
                fy: f32_at(b, 28).ok_or(short)?,
                cx: f32_at(b, 32).ok_or(short)?,
                cy: f32_at(b, 36).ok_or(short)?,
            },
            status: DepthStatus(*b.get(40).ok_or(short)?),
        };
        h.check()?;
        Ok(h)
    }
}

/// Writes a whole frame (header, `depth_mm`, CRC) into `out`, which must be exactly
/// [`FrameHeader::frame_len`] bytes long.
pub fn emit_frame(h: &FrameHeader, depth_mm: &[u16], out: &mut [u8]) -> Result<(), DepthWireError> {
    if depth_mm.len() != h.pixels() || out.len() != h.frame_len() {
        return Err(DepthWireError::Buffer);
    }
    h.emit(out)?;
    for (k, d) in depth_mm.iter().enumerate() {
        let at = k
            .checked_mul(2)
            .and_then(|o| o.checked_add(HEADER_LEN))
            .ok_or(DepthWireError::Buffer)?;
        put(out, at, &d.to_le_bytes())?;
    }
    let body = out
        .len()
        .checked_sub(CRC_LEN)
        .ok_or(DepthWireError::Buffer)?;
    let crc = FRAME_CRC.checksum(out.get(..body).ok_or(DepthWireError::Buffer)?);
    put(out, body, &crc.to_le_bytes())
}

/// Parses a whole frame from the start of `b`: the header and the raw depth bytes (`u16` LE
/// millimetres, read them with [`depth_at`]); bytes after the frame are ignored.
pub fn parse_frame(b: &[u8]) -> Result<(FrameHeader, &[u8]), DepthWireError> {
    let h = FrameHeader::parse(b)?;
    let len = h.frame_len();
    let body_end = len.checked_sub(CRC_LEN).ok_or(DepthWireError::Short)?;
    let body = b.get(..body_end).ok_or(DepthWireError::Short)?;
    let crc = u32_at(b, body_end).ok_or(DepthWireError::Short)?;
    if crc != FRAME_CRC.checksum(body) {
        return Err(DepthWireError::BadCrc);
    }
    let depths = body.get(HEADER_LEN..).ok_or(DepthWireError::Short)?;
    Ok((h, depths))
}

/// Depth of pixel `k` (row-major) in millimetres from a frame's raw depth bytes; `None`
/// outside the image.
pub fn depth_at(depths: &[u8], k: usize) -> Option<u16> {
    u16_at(depths, k.checked_mul(2)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_round_trips_and_rejects_damage() {
        let h = FrameHeader {
            request_id: 7,
            seq: 3,
            time_us: 1_000_000,
            width: 3,
            height: 2,
            intrinsics: Intrinsics {
                fx: 2.0,
                fy: 2.0,
                cx: 1.0,
                cy: 0.5,
            },
            status: DepthStatus(DepthStatus::FAULT),
        };
        let d = [1u16, 2, 3, 0, 5, 65535];
        let mut out = [0u8; HEADER_LEN + 12 + CRC_LEN];
        emit_frame(&h, &d, &mut out).unwrap();
        let (p, raw) = parse_frame(&out).unwrap();
        assert_eq!(p, h);
        assert!(!p.status.usable() && p.status.has(DepthStatus::FAULT));
        assert!(DepthStatus::default().usable() && !DepthStatus(0x80).usable());
        assert_eq!(depth_at(raw, 5), Some(65535));
        assert_eq!(depth_at(raw, 6), None);
        out[HEADER_LEN] ^= 1;
        assert_eq!(parse_frame(&out), Err(DepthWireError::BadCrc));
        assert_eq!(parse_frame(&out[..20]), Err(DepthWireError::Short));
        let r = GrabRequest { id: 9 }.emit();
        assert_eq!(GrabRequest::parse(&r), Ok(GrabRequest { id: 9 }));
        let mut bad = r;
        bad[5] ^= 1;
        assert_eq!(GrabRequest::parse(&bad), Err(DepthWireError::BadCrc));
    }
}
