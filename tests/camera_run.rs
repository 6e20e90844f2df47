//! `threadgauge run --camera sim --laser emulator`: the whole rig loop on this machine.

use std::process::Command;

#[test]
fn rig_loop_measures_every_frame_with_exact_accounting() {
    let bin = env!("CARGO_BIN_EXE_threadgauge");
    let dir = tempfile::tempdir().expect("temp dir");
    let cap = dir.path().join("cap");
    let rig = concat!(env!("CARGO_MANIFEST_DIR"), "/hw/rigs/reference.toml");
    let sim = Command::new(bin)
        .args([
            "simulate", "--rig", rig, "--thread", "api-10rd", "--frames", "1",
        ])
        .args(["--seed", "5", "--out"])
        .arg(&cap)
        .output()
        .expect("simulate runs");
    assert!(
        sim.status.success(),
        "{}",
        String::from_utf8_lossy(&sim.stderr)
    );
    let out = Command::new(bin)
        .args([
            "run", "--camera", "sim", "--laser", "emulator", "--rig", rig, "--calib",
        ])
        .arg(cap.join("calib.json"))
        .args(["--frames", "2", "--json"])
        .output()
        .expect("run runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("one JSON object per line"))
        .collect();
    assert_eq!(lines.len(), 2, "one result per frame: {lines:?}");
    for l in &lines {
        let pitch = l["pitch_mm"].as_f64().expect("pitch_mm");
        let height = l["thread_height_mm"].as_f64().expect("thread_height_mm");
        assert!((pitch - 2.54).abs() < 0.01, "pitch {pitch}");
        assert!((height - 1.412).abs() < 0.03, "height {height}");
        assert_eq!(l["verdict"], "pass", "{l}");
    }
    assert!(
        stderr.contains("acquired 2")
            && stderr.contains("processed 2")
            && stderr.contains("dropped 0"),
        "frame accounting in the report: {stderr}"
    );
}
