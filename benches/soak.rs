//! Soak: `threadgauge run` on a looped replay of one twin frame at 100 fps with the laser
//! controller emulated at 1 % byte corruption, for 30 minutes: no spurious laser trip, no frame
//! with the wrong laser state, drops by cause, memory flat.
//!
//! `cargo bench --all-features --bench soak`; `SOAK_MINUTES` (default 30), `SOAK_FPS` (100),
//! `SOAK_CORRUPT` (0.01) change the run.

use std::io::{BufRead, BufReader, Read};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_threadgauge");
const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn env_or<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// VmRSS of process `pid`, kB.
fn rss_kb(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    s.lines()
        .find(|l| l.starts_with("VmRSS:"))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

fn fail(what: &str) -> ! {
    eprintln!("soak: {what}");
    std::process::exit(1);
}

fn main() {
    let minutes: f64 = env_or("SOAK_MINUTES", 30.0);
    let fps: f64 = env_or("SOAK_FPS", 100.0);
    let corrupt: f64 = env_or("SOAK_CORRUPT", 0.01);
    let dir = tempfile::tempdir().unwrap_or_else(|e| fail(&format!("temp dir: {e}")));
    let cap = dir.path().join("cap");
    let rig = format!("{ROOT}/hw/rigs/reference.toml");
    let sim = Command::new(BIN)
        .args([
            "simulate", "--rig", &rig, "--thread", "api-10rd", "--frames", "1",
        ])
        .args(["--seed", "5", "--out"])
        .arg(&cap)
        .output()
        .unwrap_or_else(|e| fail(&format!("simulate: {e}")));
    if !sim.status.success() {
        fail(&String::from_utf8_lossy(&sim.stderr));
    }
    let link = dir.path().join("laser");
    let emu_log = dir.path().join("emulator.jsonl");
    let emu_out = std::fs::File::create(&emu_log).unwrap_or_else(|e| fail(&e.to_string()));
    let mut emu = Command::new(BIN)
        .args([
            "laser-emulator",
            "--json",
            "--corrupt",
            &corrupt.to_string(),
            "--link",
        ])
        .arg(&link)
        .stdout(emu_out)
        .stderr(Stdio::null())
        .spawn()
        .unwrap_or_else(|e| fail(&format!("laser-emulator: {e}")));
    let t0 = Instant::now();
    while !link.exists() && t0.elapsed() < Duration::from_secs(10) {
        std::thread::sleep(Duration::from_millis(10));
    }
    if let Ok(l) = std::fs::read_to_string("/proc/loadavg") {
        println!("load average at start: {}", l.trim());
    }
    let mut run = Command::new(BIN)
        .args(["run", "--camera"])
        .arg(format!("replay:{}", cap.display()))
        .args([
            "--replay-loop",
            "--fps",
            &fps.to_string(),
            "--rig",
            &rig,
            "--calib",
        ])
        .arg(cap.join("calib.json"))
        .arg("--laser")
        .arg(&link)
        .arg("--json")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| fail(&format!("run: {e}")));
    let pid = run.id();
    let out = run.stdout.take().unwrap_or_else(|| fail("no stdout"));
    let counter = std::thread::spawn(move || {
        let (mut lines, mut on, mut other, mut passed) = (0u64, 0u64, 0u64, 0u64);
        for line in BufReader::new(out).lines().map_while(Result::ok) {
            lines += 1;
            let Ok(v) = serde_json::from_str::<serde_json::Value>(&line) else {
                continue;
            };
            if v["laser"] == "on" {
                on += 1;
            } else {
                other += 1;
            }
            passed += u64::from(v["verdict"] == "pass");
        }
        (lines, on, other, passed)
    });
    let mut err = run.stderr.take().unwrap_or_else(|| fail("no stderr"));
    let err_reader = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = err.read_to_string(&mut s);
        s
    });
    let end = Instant::now() + Duration::from_secs_f64(minutes * 60.0);
    let mut rss: Vec<(f64, u64)> = Vec::new();
    while Instant::now() < end {
        std::thread::sleep(Duration::from_secs(5).min(end - Instant::now()));
        if let Ok(Some(_)) = run.try_wait() {
            break;
        }
        if let Some(kb) = rss_kb(pid) {
            rss.push((t0.elapsed().as_secs_f64(), kb));
        }
    }
    let ended_early = matches!(run.try_wait(), Ok(Some(_)));
    let _ = nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(pid as i32),
        nix::sys::signal::Signal::SIGINT,
    );
    let status = run.wait();
    let (lines, on, other, passed) = counter.join().unwrap_or_default();
    let stderr = err_reader.join().unwrap_or_default();
    let _ = nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(emu.id() as i32),
        nix::sys::signal::Signal::SIGTERM,
    );
    let _ = emu.wait();
    let log = std::fs::read_to_string(&emu_log).unwrap_or_default();
    let trips = log
        .lines()
        .filter(|l| l.contains("\"watchdog\"") && l.contains("\"off\""))
        .count();
    let elapsed = t0.elapsed().as_secs_f64();
    println!(
        "soak: {minutes} min asked, {elapsed:.0} s run{}, exit {:?}, {fps} fps asked, corrupt {:.0} %",
        if ended_early { " (ended early)" } else { "" },
        status.ok().and_then(|s| s.code()),
        100.0 * corrupt
    );
    println!(
        "results: {lines} lines, laser on {on}, other {other}, passed {passed}; emulator \
         watchdog trips {trips}"
    );
    let settled: Vec<u64> = rss
        .iter()
        .filter(|(t, _)| *t > 60.0_f64.min(elapsed / 4.0))
        .map(|r| r.1)
        .collect();
    if let (Some(lo), Some(hi)) = (settled.iter().min(), settled.iter().max()) {
        println!(
            "VmRSS after the first minute: {:.1}-{:.1} MB over {} samples (first {:.1} MB, last {:.1} MB)",
            *lo as f64 / 1024.0,
            *hi as f64 / 1024.0,
            settled.len(),
            settled.first().copied().unwrap_or(0) as f64 / 1024.0,
            settled.last().copied().unwrap_or(0) as f64 / 1024.0
        );
    }
    for l in stderr.lines().filter(|l| {
        l.starts_with("frames:")
            || l.starts_with("lost before")
            || l.starts_with("camera errors")
            || l.starts_with("trigger matching")
            || l.starts_with("run ended")
            || l.contains("laser off by itself")
            || l.starts_with("error")
    }) {
        println!("  {l}");
    }
}
