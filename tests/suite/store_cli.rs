//! The results store end to end: `replay --db --joint --end --operator` refused without a
//! registered calibration and verification, recorded once they are; `inspections list`,
//! `show`, `export`, `dispose` and `spc` on what was recorded.

use serde_json::Value;
use std::path::Path;
use std::process::{Command, Output};

const RIG: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/hw/rigs/reference.toml");

fn tg(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_threadgauge"))
        .args(args)
        .env_remove("THREADGAUGE_DB")
        .output()
        .expect("run threadgauge")
}

fn ok(o: &Output) -> String {
    assert!(
        o.status.success(),
        "failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

#[test]
fn replay_records_an_inspection_that_list_show_export_and_spc_read() {
    let dir = tempfile::tempdir().expect("tempdir");
    let cap = dir.path().join("cap");
    let db = dir.path().join("tg.db");
    ok(&tg(&[
        "simulate",
        "--rig",
        RIG,
        "--thread",
        "api-10rd",
        "--frames",
        "2",
        "--seed",
        "3",
        "--out",
        s(&cap),
    ]));
    let rig_name = crate::store_support::reference_rig_name();
    let replay = |extra: &[&str]| {
        let mut a = vec![
            "replay",
            s(&cap),
            "--db",
            s(&db),
            "--joint",
            "J-42",
            "--end",
            "box",
            "--operator",
            "Ana",
            "--grade",
            "L80",
        ];
        a.extend_from_slice(extra);
        tg(&a)
    };
    // Nothing registered: refused, with the reasons, and nothing recorded.
    let o = replay(&[]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("inspection refused") && err.contains("not registered"),
        "{err}"
    );
    assert!(
        err.contains(&format!("rig {rig_name} has no verification")),
        "{err}"
    );
    let list = ok(&tg(&["inspections", "list", "--db", s(&db), "--json"]));
    assert!(list.trim().is_empty(), "{list}");

    let calib = cap.join("calib.json");
    crate::store_support::register_rig(&db, &rig_name, &[&calib]);
    let o = replay(&[]);
    let _ = ok(&o);
    assert!(String::from_utf8_lossy(&o.stderr).contains("recorded in"));
    ok(&replay(&["--side", "mill"]));

    let list = ok(&tg(&["inspections", "list", "--db", s(&db), "--json"]));
    let rows: Vec<Value> = list
        .lines()
        .map(|l| serde_json::from_str(l).expect("json line"))
        .collect();
    assert_eq!(rows.len(), 2);
    let r = &rows[0];
    assert_eq!(r["format_version"], 1);
    let calib_sha = threadgauge::app::inspect::sha256_file(&calib).expect("sha");
    assert_eq!(r["calibration_id"], calib_sha.as_str());
    assert_eq!(r["rig"], rig_name.as_str());
    assert_eq!(r["joint"]["pipe_number"], "J-42");
    assert_eq!(r["joint"]["grade"], "L80");
    assert_eq!(r["thread_form"], "api-10rd");
    assert!(r["verification_id"].is_i64());
    let manifest_sha =
        threadgauge::app::inspect::sha256_file(&cap.join("manifest.json")).expect("sha");
    assert_eq!(r["manifest_sha256"], manifest_sha.as_str());
    let sv = r["software_version"].as_str().expect("version");
    assert!(sv == "unknown" || sv.len() == 40, "{sv}");
    let verdict = r["verdict"].as_str().expect("verdict");
    assert!(["pass", "fail"].contains(&verdict));
    let elements = r["elements"].as_array().expect("elements");
    let names: Vec<&str> = elements
        .iter()
        .filter_map(|e| e["element"].as_str())
        .collect();
    assert_eq!(names, vec!["lead_1in", "thread_height", "taper"]);
    for e in elements {
        let (v, lo, hi) = (
            e["value"].as_f64().expect("value"),
            e["lower"].as_f64().expect("lower"),
            e["upper"].as_f64().expect("upper"),
        );
        assert!(lo < hi);
        assert!((e["margin_low"].as_f64().expect("ml") - (v - lo)).abs() < 1e-9);
        assert_eq!(e["pass"].as_bool(), Some(v >= lo && v <= hi));
    }
    assert_eq!(rows[1]["side"], "mill");

    let id = r["uuid"].as_str().expect("uuid");
    let show = ok(&tg(&["inspections", "show", "--db", s(&db), &id[..8]]));
    assert!(
        show.contains(id) && show.contains(&calib_sha) && show.contains("taper"),
        "{show}"
    );
    ok(&tg(&[
        "inspections",
        "dispose",
        "--db",
        s(&db),
        id,
        "--as",
        "re-thread",
        "--by",
        "QA Lee",
    ]));
    let csv_path = dir.path().join("out.csv");
    ok(&tg(&[
        "inspections",
        "export",
        "--db",
        s(&db),
        "--csv",
        "--out",
        s(&csv_path),
    ]));
    let csv = std::fs::read_to_string(&csv_path).expect("csv");
    assert_eq!(csv.lines().count(), 1 + 2 * 3);
    assert!(
        csv.lines()
            .nth(1)
            .expect("row")
            .contains(",re-thread,lead_1in,"),
        "{csv}"
    );
    // An existing export is not replaced without --force.
    let o = tg(&[
        "inspections",
        "export",
        "--db",
        s(&db),
        "--json",
        "--out",
        s(&csv_path),
    ]);
    assert!(!o.status.success());
    assert_eq!(std::fs::read_to_string(&csv_path).expect("csv"), csv);

    let svg = dir.path().join("taper.svg");
    let out = ok(&tg(&[
        "spc",
        "--db",
        s(&db),
        "--element",
        "taper",
        "--out",
        s(&svg),
        "--json",
    ]));
    let v: Value = serde_json::from_str(out.trim()).expect("spc json");
    assert_eq!(v["stats"]["n"], 2);
    assert!(
        v["stats"]["ucl_x"].as_f64().expect("ucl") >= v["stats"]["mean"].as_f64().expect("mean")
    );
    assert!(std::fs::read_to_string(&svg).expect("svg").contains("UCL"));
}

#[test]
fn a_scan_capture_records_the_connection_elements() {
    let dir = tempfile::tempdir().expect("tempdir");
    let cap = dir.path().join("scan");
    let db = dir.path().join("tg.db");
    ok(&tg(&[
        "simulate",
        "--rig",
        RIG,
        "--thread",
        "api-8rd",
        "--scan",
        "0:30:8",
        "--out",
        s(&cap),
    ]));
    let replay = tg(&["replay", s(&cap), "--json"]);
    let last: Value = serde_json::from_str(
        String::from_utf8_lossy(&replay.stdout)
            .lines()
            .last()
            .expect("summary line"),
    )
    .expect("json");
    let conn = &last["summary"]["connection"];
    assert!(conn.is_object(), "a scan has a connection");
    // Recorded with an override (nothing registered): the reasons are kept.
    let o = tg(&[
        "replay",
        s(&cap),
        "--db",
        s(&db),
        "--joint",
        "J-9",
        "--end",
        "coupling",
        "--operator",
        "Ana",
        "--override-reason",
        "commissioning run",
    ]);
    ok(&o);
    let list = ok(&tg(&["inspections", "list", "--db", s(&db), "--json"]));
    let r: Value = serde_json::from_str(list.trim()).expect("one line");
    assert_eq!(r["override_reason"], "commissioning run");
    assert!(r["admission_note"]
        .as_str()
        .is_some_and(|n| n.contains("not registered")));
    // A judged element that fails is a FAIL even when the scan is too short to judge every
    // element; otherwise too short is incomplete.
    let v = &conn["verdict"];
    let judged_fails = [
        "lead_1in",
        "lead_cumulative",
        "taper",
        "taper_1in",
        "height",
    ]
    .iter()
    .any(|k| v[k]["pass"] == false)
        || v["no_anomaly"] == false;
    let expected = if judged_fails {
        "fail"
    } else if conn["incomplete"] == true {
        "incomplete"
    } else {
        "pass"
    };
    assert_eq!(r["verdict"], expected);
    assert_eq!(
        last["summary"]["verdict"], expected,
        "replay and store agree"
    );
    let elements = r["elements"].as_array().expect("elements");
    let count = |name: &str, summary: bool| {
        elements
            .iter()
            .filter(|e| e["element"] == name && e["z_from_mm"].is_null() == summary)
            .count()
    };
    // Every tooth height and pitch diameter along z is a row of its own.
    assert_eq!(
        count("thread_height", false),
        conn["thread_height_mm"].as_array().expect("heights").len()
    );
    let pd = conn["pitch_diameter_mm"].as_array().expect("pd").len();
    let sections = 2 * conn["ovality"].as_array().expect("ovality").len();
    assert_eq!(count("pitch_diameter", false), pd + sections);
    assert_eq!(
        count("cumulative_lead", true),
        usize::from(conn["cumulative_lead_error_mm"].is_f64())
    );
    assert_eq!(
        count("taper", true),
        usize::from(conn["taper_mm_per_m"].is_f64())
    );
    let cum = elements
        .iter()
        .find(|e| e["element"] == "cumulative_lead")
        .expect("cumulative lead");
    assert_eq!(cum["value"], conn["cumulative_lead_error_mm"]);
    assert_eq!(cum["pass"], conn["verdict"]["lead_cumulative"]["pass"]);
}

/// `run --db` records the rig loop's position: refused before the laser goes on without a
/// registered calibration; once registered, the frames it measured combined into the same
/// elements and verdict as a replay of the same frames records.
#[test]
fn run_records_the_combined_frames_of_its_position() {
    let dir = tempfile::tempdir().expect("tempdir");
    let cap = dir.path().join("cap");
    let db = dir.path().join("tg.db");
    ok(&tg(&[
        "simulate",
        "--rig",
        RIG,
        "--thread",
        "api-10rd",
        "--frames",
        "3",
        "--seed",
        "11",
        "--out",
        s(&cap),
    ]));
    let calib = cap.join("calib.json");
    let camera = format!("replay:{}", s(&cap));
    let emulator_log = dir.path().join("laser.jsonl");
    let run = |extra: &[&str]| {
        let mut a = vec![
            "run",
            "--camera",
            &camera,
            "--laser",
            "emulator",
            "--rig",
            RIG,
            "--calib",
            s(&calib),
            "--thread",
            "api-10rd",
            "--frames",
            "3",
            "--fps",
            "4",
            "--db",
            s(&db),
            "--joint",
            "J-77",
            "--end",
            "box",
            "--operator",
            "Ana",
        ];
        a.extend_from_slice(extra);
        tg(&a)
    };
    // Nothing registered: refused with the reason, the laser never switched on.
    let o = run(&["--emulator-json", s(&emulator_log)]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("inspection refused"), "{err}");
    assert!(
        !emulator_log.exists()
            || !std::fs::read_to_string(&emulator_log)
                .expect("emulator log")
                .contains("\"on\""),
        "the laser was switched on for a refused run"
    );

    let rig_name = crate::store_support::reference_rig_name();
    crate::store_support::register_rig(&db, &rig_name, &[&calib]);
    let o = run(&["--json"]);
    let out = ok(&o);
    let measured = out.lines().filter(|l| l.contains("\"pitch_mm\"")).count();
    assert_eq!(measured, 3, "every frame measured at 4 fps: {out}");
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("recorded in"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );

    let list = ok(&tg(&["inspections", "list", "--db", s(&db), "--json"]));
    let rows: Vec<Value> = list
        .lines()
        .map(|l| serde_json::from_str(l).expect("json line"))
        .collect();
    assert_eq!(rows.len(), 1, "{list}");
    let r = &rows[0];
    assert_eq!(r["joint"]["pipe_number"], "J-77");
    let manifest_sha =
        threadgauge::app::inspect::sha256_file(&cap.join("manifest.json")).expect("sha");
    assert_eq!(r["manifest_sha256"], manifest_sha.as_str());
    let canonical = std::fs::canonicalize(&cap).expect("canonical");
    assert_eq!(r["capture_dir"], s(&canonical));

    // The same three frames replayed: the same combined values and verdict.
    let replay = ok(&tg(&["replay", s(&cap), "--json"]));
    let last: Value =
        serde_json::from_str(replay.lines().last().expect("summary line")).expect("json");
    let summary = &last["summary"];
    assert_eq!(r["verdict"], summary["verdict"]);
    let elements = r["elements"].as_array().expect("elements");
    let value = |name: &str| {
        elements
            .iter()
            .find(|e| e["element"] == name)
            .and_then(|e| e["value"].as_f64())
            .unwrap_or_else(|| panic!("element {name} in {elements:?}"))
    };
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * b.abs().max(1.0);
    assert!(
        close(
            value("taper"),
            summary["taper_mm_per_m"].as_f64().expect("taper")
        ),
        "{elements:?} vs {summary}"
    );
    assert!(
        close(
            value("thread_height"),
            summary["thread_height_mm"].as_f64().expect("height")
        ),
        "{elements:?} vs {summary}"
    );
    assert!(
        close(
            value("lead_1in"),
            summary["lead_error_per_inch_mm"].as_f64().expect("lead")
        ),
        "{elements:?} vs {summary}"
    );
}

#[test]
fn inspections_export_and_spc_write_a_qdas_file_and_keep_an_existing_one() {
    use crate::store_spc::parse_dfq;
    use crate::store_support::record;
    use threadgauge::store::Store;
    let dir = tempfile::tempdir().expect("tempdir");
    let db = dir.path().join("tg.db");
    let tapers = [62.0, 63.5, 62.8];
    let recs: Vec<_> = tapers
        .iter()
        .enumerate()
        .map(|(i, t)| {
            record(
                &format!("J-{i}"),
                &format!("2026-12-18T08:0{i}:00.000Z"),
                *t,
            )
        })
        .collect();
    {
        let mut st = Store::open(&db, std::time::Duration::from_secs(1)).expect("open");
        for r in &recs {
            st.insert_inspection(r).expect("insert");
        }
    }
    ok(&tg(&[
        "inspections",
        "supersede",
        "--db",
        s(&db),
        &recs[1].uuid,
        "--reason",
        "wrong joint",
        "--joint",
        "J-1B",
    ]));
    let out = dir.path().join("x.dfq");
    ok(&tg(&[
        "inspections",
        "export",
        "--db",
        s(&db),
        "--dfq",
        s(&out),
    ]));
    let bytes = std::fs::read(&out).expect("dfq");
    let f = parse_dfq(&bytes);
    assert_eq!(f.header[&("K0100".to_string(), 0)], "1");
    assert_eq!(f.header[&("K2001".to_string(), 1)], "taper");
    assert_eq!(f.header[&("K2101".to_string(), 1)], "62.5");
    let joints: Vec<&str> = f
        .sets
        .iter()
        .map(|x| x[&("K0014".to_string(), 0)].as_str())
        .collect();
    assert_eq!(joints, ["J-0", "J-1B", "J-2"]);
    let values: Vec<f64> = f
        .sets
        .iter()
        .map(|x| x[&("K0001".to_string(), 1)].parse().expect("value"))
        .collect();
    assert_eq!(values, tapers);
    // Again without --force: refused, the file as it was.
    let o = tg(&[
        "inspections",
        "export",
        "--db",
        s(&db),
        "--dfq",
        s(&out),
        "--joint",
        "J-0",
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("--dfq") && err.contains("exists"), "{err}");
    assert_eq!(std::fs::read(&out).expect("dfq"), bytes);
    ok(&tg(&[
        "inspections",
        "export",
        "--db",
        s(&db),
        "--dfq",
        s(&out),
        "--joint",
        "J-0",
        "--force",
    ]));
    assert_eq!(parse_dfq(&std::fs::read(&out).expect("dfq")).sets.len(), 1);
    // No inspection matches: an error naming the flag.
    let o = tg(&[
        "inspections",
        "export",
        "--db",
        s(&db),
        "--dfq",
        s(&dir.path().join("none.dfq")),
        "--joint",
        "nope",
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("--dfq") && err.contains("no current inspection"),
        "{err}"
    );
    // spc --dfq beside the chart; an existing file is kept (and nothing drawn).
    let svg = dir.path().join("t.svg");
    let sd = dir.path().join("t.dfq");
    let spc = |extra: &[&str]| {
        let mut a = vec![
            "spc",
            "--db",
            s(&db),
            "--element",
            "taper",
            "--out",
            s(&svg),
            "--dfq",
            s(&sd),
        ];
        a.extend_from_slice(extra);
        tg(&a)
    };
    let text = ok(&spc(&[]));
    assert!(text.contains("Q-DAS"), "{text}");
    let f = parse_dfq(&std::fs::read(&sd).expect("dfq"));
    assert_eq!(f.sets.len(), 3);
    assert_eq!(f.header[&("K2142".to_string(), 1)], "mm/m");
    std::fs::remove_file(&svg).expect("rm svg");
    let o = spc(&[]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--dfq"));
    assert!(!svg.exists(), "refused before drawing");
    ok(&spc(&["--force", "--last", "2"]));
    assert_eq!(parse_dfq(&std::fs::read(&sd).expect("dfq")).sets.len(), 2);
    // An unknown element: clap names the flag.
    let o = tg(&[
        "spc",
        "--db",
        s(&db),
        "--element",
        "roundness",
        "--out",
        s(&svg),
        "--dfq",
        s(&sd),
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--element"));
}
