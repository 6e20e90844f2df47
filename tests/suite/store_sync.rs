//! The plant server against a real PostgreSQL server that each test starts (initdb into a temp
//! dir, 127.0.0.1 and a free port): delivery, the server stopped mid-run and restarted,
//! duplicate delivery, the schema migrations on both sides, unreachable and bad URLs.

#[path = "../store_support/pg.rs"]
mod pg;
use crate::store_support;

use pg::{wait_until, PgServer};
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::atomic::AtomicBool;
use std::time::Duration;
use store_support::record;
use threadgauge::app::sync::{self as app_sync, SyncRunOptions};
use threadgauge::store::sync::PLANT_MIGRATIONS;
use threadgauge::store::{
    Disposition, DispositionRecord, ElementRecord, InspectionRecord, Store, StoreError,
};

const BUSY: Duration = Duration::from_secs(5);
const EXE: &str = env!("CARGO_BIN_EXE_threadgauge");

fn open(p: &Path) -> Store {
    Store::open(p, BUSY).expect("open store")
}

/// A record with a third element at a position and section, and a summary.
fn full_record(pipe: &str, at: &str, taper: f64) -> InspectionRecord {
    let mut r = record(pipe, at, taper);
    r.elements.push(ElementRecord {
        element: "pitch_diameter".into(),
        position: Some(3),
        section: Some(1),
        z_from_mm: Some(12.5),
        z_to_mm: Some(12.5),
        value: 88.123456789,
        nominal: None,
        lower: None,
        upper: None,
        uncertainty: Some(0.0021),
        margin_low: None,
        margin_high: None,
        pass: None,
    });
    r.summary_json = Some(format!("{{\"taper\":{taper}}}"));
    r
}

fn dispose(s: &mut Store, uuid: &str, d: Disposition, at: &str) {
    s.dispose(&DispositionRecord {
        inspection: uuid.into(),
        disposition: d,
        by: "QA Lee".into(),
        at: at.into(),
        reason: Some(format!("{} by test", d.as_str())),
    })
    .expect("dispose");
}

fn once(db: &Path, url: &str) -> SyncRunOptions {
    let mut o = SyncRunOptions::new(db.to_path_buf(), Some(url.to_string()));
    o.once = true;
    o.connect_timeout = Duration::from_secs(3);
    o
}

fn run_once(db: &Path, url: &str) -> app_sync::SyncRunReport {
    app_sync::run(&once(db, url), &AtomicBool::new(false), &mut |_| {})
        .unwrap_or_else(|e| panic!("sync run --once: {e}"))
}

fn count(c: &mut postgres::Client, sql: &str) -> i64 {
    c.query_one(sql, &[])
        .unwrap_or_else(|e| panic!("{sql}: {e}"))
        .get(0)
}

/// Checks that the server holds exactly what the rig's store holds for `uuid`.
fn assert_on_server(c: &mut postgres::Client, store: &Store, uuid: &str) {
    let s = store.inspection(uuid).expect("read").expect("stored");
    let r = &s.record;
    let row = c
        .query_one(
            "SELECT rig, pipe_number, heat_lot, grade, end_kind, side, thread_form, tolerance_hash, calibration_id,
                    operator, verdict, supersedes, correction_reason, manifest_sha256,
                    to_char(started_at AT TIME ZONE 'UTC', 'YYYY-MM-DD\"T\"HH24:MI:SS.MS\"Z\"'),
                    to_char(recorded_at AT TIME ZONE 'UTC', 'YYYY-MM-DD\"T\"HH24:MI:SS.MS\"Z\"'),
                    summary_json::text
             FROM inspections WHERE uuid = $1",
            &[&uuid],
        )
        .expect("inspection on the server");
    assert_eq!(row.get::<_, String>(0), r.rig);
    assert_eq!(row.get::<_, String>(1), r.joint.pipe_number);
    assert_eq!(row.get::<_, Option<String>>(2), r.joint.heat_lot);
    assert_eq!(row.get::<_, Option<String>>(3), r.joint.grade);
    assert_eq!(row.get::<_, String>(4), r.end);
    assert_eq!(row.get::<_, Option<String>>(5), r.side);
    assert_eq!(row.get::<_, String>(6), r.thread_form);
    assert_eq!(row.get::<_, String>(7), r.tolerance_hash);
    assert_eq!(row.get::<_, String>(8), r.calibration_id);
    assert_eq!(row.get::<_, String>(9), r.operator);
    assert_eq!(row.get::<_, String>(10), r.verdict.as_str());
    assert_eq!(row.get::<_, Option<String>>(11), r.supersedes);
    assert_eq!(row.get::<_, Option<String>>(12), r.correction_reason);
    assert_eq!(row.get::<_, String>(13), r.manifest_sha256);
    assert_eq!(row.get::<_, String>(14), r.started_at);
    assert_eq!(row.get::<_, String>(15), s.recorded_at);
    let summary: Option<String> = row.get(16);
    let want: Option<serde_json::Value> = r
        .summary_json
        .as_deref()
        .map(|j| serde_json::from_str(j).expect("json"));
    let got: Option<serde_json::Value> = summary.map(|j| serde_json::from_str(&j).expect("json"));
    assert_eq!(got, want);
    let els = c
        .query(
            "SELECT element, position, section, z_from_mm, z_to_mm, value, nominal, lower, upper, uncertainty, margin_low, margin_high, pass
             FROM elements WHERE inspection = $1 ORDER BY seq",
            &[&uuid],
        )
        .expect("elements");
    let got: Vec<ElementRecord> = els
        .iter()
        .map(|e| ElementRecord {
            element: e.get(0),
            position: e.get::<_, Option<i64>>(1).map(|v| v as u32),
            section: e.get::<_, Option<i64>>(2).map(|v| v as u32),
            z_from_mm: e.get(3),
            z_to_mm: e.get(4),
            value: e.get(5),
            nominal: e.get(6),
            lower: e.get(7),
            upper: e.get(8),
            uncertainty: e.get(9),
            margin_low: e.get(10),
            margin_high: e.get(11),
            pass: e.get(12),
        })
        .collect();
    assert_eq!(got, r.elements, "elements of {uuid}");
    let ds = c
        .query(
            "SELECT disposition, by_name, to_char(at AT TIME ZONE 'UTC', 'YYYY-MM-DD\"T\"HH24:MI:SS.MS\"Z\"'), reason
             FROM dispositions WHERE inspection = $1 ORDER BY at, rig_seq",
            &[&uuid],
        )
        .expect("dispositions");
    let got: Vec<DispositionRecord> = ds
        .iter()
        .map(|d| DispositionRecord {
            inspection: uuid.into(),
            disposition: Disposition::parse(d.get(0)).expect("disposition word"),
            by: d.get(1),
            at: d.get(2),
            reason: d.get(3),
        })
        .collect();
    assert_eq!(got, s.dispositions, "dispositions of {uuid}");
}

#[test]
fn inspections_are_delivered_and_the_server_holds_what_the_rig_holds() {
    let server = PgServer::start();
    let url = server.create_db("plant");
    let dir = tempfile::tempdir().expect("tempdir");
    let db = dir.path().join("rig.db");
    let mut s = open(&db);
    let recs: Vec<InspectionRecord> = (0..4)
        .map(|i| {
            full_record(
                &format!("J-{i}"),
                &format!("2026-12-18T08:0{i}:00.250Z"),
                60.0 + i as f64 * 3.3,
            )
        })
        .collect();
    for r in &recs {
        s.insert_inspection(r).expect("insert");
    }
    dispose(
        &mut s,
        &recs[0].uuid,
        Disposition::Recheck,
        "2026-12-18T09:00:00.000Z",
    );
    dispose(
        &mut s,
        &recs[0].uuid,
        Disposition::Accepted,
        "2026-12-18T09:30:00.000Z",
    );
    let mut fix = full_record("J-3b", "2026-12-18T10:00:00.000Z", 63.0);
    fix.supersedes = Some(recs[3].uuid.clone());
    fix.correction_reason = Some("wrong pipe number".into());
    s.insert_inspection(&fix).expect("insert correction");
    let st = s.outbox_status().expect("status");
    assert_eq!(
        (st.pending, st.pending_inspections, st.delivered),
        (7, 5, 0)
    );
    assert!(st.last_delivered_at.is_none());

    let rep = run_once(&db, &url);
    assert_eq!(rep.totals.delivered.inspections, 5, "{rep:?}");
    assert_eq!(rep.totals.delivered.rows, 7);
    assert_eq!(rep.totals.delivered.already_there, 0);
    assert_eq!(rep.outbox.pending, 0);
    assert_eq!(rep.outbox.delivered, 7);
    assert!(rep.outbox.last_delivered_at.is_some());

    let mut c = server.client("plant");
    assert_eq!(count(&mut c, "SELECT count(*) FROM inspections"), 5);
    assert_eq!(count(&mut c, "SELECT count(*) FROM elements"), 15);
    assert_eq!(count(&mut c, "SELECT count(*) FROM dispositions"), 2);
    assert_eq!(
        count(&mut c, "SELECT max(version) FROM threadgauge_schema"),
        2
    );
    for r in recs.iter().chain([&fix]) {
        assert_on_server(&mut c, &s, &r.uuid);
    }
    // A disposition recorded later goes after it.
    dispose(
        &mut s,
        &recs[1].uuid,
        Disposition::Rejected,
        "2026-12-18T11:00:00.000Z",
    );
    let rep = run_once(&db, &url);
    assert_eq!(rep.totals.delivered.rows, 1);
    assert_eq!(rep.totals.delivered.already_there, 1);
    assert_on_server(&mut c, &s, &recs[1].uuid);
    assert_eq!(count(&mut c, "SELECT count(*) FROM dispositions"), 3);
    // Nothing pending: nothing sent.
    let rep = run_once(&db, &url);
    assert_eq!(rep.totals.delivered.rows, 0);

    // The command line: status as JSON, and run --once.
    let out = Command::new(EXE)
        .args(["sync", "status", "--json", "--db"])
        .arg(&db)
        .output()
        .expect("run sync status");
    assert!(out.status.success(), "{out:?}");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("status json");
    assert_eq!(v["outbox"]["pending"], 0);
    assert_eq!(v["outbox"]["delivered"], 8);
    assert!(v["format_version"].as_u64().is_some());
    // Written through a connection kept open while this process opened and closed the store
    // again and other processes did too: it must reach the file (and so the server).
    let j9 = full_record("J-9", "2026-12-18T12:00:00.000Z", 61.0);
    assert!(s.insert_inspection(&j9).expect("insert"));
    let out = Command::new(EXE)
        .args(["sync", "run", "--once", "--url", &url, "--db"])
        .arg(&db)
        .output()
        .expect("run sync run");
    assert!(out.status.success(), "{out:?}");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("delivered 1 inspection(s)"), "{text}");
    assert_eq!(count(&mut c, "SELECT count(*) FROM inspections"), 6);

    // An inspection the server refuses stays pending and does not hold up the others.
    c.batch_execute("ALTER TABLE inspections ADD CONSTRAINT no_j13 CHECK (pipe_number <> 'J-13')")
        .expect("constraint");
    let bad = full_record("J-13", "2026-12-18T13:00:00.000Z", 61.0);
    let good = full_record("J-14", "2026-12-18T13:10:00.000Z", 61.0);
    s.insert_inspection(&bad).expect("insert");
    s.insert_inspection(&good).expect("insert");
    let e = app_sync::run(&once(&db, &url), &AtomicBool::new(false), &mut |_| {})
        .expect_err("one inspection refused");
    let m = e.to_string();
    assert!(
        m.contains(&format!("refused inspection {}", bad.uuid)) && m.contains("no_j13"),
        "{m}"
    );
    assert_on_server(&mut c, &s, &good.uuid);
    let st = status(&db);
    assert_eq!((st.pending, st.oldest_pending_attempts), (1, 1), "{st:?}");
    assert!(st.last_error.is_some_and(|e| e.contains("no_j13")));
    c.batch_execute("ALTER TABLE inspections DROP CONSTRAINT no_j13")
        .expect("drop constraint");
    assert_eq!(run_once(&db, &url).totals.delivered.inspections, 1);
    assert_on_server(&mut c, &s, &bad.uuid);
    assert_eq!(status(&db).pending, 0);
}

/// A child process killed if the test fails before it stops it.
struct KillOnDrop(Option<std::process::Child>);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        if let Some(c) = &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn status(db: &Path) -> app_sync::OutboxStatus {
    app_sync::status(db, None).expect("status").outbox
}

#[test]
fn a_server_outage_mid_run_loses_nothing_and_everything_arrives_once() {
    let mut server = PgServer::start();
    let url = server.create_db("plant");
    let dir = tempfile::tempdir().expect("tempdir");
    let db = dir.path().join("rig.db");
    let mut uuids = Vec::new();
    {
        let mut s = open(&db);
        for i in 0..2 {
            let r = full_record(
                &format!("J-{i}"),
                &format!("2026-12-18T08:0{i}:00.000Z"),
                62.0,
            );
            s.insert_inspection(&r).expect("insert");
            uuids.push(r.uuid);
        }
    }
    let child = Command::new(EXE)
        .args([
            "sync",
            "run",
            "--json",
            "--poll-s",
            "0.1",
            "--backoff-s",
            "0.1",
        ])
        .args(["--backoff-max-s", "0.4", "--connect-timeout-s", "2", "--db"])
        .arg(&db)
        .env("THREADGAUGE_PLANT_URL", &url)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start sync run");
    let mut child = KillOnDrop(Some(child));
    let mut c = server.client("plant");
    wait_until(
        "the first two inspections on the server",
        Duration::from_secs(20),
        || {
            // The table is there once the loop has connected and created the plant schema.
            c.query_one("SELECT count(*) FROM inspections", &[])
                .is_ok_and(|r| r.get::<_, i64>(0) == 2)
        },
    );
    drop(c);
    server.stop();
    // The rig goes on inspecting with the plant server down.
    {
        let mut s = open(&db);
        for i in 2..5 {
            let r = full_record(
                &format!("J-{i}"),
                &format!("2026-12-18T08:0{i}:00.000Z"),
                63.0,
            );
            s.insert_inspection(&r)
                .expect("insert while the server is down");
            uuids.push(r.uuid);
        }
        dispose(
            &mut s,
            &uuids[0],
            Disposition::Accepted,
            "2026-12-18T09:00:00.000Z",
        );
    }
    wait_until("the delivery to back off", Duration::from_secs(20), || {
        let st = status(&db);
        st.oldest_pending_attempts >= 3
    });
    let st = status(&db);
    assert_eq!(st.pending, 4, "{st:?}");
    assert_eq!(st.pending_inspections, 4);
    assert_eq!(st.delivered, 2);
    let err = st.last_error.clone().expect("the last error is kept");
    assert!(err.contains(&format!("plant server {url}")), "{err}");
    assert!(st.last_attempt_at.is_some());
    // Status on the command line says so too.
    let out = Command::new(EXE)
        .args(["sync", "status", "--db"])
        .arg(&db)
        .output()
        .expect("sync status");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && text.contains("4 row(s) pending (4 inspection(s))"),
        "{text}"
    );
    assert!(text.contains("last error ("), "{text}");

    server.resume();
    wait_until(
        "the outbox to drain after the restart",
        Duration::from_secs(30),
        || status(&db).pending == 0,
    );
    let mut c = server.client("plant");
    assert_eq!(count(&mut c, "SELECT count(*) FROM inspections"), 5);
    assert_eq!(
        count(&mut c, "SELECT count(DISTINCT uuid) FROM inspections"),
        5
    );
    // Exactly once: no inspection was delivered twice, nor any row doubled.
    assert_eq!(count(&mut c, "SELECT max(deliveries) FROM inspections"), 1);
    assert_eq!(count(&mut c, "SELECT count(*) FROM elements"), 15);
    assert_eq!(count(&mut c, "SELECT count(*) FROM dispositions"), 1);
    let s = open(&db);
    for u in &uuids {
        assert_on_server(&mut c, &s, u);
    }
    // Stop the loop as a service manager would; it prints its summary.
    let child = child.0.take().expect("the child");
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(child.id() as i32),
        nix::sys::signal::Signal::SIGTERM,
    )
    .expect("SIGTERM");
    let out = child.wait_with_output().expect("sync run ends");
    assert_eq!(out.status.code(), Some(143), "stopped by SIGTERM: {out:?}");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let events: Vec<serde_json::Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{l}: {e}")))
        .collect();
    let waits: Vec<f64> = events
        .iter()
        .filter(|e| e["event"] == "retrying")
        .map(|e| e["retry_in_s"].as_f64().expect("retry_in_s"))
        .collect();
    assert!(waits.len() >= 3, "{stdout}");
    assert_eq!(waits[..3], [0.1, 0.2, 0.4], "{stdout}");
    assert!(
        waits.iter().all(|w| *w <= 0.4),
        "the back-off is capped: {waits:?}"
    );
    // Five inspections new on the server; the sixth push is inspection 0's again, for the
    // disposition recorded during the outage.
    let new_on_server: u64 = events
        .iter()
        .filter(|e| e["event"] == "delivered")
        .map(|e| {
            let d = &e["delivered"];
            d["inspections"].as_u64().expect("count") - d["already_there"].as_u64().expect("count")
        })
        .sum();
    assert_eq!(new_on_server, 5, "{stdout}");
    let last = events.last().expect("summary");
    assert_eq!(last["totals"]["delivered"]["inspections"], 6, "{stdout}");
    assert_eq!(last["totals"]["delivered"]["already_there"], 1, "{stdout}");
    assert_eq!(last["totals"]["delivered"]["rows"], 6, "{stdout}");
    assert!(last["totals"]["failed_passes"].as_u64().expect("failed") >= 3);
    assert_eq!(last["outbox"]["pending"], 0);
}

#[test]
fn a_duplicate_delivery_leaves_exactly_one_copy() {
    let server = PgServer::start();
    let url = server.create_db("plant");
    let dir = tempfile::tempdir().expect("tempdir");
    let db = dir.path().join("rig.db");
    let copy = dir.path().join("rig-before-marking.db");
    let mut uuids = Vec::new();
    {
        let mut s = open(&db);
        for i in 0..3 {
            let r = full_record(
                &format!("J-{i}"),
                &format!("2026-12-18T08:0{i}:00.000Z"),
                62.0,
            );
            s.insert_inspection(&r).expect("insert");
            uuids.push(r.uuid);
        }
        dispose(
            &mut s,
            &uuids[1],
            Disposition::ReThread,
            "2026-12-18T09:00:00.000Z",
        );
    }
    // The state of a rig that crashed after the server committed and before it marked the rows.
    std::fs::copy(&db, &copy).expect("copy the store");
    let first = run_once(&db, &url);
    assert_eq!(first.totals.delivered.inspections, 3);
    let again = run_once(&copy, &url);
    assert_eq!(again.totals.delivered.inspections, 3);
    assert_eq!(again.totals.delivered.already_there, 3);
    let mut c = server.client("plant");
    assert_eq!(count(&mut c, "SELECT count(*) FROM inspections"), 3);
    assert_eq!(count(&mut c, "SELECT count(*) FROM elements"), 9);
    assert_eq!(count(&mut c, "SELECT count(*) FROM dispositions"), 1);
    assert_eq!(count(&mut c, "SELECT min(deliveries) FROM inspections"), 2);
    // Resending everything (the plant database restored from a backup) changes nothing either.
    let mut o = once(&db, &url);
    o.resend_all = true;
    let rep = app_sync::run(&o, &AtomicBool::new(false), &mut |_| {}).expect("resend");
    assert_eq!(rep.requeued, 3);
    assert_eq!(rep.totals.delivered.already_there, 3);
    assert_eq!(count(&mut c, "SELECT count(*) FROM inspections"), 3);
    assert_eq!(count(&mut c, "SELECT count(*) FROM elements"), 9);
    assert_eq!(count(&mut c, "SELECT count(*) FROM dispositions"), 1);
    assert_eq!(count(&mut c, "SELECT min(deliveries) FROM inspections"), 3);
    let s = open(&db);
    for u in &uuids {
        assert_on_server(&mut c, &s, u);
    }
    // The outbox keeps its history: a delivered row stays delivered, rows are not deleted.
    let raw = rusqlite::Connection::open(&db).expect("raw");
    let e = raw
        .execute("UPDATE outbox SET delivered_at = NULL", [])
        .expect_err("a delivered row stays delivered");
    assert!(e.to_string().contains("stays delivered"), "{e}");
    assert!(raw.execute("DELETE FROM outbox", []).is_err());
    assert!(raw
        .execute("UPDATE outbox SET inspection = 'x'", [])
        .is_err());
    assert!(raw
        .execute("UPDATE inspections SET operator = 'x'", [])
        .is_err());
}

#[test]
fn both_schemas_migrate_with_their_data() {
    let server = PgServer::start();
    let url = server.create_db("plant");
    let dir = tempfile::tempdir().expect("tempdir");
    let db = dir.path().join("rig.db");
    // A rig store of schema version 1 with data.
    let old: Vec<InspectionRecord> = (0..2)
        .map(|i| {
            full_record(
                &format!("J-{i}"),
                &format!("2026-12-18T08:0{i}:00.000Z"),
                62.0,
            )
        })
        .collect();
    {
        let mut s = Store::open_at_version(&db, BUSY, 1).expect("open at version 1");
        for r in &old {
            s.insert_inspection(r).expect("insert");
        }
        dispose(
            &mut s,
            &old[0].uuid,
            Disposition::Accepted,
            "2026-12-18T09:00:00.000Z",
        );
        assert!(s.outbox_status().is_err(), "version 1 has no outbox");
    }
    let raw = rusqlite::Connection::open(&db).expect("raw");
    let v: i64 = raw
        .query_row("PRAGMA user_version", [], |r| r.get(0))
        .expect("version");
    assert_eq!(v, 1);
    drop(raw);
    // A plant database of schema version 1 with another rig's inspection in it.
    let mut c = server.client("plant");
    c.batch_execute("CREATE TABLE threadgauge_schema (version BIGINT NOT NULL); INSERT INTO threadgauge_schema VALUES (1);")
        .expect("version table");
    c.batch_execute(PLANT_MIGRATIONS[0]).expect("plant v1");
    c.batch_execute(
        "INSERT INTO inspections (uuid, rig, pipe_number, end_kind, thread_form, spec_edition, tolerance_hash, calibration_id,
             operator, software_version, started_at, finished_at, verdict, capture_dir, manifest_sha256, recorded_at)
         VALUES ('old-rig-1', 'rig-b', 'J-77', 'box', 'api-8rd', 'API 5B', 'ab', 'cd', 'Bo', 'v1', now(), now(), 'pass', '/c', 'ef', now());
         INSERT INTO elements (inspection, seq, element, value) VALUES ('old-rig-1', 0, 'taper', 62.4);",
    )
    .expect("an old row");

    // The rig's store migrates on open and enqueues what it held.
    let s = open(&db);
    let st = s.outbox_status().expect("outbox after migration");
    assert_eq!((st.pending, st.pending_inspections), (2, 2));
    for r in &old {
        assert_eq!(
            &s.inspection(&r.uuid).expect("read").expect("kept").record,
            r
        );
    }
    drop(s);
    let raw = rusqlite::Connection::open(&db).expect("raw");
    let v: i64 = raw
        .query_row("PRAGMA user_version", [], |r| r.get(0))
        .expect("version");
    assert_eq!(v, 2);
    drop(raw);

    // The plant server migrates on connect and keeps its rows.
    let rep = run_once(&db, &url);
    assert_eq!(rep.totals.delivered.inspections, 2);
    assert_eq!(
        count(&mut c, "SELECT max(version) FROM threadgauge_schema"),
        2
    );
    assert_eq!(count(&mut c, "SELECT count(*) FROM threadgauge_schema"), 1);
    assert_eq!(count(&mut c, "SELECT count(*) FROM inspections"), 3);
    let row = c
        .query_one(
            "SELECT deliveries, last_received_at = received_at, summary_json IS NULL, rig FROM inspections WHERE uuid = 'old-rig-1'",
            &[],
        )
        .expect("the old row");
    assert_eq!(row.get::<_, i64>(0), 1);
    assert!(row.get::<_, bool>(1));
    assert!(row.get::<_, bool>(2));
    assert_eq!(row.get::<_, String>(3), "rig-b");
    assert_eq!(
        count(
            &mut c,
            "SELECT count(*) FROM elements WHERE inspection = 'old-rig-1'"
        ),
        1
    );
    let s = open(&db);
    for r in &old {
        assert_on_server(&mut c, &s, &r.uuid);
    }
    drop(s);

    // A plant database newer than this program is refused, left alone, and nothing is lost.
    c.batch_execute("UPDATE threadgauge_schema SET version = 3")
        .expect("newer");
    open(&db)
        .insert_inspection(&full_record("J-5", "2026-12-18T10:00:00.000Z", 62.0))
        .expect("insert");
    let e = app_sync::run(&once(&db, &url), &AtomicBool::new(false), &mut |_| {})
        .expect_err("a newer plant schema is refused");
    let m = e.to_string();
    assert!(
        m.contains("plant schema version 3 is newer") && m.contains(&url),
        "{m}"
    );
    assert_eq!(
        count(&mut c, "SELECT max(version) FROM threadgauge_schema"),
        3
    );
    assert_eq!(count(&mut c, "SELECT count(*) FROM inspections"), 3);
    assert_eq!(status(&db).pending, 1);
    // And a rig store newer than this program is refused as before.
    let newer = dir.path().join("newer.db");
    drop(open(&newer));
    rusqlite::Connection::open(&newer)
        .expect("raw")
        .execute_batch("PRAGMA user_version = 3")
        .expect("bump");
    match Store::open(&newer, BUSY) {
        Err(e @ StoreError::NewerSchema { found: 3, .. }) => {
            assert!(e.to_string().contains("use a newer threadgauge"), "{e}")
        }
        Err(e) => panic!("{e}"),
        Ok(_) => panic!("a newer store was opened"),
    }
}

#[test]
fn unreachable_and_bad_urls_are_clear_errors_and_lose_nothing() {
    let dir = tempfile::tempdir().expect("tempdir");
    let db = dir.path().join("rig.db");
    {
        let mut s = open(&db);
        for i in 0..2 {
            let r = full_record(
                &format!("J-{i}"),
                &format!("2026-12-18T08:0{i}:00.000Z"),
                62.0,
            );
            s.insert_inspection(&r).expect("insert");
        }
    }
    // Nothing listens on this port.
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .expect("bind")
        .local_addr()
        .expect("addr")
        .port();
    let url = format!("postgres://tg:s3cret@127.0.0.1:{port}/plant");
    let e = app_sync::run(&once(&db, &url), &AtomicBool::new(false), &mut |_| {})
        .expect_err("nothing listens there");
    let m = e.to_string();
    assert!(
        m.starts_with(&format!(
            "plant server postgres://tg:***@127.0.0.1:{port}/plant: cannot connect: "
        )),
        "{m}"
    );
    assert!(m.contains("refused"), "{m}");
    assert!(!m.contains("s3cret"), "{m}");
    let st = status(&db);
    assert_eq!(
        (st.pending, st.delivered, st.oldest_pending_attempts),
        (2, 0, 1)
    );
    assert!(st
        .last_error
        .as_deref()
        .is_some_and(|e| e.contains("cannot connect") && !e.contains("s3cret")));

    // The command line: exit status 1, the reason, and that nothing was lost.
    let out = Command::new(EXE)
        .args(["sync", "run", "--once", "--url", &url, "--db"])
        .arg(&db)
        .output()
        .expect("sync run");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("error: plant server postgres://tg:***@"),
        "{err}"
    );
    assert!(
        err.contains("nothing was lost: 2 outbox row(s) still pending"),
        "{err}"
    );
    assert!(!err.contains("s3cret"), "{err}");
    assert_eq!(status(&db).oldest_pending_attempts, 2);

    for (bad, says) in [
        (
            "postgres://tg:pw@127.0.0.1:notaport/plant",
            "plant URL postgres://tg:***@127.0.0.1:notaport/plant: ",
        ),
        (
            "postgres://tg@127.0.0.1/plant?sslmode=require",
            "sslmode=require: this build has no TLS",
        ),
        ("not a url at all", "expected postgres://"),
    ] {
        let out = Command::new(EXE)
            .args(["sync", "run", "--once", "--url", bad, "--db"])
            .arg(&db)
            .output()
            .expect("sync run");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{bad}: {err}");
        assert!(err.contains(says), "{bad}: {err}");
        assert!(!err.contains(":pw@"), "{err}");
    }
    let out = Command::new(EXE)
        .args(["sync", "run", "--once", "--db"])
        .arg(&db)
        .env_remove("THREADGAUGE_PLANT_URL")
        .output()
        .expect("sync run");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("no plant server: pass --url") && err.contains("THREADGAUGE_PLANT_URL"),
        "{err}"
    );
    // Bad URLs touch nothing: the attempts are those of the unreachable server only.
    let st = status(&db);
    assert_eq!((st.pending, st.oldest_pending_attempts), (2, 2));
}
