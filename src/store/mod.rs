//! The results store: an embedded SQLite database of joints, inspections, per-element results,
//! calibrations, verifications and dispositions (docs/store.md). Append-only: a correction is a
//! new row that supersedes the old one; triggers refuse every UPDATE and DELETE. One
//! transaction per inspection, so a killed writer leaves it absent or complete. A busy or
//! unavailable database never loses a result: [`write_or_queue`] puts it in a spool file of
//! JSON lines next to the database, delivered (once, by UUID) by the next writer. Every
//! inspection and disposition written also enqueues a row of the outbox, which [`sync`]
//! pushes to the plant's PostgreSQL server.
//!
//! The store knows plain records only; the app layer fills them from its results.

pub mod qdas;
pub mod spc;
pub mod spool;
pub mod sync;
pub mod time;

use rusqlite::{params, Connection, ErrorCode, OpenFlags, OptionalExtension, TransactionBehavior};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// The schema version this build writes (`PRAGMA user_version`): 1 the records, 2 the outbox.
pub const SCHEMA_VERSION: i64 = 2;
/// `PRAGMA application_id` of a threadgauge store ("TGDB").
pub const APPLICATION_ID: i64 = 0x5447_4442;
/// The environment variable naming the database when `--db` is not given.
pub const DB_ENV: &str = "THREADGAUGE_DB";
/// Test hook: when set to a file path, the writer creates that file after writing an
/// inspection's rows and before committing, then waits (for the kill -9 test).
pub const PAUSE_ENV: &str = "THREADGAUGE_STORE_PAUSE_BEFORE_COMMIT";

/// Errors of the store.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// Another connection holds the write lock past the busy timeout.
    #[error("database {path}: busy (another writer holds the lock)")]
    Busy {
        /// The database file.
        path: PathBuf,
    },
    /// The file could not be opened or created.
    #[error("database {path}: cannot open: {reason}")]
    Unavailable {
        /// The database file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// The file is not an SQLite database, or is damaged.
    #[error("database {path}: not a threadgauge store or damaged ({reason}); the file was left as it is")]
    Corrupt {
        /// The database file.
        path: PathBuf,
        /// What was found.
        reason: String,
    },
    /// An SQLite database of another program.
    #[error("database {path}: an SQLite database of another program (application_id {found:#x}, tables {tables}); the file was left as it is")]
    Foreign {
        /// The database file.
        path: PathBuf,
        /// Its application id.
        found: i64,
        /// Its tables.
        tables: String,
    },
    /// Written by a newer threadgauge.
    #[error("database {path}: schema version {found} is newer than this program's {SCHEMA_VERSION}: use a newer threadgauge; the file was left as it is")]
    NewerSchema {
        /// The database file.
        path: PathBuf,
        /// Its schema version.
        found: i64,
    },
    /// The inspection may not be recorded (calibration expired, verification overdue).
    #[error("inspection refused: {0} (an engineer may record it with --override-reason TEXT)")]
    Refused(String),
    /// No such record.
    #[error("{0}")]
    NotFound(String),
    /// A record that contradicts the store (e.g. superseding an inspection twice).
    #[error("{0}")]
    Invalid(String),
    /// The spool file.
    #[error("spool {path}: {source}")]
    Spool {
        /// The spool file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// Any other SQLite error.
    #[error("database {path}: {source}")]
    Sql {
        /// The database file.
        path: PathBuf,
        /// The cause.
        source: rusqlite::Error,
    },
}

impl StoreError {
    /// True when the result should be queued rather than given up (busy or unavailable).
    pub fn is_transient(&self) -> bool {
        matches!(
            self,
            StoreError::Busy { .. } | StoreError::Unavailable { .. }
        )
    }
}

/// The verdict of an inspection.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Verdict {
    /// Every element judged passes.
    Pass,
    /// An element fails.
    Fail,
    /// Something expected was not measured.
    Incomplete,
}

impl Verdict {
    /// The word stored and printed.
    pub fn as_str(self) -> &'static str {
        match self {
            Verdict::Pass => "pass",
            Verdict::Fail => "fail",
            Verdict::Incomplete => "incomplete",
        }
    }
    /// Parses `pass|fail|incomplete`.
    pub fn parse(s: &str) -> Option<Verdict> {
        match s {
            "pass" => Some(Verdict::Pass),
            "fail" => Some(Verdict::Fail),
            "incomplete" => Some(Verdict::Incomplete),
            _ => None,
        }
    }
}

/// What QA decided about an inspected connection.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Disposition {
    /// Fit for use.
    Accepted,
    /// Scrap.
    Rejected,
    /// Cut and thread again.
    ReThread,
    /// Inspect again.
    Recheck,
}

impl Disposition {
    /// The word stored and printed.
    pub fn as_str(self) -> &'static str {
        match self {
            Disposition::Accepted => "accepted",
            Disposition::Rejected => "rejected",
            Disposition::ReThread => "re-thread",
            Disposition::Recheck => "recheck",
        }
    }
    /// Parses `accepted|rejected|re-thread|recheck`.
    pub fn parse(s: &str) -> Option<Disposition> {
        match s {
            "accepted" => Some(Disposition::Accepted),
            "rejected" => Some(Disposition::Rejected),
            "re-thread" => Some(Disposition::ReThread),
            "recheck" => Some(Disposition::Recheck),
            _ => None,
        }
    }
}

/// A joint (a length of pipe or a coupling) as the mill knows it.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct JointRecord {
    /// Pipe (joint) number.
    pub pipe_number: String,
    /// Heat or lot.
    #[serde(default)]
    pub heat_lot: Option<String>,
    /// Order number.
    #[serde(default)]
    pub order: Option<String>,
    /// Size, e.g. `3-1/2`.
    #[serde(default)]
    pub size: Option<String>,
    /// Weight, e.g. `9.3 lb/ft`.
    #[serde(default)]
    pub weight: Option<String>,
    /// Grade, e.g. `L80`.
    #[serde(default)]
    pub grade: Option<String>,
    /// Connection type, e.g. `EUE 8rd`.
    #[serde(default)]
    pub connection_type: Option<String>,
}

/// One element's result: a summary (no z range) or one window, tooth, position or section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ElementRecord {
    /// `lead_1in`, `cumulative_lead`, `taper`, `taper_1in`, `thread_height`, `pitch_diameter`, `ovality`.
    pub element: String,
    /// Scan position, where the value belongs to one.
    #[serde(default)]
    pub position: Option<u32>,
    /// Section (face/azimuth) of the position, where it belongs to one.
    #[serde(default)]
    pub section: Option<u32>,
    /// Start of the z range, mm from the box face (none for a summary).
    #[serde(default)]
    pub z_from_mm: Option<f64>,
    /// End of the z range (equal to the start for a value at one z).
    #[serde(default)]
    pub z_to_mm: Option<f64>,
    /// The measured value (mm, or mm/m for taper).
    pub value: f64,
    /// Nominal value, where the spec gives one.
    #[serde(default)]
    pub nominal: Option<f64>,
    /// Lower specification limit (absolute, same unit as the value).
    #[serde(default)]
    pub lower: Option<f64>,
    /// Upper specification limit.
    #[serde(default)]
    pub upper: Option<f64>,
    /// Standard uncertainty.
    #[serde(default)]
    pub uncertainty: Option<f64>,
    /// Distance to the lower limit (positive = inside).
    #[serde(default)]
    pub margin_low: Option<f64>,
    /// Distance to the upper limit (positive = inside).
    #[serde(default)]
    pub margin_high: Option<f64>,
    /// Inside both limits (none where not judged).
    #[serde(default)]
    pub pass: Option<bool>,
}

/// An inspection to record: everything needed to trace it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InspectionRecord {
    /// Its UUID.
    pub uuid: String,
    /// The inspection this one corrects, if any.
    #[serde(default)]
    pub supersedes: Option<String>,
    /// Why the correction.
    #[serde(default)]
    pub correction_reason: Option<String>,
    /// The joint.
    pub joint: JointRecord,
    /// `box` or `coupling`.
    pub end: String,
    /// `mill` or `field` side, if known.
    #[serde(default)]
    pub side: Option<String>,
    /// Thread form, e.g. `api-8rd`.
    pub thread_form: String,
    /// The specification and its edition the tolerances come from.
    pub spec_edition: String,
    /// sha256 of the tolerance set measured against.
    pub tolerance_hash: String,
    /// Rig name.
    pub rig: String,
    /// Calibration id (sha256 of calib.json).
    pub calibration_id: String,
    /// The verification in force (row id), if any.
    #[serde(default)]
    pub verification_id: Option<i64>,
    /// Operator.
    pub operator: String,
    /// Software version (git commit).
    pub software_version: String,
    /// Start time (store time stamp).
    pub started_at: String,
    /// End time.
    pub finished_at: String,
    /// The verdict.
    pub verdict: Verdict,
    /// The capture directory.
    pub capture_dir: String,
    /// sha256 of the capture's manifest.json.
    pub manifest_sha256: String,
    /// An engineer's reason for recording despite a refusal.
    #[serde(default)]
    pub override_reason: Option<String>,
    /// What the admission check found (refusal reasons overridden, or checked late).
    #[serde(default)]
    pub admission_note: Option<String>,
    /// The per-element results.
    pub elements: Vec<ElementRecord>,
    /// The app's full summary as JSON, kept for reports.
    #[serde(default)]
    pub summary_json: Option<String>,
}

/// A calibration as registered.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationRecord {
    /// sha256 of calib.json.
    pub id: String,
    /// Rig name.
    pub rig: String,
    /// When it was made (from the file's provenance).
    pub calibrated_at: String,
    /// Dot-check (accuracy check) figures, as JSON, if known.
    #[serde(default)]
    pub dot_check: Option<serde_json::Value>,
    /// Valid until (store time stamp).
    pub valid_until: String,
    /// Who approved it.
    pub approved_by: String,
    /// When it was added to the store.
    #[serde(default)]
    pub added_at: String,
}

/// A setting-ring or master check.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VerificationRecord {
    /// Row id (0 before it is stored).
    #[serde(default)]
    pub id: i64,
    /// Rig name.
    pub rig: String,
    /// The standard's serial number.
    pub standard_serial: String,
    /// The standard's certificate.
    pub certificate: String,
    /// Passed.
    pub pass: bool,
    /// When.
    pub at: String,
    /// By whom.
    #[serde(default)]
    pub by: Option<String>,
}

/// A disposition given to an inspection.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DispositionRecord {
    /// The inspection.
    pub inspection: String,
    /// What was decided.
    pub disposition: Disposition,
    /// By whom.
    pub by: String,
    /// When.
    pub at: String,
    /// Why, if said.
    #[serde(default)]
    pub reason: Option<String>,
}

/// An inspection read back, with what happened to it since.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StoredInspection {
    /// The record as written.
    #[serde(flatten)]
    pub record: InspectionRecord,
    /// When it was written.
    pub recorded_at: String,
    /// The inspection that corrects it, if any.
    pub superseded_by: Option<String>,
    /// Every disposition, oldest first (the last is in force).
    pub dispositions: Vec<DispositionRecord>,
}

/// Which inspections to list.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Filter {
    /// Started at or after (store time stamp).
    pub since: Option<String>,
    /// Pipe number.
    pub joint: Option<String>,
    /// Verdict.
    pub verdict: Option<Verdict>,
    /// Rig name.
    pub rig: Option<String>,
    /// Include inspections superseded by a correction.
    pub include_superseded: bool,
    /// Only the last N (by start time).
    pub last: Option<usize>,
}

/// What the admission check requires.
#[derive(Debug, Clone, PartialEq)]
pub struct AdmissionPolicy {
    /// Hours a passed verification stays in force.
    pub verification_interval_h: f64,
}

impl Default for AdmissionPolicy {
    fn default() -> Self {
        AdmissionPolicy {
            verification_interval_h: 12.0,
        }
    }
}

/// What the admission check found.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Admission {
    /// The verification in force, if any.
    pub verification_id: Option<i64>,
    /// Reasons to refuse (empty: admitted).
    pub refusals: Vec<String>,
}

/// An open store.
pub struct Store {
    conn: Connection,
    path: PathBuf,
}

const SCHEMA_V1: &str = r#"
CREATE TABLE joints (
    id INTEGER PRIMARY KEY,
    pipe_number TEXT NOT NULL,
    heat_lot TEXT, order_no TEXT, size TEXT, weight TEXT, grade TEXT, connection_type TEXT,
    recorded_at TEXT NOT NULL
);
CREATE INDEX joints_pipe ON joints(pipe_number);
CREATE TABLE calibrations (
    id TEXT PRIMARY KEY,
    rig TEXT NOT NULL,
    calibrated_at TEXT NOT NULL,
    dot_check TEXT,
    valid_until TEXT NOT NULL,
    approved_by TEXT NOT NULL,
    added_at TEXT NOT NULL
);
CREATE TABLE verifications (
    id INTEGER PRIMARY KEY,
    rig TEXT NOT NULL,
    standard_serial TEXT NOT NULL,
    certificate TEXT NOT NULL,
    pass INTEGER NOT NULL,
    at TEXT NOT NULL,
    by TEXT
);
CREATE TABLE inspections (
    uuid TEXT PRIMARY KEY,
    supersedes TEXT UNIQUE REFERENCES inspections(uuid),
    correction_reason TEXT,
    joint_id INTEGER NOT NULL REFERENCES joints(id),
    pipe_number TEXT NOT NULL,
    end_kind TEXT NOT NULL CHECK (end_kind IN ('box', 'coupling')),
    side TEXT CHECK (side IS NULL OR side IN ('mill', 'field')),
    thread_form TEXT NOT NULL,
    spec_edition TEXT NOT NULL,
    tolerance_hash TEXT NOT NULL,
    rig TEXT NOT NULL,
    calibration_id TEXT NOT NULL,
    verification_id INTEGER REFERENCES verifications(id),
    operator TEXT NOT NULL,
    software_version TEXT NOT NULL,
    started_at TEXT NOT NULL,
    finished_at TEXT NOT NULL,
    verdict TEXT NOT NULL CHECK (verdict IN ('pass', 'fail', 'incomplete')),
    capture_dir TEXT NOT NULL,
    manifest_sha256 TEXT NOT NULL,
    override_reason TEXT,
    admission_note TEXT,
    summary_json TEXT,
    recorded_at TEXT NOT NULL
);
CREATE INDEX inspections_started ON inspections(started_at);
CREATE TABLE elements (
    inspection TEXT NOT NULL REFERENCES inspections(uuid),
    seq INTEGER NOT NULL,
    element TEXT NOT NULL,
    position INTEGER, section INTEGER, z_from_mm REAL, z_to_mm REAL,
    value REAL NOT NULL, nominal REAL, lower REAL, upper REAL, uncertainty REAL,
    margin_low REAL, margin_high REAL, pass INTEGER,
    PRIMARY KEY (inspection, seq)
);
CREATE INDEX elements_element ON elements(element);
CREATE TABLE dispositions (
    id INTEGER PRIMARY KEY,
    inspection TEXT NOT NULL REFERENCES inspections(uuid),
    disposition TEXT NOT NULL CHECK (disposition IN ('accepted', 'rejected', 're-thread', 'recheck')),
    by TEXT NOT NULL,
    at TEXT NOT NULL,
    reason TEXT
);
"#;

/// Version 2: the outbox of the plant server (docs/store.md, "Plant server"). Every inspection
/// and disposition inserted enqueues a row in the same transaction (triggers); a row's
/// `delivered_at`, `attempts`, `last_attempt_at` and `last_error` are the only columns that
/// change, a delivered row stays delivered, and no row is deleted. The inspections already
/// stored are enqueued by the migration, so they are pushed too.
const SCHEMA_V2: &str = r#"
CREATE TABLE outbox (
    id INTEGER PRIMARY KEY,
    kind TEXT NOT NULL CHECK (kind IN ('inspection', 'disposition')),
    inspection TEXT NOT NULL REFERENCES inspections(uuid),
    disposition_id INTEGER REFERENCES dispositions(id),
    enqueued_at TEXT NOT NULL,
    attempts INTEGER NOT NULL DEFAULT 0,
    last_attempt_at TEXT,
    last_error TEXT,
    delivered_at TEXT
);
CREATE INDEX outbox_pending ON outbox(delivered_at, id);
INSERT INTO outbox (kind, inspection, enqueued_at)
    SELECT 'inspection', uuid, strftime('%Y-%m-%dT%H:%M:%fZ', 'now') FROM inspections ORDER BY started_at, recorded_at;
CREATE TRIGGER inspections_enqueue AFTER INSERT ON inspections BEGIN
    INSERT INTO outbox (kind, inspection, enqueued_at) VALUES ('inspection', NEW.uuid, strftime('%Y-%m-%dT%H:%M:%fZ', 'now'));
END;
CREATE TRIGGER dispositions_enqueue AFTER INSERT ON dispositions BEGIN
    INSERT INTO outbox (kind, inspection, disposition_id, enqueued_at) VALUES ('disposition', NEW.inspection, NEW.id, strftime('%Y-%m-%dT%H:%M:%fZ', 'now'));
END;
CREATE TRIGGER outbox_fixed BEFORE UPDATE OF id, kind, inspection, disposition_id, enqueued_at ON outbox BEGIN
    SELECT RAISE(ABORT, 'outbox: only delivered_at, attempts, last_attempt_at and last_error change');
END;
CREATE TRIGGER outbox_delivered_once BEFORE UPDATE OF delivered_at ON outbox WHEN OLD.delivered_at IS NOT NULL BEGIN
    SELECT RAISE(ABORT, 'outbox: a delivered row stays delivered (enqueue the inspection again to resend it)');
END;
CREATE TRIGGER outbox_no_delete BEFORE DELETE ON outbox BEGIN
    SELECT RAISE(ABORT, 'outbox rows are kept');
END;
"#;

const APPEND_ONLY_TABLES: [&str; 6] = [
    "joints",
    "calibrations",
    "verifications",
    "inspections",
    "elements",
    "dispositions",
];

fn classify(path: &Path, e: rusqlite::Error) -> StoreError {
    if let rusqlite::Error::SqliteFailure(f, msg) = &e {
        let reason = msg.clone().unwrap_or_else(|| f.to_string());
        match f.code {
            ErrorCode::DatabaseBusy | ErrorCode::DatabaseLocked => {
                return StoreError::Busy {
                    path: path.to_path_buf(),
                }
            }
            ErrorCode::NotADatabase | ErrorCode::DatabaseCorrupt => {
                return StoreError::Corrupt {
                    path: path.to_path_buf(),
                    reason,
                }
            }
            ErrorCode::CannotOpen | ErrorCode::ReadOnly | ErrorCode::PermissionDenied => {
                return StoreError::Unavailable {
                    path: path.to_path_buf(),
                    reason,
                }
            }
            _ => {}
        }
    }
    StoreError::Sql {
        path: path.to_path_buf(),
        source: e,
    }
}

/// The database file: `--db`, else `$THREADGAUGE_DB`; `None` when neither is set.
pub fn db_path(flag: Option<&Path>) -> Option<PathBuf> {
    flag.map(Path::to_path_buf).or_else(|| {
        std::env::var_os(DB_ENV)
            .filter(|v| !v.is_empty())
            .map(PathBuf::from)
    })
}

impl Store {
    /// Opens (creating and migrating if new) the store at `path`; waits at most `busy` for a
    /// lock. A file that is not a threadgauge store, or is newer, is refused and left alone.
    pub fn open(path: &Path, busy: Duration) -> Result<Store, StoreError> {
        Store::open_at_version(path, busy, SCHEMA_VERSION)
    }

    /// Opens the store like [`Store::open`] but migrates a new or older file only up to
    /// `version` (at most [`SCHEMA_VERSION`]): for tests of the migrations and for tools that
    /// make a store an older threadgauge can read.
    pub fn open_at_version(path: &Path, busy: Duration, version: i64) -> Result<Store, StoreError> {
        let target = version.clamp(1, SCHEMA_VERSION);
        if let Ok(meta) = std::fs::metadata(path) {
            if meta.is_dir() {
                return Err(StoreError::Unavailable {
                    path: path.to_path_buf(),
                    reason: "is a directory".into(),
                });
            }
            // The header is checked by SQLite itself (the first query of `migrate` fails with
            // "file is not a database"), not by reading the file here: closing a second
            // descriptor of the file would drop the POSIX locks of every SQLite connection of
            // this process to it, and another process could then checkpoint and reset the WAL
            // under them, losing their next writes.
        }
        let conn = Connection::open_with_flags(
            path,
            OpenFlags::SQLITE_OPEN_READ_WRITE
                | OpenFlags::SQLITE_OPEN_CREATE
                | OpenFlags::SQLITE_OPEN_NO_MUTEX,
        )
        .map_err(|e| classify(path, e))?;
        conn.busy_timeout(busy).map_err(|e| classify(path, e))?;
        let mut store = Store {
            conn,
            path: path.to_path_buf(),
        };
        store.migrate(target)?;
        Ok(store)
    }

    /// The database file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn sql(&self, e: rusqlite::Error) -> StoreError {
        classify(&self.path, e)
    }

    fn migrate(&mut self, target: i64) -> Result<(), StoreError> {
        let path = self.path.clone();
        let c = |e| classify(&path, e);
        let version: i64 = self
            .conn
            .query_row("PRAGMA user_version", [], |r| r.get(0))
            .map_err(c)?;
        let app: i64 = self
            .conn
            .query_row("PRAGMA application_id", [], |r| r.get(0))
            .map_err(c)?;
        let tables: Vec<String> = {
            let mut st = self
                .conn
                .prepare("SELECT name FROM sqlite_master WHERE type = 'table' ORDER BY name")
                .map_err(c)?;
            let rows = st.query_map([], |r| r.get(0)).map_err(c)?;
            rows.collect::<Result<_, _>>().map_err(c)?
        };
        if app != APPLICATION_ID && !(app == 0 && tables.is_empty()) {
            return Err(StoreError::Foreign {
                path,
                found: app,
                tables: if tables.is_empty() {
                    "none".into()
                } else {
                    tables.join(", ")
                },
            });
        }
        if version > SCHEMA_VERSION {
            return Err(StoreError::NewerSchema {
                path,
                found: version,
            });
        }
        let mode: String = self
            .conn
            .query_row("PRAGMA journal_mode = WAL", [], |r| r.get(0))
            .map_err(c)?;
        if !mode.eq_ignore_ascii_case("wal") {
            tracing::warn!("database {}: journal mode {mode}, not WAL", path.display());
        }
        self.conn
            .execute_batch("PRAGMA foreign_keys = ON; PRAGMA synchronous = FULL;")
            .map_err(c)?;
        if version >= target {
            return Ok(());
        }
        let tx = self
            .conn
            .transaction_with_behavior(TransactionBehavior::Immediate)
            .map_err(c)?;
        // Someone else may have migrated while we waited for the lock.
        let now_version: i64 = tx
            .query_row("PRAGMA user_version", [], |r| r.get(0))
            .map_err(c)?;
        if now_version < 1 {
            tx.execute_batch(SCHEMA_V1).map_err(c)?;
            for t in APPEND_ONLY_TABLES {
                tx.execute_batch(&format!(
                    "CREATE TRIGGER {t}_no_update BEFORE UPDATE ON {t} BEGIN SELECT RAISE(ABORT, '{t} is append-only: record a correction instead'); END;
                     CREATE TRIGGER {t}_no_delete BEFORE DELETE ON {t} BEGIN SELECT RAISE(ABORT, '{t} is append-only'); END;"
                ))
                .map_err(c)?;
            }
            tx.execute_batch(&format!("PRAGMA application_id = {APPLICATION_ID};"))
                .map_err(c)?;
        }
        if now_version < 2 && target >= 2 {
            tx.execute_batch(SCHEMA_V2).map_err(c)?;
        }
        if now_version < target {
            tx.execute_batch(&format!("PRAGMA user_version = {target};"))
                .map_err(c)?;
        }
        tx.commit().map_err(c)
    }

    /// Registers a calibration (a calibration id is registered once).
    pub fn add_calibration(&mut self, rec: &CalibrationRecord) -> Result<(), StoreError> {
        let dot = rec.dot_check.as_ref().map(|v| v.to_string());
        let added = if rec.added_at.is_empty() {
            time::now()
        } else {
            rec.added_at.clone()
        };
        let n = self
            .conn
            .execute(
                "INSERT OR IGNORE INTO calibrations (id, rig, calibrated_at, dot_check, valid_until, approved_by, added_at) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)",
                params![rec.id, rec.rig, rec.calibrated_at, dot, rec.valid_until, rec.approved_by, added],
            )
            .map_err(|e| self.sql(e))?;
        if n == 0 {
            return Err(StoreError::Invalid(format!(
                "calibration {} is already registered (the store is append-only)",
                rec.id
            )));
        }
        Ok(())
    }

    /// A registered calibration.
    pub fn calibration(&self, id: &str) -> Result<Option<CalibrationRecord>, StoreError> {
        self.conn
            .query_row(
                "SELECT id, rig, calibrated_at, dot_check, valid_until, approved_by, added_at FROM calibrations WHERE id = ?1",
                [id],
                |r| {
                    let dot: Option<String> = r.get(3)?;
                    Ok(CalibrationRecord {
                        id: r.get(0)?,
                        rig: r.get(1)?,
                        calibrated_at: r.get(2)?,
                        dot_check: dot.and_then(|d| serde_json::from_str(&d).ok()),
                        valid_until: r.get(4)?,
                        approved_by: r.get(5)?,
                        added_at: r.get(6)?,
                    })
                },
            )
            .optional()
            .map_err(|e| self.sql(e))
    }

    /// Records a verification; returns its id.
    pub fn add_verification(&mut self, rec: &VerificationRecord) -> Result<i64, StoreError> {
        self.conn
            .execute(
                "INSERT INTO verifications (rig, standard_serial, certificate, pass, at, by) VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
                params![rec.rig, rec.standard_serial, rec.certificate, rec.pass, rec.at, rec.by],
            )
            .map_err(|e| self.sql(e))?;
        Ok(self.conn.last_insert_rowid())
    }

    /// The latest verification of a rig at or before `at`.
    pub fn latest_verification(
        &self,
        rig: &str,
        at: &str,
    ) -> Result<Option<VerificationRecord>, StoreError> {
        self.conn
            .query_row(
                "SELECT id, rig, standard_serial, certificate, pass, at, by FROM verifications WHERE rig = ?1 AND at <= ?2 ORDER BY at DESC, id DESC LIMIT 1",
                [rig, at],
                |r| {
                    Ok(VerificationRecord {
                        id: r.get(0)?,
                        rig: r.get(1)?,
                        standard_serial: r.get(2)?,
                        certificate: r.get(3)?,
                        pass: r.get(4)?,
                        at: r.get(5)?,
                        by: r.get(6)?,
                    })
                },
            )
            .optional()
            .map_err(|e| self.sql(e))
    }

    /// Checks that an inspection on `rig` with `calibration_id` at time `at` may be recorded:
    /// the calibration registered, for this rig and not expired; the rig's last verification
    /// passed and within the interval.
    pub fn admission(
        &self,
        rig: &str,
        calibration_id: &str,
        at: &str,
        policy: &AdmissionPolicy,
    ) -> Result<Admission, StoreError> {
        let mut out = Admission::default();
        match self.calibration(calibration_id)? {
            None => out.refusals.push(format!(
                "calibration {} is not registered (threadgauge calibrations add calib.json)",
                short(calibration_id)
            )),
            Some(c) => {
                if c.valid_until.as_str() < at {
                    out.refusals.push(format!(
                        "calibration {} expired at {}",
                        short(calibration_id),
                        c.valid_until
                    ));
                }
                if c.rig != rig {
                    out.refusals.push(format!(
                        "calibration {} is registered for rig {}, not {rig}",
                        short(calibration_id),
                        c.rig
                    ));
                }
            }
        }
        match self.latest_verification(rig, at)? {
            None => out.refusals.push(format!(
                "rig {rig} has no verification (threadgauge verifications add)"
            )),
            Some(v) => {
                let due = time::plus(
                    &v.at,
                    Duration::from_secs_f64(policy.verification_interval_h.max(0.0) * 3600.0),
                )
                .unwrap_or_default();
                if !v.pass {
                    out.refusals.push(format!(
                        "the last verification of rig {rig} (standard {}, {}) failed",
                        v.standard_serial, v.at
                    ));
                } else if due.as_str() < at {
                    out.refusals.push(format!(
                        "the verification of rig {rig} is overdue: last at {}, interval {} h",
                        v.at, policy.verification_interval_h
                    ));
                } else {
                    out.verification_id = Some(v.id);
                }
            }
        }
        Ok(out)
    }

    /// Writes an inspection in one transaction (joint, inspection, elements). An inspection
    /// whose UUID is already stored is not written again; returns whether it was written.
    pub fn insert_inspection(&mut self, rec: &InspectionRecord) -> Result<bool, StoreError> {
        if let Some(e) = rec.elements.iter().find(|e| !e.value.is_finite()) {
            return Err(StoreError::Invalid(format!(
                "inspection {}: element {} has no finite value ({})",
                rec.uuid, e.element, e.value
            )));
        }
        let path = self.path.clone();
        let c = |e| classify(&path, e);
        let tx = self
            .conn
            .transaction_with_behavior(TransactionBehavior::Immediate)
            .map_err(c)?;
        let exists: bool = tx
            .query_row(
                "SELECT EXISTS (SELECT 1 FROM inspections WHERE uuid = ?1)",
                [&rec.uuid],
                |r| r.get(0),
            )
            .map_err(c)?;
        if exists {
            return Ok(false);
        }
        if let Some(old) = &rec.supersedes {
            let (found, taken): (bool, Option<String>) = tx
                .query_row(
                    "SELECT EXISTS (SELECT 1 FROM inspections WHERE uuid = ?1), (SELECT uuid FROM inspections WHERE supersedes = ?1)",
                    [old],
                    |r| Ok((r.get(0)?, r.get(1)?)),
                )
                .map_err(c)?;
            if !found {
                return Err(StoreError::NotFound(format!(
                    "inspection {old} (to supersede) is not in the store"
                )));
            }
            if let Some(t) = taken {
                return Err(StoreError::Invalid(format!(
                    "inspection {old} is already superseded by {t}: correct that one instead"
                )));
            }
        }
        let now = time::now();
        let j = &rec.joint;
        let latest: Option<(i64, JointRecord)> = tx
            .query_row(
                "SELECT id, pipe_number, heat_lot, order_no, size, weight, grade, connection_type FROM joints WHERE pipe_number = ?1 ORDER BY id DESC LIMIT 1",
                [&j.pipe_number],
                |r| {
                    Ok((
                        r.get(0)?,
                        JointRecord {
                            pipe_number: r.get(1)?,
                            heat_lot: r.get(2)?,
                            order: r.get(3)?,
                            size: r.get(4)?,
                            weight: r.get(5)?,
                            grade: r.get(6)?,
                            connection_type: r.get(7)?,
                        },
                    ))
                },
            )
            .optional()
            .map_err(c)?;
        // A joint row is added when the pipe is new or what is known of it changed; details
        // not given this time are taken from the latest row.
        let merged = match &latest {
            Some((_, old)) => JointRecord {
                pipe_number: j.pipe_number.clone(),
                heat_lot: j.heat_lot.clone().or(old.heat_lot.clone()),
                order: j.order.clone().or(old.order.clone()),
                size: j.size.clone().or(old.size.clone()),
                weight: j.weight.clone().or(old.weight.clone()),
                grade: j.grade.clone().or(old.grade.clone()),
                connection_type: j.connection_type.clone().or(old.connection_type.clone()),
            },
            None => j.clone(),
        };
        let joint_id = match &latest {
            Some((id, old)) if *old == merged => *id,
            _ => {
                tx.execute(
                    "INSERT INTO joints (pipe_number, heat_lot, order_no, size, weight, grade, connection_type, recorded_at) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
                    params![merged.pipe_number, merged.heat_lot, merged.order, merged.size, merged.weight, merged.grade, merged.connection_type, now],
                )
                .map_err(c)?;
                tx.last_insert_rowid()
            }
        };
        tx.execute(
            "INSERT INTO inspections (uuid, supersedes, correction_reason, joint_id, pipe_number, end_kind, side, thread_form, spec_edition, tolerance_hash, rig, calibration_id, verification_id, operator, software_version, started_at, finished_at, verdict, capture_dir, manifest_sha256, override_reason, admission_note, summary_json, recorded_at)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16, ?17, ?18, ?19, ?20, ?21, ?22, ?23, ?24)",
            params![
                rec.uuid, rec.supersedes, rec.correction_reason, joint_id, j.pipe_number, rec.end, rec.side,
                rec.thread_form, rec.spec_edition, rec.tolerance_hash, rec.rig, rec.calibration_id,
                rec.verification_id, rec.operator, rec.software_version, rec.started_at, rec.finished_at,
                rec.verdict.as_str(), rec.capture_dir, rec.manifest_sha256, rec.override_reason,
                rec.admission_note, rec.summary_json, now
            ],
        )
        .map_err(c)?;
        {
            let mut st = tx
                .prepare(
                    "INSERT INTO elements (inspection, seq, element, position, section, z_from_mm, z_to_mm, value, nominal, lower, upper, uncertainty, margin_low, margin_high, pass)
                     VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15)",
                )
                .map_err(c)?;
            for (i, e) in rec.elements.iter().enumerate() {
                st.execute(params![
                    rec.uuid,
                    i as i64,
                    e.element,
                    e.position,
                    e.section,
                    e.z_from_mm,
                    e.z_to_mm,
                    e.value,
                    e.nominal,
                    e.lower,
                    e.upper,
                    e.uncertainty,
                    e.margin_low,
                    e.margin_high,
                    e.pass
                ])
                .map_err(c)?;
            }
        }
        if let Some(marker) = std::env::var_os(PAUSE_ENV) {
            // Test hook (docs/store.md): the rows are written, the commit is not.
            let _ = std::fs::write(&marker, rec.uuid.as_bytes());
            std::thread::sleep(Duration::from_secs(600));
        }
        tx.commit().map_err(c)?;
        Ok(true)
    }

    /// Records a disposition of a stored inspection.
    pub fn dispose(&mut self, rec: &DispositionRecord) -> Result<(), StoreError> {
        if self.inspection(&rec.inspection)?.is_none() {
            return Err(StoreError::NotFound(format!(
                "inspection {} is not in the store",
                rec.inspection
            )));
        }
        self.conn
            .execute(
                "INSERT INTO dispositions (inspection, disposition, by, at, reason) VALUES (?1, ?2, ?3, ?4, ?5)",
                params![rec.inspection, rec.disposition.as_str(), rec.by, rec.at, rec.reason],
            )
            .map_err(|e| self.sql(e))?;
        Ok(())
    }

    /// Resolves a UUID or a unique prefix of one (at least 4 characters).
    pub fn resolve(&self, id: &str) -> Result<String, StoreError> {
        if id.len() < 4 {
            return Err(StoreError::Invalid(format!(
                "inspection id {id:?}: give at least 4 characters of the UUID"
            )));
        }
        let mut st = self
            .conn
            .prepare("SELECT uuid FROM inspections WHERE uuid LIKE ?1 || '%' ESCAPE '\\' LIMIT 2")
            .map_err(|e| self.sql(e))?;
        let pat = id
            .replace('\\', "\\\\")
            .replace('%', "\\%")
            .replace('_', "\\_");
        let found: Vec<String> = st
            .query_map([pat], |r| r.get(0))
            .and_then(|rows| rows.collect())
            .map_err(|e| self.sql(e))?;
        match found.as_slice() {
            [one] => Ok(one.clone()),
            [] => Err(StoreError::NotFound(format!(
                "no inspection {id} in {}",
                self.path.display()
            ))),
            _ => Err(StoreError::Invalid(format!(
                "inspection id {id} is ambiguous: give more of the UUID"
            ))),
        }
    }

    /// One inspection with its elements, supersession and dispositions.
    pub fn inspection(&self, uuid: &str) -> Result<Option<StoredInspection>, StoreError> {
        let mut list = self.query("WHERE i.uuid = ?1", &[&uuid as &dyn rusqlite::ToSql], true)?;
        Ok(list.pop())
    }

    /// Inspections matching the filter, oldest first; elements included.
    pub fn list(&self, f: &Filter) -> Result<Vec<StoredInspection>, StoreError> {
        let mut clauses = Vec::new();
        let mut args: Vec<Box<dyn rusqlite::ToSql>> = Vec::new();
        if let Some(s) = &f.since {
            args.push(Box::new(s.clone()));
            clauses.push(format!("i.started_at >= ?{}", args.len()));
        }
        if let Some(j) = &f.joint {
            args.push(Box::new(j.clone()));
            clauses.push(format!("i.pipe_number = ?{}", args.len()));
        }
        if let Some(v) = f.verdict {
            args.push(Box::new(v.as_str()));
            clauses.push(format!("i.verdict = ?{}", args.len()));
        }
        if let Some(r) = &f.rig {
            args.push(Box::new(r.clone()));
            clauses.push(format!("i.rig = ?{}", args.len()));
        }
        if !f.include_superseded {
            clauses.push(
                "NOT EXISTS (SELECT 1 FROM inspections s WHERE s.supersedes = i.uuid)".into(),
            );
        }
        let filter = if clauses.is_empty() {
            String::new()
        } else {
            format!("WHERE {}", clauses.join(" AND "))
        };
        let refs: Vec<&dyn rusqlite::ToSql> = args.iter().map(|b| b.as_ref()).collect();
        let mut all = self.query(&filter, &refs, true)?;
        if let Some(n) = f.last {
            let skip = all.len().saturating_sub(n);
            all.drain(..skip);
        }
        Ok(all)
    }

    fn query(
        &self,
        filter: &str,
        args: &[&dyn rusqlite::ToSql],
        with_elements: bool,
    ) -> Result<Vec<StoredInspection>, StoreError> {
        let sql = format!(
            "SELECT i.uuid, i.supersedes, i.correction_reason, j.pipe_number, j.heat_lot, j.order_no, j.size, j.weight, j.grade, j.connection_type,
                    i.end_kind, i.side, i.thread_form, i.spec_edition, i.tolerance_hash, i.rig, i.calibration_id, i.verification_id,
                    i.operator, i.software_version, i.started_at, i.finished_at, i.verdict, i.capture_dir, i.manifest_sha256,
                    i.override_reason, i.admission_note, i.summary_json, i.recorded_at,
                    (SELECT s.uuid FROM inspections s WHERE s.supersedes = i.uuid)
             FROM inspections i JOIN joints j ON j.id = i.joint_id {filter}
             ORDER BY i.started_at, i.recorded_at"
        );
        let mut st = self.conn.prepare(&sql).map_err(|e| self.sql(e))?;
        let rows = st
            .query_map(args, |r| {
                let verdict: String = r.get(22)?;
                Ok(StoredInspection {
                    record: InspectionRecord {
                        uuid: r.get(0)?,
                        supersedes: r.get(1)?,
                        correction_reason: r.get(2)?,
                        joint: JointRecord {
                            pipe_number: r.get(3)?,
                            heat_lot: r.get(4)?,
                            order: r.get(5)?,
                            size: r.get(6)?,
                            weight: r.get(7)?,
                            grade: r.get(8)?,
                            connection_type: r.get(9)?,
                        },
                        end: r.get(10)?,
                        side: r.get(11)?,
                        thread_form: r.get(12)?,
                        spec_edition: r.get(13)?,
                        tolerance_hash: r.get(14)?,
                        rig: r.get(15)?,
                        calibration_id: r.get(16)?,
                        verification_id: r.get(17)?,
                        operator: r.get(18)?,
                        software_version: r.get(19)?,
                        started_at: r.get(20)?,
                        finished_at: r.get(21)?,
                        verdict: Verdict::parse(&verdict).unwrap_or(Verdict::Incomplete),
                        capture_dir: r.get(23)?,
                        manifest_sha256: r.get(24)?,
                        override_reason: r.get(25)?,
                        admission_note: r.get(26)?,
                        summary_json: r.get(27)?,
                        elements: Vec::new(),
                    },
                    recorded_at: r.get(28)?,
                    superseded_by: r.get(29)?,
                    dispositions: Vec::new(),
                })
            })
            .map_err(|e| self.sql(e))?;
        let mut out: Vec<StoredInspection> =
            rows.collect::<Result<_, _>>().map_err(|e| self.sql(e))?;
        for s in &mut out {
            if with_elements {
                s.record.elements = self.elements(&s.record.uuid)?;
            }
            s.dispositions = self.dispositions(&s.record.uuid)?;
        }
        Ok(out)
    }

    fn elements(&self, uuid: &str) -> Result<Vec<ElementRecord>, StoreError> {
        let mut st = self
            .conn
            .prepare_cached(
                "SELECT element, position, section, z_from_mm, z_to_mm, value, nominal, lower, upper, uncertainty, margin_low, margin_high, pass
                 FROM elements WHERE inspection = ?1 ORDER BY seq",
            )
            .map_err(|e| self.sql(e))?;
        let rows = st
            .query_map([uuid], |r| {
                Ok(ElementRecord {
                    element: r.get(0)?,
                    position: r.get(1)?,
                    section: r.get(2)?,
                    z_from_mm: r.get(3)?,
                    z_to_mm: r.get(4)?,
                    value: r.get(5)?,
                    nominal: r.get(6)?,
                    lower: r.get(7)?,
                    upper: r.get(8)?,
                    uncertainty: r.get(9)?,
                    margin_low: r.get(10)?,
                    margin_high: r.get(11)?,
                    pass: r.get(12)?,
                })
            })
            .map_err(|e| self.sql(e))?;
        rows.collect::<Result<_, _>>().map_err(|e| self.sql(e))
    }

    fn dispositions(&self, uuid: &str) -> Result<Vec<DispositionRecord>, StoreError> {
        let mut st = self
            .conn
            .prepare_cached(
                "SELECT inspection, disposition, by, at, reason FROM dispositions WHERE inspection = ?1 ORDER BY at, id",
            )
            .map_err(|e| self.sql(e))?;
        let rows = st
            .query_map([uuid], |r| {
                let d: String = r.get(1)?;
                Ok(DispositionRecord {
                    inspection: r.get(0)?,
                    disposition: Disposition::parse(&d).unwrap_or(Disposition::Recheck),
                    by: r.get(2)?,
                    at: r.get(3)?,
                    reason: r.get(4)?,
                })
            })
            .map_err(|e| self.sql(e))?;
        rows.collect::<Result<_, _>>().map_err(|e| self.sql(e))
    }

    /// Runs SQLite's integrity check; `Ok(())` when the database is sound.
    pub fn integrity_check(&self) -> Result<(), StoreError> {
        let r: String = self
            .conn
            .query_row("PRAGMA integrity_check", [], |r| r.get(0))
            .map_err(|e| self.sql(e))?;
        if r == "ok" {
            Ok(())
        } else {
            Err(StoreError::Corrupt {
                path: self.path.clone(),
                reason: r,
            })
        }
    }
}

/// The first 12 characters of an id, for messages.
pub fn short(id: &str) -> &str {
    id.get(..12).unwrap_or(id)
}

/// What happened to a result handed to [`write_or_queue`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct WriteOutcome {
    /// The inspection's UUID.
    pub uuid: String,
    /// Written to the database now.
    pub written: bool,
    /// Queued in the spool file (with why).
    pub queued: Option<String>,
    /// The spool file.
    pub spool: String,
    /// Earlier queued results delivered now.
    pub delivered_from_spool: usize,
    /// Results still waiting in the spool.
    pub still_queued: usize,
}

/// Delivers the spool, then writes `rec`; if the database is busy or unavailable the record is
/// appended to the spool instead (nothing is lost). Other errors (a foreign or newer file) are
/// returned after the record was queued too.
pub fn write_or_queue(
    path: &Path,
    busy: Duration,
    rec: &InspectionRecord,
    policy: &AdmissionPolicy,
) -> Result<WriteOutcome, Box<(StoreError, WriteOutcome)>> {
    let spool_path = spool::spool_path(path);
    let mut out = WriteOutcome {
        uuid: rec.uuid.clone(),
        written: false,
        queued: None,
        spool: spool_path.display().to_string(),
        delivered_from_spool: 0,
        still_queued: 0,
    };
    let attempt = (|| {
        let mut store = Store::open(path, busy)?;
        let d = spool::deliver(&mut store, policy)?;
        out.delivered_from_spool = d.delivered;
        store.insert_inspection(rec)
    })();
    match attempt {
        Ok(_) => {
            out.written = true;
            out.still_queued = spool::count(&spool_path).unwrap_or(0);
            Ok(out)
        }
        Err(e) => {
            if let Err(se) = spool::append(&spool_path, rec) {
                return Err(Box::new((se, out)));
            }
            out.queued = Some(e.to_string());
            out.still_queued = spool::count(&spool_path).unwrap_or(0);
            if e.is_transient() {
                Ok(out)
            } else {
                Err(Box::new((e, out)))
            }
        }
    }
}

/// Opens `path` read-only and returns its schema version, refusing a file that is not a
/// threadgauge store or is newer than this program (nothing is created or migrated).
pub fn probe(path: &Path) -> Result<i64, StoreError> {
    let conn = Connection::open_with_flags(
        path,
        OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX,
    )
    .map_err(|e| classify(path, e))?;
    let c = |e| classify(path, e);
    let app: i64 = conn
        .query_row("PRAGMA application_id", [], |r| r.get(0))
        .map_err(c)?;
    let version: i64 = conn
        .query_row("PRAGMA user_version", [], |r| r.get(0))
        .map_err(c)?;
    if app != APPLICATION_ID {
        return Err(StoreError::Foreign {
            path: path.to_path_buf(),
            found: app,
            tables: "not checked".into(),
        });
    }
    if version > SCHEMA_VERSION {
        return Err(StoreError::NewerSchema {
            path: path.to_path_buf(),
            found: version,
        });
    }
    Ok(version)
}
