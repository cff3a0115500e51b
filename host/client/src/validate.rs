//! The numbers a request carries, checked before it is sent: every angle and rate the
//! client puts on the wire passes through here, so NaN, infinities, negative rates and
//! values beyond the wire units are refused as [`ClientError::Invalid`] on the planner's side
//! and never reach the daemon as 0 or as a saturated extreme.
//!
//! The daemon checks again (ranges, soft limits, PTU limits): these checks are about what a
//! number can mean at all, not about what the head can do.
//!
//! ```
//! use apache_client::validate;
//! assert_eq!(validate::angle("pan", 12.5).unwrap(), 12_500);
//! assert!(validate::angle("pan", f64::NAN).is_err());
//! assert!(validate::rate("speed", -5.0).is_err());
//! assert_eq!(validate::rate("speed", 0.0).unwrap(), 0); // 0 asks for the daemon's default
//! ```

use apache_protocol::planner::{HeadPose, MAX_HEAD_POSITION_MM, MAX_HEAD_YAW_MDEG};
use apache_protocol::ptu::PanTilt;
use apache_protocol::units::{deg_to_mdeg, deg_to_umdeg, m_to_mm, mdeg_to_deg, mm_to_m, UnitError};

use crate::ClientError;

fn invalid(field: &'static str, value: f64, reason: impl Into<String>) -> ClientError {
    ClientError::Invalid {
        field,
        value,
        reason: reason.into(),
    }
}

fn unit(field: &'static str, value: f64) -> impl Fn(UnitError) -> ClientError {
    move |e| invalid(field, value, e.to_string())
}

/// An angle in degrees as wire millidegrees: finite and within the `i32` range.
pub fn angle(field: &'static str, deg: f64) -> Result<i32, ClientError> {
    deg_to_mdeg(deg).map_err(unit(field, deg))
}

/// A pose in degrees as a wire pan/tilt pair.
pub fn pose(pan_deg: f64, tilt_deg: f64) -> Result<PanTilt, ClientError> {
    Ok(PanTilt::new(
        angle("pan", pan_deg)?,
        angle("tilt", tilt_deg)?,
    ))
}

/// A head pose in the world (position in metres, yaw in degrees) as the wire's
/// [`HeadPose`]: finite, each coordinate within ±[`MAX_HEAD_POSITION_MM`] (10 km) and the
/// yaw within ±[`MAX_HEAD_YAW_MDEG`] (360°), the bounds the daemon checks again.
pub fn head_pose(position_m: [f64; 3], yaw_deg: f64) -> Result<HeadPose, ClientError> {
    const AXES: [&str; 3] = ["head x", "head y", "head z"];
    let mut position_mm = [0; 3];
    let max_m = mm_to_m(MAX_HEAD_POSITION_MM);
    for ((mm, &m), field) in position_mm.iter_mut().zip(&position_m).zip(AXES) {
        // Compared in metres first: beyond the bound is refused as such, not as a wire
        // overflow, and NaN fails `<=` and goes on to the unit's own message.
        if m.is_finite() && m.abs() > max_m {
            return Err(invalid(field, m, format!("must be within ±{max_m} m")));
        }
        *mm = m_to_mm(m).map_err(unit(field, m))?;
    }
    let max_yaw = mdeg_to_deg(MAX_HEAD_YAW_MDEG);
    if yaw_deg.is_finite() && yaw_deg.abs() > max_yaw {
        return Err(invalid(
            "head yaw",
            yaw_deg,
            format!("must be within ±{max_yaw} degrees"),
        ));
    }
    let yaw = angle("head yaw", yaw_deg)?;
    Ok(HeadPose { position_mm, yaw })
}

/// A rate, step or radius in degrees (per second) as wire millidegrees, where 0 asks for
/// the daemon's default: finite, not negative, within the `u32` range.
pub fn rate(field: &'static str, deg: f64) -> Result<u32, ClientError> {
    if deg < 0.0 {
        return Err(invalid(field, deg, "must not be negative"));
    }
    deg_to_umdeg(deg).map_err(unit(field, deg))
}

/// A rate, step or radius that must be given (no default): as [`rate`], and above zero
/// once rounded to the wire's millidegrees.
pub fn positive_rate(field: &'static str, deg: f64) -> Result<u32, ClientError> {
    match rate(field, deg)? {
        0 => Err(invalid(field, deg, "must be positive (at least 0.001)")),
        r => Ok(r),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `goto(NaN, NaN)` used to send pan = tilt = 0 and the head drove to 0°/0°; now the
    /// client refuses and not one byte reaches the link.
    #[tokio::test(start_paused = true)]
    async fn goto_with_bad_numbers_sends_nothing() {
        use tokio::io::AsyncReadExt;
        let (ours, mut theirs) = tokio::io::duplex(4096);
        let client = crate::PlannerClient::new(ours);
        for (p, t, s) in [
            (f64::NAN, f64::NAN, 0.0),
            (f64::INFINITY, 0.0, 0.0),
            (0.0, 1e12, 0.0),
            (10.0, 5.0, -5.0),
            (10.0, 5.0, f64::NAN),
        ] {
            let e = client.goto(p, t, s).await.unwrap_err();
            assert!(matches!(e, ClientError::Invalid { .. }), "{e}");
        }
        let mut buf = [0u8; 64];
        let read = tokio::time::timeout(std::time::Duration::from_secs(1), theirs.read(&mut buf));
        assert!(read.await.is_err(), "the client wrote to the link");
    }

    #[test]
    fn bad_numbers_are_refused_with_their_field() {
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 3e6] {
            let e = angle("tilt", bad).unwrap_err();
            assert!(
                matches!(e, ClientError::Invalid { field: "tilt", .. }),
                "{e}"
            );
        }
        assert!(pose(f64::NAN, 0.0).is_err());
        assert!(pose(0.0, f64::NAN).is_err());
        assert_eq!(pose(-10.0, 5.5).unwrap(), PanTilt::new(-10_000, 5_500));
        let e = rate("speed", -5.0).unwrap_err();
        assert_eq!(e.to_string(), "invalid speed -5: must not be negative");
        assert!(rate("speed", f64::NAN).is_err());
        assert!(rate("speed", f64::INFINITY).is_err());
        assert_eq!(rate("speed", 12.0).unwrap(), 12_000);
        assert!(positive_rate("spacing", 0.0).is_err());
        assert!(positive_rate("spacing", 0.0001).is_err());
        assert_eq!(positive_rate("spacing", 0.5).unwrap(), 500);
    }

    #[test]
    fn head_poses_are_checked_axis_by_axis() {
        let p = head_pose([2.5, -2.0, 1.0], 40.0).unwrap();
        assert_eq!(p.position_mm, [2_500, -2_000, 1_000]);
        assert_eq!(p.yaw, 40_000);
        assert!(p.in_range());
        for (pos, yaw, field) in [
            ([f64::NAN, 0.0, 1.0], 0.0, "head x"),
            ([0.0, f64::INFINITY, 1.0], 0.0, "head y"),
            ([0.0, 0.0, -1e9], 0.0, "head z"),
            ([0.0, 10_000.001, 1.0], 0.0, "head y"),
            ([0.0, 0.0, 1.0], f64::NEG_INFINITY, "head yaw"),
            ([0.0, 0.0, 1.0], 360.5, "head yaw"),
        ] {
            let e = head_pose(pos, yaw).unwrap_err();
            assert!(
                matches!(e, ClientError::Invalid { field: f, .. } if f == field),
                "{e}"
            );
        }
        assert!(head_pose([-10_000.0, 10_000.0, 0.0], -360.0).is_ok());
    }
}
