//! `threadgauge serve`'s API with bad input: a malformed POST, an unknown command, a scan started
//! while one runs, a pipe number with odd characters, a wrong token, the engineer's commands
//! without the engineer's token: each a clear JSON error, and nothing lost (the one inspection
//! started is recorded, the live view goes on).

use crate::station_support;

use station_support::{http, Station, ENGINEER, TOKEN};

/// The error document of a refused request: its status field and message.
fn error_of(status: u16, body: &str) -> String {
    let v: serde_json::Value =
        serde_json::from_str(body).unwrap_or_else(|e| panic!("not JSON ({e}): {body}"));
    assert_eq!(v["status"], status, "{body}");
    assert!(v["format_version"].is_u64(), "{body}");
    v["error"].as_str().expect("error text").to_string()
}

#[test]
fn bad_input_gets_clear_json_errors_and_nothing_is_lost() {
    let st = Station::start(&[], &[]);
    // Blocked before the calibration and the verification are registered.
    let (s, b) = st.http(
        "POST",
        "/api/inspections",
        Some(r#"{"pipe_number": "J-1", "end": "box", "operator": "Ana"}"#),
        &[],
    );
    assert_eq!(s, 403, "{b}");
    let e = error_of(403, &b);
    assert!(e.contains("blocked") && e.contains("calibration"), "{e}");
    // The engineer's commands need the engineer's token.
    let (s, b) = st.http(
        "POST",
        "/api/verifications",
        Some(r#"{"standard": "RING-88", "certificate": "C-1", "result": "pass", "by": "X"}"#),
        &[],
    );
    assert_eq!(s, 403, "{b}");
    assert!(error_of(403, &b).contains("engineer"), "{b}");
    st.admit();

    // A malformed POST.
    let (s, b) = st.http(
        "POST",
        "/api/inspections",
        Some(r#"{"pipe_number": "J-1", "end": "#),
        &[],
    );
    assert_eq!(s, 400, "{b}");
    assert!(error_of(400, &b).contains("malformed JSON"), "{b}");
    let (s, b) = st.http("POST", "/api/laser", Some(""), &[]);
    assert_eq!(s, 400, "{b}");
    assert!(error_of(400, &b).contains("empty"), "{b}");
    let (s, b) = st.http("POST", "/api/laser", Some(r#"{"mode": "blink"}"#), &[]);
    assert_eq!(s, 400, "{b}");
    assert!(error_of(400, &b).contains("\"blink\""), "{b}");
    let (s, b) = st.http("POST", "/api/exposure", Some(r#"{"exposure_us": -5}"#), &[]);
    assert_eq!(s, 400, "{b}");
    assert!(error_of(400, &b).contains("exposure_us"), "{b}");
    // An unknown command, and a GET of a command.
    let (s, b) = st.http("POST", "/api/frobnicate", Some("{}"), &[]);
    assert_eq!(s, 404, "{b}");
    assert!(error_of(404, &b).contains("unknown command"), "{b}");
    let (s, b) = st.http("GET", "/api/laser", None, &[]);
    assert_eq!(s, 405, "{b}");
    assert!(error_of(405, &b).contains("POST"), "{b}");
    // Pipe numbers with odd characters.
    for bad in [
        r#"J-1; DROP TABLE inspections"#,
        r#"J 42"#,
        r#"<script>x</script>"#,
        "J\\u00e9",
        "J\\n42",
        "",
    ] {
        let body = format!(r#"{{"pipe_number": "{bad}", "end": "box", "operator": "Ana"}}"#);
        let (s, b) = st.http("POST", "/api/inspections", Some(&body), &[]);
        assert_eq!(s, 400, "{bad}: {b}");
        let e = error_of(400, &b);
        assert!(e.contains("pipe_number"), "{bad}: {e}");
    }
    let (s, b) = st.http(
        "POST",
        "/api/inspections",
        Some(r#"{"pipe_number": "J-1", "end": "pin", "operator": "Ana"}"#),
        &[],
    );
    assert_eq!(s, 400, "{b}");
    assert!(error_of(400, &b).contains("end"), "{b}");
    // A wrong token is refused even on loopback.
    let (s, b) = st.http(
        "GET",
        "/api/state",
        None,
        &[("Authorization", "Bearer nope")],
    );
    assert_eq!(s, 401, "{b}");
    assert!(error_of(401, &b).contains("wrong token"), "{b}");

    // One inspection runs; a second one started meanwhile is refused.
    let (s, b) = st.http(
        "POST",
        "/api/inspections",
        Some(r#"{"pipe_number": "J-42/7", "end": "box", "operator": "Ana"}"#),
        &[],
    );
    assert_eq!(s, 202, "{b}");
    let (s, b) = st.http(
        "POST",
        "/api/inspections",
        Some(r#"{"pipe_number": "J-43", "end": "box", "operator": "Ana"}"#),
        &[],
    );
    assert_eq!(s, 409, "{b}");
    assert!(error_of(409, &b).contains("already running"), "{b}");
    let (s, b) = st.http("POST", "/api/laser", Some(r#"{"mode": "off"}"#), &[]);
    assert_eq!(s, 409, "the scan owns the laser: {b}");
    let done = st.wait_state(120, "the inspection's result", |s| {
        s["job"]["phase"] != "scanning" && s["job"]["phase"] != "recording"
    });
    assert_eq!(done["job"]["phase"], "done", "{done}");
    let result = &done["result"];
    let id = result["id"].as_str().expect("stored id");
    // Nothing lost: exactly the one inspection, as the page shows it.
    let list = st.get_json("/api/inspections");
    let rows = list["inspections"].as_array().expect("list");
    assert_eq!(rows.len(), 1, "{list}");
    assert_eq!(rows[0]["uuid"], id);
    assert_eq!(rows[0]["joint"]["pipe_number"], "J-42/7");
    assert_eq!(rows[0]["verdict"], result["verdict"]);
    // Bad dispositions, then a good one.
    let path = format!("/api/inspections/{id}/disposition");
    let (s, b) = st.http(
        "POST",
        &path,
        Some(r#"{"disposition": "maybe", "by": "Ana"}"#),
        &[],
    );
    assert_eq!(s, 400, "{b}");
    assert!(error_of(400, &b).contains("accepted, rejected"), "{b}");
    let (s, b) = st.http(
        "POST",
        &path,
        Some(r#"{"disposition": "accepted", "by": " "}"#),
        &[],
    );
    assert_eq!(s, 400, "{b}");
    let (s, b) = st.http(
        "POST",
        "/api/inspections/0000aaaa/disposition",
        Some(r#"{"disposition": "accepted", "by": "Ana"}"#),
        &[],
    );
    assert_eq!(s, 404, "{b}");
    let (s, b) = st.http(
        "POST",
        &path,
        Some(r#"{"disposition": "accepted", "by": "Ana"}"#),
        &[],
    );
    assert_eq!(s, 201, "{b}");
    let (s, b) = st.http("GET", "/api/inspections?verdict=maybe", None, &[]);
    assert_eq!(s, 400, "{b}");
    let (s, b) = st.http("GET", "/api/inspections/zz%20top", None, &[]);
    assert_eq!(s, 400, "{b}");
    let shown = st.get_json(&format!("/api/inspections/{id}"));
    assert_eq!(
        shown["dispositions"][0]["disposition"], "accepted",
        "{shown}"
    );
    // The live view is back after the scan and goes on.
    let a = st.wait_state(60, "live again", |s| {
        s["mode"] == "live" && s["live"]["last_frame"].is_u64()
    });
    let f0 = a["live"]["last_frame"].as_u64().unwrap_or(0);
    st.wait_state(30, "new frames", |s| {
        s["live"]["last_frame"].as_u64().is_some_and(|f| f > f0)
    });
}

#[test]
fn the_token_is_checked_on_every_request_off_loopback() {
    // THREADGAUGE_STATION_REQUIRE_TOKEN=1 makes the loopback bind behave as any other address
    // (docs/api.md): the test sends no traffic off this machine.
    let st = Station::start(&[], &[("THREADGAUGE_STATION_REQUIRE_TOKEN", "1")]);
    for (method, path, body) in [
        ("GET", "/", None),
        ("GET", "/api/state", None),
        ("GET", "/api/events", None),
        ("POST", "/api/laser", Some(r#"{"mode": "off"}"#)),
        ("POST", "/api/nothing", Some("{}")),
    ] {
        let (s, b) = st.http(method, path, body, &[]);
        assert_eq!(s, 401, "{method} {path}: {b}");
        assert!(error_of(401, &b).contains("token"), "{b}");
        let (s, b) = st.http(
            method,
            path,
            body,
            &[("Authorization", "Bearer wrong-token-xx")],
        );
        assert_eq!(s, 401, "{method} {path}: {b}");
        assert!(error_of(401, &b).contains("wrong token"), "{b}");
    }
    let auth = format!("Bearer {TOKEN}");
    let (s, b) = st.http("GET", "/api/state", None, &[("Authorization", &auth)]);
    assert_eq!(s, 200, "{b}");
    // The page opened with ?token= sets the cookie its own requests carry.
    let (s, _) = http(&st.addr, "GET", &format!("/?token={TOKEN}"), None, &[]);
    assert_eq!(s, 200);
    let (s, b) = st.http(
        "GET",
        "/api/state",
        None,
        &[("Cookie", &format!("tg_token={TOKEN}"))],
    );
    assert_eq!(s, 200, "{b}");
    // The operator's token does not make an engineer.
    let (s, b) = st.http(
        "POST",
        "/api/calibrations",
        Some(r#"{"valid_days": 30, "approved_by": "X"}"#),
        &[("Authorization", &auth)],
    );
    assert_eq!(s, 403, "{b}");
    let eng = format!("Bearer {ENGINEER}");
    let (s, b) = st.http(
        "POST",
        "/api/calibrations",
        Some(r#"{"valid_days": 30, "approved_by": "Eng Kim"}"#),
        &[("Authorization", &eng)],
    );
    assert_eq!(s, 201, "{b}");
}

#[test]
fn a_bind_off_loopback_without_a_token_does_not_start() {
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_threadgauge"))
        .args([
            "serve",
            "--bind",
            "0.0.0.0:0",
            "--camera",
            "sim",
            "--laser",
            "emulator",
            "--stage",
            "sim",
            "--rig",
        ])
        .arg(station_support::RIG)
        .env_remove("THREADGAUGE_STATION_TOKEN")
        .output()
        .expect("serve runs");
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("0.0.0.0") && err.contains("token"), "{err}");
}

/// The job's position `z` (commanded stage travel, mm).
fn position_at(job: &serde_json::Value, z: f64) -> &serde_json::Value {
    job["positions"]
        .as_array()
        .and_then(|ps| {
            ps.iter()
                .find(|p| (p["z_mm"].as_f64().unwrap_or(f64::NAN) - z).abs() < 1e-6)
        })
        .unwrap_or_else(|| panic!("no position at z {z}: {job}"))
}

#[test]
fn rejected_frames_are_retaken_and_a_position_still_dark_is_reported_by_its_z() {
    // The twin's laser drops out for the first 2 exposures at 35.3 mm (the first try of that
    // position: both frames dark, rejected; its retake lit) and for good at 40.6 mm.
    let st = Station::start(
        &[
            "--sim-laser-dropout",
            "35.3:2",
            "--sim-laser-dropout",
            "40.6:1000",
            "--max-tries",
            "3",
        ],
        &[],
    );
    let s = st.get_json("/api/state");
    assert_eq!(s["scan"]["max_tries"], 3, "{s}");
    assert_eq!(s["scan"]["sim_laser_dropouts"][1]["at_mm"], 40.6, "{s}");
    st.admit();
    let done = st.inspect("J-77");
    let job = &done["job"];
    assert_eq!(job["phase"], "done", "{done}");
    assert_eq!(job["positions_done"], 4, "{job}");

    // 35.3 mm: the first try's 2 frames rejected, 2 retaken, both measured.
    let p1 = position_at(job, 35.3);
    assert_eq!(p1["tries"], 2, "{p1}");
    assert_eq!(p1["retaken"], 2, "{p1}");
    assert_eq!(p1["frames"], 4, "{p1}");
    assert_eq!(p1["measured"], 2, "{p1}");
    // 40.6 mm: three tries, nothing measured: a failed position.
    let p2 = position_at(job, 40.6);
    assert_eq!(p2["tries"], 3, "{p2}");
    assert_eq!(p2["retaken"], 4, "{p2}");
    assert_eq!(p2["measured"], 0, "{p2}");
    // The twin's other positions measure at the first try.
    for z in [30.0, 45.9] {
        let p = position_at(job, z);
        assert_eq!(
            (p["tries"].as_u64(), p["measured"].as_u64()),
            (Some(1), Some(2)),
            "{p}"
        );
    }
    let failed = job["positions_failed"]
        .as_array()
        .expect("failed positions");
    assert_eq!(failed.len(), 1, "{job}");
    assert_eq!(failed[0]["z_mm"], 40.6);
    assert_eq!(job["frames_retaken"], 6, "{job}");
    assert_eq!(job["frames_rejected"], 2 + 6, "{job}");
    assert_eq!(job["positions_retaken"], 2, "{job}");
    assert_eq!(job["frames"], 2 + 4 + 6 + 2, "{job}");

    // The result: the failed position by its z, the scan incomplete (at best), the rest
    // reported; the store has the same verdict.
    let r = &done["result"];
    assert_eq!(r["positions_failed"][0]["z_mm"], 40.6, "{r}");
    assert_eq!(r["frames_retaken"], 6, "{r}");
    assert_ne!(r["verdict"], "pass", "a position not measured: {r}");
    let notes: Vec<&str> = r["notes"]
        .as_array()
        .expect("notes")
        .iter()
        .filter_map(|n| n.as_str())
        .collect();
    assert!(
        notes
            .iter()
            .any(|n| n.contains("z 40.600 mm") && n.contains("after 3 tries")),
        "{notes:?}"
    );
    assert!(
        !r["elements"].as_array().expect("elements").is_empty(),
        "the rest still reported: {r}"
    );
    let id = r["id"].as_str().expect("stored");
    let stored = st.get_json(&format!("/api/inspections/{id}"));
    assert_eq!(stored["verdict"], r["verdict"], "{stored}");

    // The final result uses the retaken frames: the capture holds all 4 frames of 35.3 mm
    // (the 2 dark ones kept), and the store has per-position values from position 1 (only
    // its retaken frames were lit) but none from position 2.
    let capture = std::path::PathBuf::from(r["capture_dir"].as_str().expect("capture"));
    let log = std::fs::read_to_string(capture.join("frames.jsonl")).expect("frames.jsonl");
    let at_1: Vec<serde_json::Value> = log
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).expect("frame line"))
        .filter(|f| f["stage"]["index"] == 1)
        .collect();
    assert_eq!(
        at_1.len(),
        4,
        "every frame of position 1 recorded: {at_1:?}"
    );
    let brightest: Vec<u8> = at_1
        .iter()
        .map(|f| {
            let file = capture.join(f["file"].as_str().expect("file"));
            let img = image::open(&file).expect("frame PNG").to_luma8();
            img.pixels().map(|p| p.0[0]).max().unwrap_or(0)
        })
        .collect();
    assert!(
        brightest[0] <= 2 && brightest[1] <= 2 && brightest[2] > 40 && brightest[3] > 40,
        "first try dark, retake lit: brightest DN {brightest:?}"
    );
    let per_position = |k: u64| {
        stored["elements"]
            .as_array()
            .expect("elements")
            .iter()
            .filter(|e| e["position"] == k)
            .count()
    };
    assert!(
        per_position(1) > 0,
        "position 1 measured from its retake: {stored}"
    );
    assert_eq!(per_position(2), 0, "position 2 never lit: {stored}");
    // Why the scan is incomplete there is kept with the stored summary, too.
    let summary = stored["summary_json"].as_str().expect("stored summary");
    assert!(
        summary.contains("position 2 at z 40.600 mm: 0 of 2 frames measured after 3 tries"),
        "{summary}"
    );
}
