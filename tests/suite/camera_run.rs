//! `threadgauge run --camera sim --laser emulator`: the whole rig loop on this machine.

use std::path::{Path, PathBuf};
use std::process::Command;

const RIG: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/hw/rigs/reference.toml");

/// The twin's calibration for the reference rig, written by `simulate` into `dir`.
fn twin_calibration(bin: &str, dir: &Path) -> PathBuf {
    let cap = dir.join("cap");
    let rig = RIG;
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
    cap.join("calib.json")
}

/// Checks one JSON result line of `run`: reference thread measured, verdict pass.
fn check_result(l: &serde_json::Value) {
    let pitch = l["pitch_mm"].as_f64().expect("pitch_mm");
    let height = l["thread_height_mm"].as_f64().expect("thread_height_mm");
    assert!((pitch - 2.54).abs() < 0.01, "pitch {pitch}");
    assert!((height - 1.412).abs() < 0.03, "height {height}");
    assert_eq!(l["verdict"], "pass", "{l}");
}

/// Runs `run --camera sim --laser emulator` on the reference rig with `extra` arguments; the
/// result lines (one JSON object each) and stderr.
fn run_sim(bin: &str, calib: &Path, extra: &[&str]) -> (Vec<serde_json::Value>, String) {
    let out = Command::new(bin)
        .args([
            "run", "--camera", "sim", "--laser", "emulator", "--rig", RIG, "--json", "--calib",
        ])
        .arg(calib)
        .args(extra)
        .output()
        .expect("run runs");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "{stderr}");
    let lines = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("one JSON object per line"))
        .collect();
    (lines, stderr)
}

#[test]
fn rig_loop_measures_every_frame_with_exact_accounting() {
    let bin = env!("CARGO_BIN_EXE_threadgauge");
    let dir = tempfile::tempdir().expect("temp dir");
    let calib = twin_calibration(bin, dir.path());
    let (lines, stderr) = run_sim(bin, &calib, &["--frames", "2"]);
    assert_eq!(lines.len(), 2, "one result per frame: {lines:?}");
    for l in &lines {
        check_result(l);
        assert_eq!(l["laser"], "on", "continuous laser: {l}");
    }
    assert!(
        stderr.contains("acquired 2")
            && stderr.contains("processed 2")
            && stderr.contains("dropped 0"),
        "frame accounting in the report: {stderr}"
    );
}

#[test]
fn strobed_rig_loop_triggers_each_frame_and_records_the_laser_on() {
    let bin = env!("CARGO_BIN_EXE_threadgauge");
    let dir = tempfile::tempdir().expect("temp dir");
    let calib = twin_calibration(bin, dir.path());
    let log = dir.path().join("emulator.jsonl");
    let frames = 3;
    let log_arg = log.display().to_string();
    let (lines, stderr) = run_sim(
        bin,
        &calib,
        &[
            "--frames",
            &frames.to_string(),
            "--strobe",
            // The emulator clocks its camera line and strobe end in a 2 ms poll loop that a
            // loaded machine can delay by 10 ms or more; a long strobe keeps the edge inside it.
            "--strobe-us",
            "100000",
            "--emulator-json",
            &log_arg,
        ],
    );
    assert_eq!(
        lines.len(),
        frames,
        "one result per frame: {lines:?}\n{stderr}"
    );
    for l in &lines {
        assert_eq!(l["laser"], "on", "each strobed exposure saw the laser: {l}");
        check_result(l);
    }
    assert!(
        stderr.contains(&format!("acquired {frames}"))
            && stderr.contains(&format!("processed {frames}"))
            && stderr.contains("dropped 0"),
        "frame accounting in the report: {stderr}"
    );
    // The emulator's own record: one TRIGGER strobe (on, then off when it ends) and one camera
    // line edge per frame, never the laser on continuously, and off at the end.
    let events: Vec<serde_json::Value> = std::fs::read_to_string(&log)
        .expect("emulator JSON log written")
        .lines()
        .map(|l| serde_json::from_str(l).expect("emulator JSON line"))
        .collect();
    let count = |laser: &str, reason: &str| {
        events
            .iter()
            .filter(|e| e["laser"] == laser && e["reason"] == reason)
            .count()
    };
    let edges: Vec<u64> = events
        .iter()
        .filter_map(|e| e["camera_trigger"].as_u64())
        .collect();
    assert_eq!(edges, (1..=frames as u64).collect::<Vec<_>>(), "{events:?}");
    assert_eq!(count("on", "trigger"), frames, "{events:?}");
    assert_eq!(
        count("off", "trigger"),
        frames,
        "strobes end by themselves: {events:?}"
    );
    assert_eq!(count("on", "command"), 0, "no continuous laser: {events:?}");
    let last_laser = events
        .iter()
        .rev()
        .find(|e| e.get("laser").is_some())
        .expect("laser events");
    assert_eq!(last_laser["laser"], "off", "{events:?}");
}

#[test]
fn dark_frames_every_third_become_the_background_of_the_lit_ones() {
    let bin = env!("CARGO_BIN_EXE_threadgauge");
    let dir = tempfile::tempdir().expect("temp dir");
    let calib = twin_calibration(bin, dir.path());
    let log = dir.path().join("emulator.jsonl");
    let log_arg = log.display().to_string();
    let (lines, stderr) = run_sim(
        bin,
        &calib,
        &[
            "--frames",
            "4",
            "--strobe",
            "--strobe-us",
            "100000",
            "--dark-every",
            "3",
            "--emulator-json",
            &log_arg,
        ],
    );
    let laser: Vec<&str> = lines
        .iter()
        .map(|l| l["laser"].as_str().unwrap_or("?"))
        .collect();
    assert_eq!(laser, ["off", "on", "on", "off"], "{lines:?}\n{stderr}");
    for l in &lines {
        if l["laser"] == "off" {
            assert_eq!(l["background"], true, "a dark frame is the background: {l}");
        } else {
            check_result(l);
        }
    }
    let strobes = std::fs::read_to_string(&log)
        .expect("emulator JSON log written")
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).expect("emulator JSON line"))
        .filter(|e| e["laser"] == "on")
        .count();
    assert_eq!(strobes, 2, "only the lit frames were strobed");
}

#[test]
fn replayed_capture_loops_at_a_fixed_rate() {
    let bin = env!("CARGO_BIN_EXE_threadgauge");
    let dir = tempfile::tempdir().expect("temp dir");
    let calib = twin_calibration(bin, dir.path());
    let cap = dir.path().join("cap");
    let replay = format!("replay:{}", cap.display());
    let out = Command::new(bin)
        .args([
            "run", "--camera", &replay, "--laser", "emulator", "--rig", RIG,
        ])
        .arg("--calib")
        .arg(&calib)
        .args(["--json", "--frames", "3", "--replay-loop", "--fps", "20"])
        .output()
        .expect("run runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("one JSON object per line"))
        .collect();
    // A one-frame capture, looped: three results with increasing sequence numbers.
    assert_eq!(lines.len(), 3, "{lines:?}\n{stderr}");
    for l in &lines {
        check_result(l);
    }
    let seqs: Vec<u64> = lines.iter().filter_map(|l| l["frame"].as_u64()).collect();
    assert_eq!(seqs.len(), 3, "{lines:?}");
    assert!(seqs.windows(2).all(|w| w[1] > w[0]), "{seqs:?}");
    assert!(stderr.contains("acquired 3"), "{stderr}");

    // Without --replay-loop the one frame is all there is.
    let out = Command::new(bin)
        .args([
            "run", "--camera", &replay, "--laser", "emulator", "--rig", RIG,
        ])
        .arg("--calib")
        .arg(&calib)
        .args(["--json", "--frames", "3", "--replay-pace", "fast"])
        .output()
        .expect("run runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert_eq!(String::from_utf8_lossy(&out.stdout).lines().count(), 1);
}
