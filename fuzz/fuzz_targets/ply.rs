//! Fuzzes the PLY reader: any bytes give points or a typed error, never a panic, a hang
//! or an allocation the file's size does not justify.
#![no_main]

use apache_analysis::planning::ply::parse_ply;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(points) = parse_ply(data) {
        // Every point comes from at least one byte of the body: more points than bytes
        // would be data made up.
        assert!(points.len() <= data.len(), "{} points from {} bytes", points.len(), data.len());
    }
});
