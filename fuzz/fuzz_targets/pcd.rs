//! Fuzzes the PCD reader (ascii, binary, binary_compressed): any bytes give points or a typed
//! error, never a panic, a hang or an allocation the file's size does not justify.
#![no_main]

use apache_analysis::planning::pcd::parse_pcd;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(points) = parse_pcd(data) {
        // A point takes at least 3 bytes (x, y, z of one byte each) and a compressed body
        // expands at most 88 times: more points than that would be data made up.
        assert!(
            points.len() <= 30 * data.len(),
            "{} points from {} bytes",
            points.len(),
            data.len()
        );
    }
});
