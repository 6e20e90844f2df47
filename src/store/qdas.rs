//! The inspections as a Q-DAS ASCII transfer file (AQDEF, `.dfq`) for SPC tools: one part
//! per thread form, one characteristic per summary element (the elements `spc` charts), one
//! value set per current inspection in time order, in the keyed (K-field) notation. The keys
//! written and where they are defined: docs/store.md, "Q-DAS export".

use super::spc::ELEMENTS;
use super::{time, StoredInspection};

/// Line ending of an AQDEF file.
pub const LINE_END: &str = "\r\n";

/// Length of the user-defined text fields K0054..K0060 (characters).
pub const USER_FIELD_LEN: usize = 30;

/// Errors of the Q-DAS export.
#[derive(Debug, thiserror::Error)]
pub enum QdasError {
    /// Nothing to export.
    #[error("no current inspection with a summary value of {0}")]
    Empty(String),
    /// A store time stamp that is not one.
    #[error("inspection {uuid}: start time {time:?} is not a UTC time stamp")]
    BadTime {
        /// The inspection.
        uuid: String,
        /// Its start time.
        time: String,
    },
}

/// The unit of an element's values.
pub fn unit(element: &str) -> &'static str {
    if element == "taper" {
        "mm/m"
    } else {
        "mm"
    }
}

/// Decimal places an element's values are shown with (K2022).
pub fn decimal_places(element: &str) -> u32 {
    if element == "taper" {
        3
    } else {
        4
    }
}

/// The characteristic description (K2002) of an element.
pub fn description(element: &str) -> &'static str {
    match element {
        "lead_1in" => "lead over 1 in",
        "cumulative_lead" => "cumulative lead",
        "taper" => "taper",
        "thread_height" => "thread height",
        "pitch_diameter" => "pitch diameter",
        _ => "element",
    }
}

/// A store time stamp (`2026-12-18T17:50:00.000Z`) as an AQDEF date/time
/// (`18.12.2026/17:50:00`, UTC); `None` if it is not a time stamp.
pub fn aqdef_time(stamp: &str) -> Option<String> {
    let t = time::format_ms(time::parse_ms(stamp)?);
    // Fixed width: YYYY-MM-DDTHH:MM:SS.fffZ
    let (y, mo, d, hms) = (t.get(0..4)?, t.get(5..7)?, t.get(8..10)?, t.get(11..19)?);
    Some(format!("{d}.{mo}.{y}/{hms}"))
}

/// A text field value: one line, no control characters, at most `max` characters.
fn text(s: &str, max: usize) -> String {
    s.chars()
        .map(|c| if c.is_control() { ' ' } else { c })
        .take(max)
        .collect::<String>()
        .trim()
        .to_string()
}

/// An inspection's summary value of `element`, with its nominal and limits.
fn summary<'a>(s: &'a StoredInspection, element: &str) -> Option<&'a super::ElementRecord> {
    s.record.elements.iter().find(|e| {
        e.element == element && e.position.is_none() && e.section.is_none() && e.z_from_mm.is_none()
    })
}

/// The current inspections of `list` as a `.dfq` text: superseded ones left out, oldest first;
/// `elements` the characteristics (default: all of [`ELEMENTS`] that occur). An element an
/// inspection lacks is left out of its value set. Returns the text and the number of
/// inspections (value sets) in it.
pub fn dfq(
    list: &[StoredInspection],
    elements: Option<&[&str]>,
) -> Result<(String, usize), QdasError> {
    let wanted: Vec<&str> = elements.map(|e| e.to_vec()).unwrap_or(ELEMENTS.to_vec());
    let mut current: Vec<&StoredInspection> = list
        .iter()
        .filter(|s| s.superseded_by.is_none())
        .filter(|s| wanted.iter().any(|e| summary(s, e).is_some()))
        .collect();
    current.sort_by(|a, b| {
        (a.record.started_at.as_str(), a.recorded_at.as_str())
            .cmp(&(b.record.started_at.as_str(), b.recorded_at.as_str()))
    });
    if current.is_empty() {
        return Err(QdasError::Empty(wanted.join(", ")));
    }
    // Parts (thread forms) in order of first appearance; per part the elements that occur,
    // with the nominal and limits of the part's latest inspection that has the element.
    struct Char<'a> {
        element: &'a str,
        nominal: Option<f64>,
        lower: Option<f64>,
        upper: Option<f64>,
    }
    let mut parts: Vec<(&str, &str, Vec<Char>)> = Vec::new();
    for s in &current {
        let form = s.record.thread_form.as_str();
        if !parts.iter().any(|p| p.0 == form) {
            parts.push((form, s.record.spec_edition.as_str(), Vec::new()));
        }
    }
    for (form, _, chars) in parts.iter_mut() {
        for e in &wanted {
            let latest = current
                .iter()
                .rev()
                .filter(|s| s.record.thread_form == *form)
                .find_map(|s| summary(s, e));
            if let Some(r) = latest {
                chars.push(Char {
                    element: e,
                    nominal: r.nominal,
                    lower: r.lower,
                    upper: r.upper,
                });
            }
        }
    }
    let total: usize = parts.iter().map(|p| p.2.len()).sum();
    let mut out = String::new();
    let mut line = |k: &str, i: usize, v: &str| {
        out.push_str(&format!("{k}/{i} {v}{LINE_END}"));
    };
    let mut head = String::new();
    head.push_str(&format!("K0100 {total}{LINE_END}"));
    // Characteristic numbers (the /i of K2xxx and K0001) run over all parts.
    let mut index: Vec<(&str, &str, usize)> = Vec::new();
    let mut n = 0;
    for (p, (form, edition, chars)) in parts.iter().enumerate() {
        line("K1001", p + 1, &text(form, 30));
        line("K1002", p + 1, &text(&format!("{form} ({edition})"), 80));
        for c in chars {
            n += 1;
            index.push((form, c.element, n));
            line("K2001", n, c.element);
            line("K2002", n, description(c.element));
            if let Some(v) = c.nominal {
                line("K2101", n, &format!("{v}"));
            }
            if let Some(v) = c.lower {
                line("K2110", n, &format!("{v}"));
            }
            if let Some(v) = c.upper {
                line("K2111", n, &format!("{v}"));
            }
            line("K2142", n, unit(c.element));
            line("K2022", n, &decimal_places(c.element).to_string());
        }
    }
    for s in &current {
        let r = &s.record;
        let when = aqdef_time(&r.started_at).ok_or_else(|| QdasError::BadTime {
            uuid: r.uuid.clone(),
            time: r.started_at.clone(),
        })?;
        for (form, element, i) in &index {
            if *form != r.thread_form {
                continue;
            }
            if let Some(e) = summary(s, element) {
                line("K0001", *i, &format!("{}", e.value));
                line("K0002", *i, "0");
            }
        }
        line("K0004", 0, &when);
        if let Some(h) = &r.joint.heat_lot {
            line("K0006", 0, &text(h, 14));
        }
        line("K0009", 0, &text(&r.uuid, 255));
        line("K0014", 0, &text(&r.joint.pipe_number, 40));
        line("K0054", 0, &text(&r.operator, USER_FIELD_LEN));
        line("K0055", 0, &text(&r.rig, USER_FIELD_LEN));
        line("K0056", 0, &text(&r.calibration_id, USER_FIELD_LEN));
    }
    head.push_str(&out);
    Ok((head, current.len()))
}
