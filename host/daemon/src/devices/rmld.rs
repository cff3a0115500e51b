//! The remote methane leak detector model: the `$RMLD` line protocol of
//! [`apache_protocol::rmld`].

use std::time::Duration;

use apache_protocol::line::LineError;
use apache_protocol::rmld::{RmldCommand, RmldReading, RmldStatus, MAX_LINE};
use tokio::time::Instant;

use super::line::LineModel;

/// One native RMLD sample (one line; possibly several sub-readings).
#[derive(Debug, Clone, PartialEq)]
pub struct RmldSample {
    /// Device counter.
    pub seq: u32,
    /// Column densities in ppm·m, oldest first (empty without a valid reading).
    pub ppm_m: Vec<f64>,
    /// Whether the values may be used.
    pub valid: bool,
    /// Reflection strength, percent.
    pub reflection: u8,
    /// The sample's status bits as sent (see [`RmldStatus`]).
    pub status: u8,
    /// The laser is still warming up (no reading is valid yet).
    pub warming_up: bool,
}

impl RmldSample {
    /// The instants of the sub-readings, evenly spread over the sample period that ends at
    /// `taken` (the newest sub-reading is at `taken`).
    pub fn sub_times(&self, taken: Instant, period: Duration) -> Vec<Instant> {
        let n = self.ppm_m.len();
        (0..n)
            .map(|k| {
                let back = period.mul_f64((n - 1 - k) as f64 / n as f64);
                taken.checked_sub(back).unwrap_or(taken)
            })
            .collect()
    }
}

/// The `$RMLD` protocol.
#[derive(Debug, Clone, Copy, Default)]
pub struct RmldModel;

fn command(c: RmldCommand) -> Vec<u8> {
    c.format::<MAX_LINE>()
        .map(|s| s.as_bytes().to_vec())
        .unwrap_or_default()
}

impl LineModel for RmldModel {
    type Sample = RmldSample;

    fn start_command(&self) -> Vec<u8> {
        command(RmldCommand::Start)
    }

    fn stop_command(&self) -> Vec<u8> {
        command(RmldCommand::Stop)
    }

    fn parse(&self, line: &[u8]) -> Result<RmldSample, LineError> {
        let r = RmldReading::parse(line)?;
        let valid = r.status.is_valid() && !r.status.has(RmldStatus::NO_READING);
        Ok(RmldSample {
            seq: r.seq,
            ppm_m: if valid {
                r.values_ppm_m().collect()
            } else {
                Vec::new()
            },
            valid,
            reflection: r.reflection,
            status: r.status.0,
            warming_up: r.status.has(RmldStatus::WARMING_UP),
        })
    }

    fn counter(&self, sample: &RmldSample) -> u32 {
        sample.seq
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test(start_paused = true)]
    async fn parses_sub_readings_with_times() {
        let m = RmldModel;
        let s = m.parse(b"$RMLD,8,12.1;13.0;250.7,60,00*07").unwrap();
        assert_eq!(s.ppm_m, vec![12.1, 13.0, 250.7]);
        let now = Instant::now() + Duration::from_secs(1);
        let t = s.sub_times(now, Duration::from_millis(300));
        assert_eq!(t[2], now);
        assert_eq!(now - t[0], Duration::from_millis(200));
        assert!(m.parse(b"$RMLD,8,12.1;13.0;250.7,60,00*08").is_err());
    }
}
