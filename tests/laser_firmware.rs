//! The firmware sketch (hw/firmware, untested on hardware) compiled for this machine with its pty
//! harness and driven by the real host driver: it must follow hw/PROTOCOL.md like the emulator.

use serde_json::Value;
use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::Receiver;
use std::sync::OnceLock;
use std::time::{Duration, Instant};
use threadgauge::driver::laser::protocol::{Reason, StatusCode};
use threadgauge::driver::laser::{LaserConfig, LaserController, PortTarget};

const FW: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/hw/firmware");

/// Builds the harness once per test binary; g++ is part of the Rust toolchain's C environment here.
fn harness() -> &'static PathBuf {
    static BIN: OnceLock<PathBuf> = OnceLock::new();
    BIN.get_or_init(|| {
        let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join("threadgauge-fw-harness");
        let sketch = Path::new(FW).join("threadgauge_laser/threadgauge_laser.ino");
        let status = Command::new("g++")
            .args(["-std=c++11", "-O1", "-Wall", "-Wextra", "-Werror", "-I"])
            .arg(Path::new(FW).join("host"))
            .arg("-x")
            .arg("c++")
            .arg(&sketch)
            .arg(Path::new(FW).join("host/harness.cpp"))
            .args(["-x", "none", "-lutil", "-o"])
            .arg(&out)
            .status()
            .expect("g++ must be installed to build the firmware harness (apt-get install g++)");
        assert!(status.success(), "building {} failed", sketch.display());
        out
    })
}

struct Board {
    child: Child,
    lines: Receiver<Value>,
    link: PathBuf,
    _dir: tempfile::TempDir,
}

impl Drop for Board {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn board(interlock_open: bool) -> Board {
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("laser");
    let mut cmd = Command::new(harness());
    cmd.arg(&link).stdout(Stdio::piped());
    if interlock_open {
        cmd.env("INTERLOCK_OPEN", "1");
    }
    let mut child = cmd.spawn().expect("start firmware harness");
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if let Ok(v) = serde_json::from_str::<Value>(&line) {
                if tx.send(v).is_err() {
                    break;
                }
            }
        }
    });
    let first = rx
        .recv_timeout(Duration::from_secs(10))
        .expect("harness pty line");
    assert!(first["pty"].is_string(), "{first}");
    Board {
        child,
        lines: rx,
        link,
        _dir: dir,
    }
}

fn laser_lines(b: &Board, timeout: Duration, n: usize) -> Vec<Value> {
    let deadline = Instant::now() + timeout;
    let mut v = Vec::new();
    while v.len() < n {
        let left = deadline.saturating_duration_since(Instant::now());
        match b.lines.recv_timeout(left) {
            Ok(l) if l.get("laser").is_some() => v.push(l),
            Ok(_) => {}
            Err(_) => break,
        }
    }
    v
}

fn open(b: &Board) -> LaserController {
    LaserController::open_with(
        PortTarget::Path(b.link.clone()),
        LaserConfig {
            banner_timeout: Duration::from_millis(1500),
            ..LaserConfig::default()
        },
    )
    .expect("open the firmware harness")
}

#[test]
fn firmware_answers_every_command() {
    let b = board(false);
    let laser = open(&b);
    let hello = laser.hello().unwrap();
    assert_eq!(hello.serial, "TG-0001");
    assert_eq!(hello.watchdog_ms, 500);
    let s = laser.status().unwrap();
    assert!(!s.laser_on && !s.interlock_open);
    assert_eq!(s.last_reason, Reason::Boot);
    assert!(
        (25.0..35.0).contains(&s.temperature_c()),
        "{}",
        s.temperature_c()
    );
    laser.on().unwrap();
    assert!(laser.status().unwrap().laser_on);
    assert_eq!(
        laser.pulse(10).unwrap_err().refused_status(),
        Some(StatusCode::BadState)
    );
    laser.off().unwrap();
    assert_eq!(laser.set_power(300).unwrap(), 300);
    laser.pulse(5_000).unwrap();
    std::thread::sleep(Duration::from_millis(50));
    assert_eq!(laser.trigger(100, 500).unwrap(), 1);
    std::thread::sleep(Duration::from_millis(20));
    assert_eq!(laser.trigger(0, 0).unwrap(), 2);
    let s = laser.status().unwrap();
    assert_eq!(
        (s.trigger_count, s.power_permille, s.laser_on),
        (2, 300, false)
    );
    let seen = laser_lines(&b, Duration::from_secs(2), 6);
    let states: Vec<&str> = seen
        .iter()
        .map(|l| l["laser"].as_str().unwrap_or("?"))
        .collect();
    assert_eq!(states, ["on", "off", "on", "off", "on", "off"], "{seen:?}");
}

#[test]
fn firmware_refuses_on_with_interlock_open() {
    let b = board(true);
    let laser = open(&b);
    let e = laser.on().unwrap_err();
    assert_eq!(e.refused_status(), Some(StatusCode::InterlockOpen), "{e}");
    assert!(laser.status().unwrap().interlock_open);
}

#[test]
fn firmware_watchdog_switches_off() {
    let b = board(false);
    let mut port = serialport::new(b.link.to_string_lossy(), 115_200)
        .timeout(Duration::from_millis(300))
        .open()
        .expect("open harness pty");
    std::thread::sleep(Duration::from_millis(200));
    let mut junk = [0u8; 128];
    let _ = port.read(&mut junk); // banner
                                  // V2 of hw/PROTOCOL.md: LASER ON, SEQ 2; then silence.
    port.write_all(&[0x00, 0x07, 0x02, 0x02, 0x01, 0x01, 0xD8, 0x24, 0x00])
        .unwrap();
    let seen = laser_lines(&b, Duration::from_secs(3), 2);
    assert_eq!(seen.len(), 2, "{seen:?}");
    assert_eq!(seen[0]["laser"], "on");
    assert_eq!(seen[1]["laser"], "off");
    let dt = seen[1]["t_ms"].as_f64().unwrap() - seen[0]["t_ms"].as_f64().unwrap();
    assert!(
        (500.0..=600.0).contains(&dt),
        "firmware watchdog after {dt} ms"
    );
}
