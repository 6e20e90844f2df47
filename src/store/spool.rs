//! The spool: inspections that could not be written (database busy or unavailable), one JSON
//! line each, in `<db>.spool.jsonl` next to the database. The next writer delivers them; a
//! UUID already stored is skipped, so a result is stored exactly once however often delivery
//! is tried or interrupted.

use super::{AdmissionPolicy, InspectionRecord, Store, StoreError};
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};

/// The note of a record whose admission could not be checked when it was queued.
pub const NOT_CHECKED: &str = "not checked: the store was unavailable";

/// The spool file of a database.
pub fn spool_path(db: &Path) -> PathBuf {
    let mut s = db.as_os_str().to_os_string();
    s.push(".spool.jsonl");
    PathBuf::from(s)
}

fn err(path: &Path, source: std::io::Error) -> StoreError {
    StoreError::Spool {
        path: path.to_path_buf(),
        source,
    }
}

/// Where queued records go that the store refuses for good (e.g. superseding an inspection
/// that is not there): kept for a person, out of the way of the others.
pub fn rejected_path(db: &Path) -> PathBuf {
    let mut s = db.as_os_str().to_os_string();
    s.push(".spool.rejected.jsonl");
    PathBuf::from(s)
}

/// Appends a record to the spool and syncs it to disk.
pub fn append(path: &Path, rec: &InspectionRecord) -> Result<(), StoreError> {
    let mut line =
        serde_json::to_string(rec).map_err(|e| err(path, std::io::Error::other(e.to_string())))?;
    line.push('\n');
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(|e| err(path, e))?;
    f.write_all(line.as_bytes()).map_err(|e| err(path, e))?;
    f.sync_all().map_err(|e| err(path, e))
}

/// Records waiting in the spool (and in spool files a killed delivery left).
pub fn count(path: &Path) -> Result<usize, StoreError> {
    let mut n = 0;
    for f in spool_files(path)? {
        n += read(&f)?.0.len();
    }
    Ok(n)
}

/// The spool and the files of deliveries that were interrupted.
fn spool_files(path: &Path) -> Result<Vec<PathBuf>, StoreError> {
    let mut out = Vec::new();
    if path.exists() {
        out.push(path.to_path_buf());
    }
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let prefix = format!(
        "{}.taking.",
        path.file_name()
            .map(|n| n.to_string_lossy())
            .unwrap_or_default()
    );
    if let Ok(rd) = std::fs::read_dir(&dir) {
        for e in rd.flatten() {
            if e.file_name().to_string_lossy().starts_with(&prefix) {
                out.push(e.path());
            }
        }
    }
    Ok(out)
}

/// Reads a spool file: the records and the lines that could not be read (kept, named in a
/// warning, never dropped).
fn read(path: &Path) -> Result<(Vec<InspectionRecord>, Vec<String>), StoreError> {
    let f = match std::fs::File::open(path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok((Vec::new(), Vec::new())),
        Err(e) => return Err(err(path, e)),
    };
    let mut recs = Vec::new();
    let mut bad = Vec::new();
    for line in std::io::BufReader::new(f).lines() {
        let line = line.map_err(|e| err(path, e))?;
        if line.trim().is_empty() {
            continue;
        }
        match serde_json::from_str(&line) {
            Ok(r) => recs.push(r),
            Err(_) => bad.push(line),
        }
    }
    Ok((recs, bad))
}

/// What a delivery did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Delivery {
    /// Records written to the database now.
    pub delivered: usize,
    /// Records found already stored (an earlier, interrupted delivery wrote them).
    pub already_stored: usize,
    /// Records the store refused for good, moved to [`rejected_path`].
    pub rejected: usize,
}

/// Delivers every queued record to `store`, one transaction each; what cannot be delivered
/// goes back to the spool.
pub fn deliver(store: &mut Store, policy: &AdmissionPolicy) -> Result<Delivery, StoreError> {
    let path = spool_path(store.path());
    let mut out = Delivery::default();
    // Take the spool first, so that records queued meanwhile go to a new spool file.
    if path.exists() {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0);
        let taken = PathBuf::from(format!(
            "{}.taking.{}.{nanos}",
            path.display(),
            std::process::id()
        ));
        match std::fs::rename(&path, &taken) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(err(&path, e)),
        }
    }
    for file in spool_files(&path)? {
        if file == path {
            continue;
        }
        let (recs, bad) = read(&file)?;
        for line in &bad {
            tracing::warn!(
                "spool {}: a line that is not an inspection record was kept: {line}",
                file.display()
            );
        }
        let mut left: Vec<InspectionRecord> = Vec::new();
        let mut failure: Option<StoreError> = None;
        for mut rec in recs {
            if failure.is_some() {
                left.push(rec);
                continue;
            }
            if rec.admission_note.as_deref() == Some(NOT_CHECKED) {
                match store.admission(&rec.rig, &rec.calibration_id, &rec.started_at, policy) {
                    Ok(a) => {
                        rec.verification_id = rec.verification_id.or(a.verification_id);
                        rec.admission_note = Some(if a.refusals.is_empty() {
                            "checked at delivery from the spool: admitted".into()
                        } else {
                            format!(
                                "checked at delivery from the spool: would have been refused: {}",
                                a.refusals.join("; ")
                            )
                        });
                    }
                    Err(e) => {
                        failure = Some(e);
                        left.push(rec);
                        continue;
                    }
                }
            }
            match store.insert_inspection(&rec) {
                Ok(true) => out.delivered += 1,
                Ok(false) => out.already_stored += 1,
                Err(e @ (StoreError::Invalid(_) | StoreError::NotFound(_))) => {
                    let bad = rejected_path(store.path());
                    tracing::warn!(
                        "spool: inspection {} refused by the store ({e}); kept in {}",
                        rec.uuid,
                        bad.display()
                    );
                    append(&bad, &rec)?;
                    out.rejected += 1;
                }
                Err(e) => {
                    failure = Some(e);
                    left.push(rec);
                }
            }
        }
        // Put back what was not delivered (and unreadable lines) before removing the file.
        for rec in &left {
            append(&path, rec)?;
        }
        if !bad.is_empty() {
            let mut f = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(&path)
                .map_err(|e| err(&path, e))?;
            for line in &bad {
                writeln!(f, "{line}").map_err(|e| err(&path, e))?;
            }
            f.sync_all().map_err(|e| err(&path, e))?;
        }
        match std::fs::remove_file(&file) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(err(&file, e)),
        }
        if let Some(e) = failure {
            return Err(e);
        }
    }
    Ok(out)
}
