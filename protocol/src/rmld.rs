//! Line protocol of the TDLAS remote methane leak detector (RMLD), native rate 10 Hz by
//! default.
//!
//! ```text
//! host -> device   $RMLD,START*hh   stream at the native rate
//!                  $RMLD,STOP*hh    stop streaming
//!                  $RMLD,READ*hh    poll one reading (answered at the next sample instant)
//! device -> host   $RMLD,<seq u32>,<ppm_m list>,<reflection 0..100>,<status hex u8>*hh
//!                  e.g. $RMLD,7,12.5,63,00*hh
//!                       $RMLD,8,12.1;13.0;250.7;240.2;15.0,60,00*hh
//! ```
//!
//! `<ppm_m list>` is zero or more column densities in ppm·m with one decimal, separated by
//! `;`: several sub-readings evenly spaced over the sample interval, oldest first (a device
//! sampling at 2 Hz may send five sub-readings per line). It is empty (or `0.0`) when the
//! status says there is no valid reading. On the Rust side the values are tenths of ppm·m,
//! the wire unit of [`crate::units::ppm_m_to_wire`]. Status bits: see [`RmldStatus`].
//!
//! # Panics
//!
//! No function here panics on any input.
//!
//! ```
//! use apache_protocol::rmld::{RmldReading, MAX_LINE};
//!
//! let r = RmldReading::parse(b"$RMLD,8,12.1;13.0;250.7,60,00*07\r\n").unwrap();
//! assert_eq!(r.ppm_m.as_slice(), &[121, 130, 2507]);
//! assert_eq!(r.values_ppm_m().last(), Some(250.7));
//! assert_eq!(r.format::<MAX_LINE>().unwrap().as_str(), "$RMLD,8,12.1;13.0;250.7,60,00*07\r\n");
//! ```

use core::fmt::Write;

use crate::line::{
    parse_head, parse_tail, parse_tenths, write_reading, write_sentence, write_tenths, Head,
};
pub use crate::line::{LineBuffer, LineError};

/// Most sub-readings one line may carry.
pub const MAX_SUB_READINGS: usize = 10;

/// Longest RMLD sentence including `\r\n`: every field at its widest.
pub const MAX_LINE: usize = "$RMLD,4294967295,,100,FF*hh\r\n".len()
    + MAX_SUB_READINGS * "-214748364.8".len()
    + (MAX_SUB_READINGS - 1);

/// Highest reflection value (percent).
pub const MAX_REFLECTION: u8 = 100;

/// Sentence name of every RMLD line.
const NAME: &str = "RMLD";

/// A command from the host to the RMLD.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RmldCommand {
    /// `START`: stream readings at the native rate.
    Start,
    /// `STOP`: stop streaming.
    Stop,
    /// `READ`: send one reading at the next sample instant.
    Read,
}

impl RmldCommand {
    /// The command's word on the wire.
    pub const fn word(self) -> &'static str {
        match self {
            RmldCommand::Start => "START",
            RmldCommand::Stop => "STOP",
            RmldCommand::Read => "READ",
        }
    }

    /// Formats the complete sentence, `\r\n` included.
    pub fn format<const N: usize>(&self) -> Result<heapless::String<N>, LineError> {
        write_sentence(|s| write!(s, "{NAME},{}", self.word()))
    }

    /// Parses one command line (with or without `\r\n`).
    pub fn parse(line: &[u8]) -> Result<Self, LineError> {
        match RmldSentence::parse(line)? {
            RmldSentence::Command(c) => Ok(c),
            RmldSentence::Reading(_) => Err(LineError::UnknownSentence),
        }
    }
}

/// Status bits of a reading.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct RmldStatus(pub u8);

impl RmldStatus {
    /// No valid reading: no reflecting surface in range, or the return is too weak.
    pub const NO_READING: u8 = 0x01;
    /// The column density exceeds the measuring range.
    pub const OVER_RANGE: u8 = 0x02;
    /// The laser is still warming up.
    pub const WARMING_UP: u8 = 0x04;
    /// Device fault.
    pub const FAULT: u8 = 0x08;

    /// Whether every bit of `mask` is set.
    pub const fn has(self, mask: u8) -> bool {
        self.0 & mask == mask
    }

    /// Whether the values may be used (no-reading, warm-up and fault bits clear; over-range
    /// readings are valid lower bounds).
    pub const fn is_valid(self) -> bool {
        self.0 & (Self::NO_READING | Self::WARMING_UP | Self::FAULT) == 0
    }
}

/// One native sample of the RMLD.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Default)]
pub struct RmldReading {
    /// The device's sample counter (wraps).
    pub seq: u32,
    /// Column densities, tenths of ppm·m, oldest first; may be empty without a valid reading.
    pub ppm_m: heapless::Vec<i32, MAX_SUB_READINGS>,
    /// Reflection (return signal) strength, percent 0..=100.
    pub reflection: u8,
    /// Status bits.
    pub status: RmldStatus,
}

impl RmldReading {
    /// The sub-readings in ppm·m, oldest first.
    pub fn values_ppm_m(&self) -> impl DoubleEndedIterator<Item = f64> + '_ {
        self.ppm_m.iter().map(|&t| crate::units::wire_to_ppm_m(t))
    }

    /// Formats the complete sentence, `\r\n` included; a reflection above 100 is an error.
    pub fn format<const N: usize>(&self) -> Result<heapless::String<N>, LineError> {
        if self.reflection > MAX_REFLECTION {
            return Err(LineError::BadField);
        }
        let (level, status) = (u32::from(self.reflection), self.status.0);
        write_reading(NAME, self.seq, level, status, |s| {
            for (i, &v) in self.ppm_m.iter().enumerate() {
                if i > 0 {
                    s.write_char(';')?;
                }
                write_tenths(s, v)?;
            }
            Ok(())
        })
    }

    /// Parses one reading line (with or without `\r\n`).
    pub fn parse(line: &[u8]) -> Result<Self, LineError> {
        match RmldSentence::parse(line)? {
            RmldSentence::Reading(r) => Ok(r),
            RmldSentence::Command(_) => Err(LineError::UnknownSentence),
        }
    }
}

/// Any RMLD sentence, for receivers that accept both directions (the simulator, loggers).
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum RmldSentence {
    /// A host -> device command.
    Command(RmldCommand),
    /// A device -> host sample.
    Reading(RmldReading),
}

impl RmldSentence {
    /// Parses one line: checks framing and checksum, then the fields.
    pub fn parse(line: &[u8]) -> Result<Self, LineError> {
        let command = |w: &[u8]| match w {
            b"START" => Some(RmldCommand::Start),
            b"STOP" => Some(RmldCommand::Stop),
            b"READ" => Some(RmldCommand::Read),
            _ => None,
        };
        let (seq, mut f) = match parse_head(line, NAME.as_bytes(), command)? {
            Head::Command(c) => return Ok(RmldSentence::Command(c)),
            Head::Reading(seq, f) => (seq, f),
        };
        let list = f.next()?;
        let mut ppm_m = heapless::Vec::new();
        if !list.is_empty() {
            for v in list.split(|&b| b == b';') {
                ppm_m
                    .push(parse_tenths(v)?)
                    .map_err(|_| LineError::BadField)?;
            }
        }
        // In range by `parse_tail`'s bound.
        let (reflection, status) = parse_tail(f, u32::from(MAX_REFLECTION))?;
        Ok(RmldSentence::Reading(RmldReading {
            seq,
            ppm_m,
            reflection: reflection as u8,
            status: RmldStatus(status),
        }))
    }

    /// Formats the complete sentence, `\r\n` included.
    pub fn format<const N: usize>(&self) -> Result<heapless::String<N>, LineError> {
        match self {
            RmldSentence::Command(c) => c.format(),
            RmldSentence::Reading(r) => r.format(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn max_line_suffices() {
        let r = RmldReading {
            seq: u32::MAX,
            ppm_m: heapless::Vec::from_slice(&[i32::MIN; MAX_SUB_READINGS]).unwrap(),
            reflection: MAX_REFLECTION,
            status: RmldStatus(0xFF),
        };
        let s = r.format::<MAX_LINE>().unwrap();
        assert_eq!(s.len(), MAX_LINE);
        assert_eq!(RmldReading::parse(s.as_bytes()), Ok(r));
    }

    #[test]
    fn too_many_sub_readings() {
        let mut s = heapless::String::<128>::new();
        let body = "RMLD,1,1.0;1.0;1.0;1.0;1.0;1.0;1.0;1.0;1.0;1.0;1.0,50,00";
        write!(s, "${body}*{:02X}", crate::line::checksum(body.as_bytes())).unwrap();
        assert_eq!(RmldReading::parse(s.as_bytes()), Err(LineError::BadField));
    }

    #[test]
    fn empty_list_when_no_reading() {
        let r = RmldReading {
            seq: 9,
            status: RmldStatus(RmldStatus::NO_READING),
            ..Default::default()
        };
        let s = r.format::<MAX_LINE>().unwrap();
        assert!(s.starts_with("$RMLD,9,,0,01*"));
        assert_eq!(RmldReading::parse(s.as_bytes()), Ok(r));
    }
}
