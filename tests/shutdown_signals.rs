//! SIGINT, SIGTERM and SIGHUP on `run`, `record`, `scan` and `calib capture` (the real binary, a laser
//! controller emulated in this process on a pty): the laser goes off at once by the host's
//! command (not the watchdog), acquisition stops within 0.5 s, the files are finished
//! (`complete: true`), the final statistics are printed, and the exit status is 130 / 143 / 129.
//!
//! `run` takes its frames from a looped replay of one twin frame and `record` from a replay of
//! 400 small frames at 20 fps (cameras that deliver frames as a real one does); the sim camera
//! renders each frame inside its wait for it (about a second at full size here), so with it a
//! stop also waits for the frame in hand.

mod acquire_support;

use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::Receiver;
use std::time::{Duration, Instant};
use threadgauge::base::LaserState;
use threadgauge::capture::Capture;
use threadgauge::driver::laser::protocol::Reason;
use threadgauge::driver::laser::{Emulator, EmulatorConfig, EmulatorEvent};

const BIN: &str = env!("CARGO_BIN_EXE_threadgauge");
const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// One twin frame of the reference rig and its calibration, rendered once per test binary.
fn twin_capture() -> &'static (tempfile::TempDir, PathBuf) {
    static CAP: std::sync::OnceLock<(tempfile::TempDir, PathBuf)> = std::sync::OnceLock::new();
    CAP.get_or_init(|| {
        let dir = tempfile::tempdir().expect("tempdir");
        let cap = dir.path().join("cap");
        let out = Command::new(BIN)
            .args([
                "simulate",
                "--rig",
                &format!("{ROOT}/hw/rigs/reference.toml"),
            ])
            .args([
                "--thread", "api-10rd", "--frames", "1", "--seed", "5", "--out",
            ])
            .arg(&cap)
            .output()
            .expect("simulate runs");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        (dir, cap)
    })
}

/// The looped replay camera of [`twin_capture`].
fn replay_camera() -> String {
    format!("replay:{}", twin_capture().1.display())
}

/// A laser controller emulated in this process, linked as `dir/laser`.
fn linked_emulator(dir: &Path) -> (Emulator, PathBuf) {
    let port = dir.join("laser");
    let emu = Emulator::start(EmulatorConfig {
        link: Some(port.clone()),
        ..EmulatorConfig::default()
    })
    .expect("emulator");
    (emu, port)
}

/// The emulator's laser changes so far: (on, reason).
fn laser_changes(emu: &Emulator) -> Vec<(bool, Reason)> {
    emu.events()
        .try_iter()
        .filter_map(|e| match e {
            EmulatorEvent::Laser { on, reason, .. } => Some((on, reason)),
            _ => None,
        })
        .collect()
}

/// Stdout of `child`, line by line.
fn stdout_lines(child: &mut Child) -> Receiver<String> {
    let out = child.stdout.take().expect("piped stdout");
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(out).lines() {
            let Ok(line) = line else { break };
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    rx
}

/// What one signalled command left behind.
struct Ended {
    status: i32,
    stdout: Vec<String>,
    stderr: String,
    /// Signal to laser off, as the emulator saw it.
    laser_off_after: Duration,
}

/// Starts `args` against the emulated laser, waits until `ready` says it is working, sends
/// `sig`, and waits for the laser to go off and the process to end.
fn signal_while_running(
    args: &[&str],
    laser: &Path,
    emu: &Emulator,
    sig: Signal,
    ready: &dyn Fn(&[String]) -> bool,
) -> Ended {
    let mut child = Command::new(BIN)
        .args(args)
        .arg("--laser")
        .arg(laser)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn threadgauge");
    let err = child.stderr.take().expect("piped stderr");
    let stderr = std::thread::spawn(move || std::io::read_to_string(err).unwrap_or_default());
    let lines = stdout_lines(&mut child);
    let mut stdout = Vec::new();
    let t0 = Instant::now();
    while !ready(&stdout) {
        stdout.extend(lines.try_iter());
        assert!(
            child.try_wait().expect("try_wait").is_none(),
            "{args:?} ended before it was signalled: {stdout:?}"
        );
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "{args:?} not working after 120 s"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let was_on = emu.laser_on();
    kill(Pid::from_raw(child.id() as i32), sig).expect("send the signal");
    let signalled = Instant::now();
    while emu.laser_on() {
        assert!(
            signalled.elapsed() < Duration::from_secs(2),
            "laser still on 2 s after {sig}"
        );
        std::thread::sleep(Duration::from_millis(2));
    }
    let laser_off_after = signalled.elapsed();
    let status = loop {
        if let Some(s) = child.try_wait().expect("try_wait") {
            break s;
        }
        assert!(
            signalled.elapsed() < Duration::from_secs(30),
            "{args:?} did not end 30 s after {sig}"
        );
        std::thread::sleep(Duration::from_millis(10));
    };
    stdout.extend(lines.iter());
    let stderr = stderr.join().unwrap_or_default();
    println!(
        "{} {sig}: laser was {}, off {} ms after the signal, exit {:?}, ended {} ms after it",
        args[0],
        if was_on { "on" } else { "off" },
        laser_off_after.as_millis(),
        status.code(),
        signalled.elapsed().as_millis()
    );
    Ended {
        status: status.code().unwrap_or(-1),
        stdout,
        stderr,
        laser_off_after,
    }
}

/// The frame path's "stopped in N ms" from the final statistics on stderr.
fn stop_ms(stderr: &str) -> f64 {
    let at = stderr
        .find("stopped in ")
        .unwrap_or_else(|| panic!("no stop time in the statistics: {stderr}"));
    let rest = &stderr[at + "stopped in ".len()..];
    rest.split(' ')
        .next()
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("stop time unreadable: {rest}"))
}

fn expected_status(sig: Signal) -> i32 {
    128 + sig as i32
}

/// The host, not the watchdog, switched the laser off; it was on before.
fn assert_switched_off_by_the_host(emu: &Emulator, sig: Signal) {
    let changes = laser_changes(emu);
    assert!(
        changes.iter().any(|c| c.0),
        "{sig}: the laser was never on: {changes:?}"
    );
    assert_eq!(
        changes.last().copied(),
        Some((false, Reason::Command)),
        "{sig}: the host must switch the laser off itself: {changes:?}"
    );
}

fn run_case(sig: Signal) {
    let tmp = tempfile::tempdir().expect("tempdir");
    let (emu, laser) = linked_emulator(tmp.path());
    let rig = format!("{ROOT}/hw/rigs/reference.toml");
    let calib = twin_capture().1.join("calib.json");
    let calib = calib.to_str().expect("utf-8 path");
    let camera = replay_camera();
    let args = [
        "run",
        "--camera",
        &camera,
        "--replay-loop",
        "--fps",
        "20",
        "--rig",
        &rig,
        "--calib",
        calib,
        "--json",
    ];
    let e = signal_while_running(&args, &laser, &emu, sig, &|out| out.len() >= 2);
    assert_eq!(e.status, expected_status(sig), "{}", e.stderr);
    assert_switched_off_by_the_host(&emu, sig);
    assert!(e.laser_off_after < Duration::from_millis(500));
    assert!(
        e.stderr.contains("run ended: stopped"),
        "the run says it was stopped: {}",
        e.stderr
    );
    let stop_ms = stop_ms(&e.stderr);
    assert!(stop_ms <= 500.0, "acquisition stopped in {stop_ms} ms");
    // Every frame measured was lit: none after the laser went off.
    assert!(e.stdout.len() >= 2, "{:?}", e.stdout);
    for l in &e.stdout {
        let v: serde_json::Value = serde_json::from_str(l).expect("a JSON result line");
        assert_eq!(v["laser"], "on", "{v}");
    }
}

fn record_case(sig: Signal) {
    let tmp = tempfile::tempdir().expect("tempdir");
    let (emu, laser) = linked_emulator(tmp.path());
    let out = tmp.path().join("rec");
    let out_s = out.to_str().expect("utf-8 path").to_string();
    let listed = |p: &Path| Capture::open(p).map_or(0, |c| c.manifest.frames.len());
    let src = tmp.path().join("src");
    acquire_support::write_capture(
        &src,
        400,
        50_000,
        |i| {
            let mut img = image::GrayImage::new(64, 48);
            img.put_pixel(3, 2, image::Luma([10 + (i % 200) as u8]));
            img
        },
        |_| LaserState::On,
    );
    let camera = format!("replay:{}", src.display());
    let args = [
        "record", "--camera", &camera, "--frames", "1000", "--json", "--out", &out_s,
    ];
    let e = signal_while_running(&args, &laser, &emu, sig, &|_| listed(&out) >= 2);
    assert_eq!(e.status, expected_status(sig), "{}", e.stderr);
    assert_switched_off_by_the_host(&emu, sig);
    let cap = Capture::open(&out).expect("the capture reads back");
    assert!(cap.manifest.complete, "{sig}: {:?}", cap.manifest);
    for f in &cap.manifest.frames {
        assert!(out.join(&f.file).is_file(), "{} listed but missing", f.file);
    }
    let summary: serde_json::Value =
        serde_json::from_str(e.stdout.last().expect("a summary")).expect("JSON summary");
    assert_eq!(summary["stopped"], true, "{summary}");
    assert_eq!(summary["complete"], true, "{summary}");
    assert_eq!(
        summary["frames_recorded"].as_u64(),
        Some(cap.manifest.frames.len() as u64)
    );
    let stop_ms = stop_ms(&e.stderr);
    assert!(stop_ms <= 500.0, "acquisition stopped in {stop_ms} ms");
}

fn scan_case(sig: Signal) {
    let tmp = tempfile::tempdir().expect("tempdir");
    let (emu, laser) = linked_emulator(tmp.path());
    let out = tmp.path().join("scan");
    let out_s = out.to_str().expect("utf-8 path").to_string();
    let rig = format!("{ROOT}/hw/rigs/reference.toml");
    let args = [
        "scan",
        "--stage",
        "sim",
        "--camera",
        "sim",
        "--rig",
        &rig,
        "--thread",
        "api-10rd",
        "--from",
        "30",
        "--to",
        "62",
        "--step",
        "4",
        "--frames-per-position",
        "3",
        "--pixel-scale",
        "0.5",
        "--json",
        "--out",
        &out_s,
    ];
    // Signalled once the first position is reported: the next one is being moved to or lit.
    let e = signal_while_running(&args, &laser, &emu, sig, &|out| {
        out.iter().any(|l| l.contains("\"position\""))
    });
    assert_eq!(e.status, expected_status(sig), "{}", e.stderr);
    assert_switched_off_by_the_host(&emu, sig);
    assert!(e.laser_off_after < Duration::from_millis(500));
    let cap = Capture::open(&out).expect("the scan capture reads back");
    assert!(cap.manifest.complete, "{sig}: {:?}", cap.manifest);
    let why = cap
        .manifest
        .scan
        .as_ref()
        .and_then(|s| s.stopped.clone())
        .unwrap_or_default();
    assert!(why.contains("stop requested"), "{sig}: stopped {why:?}");
    for f in &cap.manifest.frames {
        assert!(out.join(&f.file).is_file(), "{} listed but missing", f.file);
    }
    let summary: serde_json::Value =
        serde_json::from_str(e.stdout.last().expect("a summary")).expect("JSON summary");
    assert!(
        summary["stopped"]
            .as_str()
            .is_some_and(|s| s.contains("stop requested")),
        "{summary}"
    );
    let (done, planned) = (
        summary["positions_done"].as_u64().unwrap_or(0),
        summary["positions_planned"].as_u64().unwrap_or(0),
    );
    assert!(
        done >= 1 && done < planned,
        "{done} of {planned}: {summary}"
    );
    assert_eq!(
        summary["frames_recorded"].as_u64(),
        Some(cap.manifest.frames.len() as u64)
    );
    assert_ne!(summary["verdict"], "pass", "a stopped scan never passes");
    println!(
        "scan {sig}: {done} of {planned} positions, stopped {:?}, acquisition stopped in {} ms",
        summary["stopped"], summary["acquisition_stop_ms"]
    );
    // Where the signal came while frames were being taken, the camera stopped in time.
    if let Some(ms) = summary["acquisition_stop_ms"].as_f64() {
        assert!(ms <= 500.0, "acquisition stopped in {ms} ms");
    }
}

fn calib_capture_case(sig: Signal) {
    let tmp = tempfile::tempdir().expect("tempdir");
    let (emu, laser) = linked_emulator(tmp.path());
    let out = tmp.path().join("session");
    let out_s = out.to_str().expect("utf-8 path").to_string();
    let target = format!("{ROOT}/calib/targets/twin-checker-9x13-1.8mm.toml");
    let listed = |p: &Path| Capture::open(p).map_or(0, |c| c.manifest.frames.len());
    let args = [
        "calib",
        "capture",
        "--camera",
        "sim",
        "--target",
        &target,
        "--out",
        &out_s,
        "--views",
        "40",
        "--max-frames",
        "200",
    ];
    // The laser stays off for a calibration session: the check is the files and the status.
    let e = signal_while_running(&args, &laser, &emu, sig, &|_| listed(&out) >= 1);
    assert_eq!(e.status, expected_status(sig), "{}", e.stderr);
    assert!(!emu.laser_on());
    let cap = Capture::open(&out).expect("the session reads back");
    assert!(cap.manifest.complete, "{sig}: {:?}", cap.manifest);
    assert!(
        e.stdout.iter().any(|l| l.starts_with("stopped")),
        "the session says it was stopped: {:?}",
        e.stdout
    );
}

#[test]
fn run_sigint() {
    run_case(Signal::SIGINT);
}

#[test]
fn run_sigterm() {
    run_case(Signal::SIGTERM);
}

#[test]
fn run_sighup() {
    run_case(Signal::SIGHUP);
}

#[test]
fn record_sigint() {
    record_case(Signal::SIGINT);
}

#[test]
fn record_sigterm() {
    record_case(Signal::SIGTERM);
}

#[test]
fn record_sighup() {
    record_case(Signal::SIGHUP);
}

#[test]
fn scan_sigint() {
    scan_case(Signal::SIGINT);
}

#[test]
fn scan_sigterm() {
    scan_case(Signal::SIGTERM);
}

#[test]
fn scan_sighup() {
    scan_case(Signal::SIGHUP);
}

#[test]
fn calib_capture_sigint() {
    calib_capture_case(Signal::SIGINT);
}

#[test]
fn calib_capture_sigterm() {
    calib_capture_case(Signal::SIGTERM);
}

#[test]
fn calib_capture_sighup() {
    calib_capture_case(Signal::SIGHUP);
}
