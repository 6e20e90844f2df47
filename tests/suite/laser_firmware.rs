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
    board_env(if interlock_open {
        &[("INTERLOCK_OPEN", "1")]
    } else {
        &[]
    })
}

/// The harness with environment settings (INTERLOCK_OPEN, INTERLOCK_FILE, AXIS_START_MM,
/// AXIS_LIMIT_HIGH_MM, MISS_STEPS; hw/firmware/host/harness.cpp).
fn board_env(env: &[(&str, &str)]) -> Board {
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("laser");
    let mut cmd = Command::new(harness());
    cmd.arg(&link).stdout(Stdio::piped());
    for (k, v) in env {
        cmd.env(k, v);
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

// ---- the axis of protocol 2 (hw/PROTOCOL.md §11) ---------------------------------------------

use std::sync::Arc;
use threadgauge::driver::laser::protocol::{AxisConfig, AxisFault, FrameDecoder, Request};
use threadgauge::driver::stage::tgc::TgcStage;
use threadgauge::driver::stage::{AxisState, Stage, StageError};

const AXIS_T: Duration = Duration::from_secs(30);

/// 20 mm/s (within the sketch's 8000 steps/s), 200 mm/s², homing at 10 mm/s, 0..`max_mm`.
fn axis_stage(b: &Board, max_mm: f64) -> TgcStage {
    let mut s = TgcStage::from_controller(Arc::new(open(b))).expect("the sketch has an axis");
    s.set_config(AxisConfig {
        soft_max_steps: (max_mm / 0.003_125).round() as i32,
        speed_sps: 6_400,
        accel_sps2: 64_000,
        home_speed_sps: 3_200,
        ..AxisConfig::reference()
    })
    .expect("AXIS CONFIG");
    s
}

#[test]
fn firmware_homes_moves_and_refuses_outside_the_soft_limits() {
    let b = board_env(&[("AXIS_START_MM", "3")]);
    let mut s = axis_stage(&b, 50.0);
    let h = s.controller().hello().unwrap();
    assert_eq!((h.protocol, h.caps), (2, 0x00FF));
    assert_eq!(s.status().unwrap().state, AxisState::NotHomed);
    let e = s.move_to(5.0, AXIS_T).unwrap_err();
    assert!(e.to_string().contains("not homed"), "{e}");
    let st = s.home(AXIS_T).expect("home");
    assert_eq!(st.position_mm, Some(0.0));
    let st = s.move_to(5.0, AXIS_T).expect("move");
    assert_eq!(st.state, AxisState::Idle);
    assert_eq!(st.position_mm, Some(5.0));
    let r = s.axis_report().unwrap();
    assert_eq!((r.position_steps, r.encoder_steps), (1600, 1600));
    s.move_to(2.5, AXIS_T).unwrap();
    assert_eq!(s.axis_report().unwrap().encoder_steps, 800);
    let e = s.move_to(50.5, AXIS_T).unwrap_err();
    assert!(e.to_string().contains("soft limits"), "{e}");
    let c = s.set_config(AxisConfig {
        speed_sps: 9_000,
        ..s.config()
    });
    assert!(c.is_err(), "above the sketch's 8000 steps/s");
}

#[test]
fn firmware_stops_on_a_hard_limit_and_on_missed_steps() {
    let b = board_env(&[("AXIS_START_MM", "2"), ("AXIS_LIMIT_HIGH_MM", "6")]);
    let mut s = axis_stage(&b, 20.0);
    s.home(AXIS_T).unwrap();
    let e = s.move_to(10.0, AXIS_T).unwrap_err();
    assert!(
        matches!(&e, StageError::Fault { state: AxisState::Limit { end }, .. } if end == "high"),
        "{e}"
    );
    assert_eq!(s.status().unwrap().position_mm, None);
    assert_eq!(
        s.controller().last_axis_event().map(|e| e.fault),
        Some(AxisFault::LimitHigh)
    );
    // After 800 steps sent, 30 are lost: the encoder tells.
    let b = board_env(&[("AXIS_START_MM", "2"), ("MISS_STEPS", "800:30")]);
    let mut s = axis_stage(&b, 20.0);
    s.home(AXIS_T).unwrap();
    let e = s.move_to(8.0, AXIS_T).unwrap_err();
    assert!(e.to_string().contains("position mismatch"), "{e}");
}

#[test]
fn firmware_axis_obeys_the_interlock_and_the_watchdog() {
    let dir = tempfile::tempdir().unwrap();
    let flag = dir.path().join("interlock-open");
    let flag_s = flag.display().to_string();
    let b = board_env(&[("AXIS_START_MM", "2"), ("INTERLOCK_FILE", &flag_s)]);
    let mut s = axis_stage(&b, 100.0);
    std::fs::write(&flag, b"").unwrap();
    let e = s.home(AXIS_T).unwrap_err();
    assert!(
        matches!(
            &e,
            StageError::Fault {
                state: AxisState::Interlock,
                ..
            }
        ),
        "{e}"
    );
    std::fs::remove_file(&flag).unwrap();
    // The sketch reads its inputs once a loop pass: wait until it reports the interlock closed.
    let t0 = Instant::now();
    while s.controller().status().unwrap().interlock_open {
        assert!(
            t0.elapsed() < Duration::from_secs(2),
            "interlock still open"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    s.home(AXIS_T).unwrap();
    s.controller().axis_move(25_600).unwrap(); // 80 mm: 4 s
    std::thread::sleep(Duration::from_millis(300));
    std::fs::write(&flag, b"").unwrap();
    std::thread::sleep(Duration::from_millis(100));
    let st = s.status().unwrap();
    assert_eq!(st.state, AxisState::Interlock);
    assert_eq!(st.position_mm, None);
    let r = s.axis_report().unwrap();
    assert!(r.position_steps > 0 && r.position_steps < 25_600, "{r:?}");
    assert_eq!(r.fault, AxisFault::Interlock);
    drop(s);

    // A host that homes and falls silent: the watchdog stops the axis.
    let b = board_env(&[("AXIS_START_MM", "40")]);
    let mut port = serialport::new(b.link.to_string_lossy(), 115_200)
        .timeout(Duration::from_millis(50))
        .open()
        .expect("open harness pty");
    std::thread::sleep(Duration::from_millis(200));
    let mut junk = [0u8; 256];
    let _ = port.read(&mut junk);
    port.write_all(&Request::AxisHome.to_frame(1).encode())
        .unwrap();
    let t0 = Instant::now();
    let mut dec = FrameDecoder::new();
    let mut got = None;
    while got.is_none() && t0.elapsed() < Duration::from_secs(5) {
        let mut buf = [0u8; 256];
        if let Ok(n) = port.read(&mut buf) {
            got = dec
                .feed(&buf[..n])
                .into_iter()
                .flatten()
                .find(|f| f.kind == 0xC1)
                .map(|f| (t0.elapsed(), f));
        }
    }
    let (after, f) = got.expect("an AXIS EVENT");
    assert_eq!(f.data[0], AxisFault::Watchdog.code());
    assert!(after >= Duration::from_millis(500), "{after:?}");
}
