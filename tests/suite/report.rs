//! `threadgauge report`: the HTML and PDF report of inspections in a real SQLite store, one
//! from a scan capture rendered by the twin (10 positions at half resolution, with a lead drift of 0.25 mm, so that lead fails) and one
//! from a single capture whose directory is gone by the time of the report. The values in the
//! HTML and in the PDF's text (pdftotext) are the store's; failing elements come first; bad
//! input is refused and leaves files as they were.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

const RIG: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/hw/rigs/reference.toml");

fn tg(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_threadgauge"))
        .args(args)
        .env_remove("THREADGAUGE_DB")
        .env_remove("THREADGAUGE_CONFIG")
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

/// The store with its two inspections, made once per test binary.
struct Fixture {
    _dir: tempfile::TempDir,
    root: PathBuf,
    db: PathBuf,
    scan: Value,
    single: Value,
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let dir = tempfile::tempdir().expect("tempdir");
        let root = dir.path().to_path_buf();
        let db = root.join("tg.db");
        let scan_cap = root.join("scan");
        let single_cap = root.join("single");
        ok(&tg(&[
            "simulate",
            "--rig",
            RIG,
            "--thread",
            "api-8rd",
            "--scan",
            "20:56:4",
            "--pixel-scale",
            "0.5",
            "--lead-drift-mm",
            "0.25",
            "--out",
            s(&scan_cap),
        ]));
        ok(&tg(&[
            "simulate",
            "--rig",
            RIG,
            "--thread",
            "api-10rd",
            "--frames",
            "1",
            "--seed",
            "5",
            "--out",
            s(&single_cap),
        ]));
        let rig_name = crate::store_support::reference_rig_name();
        crate::store_support::register_rig(
            &db,
            &rig_name,
            &[&scan_cap.join("calib.json"), &single_cap.join("calib.json")],
        );
        for (cap, joint) in [(&scan_cap, "J-77"), (&single_cap, "J-78")] {
            ok(&tg(&[
                "replay",
                s(cap),
                "--db",
                s(&db),
                "--joint",
                joint,
                "--end",
                "box",
                "--side",
                "mill",
                "--operator",
                "Ana Ruiz",
                "--heat",
                "H-5521",
                "--grade",
                "L80",
            ]));
        }
        // The single capture is gone by the time of the report.
        std::fs::remove_dir_all(&single_cap).expect("remove the single capture");
        let list = ok(&tg(&["inspections", "list", "--db", s(&db), "--json"]));
        let all: Vec<Value> = list
            .lines()
            .map(|l| serde_json::from_str(l).expect("json line"))
            .collect();
        let by_joint = |j: &str| {
            all.iter()
                .find(|r| r["joint"]["pipe_number"] == j)
                .cloned()
                .expect("inspection of the joint")
        };
        Fixture {
            scan: by_joint("J-77"),
            single: by_joint("J-78"),
            root,
            db,
            _dir: dir,
        }
    })
}

fn uuid(r: &Value) -> &str {
    r["uuid"].as_str().expect("uuid")
}

/// The store's value as the report prints it: 4 decimals (mm), 3 for taper (mm/m), no `-0`.
fn printed(e: &Value) -> String {
    let v = e["value"].as_f64().expect("value");
    let d = if e["element"]
        .as_str()
        .is_some_and(|k| k.starts_with("taper"))
    {
        3
    } else {
        4
    };
    let t = format!("{v:.d$}");
    if t.starts_with('-') && t[1..].chars().all(|c| c == '0' || c == '.') {
        t[1..].to_string()
    } else {
        t
    }
}

fn summaries(r: &Value) -> Vec<&Value> {
    r["elements"]
        .as_array()
        .expect("elements")
        .iter()
        .filter(|e| e["z_from_mm"].is_null() && e["position"].is_null())
        .collect()
}

fn report(id: &str, out: &Path, extra: &[&str]) -> Output {
    let f = fixture();
    let mut a = vec!["report", id, "--db", s(&f.db), "--out", s(out)];
    a.extend_from_slice(extra);
    tg(&a)
}

fn pdf_text(pdf: &Path) -> String {
    let o = Command::new("pdftotext")
        .args(["-layout", s(pdf), "-"])
        .output()
        .expect("pdftotext (poppler-utils) is installed");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// Checks the verdict table in a text (HTML or the PDF's): every summary element's value is
/// there on its row with its result word, and every failing row comes before every passing one.
fn check_elements(text: &str, r: &Value, row_of: impl Fn(&str, &str) -> Option<usize>) {
    let rows = summaries(r);
    assert!(rows.len() >= 4, "{rows:?}");
    let mut fail_at = Vec::new();
    let mut pass_at = Vec::new();
    for e in &rows {
        let v = printed(e);
        let word = match e["pass"].as_bool() {
            Some(true) => "PASS",
            Some(false) => "FAIL",
            None => "not judged",
        };
        let at = row_of(&v, word).unwrap_or_else(|| {
            panic!(
                "{} = {v} with {word} not in the report:\n{text}",
                e["element"]
            )
        });
        match e["pass"].as_bool() {
            Some(true) => pass_at.push(at),
            Some(false) => fail_at.push(at),
            None => {}
        }
    }
    assert!(!fail_at.is_empty() && !pass_at.is_empty(), "{rows:?}");
    let last_fail = fail_at.iter().max().expect("a failing row");
    let first_pass = pass_at.iter().min().expect("a passing row");
    assert!(
        last_fail < first_pass,
        "failing rows first: {fail_at:?} {pass_at:?}"
    );
}

#[test]
fn the_html_report_of_a_scan_holds_the_stored_values_failing_first_and_its_plots() {
    let f = fixture();
    let r = &f.scan;
    assert_eq!(r["verdict"], "fail", "the lead drift fails the connection");
    let out = f.root.join("scan.html");
    ok(&report(&uuid(r)[..8], &out, &[]));
    let html = std::fs::read_to_string(&out).expect("html");
    // The verdict table: one <tr> per element; the value and the result on the same row.
    let table = html
        .split("<table class=\"elements\">")
        .nth(1)
        .and_then(|t| t.split("</table>").next())
        .expect("the elements table");
    let trs: Vec<&str> = table.split("<tr").skip(2).collect();
    check_elements(&html, r, |v, word| {
        trs.iter()
            .position(|tr| tr.contains(&format!(">{v}<")) && tr.contains(word))
    });
    assert!(html.contains("FAIL \u{2718}") && html.contains("PASS \u{2714}"));
    for t in [
        "J-77",
        "Ana Ruiz",
        "H-5521",
        "box, mill side",
        "RING-88",
        "Eng Kim",
        r["calibration_id"].as_str().expect("calibration id"),
        r["manifest_sha256"].as_str().expect("sha"),
        r["capture_dir"].as_str().expect("capture dir"),
        r["software_version"].as_str().expect("software version"),
        uuid(r),
    ] {
        assert!(html.contains(t), "{t} missing from the header");
    }
    // The four scan plots and the walls inline, the frame as a PNG data URI; nothing linked.
    assert!(html.matches("<svg").count() >= 5, "plots inline");
    assert!(html.contains("Lead error over 1 in, per tooth"));
    assert!(html.contains("data:image/png;base64,"));
    assert!(!html.contains("src=\"http") && !html.contains("href=\"http"));
    assert!(!html.contains("not a scan"));
}

#[test]
fn the_pdf_report_of_a_scan_holds_the_stored_values_in_its_text() {
    let f = fixture();
    let r = &f.scan;
    let out = f.root.join("scan.pdf");
    let json = ok(&report(uuid(r), &out, &["--json"]));
    let v: Value = serde_json::from_str(json.trim()).expect("json");
    assert_eq!(v["format"], "pdf");
    assert_eq!(v["frame_shown"], true);
    assert_eq!(v["scan_plots"], true);
    let bytes = std::fs::read(&out).expect("pdf");
    assert!(bytes.starts_with(b"%PDF-"));
    assert_eq!(v["bytes"].as_u64(), Some(bytes.len() as u64));
    let text = pdf_text(&out);
    let lines: Vec<&str> = text.lines().collect();
    check_elements(&text, r, |val, word| {
        lines
            .iter()
            .position(|l| l.split_whitespace().any(|w| w == val) && l.contains(word))
    });
    for t in [
        "J-77",
        "Ana Ruiz",
        "RING-88",
        "FAIL",
        "PASS",
        "Thread inspection report",
        r["calibration_id"].as_str().expect("calibration id"),
        uuid(r),
    ] {
        assert!(text.contains(t), "{t} missing from the PDF text:\n{text}");
    }
}

#[test]
fn a_single_capture_whose_directory_is_gone_reports_what_it_has_and_says_so() {
    let f = fixture();
    let r = &f.single;
    let html_out = f.root.join("single.html");
    let o = ok(&report(uuid(r), &html_out, &[]));
    assert!(o.contains("is gone"), "{o}");
    let html = std::fs::read_to_string(&html_out).expect("html");
    assert!(html.contains("not a scan"));
    assert!(html.contains("is gone"));
    assert!(!html.contains("data:image/png"));
    for e in summaries(r) {
        assert!(html.contains(&format!(">{}<", printed(e))), "{e}");
    }
    let pdf_out = f.root.join("single.pdf");
    ok(&report(uuid(r), &pdf_out, &[]));
    let text = pdf_text(&pdf_out);
    let flat = text.split_whitespace().collect::<Vec<_>>().join(" ");
    assert!(flat.contains("not a scan"), "{flat}");
    assert!(flat.contains("is gone"), "{flat}");
    for e in summaries(r) {
        assert!(
            text.split_whitespace().any(|w| w == printed(e)),
            "{e} not in\n{text}"
        );
    }
}

#[test]
fn bad_input_is_refused_and_leaves_files_as_they_were() {
    let f = fixture();
    let id = uuid(&f.scan);
    // Unknown id.
    let out = f.root.join("none.html");
    let o = report("ffffffff", &out, &[]);
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("no inspection ffffffff"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(!out.exists());
    // Unknown extension.
    let o = report(id, &f.root.join("r.docx"), &[]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("--out") && err.contains(".pdf or .html"),
        "{err}"
    );
    // An existing file is not replaced without --force.
    let keep = f.root.join("keep.html");
    std::fs::write(&keep, "filed earlier").expect("write");
    let o = report(id, &keep, &[]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--force"));
    assert_eq!(
        std::fs::read_to_string(&keep).expect("read"),
        "filed earlier"
    );
    ok(&report(id, &keep, &["--force"]));
    assert!(std::fs::read_to_string(&keep)
        .expect("read")
        .contains("Thread inspection report"));
    // A database that does not exist is not created.
    let missing = f.root.join("missing.db");
    let o = tg(&[
        "report",
        id,
        "--db",
        s(&missing),
        "--out",
        s(&f.root.join("x.pdf")),
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("does not exist"));
    assert!(!missing.exists());
}
