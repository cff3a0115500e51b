//! Fuzzes the calibration YAML reader (OpenCV camera files): any text gives a camera model
//! or a typed error, never a panic, a hang or an oversized allocation.
#![no_main]

use apache_analysis::fusion::calib::camera_from_yaml_str;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let _ = camera_from_yaml_str(text, "fuzz.yaml");
});
