//! The results store against real SQLite files: write, read back, export, supersede,
//! admission refusal and override, a busy database, a killed writer, bad files.

use crate::store_support;

use std::path::Path;
use std::process::Command;
use std::time::Duration;
use store_support::record;
use threadgauge::app::inspect;
use threadgauge::store::{
    self, spool, AdmissionPolicy, CalibrationRecord, Filter, Store, StoreError, VerificationRecord,
};

const BUSY: Duration = Duration::from_millis(200);

fn open(p: &Path) -> Store {
    Store::open(p, BUSY).expect("open store")
}

#[test]
fn an_inspection_is_written_read_back_and_exported() {
    let dir = tempfile::tempdir().expect("tempdir");
    let db = dir.path().join("tg.db");
    let rec = record("J-1001", "2026-12-18T08:00:00.000Z", 63.1);
    let mut s = open(&db);
    assert!(s.insert_inspection(&rec).expect("insert"));
    // The same UUID again is not a second inspection.
    assert!(!s.insert_inspection(&rec).expect("insert again"));
    drop(s);
    let s = open(&db);
    let back = s.inspection(&rec.uuid).expect("read").expect("present");
    assert_eq!(back.record, rec);
    assert!(back.superseded_by.is_none());
    let mode: String = rusqlite::Connection::open(&db)
        .expect("raw")
        .query_row("PRAGMA journal_mode", [], |r| r.get(0))
        .expect("mode");
    assert_eq!(mode, "wal");
    let list = s.list(&Filter::default()).expect("list");
    assert_eq!(list.len(), 1);
    let csv = inspect::export_csv(&list);
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 3, "{csv}");
    assert!(lines[0].starts_with("inspection,supersedes,joint,end"));
    assert!(
        lines[1].contains(&rec.uuid) && lines[1].contains(",taper,") && lines[1].contains(",63.1,")
    );
    assert!(lines[2].contains(",lead_1in,,,3,28.4,0.012,"));
    let json = serde_json::to_string(&list).expect("json");
    let parsed: Vec<threadgauge::store::StoredInspection> =
        serde_json::from_str(&json).expect("parse");
    assert_eq!(parsed[0].record, rec);
    // Filters.
    let f = Filter {
        joint: Some("J-9".into()),
        ..Default::default()
    };
    assert!(s.list(&f).expect("list").is_empty());
    let f = Filter {
        since: Some("2026-12-18T09:00:00.000Z".into()),
        ..Default::default()
    };
    assert!(s.list(&f).expect("list").is_empty());
}

#[test]
fn a_correction_supersedes_and_nothing_is_overwritten() {
    let dir = tempfile::tempdir().expect("tempdir");
    let db = dir.path().join("tg.db");
    let rec = record("J-1002", "2026-12-18T08:00:00.000Z", 63.0);
    open(&db).insert_inspection(&rec).expect("insert");
    let new = inspect::supersede(&db, &rec.uuid[..8], "wrong joint number", |r| {
        r.joint.pipe_number = "J-1003".into()
    })
    .expect("supersede");
    let s = open(&db);
    let current = s.list(&Filter::default()).expect("list");
    assert_eq!(current.len(), 1);
    assert_eq!(current[0].record.uuid, new.uuid);
    assert_eq!(
        current[0].record.supersedes.as_deref(),
        Some(rec.uuid.as_str())
    );
    assert_eq!(current[0].record.joint.pipe_number, "J-1003");
    let all = s
        .list(&Filter {
            include_superseded: true,
            ..Default::default()
        })
        .expect("list all");
    assert_eq!(all.len(), 2);
    let old = s.inspection(&rec.uuid).expect("read").expect("old kept");
    assert_eq!(old.superseded_by.as_deref(), Some(new.uuid.as_str()));
    assert_eq!(old.record.joint.pipe_number, "J-1002");
    // A second correction of the same record is refused: correct the newest instead.
    let again = inspect::supersede(&db, &rec.uuid, "again", |_| {});
    assert!(again.is_err());
    // The tables refuse updates and deletes.
    let raw = rusqlite::Connection::open(&db).expect("raw");
    let e = raw
        .execute("UPDATE inspections SET verdict = 'pass'", [])
        .expect_err("update refused");
    assert!(e.to_string().contains("append-only"), "{e}");
    assert!(raw.execute("DELETE FROM elements", []).is_err());
    // Dispositions are appended; the last is in force.
    inspect::dispose(&db, &new.uuid, store::Disposition::Recheck, "QA Lee", None).expect("dispose");
    inspect::dispose(
        &db,
        &new.uuid,
        store::Disposition::Accepted,
        "QA Lee",
        Some("rechecked".into()),
    )
    .expect("dispose");
    let shown = inspect::show(&db, &new.uuid).expect("show");
    assert_eq!(shown.dispositions.len(), 2);
    assert_eq!(
        shown.dispositions[1].disposition,
        store::Disposition::Accepted
    );
}

fn write_files(dir: &Path) -> (std::path::PathBuf, std::path::PathBuf) {
    let calib = dir.join("calib.json");
    std::fs::write(&calib, b"{\"a calibration\": 1}").expect("calib");
    let manifest = dir.join("manifest.json");
    std::fs::write(&manifest, b"{\"frames\": []}").expect("manifest");
    (calib, manifest)
}

fn options(db: &Path, override_reason: Option<&str>) -> inspect::InspectOptions {
    inspect::InspectOptions {
        db: db.to_path_buf(),
        joint: store::JointRecord {
            pipe_number: "J-7".into(),
            ..Default::default()
        },
        end: "box".into(),
        side: None,
        operator: "Ana".into(),
        override_reason: override_reason.map(String::from),
        policy: AdmissionPolicy {
            verification_interval_h: 8.0,
        },
        busy: BUSY,
    }
}

#[test]
fn an_expired_calibration_is_refused_and_an_override_is_recorded() {
    let dir = tempfile::tempdir().expect("tempdir");
    let db = dir.path().join("tg.db");
    let (calib, manifest) = write_files(dir.path());
    let id = inspect::sha256_file(&calib).expect("sha");
    let mut s = open(&db);
    s.add_calibration(&CalibrationRecord {
        id: id.clone(),
        rig: "rig-a".into(),
        calibrated_at: "2026-01-01T00:00:00.000Z".into(),
        dot_check: None,
        valid_until: "2026-06-01T00:00:00.000Z".into(),
        approved_by: "Eng Kim".into(),
        added_at: String::new(),
    })
    .expect("calibration");
    s.add_verification(&VerificationRecord {
        id: 0,
        rig: "rig-a".into(),
        standard_serial: "RING-88".into(),
        certificate: "CERT-1".into(),
        pass: true,
        at: store::time::now(),
        by: None,
    })
    .expect("verification");
    drop(s);
    let refused = inspect::admit(&options(&db, None), "rig-a", &calib, &manifest)
        .expect_err("expired calibration refused");
    let text = refused.to_string();
    assert!(
        text.contains("expired at 2026-06-01") && text.contains("--override-reason"),
        "{text}"
    );
    assert!(matches!(
        refused,
        inspect::InspectError::Store(StoreError::Refused(_))
    ));

    let o = options(&db, Some("line stop approved by Eng Kim, recal booked"));
    let a = inspect::admit(&o, "rig-a", &calib, &manifest).expect("override admits");
    assert!(a.verification_id.is_some());
    let mut rec = record("J-7", &a.started_at, 63.0);
    rec.calibration_id = a.calibration_id.clone();
    rec.override_reason = o.override_reason.clone();
    rec.admission_note = a.note.clone();
    let out = inspect::write(&db, BUSY, &rec, &o.policy).expect("write");
    assert!(out.written);
    let back = inspect::show(&db, &rec.uuid).expect("show");
    assert_eq!(
        back.record.override_reason.as_deref(),
        Some("line stop approved by Eng Kim, recal booked")
    );
    assert!(back
        .record
        .admission_note
        .as_deref()
        .is_some_and(|n| n.contains("expired")));

    // An overdue verification is refused as well (a fresh, valid calibration).
    let mut s = open(&db);
    std::fs::write(&calib, b"{\"a new calibration\": 2}").expect("calib");
    s.add_calibration(&CalibrationRecord {
        id: inspect::sha256_file(&calib).expect("sha"),
        rig: "rig-a".into(),
        calibrated_at: "2026-01-01T00:00:00.000Z".into(),
        dot_check: None,
        valid_until: "2999-01-01T00:00:00.000Z".into(),
        approved_by: "Eng Kim".into(),
        added_at: String::new(),
    })
    .expect("calibration");
    s.add_verification(&VerificationRecord {
        id: 0,
        rig: "rig-b".into(),
        standard_serial: "RING-9".into(),
        certificate: "CERT-2".into(),
        pass: true,
        at: "2026-01-01T00:00:00.000Z".into(),
        by: None,
    })
    .expect("verification");
    drop(s);
    assert!(inspect::admit(&options(&db, None), "rig-a", &calib, &manifest).is_ok());
    let e = inspect::admit(&options(&db, None), "rig-b", &calib, &manifest).expect_err("overdue");
    assert!(
        e.to_string().contains("overdue") || e.to_string().contains("registered for rig rig-a"),
        "{e}"
    );
}

#[test]
fn a_busy_database_queues_and_a_later_write_delivers_exactly_once() {
    let dir = tempfile::tempdir().expect("tempdir");
    let db = dir.path().join("tg.db");
    drop(open(&db));
    let policy = AdmissionPolicy::default();
    let first = record("J-1", "2026-12-18T08:00:00.000Z", 63.0);
    {
        let holder = rusqlite::Connection::open(&db).expect("holder");
        holder.execute_batch("BEGIN IMMEDIATE").expect("lock");
        let out = inspect::write(&db, BUSY, &first, &policy).expect("queued, not an error");
        assert!(!out.written);
        assert!(
            out.queued.as_deref().is_some_and(|q| q.contains("busy")),
            "{out:?}"
        );
        assert_eq!(out.still_queued, 1);
        holder.execute_batch("ROLLBACK").expect("unlock");
    }
    assert!(open(&db).inspection(&first.uuid).expect("read").is_none());
    // A copy left by an interrupted delivery: still stored once.
    let sp = spool::spool_path(&db);
    let taken = std::path::PathBuf::from(format!("{}.taking.1.1", sp.display()));
    std::fs::copy(&sp, &taken).expect("copy");
    let second = record("J-2", "2026-12-18T08:10:00.000Z", 63.2);
    let out = inspect::write(&db, BUSY, &second, &policy).expect("write");
    assert!(out.written);
    assert_eq!(out.delivered_from_spool, 1);
    assert_eq!(out.still_queued, 0);
    assert!(!sp.exists() && !taken.exists());
    let s = open(&db);
    let all = s.list(&Filter::default()).expect("list");
    let ids: Vec<&str> = all.iter().map(|i| i.record.uuid.as_str()).collect();
    assert_eq!(ids, vec![first.uuid.as_str(), second.uuid.as_str()]);
    assert_eq!(all[0].record.elements, first.elements);
    // Delivering again changes nothing.
    drop(s);
    assert_eq!(
        inspect::deliver(&db, BUSY, &policy).expect("deliver"),
        (0, 0)
    );
    assert_eq!(open(&db).list(&Filter::default()).expect("list").len(), 2);
}

#[test]
fn an_unavailable_database_queues_the_result() {
    let dir = tempfile::tempdir().expect("tempdir");
    let db = dir.path().join("no-such-dir").join("tg.db");
    let rec = record("J-3", "2026-12-18T08:00:00.000Z", 63.0);
    let spool_dir = db.parent().expect("parent");
    std::fs::create_dir(spool_dir).expect("dir");
    // A directory where the database should be: cannot be opened.
    std::fs::create_dir(&db).expect("dir as db");
    let out = inspect::write(&db, BUSY, &rec, &AdmissionPolicy::default()).expect("queued");
    assert!(!out.written && out.still_queued == 1, "{out:?}");
    std::fs::remove_dir(&db).expect("rm");
    let (n, left) = inspect::deliver(&db, BUSY, &AdmissionPolicy::default()).expect("deliver");
    assert_eq!((n, left), (1, 0));
    assert!(open(&db).inspection(&rec.uuid).expect("read").is_some());
}

#[test]
fn a_writer_killed_mid_inspection_leaves_the_database_consistent() {
    let dir = tempfile::tempdir().expect("tempdir");
    let db = dir.path().join("tg.db");
    let before = record("J-0", "2026-12-18T07:00:00.000Z", 63.0);
    open(&db).insert_inspection(&before).expect("insert");
    let rec = record("J-K", "2026-12-18T08:00:00.000Z", 63.0);
    spool::append(&spool::spool_path(&db), &rec).expect("spool");
    let marker = dir.path().join("paused");
    let mut child = Command::new(env!("CARGO_BIN_EXE_threadgauge"))
        .args(["inspections", "deliver", "--db"])
        .arg(&db)
        .env(store::PAUSE_ENV, &marker)
        .spawn()
        .expect("spawn");
    // Wait until the writer has written the rows but not committed.
    let mut waited = 0;
    while !marker.exists() {
        assert!(
            child.try_wait().expect("wait").is_none(),
            "writer ended early"
        );
        std::thread::sleep(Duration::from_millis(20));
        waited += 1;
        assert!(waited < 3000, "the writer never reached the commit");
    }
    child.kill().expect("kill -9");
    child.wait().expect("reap");
    let s = open(&db);
    s.integrity_check().expect("sound after the kill");
    assert!(
        s.inspection(&rec.uuid).expect("read").is_none(),
        "half an inspection"
    );
    let raw = rusqlite::Connection::open(&db).expect("raw");
    let orphans: i64 = raw
        .query_row(
            "SELECT COUNT(*) FROM elements WHERE inspection = ?1",
            [&rec.uuid],
            |r| r.get(0),
        )
        .expect("count");
    assert_eq!(orphans, 0);
    assert!(s.inspection(&before.uuid).expect("read").is_some());
    drop(s);
    // Not lost: the next delivery stores it, complete, once.
    assert_eq!(spool::count(&spool::spool_path(&db)).expect("count"), 1);
    let out = Command::new(env!("CARGO_BIN_EXE_threadgauge"))
        .args(["inspections", "deliver", "--db"])
        .arg(&db)
        .output()
        .expect("run");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout)
        .contains("delivered 1 queued inspection(s); 0 still queued"));
    let back = open(&db)
        .inspection(&rec.uuid)
        .expect("read")
        .expect("delivered");
    assert_eq!(back.record.elements, rec.elements);
}

#[test]
fn corrupt_foreign_and_newer_files_are_refused_and_left_alone() {
    let dir = tempfile::tempdir().expect("tempdir");
    let garbage = dir.path().join("garbage.db");
    std::fs::write(&garbage, b"this is a text file, not a database\n").expect("write");
    let e = Store::open(&garbage, BUSY).err().expect("refused");
    assert!(matches!(e, StoreError::Corrupt { .. }), "{e}");
    assert_eq!(
        std::fs::read(&garbage).expect("read"),
        b"this is a text file, not a database\n"
    );

    let foreign = dir.path().join("foreign.db");
    {
        let c = rusqlite::Connection::open(&foreign).expect("foreign");
        c.execute_batch("CREATE TABLE invoices (id INTEGER PRIMARY KEY, amount REAL); INSERT INTO invoices VALUES (1, 9.5);")
            .expect("table");
    }
    let bytes = std::fs::read(&foreign).expect("read");
    let e = Store::open(&foreign, BUSY).err().expect("refused");
    assert!(matches!(e, StoreError::Foreign { .. }), "{e}");
    assert!(e.to_string().contains("invoices"), "{e}");
    assert_eq!(std::fs::read(&foreign).expect("read"), bytes);

    let newer = dir.path().join("newer.db");
    drop(open(&newer));
    rusqlite::Connection::open(&newer)
        .expect("raw")
        .execute_batch("PRAGMA user_version = 99")
        .expect("bump");
    let e = Store::open(&newer, BUSY).err().expect("refused");
    assert!(
        matches!(e, StoreError::NewerSchema { found: 99, .. }),
        "{e}"
    );
    let v: i64 = rusqlite::Connection::open(&newer)
        .expect("raw")
        .query_row("PRAGMA user_version", [], |r| r.get(0))
        .expect("v");
    assert_eq!(v, 99);

    // A damaged database (valid header, garbage pages).
    let damaged = dir.path().join("damaged.db");
    let mut b = b"SQLite format 3\0".to_vec();
    b.extend(std::iter::repeat_n(0xA5u8, 4096));
    std::fs::write(&damaged, &b).expect("write");
    let e = Store::open(&damaged, BUSY).err().expect("refused");
    assert!(matches!(e, StoreError::Corrupt { .. }), "{e}");
    assert_eq!(std::fs::read(&damaged).expect("read"), b);

    // And through the CLI: a clear message, a failure status.
    let out = Command::new(env!("CARGO_BIN_EXE_threadgauge"))
        .args(["inspections", "list", "--db"])
        .arg(&garbage)
        .output()
        .expect("run");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("garbage.db") && err.contains("not a threadgauge store"),
        "{err}"
    );
}

#[test]
fn a_queued_record_the_store_refuses_is_set_aside_not_lost_and_does_not_block_the_rest() {
    let dir = tempfile::tempdir().expect("tempdir");
    let db = dir.path().join("tg.db");
    let mut orphan = record("J-5", "2026-12-18T08:00:00.000Z", 63.0);
    orphan.supersedes = Some("00000000-0000-0000-0000-000000000000".into());
    let good = record("J-6", "2026-12-18T08:05:00.000Z", 63.0);
    let sp = spool::spool_path(&db);
    spool::append(&sp, &orphan).expect("spool");
    spool::append(&sp, &good).expect("spool");
    let mut s = open(&db);
    let d = spool::deliver(&mut s, &AdmissionPolicy::default()).expect("deliver");
    assert_eq!((d.delivered, d.rejected), (1, 1));
    assert!(s.inspection(&good.uuid).expect("read").is_some());
    let kept = std::fs::read_to_string(spool::rejected_path(&db)).expect("rejected file");
    assert!(kept.contains(&orphan.uuid));
    assert_eq!(spool::count(&sp).expect("count"), 0);
}
