//! Inspection records: the admission check before a measurement, the mapping of a replay's
//! result to the store's records, list / show / export / dispose, calibrations and
//! verifications, and SPC over the stored results (docs/store.md).

use crate::app::error::AppError;
use crate::app::measure::thread_nominal;
use crate::app::replay::{ReplayOptions, ReplayReport};
use crate::base::Calibration;
use crate::capture::Capture;
use crate::store::qdas;
use crate::store::spc::{self, ImrStats, SeriesQuery};
use crate::store::spool::{self, NOT_CHECKED};
use crate::store::{time, Store};
use serde::Serialize;
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};
use std::time::Duration;

pub use crate::store::spc::{ImrStats as SpcStats, SeriesPoint, SeriesQuery as SpcQuery};
pub use crate::store::{
    db_path, short, AdmissionPolicy, CalibrationRecord, Disposition, DispositionRecord,
    ElementRecord, Filter, InspectionRecord, JointRecord, StoreError, StoredInspection, Verdict,
    VerificationRecord, WriteOutcome, DB_ENV,
};

/// The software version recorded with every inspection: the git commit it was built from.
pub const SOFTWARE_VERSION: &str = env!("THREADGAUGE_GIT_COMMIT");
/// The specification the tolerances of the thread table come from.
pub const SPEC_EDITION: &str = "API 5B (threadgauge thread::spec table)";
/// How long a writer waits for the database's lock before queueing.
pub const DEFAULT_BUSY: Duration = Duration::from_secs(5);

/// Errors of the inspection workflows.
#[derive(Debug, thiserror::Error)]
pub enum InspectError {
    /// The store.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The measurement side.
    #[error(transparent)]
    App(#[from] AppError),
    /// A file.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// Bad input.
    #[error("{0}")]
    Invalid(String),
}

/// sha256 of a file, hex.
pub fn sha256_file(path: &Path) -> Result<String, InspectError> {
    let bytes = std::fs::read(path).map_err(|source| InspectError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(hex(&Sha256::digest(&bytes)))
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

/// Who, what and where of an inspection to record (`replay --db --joint --end --operator`).
#[derive(Debug, Clone, PartialEq)]
pub struct InspectOptions {
    /// The database file.
    pub db: PathBuf,
    /// The joint.
    pub joint: JointRecord,
    /// `box` or `coupling`.
    pub end: String,
    /// `mill` or `field`.
    pub side: Option<String>,
    /// Operator.
    pub operator: String,
    /// An engineer's reason to record despite a refusal.
    pub override_reason: Option<String>,
    /// Calibration and verification rules.
    pub policy: AdmissionPolicy,
    /// Lock wait before queueing.
    pub busy: Duration,
}

/// What the admission check allowed.
#[derive(Debug, Clone, PartialEq)]
pub struct Admitted {
    /// Rig name.
    pub rig: String,
    /// Calibration id.
    pub calibration_id: String,
    /// sha256 of the capture's manifest.
    pub manifest_sha256: String,
    /// The verification in force.
    pub verification_id: Option<i64>,
    /// What to record of the check.
    pub note: Option<String>,
    /// Start time.
    pub started_at: String,
}

/// The rig name, calibration file and manifest of a replay's capture (as `replay` resolves them).
pub fn capture_inputs(opts: &ReplayOptions) -> Result<(String, PathBuf, PathBuf), InspectError> {
    let cap = Capture::open(&opts.dir).map_err(AppError::from)?;
    let rig = match (&opts.rig, &cap.manifest.rig) {
        (Some(p), _) => crate::optics::load_rig(p).map_err(AppError::from)?.name,
        (None, Some(r)) => r.name.clone(),
        (None, None) => {
            return Err(InspectError::Invalid(format!(
                "capture {}: the manifest holds no rig: pass --rig FILE",
                opts.dir.display()
            )))
        }
    };
    let calib = match (&opts.calib, cap.calib_path()) {
        (Some(p), _) => p.clone(),
        (None, Some(p)) => p,
        (None, None) => {
            return Err(InspectError::Invalid(format!(
                "capture {}: no calib.json in the capture: pass --calib FILE",
                opts.dir.display()
            )))
        }
    };
    Ok((rig, calib, opts.dir.join("manifest.json")))
}

/// Checks, before measuring, that the inspection may be recorded: refused (with the reasons)
/// when the calibration is unregistered or expired or the rig's verification is overdue,
/// unless an override reason is given. A busy or unavailable store does not stop the
/// inspection: it is checked when the queued result is delivered.
pub fn admit(
    opts: &InspectOptions,
    rig: &str,
    calib: &Path,
    manifest: &Path,
) -> Result<Admitted, InspectError> {
    let mut a = admit_before_capture(opts, rig, calib)?;
    a.manifest_sha256 = sha256_file(manifest)?;
    Ok(a)
}

/// [`admit`] for an inspection whose capture is still to be made (a live `scan`): the
/// manifest's sha256 is left empty, to be filled by [`record_of_scan`].
pub fn admit_before_capture(
    opts: &InspectOptions,
    rig: &str,
    calib: &Path,
) -> Result<Admitted, InspectError> {
    let calibration_id = sha256_file(calib)?;
    let manifest_sha256 = String::new();
    let started_at = time::now();
    let mut out = Admitted {
        rig: rig.to_string(),
        calibration_id,
        manifest_sha256,
        verification_id: None,
        note: None,
        started_at,
    };
    let store = match Store::open(&opts.db, opts.busy) {
        Ok(s) => s,
        Err(e) if e.is_transient() => {
            eprintln!("store: {e}; the admission is checked when the result is delivered");
            out.note = Some(NOT_CHECKED.into());
            return Ok(out);
        }
        Err(e) => return Err(e.into()),
    };
    let a = store.admission(rig, &out.calibration_id, &out.started_at, &opts.policy)?;
    out.verification_id = a.verification_id;
    if !a.refusals.is_empty() {
        match &opts.override_reason {
            None => return Err(StoreError::Refused(a.refusals.join("; ")).into()),
            Some(r) => {
                out.note = Some(format!(
                    "refused: {}; overridden: {r}",
                    a.refusals.join("; ")
                ));
            }
        }
    }
    Ok(out)
}

fn limits(
    value: f64,
    nominal: f64,
    v: &crate::thread::params::verdict::ElementVerdict,
) -> (Option<f64>, Option<f64>) {
    let _ = value;
    (
        Some(nominal + v.deviation - v.margin_low),
        Some(nominal + v.deviation + v.margin_high),
    )
}

fn summary(
    element: &str,
    value: f64,
    nominal: f64,
    u: Option<f64>,
    v: Option<&crate::thread::params::verdict::ElementVerdict>,
) -> ElementRecord {
    let (lower, upper) = match v {
        Some(v) => limits(value, nominal, v),
        None => (None, None),
    };
    ElementRecord {
        element: element.into(),
        position: None,
        section: None,
        z_from_mm: None,
        z_to_mm: None,
        value,
        nominal: Some(nominal),
        lower,
        upper,
        uncertainty: u,
        margin_low: v.map(|v| v.margin_low),
        margin_high: v.map(|v| v.margin_high),
        pass: v.map(|v| v.pass),
    }
}

fn windowed(
    element: &str,
    z: (f64, f64),
    value: f64,
    nominal: f64,
    band: Option<(f64, f64)>,
    u: Option<f64>,
) -> ElementRecord {
    let (lower, upper) = match band {
        Some((lo, hi)) => (Some(nominal + lo), Some(nominal + hi)),
        None => (None, None),
    };
    ElementRecord {
        element: element.into(),
        position: None,
        section: None,
        z_from_mm: Some(z.0),
        z_to_mm: Some(z.1),
        value,
        nominal: band.map(|_| nominal),
        lower,
        upper,
        uncertainty: u,
        margin_low: lower.map(|l| value - l),
        margin_high: upper.map(|h| h - value),
        pass: lower.zip(upper).map(|(l, h)| value >= l && value <= h),
    }
}

/// The verdict and per-element records of a replay (summary values without a z range; for a
/// scan also every lead and taper window, tooth height, pitch diameter and ovality).
pub fn elements_of(report: &ReplayReport) -> Result<(Verdict, Vec<ElementRecord>), InspectError> {
    let nominal = thread_nominal(&report.thread)?;
    let h_nom = nominal.form.thread_height_mm();
    let taper_nom = nominal.taper_mm_per_m;
    let s = &report.summary;
    let mut out = Vec::new();
    if let Some(c) = &s.connection {
        let r = &c.result;
        let f = &r.figures;
        let v = &r.verdict;
        let u = &r.uncertainty;
        if let (Some(val), Some(ev)) = (r.lead_1in_worst_mm, v.lead_1in.as_ref()) {
            out.push(summary("lead_1in", val, 0.0, Some(u.lead_1in_mm), Some(ev)));
        }
        out.push(summary(
            "cumulative_lead",
            f.cumulative_lead_error_mm,
            0.0,
            Some(u.cumulative_lead_mm),
            v.lead_cumulative.as_ref(),
        ));
        out.push(summary(
            "taper",
            f.taper_mm_per_m,
            taper_nom,
            Some(u.taper_mm_per_m),
            v.taper.as_ref(),
        ));
        if let (Some(val), Some(ev)) = (r.taper_1in_worst_mm_per_m, v.taper_1in.as_ref()) {
            out.push(summary(
                "taper_1in",
                val,
                taper_nom,
                Some(u.taper_1in_mm_per_m),
                Some(ev),
            ));
        }
        if let Some(ev) = v.height.as_ref() {
            out.push(summary(
                "thread_height",
                h_nom + ev.deviation,
                h_nom,
                Some(u.thread_height_mm),
                Some(ev),
            ));
        }
        if !f.pitch_diameter_mm.is_empty() {
            let mean = f.pitch_diameter_mm.iter().map(|p| p.value).sum::<f64>()
                / f.pitch_diameter_mm.len() as f64;
            let mut e = summary("pitch_diameter", mean, 0.0, Some(u.pitch_diameter_mm), None);
            e.nominal = None;
            out.push(e);
        }
        let mut ov = summary("ovality", f.ovality_mm, 0.0, None, None);
        ov.nominal = None;
        out.push(ov);
        let lead_tol = nominal.lead_per_inch_tol_mm;
        for w in &f.lead_1in {
            out.push(windowed(
                "lead_1in",
                (w.z_from_mm, w.z_to_mm),
                w.value,
                0.0,
                Some((lead_tol.minus, lead_tol.plus)),
                Some(u.lead_1in_mm),
            ));
        }
        let tt = nominal.taper_tol_mm_per_m;
        for w in &f.taper_1in {
            out.push(windowed(
                "taper_1in",
                (w.z_from_mm, w.z_to_mm),
                w.value,
                taper_nom,
                Some((tt.minus, tt.plus)),
                Some(u.taper_1in_mm_per_m),
            ));
        }
        let ht = nominal.height_tol_mm;
        for t in &f.thread_height_mm {
            out.push(windowed(
                "thread_height",
                (t.z_mm, t.z_mm),
                t.value,
                h_nom,
                Some((ht.minus, ht.plus)),
                Some(u.thread_height_mm),
            ));
        }
        for p in &f.pitch_diameter_mm {
            out.push(windowed(
                "pitch_diameter",
                (p.z_mm, p.z_mm),
                p.value,
                0.0,
                None,
                Some(u.pitch_diameter_mm),
            ));
        }
        for o in &r.ovality {
            for (k, d) in o.diameters_mm.iter().enumerate() {
                let mut e = windowed("pitch_diameter", (o.z_mm, o.z_mm), *d, 0.0, None, None);
                e.position = Some(o.position);
                e.section = Some(k as u32);
                out.push(e);
            }
            let mut e = windowed("ovality", (o.z_mm, o.z_mm), o.ovality_mm, 0.0, None, None);
            e.position = Some(o.position);
            out.push(e);
        }
        clean(&mut out);
        let verdict = match v.word(r.incomplete) {
            "pass" => Verdict::Pass,
            "fail" => Verdict::Fail,
            _ => Verdict::Incomplete,
        };
        return Ok((verdict, out));
    }
    let Some(c) = &s.combined else {
        return Ok((Verdict::Incomplete, out));
    };
    let m = &c.margins;
    let to_ev =
        |e: &crate::app::measure::ElementMargin| crate::thread::params::verdict::ElementVerdict {
            deviation: e.deviation,
            margin_low: e.margin_low,
            margin_high: e.margin_high,
            pass: e.pass,
        };
    out.push(summary(
        "lead_1in",
        c.lead_error_per_inch_mm,
        0.0,
        None,
        Some(&to_ev(&m.lead)),
    ));
    out.push(summary(
        "thread_height",
        c.thread_height_mm,
        h_nom,
        Some(c.uncertainty.thread_height_mm),
        Some(&to_ev(&m.height)),
    ));
    out.push(summary(
        "taper",
        c.taper_mm_per_m,
        taper_nom,
        Some(c.uncertainty.taper_mm_per_m),
        Some(&to_ev(&m.taper)),
    ));
    clean(&mut out);
    Ok((if m.pass { Verdict::Pass } else { Verdict::Fail }, out))
}

/// Drops the elements that were not measured (a NaN value) and blanks non-finite figures, so
/// that what is stored is what was measured.
fn clean(out: &mut Vec<ElementRecord>) {
    out.retain(|e| e.value.is_finite());
    let fin = |v: &mut Option<f64>| {
        if v.is_some_and(|x| !x.is_finite()) {
            *v = None;
        }
    };
    for e in out.iter_mut() {
        for v in [
            &mut e.z_from_mm,
            &mut e.z_to_mm,
            &mut e.nominal,
            &mut e.lower,
            &mut e.upper,
            &mut e.uncertainty,
            &mut e.margin_low,
            &mut e.margin_high,
        ] {
            fin(v);
        }
    }
}

/// sha256 of the tolerance set of a thread form.
pub fn tolerance_hash(thread: &str) -> Result<String, InspectError> {
    let n = thread_nominal(thread)?;
    let text = format!(
        "{}|lead_1in {:?} {:?}|lead_cumulative {:?} {:?}|taper {:?} {:?}|height {:?} {:?}",
        n.name,
        n.lead_per_inch_tol_mm.minus,
        n.lead_per_inch_tol_mm.plus,
        n.lead_cumulative_tol_mm.minus,
        n.lead_cumulative_tol_mm.plus,
        n.taper_tol_mm_per_m.minus,
        n.taper_tol_mm_per_m.plus,
        n.height_tol_mm.minus,
        n.height_tol_mm.plus
    );
    Ok(hex(&Sha256::digest(text.as_bytes())))
}

/// The store record of a replay.
pub fn record_of(
    opts: &InspectOptions,
    admitted: &Admitted,
    report: &ReplayReport,
) -> Result<InspectionRecord, InspectError> {
    let (verdict, elements) = elements_of(report)?;
    Ok(InspectionRecord {
        uuid: uuid::Uuid::new_v4().to_string(),
        supersedes: None,
        correction_reason: None,
        joint: opts.joint.clone(),
        end: opts.end.clone(),
        side: opts.side.clone(),
        thread_form: report.thread.clone(),
        spec_edition: SPEC_EDITION.into(),
        tolerance_hash: tolerance_hash(&report.thread)?,
        rig: admitted.rig.clone(),
        calibration_id: admitted.calibration_id.clone(),
        verification_id: admitted.verification_id,
        operator: opts.operator.clone(),
        software_version: SOFTWARE_VERSION.into(),
        started_at: admitted.started_at.clone(),
        finished_at: time::now(),
        verdict,
        capture_dir: std::fs::canonicalize(&report.capture)
            .map(|p| p.display().to_string())
            .unwrap_or_else(|_| report.capture.clone()),
        manifest_sha256: admitted.manifest_sha256.clone(),
        override_reason: if admitted.note.as_deref() == Some(NOT_CHECKED) {
            opts.override_reason.clone()
        } else {
            admitted.note.as_ref().and(opts.override_reason.clone())
        },
        admission_note: admitted.note.clone(),
        elements,
        summary_json: serde_json::to_string(&report.summary).ok(),
    })
}

/// [`admit_before_capture`] for a live scan of the rig described by `rig_file`.
pub fn admit_scan(
    opts: &InspectOptions,
    rig_file: &Path,
    calib: &Path,
) -> Result<Admitted, InspectError> {
    let rig = crate::optics::load_rig(rig_file)
        .map_err(AppError::from)?
        .name;
    admit_before_capture(opts, &rig, calib)
}

/// The store record of a live scan: its capture's manifest hashed now, its connection result
/// recorded as a replay of the capture would record it (the same elements and summary).
pub fn record_of_scan(
    opts: &InspectOptions,
    admitted: &Admitted,
    thread: &str,
    scan: &crate::app::scan_live::ScanSummary,
) -> Result<InspectionRecord, InspectError> {
    let mut admitted = admitted.clone();
    admitted.manifest_sha256 = sha256_file(&scan.out.join("manifest.json"))?;
    let report = ReplayReport {
        format_version: crate::app::output::OUTPUT_FORMAT_VERSION,
        capture: scan.out.display().to_string(),
        thread: thread.to_string(),
        frames: Vec::new(),
        summary: crate::app::replay::ReplaySummary {
            frames: scan.frames_recorded as usize,
            frames_measured: scan.frames_recorded as usize,
            background_frames: 0,
            verdict: scan.verdict.clone(),
            combined: None,
            error: None,
            truth: None,
            connection: scan.connection.clone(),
            calibration_suspect_frames: 0,
        },
    };
    let mut rec = record_of(opts, &admitted, &report)?;
    if (scan.stopped.is_some() && rec.verdict == Verdict::Pass) || scan.connection.is_none() {
        rec.verdict = Verdict::Incomplete;
    }
    Ok(rec)
}

/// Records a finished live scan (the CLI's `scan --db` and the station's guided scan): its
/// record made by [`record_of_scan`], written or queued by [`write`]; `short_positions`: a
/// note for each position still short of measured frames after its retakes, kept with the
/// connection's notes in the stored summary (a passing scan with any is recorded
/// `incomplete`).
pub fn record_scan(
    opts: &InspectOptions,
    admitted: &Admitted,
    thread: &str,
    scan: &crate::app::scan_live::ScanSummary,
    short_positions: &[String],
) -> Result<(InspectionRecord, WriteOutcome), InspectError> {
    let mut rec = if short_positions.is_empty() {
        record_of_scan(opts, admitted, thread, scan)?
    } else {
        let mut scan = scan.clone();
        if let Some(c) = scan.connection.as_mut() {
            c.result.notes.extend(short_positions.iter().cloned());
            c.result.incomplete = true;
        }
        record_of_scan(opts, admitted, thread, &scan)?
    };
    if !short_positions.is_empty() && rec.verdict == Verdict::Pass {
        rec.verdict = Verdict::Incomplete;
    }
    let out = write(&opts.db, opts.busy, &rec, &opts.policy)?;
    Ok((rec, out))
}

/// The store record of a rig loop (`run --db`): the frames measured at the probe's position
/// (kept with `RunOptions::keep_params`) combined and judged as a replay of them would be; a
/// replayed capture's directory and manifest are recorded, a live camera's frames are not kept
/// (the capture directory is empty). A run the laser ended by itself, or with nothing
/// measured, is incomplete.
pub fn record_of_run(
    opts: &InspectOptions,
    admitted: &Admitted,
    thread: &str,
    camera: &str,
    run: &crate::app::rig::RunSummary,
) -> Result<InspectionRecord, InspectError> {
    use crate::app::replay::{summary_of_frames, FrameCounts};
    let nominal = thread_nominal(thread)?;
    let m = &run.measured;
    let mut totals = m.totals_us.clone();
    let summary = summary_of_frames(
        &m.params,
        &m.seqs,
        &mut totals,
        &nominal,
        FrameCounts {
            frames: m.params.len(),
            backgrounds: usize::try_from(run.stats.backgrounds).unwrap_or(usize::MAX),
            suspect: usize::try_from(run.stats.calibration_suspect).unwrap_or(usize::MAX),
        },
    );
    let mut admitted = admitted.clone();
    let capture = match camera.strip_prefix("replay:") {
        Some(dir) => {
            admitted.manifest_sha256 = sha256_file(&Path::new(dir).join("manifest.json"))?;
            dir.to_string()
        }
        None => String::new(),
    };
    let report = ReplayReport {
        format_version: crate::app::output::OUTPUT_FORMAT_VERSION,
        capture,
        thread: thread.to_string(),
        frames: Vec::new(),
        summary,
    };
    let mut rec = record_of(opts, &admitted, &report)?;
    if (run.laser_off.is_some() && rec.verdict == Verdict::Pass)
        || report.summary.combined.is_none()
    {
        rec.verdict = Verdict::Incomplete;
    }
    Ok(rec)
}

/// Records a finished rig loop: its record made by [`record_of_run`], written or queued by
/// [`write`].
pub fn record_run(
    opts: &InspectOptions,
    admitted: &Admitted,
    thread: &str,
    camera: &str,
    run: &crate::app::rig::RunSummary,
) -> Result<(InspectionRecord, WriteOutcome), InspectError> {
    let rec = record_of_run(opts, admitted, thread, camera, run)?;
    let out = write(&opts.db, opts.busy, &rec, &opts.policy)?;
    Ok((rec, out))
}

/// Writes a record, queueing it when the store is busy or unavailable; says so on stderr.
pub fn write(
    db: &Path,
    busy: Duration,
    rec: &InspectionRecord,
    policy: &AdmissionPolicy,
) -> Result<WriteOutcome, InspectError> {
    match crate::store::write_or_queue(db, busy, rec, policy) {
        Ok(o) => {
            if let Some(why) = &o.queued {
                eprintln!(
                    "store: {why}: inspection {} queued in {} ({} waiting); it is delivered by the next write",
                    o.uuid, o.spool, o.still_queued
                );
            }
            if o.delivered_from_spool > 0 {
                eprintln!(
                    "store: delivered {} queued inspection(s) from {}",
                    o.delivered_from_spool, o.spool
                );
            }
            Ok(o)
        }
        Err(b) => {
            let (e, o) = *b;
            if o.queued.is_some() {
                eprintln!("store: inspection {} queued in {}", o.uuid, o.spool);
            }
            Err(e.into())
        }
    }
}

/// Delivers the spool now; returns (delivered, still waiting).
pub fn deliver(
    db: &Path,
    busy: Duration,
    policy: &AdmissionPolicy,
) -> Result<(usize, usize), InspectError> {
    let mut store = Store::open(db, busy)?;
    let d = spool::deliver(&mut store, policy)?;
    Ok((d.delivered, spool::count(&spool::spool_path(db))?))
}

/// Opens the store for reading or registering.
pub fn open(db: &Path) -> Result<Store, InspectError> {
    Ok(Store::open(db, DEFAULT_BUSY)?)
}

/// `inspections list`.
pub fn list(db: &Path, f: &Filter) -> Result<Vec<StoredInspection>, InspectError> {
    Ok(open(db)?.list(f)?)
}

/// `inspections show ID` (a UUID or a unique prefix).
pub fn show(db: &Path, id: &str) -> Result<StoredInspection, InspectError> {
    let s = open(db)?;
    let uuid = s.resolve(id)?;
    s.inspection(&uuid)?
        .ok_or_else(|| InspectError::Store(StoreError::NotFound(format!("no inspection {id}"))))
}

/// `inspections dispose`.
pub fn dispose(
    db: &Path,
    id: &str,
    disposition: Disposition,
    by: &str,
    reason: Option<String>,
) -> Result<DispositionRecord, InspectError> {
    let mut s = open(db)?;
    let uuid = s.resolve(id)?;
    let rec = DispositionRecord {
        inspection: uuid,
        disposition,
        by: by.into(),
        at: time::now(),
        reason,
    };
    s.dispose(&rec)?;
    Ok(rec)
}

/// `inspections supersede`: records a corrected copy of an inspection (joint, end, operator or
/// verdict corrected), pointing at the old one.
pub fn supersede(
    db: &Path,
    id: &str,
    reason: &str,
    correct: impl FnOnce(&mut InspectionRecord),
) -> Result<InspectionRecord, InspectError> {
    let mut s = open(db)?;
    let uuid = s.resolve(id)?;
    let old = s
        .inspection(&uuid)?
        .ok_or_else(|| InspectError::Invalid(format!("no inspection {id}")))?;
    let mut rec = old.record;
    rec.uuid = uuid::Uuid::new_v4().to_string();
    rec.supersedes = Some(uuid);
    rec.correction_reason = Some(reason.into());
    correct(&mut rec);
    s.insert_inspection(&rec)?;
    Ok(rec)
}

/// `calibrations add FILE`: registers a calibration file valid for `valid_days` from now.
pub fn add_calibration(
    db: &Path,
    file: &Path,
    rig: &str,
    valid_days: f64,
    approved_by: &str,
) -> Result<CalibrationRecord, InspectError> {
    if valid_days.is_nan() || valid_days <= 0.0 {
        return Err(InspectError::Invalid(format!(
            "--valid-days {valid_days}: expected a positive number of days"
        )));
    }
    let calib = Calibration::load(file).map_err(AppError::from)?;
    let id = sha256_file(file)?;
    let now = time::now();
    let valid_until = time::plus(&now, Duration::from_secs_f64(valid_days * 86_400.0))
        .unwrap_or_else(|| now.clone());
    let dot_check = calib
        .provenance
        .rms_px
        .map(|rms| serde_json::json!({ "rms_px": rms, "source": calib.provenance.source }));
    let rec = CalibrationRecord {
        id,
        rig: rig.into(),
        calibrated_at: time::normalise(&calib.provenance.date).unwrap_or(calib.provenance.date),
        dot_check,
        valid_until,
        approved_by: approved_by.into(),
        added_at: now,
    };
    open(db)?.add_calibration(&rec)?;
    Ok(rec)
}

/// `verifications add`.
pub fn add_verification(
    db: &Path,
    mut rec: VerificationRecord,
) -> Result<VerificationRecord, InspectError> {
    if rec.at.is_empty() {
        rec.at = time::now();
    }
    rec.id = open(db)?.add_verification(&rec)?;
    Ok(rec)
}

/// A normalised `--since` time, or an error naming the flag.
pub fn parse_since(text: &str) -> Result<String, InspectError> {
    time::normalise(text).ok_or_else(|| {
        InspectError::Invalid(format!(
            "--since {text:?}: expected a UTC time YYYY-MM-DD or YYYY-MM-DDTHH:MM[:SS]"
        ))
    })
}

/// One inspection as a JSON document or line (`inspections list|show --json`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct InspectionDoc<'a> {
    /// [`crate::app::output::OUTPUT_FORMAT_VERSION`].
    pub format_version: u32,
    /// The inspection.
    #[serde(flatten)]
    pub inspection: &'a StoredInspection,
}

/// The inspections as one JSON document (`inspections export --json`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ExportDoc<'a> {
    /// [`crate::app::output::OUTPUT_FORMAT_VERSION`].
    pub format_version: u32,
    /// The inspections, oldest first.
    pub inspections: &'a [StoredInspection],
}

/// `s` as a JSON document with its format version.
pub fn doc(s: &StoredInspection) -> InspectionDoc<'_> {
    InspectionDoc {
        format_version: crate::app::output::format_version(),
        inspection: s,
    }
}

/// The list as the export document.
pub fn export_doc(list: &[StoredInspection]) -> ExportDoc<'_> {
    ExportDoc {
        format_version: crate::app::output::format_version(),
        inspections: list,
    }
}

/// The result of `spc`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SpcReport {
    /// [`crate::app::output::OUTPUT_FORMAT_VERSION`].
    pub format_version: u32,
    /// The element.
    pub element: String,
    /// Its unit.
    pub unit: String,
    /// The statistics.
    pub stats: ImrStats,
    /// The points.
    pub points: Vec<SeriesPoint>,
    /// The SVG written.
    pub svg: String,
    /// The CSV written, if asked.
    pub csv: Option<String>,
}

/// `spc`: the I-MR chart of an element over the stored inspections.
pub fn spc(
    db: &Path,
    q: &SeriesQuery,
    svg: &Path,
    csv: Option<&Path>,
) -> Result<SpcReport, InspectError> {
    if !spc::ELEMENTS.contains(&q.element.as_str()) {
        return Err(InspectError::Invalid(format!(
            "--element {}: expected one of {}",
            q.element,
            spc::ELEMENTS.join(", ")
        )));
    }
    let points = open(db)?.series(q)?;
    let values: Vec<f64> = points.iter().map(|p| p.value).collect();
    // Spec limits: those of the latest point (a tolerance change shows in the CSV).
    let (lsl, usl) = points
        .last()
        .map(|p| (p.lower, p.upper))
        .unwrap_or((None, None));
    let stats = spc::imr(&values, lsl, usl).ok_or_else(|| {
        InspectError::Invalid(format!(
            "spc {}: {} stored value(s) match; a chart needs at least 2",
            q.element,
            points.len()
        ))
    })?;
    let unit = if q.element == "taper" { "mm/m" } else { "mm" };
    let text = spc::chart_svg(&q.element, unit, &points, &stats)
        .map_err(|e| InspectError::Invalid(format!("drawing {}: {e}", svg.display())))?;
    crate::base::fs::write_atomic(svg, text.as_bytes()).map_err(|source| InspectError::Io {
        path: svg.to_path_buf(),
        source,
    })?;
    if let Some(c) = csv {
        crate::base::fs::write_atomic(c, spc::series_csv(&q.element, &points).as_bytes()).map_err(
            |source| InspectError::Io {
                path: c.to_path_buf(),
                source,
            },
        )?;
    }
    Ok(SpcReport {
        format_version: crate::app::output::format_version(),
        element: q.element.clone(),
        unit: unit.into(),
        stats,
        points,
        svg: svg.display().to_string(),
        csv: csv.map(|c| c.display().to_string()),
    })
}

/// The inspections as CSV: one row per element result.
pub fn export_csv(list: &[StoredInspection]) -> String {
    let f = |v: Option<f64>| v.map(|x| format!("{x}")).unwrap_or_default();
    let q = spc::csv_field;
    let mut out = String::from("inspection,supersedes,joint,end,side,rig,operator,calibration_id,software_version,started_at,finished_at,verdict,disposition,element,position,section,z_from_mm,z_to_mm,value,nominal,lower,upper,uncertainty,margin_low,margin_high,pass\n");
    for s in list {
        let r = &s.record;
        let disp = s
            .dispositions
            .last()
            .map(|d| d.disposition.as_str())
            .unwrap_or("");
        for e in &r.elements {
            out.push_str(&format!(
                "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
                r.uuid,
                r.supersedes.clone().unwrap_or_default(),
                q(&r.joint.pipe_number),
                r.end,
                r.side.clone().unwrap_or_default(),
                q(&r.rig),
                q(&r.operator),
                r.calibration_id,
                r.software_version,
                r.started_at,
                r.finished_at,
                r.verdict.as_str(),
                disp,
                e.element,
                e.position.map(|p| p.to_string()).unwrap_or_default(),
                e.section.map(|p| p.to_string()).unwrap_or_default(),
                f(e.z_from_mm),
                f(e.z_to_mm),
                e.value,
                f(e.nominal),
                f(e.lower),
                f(e.upper),
                f(e.uncertainty),
                f(e.margin_low),
                f(e.margin_high),
                e.pass.map(|p| p.to_string()).unwrap_or_default()
            ));
        }
    }
    out
}

/// Refuses an existing `path` unless `force`: the error names `flag`.
pub fn check_new(path: &Path, force: bool, flag: &str) -> Result<(), InspectError> {
    if path.exists() && !force {
        return Err(InspectError::Invalid(format!(
            "{flag} {}: the file exists (pass --force to replace it)",
            path.display()
        )));
    }
    Ok(())
}

/// Writes the current inspections of `list` as a Q-DAS AQDEF file (`--dfq`, docs/store.md):
/// atomically, an existing file kept unless `force`. Returns the number of inspections written.
pub fn export_dfq(
    list: &[StoredInspection],
    elements: Option<&[&str]>,
    out: &Path,
    force: bool,
) -> Result<usize, InspectError> {
    check_new(out, force, "--dfq")?;
    let (text, n) = qdas::dfq(list, elements)
        .map_err(|e| InspectError::Invalid(format!("--dfq {}: {e}", out.display())))?;
    crate::base::fs::write_atomic(out, text.as_bytes()).map_err(|source| InspectError::Io {
        path: out.to_path_buf(),
        source,
    })?;
    Ok(n)
}

/// `spc --dfq`: the series of `q` (the same inspections as the chart) as a Q-DAS AQDEF file
/// with the one characteristic `q.element`.
pub fn spc_dfq(db: &Path, q: &SeriesQuery, out: &Path, force: bool) -> Result<usize, InspectError> {
    if !spc::ELEMENTS.contains(&q.element.as_str()) {
        return Err(InspectError::Invalid(format!(
            "--element {}: expected one of {}",
            q.element,
            spc::ELEMENTS.join(", ")
        )));
    }
    let store = open(db)?;
    let points = store.series(q)?;
    let list = store.list(&Filter {
        since: q.since.clone(),
        rig: q.rig.clone(),
        ..Default::default()
    })?;
    let chosen: Vec<StoredInspection> = list
        .into_iter()
        .filter(|s| points.iter().any(|p| p.inspection == s.record.uuid))
        .collect();
    export_dfq(&chosen, Some(&[q.element.as_str()]), out, force)
}
