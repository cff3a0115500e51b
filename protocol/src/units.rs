//! Fixed-point wire units and their conversions to floating point.
//!
//! Every angle on a wire is an `i32` in millidegrees (±2 147 483 m° ≈ ±2.1 million degrees, far
//! beyond any axis), every angular rate an `i32`/`u32` in millidegrees per second, every
//! angular acceleration in millidegrees per second squared, every column density an `i32` in
//! tenths of ppm·m and every length in millimetres. Conversions from `f64` saturate at the
//! integer's range and map NaN to zero, so no input can panic or wrap.

/// Millidegrees per degree.
pub const MDEG_PER_DEG: f64 = 1000.0;

/// Converts degrees to millidegrees, rounding to nearest and saturating.
pub fn deg_to_mdeg(deg: f64) -> i32 {
    sat_i32(deg * MDEG_PER_DEG)
}

/// Converts millidegrees to degrees.
pub fn mdeg_to_deg(mdeg: i32) -> f64 {
    f64::from(mdeg) / MDEG_PER_DEG
}

/// Converts a non-negative rate in degrees (per s or per s²) to millidegrees, saturating.
pub fn deg_to_umdeg(deg: f64) -> u32 {
    sat_u32(deg * MDEG_PER_DEG)
}

/// Converts an unsigned millidegree quantity to degrees.
pub fn umdeg_to_deg(mdeg: u32) -> f64 {
    f64::from(mdeg) / MDEG_PER_DEG
}

/// Converts ppm·m to the wire's tenths of ppm·m, saturating.
pub fn ppm_m_to_wire(ppm_m: f64) -> i32 {
    sat_i32(ppm_m * 10.0)
}

/// Converts the wire's tenths of ppm·m to ppm·m.
pub fn wire_to_ppm_m(raw: i32) -> f64 {
    f64::from(raw) / 10.0
}

/// Converts metres to millimetres, saturating.
pub fn m_to_mm(m: f64) -> i32 {
    sat_i32(m * 1000.0)
}

/// Converts millimetres to metres.
pub fn mm_to_m(mm: i32) -> f64 {
    f64::from(mm) / 1000.0
}

/// Rounds to nearest and saturates to `i32`; NaN becomes 0.
fn sat_i32(x: f64) -> i32 {
    if x.is_nan() {
        0
    } else {
        // `as` saturates for float-to-int casts; round first so 0.9995° is 1000 m°.
        round(x) as i32
    }
}

/// Rounds to nearest and saturates to `u32`; NaN and negatives become 0.
fn sat_u32(x: f64) -> u32 {
    if x.is_nan() {
        0
    } else {
        round(x) as u32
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
    fn angles_round_trip_and_saturate() {
        assert_eq!(deg_to_mdeg(12.3456), 12346);
        assert_eq!(deg_to_mdeg(-0.0005), -1);
        assert_eq!(deg_to_mdeg(f64::NAN), 0);
        assert_eq!(deg_to_mdeg(1e300), i32::MAX);
        assert_eq!(deg_to_mdeg(-1e300), i32::MIN);
        assert_eq!(deg_to_umdeg(-3.0), 0);
        assert!((mdeg_to_deg(-25_000) + 25.0).abs() < 1e-12);
        assert_eq!(ppm_m_to_wire(123.45), 1235);
        assert!((wire_to_ppm_m(1235) - 123.5).abs() < 1e-12);
        assert_eq!(m_to_mm(4.0125), 4013);
    }
}
