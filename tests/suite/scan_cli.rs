//! `threadgauge scan` on the twin: the sim stage moves, the sim camera renders the box at the
//! stage's true pose, each position is reported as it is done and the capture replays to the
//! same connection.

use std::process::Command;

const RIG: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/hw/rigs/reference.toml");

#[test]
fn a_scan_on_the_twin_reports_every_position_and_writes_a_replayable_capture() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("scan");
    let o = Command::new(env!("CARGO_BIN_EXE_threadgauge"))
        .args([
            "scan",
            "--stage",
            "sim",
            "--camera",
            "sim",
            "--rig",
            RIG,
            "--thread",
            "api-10rd",
            "--from",
            "30",
            "--to",
            "45.9",
            "--step",
            "5.3",
            "--frames-per-position",
            "2",
            "--pixel-scale",
            "0.5",
            "--json",
            "--out",
        ])
        .arg(&out)
        .output()
        .expect("run threadgauge scan");
    let stdout = String::from_utf8_lossy(&o.stdout);
    let stderr = String::from_utf8_lossy(&o.stderr);
    let lines: Vec<serde_json::Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).expect("JSON line"))
        .collect();
    assert!(lines.len() >= 5, "stdout {stdout}\nstderr {stderr}");
    let positions: Vec<&serde_json::Value> = lines
        .iter()
        .filter(|l| l.get("position").is_some())
        .collect();
    assert_eq!(positions.len(), 4, "{stdout}");
    for (k, p) in positions.iter().enumerate() {
        assert_eq!(p["position"], k as u64);
        assert_eq!(p["frames"], 2);
        assert!(p["measured"].as_u64().unwrap_or(0) >= 1, "{p}");
        // The sim stage reports the commanded travel in whole steps.
        let c = p["commanded_mm"].as_f64().expect("commanded");
        let r = p["reported_mm"].as_f64().expect("reported");
        assert!((c - r).abs() < 0.01, "{p}");
    }
    let summary = lines.last().expect("summary");
    assert_eq!(summary["positions_done"], 4, "{summary}");
    assert_eq!(summary["frames_recorded"], 8);
    assert!(summary["stopped"].is_null(), "{summary}");
    let conn = &summary["connection"];
    assert!(
        conn["registration"]["positions"]
            .as_array()
            .is_some_and(|p| p.len() == 4),
        "{conn}"
    );
    assert!(o.status.success(), "{stderr}");
    // The capture holds every frame with its stage position, and replays to a connection.
    let cap = threadgauge::capture::Capture::open(&out).expect("capture");
    assert_eq!(cap.manifest.frames.len(), 8);
    assert!(cap.manifest.frames.iter().all(|f| f.stage.is_some()));
    assert_eq!(
        cap.manifest.scan.as_ref().map(|s| s.positions_mm.len()),
        Some(4)
    );
    let rep = threadgauge::app::replay::replay(
        &threadgauge::app::replay::ReplayOptions {
            dir: out.clone(),
            ..Default::default()
        },
        |_, _, _| {},
    )
    .expect("replay");
    let c = rep.summary.connection.expect("connection");
    assert_eq!(c.result.registration.positions.len(), 4);
}

#[test]
fn a_scan_with_the_sim_camera_needs_the_sim_stage_and_keeps_nothing_half_made() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("scan");
    let o = Command::new(env!("CARGO_BIN_EXE_threadgauge"))
        .args([
            "scan",
            "--stage",
            "grbl:/nonexistent/port",
            "--camera",
            "sim",
            "--rig",
            RIG,
            "--from",
            "0",
            "--to",
            "10",
            "--out",
        ])
        .arg(&out)
        .output()
        .expect("run threadgauge scan");
    assert_eq!(o.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        stderr.contains("--stage grbl:/nonexistent/port"),
        "{stderr}"
    );
    assert!(!out.join("manifest.json").exists());
}

fn tg(args: &[&str], env: &[(&str, &std::path::Path)]) -> std::process::Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_threadgauge"));
    c.args(args)
        .env_remove("THREADGAUGE_DB")
        .env_remove("THREADGAUGE_CONFIG");
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().expect("run threadgauge")
}

fn text(p: &std::path::Path) -> &str {
    p.to_str().expect("utf-8 path")
}

#[test]
fn a_scan_is_refused_before_the_stage_moves_then_recorded_in_the_store_with_its_connection() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let db = tmp.path().join("tg.db");
    let calib = tmp.path().join("calib.json");
    // The twin's calibration of the rig binned to half resolution (--pixel-scale 0.5).
    let mut so = threadgauge::app::simulate::SimulateOptions::new(RIG.into(), tmp.path().join("x"));
    so.pixel_scale = 0.5;
    let sim = threadgauge::app::simulate::build_simulator(&so).expect("simulator");
    let rig = sim.rig().clone();
    threadgauge::optics::true_calibration(&rig)
        .save(&calib, false)
        .expect("calib");
    // Devices and the store come from the config file; the flags name only the scan.
    let cfg = tmp.path().join("threadgauge.toml");
    std::fs::write(
        &cfg,
        format!(
            "[devices]\nrig = {RIG:?}\ncalibration = \"calib.json\"\ncamera = \"sim\"\nstage = \"sim\"\nthread = \"api-10rd\"\n[store]\ndb = \"tg.db\"\nverification_interval_h = 8\n"
        ),
    )
    .expect("config");
    let scan = |out: &std::path::Path| {
        tg(
            &[
                "scan",
                "--from",
                "30",
                "--to",
                "40.6",
                "--step",
                "5.3",
                "--frames-per-position",
                "1",
                "--pixel-scale",
                "0.5",
                "--json",
                "--joint",
                "J-77/B",
                "--end",
                "box",
                "--operator",
                "Ana",
                "--out",
                text(out),
            ],
            &[("THREADGAUGE_CONFIG", &cfg)],
        )
    };
    // The calibration is not registered: refused, and the stage never moved (no capture).
    let refused = tmp.path().join("refused");
    let o = scan(&refused);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("not registered"), "{stderr}");
    assert!(
        !refused.exists(),
        "a refused scan made {}",
        refused.display()
    );

    let ok = |o: std::process::Output| {
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8_lossy(&o.stdout).into_owned()
    };
    crate::store_support::register_rig(&db, &rig.name, &[&calib]);
    let out = tmp.path().join("scan");
    let o = scan(&out);
    let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
    let stdout = ok(o);
    assert!(stderr.contains("recorded in"), "{stderr}");
    let summary: serde_json::Value =
        serde_json::from_str(stdout.lines().last().expect("summary")).expect("json");
    let list = ok(tg(
        &["inspections", "list", "--json"],
        &[("THREADGAUGE_CONFIG", &cfg)],
    ));
    let rows: Vec<serde_json::Value> = list
        .lines()
        .map(|l| serde_json::from_str(l).expect("json line"))
        .collect();
    assert_eq!(rows.len(), 1, "{list}");
    let r = &rows[0];
    assert_eq!(r["joint"]["pipe_number"], "J-77/B");
    assert_eq!(r["operator"], "Ana");
    assert_eq!(r["verdict"], summary["verdict"], "{r}\n{summary}");
    assert_eq!(
        r["calibration_id"],
        threadgauge::app::inspect::sha256_file(&calib)
            .expect("sha")
            .as_str()
    );
    assert_eq!(
        r["manifest_sha256"],
        threadgauge::app::inspect::sha256_file(&out.join("manifest.json"))
            .expect("sha")
            .as_str()
    );
    // The stored elements are the scan's connection: its cumulative lead, its taper windows.
    let show: serde_json::Value = serde_json::from_str(&ok(tg(
        &[
            "inspections",
            "show",
            r["uuid"].as_str().expect("uuid"),
            "--json",
        ],
        &[("THREADGAUGE_CONFIG", &cfg)],
    )))
    .expect("show json");
    let elements = show["elements"].as_array().expect("elements");
    let cum = elements
        .iter()
        .find(|e| e["element"] == "cumulative_lead" && e["z_from_mm"].is_null())
        .expect("cumulative lead summary");
    let want = summary["connection"]["cumulative_lead_error_mm"]
        .as_f64()
        .expect("scan's cumulative lead");
    assert!(
        (cum["value"].as_f64().expect("value") - want).abs() < 1e-12,
        "{cum}"
    );
    assert!(elements
        .iter()
        .any(|e| e["element"] == "thread_height" && !e["z_from_mm"].is_null()));
}
