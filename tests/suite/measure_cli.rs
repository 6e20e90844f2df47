//! `threadgauge replay` and `measure` end to end on a capture rendered by `threadgauge simulate`:
//! one JSON line per frame with the listed keys, a frame that is not an image reported while the
//! replay goes on, the summary with the truth's errors, and a PLY from `measure`.

use serde_json::Value;
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_threadgauge"))
}

const RIG: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/hw/rigs/reference.toml");

/// Runs `threadgauge simulate` on the reference rig into `cap` with the extra arguments.
fn simulate(cap: &std::path::Path, thread: &str, frames: &str, seed: &str, extra: &[&str]) {
    let out = bin()
        .args([
            "simulate", "--rig", RIG, "--thread", thread, "--frames", frames,
        ])
        .args(["--seed", seed])
        .args(extra)
        .arg("--out")
        .arg(cap)
        .output()
        .expect("run simulate");
    assert!(
        out.status.success(),
        "simulate: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Runs `threadgauge replay CAP --json --truth` and parses its JSON lines.
/// `measure FRAME --rig RIG --calib CAP/calib.json --thread THREAD --json EXTRA...`, which must
/// succeed; its JSON result.
fn measure_json(
    frame: &std::path::Path,
    rig: &str,
    cap: &std::path::Path,
    thread: &str,
    extra: &[&str],
) -> Value {
    let out = bin()
        .arg("measure")
        .arg(frame)
        .args(["--rig", rig, "--calib"])
        .arg(cap.join("calib.json"))
        .args(["--thread", thread, "--json"])
        .args(extra)
        .output()
        .expect("measure");
    assert!(
        out.status.success(),
        "measure: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("json")
}

fn replay_json(cap: &std::path::Path) -> Vec<Value> {
    let out = bin()
        .arg("replay")
        .arg(cap)
        .args(["--json", "--truth"])
        .output()
        .expect("replay");
    assert!(
        out.status.success(),
        "replay: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("json line"))
        .collect()
}

#[test]
fn replay_and_measure_a_simulated_capture() {
    let dir = tempfile::tempdir().expect("tempdir");
    let cap = dir.path().join("cap");
    let rig = RIG;
    simulate(&cap, "api-10rd", "3", "4", &["--rotate-deg-per-frame", "5"]);
    // Keep a good frame for `measure`, then break frame 1.
    let good = dir.path().join("good.png");
    std::fs::copy(cap.join("frames/000000.png"), &good).expect("copy frame");
    std::fs::write(cap.join("frames/000001.png"), b"not a png").expect("corrupt frame");

    let lines = replay_json(&cap);
    assert_eq!(lines.len(), 4, "3 frames + summary: {lines:?}");
    for (i, l) in lines[..3].iter().enumerate() {
        assert_eq!(l["frame"].as_u64(), Some(i as u64));
    }
    assert!(
        lines[1]["error"]
            .as_str()
            .unwrap_or("")
            .contains("not a readable image"),
        "{}",
        lines[1]
    );
    for l in [&lines[0], &lines[2]] {
        for key in [
            "pitch_mm",
            "lead_error_per_inch_mm",
            "teeth",
            "thread_height_mm",
            "taper_mm_per_m",
            "verdict",
            "sections",
        ] {
            assert!(!l[key].is_null(), "missing {key}: {l}");
        }
        for stage in [
            "decode",
            "extract",
            "stereo",
            "triangulate",
            "params",
            "total",
        ] {
            assert!(
                l["timing_us"][stage].as_f64().is_some(),
                "timing {stage}: {l}"
            );
        }
        assert_eq!(l["verdict"], "pass", "{l}");
        assert!(
            l["error"]["thread_height_mm"]
                .as_f64()
                .map(|e| e.abs() < 0.015)
                .unwrap_or(false),
            "{l}"
        );
    }
    let s = &lines[3]["summary"];
    assert_eq!(s["frames_measured"].as_u64(), Some(2), "{s}");
    for key in ["pitch_mm", "thread_height_mm", "taper_mm_per_m"] {
        assert!(
            s[key].as_f64().is_some() && s["spread"][key].as_f64().is_some(),
            "{key}: {s}"
        );
        assert!(s["error"][key].as_f64().is_some(), "{key}: {s}");
    }
    assert_eq!(s["verdict"], "pass");

    let ply = dir.path().join("p.ply");
    let ply_arg = ply.to_str().expect("utf-8 path");
    let v = measure_json(&good, rig, &cap, "api-10rd", &["--ply", ply_arg]);
    assert_eq!(v["verdict"], "pass", "{v}");
    let ply_text = std::fs::read_to_string(&ply).expect("ply");
    assert!(ply_text.starts_with("ply\n"));
    // An existing PLY is kept unless --force.
    let out = bin()
        .arg("measure")
        .arg(&good)
        .args(["--rig", rig, "--calib"])
        .arg(cap.join("calib.json"))
        .args(["--ply", ply_arg])
        .output()
        .expect("measure again");
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("--force"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(std::fs::read_to_string(&ply).expect("ply kept"), ply_text);
    let v = measure_json(&good, rig, &cap, "api-10rd", &["--ply", ply_arg, "--force"]);
    assert_eq!(v["verdict"], "pass", "{v}");

    // A frame of the wrong size is refused with the reason.
    let small = dir.path().join("small.png");
    image::GrayImage::new(64, 48).save(&small).expect("save");
    let out = bin()
        .arg("measure")
        .arg(&small)
        .args(["--rig", rig, "--calib"])
        .arg(cap.join("calib.json"))
        .output()
        .expect("measure small");
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("64x48"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn replay_buttress_with_laser_off_frames_as_background() {
    let dir = tempfile::tempdir().expect("tempdir");
    let cap = dir.path().join("cap");
    let rig = RIG;
    simulate(&cap, "buttress", "3", "9", &["--laser", "alternate"]);
    // Frames: 0 laser on, 1 laser off, 2 laser on (measured with frame 1 as background).
    let lines = replay_json(&cap);
    assert_eq!(lines.len(), 4, "3 frames + summary: {lines:?}");
    assert!(lines[0]["background_frame"].is_null(), "{}", lines[0]);
    assert_eq!(lines[1]["laser"], "off", "{}", lines[1]);
    assert_eq!(lines[1]["background"], true, "{}", lines[1]);
    assert_eq!(
        lines[2]["background_frame"].as_u64(),
        Some(1),
        "{}",
        lines[2]
    );
    for l in [&lines[0], &lines[2]] {
        assert_eq!(l["verdict"], "pass", "{l}");
        let e = &l["error"];
        assert!(
            e["thread_height_mm"]
                .as_f64()
                .is_some_and(|x| x.abs() < 0.01)
                && e["pitch_mm"].as_f64().is_some_and(|x| x.abs() < 0.01),
            "{l}"
        );
    }
    let s = &lines[3]["summary"];
    assert_eq!(s["frames"].as_u64(), Some(2), "{s}");
    assert_eq!(s["background_frames"].as_u64(), Some(1), "{s}");
    for key in ["pitch_mm", "thread_height_mm", "taper_mm_per_m"] {
        assert!(
            s["uncertainty"][key].as_f64().is_some_and(|u| u > 0.0),
            "{key}: {s}"
        );
    }

    // `measure --thread buttress` on the laser-on frame 0.
    let v = measure_json(&cap.join("frames/000000.png"), rig, &cap, "buttress", &[]);
    assert_eq!(v["verdict"], "pass", "{v}");
    assert!(v["teeth"].as_u64().is_some_and(|t| t >= 2), "{v}");
}
