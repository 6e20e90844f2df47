//! `report ID --out FILE.pdf|FILE.html`: the report of one stored inspection (docs/report.md).
//! Loads the inspection from the store, builds the report's data ([`report_data`]) from its
//! record, elements and summary (a scan's `connection` for the plots), re-measures one frame of
//! the capture for the wall profiles and the frame figure when the capture is still there, and
//! writes the HTML or PDF atomically; an existing file is replaced only with `force`.

use crate::app::inspect::{sha256_file, DEFAULT_BUSY, SOFTWARE_VERSION};
use crate::app::measure::thread_nominal;
use crate::app::scan::ConnectionReport;
use crate::base::{Calibration, FrameImage, LaserState};
use crate::capture::Capture;
use crate::report::plots::FACE_COLOURS;
use crate::report::{
    failing_first, fmt_value, Band, ElementRow, ElementValues, Field, FrameFigure, ReportData,
    ReportError, ScanSeries, Status, WallPanel, Window, MAX_DETAIL_ROWS,
};
use crate::store::{
    time, CalibrationRecord, ElementRecord, Store, StoreError, StoredInspection, Verdict,
    VerificationRecord,
};
use crate::thread::params::{FormKind, ThreadNominal, WallFit};
use crate::vision::pipeline::{FrameView, Pipeline, PipelineOptions};
use image::{Rgb, RgbImage};
use serde::Serialize;
use std::path::{Path, PathBuf};

/// One inch, mm.
const INCH_MM: f64 = 25.4;
/// Frames wider than this are shown at half scale (or less) in the report.
const FRAME_MAX_WIDTH_PX: u32 = 960;
/// Most profile points drawn per wall.
const MAX_WALL_POINTS: usize = 900;

/// Errors of `report`.
#[derive(Debug, thiserror::Error)]
pub enum ReportAppError {
    /// `--out` names neither a PDF nor an HTML file.
    #[error("--out {0}: expected a file name ending in .pdf or .html")]
    Extension(PathBuf),
    /// `--out` exists and `--force` was not given.
    #[error("--out {0} exists (use --force to replace it); it was left as it is")]
    Exists(PathBuf),
    /// The database file does not exist (a report never creates one).
    #[error("database {0} does not exist")]
    NoDatabase(PathBuf),
    /// The store.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// Rendering.
    #[error(transparent)]
    Render(#[from] ReportError),
    /// Writing the report.
    #[error("cannot write {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
}

/// The format of a report, from its file name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ReportFormat {
    /// A self-contained HTML page.
    Html,
    /// A PDF.
    Pdf,
}

impl ReportFormat {
    /// `.pdf` or `.html`/`.htm` (any case).
    pub fn of(path: &Path) -> Result<ReportFormat, ReportAppError> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        match ext.as_deref() {
            Some("pdf") => Ok(ReportFormat::Pdf),
            Some("html" | "htm") => Ok(ReportFormat::Html),
            _ => Err(ReportAppError::Extension(path.to_path_buf())),
        }
    }
}

/// Options of `report`.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportOptions {
    /// The database.
    pub db: PathBuf,
    /// The inspection: its UUID or a unique prefix (4+ characters).
    pub id: String,
    /// The report file (`.pdf` or `.html`).
    pub out: PathBuf,
    /// Replace an existing file.
    pub force: bool,
}

/// What `report` wrote.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReportOutcome {
    /// [`crate::app::output::OUTPUT_FORMAT_VERSION`].
    pub format_version: u32,
    /// The inspection's UUID.
    pub inspection: String,
    /// The file written.
    pub out: String,
    /// Its format.
    pub format: ReportFormat,
    /// Its size, bytes.
    pub bytes: usize,
    /// The inspection's verdict.
    pub verdict: Verdict,
    /// True when the frame and wall profiles are in the report (the capture was there).
    pub frame_shown: bool,
    /// True when the scan plots are in the report.
    pub scan_plots: bool,
    /// Why something is missing, if anything.
    pub notes: Vec<String>,
}

/// Writes the report of one stored inspection.
pub fn report(opts: &ReportOptions) -> Result<ReportOutcome, ReportAppError> {
    let format = ReportFormat::of(&opts.out)?;
    if opts.out.exists() && !opts.force {
        return Err(ReportAppError::Exists(opts.out.clone()));
    }
    let r = render(&opts.db, &opts.id, format)?;
    crate::base::fs::write_atomic(&opts.out, &r.bytes).map_err(|source| ReportAppError::Io {
        path: opts.out.clone(),
        source,
    })?;
    Ok(ReportOutcome {
        format_version: crate::app::output::format_version(),
        inspection: r.uuid,
        out: opts.out.display().to_string(),
        format,
        bytes: r.bytes.len(),
        verdict: r.verdict,
        frame_shown: r.frame_shown,
        scan_plots: r.scan_plots,
        notes: r.notes,
    })
}

/// A report rendered in memory (`report` writes it; the operator station serves it).
#[derive(Debug, Clone, PartialEq)]
pub struct Rendered {
    /// The inspection's UUID.
    pub uuid: String,
    /// The file's bytes.
    pub bytes: Vec<u8>,
    /// Its verdict.
    pub verdict: crate::store::Verdict,
    /// True if a frame with its profiles is shown.
    pub frame_shown: bool,
    /// True if the scan plots are drawn.
    pub scan_plots: bool,
    /// What could not be shown, and why.
    pub notes: Vec<String>,
}

/// Renders the report of inspection `id` (a UUID or a unique prefix) of the store `db`; the
/// database is never created.
pub fn render(db: &Path, id: &str, format: ReportFormat) -> Result<Rendered, ReportAppError> {
    if !db.exists() {
        return Err(ReportAppError::NoDatabase(db.to_path_buf()));
    }
    let store = Store::open(db, DEFAULT_BUSY)?;
    let uuid = store.resolve(id)?;
    let stored = store
        .inspection(&uuid)?
        .ok_or_else(|| StoreError::NotFound(format!("no inspection {id}")))?;
    let rec = &stored.record;
    let calibration = store.calibration(&rec.calibration_id)?;
    let verification = match rec.verification_id {
        Some(vid) => store
            .latest_verification(&rec.rig, &rec.started_at)?
            .filter(|v| v.id == vid),
        None => None,
    };
    let data = report_data(&stored, calibration.as_ref(), verification.as_ref());
    let bytes = match format {
        ReportFormat::Html => crate::report::html::render(&data)?.into_bytes(),
        ReportFormat::Pdf => crate::report::pdf::render(&data)?,
    };
    let notes = data
        .scan_note
        .iter()
        .chain(data.frame_note.iter())
        .cloned()
        .collect();
    Ok(Rendered {
        uuid,
        bytes,
        verdict: rec.verdict,
        frame_shown: data.frame.is_some(),
        scan_plots: data.scan.is_some(),
        notes,
    })
}

fn or_dash(v: &Option<String>) -> String {
    v.clone().unwrap_or_default()
}

/// The report's data of a stored inspection (the calibration and verification as the store
/// holds them, if it does). Never fails: what cannot be shown is said in the report.
pub fn report_data(
    s: &StoredInspection,
    calibration: Option<&CalibrationRecord>,
    verification: Option<&VerificationRecord>,
) -> ReportData {
    let r = &s.record;
    let j = &r.joint;
    let mut notes = Vec::new();
    let end = match &r.side {
        Some(side) => format!("{}, {side} side", r.end),
        None => r.end.clone(),
    };
    let verification_text = match (r.verification_id, verification) {
        (_, Some(v)) => format!(
            "{} (certificate {}): {} at {}{}",
            v.standard_serial,
            v.certificate,
            if v.pass { "pass" } else { "fail" },
            v.at,
            v.by.as_ref()
                .map(|b| format!(" by {b}"))
                .unwrap_or_default()
        ),
        (Some(id), None) => format!("verification #{id} (not found in this store)"),
        (None, None) => "none in force".into(),
    };
    let mut trace = vec![
        Field::new("Joint (pipe no.)", j.pipe_number.clone()),
        Field::new("End", end),
        Field::new("Heat / lot", or_dash(&j.heat_lot)),
        Field::new("Order", or_dash(&j.order)),
        Field::new("Size", or_dash(&j.size)),
        Field::new("Weight", or_dash(&j.weight)),
        Field::new("Grade", or_dash(&j.grade)),
        Field::new("Connection type", or_dash(&j.connection_type)),
        Field::new("Thread form", r.thread_form.clone()),
        Field::new("Rig", r.rig.clone()),
        Field::new("Operator", r.operator.clone()),
        Field::new("Recorded (UTC)", s.recorded_at.clone()),
        Field::new("Started (UTC)", r.started_at.clone()),
        Field::new("Finished (UTC)", r.finished_at.clone()),
        Field::new("Software version", r.software_version.clone()),
    ];
    match calibration {
        Some(c) => {
            trace.push(Field::new("Calibration date", c.calibrated_at.clone()));
            trace.push(Field::new("Calibration valid until", c.valid_until.clone()));
            trace.push(Field::new("Calibration approved by", c.approved_by.clone()));
        }
        None => trace.push(Field::new(
            "Calibration date",
            "not registered in this store",
        )),
    }
    trace.extend([
        Field::new("Verification", verification_text),
        Field::new("Specification", r.spec_edition.clone()),
        Field::new("Calibration id (sha256)", r.calibration_id.clone()),
        Field::new("Tolerance set (sha256)", r.tolerance_hash.clone()),
        Field::new("Inspection (UUID)", r.uuid.clone()),
        Field::new("Capture directory", r.capture_dir.clone()),
        Field::new("Manifest sha256", r.manifest_sha256.clone()),
    ]);
    if let Some(old) = &r.supersedes {
        notes.push(format!(
            "This inspection supersedes {old}: {}",
            r.correction_reason.as_deref().unwrap_or("no reason given")
        ));
    }
    if let Some(new) = &s.superseded_by {
        notes.push(format!(
            "SUPERSEDED by {new}: this record is not the current one for the joint"
        ));
    }
    if let Some(o) = &r.override_reason {
        notes.push(format!(
            "Recorded despite the admission check, by override: {o}"
        ));
    }
    if let Some(a) = &r.admission_note {
        notes.push(format!("Admission check: {a}"));
    }
    let said = |d: &crate::app::inspect::DispositionRecord| {
        format!(
            "{} by {} at {}{}",
            d.disposition.as_str(),
            d.by,
            d.at,
            d.reason
                .as_ref()
                .map(|r| format!(" ({r})"))
                .unwrap_or_default()
        )
    };
    if s.dispositions.len() > 1 {
        for d in &s.dispositions[..s.dispositions.len() - 1] {
            notes.push(format!("Earlier disposition: {}", said(d)));
        }
    }
    let disposition = match s.dispositions.last() {
        Some(d) => said(d),
        None => "none given".into(),
    };

    // Elements: summaries in the verdict table, judged windows/teeth in the details.
    let row = |e: &ElementRecord| {
        ElementRow::new(&ElementValues {
            key: &e.element,
            z: e.z_from_mm.map(|a| (a, e.z_to_mm.unwrap_or(a))),
            value: e.value,
            nominal: e.nominal,
            lower: e.lower,
            upper: e.upper,
            margins: (e.margin_low, e.margin_high),
            uncertainty: e.uncertainty,
            pass: e.pass,
        })
    };
    let mut elements: Vec<ElementRow> = r
        .elements
        .iter()
        .filter(|e| e.z_from_mm.is_none() && e.position.is_none())
        .map(row)
        .collect();
    failing_first(&mut elements);
    let judged: Vec<&ElementRecord> = r
        .elements
        .iter()
        .filter(|e| e.z_from_mm.is_some() && e.position.is_none() && e.pass.is_some())
        .collect();
    let failed: Vec<ElementRow> = judged
        .iter()
        .filter(|e| e.pass == Some(false))
        .map(|e| row(e))
        .collect();
    let details_failed = failed.len();
    let details: Vec<ElementRow> = failed.into_iter().take(MAX_DETAIL_ROWS).collect();

    // The summary: a scan's connection for the plots, a capture's figures.
    let summary: Option<serde_json::Value> = match r.summary_json.as_deref() {
        Some(text) => match serde_json::from_str(text) {
            Ok(v) => Some(v),
            Err(e) => {
                notes.push(format!(
                    "The stored summary could not be read ({e}): no plots"
                ));
                None
            }
        },
        None => None,
    };
    let connection: Option<ConnectionReport> =
        match summary.as_ref().and_then(|v| v.get("connection")) {
            Some(c) if !c.is_null() => match serde_json::from_value(c.clone()) {
                Ok(c) => Some(c),
                Err(e) => {
                    notes.push(format!(
                        "The stored summary's connection could not be read ({e}): no scan plots"
                    ));
                    None
                }
            },
            _ => None,
        };
    let nominal = match thread_nominal(&r.thread_form) {
        Ok(n) => Some(n),
        Err(e) => {
            notes.push(format!("{e}: no tolerance bands"));
            None
        }
    };
    let mut scan_note = None;
    let scan = match (&connection, &nominal) {
        (Some(c), Some(n)) => Some(scan_series(c, n)),
        (Some(_), None) => {
            scan_note = Some("the thread form is unknown to this build".to_string());
            None
        }
        (None, _) => {
            scan_note = Some(
                "not a scan (a single capture has no per-tooth series; scan the connection for these plots)"
                    .to_string(),
            );
            None
        }
    };
    if let Some(c) = &connection {
        let res = &c.result;
        for n in &res.notes {
            notes.push(format!("Connection: {n}"));
        }
        if !res.anomalies.is_empty() {
            let list: Vec<String> = res
                .anomalies
                .iter()
                .map(|a| {
                    format!(
                        "z {:.1} mm at {:.0} deg, {:+.3} mm",
                        a.z_mm, a.azimuth_deg, a.depth_mm
                    )
                })
                .collect();
            notes.push(format!(
                "FAIL \u{2718} anomalies (local departures from the form): {}",
                list.join("; ")
            ));
        }
    }
    let capture_figures = summary
        .as_ref()
        .map(|v| capture_figures(v, connection.as_ref()))
        .unwrap_or_default();

    let figures = match &nominal {
        Some(n) => frame_figures(r, n),
        None => Figures {
            note: Some("the thread form is unknown to this build".into()),
            ..Default::default()
        },
    };
    let (verdict, verdict_text) = match r.verdict {
        Verdict::Pass => (Status::Pass, Status::Pass.text().to_string()),
        Verdict::Fail => (Status::Fail, Status::Fail.text().to_string()),
        Verdict::Incomplete => (Status::NotJudged, "INCOMPLETE \u{2718}".to_string()),
    };
    ReportData {
        title: "Thread inspection report".into(),
        inspection: r.uuid.clone(),
        verdict,
        verdict_text,
        disposition,
        trace,
        notes,
        elements,
        details,
        details_judged: judged.len(),
        details_failed,
        capture_figures,
        scan,
        scan_note,
        walls: figures.walls,
        frame: figures.frame,
        frame_note: figures.note,
        generated: format!(
            "Report made {} by threadgauge {} ({}) from the store's record; values as recorded at the inspection.",
            time::now(),
            env!("CARGO_PKG_VERSION"),
            SOFTWARE_VERSION
        ),
    }
}

/// The plotted series of a scanned connection.
fn scan_series(c: &ConnectionReport, n: &ThreadNominal) -> ScanSeries {
    let r = &c.result;
    let f = &r.figures;
    let p = n.form.pitch_mm;
    let tpi = (INCH_MM / p).round() as i64;
    let (from, to) = (
        f.full_crest_from_mm,
        f.full_crest_from_mm + f.full_crest_length_mm,
    );
    let full: Vec<_> = r
        .teeth
        .iter()
        .filter(|t| t.full_crest && t.z_mm >= from - 1e-6 && t.z_mm <= to + 1e-6)
        .collect();
    let lead_per_tooth = full
        .iter()
        .filter_map(|a| {
            let b = full.iter().find(|t| t.n == a.n + tpi)?;
            Some([0.5 * (a.z_mm + b.z_mm), b.z_mm - a.z_mm - tpi as f64 * p])
        })
        .collect();
    let cumulative = match full.first() {
        Some(first) => full
            .iter()
            .map(|t| [t.z_mm, t.z_mm - first.z_mm - (t.n - first.n) as f64 * p])
            .collect(),
        None => Vec::new(),
    };
    let band = |nominal: f64, t: &crate::thread::params::Tolerance| Band {
        lower: nominal + t.minus,
        upper: nominal + t.plus,
    };
    let h_nom = n.form.thread_height_mm();
    let mut section_pd = [Vec::new(), Vec::new()];
    for o in &r.ovality {
        for (k, d) in o.diameters_mm.iter().enumerate() {
            if d.is_finite() {
                section_pd[k].push([o.z_mm, *d]);
            }
        }
    }
    ScanSeries {
        pitch_mm: p,
        lead_per_tooth,
        lead_windows: f
            .lead_1in
            .iter()
            .map(|w| Window {
                z_from_mm: w.z_from_mm,
                z_to_mm: w.z_to_mm,
                value: w.value,
            })
            .collect(),
        lead_band: band(0.0, &n.lead_per_inch_tol_mm),
        cumulative,
        cumulative_band: band(0.0, &n.lead_cumulative_tol_mm),
        cumulative_lead_error_mm: Some(f.cumulative_lead_error_mm).filter(|v| v.is_finite()),
        pitch_diameter: f
            .pitch_diameter_mm
            .iter()
            .filter(|v| v.value.is_finite())
            .map(|v| [v.z_mm, v.value])
            .collect(),
        section_pd,
        taper_mm_per_m: Some(f.taper_mm_per_m).filter(|v| v.is_finite()),
        taper_nominal_mm_per_m: n.taper_mm_per_m,
        taper_band: band(n.taper_mm_per_m, &n.taper_tol_mm_per_m),
        heights: f
            .thread_height_mm
            .iter()
            .filter(|v| v.value.is_finite())
            .map(|v| [v.z_mm, v.value])
            .collect(),
        height_nominal_mm: h_nom,
        height_band: band(h_nom, &n.height_tol_mm),
        full_crest_mm: [from, to],
    }
}

/// What the summary says of the capture as a whole, label by label.
fn capture_figures(v: &serde_json::Value, c: Option<&ConnectionReport>) -> Vec<Field> {
    let num = |key: &str| v.get(key).and_then(|x| x.as_f64());
    let count = |key: &str| v.get(key).and_then(|x| x.as_u64());
    let mut out = Vec::new();
    if let Some(n) = count("frames") {
        out.push(Field::new("Frames", n.to_string()));
    }
    if let Some(n) = count("frames_measured") {
        out.push(Field::new("Frames measured", n.to_string()));
    }
    if let Some(n) = count("frames_used") {
        out.push(Field::new("Frames combined", n.to_string()));
    }
    if let Some(n) = count("background_frames") {
        out.push(Field::new("Laser-off frames", n.to_string()));
    }
    if let Some(n) = count("calibration_suspect_frames").filter(|n| *n > 0) {
        out.push(Field::new("Calibration suspect in frames", n.to_string()));
    }
    match c {
        None => {
            for (key, label, unit) in [
                ("pitch_mm", "Pitch (combined)", "mm"),
                ("lead_error_per_inch_mm", "Lead error per inch", "mm"),
                ("thread_height_mm", "Thread height (combined)", "mm"),
                ("taper_mm_per_m", "Taper (combined)", "mm/m"),
            ] {
                if let Some(x) = num(key) {
                    out.push(Field::new(label, format!("{} {unit}", fmt_value(x, unit))));
                }
            }
            if let Some(n) = count("teeth") {
                out.push(Field::new("Teeth used", n.to_string()));
            }
            if let Some(rej) = v.get("rejected").and_then(|x| x.as_array()) {
                out.push(Field::new("Frames rejected", rej.len().to_string()));
            }
        }
        Some(c) => {
            let r = &c.result;
            let f = &r.figures;
            out.push(Field::new(
                "Scan positions",
                r.registration.positions.len().to_string(),
            ));
            out.push(Field::new("Teeth stitched", r.teeth.len().to_string()));
            out.push(Field::new(
                "Full-crest threads",
                format!(
                    "z {:.2}-{:.2} mm ({:.2} mm)",
                    f.full_crest_from_mm,
                    f.full_crest_from_mm + f.full_crest_length_mm,
                    f.full_crest_length_mm
                ),
            ));
            out.push(Field::new(
                "Registration RMS",
                format!("{:.1} um", r.registration.rms_um),
            ));
            out.push(Field::new("Anomalies", r.anomalies.len().to_string()));
        }
    }
    out
}

/// The wall profiles and the frame figure, or why they are missing.
#[derive(Default)]
struct Figures {
    walls: Vec<WallPanel>,
    frame: Option<FrameFigure>,
    note: Option<String>,
}

/// Re-measures one frame of the inspection's capture (a scan: the middle position's first
/// laser-on frame) for its four wall profiles and its centrelines drawn on the frame.
fn frame_figures(r: &crate::store::InspectionRecord, nominal: &ThreadNominal) -> Figures {
    let dir = Path::new(&r.capture_dir);
    let gone = |why: String| Figures {
        note: Some(why),
        ..Default::default()
    };
    let manifest = dir.join("manifest.json");
    if !manifest.is_file() {
        return gone(format!(
            "the capture directory {} is gone (no manifest.json there), so the frame and the wall profiles cannot be shown; the recorded values above stand",
            dir.display()
        ));
    }
    let mut note = None;
    match sha256_file(&manifest) {
        Ok(sha) if sha == r.manifest_sha256 => {}
        Ok(sha) => {
            note = Some(format!(
                "the capture's manifest.json has changed since the inspection (sha256 {sha}, recorded {}): the frame shown may not be the one measured",
                r.manifest_sha256
            ))
        }
        Err(e) => return gone(format!("cannot read {}: {e}", manifest.display())),
    }
    let cap = match Capture::open(dir) {
        Ok(c) => c,
        Err(e) => return gone(format!("the capture cannot be opened: {e}")),
    };
    let Some(rig) = cap.manifest.rig.clone() else {
        return gone(format!(
            "the capture {} holds no rig: the frame cannot be re-measured",
            dir.display()
        ));
    };
    let Some(calib_path) = cap.calib_path() else {
        return gone(format!(
            "the capture {} holds no calib.json: the frame cannot be re-measured",
            dir.display()
        ));
    };
    let calib = match Calibration::load(&calib_path) {
        Ok(c) => c,
        Err(e) => return gone(format!("{e}")),
    };
    let frames = &cap.manifest.frames;
    let lit = |f: &&crate::capture::FrameRecord| f.laser != LaserState::Off;
    let mut positions: Vec<u32> = frames
        .iter()
        .filter_map(|f| f.stage.as_ref().map(|s| s.index))
        .collect();
    positions.sort_unstable();
    positions.dedup();
    let middle = positions.get(positions.len() / 2).copied();
    let chosen = frames
        .iter()
        .position(|f| lit(&f) && f.stage.as_ref().map(|s| s.index) == middle)
        .or_else(|| frames.iter().position(|f| lit(&f)));
    let Some(k) = chosen else {
        return gone("the capture has no laser-on frame".into());
    };
    let rec = &frames[k];
    let mut pipe = match Pipeline::new(&calib, &rig, nominal, PipelineOptions::default()) {
        Ok(p) => p,
        Err(e) => return gone(format!("the frame cannot be re-measured: {e}")),
    };
    // The laser-off frame before it, if any, is its background (as replay does).
    if let Some(bg) = frames[..k]
        .iter()
        .rev()
        .find(|f| f.laser == LaserState::Off)
    {
        if let Ok(img) = cap.read_frame(bg) {
            if let Ok(v) = FrameView::of(&img) {
                let _ = pipe.set_background(Some(&v));
            }
        }
    }
    let img = match cap.read_frame(rec) {
        Ok(i) => i,
        Err(e) => return gone(format!("frame {}: {e}", rec.seq)),
    };
    let res = match pipe.measure_frame(&img) {
        Ok(r) => r,
        Err(e) => return gone(format!("frame {} could not be measured: {e}", rec.seq)),
    };
    let mut fits: [Option<&WallFit>; 4] = [None; 4];
    for sec in &res.sections {
        for (w, &face) in sec.walls.iter().zip(&sec.faces) {
            if let Some(slot) = fits.get_mut(usize::from(face)) {
                *slot = Some(w);
            }
        }
    }
    let walls = (0..4u8)
        .map(|face| wall_panel(face, pipe.profile(face), fits[usize::from(face)], nominal))
        .collect();
    let where_ = match &rec.stage {
        Some(s) => format!(
            ", scan position {} at stage {:.2} mm",
            s.index,
            s.reported_mm.unwrap_or(s.commanded_mm)
        ),
        None => String::new(),
    };
    let (png, scale) = match overlay_png(&img, &pipe) {
        Ok(x) => x,
        Err(e) => {
            return Figures {
                walls,
                frame: None,
                note: Some(format!("the frame could not be drawn: {e}")),
            }
        }
    };
    let caption = format!(
        "Frame {}{where_} of {}, re-measured for this report: the laser centrelines found in both views, coloured by prism face (0 orange, 1 sky blue, 2 green, 3 purple), over the frame at 80 % brightness{}. The wall profiles above are this frame's.",
        rec.seq,
        dir.display(),
        if scale > 1 {
            format!(", shown at 1/{scale} scale")
        } else {
            String::new()
        }
    );
    Figures {
        walls,
        frame: Some(FrameFigure { png, caption }),
        note,
    }
}

/// One wall's measured profile (radius against z) and the nominal form placed by its fit.
fn wall_panel(
    face: u8,
    profile: &[[f64; 3]],
    fit: Option<&WallFit>,
    nominal: &ThreadNominal,
) -> WallPanel {
    let stride = profile.len().div_ceil(MAX_WALL_POINTS).max(1);
    let points: Vec<[f64; 2]> = profile
        .iter()
        .step_by(stride)
        .map(|p| [p[2], p[0].hypot(p[1])])
        .filter(|p| p[0].is_finite() && p[1].is_finite())
        .collect();
    let (Some(w), false) = (fit, points.is_empty()) else {
        return WallPanel {
            face,
            points,
            form: Vec::new(),
            caption: "no wall fit".into(),
        };
    };
    let (z0, z1) = points
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
            (a.min(p[0]), b.max(p[0]))
        });
    let form = match nominal.form.kind {
        FormKind::Round => {
            let n = (((z1 - z0) / (nominal.form.pitch_mm / 60.0)).ceil() as usize).clamp(2, 4000);
            (0..=n)
                .map(|i| {
                    let z = z0 + (z1 - z0) * i as f64 / n as f64;
                    [z, round_form_radius(w, nominal, z)]
                })
                .collect()
        }
        FormKind::Buttress { .. } => Vec::new(),
    };
    WallPanel {
        face,
        points,
        form,
        caption: format!(
            "pitch {:.4} mm, height {:.4} mm, RMS {:.1} um",
            w.pitch_mm, w.thread_height_mm, w.rms_um
        ),
    }
}

/// Radius of the nominal round form (crest and root arcs tangent to the flanks) placed by a
/// wall's fit: its centre line, slope and crest position; at axial position `z`.
fn round_form_radius(w: &WallFit, n: &ThreadNominal, z: f64) -> f64 {
    let form = &n.form;
    let p = w.pitch_mm;
    let h = form.sharp_v_height_mm();
    let psi = form.flank_half_angle_deg.to_radians();
    // +1 when the roots lie farther from the axis than the crests (a box thread).
    let sgn = if w.root_envelope_mm >= w.crest_envelope_mm {
        1.0
    } else {
        -1.0
    };
    let centre = w.centre_radius_mm + w.slope * (z - w.z_ref_mm);
    let crest_apex = centre - sgn * 0.5 * h;
    let root_apex = centre + sgn * 0.5 * h;
    // Axial distance from the nearest crest apex, 0..p/2.
    let d = (z - w.crest_z_mm).rem_euclid(p);
    let d = d.min(p - d);
    let dr = 0.5 * p - d;
    let rho_c = form.crest_truncation_mm / (1.0 / psi.sin() - 1.0);
    let rho_r = form.root_truncation_mm / (1.0 / psi.sin() - 1.0);
    if d < rho_c * psi.cos() {
        let c = crest_apex + sgn * rho_c / psi.sin();
        c - sgn * (rho_c * rho_c - d * d).max(0.0).sqrt()
    } else if dr < rho_r * psi.cos() {
        let c = root_apex - sgn * rho_r / psi.sin();
        c + sgn * (rho_r * rho_r - dr * dr).max(0.0).sqrt()
    } else {
        crest_apex + sgn * d / psi.tan()
    }
}

/// The frame at 80 % brightness (scaled down to at most [`FRAME_MAX_WIDTH_PX`]) with the
/// pipeline's centrelines drawn in their face's colour; PNG bytes and the scale divisor.
fn overlay_png(img: &FrameImage, pipe: &Pipeline) -> Result<(Vec<u8>, u32), String> {
    let (w, h) = (img.width(), img.height());
    let scale = w.div_ceil(FRAME_MAX_WIDTH_PX).max(1);
    let (ow, oh) = (w / scale, h / scale);
    let grey = |x: u32, y: u32| -> u8 {
        match img {
            FrameImage::Mono8(i) => i.get_pixel(x, y)[0],
            FrameImage::Mono16(i) => (i.get_pixel(x, y)[0] >> 8) as u8,
        }
    };
    let mut o = RgbImage::from_fn(ow, oh, |x, y| {
        let mut sum = 0u32;
        for dy in 0..scale {
            for dx in 0..scale {
                sum += u32::from(grey(x * scale + dx, y * scale + dy));
            }
        }
        let v = (sum * 4 / (scale * scale) / 5) as u8;
        Rgb([v, v, v])
    });
    let put = |o: &mut RgbImage, x: f64, y: f64, c: [u8; 3]| {
        for (dx, dy) in [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)] {
            let (px, py) = ((x + dx - 0.5).round(), (y + dy - 0.5).round());
            if px >= 0.0 && py >= 0.0 && (px as u32) < o.width() && (py as u32) < o.height() {
                o.put_pixel(px as u32, py as u32, Rgb(c));
            }
        }
    };
    let s = f64::from(scale);
    for view in pipe.lines() {
        for (face, lines) in view.iter().enumerate() {
            let c = FACE_COLOURS[face % 4];
            for l in lines {
                for seg in l.points.windows(2) {
                    let (a, b) = (&seg[0], &seg[1]);
                    let (ax, ay, bx, by) = (a.u / s, a.v / s, b.u / s, b.v / s);
                    let steps =
                        ((bx - ax).abs().max((by - ay).abs()).ceil() as usize).clamp(1, 4096);
                    for k in 0..=steps {
                        let f = k as f64 / steps as f64;
                        put(&mut o, ax + f * (bx - ax), ay + f * (by - ay), c);
                    }
                }
            }
        }
    }
    let mut bytes = Vec::new();
    o.write_to(
        &mut std::io::Cursor::new(&mut bytes),
        image::ImageFormat::Png,
    )
    .map_err(|e| e.to_string())?;
    Ok((bytes, scale))
}
