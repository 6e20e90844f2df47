//! Recording an operator station's inspection (a live scan's capture) into the results store:
//! the admission check, the capture replayed to the same connection (`app::replay`), its
//! elements and verdict mapped as `replay --db` maps them (`app::inspect`), and written (or
//! queued when the store is busy: nothing is lost).

use crate::app::inspect::{self, AdmissionPolicy, InspectError, InspectOptions, InspectionRecord, JointRecord};
use crate::app::replay::{self, ReplayOptions};
use crate::app::scan_live::ScanSummary;
use std::path::Path;

/// What was recorded.
#[derive(Debug, Clone, PartialEq)]
pub struct Recorded {
    /// The record (written or queued).
    pub record: InspectionRecord,
    /// Written to the database now (false: queued in the spool).
    pub stored: bool,
    /// What the store said, where it was not a plain write.
    pub note: Option<String>,
}

/// Records a finished scan as an inspection of `pipe_number` / `end` by `operator`.
#[allow(clippy::too_many_arguments)]
pub fn record_scan(
    db: &Path,
    policy: &AdmissionPolicy,
    rig: &str,
    calib: &Path,
    summary: &ScanSummary,
    pipe_number: &str,
    end: &str,
    operator: &str,
    override_reason: Option<String>,
) -> Result<Recorded, InspectError> {
    let opts = InspectOptions {
        db: db.to_path_buf(),
        joint: JointRecord {
            pipe_number: pipe_number.into(),
            ..JointRecord::default()
        },
        end: end.into(),
        side: None,
        operator: operator.into(),
        override_reason,
        policy: policy.clone(),
        busy: inspect::DEFAULT_BUSY,
    };
    let admitted = inspect::admit(&opts, rig, calib, &summary.out.join("manifest.json"))?;
    let report = replay::replay(
        &ReplayOptions {
            dir: summary.out.clone(),
            rig: None,
            calib: Some(calib.to_path_buf()),
            thread: None,
            truth: false,
            no_background: false,
            ply: None,
            force: false,
        },
        |_, _, _| {},
    )?;
    let mut record = inspect::record_of(&opts, &admitted, &report)?;
    if summary.stopped.is_some() {
        record.verdict = inspect::Verdict::Incomplete;
    }
    let outcome = inspect::write(db, opts.busy, &record, policy)?;
    Ok(Recorded {
        stored: outcome.written,
        note: outcome.queued.clone(),
        record,
    })
}
