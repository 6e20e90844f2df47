//! `threadgauge stage` against the twin's `sim` stage and the GRBL and controller-board
//! emulators (real pseudo-terminals), and `threadgauge stage-emulator` serving a later
//! `stage` command: typed JSON results, clear errors and non-zero exits.

use serde_json::Value;
use std::io::{BufRead, BufReader};
use std::process::{Command, Output, Stdio};
use std::time::Duration;
use threadgauge::driver::laser::emulator::{Emulator, EmulatorConfig};
use threadgauge::driver::stage::axis::AxisMechanics;
use threadgauge::driver::stage::grbl_emulator::{GrblEmulator, GrblEmulatorConfig, GrblSettings};

fn tg(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_threadgauge"))
        .args(args)
        .env("RUST_LOG", "error")
        .output()
        .expect("run threadgauge")
}

fn json(out: &Output) -> Value {
    assert!(
        out.status.success(),
        "exit {:?}, stderr: {}",
        out.status.code(),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("one JSON object on stdout")
}

fn fails_with(out: &Output, words: &[&str]) {
    assert_eq!(
        out.status.code(),
        Some(1),
        "stdout {}",
        String::from_utf8_lossy(&out.stdout)
    );
    let err = String::from_utf8_lossy(&out.stderr);
    for w in words {
        assert!(err.contains(w), "stderr lacks {w:?}: {err}");
    }
}

#[test]
fn sim_stage_status_move_and_refusals() {
    let v = json(&tg(&["stage", "--stage", "sim", "status", "--json"]));
    assert_eq!(v["format_version"], 1);
    assert_eq!(v["command"], "status");
    assert_eq!(v["stage"]["backend"], "sim");
    assert_eq!(v["status"]["state"]["state"], "not-homed");
    assert!(v["status"]["position_mm"].is_null());
    let v = json(&tg(&[
        "stage",
        "--stage",
        "sim:homed=1,backlash_um=30",
        "move",
        "12.5",
        "--json",
    ]));
    assert_eq!(v["status"]["position_mm"], 12.5);
    assert_eq!(v["target_mm"], 12.5);
    assert_eq!(v["status"]["state"]["state"], "idle");
    // A new process, a new twin: not homed.
    fails_with(
        &tg(&["stage", "--stage", "sim", "move", "5"]),
        &["not homed", "home"],
    );
    fails_with(
        &tg(&["stage", "--stage", "sim:homed=1", "move", "--", "-3"]),
        &["soft limits", "-3.000"],
    );
    fails_with(
        &tg(&[
            "stage",
            "--stage",
            "sim:homed=1,limit_high_mm=50",
            "move",
            "80",
        ]),
        &["high limit switch"],
    );
    fails_with(
        &tg(&["stage", "--stage", "sim:backlash=3", "status"]),
        &["unknown option", "backlash"],
    );
    fails_with(
        &tg(&["stage", "--stage", "robot:1", "status"]),
        &["unknown stage", "sim", "tgc", "grbl"],
    );
    fails_with(
        &tg(&["stage", "--stage", "tgc:/dev/no-such-board", "status"]),
        &["/dev/no-such-board"],
    );
    fails_with(
        &tg(&["stage", "--stage", "grbl:/dev/no-such-grbl", "home"]),
        &["/dev/no-such-grbl", "does not exist"],
    );
    let text = tg(&["stage", "--stage", "sim", "home"]);
    assert!(text.status.success());
    let line = String::from_utf8_lossy(&text.stdout);
    assert!(
        line.contains("sim home: idle, position 0.0000 mm"),
        "{line}"
    );
}

#[test]
fn grbl_emulator_homed_by_one_command_and_moved_by_the_next() {
    // A board without the auto-reset keeps its homing between processes.
    let emu = GrblEmulator::start(GrblEmulatorConfig {
        settings: GrblSettings {
            homing_seek_mm_min: 3000.0,
            max_rate_mm_min: 2400.0,
            accel_mm_s2: 400.0,
            ..GrblSettings::default()
        },
        mechanics: AxisMechanics {
            start_mm: 5.0,
            encoder: false,
            ..AxisMechanics::default()
        },
        reset_on_open: false,
        ..GrblEmulatorConfig::default()
    })
    .unwrap();
    let id = format!("grbl:{}", emu.port_path().display());
    let v = json(&tg(&["stage", "--stage", &id, "status", "--json"]));
    assert_eq!(v["status"]["state"]["state"], "not-homed");
    let v = json(&tg(&["stage", "--stage", &id, "home", "--json"]));
    assert_eq!(v["status"]["position_mm"], 0.0);
    let v = json(&tg(&["stage", "--stage", &id, "move", "10", "--json"]));
    let p = v["status"]["position_mm"].as_f64().unwrap();
    assert!((p - 10.0).abs() < 1e-6, "{p}");
    fails_with(
        &tg(&["stage", "--stage", &id, "move", "400"]),
        &["soft limits", "299.000"],
    );
    let v = json(&tg(&["stage", "--stage", &id, "status", "--json"]));
    assert!((v["status"]["position_mm"].as_f64().unwrap() - 10.0).abs() < 1e-6);
}

#[test]
fn board_emulator_with_the_interlock_open_and_after_a_reset_on_open() {
    let emu = Emulator::start(EmulatorConfig {
        reset_on_open: false,
        axis: Some(AxisMechanics {
            start_mm: 3.0,
            ..AxisMechanics::default()
        }),
        ..EmulatorConfig::default()
    })
    .unwrap();
    let id = format!("tgc:{}", emu.port_path().display());
    let v = json(&tg(&[
        "stage",
        "--stage",
        &id,
        "home",
        "--json",
        "--timeout-s",
        "30",
    ]));
    assert_eq!(v["status"]["position_mm"], 0.0);
    assert!(v["stage"]["firmware"]
        .as_str()
        .unwrap()
        .contains("protocol 2"));
    let v = json(&tg(&["stage", "--stage", &id, "move", "2.5", "--json"]));
    assert_eq!(v["status"]["position_mm"], 2.5);
    emu.set_interlock_open(true);
    fails_with(
        &tg(&["stage", "--stage", &id, "move", "1"]),
        &["interlock is open"],
    );
    emu.set_interlock_open(false);
    // A board that resets when the port opens forgets its homing with every process.
    let resetting = Emulator::start(EmulatorConfig::default()).unwrap();
    let id = format!("tgc:{}", resetting.port_path().display());
    fails_with(&tg(&["stage", "--stage", &id, "move", "1"]), &["not homed"]);
}

#[test]
fn stage_emulator_serves_a_later_stage_command() {
    let mut child = Command::new(env!("CARGO_BIN_EXE_threadgauge"))
        .args(["stage-emulator", "--duration-s", "20", "--no-reset-on-open"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .expect("start stage-emulator");
    let stdout = child.stdout.take().unwrap();
    let mut first = String::new();
    BufReader::new(stdout).read_line(&mut first).unwrap();
    assert!(first.starts_with("stage emulator on /dev/pts/"), "{first}");
    let id = first
        .split("--stage ")
        .nth(1)
        .and_then(|r| r.split(';').next())
        .expect("the id to open it with")
        .to_string();
    assert!(id.starts_with("grbl:/dev/pts/"), "{id}");
    let v = json(&tg(&["stage", "--stage", &id, "status", "--json"]));
    let fw = v["stage"]["firmware"].as_str().unwrap();
    assert!(fw.starts_with("Grbl 1.1h"), "{fw}");
    let _ = child.kill();
    let _ = child.wait_timeout_or_kill(Duration::from_secs(5));
}

trait WaitTimeout {
    fn wait_timeout_or_kill(&mut self, d: Duration) -> Option<std::process::ExitStatus>;
}

impl WaitTimeout for std::process::Child {
    fn wait_timeout_or_kill(&mut self, d: Duration) -> Option<std::process::ExitStatus> {
        let t0 = std::time::Instant::now();
        while t0.elapsed() < d {
            if let Ok(Some(s)) = self.try_wait() {
                return Some(s);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.kill();
        self.wait().ok()
    }
}
