//! The report of one inspected connection, as a QA engineer files it (docs/report.md): the
//! traceability header, the verdict per element (failing elements first, PASS / FAIL in words
//! and a symbol), the plots of a scan and the frame with its detected profiles.
//!
//! Pure: [`ReportData`] is plain data the app layer fills from the store; [`html::render`]
//! makes a self-contained HTML page from an embedded `minijinja` template and [`pdf::render`]
//! a PDF through `typst` (embedded template and fonts), both from the same data.

pub mod html;
pub mod pdf;
pub mod plots;

use serde::Serialize;

/// Errors of rendering a report.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// A plot could not be drawn.
    #[error("drawing the {plot} plot: {reason}")]
    Plot {
        /// Which plot.
        plot: &'static str,
        /// What went wrong.
        reason: String,
    },
    /// The HTML template failed.
    #[error("HTML template: {0}")]
    Html(String),
    /// typst refused the document or the PDF export failed.
    #[error("PDF (typst): {0}")]
    Pdf(String),
    /// The report data could not be serialised for the template.
    #[error("report data: {0}")]
    Data(String),
}

/// Pass, fail or not judged.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    /// Inside its limits.
    Pass,
    /// Outside its limits.
    Fail,
    /// No limits (or the inspection could not be judged as a whole).
    NotJudged,
}

impl Status {
    /// From a stored `pass` flag.
    pub fn of(pass: Option<bool>) -> Status {
        match pass {
            Some(true) => Status::Pass,
            Some(false) => Status::Fail,
            None => Status::NotJudged,
        }
    }

    /// The word and symbol printed: `PASS ✔`, `FAIL ✘`, `not judged`.
    pub fn text(self) -> &'static str {
        match self {
            Status::Pass => "PASS \u{2714}",
            Status::Fail => "FAIL \u{2718}",
            Status::NotJudged => "not judged",
        }
    }

    /// Sort key: failing first, then passing, then not judged.
    fn rank(self) -> u8 {
        match self {
            Status::Fail => 0,
            Status::Pass => 1,
            Status::NotJudged => 2,
        }
    }
}

/// Decimals printed for a value of this unit (mm: 0.1 um; mm/m: 0.001).
pub fn decimals(unit: &str) -> usize {
    if unit == "mm/m" {
        3
    } else {
        4
    }
}

/// A value as the report prints it: fixed decimals for its unit, never `-0`.
pub fn fmt_value(v: f64, unit: &str) -> String {
    if !v.is_finite() {
        return "n/a".into();
    }
    let s = format!("{:.*}", decimals(unit), v);
    if s.starts_with('-') && s[1..].chars().all(|c| c == '0' || c == '.') {
        s[1..].to_string()
    } else {
        s
    }
}

/// A signed value (a margin): `+` before positive ones.
pub fn fmt_signed(v: f64, unit: &str) -> String {
    let s = fmt_value(v, unit);
    if v > 0.0 && s.chars().any(|c| c.is_ascii_digit() && c != '0') {
        format!("+{s}")
    } else {
        s
    }
}

/// One element's row of the verdict table (all numbers already formatted).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ElementRow {
    /// The store's element key, e.g. `lead_1in`.
    pub key: String,
    /// Its name in words.
    pub name: String,
    /// Where along the thread (empty for a summary), e.g. `12.70-38.10 mm`.
    pub place: String,
    /// Unit of the numbers.
    pub unit: String,
    /// Measured value.
    pub value: String,
    /// Nominal (empty where none).
    pub nominal: String,
    /// Lower limit (empty where none).
    pub lower: String,
    /// Upper limit (empty where none).
    pub upper: String,
    /// Margin to the nearer limit, signed (negative: outside), empty where not judged.
    pub margin: String,
    /// Standard uncertainty (empty where unknown).
    pub uncertainty: String,
    /// Pass, fail or not judged.
    pub status: Status,
    /// [`Status::text`].
    pub status_text: String,
}

/// An element result as stored, for [`ElementRow::new`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ElementValues<'a> {
    /// Element key.
    pub key: &'a str,
    /// z range, mm (None for a summary).
    pub z: Option<(f64, f64)>,
    /// Value.
    pub value: f64,
    /// Nominal.
    pub nominal: Option<f64>,
    /// Lower limit.
    pub lower: Option<f64>,
    /// Upper limit.
    pub upper: Option<f64>,
    /// Margins to the lower and upper limit (positive inside).
    pub margins: (Option<f64>, Option<f64>),
    /// Standard uncertainty.
    pub uncertainty: Option<f64>,
    /// Pass flag.
    pub pass: Option<bool>,
}

/// Name in words and unit of a store element key.
pub fn element_name(key: &str, summary: bool) -> (&'static str, &'static str) {
    match (key, summary) {
        ("lead_1in", true) => ("Lead error, worst 1 in", "mm"),
        ("lead_1in", false) => ("Lead error over 1 in", "mm"),
        ("cumulative_lead", _) => ("Cumulative lead error", "mm"),
        ("taper", _) => ("Taper on diameter", "mm/m"),
        ("taper_1in", true) => ("Taper, worst 1 in interval", "mm/m"),
        ("taper_1in", false) => ("Taper over 1 in", "mm/m"),
        ("thread_height", true) => ("Thread height, worst tooth", "mm"),
        ("thread_height", false) => ("Thread height of a tooth", "mm"),
        ("pitch_diameter", true) => ("Pitch diameter, mean", "mm"),
        ("pitch_diameter", false) => ("Pitch diameter", "mm"),
        ("ovality", _) => ("Ovality", "mm"),
        _ => ("Other element", "mm"),
    }
}

impl ElementRow {
    /// A row from stored values.
    pub fn new(v: &ElementValues<'_>) -> ElementRow {
        let (name, unit) = element_name(v.key, v.z.is_none());
        let opt = |x: Option<f64>| x.map(|x| fmt_value(x, unit)).unwrap_or_default();
        let margin = match v.margins {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        };
        let status = Status::of(v.pass);
        ElementRow {
            key: v.key.to_string(),
            name: name.to_string(),
            place: match v.z {
                Some((a, b)) if (a - b).abs() < 1e-9 => format!("z {a:.2} mm"),
                Some((a, b)) => format!("z {a:.2}-{b:.2} mm"),
                None => String::new(),
            },
            unit: unit.to_string(),
            value: fmt_value(v.value, unit),
            nominal: opt(v.nominal),
            lower: opt(v.lower),
            upper: opt(v.upper),
            margin: margin.map(|m| fmt_signed(m, unit)).unwrap_or_default(),
            uncertainty: opt(v.uncertainty),
            status,
            status_text: status.text().to_string(),
        }
    }
}

/// Sorts rows failing first, then passing, then not judged; stable within each group.
pub fn failing_first(rows: &mut [ElementRow]) {
    rows.sort_by_key(|r| r.status.rank());
}

/// A label and its value in the traceability header.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Field {
    /// Label.
    pub label: String,
    /// Value (`-` where not known).
    pub value: String,
}

impl Field {
    /// A field; an empty value prints as `-`.
    pub fn new(label: &str, value: impl Into<String>) -> Field {
        let value = value.into();
        Field {
            label: label.to_string(),
            value: if value.trim().is_empty() {
                "-".into()
            } else {
                value
            },
        }
    }
}

/// A tolerance band, absolute (same unit as the values).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Band {
    /// Lower limit.
    pub lower: f64,
    /// Upper limit.
    pub upper: f64,
}

/// A value over an axial window.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Window {
    /// Start, mm.
    pub z_from_mm: f64,
    /// End, mm.
    pub z_to_mm: f64,
    /// Value.
    pub value: f64,
}

/// The series of a scanned connection the plots draw (z in mm from the box face).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ScanSeries {
    /// Nominal pitch, mm.
    pub pitch_mm: f64,
    /// Sliding 1 in lead error per full-crest tooth, at the window's centre: (z, mm).
    pub lead_per_tooth: Vec<[f64; 2]>,
    /// The stepped 1 in lead windows judged.
    pub lead_windows: Vec<Window>,
    /// Tolerance of the 1 in lead error, mm.
    pub lead_band: Band,
    /// Each full-crest tooth's departure from the nominal helix through the first: (z, mm).
    pub cumulative: Vec<[f64; 2]>,
    /// Tolerance of the cumulative lead error, mm.
    pub cumulative_band: Band,
    /// Cumulative lead error over the full-crest length, mm (None where not measured).
    pub cumulative_lead_error_mm: Option<f64>,
    /// Pitch diameter along z (combined): (z, mm).
    pub pitch_diameter: Vec<[f64; 2]>,
    /// Pitch diameter of each section at each position: (z, mm), section 0 and section 1.
    pub section_pd: [Vec<[f64; 2]>; 2],
    /// Measured taper on diameter, mm/m (None where not measured).
    pub taper_mm_per_m: Option<f64>,
    /// Nominal taper, mm/m.
    pub taper_nominal_mm_per_m: f64,
    /// Taper tolerance, absolute mm/m.
    pub taper_band: Band,
    /// Thread height per tooth: (z, mm).
    pub heights: Vec<[f64; 2]>,
    /// Nominal thread height, mm.
    pub height_nominal_mm: f64,
    /// Thread height tolerance, absolute mm.
    pub height_band: Band,
    /// The full-crest threads: from, to (mm).
    pub full_crest_mm: [f64; 2],
}

/// One wall (prism face) of the frame shown: the measured profile and the nominal form placed
/// by the wall's fit, radius against z.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct WallPanel {
    /// Prism face 0..3.
    pub face: u8,
    /// Measured points (z, radius), mm.
    pub points: Vec<[f64; 2]>,
    /// The nominal form placed by the fit (z, radius), mm; empty when the wall was not fitted.
    pub form: Vec<[f64; 2]>,
    /// What the fit said, in words (or why there is none).
    pub caption: String,
}

/// The frame shown with its detected laser profiles drawn on it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FrameFigure {
    /// PNG bytes (not serialised: the templates get it as a file or a data URI).
    #[serde(skip)]
    pub png: Vec<u8>,
    /// Caption.
    pub caption: String,
}

/// Everything a report shows, formatted where it is text. Built by the app layer from the
/// stored inspection; rendered by [`html::render`] and [`pdf::render`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReportData {
    /// Title line.
    pub title: String,
    /// The inspection's UUID.
    pub inspection: String,
    /// The verdict of the inspection.
    pub verdict: Status,
    /// The verdict in words and symbol, e.g. `FAIL ✘` (`INCOMPLETE` for an incomplete one).
    pub verdict_text: String,
    /// The disposition in force, in words (`none given` where none).
    pub disposition: String,
    /// Traceability: the joint and what the inspection was made with, label by label.
    pub trace: Vec<Field>,
    /// Supersession, override, admission and the connection's own notes.
    pub notes: Vec<String>,
    /// The verdict per element (summaries), failing first.
    pub elements: Vec<ElementRow>,
    /// Windows, teeth and sections that fail, failing first (at most [`MAX_DETAIL_ROWS`]).
    pub details: Vec<ElementRow>,
    /// Judged windows / teeth in all, and how many fail.
    pub details_judged: usize,
    /// See [`ReportData::details_judged`].
    pub details_failed: usize,
    /// Figures of a single capture (frames measured, pitch...), label by label.
    pub capture_figures: Vec<Field>,
    /// The scanned connection's series, or None for a single capture.
    pub scan: Option<ScanSeries>,
    /// Why the scan plots are missing (e.g. `not a scan`).
    pub scan_note: Option<String>,
    /// The four walls of the frame shown.
    pub walls: Vec<WallPanel>,
    /// The frame with its detected profiles.
    pub frame: Option<FrameFigure>,
    /// Why the frame and walls are missing or may differ (capture gone, changed).
    pub frame_note: Option<String>,
    /// When the report was made (UTC) and by which software.
    pub generated: String,
}

/// Most failing windows/teeth listed in the details table.
pub const MAX_DETAIL_ROWS: usize = 40;

/// The plots of a report as SVG text, each None where its data is missing.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct Plots {
    /// Lead error per tooth with the 1 in windows and the tolerance band.
    pub lead: Option<String>,
    /// Cumulative lead.
    pub cumulative: Option<String>,
    /// Pitch diameter along z with the fitted taper and its tolerance.
    pub pitch_diameter: Option<String>,
    /// Thread height per tooth.
    pub height: Option<String>,
    /// The four wall profiles over the nominal form.
    pub walls: Option<String>,
}

/// Draws every plot the data allows.
pub fn plots(d: &ReportData) -> Result<Plots, ReportError> {
    let mut p = Plots::default();
    if let Some(s) = &d.scan {
        p.lead = Some(plots::lead(s)?);
        p.cumulative = Some(plots::cumulative(s)?);
        p.pitch_diameter = Some(plots::pitch_diameter(s)?);
        p.height = Some(plots::height(s)?);
    }
    if !d.walls.is_empty() {
        p.walls = Some(plots::walls(&d.walls)?);
    }
    Ok(p)
}
