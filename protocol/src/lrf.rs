//! Line protocol of the single-beam laser range finder (LRF), native rate 100 Hz by default.
//!
//! ```text
//! host -> device   $LRF,C*hh    start continuous measurement at the native rate
//!                  $LRF,S*hh    stop
//!                  $LRF,D*hh    one single measurement
//! device -> host   $LRF,<seq u32>,<range_mm u32 | empty>,<signal 0..999>,<status hex u8>*hh
//!                  e.g. $LRF,42,4012,812,00*62
//! ```
//!
//! The range is empty when there is no return. Status bits: see [`LrfStatus`]. Framing and
//! checksum are those of [`crate::line`]; use a [`LineBuffer`] of [`MAX_LINE`] bytes to cut
//! a serial stream into lines.
//!
//! # Panics
//!
//! No function here panics on any input.
//!
//! ```
//! use apache_protocol::lrf::{LrfReading, LrfStatus, MAX_LINE};
//!
//! let r = LrfReading::parse(b"$LRF,42,4012,812,00*62\r\n").unwrap();
//! assert_eq!(r.range_mm, Some(4012));
//! assert_eq!(r.format::<MAX_LINE>().unwrap().as_str(), "$LRF,42,4012,812,00*62\r\n");
//! ```

use core::fmt::Write;

use crate::line::{parse_head, parse_tail, parse_u32, write_reading, write_sentence, Head};
pub use crate::line::{LineBuffer, LineError};

/// Longest LRF sentence including `\r\n` (a reading with every field at its maximum).
pub const MAX_LINE: usize = "$LRF,4294967295,4294967295,999,FF*hh\r\n".len();

/// Highest signal strength value.
pub const MAX_SIGNAL: u16 = 999;

/// Sentence name of every LRF line.
const NAME: &str = "LRF";

/// A command from the host to the LRF.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum LrfCommand {
    /// `C`: measure continuously at the native rate.
    Continuous,
    /// `S`: stop measuring.
    Stop,
    /// `D`: take one measurement.
    Single,
}

impl LrfCommand {
    /// The command's letter on the wire.
    pub const fn letter(self) -> char {
        match self {
            LrfCommand::Continuous => 'C',
            LrfCommand::Stop => 'S',
            LrfCommand::Single => 'D',
        }
    }

    /// Formats the complete sentence, `\r\n` included.
    pub fn format<const N: usize>(&self) -> Result<heapless::String<N>, LineError> {
        write_sentence(|s| write!(s, "{NAME},{}", self.letter()))
    }

    /// Parses one command line (with or without `\r\n`).
    pub fn parse(line: &[u8]) -> Result<Self, LineError> {
        match LrfSentence::parse(line)? {
            LrfSentence::Command(c) => Ok(c),
            LrfSentence::Reading(_) => Err(LineError::UnknownSentence),
        }
    }
}

/// Status bits of a reading.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct LrfStatus(pub u8);

impl LrfStatus {
    /// No return / target out of range (the range field is then empty).
    pub const NO_RETURN: u8 = 0x01;
    /// Signal too weak for a reliable range.
    pub const WEAK: u8 = 0x02;
    /// Device fault.
    pub const FAULT: u8 = 0x04;

    /// Whether every bit of `mask` is set.
    pub const fn has(self, mask: u8) -> bool {
        self.0 & mask == mask
    }
}

/// One measurement from the LRF.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct LrfReading {
    /// The device's measurement counter (wraps).
    pub seq: u32,
    /// Range to the target in millimetres; `None` when there was no return.
    pub range_mm: Option<u32>,
    /// Signal strength, 0..=999.
    pub signal: u16,
    /// Status bits.
    pub status: LrfStatus,
}

impl LrfReading {
    /// The range in metres, if there is one and no fault/weak/no-return bit is set.
    pub fn valid_range_m(&self) -> Option<f64> {
        let bad = LrfStatus::NO_RETURN | LrfStatus::WEAK | LrfStatus::FAULT;
        match self.range_mm {
            Some(mm) if self.status.0 & bad == 0 => Some(f64::from(mm) / 1000.0),
            _ => None,
        }
    }

    /// Formats the complete sentence, `\r\n` included; a signal above 999 is an error.
    pub fn format<const N: usize>(&self) -> Result<heapless::String<N>, LineError> {
        if self.signal > MAX_SIGNAL {
            return Err(LineError::BadField);
        }
        let (level, status) = (u32::from(self.signal), self.status.0);
        write_reading(NAME, self.seq, level, status, |s| match self.range_mm {
            Some(mm) => write!(s, "{mm}"),
            None => Ok(()),
        })
    }

    /// Parses one reading line (with or without `\r\n`).
    pub fn parse(line: &[u8]) -> Result<Self, LineError> {
        match LrfSentence::parse(line)? {
            LrfSentence::Reading(r) => Ok(r),
            LrfSentence::Command(_) => Err(LineError::UnknownSentence),
        }
    }
}

/// Any LRF sentence, for receivers that accept both directions (the simulator, loggers).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum LrfSentence {
    /// A host -> device command.
    Command(LrfCommand),
    /// A device -> host measurement.
    Reading(LrfReading),
}

impl LrfSentence {
    /// Parses one line: checks framing and checksum, then the fields.
    pub fn parse(line: &[u8]) -> Result<Self, LineError> {
        let command = |w: &[u8]| match w {
            b"C" => Some(LrfCommand::Continuous),
            b"S" => Some(LrfCommand::Stop),
            b"D" => Some(LrfCommand::Single),
            _ => None,
        };
        let (seq, mut f) = match parse_head(line, NAME.as_bytes(), command)? {
            Head::Command(c) => return Ok(LrfSentence::Command(c)),
            Head::Reading(seq, f) => (seq, f),
        };
        let range = f.next()?;
        let range_mm = if range.is_empty() {
            None
        } else {
            Some(parse_u32(range)?)
        };
        // In range by `parse_tail`'s bound.
        let (signal, status) = parse_tail(f, u32::from(MAX_SIGNAL))?;
        Ok(LrfSentence::Reading(LrfReading {
            seq,
            range_mm,
            signal: signal as u16,
            status: LrfStatus(status),
        }))
    }

    /// Formats the complete sentence, `\r\n` included.
    pub fn format<const N: usize>(&self) -> Result<heapless::String<N>, LineError> {
        match self {
            LrfSentence::Command(c) => c.format(),
            LrfSentence::Reading(r) => r.format(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects() {
        let e = |l: &[u8]| LrfSentence::parse(l).unwrap_err();
        assert_eq!(e(b"$LRF,X*2C"), LineError::UnknownSentence);
        assert_eq!(e(b"$LRX,C*29"), LineError::UnknownSentence);
        assert_eq!(e(b"$LRF,C,1*2A"), LineError::BadField);
        // signal 1000 is out of range (checksum correct)
        let mut s = heapless::String::<64>::new();
        let body = "LRF,1,2,1000,00";
        write!(s, "${body}*{:02X}", crate::line::checksum(body.as_bytes())).unwrap();
        assert_eq!(e(s.as_bytes()), LineError::BadField);
    }

    #[test]
    fn max_line_suffices() {
        let r = LrfReading {
            seq: u32::MAX,
            range_mm: Some(u32::MAX),
            signal: MAX_SIGNAL,
            status: LrfStatus(0xFF),
        };
        let s = r.format::<MAX_LINE>().unwrap();
        assert_eq!(s.len(), MAX_LINE);
        assert_eq!(LrfReading::parse(s.as_bytes()), Ok(r));
    }
}
