//! The laser range finder model: the `$LRF` line protocol of [`apache_protocol::lrf`].

use apache_protocol::line::LineError;
use apache_protocol::lrf::{LrfCommand, LrfReading, MAX_LINE};

use super::line::LineModel;

/// One LRF measurement.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LrfSample {
    /// Device counter.
    pub seq: u32,
    /// Range in metres, `None` without a valid return.
    pub range_m: Option<f64>,
    /// Device fault bit.
    pub fault: bool,
}

/// The `$LRF` protocol.
#[derive(Debug, Clone, Copy, Default)]
pub struct LrfModel;

fn command(c: LrfCommand) -> Vec<u8> {
    c.format::<MAX_LINE>()
        .map(|s| s.as_bytes().to_vec())
        .unwrap_or_default()
}

impl LineModel for LrfModel {
    type Sample = LrfSample;

    fn start_command(&self) -> Vec<u8> {
        command(LrfCommand::Continuous)
    }

    fn stop_command(&self) -> Vec<u8> {
        command(LrfCommand::Stop)
    }

    fn parse(&self, line: &[u8]) -> Result<LrfSample, LineError> {
        let r = LrfReading::parse(line)?;
        Ok(LrfSample {
            seq: r.seq,
            range_m: r.valid_range_m(),
            fault: r.status.has(apache_protocol::lrf::LrfStatus::FAULT),
        })
    }

    fn counter(&self, sample: &LrfSample) -> u32 {
        sample.seq
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_rejects() {
        let m = LrfModel;
        let s = m.parse(b"$LRF,42,4012,812,00*62").unwrap();
        assert_eq!(s.range_m, Some(4.012));
        assert_eq!(
            m.parse(b"$LRF,42,4012,812,00*63"),
            Err(LineError::BadChecksum)
        );
        assert!(String::from_utf8(m.start_command())
            .unwrap()
            .starts_with("$LRF,C*"));
    }
}
