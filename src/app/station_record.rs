//! Recording an operator station's inspection (a live scan) into the results store: the
//! admission check before the stage moves (`app::inspect::admit_before_capture`), the scan's
//! connection mapped to the store's record as `scan --db` maps it
//! and recorded by `app::inspect::record_scan`, written or queued when the store is busy
//! (nothing lost).

use crate::app::inspect::{
    self, AdmissionPolicy, Admitted, InspectError, InspectOptions, InspectionRecord, JointRecord,
};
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

/// The store options of an inspection of `pipe_number` / `end` by `operator`.
pub fn options(
    db: &Path,
    policy: &AdmissionPolicy,
    pipe_number: &str,
    end: &str,
    operator: &str,
    override_reason: Option<String>,
) -> InspectOptions {
    InspectOptions {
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
    }
}

/// Records a finished scan; `short_positions`: a note for each position still short of
/// measured frames after its retakes (stored with the connection's notes; a passing scan with
/// any is recorded `incomplete`).
pub fn record(
    opts: &InspectOptions,
    admitted: &Admitted,
    thread: &str,
    summary: &ScanSummary,
    short_positions: &[String],
) -> Result<Recorded, InspectError> {
    let (record, outcome) = inspect::record_scan(opts, admitted, thread, summary, short_positions)?;
    Ok(Recorded {
        stored: outcome.written,
        note: outcome.queued.clone(),
        record,
    })
}
