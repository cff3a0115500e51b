//! Fuzzes the job journal's recovery: any bytes parse without a panic, every record
//! recovered re-encodes to a line that parses back to the same record, and the replay of
//! whatever was recovered folds without a panic (a journal a crash or a disk left damaged
//! must never stop the daemon from starting).
#![no_main]

use apache_daemon::journal::{self, Replay};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let got = journal::parse(data, "fuzz");
    for r in &got.records {
        let line = journal::encode(r);
        let back = journal::parse(&line, "fuzz");
        assert_eq!(back.skipped, 0, "a re-encoded record is damaged: {line:?}");
        assert_eq!(back.records.len(), 1);
        // Compared as JSON: a record holding NaN (none should) is not equal to itself.
        assert_eq!(journal::encode(&back.records[0]), line);
    }
    let replay = Replay::from_records(&got.records);
    assert!(replay.readings.len() <= got.records.len());
    if let Some(last) = replay.readings.len().checked_sub(1) {
        assert!(replay.next_reading_index as usize > last || replay.next_reading_index == u32::MAX);
    }
});
