//! Checked parsers of command-line values: every number and string flag of the CLI goes
//! through one of these (`#[arg(value_parser = ...)]`), so a non-finite, out-of-range or empty
//! value is refused by clap with the flag named, before anything runs.

use std::path::PathBuf;

/// Longest duration a flag accepts, seconds (about 11.6 days).
pub const MAX_DURATION_S: f64 = 1e6;
/// Slowest frame rate a flag accepts, frames per second (one frame per 100 s).
pub const MIN_FPS: f64 = 0.01;
/// Fastest frame rate a flag accepts, frames per second.
pub const MAX_FPS: f64 = 100_000.0;
/// Longest exposure a flag accepts, µs (10 s).
pub const MAX_EXPOSURE_US: f64 = 1e7;
/// Gain range a flag accepts, dB (wider than any machine-vision sensor's).
pub const GAIN_DB_RANGE: (f64, f64) = (-20.0, 60.0);
/// Largest deliberate thread height error, mm: the API forms' teeth are 1.4 to 1.8 mm high,
/// so an error beyond ±1 mm is no longer a thread of that form.
pub const MAX_HEIGHT_ERROR_MM: f64 = 1.0;
/// Deepest dent `simulate --dent-mm` renders, mm (a dent is towards the axis, positive).
pub const MAX_DENT_MM: f64 = 5.0;
/// Largest delay or strobe length of the controller's TRIGGER and PULSE, µs (hw/PROTOCOL.md).
pub const MAX_PROTOCOL_US: u32 = 1_000_000;
/// Longest serial number HELLO carries, bytes (hw/PROTOCOL.md: 1..=16 ASCII bytes).
pub const MAX_SERIAL_LEN: usize = 16;
/// Longest timeout or delay in milliseconds a flag accepts (10 minutes).
pub const MAX_MILLIS: u64 = 600_000;

fn number(s: &str) -> Result<f64, String> {
    let x: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("`{s}` is not a number"))?;
    if !x.is_finite() {
        return Err(format!("{s} is not a finite number"));
    }
    Ok(x)
}

/// Refuses a value outside `lo..=hi` with the range in words.
fn within(x: f64, lo: f64, hi: f64, unit: &str) -> Result<f64, String> {
    if (lo..=hi).contains(&x) {
        Ok(x)
    } else {
        Err(format!("expected {lo} to {hi}{unit}, got {x}"))
    }
}

/// A finite number (NaN and ±inf refused).
pub fn finite_f64(s: &str) -> Result<f64, String> {
    number(s)
}

/// A finite number greater than zero (and at most 1e9, so nothing downstream overflows).
pub fn positive_f64(s: &str) -> Result<f64, String> {
    let x = number(s)?;
    if x > 0.0 && x <= 1e9 {
        Ok(x)
    } else {
        Err(format!(
            "expected a number greater than 0 (at most 1e9), got {x}"
        ))
    }
}

/// A probability, 0 to 1.
pub fn probability(s: &str) -> Result<f64, String> {
    within(number(s)?, 0.0, 1.0, " (a probability)")
}

/// A duration in seconds, 0 to [`MAX_DURATION_S`] (safe for `Duration::from_secs_f64`).
pub fn duration_s(s: &str) -> Result<f64, String> {
    within(number(s)?, 0.0, MAX_DURATION_S, " s")
}

/// A frame rate, [`MIN_FPS`] to [`MAX_FPS`] frames per second.
pub fn fps(s: &str) -> Result<f64, String> {
    within(number(s)?, MIN_FPS, MAX_FPS, " frames per second")
}

/// An exposure time, greater than 0 and at most [`MAX_EXPOSURE_US`] µs.
pub fn exposure_us(s: &str) -> Result<f64, String> {
    let x = number(s)?;
    if x > 0.0 && x <= MAX_EXPOSURE_US {
        Ok(x)
    } else {
        Err(format!(
            "expected an exposure greater than 0 and at most {MAX_EXPOSURE_US} µs, got {x}"
        ))
    }
}

/// A gain within [`GAIN_DB_RANGE`], dB.
pub fn gain_db(s: &str) -> Result<f64, String> {
    within(number(s)?, GAIN_DB_RANGE.0, GAIN_DB_RANGE.1, " dB")
}

/// A deliberate thread height error within ±[`MAX_HEIGHT_ERROR_MM`], mm.
pub fn height_error_mm(s: &str) -> Result<f64, String> {
    within(
        number(s)?,
        -MAX_HEIGHT_ERROR_MM,
        MAX_HEIGHT_ERROR_MM,
        " mm (MAX_HEIGHT_ERROR_MM: a tooth is 1.4 to 1.8 mm high)",
    )
}

/// A dent depth, greater than 0 and at most [`MAX_DENT_MM`] mm.
pub fn dent_mm(s: &str) -> Result<f64, String> {
    let x = number(s)?;
    if x > 0.0 && x <= MAX_DENT_MM {
        Ok(x)
    } else {
        Err(format!(
            "expected a dent depth greater than 0 and at most {MAX_DENT_MM} mm, got {x}"
        ))
    }
}

/// A number within ±`limit`.
fn symmetric(s: &str, limit: f64, unit: &str) -> Result<f64, String> {
    within(number(s)?, -limit, limit, unit)
}

/// An angle in degrees within ±360.
pub fn angle_deg(s: &str) -> Result<f64, String> {
    symmetric(s, 360.0, " degrees")
}

/// A lead error, mm per inch, within ±1.
pub fn lead_error_mm_per_in(s: &str) -> Result<f64, String> {
    symmetric(s, 1.0, " mm per inch")
}

/// A taper error, mm per m on diameter, within ±100.
pub fn taper_error_mm_per_m(s: &str) -> Result<f64, String> {
    symmetric(s, 100.0, " mm/m")
}

/// A temperature, -50 to 200 °C.
pub fn temperature_c(s: &str) -> Result<f64, String> {
    within(number(s)?, -50.0, 200.0, " °C")
}

fn integer(s: &str) -> Result<u64, String> {
    s.trim()
        .parse::<u64>()
        .map_err(|_| format!("`{s}` is not a whole number of 0 or more"))
}

fn integer_within(s: &str, lo: u64, hi: u64) -> Result<u64, String> {
    let x = integer(s)?;
    if (lo..=hi).contains(&x) {
        Ok(x)
    } else {
        Err(format!("expected {lo} to {hi}, got {x}"))
    }
}

/// A count of at least 1.
pub fn count(s: &str) -> Result<u64, String> {
    integer_within(s, 1, u64::MAX)
}

/// A count of at least 1, as usize.
pub fn count_usize(s: &str) -> Result<usize, String> {
    let x = integer_within(s, 1, usize::MAX as u64)?;
    usize::try_from(x).map_err(|_| format!("{x} is too large"))
}

/// A dark-frame period of `run --dark-every`: at least 2 (1 would leave no lit frame).
pub fn dark_every(s: &str) -> Result<u64, String> {
    integer_within(s, 2, u64::MAX)
}

/// A time in milliseconds, 0 to [`MAX_MILLIS`].
pub fn millis(s: &str) -> Result<u64, String> {
    integer_within(s, 0, MAX_MILLIS)
}

/// A time in milliseconds, 1 to [`MAX_MILLIS`].
pub fn positive_millis(s: &str) -> Result<u64, String> {
    integer_within(s, 1, MAX_MILLIS)
}

/// A retry count, 0 to 100.
pub fn retries(s: &str) -> Result<u32, String> {
    Ok(integer_within(s, 0, 100)? as u32)
}

/// A delay or strobe length of the controller, 0 to [`MAX_PROTOCOL_US`] µs (hw/PROTOCOL.md).
pub fn protocol_us(s: &str) -> Result<u32, String> {
    Ok(integer_within(s, 0, MAX_PROTOCOL_US as u64)? as u32)
}

/// A pulse or strobe length of the controller, 1 to [`MAX_PROTOCOL_US`] µs (hw/PROTOCOL.md).
pub fn positive_protocol_us(s: &str) -> Result<u32, String> {
    Ok(integer_within(s, 1, MAX_PROTOCOL_US as u64)? as u32)
}

/// A laser power, 0 to 1000 permille (hw/PROTOCOL.md).
pub fn permille(s: &str) -> Result<u16, String> {
    Ok(integer_within(s, 0, 1000)? as u16)
}

/// A controller watchdog time, 10 to 60000 ms (u16 on the wire).
pub fn watchdog_ms(s: &str) -> Result<u16, String> {
    Ok(integer_within(s, 10, 60_000)? as u16)
}

/// A number of sweep intervals, 1 to 10000.
pub fn steps(s: &str) -> Result<u32, String> {
    Ok(integer_within(s, 1, 10_000)? as u32)
}

/// A pixel bit depth: 8, 12 or 16.
pub fn bit_depth(s: &str) -> Result<u8, String> {
    match integer(s)? {
        d @ (8 | 12 | 16) => Ok(d as u8),
        d => Err(format!("expected 8, 12 or 16, got {d}")),
    }
}

/// A string that is not empty nor only blanks.
pub fn non_empty_string(s: &str) -> Result<String, String> {
    if s.trim().is_empty() {
        Err("expected a value, got an empty string".into())
    } else {
        Ok(s.to_string())
    }
}

/// A path that is not empty.
pub fn non_empty_path(s: &str) -> Result<PathBuf, String> {
    if s.trim().is_empty() {
        Err("expected a path, got an empty string".into())
    } else {
        Ok(PathBuf::from(s))
    }
}

/// A controller serial number: 1 to [`MAX_SERIAL_LEN`] printable ASCII bytes (hw/PROTOCOL.md).
pub fn serial_number(s: &str) -> Result<String, String> {
    if s.is_empty() || s.len() > MAX_SERIAL_LEN || !s.bytes().all(|b| b.is_ascii_graphic()) {
        return Err(format!(
            "expected 1 to {MAX_SERIAL_LEN} printable ASCII characters, got {s:?}"
        ));
    }
    Ok(s.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn non_finite_numbers_are_refused() {
        for s in ["NaN", "nan", "inf", "-inf", "infinity", "1e309", "x", ""] {
            assert!(finite_f64(s).is_err(), "{s}");
            assert!(duration_s(s).is_err(), "{s}");
            assert!(fps(s).is_err(), "{s}");
        }
        assert_eq!(finite_f64("-2.5"), Ok(-2.5));
    }

    #[test]
    fn ranges_are_enforced() {
        assert!(fps("0").is_err());
        assert!(fps("1e-300").is_err());
        assert_eq!(fps("200"), Ok(200.0));
        assert!(duration_s("1e300").is_err());
        assert!(duration_s("-1").is_err());
        assert_eq!(duration_s("3"), Ok(3.0));
        assert!(exposure_us("-100").is_err());
        assert!(exposure_us("0").is_err());
        assert!(gain_db("inf").is_err());
        assert!(height_error_mm("-100").is_err());
        assert_eq!(height_error_mm("-0.15"), Ok(-0.15));
        assert!(dent_mm("NaN").is_err());
        assert!(probability("1.5").is_err());
        assert_eq!(probability("0.01"), Ok(0.01));
        assert!(protocol_us("1000001").is_err());
        assert_eq!(protocol_us("1000000"), Ok(1_000_000));
        assert!(positive_protocol_us("0").is_err());
        assert!(count("0").is_err());
        assert!(bit_depth("7").is_err());
        assert_eq!(bit_depth("12"), Ok(12));
        assert!(permille("1001").is_err());
    }

    #[test]
    fn strings_are_checked() {
        assert!(non_empty_string("").is_err());
        assert!(non_empty_string("  ").is_err());
        assert!(non_empty_path("").is_err());
        assert!(serial_number("").is_err());
        assert!(serial_number("12345678901234567").is_err());
        assert!(serial_number("TG 1").is_err());
        assert_eq!(serial_number("TG-EMU-0001"), Ok("TG-EMU-0001".into()));
    }
}
