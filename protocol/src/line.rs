//! Shared machinery of the NMEA-like ASCII device protocols ([`crate::lrf`], [`crate::rmld`]).
//!
//! A sentence is `$` + body + `*` + two uppercase hex digits + `\r\n`, where the checksum is
//! the XOR of every byte strictly between `$` and `*`, and the body is comma-separated
//! fields, the first naming the sentence (`LRF`, `RMLD`).
//!
//! # Panics
//!
//! Nothing here panics on any input: [`LineBuffer::push`], [`split_sentence`] and the field
//! parsers return [`LineError`]s.

use core::fmt::{self, Write};

/// Everything that can go wrong with one line of a device protocol.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum LineError {
    /// The line exceeded the buffer or the protocol's maximum length; dropped up to the next `$`.
    TooLong,
    /// A new `$` arrived before the previous line's end; the partial line was dropped.
    Incomplete,
    /// The line does not have the `$...*hh` shape (missing `$`, `*` or hex digits, non-ASCII).
    BadFraming,
    /// The checksum digits do not match the XOR of the body.
    BadChecksum,
    /// The sentence name or command word is not one this protocol defines.
    UnknownSentence,
    /// A field is malformed or out of range, or there are too many or too few fields.
    BadField,
    /// The caller's output buffer cannot hold the formatted sentence.
    BufferTooSmall,
}

impl fmt::Display for LineError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            LineError::TooLong => "line too long",
            LineError::Incomplete => "line interrupted by a new '$'",
            LineError::BadFraming => "not a '$...*hh' sentence",
            LineError::BadChecksum => "checksum mismatch",
            LineError::UnknownSentence => "unknown sentence",
            LineError::BadField => "malformed or out-of-range field",
            LineError::BufferTooSmall => "output buffer too small for the sentence",
        })
    }
}

impl core::error::Error for LineError {}

/// XOR of all bytes, the protocols' checksum over the body.
pub fn checksum(body: &[u8]) -> u8 {
    body.iter().fold(0, |acc, b| acc ^ b)
}

fn hex_val(b: u8) -> Option<u8> {
    char::from(b)
        .to_digit(16)
        .and_then(|d| u8::try_from(d).ok())
}

/// Checks the framing and checksum of one line and returns its body (between `$` and `*`).
///
/// A trailing `\r\n` (or `\n`) is accepted and ignored; lower-case checksum digits are
/// accepted too (devices differ), although this crate always emits upper case.
pub fn split_sentence(line: &[u8]) -> Result<&[u8], LineError> {
    let line = line.strip_suffix(b"\n").unwrap_or(line);
    let line = line.strip_suffix(b"\r").unwrap_or(line);
    if !line.is_ascii() {
        return Err(LineError::BadFraming);
    }
    let rest = line.strip_prefix(b"$").ok_or(LineError::BadFraming)?;
    let [body @ .., b'*', h, l] = rest else {
        return Err(LineError::BadFraming);
    };
    let (Some(h), Some(l)) = (hex_val(*h), hex_val(*l)) else {
        return Err(LineError::BadFraming);
    };
    if body.contains(&b'$') || body.contains(&b'*') {
        return Err(LineError::BadFraming);
    }
    if checksum(body) != (h << 4 | l) {
        return Err(LineError::BadChecksum);
    }
    Ok(body)
}

/// Writes `$`, the body produced by `body`, `*hh` and `\r\n` into a fresh `String<N>`.
pub(crate) fn write_sentence<const N: usize>(
    body: impl FnOnce(&mut heapless::String<N>) -> fmt::Result,
) -> Result<heapless::String<N>, LineError> {
    let mut s = heapless::String::<N>::new();
    s.push('$').map_err(|_| LineError::BufferTooSmall)?;
    body(&mut s).map_err(|_| LineError::BufferTooSmall)?;
    let sum = checksum(s.as_bytes().strip_prefix(b"$").unwrap_or_default());
    write!(s, "*{sum:02X}\r\n").map_err(|_| LineError::BufferTooSmall)?;
    Ok(s)
}

/// Iterator-like cursor over the comma-separated fields of a body.
pub(crate) struct Fields<'a> {
    rest: Option<&'a [u8]>,
}

impl<'a> Fields<'a> {
    pub(crate) fn new(body: &'a [u8]) -> Self {
        Fields { rest: Some(body) }
    }

    /// The next field, or `BadField` if there is none.
    pub(crate) fn next(&mut self) -> Result<&'a [u8], LineError> {
        let mut parts = self
            .rest
            .ok_or(LineError::BadField)?
            .splitn(2, |&b| b == b',');
        let field = parts.next().unwrap_or_default();
        self.rest = parts.next();
        Ok(field)
    }

    /// `BadField` unless every field has been consumed.
    pub(crate) fn end(&self) -> Result<(), LineError> {
        match self.rest {
            None => Ok(()),
            Some(_) => Err(LineError::BadField),
        }
    }
}

/// Parses a plain decimal `u32` (digits only: no sign, no spaces, no empty field).
pub(crate) fn parse_u32(f: &[u8]) -> Result<u32, LineError> {
    if f.is_empty() || f.len() > 10 {
        return Err(LineError::BadField);
    }
    f.iter().try_fold(0u32, |acc, &b| {
        let d = b.wrapping_sub(b'0');
        if d > 9 {
            return Err(LineError::BadField);
        }
        acc.checked_mul(10)
            .and_then(|v| v.checked_add(u32::from(d)))
            .ok_or(LineError::BadField)
    })
}

/// Parses a decimal no larger than `max`.
pub(crate) fn parse_bounded(f: &[u8], max: u32) -> Result<u32, LineError> {
    parse_u32(f).and_then(|v| {
        if v <= max {
            Ok(v)
        } else {
            Err(LineError::BadField)
        }
    })
}

/// Parses a status byte: one or two hex digits.
pub(crate) fn parse_hex_u8(f: &[u8]) -> Result<u8, LineError> {
    match f {
        [l] => hex_val(*l).ok_or(LineError::BadField),
        [h, l] => match (hex_val(*h), hex_val(*l)) {
            (Some(h), Some(l)) => Ok(h << 4 | l),
            _ => Err(LineError::BadField),
        },
        _ => Err(LineError::BadField),
    }
}

/// What follows a device sentence's name: a command word, or a reading's fields.
pub(crate) enum Head<'a, C> {
    /// A host -> device command (already checked to be the last field).
    Command(C),
    /// A reading: its leading sequence number and the fields after it.
    Reading(u32, Fields<'a>),
}

/// Parses the start the LRF and RMLD sentences share: framing and checksum, the sentence
/// `name`, then either a command word (`command` maps it; nothing may follow it) or, when the
/// field starts with a digit, a reading's sequence number. Anything else is an unknown
/// sentence.
pub(crate) fn parse_head<'a, C>(
    line: &'a [u8],
    name: &[u8],
    command: impl FnOnce(&[u8]) -> Option<C>,
) -> Result<Head<'a, C>, LineError> {
    let mut f = Fields::new(split_sentence(line)?);
    if f.next()? != name {
        return Err(LineError::UnknownSentence);
    }
    let first = f.next()?;
    if let Some(cmd) = command(first) {
        f.end()?;
        return Ok(Head::Command(cmd));
    }
    if !first.first().is_some_and(u8::is_ascii_digit) {
        return Err(LineError::UnknownSentence);
    }
    Ok(Head::Reading(parse_u32(first)?, f))
}

/// Parses the end every reading shares: a level field no larger than `max`, the hex status
/// byte, and nothing after them. Returns `(level, status)`.
pub(crate) fn parse_tail(mut f: Fields<'_>, max: u32) -> Result<(u32, u8), LineError> {
    let level = parse_bounded(f.next()?, max)?;
    let status = parse_hex_u8(f.next()?)?;
    f.end()?;
    Ok((level, status))
}

/// Formats a reading `name,<seq>,<middle>,<level>,<status hex>` as a complete sentence; the
/// sensor-specific middle field is written by `middle`.
pub(crate) fn write_reading<const N: usize>(
    name: &str,
    seq: u32,
    level: u32,
    status: u8,
    middle: impl FnOnce(&mut heapless::String<N>) -> fmt::Result,
) -> Result<heapless::String<N>, LineError> {
    write_sentence(|s| {
        write!(s, "{name},{seq},")?;
        middle(s)?;
        write!(s, ",{level},{status:02X}")
    })
}

/// Accumulates bytes from a serial stream and yields complete lines.
///
/// A line starts at `$` and ends at `\n`; the yielded slice is `$...*hh` without the line
/// ending. Bytes outside a line are ignored; a `$` inside a line starts over (reported as
/// [`LineError::Incomplete`]); a line longer than `N` bytes is reported once as
/// [`LineError::TooLong`] and dropped up to the next `$`.
#[derive(Debug, Clone)]
pub struct LineBuffer<const N: usize> {
    buf: [u8; N],
    len: usize,
    state: State,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum State {
    /// Waiting for a `$`.
    Idle,
    /// Inside a line.
    InLine,
}

impl<const N: usize> Default for LineBuffer<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> LineBuffer<N> {
    /// An empty buffer.
    pub const fn new() -> Self {
        LineBuffer {
            buf: [0; N],
            len: 0,
            state: State::Idle,
        }
    }

    /// Forgets any partial line.
    pub fn reset(&mut self) {
        self.len = 0;
        self.state = State::Idle;
    }

    /// Feeds one byte; returns a complete line or an error when one ends or is dropped.
    pub fn push(&mut self, byte: u8) -> Option<Result<&[u8], LineError>> {
        match (byte, self.state) {
            (b'$', state) => {
                let interrupted = state == State::InLine;
                let Some(first) = self.buf.first_mut() else {
                    // A zero-capacity buffer cannot hold any line.
                    self.state = State::Idle;
                    return Some(Err(LineError::TooLong));
                };
                *first = b'$';
                self.len = 1;
                self.state = State::InLine;
                interrupted.then_some(Err(LineError::Incomplete))
            }
            (_, State::Idle) => None,
            (b'\n', State::InLine) => {
                self.state = State::Idle;
                let line = self.buf.get(..self.len).unwrap_or_default();
                let line = line.strip_suffix(b"\r").unwrap_or(line);
                self.len = 0;
                Some(Ok(line))
            }
            (b, State::InLine) => {
                if let Some(slot) = self.buf.get_mut(self.len) {
                    *slot = b;
                    // `len < N` here, so this cannot saturate.
                    self.len = self.len.saturating_add(1);
                    None
                } else {
                    self.len = 0;
                    self.state = State::Idle;
                    Some(Err(LineError::TooLong))
                }
            }
        }
    }
}

/// Writes tenths as a decimal with exactly one fractional digit (`-12.5`, `0.0`).
pub(crate) fn write_tenths(w: &mut impl Write, tenths: i32) -> fmt::Result {
    let sign = if tenths < 0 { "-" } else { "" };
    let abs = tenths.unsigned_abs();
    write!(w, "{sign}{}.{}", abs / 10, abs % 10)
}

/// Parses `[-]digits[.digit]` into tenths; at most one fractional digit, range of `i32`.
pub(crate) fn parse_tenths(f: &[u8]) -> Result<i32, LineError> {
    let (neg, f) = match f.strip_prefix(b"-") {
        Some(rest) => (true, rest),
        None => (false, f),
    };
    let mut parts = f.splitn(2, |&b| b == b'.');
    let int = parse_u32(parts.next().unwrap_or_default())?;
    let frac = match parts.next() {
        Some(&[d]) => char::from(d).to_digit(10).ok_or(LineError::BadField)?,
        Some(_) => return Err(LineError::BadField),
        None => 0,
    };
    let tenths = int
        .checked_mul(10)
        .and_then(|v| v.checked_add(frac))
        .ok_or(LineError::BadField)?;
    let tenths = i64::from(tenths);
    // |tenths| < 2^32, so the negation cannot overflow an i64; `i32` decides the range.
    let tenths = if neg { tenths.wrapping_neg() } else { tenths };
    i32::try_from(tenths).map_err(|_| LineError::BadField)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_checks_shape_and_sum() {
        assert_eq!(split_sentence(b"$LRF,S*27\r\n"), Ok(&b"LRF,S"[..]));
        assert_eq!(split_sentence(b"$LRF,X*2c"), Ok(&b"LRF,X"[..]));
        assert_eq!(split_sentence(b"$LRF,S*28"), Err(LineError::BadChecksum));
        assert_eq!(split_sentence(b"LRF,S*1B"), Err(LineError::BadFraming));
        assert_eq!(split_sentence(b"$LRF,S*1"), Err(LineError::BadFraming));
        assert_eq!(split_sentence(b"$*00"), Ok(&b""[..]));
        assert_eq!(split_sentence(b""), Err(LineError::BadFraming));
    }

    #[test]
    fn numbers() {
        assert_eq!(parse_u32(b"4294967295"), Ok(u32::MAX));
        assert_eq!(parse_u32(b"4294967296"), Err(LineError::BadField));
        assert_eq!(parse_u32(b"+1"), Err(LineError::BadField));
        assert_eq!(parse_tenths(b"-12.5"), Ok(-125));
        assert_eq!(parse_tenths(b"7"), Ok(70));
        assert_eq!(parse_tenths(b"1.25"), Err(LineError::BadField));
        assert_eq!(parse_tenths(b"."), Err(LineError::BadField));
        assert_eq!(parse_tenths(b"214748364.7"), Ok(i32::MAX));
        assert_eq!(parse_tenths(b"214748364.8"), Err(LineError::BadField));
        assert_eq!(parse_tenths(b"-214748364.8"), Ok(i32::MIN));
        let mut s = heapless::String::<16>::new();
        write_tenths(&mut s, i32::MIN).unwrap();
        assert_eq!(s.as_str(), "-214748364.8");
    }

    #[test]
    fn line_buffer_resyncs() {
        let mut lb = LineBuffer::<8>::new();
        let mut out: heapless::Vec<Result<heapless::Vec<u8, 8>, LineError>, 8> =
            heapless::Vec::new();
        for &b in b"xx$ab\r\n$abc$de\n$123456789\n$z\n" {
            if let Some(r) = lb.push(b) {
                let _ = out.push(r.map(|l| heapless::Vec::from_slice(l).unwrap()));
            }
        }
        let want: [Result<&[u8], LineError>; 5] = [
            Ok(b"$ab"),
            Err(LineError::Incomplete),
            Ok(b"$de"),
            Err(LineError::TooLong),
            Ok(b"$z"),
        ];
        assert_eq!(out.len(), want.len());
        for (got, want) in out.iter().zip(want) {
            assert_eq!(
                got.as_ref().map(|v| v.as_slice()),
                want.as_ref().map(|v| *v)
            );
        }
    }
}
