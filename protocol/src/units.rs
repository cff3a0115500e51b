//! Fixed-point wire units and their conversions to floating point.
//!
//! Every angle on a wire is an `i32` in millidegrees (±2 147 483 m° ≈ ±2.1 million degrees, far
//! beyond any axis), every angular rate an `i32`/`u32` in millidegrees per second, every
//! angular acceleration in millidegrees per second squared, every column density an `i32` in
//! tenths of ppm·m and every length in millimetres.
//!
//! Conversions from `f64` round to nearest and return a [`UnitError`] for NaN, ±∞ and values
//! outside the wire type's range, so a bad number is refused where it is converted instead of
//! reaching a wire as 0 or as a saturated extreme. Conversions to `f64` cannot fail. Nothing in
//! this module panics.
//!
//! ```
//! use apache_protocol::units::{deg_to_mdeg, UnitError};
//! assert_eq!(deg_to_mdeg(12.3456), Ok(12_346));
//! assert_eq!(deg_to_mdeg(f64::NAN), Err(UnitError::NotFinite));
//! assert_eq!(deg_to_mdeg(1e300), Err(UnitError::OutOfRange));
//! ```

use core::fmt;

/// Millidegrees per degree.
pub const MDEG_PER_DEG: f64 = 1000.0;

/// Why a floating-point value has no wire representation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum UnitError {
    /// The value is NaN or infinite.
    NotFinite,
    /// The value, in wire units, lies outside the wire type's range (negative for an
    /// unsigned quantity, or beyond `i32`/`u32`).
    OutOfRange,
}

impl fmt::Display for UnitError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            UnitError::NotFinite => "not a finite number",
            UnitError::OutOfRange => "outside the range of the wire unit",
        })
    }
}

impl core::error::Error for UnitError {}

/// Converts degrees to millidegrees, rounding to nearest.
pub fn deg_to_mdeg(deg: f64) -> Result<i32, UnitError> {
    to_i32(deg * MDEG_PER_DEG)
}

/// Converts millidegrees to degrees.
pub fn mdeg_to_deg(mdeg: i32) -> f64 {
    f64::from(mdeg) / MDEG_PER_DEG
}

/// Converts a non-negative rate in degrees (per s or per s²) to millidegrees, rounding to
/// nearest; negative values are out of range.
pub fn deg_to_umdeg(deg: f64) -> Result<u32, UnitError> {
    to_u32(deg * MDEG_PER_DEG)
}

/// Converts an unsigned millidegree quantity to degrees.
pub fn umdeg_to_deg(mdeg: u32) -> f64 {
    f64::from(mdeg) / MDEG_PER_DEG
}

/// Converts ppm·m to the wire's tenths of ppm·m, rounding to nearest.
pub fn ppm_m_to_wire(ppm_m: f64) -> Result<i32, UnitError> {
    to_i32(ppm_m * 10.0)
}

/// Converts the wire's tenths of ppm·m to ppm·m.
pub fn wire_to_ppm_m(raw: i32) -> f64 {
    f64::from(raw) / 10.0
}

/// Converts metres to millimetres, rounding to nearest.
pub fn m_to_mm(m: f64) -> Result<i32, UnitError> {
    to_i32(m * 1000.0)
}

/// Converts millimetres to metres.
pub fn mm_to_m(mm: i32) -> f64 {
    f64::from(mm) / 1000.0
}

/// Rounds to nearest and checks the `i32` range.
fn to_i32(x: f64) -> Result<i32, UnitError> {
    if !x.is_finite() {
        return Err(UnitError::NotFinite);
    }
    let r = round(x);
    // Both bounds are exact in f64; after rounding, in-range values convert exactly.
    if (f64::from(i32::MIN)..=f64::from(i32::MAX)).contains(&r) {
        Ok(r as i32)
    } else {
        Err(UnitError::OutOfRange)
    }
}

/// Rounds to nearest and checks the `u32` range; -0.4 rounds to 0 and is accepted.
fn to_u32(x: f64) -> Result<u32, UnitError> {
    if !x.is_finite() {
        return Err(UnitError::NotFinite);
    }
    let r = round(x);
    if (0.0..=f64::from(u32::MAX)).contains(&r) {
        Ok(r as u32)
    } else {
        Err(UnitError::OutOfRange)
    }
}

/// `f64::round` is not in `core`; half away from zero, exact for |x| < 2^52.
fn round(x: f64) -> f64 {
    if x.is_nan() || x.abs() >= 4_503_599_627_370_496.0 {
        return x;
    }
    let t = x as i64 as f64;
    let frac = x - t;
    if frac >= 0.5 {
        t + 1.0
    } else if frac <= -0.5 {
        t - 1.0
    } else {
        t
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn angles_round_trip() {
        assert_eq!(deg_to_mdeg(12.3456), Ok(12346));
        assert_eq!(deg_to_mdeg(-0.0005), Ok(-1));
        assert_eq!(deg_to_umdeg(0.0), Ok(0));
        assert_eq!(deg_to_umdeg(-0.0004), Ok(0));
        assert!((mdeg_to_deg(-25_000) + 25.0).abs() < 1e-12);
        assert_eq!(ppm_m_to_wire(123.45), Ok(1235));
        assert!((wire_to_ppm_m(1235) - 123.5).abs() < 1e-12);
        assert_eq!(m_to_mm(4.0125), Ok(4013));
    }

    #[test]
    fn bad_numbers_are_refused_not_mapped() {
        for x in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, -f64::NAN] {
            assert_eq!(deg_to_mdeg(x), Err(UnitError::NotFinite));
            assert_eq!(deg_to_umdeg(x), Err(UnitError::NotFinite));
            assert_eq!(ppm_m_to_wire(x), Err(UnitError::NotFinite));
            assert_eq!(m_to_mm(x), Err(UnitError::NotFinite));
        }
        assert_eq!(deg_to_mdeg(1e300), Err(UnitError::OutOfRange));
        assert_eq!(deg_to_mdeg(-1e300), Err(UnitError::OutOfRange));
        assert_eq!(deg_to_umdeg(-3.0), Err(UnitError::OutOfRange));
        assert_eq!(deg_to_umdeg(-0.0006), Err(UnitError::OutOfRange));
        // The edges of the wire types: the last representable value and the first beyond.
        assert_eq!(deg_to_mdeg(2_147_483.647), Ok(i32::MAX));
        assert_eq!(deg_to_mdeg(2_147_483.648), Err(UnitError::OutOfRange));
        assert_eq!(deg_to_mdeg(-2_147_483.648), Ok(i32::MIN));
        assert_eq!(deg_to_mdeg(-2_147_483.649), Err(UnitError::OutOfRange));
        assert_eq!(deg_to_umdeg(4_294_967.295), Ok(u32::MAX));
        assert_eq!(deg_to_umdeg(4_294_967.296), Err(UnitError::OutOfRange));
        assert_eq!(ppm_m_to_wire(3e8), Err(UnitError::OutOfRange));
        assert_eq!(m_to_mm(3e6), Err(UnitError::OutOfRange));
    }

    #[test]
    fn errors_display_by_hand() {
        extern crate std;
        use std::string::ToString;
        assert_eq!(UnitError::NotFinite.to_string(), "not a finite number");
        assert!(UnitError::OutOfRange.to_string().contains("range"));
    }
}
