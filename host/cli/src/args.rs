//! The numeric argument parsers every command shares, and the argument parsing of the
//! binaries: a bad number (NaN, ±inf, negative or zero where that makes no sense, out of
//! range) is refused by clap with one line on stderr and exit code 2, before any file is
//! read or any request is sent.
//!
//! ```
//! use apache_host::args;
//! assert_eq!(args::positive("0.5"), Ok(0.5));
//! assert!(args::positive("0").is_err());
//! assert!(args::finite("nan").is_err());
//! assert!(args::angle("-170").is_ok());
//! assert!(args::angle("inf").is_err());
//! ```

use clap::error::ErrorKind;

/// Largest angle an argument may name, degrees (one turn either way: anything beyond is a
/// typo, and the daemon checks the soft limits anyway).
pub const MAX_ANGLE_DEG: f64 = 360.0;

fn number(s: &str) -> Result<f64, String> {
    s.trim()
        .parse::<f64>()
        .map_err(|_| format!("`{s}` is not a number"))
}

/// A finite number.
pub fn finite(s: &str) -> Result<f64, String> {
    let x = number(s)?;
    if x.is_finite() {
        Ok(x)
    } else {
        Err("must be a finite number".into())
    }
}

/// A finite number above zero.
pub fn positive(s: &str) -> Result<f64, String> {
    let x = finite(s)?;
    if x > 0.0 {
        Ok(x)
    } else {
        Err("must be above zero".into())
    }
}

/// An angle in degrees: finite and within ±[`MAX_ANGLE_DEG`].
pub fn angle(s: &str) -> Result<f64, String> {
    let x = finite(s)?;
    if x.abs() <= MAX_ANGLE_DEG {
        Ok(x)
    } else {
        Err(format!("must be within ±{MAX_ANGLE_DEG} degrees"))
    }
}

/// Comma-separated finite numbers, exactly `N` of them; `what` names them in the message.
pub fn finite_list<const N: usize>(s: &str, what: &str) -> Result<[f64; N], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(finite)
        .collect::<Result<_, _>>()
        .map_err(|e| format!("expected {what}: {e}"))?;
    <[f64; N]>::try_from(v).map_err(|v| format!("expected {what} ({N} numbers, got {})", v.len()))
}

/// A window `PAN0,PAN1,TILT0,TILT1` in degrees: four angles with `PAN0 < PAN1` and
/// `TILT0 < TILT1`.
pub fn window(s: &str) -> Result<[f64; 4], String> {
    let w = finite_list::<4>(s, "PAN0,PAN1,TILT0,TILT1 in degrees")?;
    if w.iter().any(|x| x.abs() > MAX_ANGLE_DEG) {
        return Err(format!(
            "window angles must be within ±{MAX_ANGLE_DEG} degrees"
        ));
    }
    let [p0, p1, t0, t1] = w;
    if !(p0 < p1 && t0 < t1) {
        return Err("window needs PAN0 < PAN1 and TILT0 < TILT1".into());
    }
    Ok(w)
}

/// Largest head position coordinate an argument may name, m (as the planner link's
/// `MAX_HEAD_POSITION_MM`).
pub const MAX_HEAD_POSITION_M: f64 = 10_000.0;

/// A head pose `X,Y,Z,YAW_DEG` in the world frame: three finite coordinates in metres within
/// ±[`MAX_HEAD_POSITION_M`] and a yaw in degrees within ±[`MAX_ANGLE_DEG`].
pub fn head_pose(s: &str) -> Result<[f64; 4], String> {
    let p = finite_list::<4>(s, "X,Y,Z in metres and YAW in degrees")?;
    if p[..3].iter().any(|x| x.abs() > MAX_HEAD_POSITION_M) {
        return Err(format!(
            "head position must be within ±{MAX_HEAD_POSITION_M} m"
        ));
    }
    if p[3].abs() > MAX_ANGLE_DEG {
        return Err(format!("head yaw must be within ±{MAX_ANGLE_DEG} degrees"));
    }
    Ok(p)
}

/// Parses the command line of `bin`. A refused value prints one line on stderr
/// (`bin: invalid value ...`) and exits with code 2; help, version and other usage errors
/// are clap's own.
pub fn parse<C: clap::Parser>(bin: &str) -> C {
    match C::try_parse() {
        Ok(c) => c,
        Err(e) => match e.kind() {
            ErrorKind::ValueValidation | ErrorKind::InvalidValue => {
                eprintln!("{bin}: {}", one_line(&e));
                std::process::exit(2);
            }
            _ => e.exit(),
        },
    }
}

/// The first line of clap's message, without its `error: ` prefix.
pub fn one_line(e: &clap::Error) -> String {
    let text = e.render().to_string();
    let line = text.lines().next().unwrap_or("invalid value");
    line.strip_prefix("error: ").unwrap_or(line).to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parsers_refuse_bad_numbers() {
        for bad in ["nan", "NaN", "inf", "-inf", "infinity", "", "x", "1e400"] {
            assert!(finite(bad).is_err(), "{bad}");
            assert!(positive(bad).is_err(), "{bad}");
            assert!(angle(bad).is_err(), "{bad}");
        }
        for bad in ["0", "-0", "-5", "-1e-9"] {
            assert!(positive(bad).is_err(), "{bad}");
        }
        assert_eq!(positive("1e-3"), Ok(0.001));
        assert_eq!(angle("-360"), Ok(-360.0));
        assert!(angle("360.5").is_err());
        assert_eq!(finite(" -2.5 "), Ok(-2.5));
    }

    #[test]
    fn windows_and_lists() {
        assert_eq!(window("-25,25,-10,10"), Ok([-25.0, 25.0, -10.0, 10.0]));
        for bad in [
            "-inf,inf,-10,10",
            "nan,1,2,3",
            "1,0,0,1",
            "0,1,1,1",
            "0,1,2",
            "0,1,2,3,4",
            "-400,0,0,1",
        ] {
            assert!(window(bad).is_err(), "{bad}");
        }
        assert_eq!(head_pose("0,-2,1,40"), Ok([0.0, -2.0, 1.0, 40.0]));
        assert_eq!(head_pose(" 1.5, 2 ,0,-360"), Ok([1.5, 2.0, 0.0, -360.0]));
        for bad in [
            "nan,0,1,0",
            "0,inf,1,0",
            "0,0,1",
            "0,0,1,0,0",
            "0,0,1e5,0",
            "0,0,1,361",
        ] {
            assert!(head_pose(bad).is_err(), "{bad}");
        }
        assert_eq!(finite_list::<2>("1,2", "A,B"), Ok([1.0, 2.0]));
        assert!(finite_list::<2>("1", "A,B").is_err());
    }
}
