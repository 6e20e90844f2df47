//! `threadgauge cameras` and `record` end to end through the real binary.

mod acquire_support;

use std::path::Path;
use std::process::Command;
use threadgauge::capture::{Capture, FrameImage, LaserState};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_threadgauge"))
}

/// `n` frames of 40x30, 2 ms apart, pixel (3,2) = 10 + frame index.
fn write_capture(out: &Path, n: u64) {
    acquire_support::write_capture(
        out,
        n,
        2000,
        |i| {
            let mut img = image::GrayImage::new(40, 30);
            img.put_pixel(3, 2, image::Luma([10 + i as u8]));
            img
        },
        |_| LaserState::On,
    );
}

#[test]
fn cameras_json_lists_sim_with_all_fields() {
    let out = bin().args(["cameras", "--json"]).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let cams: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let sim = cams.iter().find(|c| c["id"] == "sim").expect("sim listed");
    for k in ["id", "backend", "vendor", "model", "serial"] {
        assert!(sim.get(k).is_some(), "{k} missing in {sim}");
    }
}

#[test]
fn record_from_replay_writes_a_valid_capture_and_refuses_overwrite() {
    let tmp = tempfile::tempdir().unwrap();
    let src = tmp.path().join("src");
    write_capture(&src, 12);
    let out = tmp.path().join("rec");
    let run = bin()
        .args(["record", "--camera"])
        .arg(format!("replay:{}", src.display()))
        .args(["--frames", "8", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let cap = Capture::open(&out).unwrap();
    let m = &cap.manifest;
    assert!(m.complete);
    assert_eq!(m.source, "record");
    assert_eq!(m.frames.len() as u64 + m.frames_failed, 8, "{m:?}");
    assert!(!m.frames.is_empty());
    assert_eq!((m.camera.width_px, m.camera.height_px), (40, 30));
    for rec in &m.frames {
        let img = cap.read_frame(rec).unwrap();
        match img {
            FrameImage::Mono8(i) => assert_eq!(i.get_pixel(3, 2)[0] as u64, 10 + rec.seq),
            other => panic!("expected 8-bit, got {other:?}"),
        }
    }
    // A second run into the same directory must refuse and leave the capture alone.
    let again = bin()
        .args(["record", "--camera"])
        .arg(format!("replay:{}", src.display()))
        .args(["--frames", "2", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(!again.status.success());
    let err = String::from_utf8_lossy(&again.stderr);
    assert!(err.contains("refusing to overwrite"), "{err}");
    assert_eq!(Capture::open(&out).unwrap().manifest.frames, m.frames);
}

#[test]
fn record_with_unknown_camera_names_the_problem() {
    let tmp = tempfile::tempdir().unwrap();
    let run = bin()
        .args(["record", "--camera", "usb:7", "--frames", "1", "--out"])
        .arg(tmp.path().join("x"))
        .output()
        .unwrap();
    assert!(!run.status.success());
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(err.contains("usb:7") && err.contains("genicam:"), "{err}");
}

#[cfg(feature = "genicam")]
#[test]
fn record_from_the_aravis_fake_camera() {
    let list = bin()
        .args(["cameras", "--json", "--fake"])
        .output()
        .unwrap();
    let text = String::from_utf8(list.stdout).unwrap();
    let id = text
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter_map(|c| c["id"].as_str().map(String::from))
        .find(|id| id.starts_with("genicam:") && id.contains("Fake") && !id.contains("GV"))
        .unwrap_or_else(|| panic!("no Fake camera listed: {text}"));
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("rec");
    let run = bin()
        .args([
            "record", "--fake", "--camera", &id, "--frames", "5", "--fps", "20", "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let cap = Capture::open(&out).unwrap();
    assert!(cap.manifest.complete);
    assert_eq!(
        cap.manifest.frames.len() as u64 + cap.manifest.frames_failed,
        5
    );
    assert!(!cap.manifest.frames.is_empty());
    cap.read_frame(&cap.manifest.frames[0]).unwrap();
}
