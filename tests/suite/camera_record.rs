//! `threadgauge cameras` and `record` end to end through the real binary, with the laser
//! controller emulated on a real pty (in this process, or inside `record`).

use crate::acquire_support;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use threadgauge::base::{FrameImage, LaserState};
use threadgauge::capture::Capture;
use threadgauge::driver::laser::emulator::{Emulator, EmulatorConfig, EmulatorEvent};
use threadgauge::driver::laser::protocol::Reason;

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
    let cap = recorded(
        bin()
            .args(["record", "--camera"])
            .arg(format!("replay:{}", src.display()))
            .args(["--frames", "8", "--out"])
            .arg(&out),
        &out,
    );
    let m = &cap.manifest;
    assert_eq!(m.source, "record");
    assert_eq!(
        m.frames.len() as u64 + m.frames_failed + m.dropped_writer,
        8,
        "{m:?}"
    );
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
    let cap = recorded(
        bin()
            .args([
                "record", "--fake", "--camera", &id, "--frames", "5", "--fps", "20", "--out",
            ])
            .arg(&out),
        &out,
    );
    assert_eq!(
        cap.manifest.frames.len() as u64 + cap.manifest.frames_failed + cap.manifest.dropped_writer,
        5
    );
    assert!(!cap.manifest.frames.is_empty());
    cap.read_frame(&cap.manifest.frames[0]).unwrap();
}

/// Runs a `record` command that must succeed; the complete capture it wrote to `out`.
fn recorded(cmd: &mut Command, out: &Path) -> Capture {
    let run = cmd.output().unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let cap = Capture::open(out).unwrap();
    assert!(cap.manifest.complete, "{:?}", cap.manifest);
    cap
}

/// `record --camera sim` with the given laser argument into `out`, for `frames` frames.
fn record_sim(laser: &str, frames: u64, out: &Path) -> Command {
    let mut c = bin();
    c.args(["record", "--camera", "sim", "--laser", laser])
        .args(["--frames", &frames.to_string(), "--out"])
        .arg(out);
    c
}

/// The emulator's laser changes so far: (on, reason, emulator ms).
fn laser_changes(emu: &Emulator) -> Vec<(bool, Reason, f64)> {
    emu.events()
        .try_iter()
        .filter_map(|e| match e {
            EmulatorEvent::Laser { t_ms, on, reason } => Some((on, reason, t_ms)),
            _ => None,
        })
        .collect()
}

/// A laser controller emulated in this process on a pty, linked as `dir/laser`.
fn linked_emulator(dir: &Path) -> (Emulator, std::path::PathBuf) {
    let port = dir.join("laser");
    let emu = Emulator::start(EmulatorConfig {
        link: Some(port.clone()),
        ..EmulatorConfig::default()
    })
    .expect("laser emulator on a pty");
    (emu, port)
}

fn assert_every_frame_lit(cap: &Capture) {
    assert!(!cap.manifest.frames.is_empty());
    for rec in &cap.manifest.frames {
        assert_eq!(rec.laser, LaserState::On, "frame {}: {rec:?}", rec.seq);
        cap.read_frame(rec)
            .unwrap_or_else(|e| panic!("frame {} listed but unreadable: {e}", rec.seq));
    }
}

#[test]
fn record_with_a_laser_port_lists_the_laser_per_frame_and_switches_it_off() {
    let tmp = tempfile::tempdir().unwrap();
    let (emu, port) = linked_emulator(tmp.path());
    let out = tmp.path().join("rec");
    let cap = recorded(&mut record_sim(port.to_str().unwrap(), 2, &out), &out);
    assert_eq!(cap.manifest.frames.len(), 2, "{:?}", cap.manifest);
    assert_every_frame_lit(&cap);
    let changes = laser_changes(&emu);
    assert!(
        changes.iter().any(|c| c.0 && c.1 == Reason::Command),
        "laser switched on: {changes:?}"
    );
    let last = changes.last().expect("laser changes");
    assert_eq!((last.0, last.1), (false, Reason::Command), "{changes:?}");
    assert!(!emu.laser_on());
}

#[test]
fn record_with_the_built_in_emulator_logs_its_json() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("rec");
    let log = tmp.path().join("emu.jsonl");
    let cap = recorded(
        record_sim("emulator", 2, &out)
            .arg("--emulator-json")
            .arg(&log),
        &out,
    );
    assert_every_frame_lit(&cap);
    let lasers: Vec<(String, String)> = std::fs::read_to_string(&log)
        .expect("emulator log")
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).expect("JSON line"))
        .filter(|v| v.get("laser").is_some())
        .map(|v| (v["laser"].to_string(), v["reason"].to_string()))
        .collect();
    let want = |a: &str, b: &str| (format!("{a:?}"), format!("{b:?}"));
    assert_eq!(lasers.first(), Some(&want("on", "command")), "{lasers:?}");
    assert_eq!(lasers.last(), Some(&want("off", "command")), "{lasers:?}");
}

#[test]
fn record_killed_mid_session_leaves_a_valid_manifest_and_the_laser_goes_off() {
    let tmp = tempfile::tempdir().unwrap();
    let (emu, port) = linked_emulator(tmp.path());
    let out = tmp.path().join("rec");
    let mut child = record_sim(port.to_str().unwrap(), 1000, &out)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Wait until the manifest lists two frames, then SIGKILL the recorder.
    let t0 = Instant::now();
    loop {
        let listed = Capture::open(&out)
            .map(|c| c.manifest.frames.len())
            .unwrap_or(0);
        if listed >= 2 {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(60), "no frames recorded");
        assert!(child.try_wait().unwrap().is_none(), "record ended early");
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(emu.laser_on(), "laser on while recording");
    child.kill().unwrap();
    let killed = Instant::now();
    child.wait().unwrap();
    // The controller's watchdog switches the laser off (the host could not).
    while emu.laser_on() {
        assert!(
            killed.elapsed() < Duration::from_millis(600),
            "laser still on"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    let off_after = killed.elapsed();
    let cap = Capture::open(&out).expect("the manifest of a killed session is valid");
    assert!(!cap.manifest.complete, "killed session is not complete");
    assert_every_frame_lit(&cap);
    let last = laser_changes(&emu).pop().expect("laser changes");
    assert_eq!((last.0, last.1), (false, Reason::Watchdog));
    println!(
        "killed after {} frames; laser off {} ms later",
        cap.manifest.frames.len(),
        off_after.as_millis()
    );
}
