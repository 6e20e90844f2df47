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
