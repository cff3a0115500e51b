//! Fuzzes the LRF and RMLD line protocols: the line buffer and both parsers must not panic on
//! any input, and every parsed sentence must format back to a line that parses to it again.
#![no_main]

use apache_protocol::line::LineBuffer;
use apache_protocol::lrf::{self, LrfSentence};
use apache_protocol::rmld::{self, RmldSentence};
use libfuzzer_sys::fuzz_target;

fn check(line: &[u8]) {
    if let Ok(s) = LrfSentence::parse(line) {
        let out = s.format::<{ lrf::MAX_LINE }>().expect("MAX_LINE suffices");
        assert_eq!(LrfSentence::parse(out.as_bytes()), Ok(s));
    }
    if let Ok(s) = RmldSentence::parse(line) {
        let out = s.format::<{ rmld::MAX_LINE }>().expect("MAX_LINE suffices");
        assert_eq!(RmldSentence::parse(out.as_bytes()), Ok(s));
    }
}

fuzz_target!(|data: &[u8]| {
    check(data);
    let mut lb = LineBuffer::<{ rmld::MAX_LINE }>::new();
    for &b in data {
        if let Some(Ok(line)) = lb.push(b) {
            check(line);
        }
    }
});
