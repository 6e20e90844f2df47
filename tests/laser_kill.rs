//! The real binaries: `threadgauge laser on --for 30` against `threadgauge laser-emulator --json`
//! over a pty. SIGKILL of the host with the laser on: the emulator's watchdog reports the laser
//! off within 600 ms. SIGINT (Ctrl-C): the host switches the laser off itself and exits.

use serde_json::Value;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_threadgauge");

struct EmulatorProcess {
    child: Child,
    lines: Receiver<Value>,
}

impl Drop for EmulatorProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn start_emulator(link: &Path) -> EmulatorProcess {
    let mut child = Command::new(BIN)
        .args(["laser-emulator", "--json", "--link"])
        .arg(link)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .expect("spawn threadgauge laser-emulator");
    let stdout: ChildStdout = child.stdout.take().expect("emulator stdout");
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines() {
            let Ok(line) = line else { break };
            let v: Value = serde_json::from_str(&line)
                .unwrap_or_else(|e| panic!("emulator printed a non-JSON line {line:?}: {e}"));
            if tx.send(v).is_err() {
                break;
            }
        }
    });
    let emu = EmulatorProcess { child, lines: rx };
    let first = next_line(&emu, Duration::from_secs(10), |_| true);
    assert!(
        first["pty"].is_string(),
        "first line should name the pty: {first}"
    );
    let t0 = Instant::now();
    while !link.exists() {
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "link {} not created",
            link.display()
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    emu
}

fn next_line(emu: &EmulatorProcess, timeout: Duration, want: impl Fn(&Value) -> bool) -> Value {
    let deadline = Instant::now() + timeout;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        match emu.lines.recv_timeout(left) {
            Ok(v) if want(&v) => return v,
            Ok(_) => continue,
            Err(RecvTimeoutError::Timeout) => {
                panic!("no matching emulator line within {timeout:?}")
            }
            Err(RecvTimeoutError::Disconnected) => panic!("emulator exited"),
        }
    }
}

fn laser_line(v: &Value, state: &str) -> bool {
    v["laser"] == state
}

fn start_host_on(link: &PathBuf) -> Child {
    Command::new(BIN)
        .args(["laser", "--port"])
        .arg(link)
        .args(["on", "--for", "30"])
        .stdout(Stdio::null())
        .spawn()
        .expect("spawn threadgauge laser on")
}

#[test]
fn sigkill_of_the_host_leaves_the_laser_on_at_most_600_ms() {
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("laser");
    let emu = start_emulator(&link);
    let mut host = start_host_on(&link);
    let on = next_line(&emu, Duration::from_secs(10), |v| laser_line(v, "on"));
    assert_eq!(on["reason"], "command");
    // Let heartbeats flow for a while: the laser must stay on.
    std::thread::sleep(Duration::from_millis(800));
    host.kill().expect("SIGKILL the host"); // Child::kill is SIGKILL on Unix
    let killed_at = Instant::now();
    let _ = host.wait();
    let gone = next_line(&emu, Duration::from_secs(5), |v| {
        v["host"] == "disconnected"
    });
    let off = next_line(&emu, Duration::from_secs(5), |v| v.get("laser").is_some());
    let wall_ms = killed_at.elapsed().as_secs_f64() * 1000.0;
    assert_eq!(off["laser"], "off", "{off}");
    assert_eq!(off["reason"], "watchdog", "{off}");
    let on_ms = on["t_ms"].as_f64().unwrap();
    let gone_ms = gone["t_ms"].as_f64().unwrap();
    let off_ms = off["t_ms"].as_f64().unwrap();
    assert!(
        gone_ms - on_ms > 700.0,
        "laser went off too early: {on} {gone}"
    );
    let after_kill = off_ms - gone_ms;
    eprintln!("laser off {after_kill:.1} ms after the host died (emulator clock), seen by the test {wall_ms:.0} ms after kill");
    assert!(
        after_kill <= 600.0,
        "laser off only {after_kill} ms after the kill"
    );
}

#[test]
fn ctrl_c_switches_the_laser_off_and_exits() {
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("laser");
    let emu = start_emulator(&link);
    let mut host = start_host_on(&link);
    let _on = next_line(&emu, Duration::from_secs(10), |v| laser_line(v, "on"));
    std::thread::sleep(Duration::from_millis(300));
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(host.id() as i32),
        nix::sys::signal::Signal::SIGINT,
    )
    .expect("send SIGINT");
    let off = next_line(&emu, Duration::from_secs(5), |v| v.get("laser").is_some());
    assert_eq!(off["laser"], "off", "{off}");
    assert_eq!(
        off["reason"], "command",
        "the host, not the watchdog, must switch it off: {off}"
    );
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = host.try_wait().unwrap() {
            break s;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "host did not exit after SIGINT"
        );
        std::thread::sleep(Duration::from_millis(10));
    };
    assert_eq!(status.code(), Some(130));
}

#[test]
fn status_command_prints_json() {
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("laser");
    let _emu = start_emulator(&link);
    // The spelling (`laser --port P status --json`) and the flag before the command.
    for json_after in [true, false] {
        let mut cmd = Command::new(BIN);
        cmd.arg("laser");
        if !json_after {
            cmd.arg("--json");
        }
        cmd.arg("--port").arg(&link).arg("status");
        if json_after {
            cmd.arg("--json");
        }
        let out = cmd.output().expect("run threadgauge laser status");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: Value = serde_json::from_slice(&out.stdout).expect("JSON status");
        assert_eq!(v["serial"], "TG-EMU-0001");
        assert_eq!(v["laser"], "off");
        assert_eq!(v["interlock"], "closed");
        assert_eq!(v["last_reason"], "boot");
    }
}
