//! UTC time stamps as fixed-width RFC 3339 text (`2026-12-18T17:50:00.000Z`), so that text order
//! is time order in the database.

use std::time::{Duration, SystemTime, UNIX_EPOCH};

/// Now, as a store time stamp.
pub fn now() -> String {
    format_system(SystemTime::now())
}

/// A system time as a store time stamp.
pub fn format_system(t: SystemTime) -> String {
    let ms = match t.duration_since(UNIX_EPOCH) {
        Ok(d) => d.as_millis() as i64,
        Err(e) => -(e.duration().as_millis() as i64),
    };
    format_ms(ms)
}

/// Milliseconds since the Unix epoch as a store time stamp.
pub fn format_ms(ms: i64) -> String {
    let secs = ms.div_euclid(1000);
    let milli = ms.rem_euclid(1000);
    let days = secs.div_euclid(86_400);
    let sod = secs.rem_euclid(86_400);
    let (y, m, d) = civil_from_days(days);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}.{milli:03}Z",
        sod / 3600,
        (sod / 60) % 60,
        sod % 60
    )
}

/// Parses `YYYY-MM-DD`, `YYYY-MM-DDTHH:MM[:SS[.fff]]` with an optional `Z` (UTC) into
/// milliseconds since the epoch; `None` if it is not such a time.
pub fn parse_ms(text: &str) -> Option<i64> {
    let t = text.trim().trim_end_matches('Z');
    let (date, clock) = match t.split_once(['T', ' ']) {
        Some((d, c)) => (d, Some(c)),
        None => (t, None),
    };
    let mut dp = date.split('-');
    let y: i64 = dp.next()?.parse().ok()?;
    let m: u32 = dp.next()?.parse().ok()?;
    let d: u32 = dp.next()?.parse().ok()?;
    if dp.next().is_some() || !(1..=12).contains(&m) || !(1..=31).contains(&d) {
        return None;
    }
    let mut ms = days_from_civil(y, m, d) * 86_400_000;
    if let Some(c) = clock {
        let mut cp = c.split(':');
        let h: i64 = cp.next()?.parse().ok()?;
        let mi: i64 = cp.next()?.parse().ok()?;
        let s: f64 = match cp.next() {
            Some(s) => s.parse().ok()?,
            None => 0.0,
        };
        if cp.next().is_some()
            || !(0..24).contains(&h)
            || !(0..60).contains(&mi)
            || !(0.0..61.0).contains(&s)
        {
            return None;
        }
        ms += h * 3_600_000 + mi * 60_000 + (s * 1000.0).round() as i64;
    }
    Some(ms)
}

/// Normalises a user's time (`--since`) to a store time stamp; `None` if it is not a time.
pub fn normalise(text: &str) -> Option<String> {
    parse_ms(text).map(format_ms)
}

/// A store time stamp plus a duration.
pub fn plus(stamp: &str, d: Duration) -> Option<String> {
    parse_ms(stamp).map(|ms| format_ms(ms + d.as_millis() as i64))
}

/// Howard Hinnant's days-to-civil.
fn civil_from_days(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let y = yoe + era * 400;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    (if m <= 2 { y + 1 } else { y }, m, d)
}

/// Howard Hinnant's civil-to-days.
fn days_from_civil(y: i64, m: u32, d: u32) -> i64 {
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y.rem_euclid(400);
    let m = m as i64;
    let doy = (153 * (if m > 2 { m - 3 } else { m + 9 }) + 2) / 5 + d as i64 - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_and_orders() {
        assert_eq!(format_ms(0), "1970-01-01T00:00:00.000Z");
        let ms = parse_ms("2026-12-18T17:50:01.250Z").expect("time");
        assert_eq!(format_ms(ms), "2026-12-18T17:50:01.250Z");
        assert_eq!(
            normalise("2024-02-29").as_deref(),
            Some("2024-02-29T00:00:00.000Z")
        );
        assert!(parse_ms("2026-13-01").is_none());
        assert!(parse_ms("yesterday").is_none());
        assert_eq!(
            plus("2026-12-31T23:00:00.000Z", Duration::from_secs(7200)).as_deref(),
            Some("2027-01-01T01:00:00.000Z")
        );
    }
}
