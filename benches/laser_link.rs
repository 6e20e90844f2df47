//! The link target with the real binaries: `threadgauge laser on --for 3` against
//! `threadgauge laser-emulator --corrupt P --json` over a pty, many runs (several at a time).
//! At 1 % byte corruption: no spurious trip, no wrong state; at 5 %: every trip the emulator
//! made was reported by the host with its cause, and none while the budget held.
//!
//! `cargo bench --all-features --bench laser_link`; `LASER_LINK_RUNS=100,20` sets the runs at
//! 1 % and 5 %, `LASER_LINK_PARALLEL=5` how many run at once.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_threadgauge");

/// What one run gave.
#[derive(Default)]
struct Run {
    /// The emulator's watchdog trips.
    emulator_trips: usize,
    /// The host's trips: (budget exceeded, cause).
    host_trips: Vec<(bool, String)>,
    /// The host said the laser was off by command at the end, and the emulator agrees.
    clean_end: bool,
    answer_rate: f64,
    host_error: Option<String>,
}

fn one_run(dir: &Path, corrupt: f64, seed: u64) -> Run {
    let link = dir.join(format!("laser-{seed}"));
    let mut emu = match Command::new(BIN)
        .args([
            "laser-emulator",
            "--json",
            "--corrupt",
            &corrupt.to_string(),
        ])
        .args(["--seed", &seed.to_string(), "--link"])
        .arg(&link)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
    {
        Ok(c) => c,
        Err(e) => {
            return Run {
                host_error: Some(format!("emulator: {e}")),
                ..Run::default()
            }
        }
    };
    let t0 = Instant::now();
    while !link.exists() && t0.elapsed() < Duration::from_secs(10) {
        std::thread::sleep(Duration::from_millis(5));
    }
    let host = Command::new(BIN)
        .args(["laser", "--json", "--port"])
        .arg(&link)
        .args(["on", "--for", "3"])
        .output();
    let _ = nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(emu.id() as i32),
        nix::sys::signal::Signal::SIGTERM,
    );
    let mut run = Run::default();
    if let Some(out) = emu.stdout.take() {
        let mut last_laser = String::new();
        for line in BufReader::new(out).lines().map_while(Result::ok) {
            let Ok(v) = serde_json::from_str::<serde_json::Value>(&line) else {
                continue;
            };
            if v["laser"] == "off" && v["reason"] == "watchdog" {
                run.emulator_trips += 1;
            }
            if let Some(l) = v["laser"].as_str() {
                last_laser = format!("{l} {}", v["reason"].as_str().unwrap_or(""));
            }
        }
        run.clean_end = last_laser == "off command";
    }
    let _ = emu.wait();
    match host {
        Ok(out) => {
            for line in String::from_utf8_lossy(&out.stdout).lines() {
                let Ok(v) = serde_json::from_str::<serde_json::Value>(line) else {
                    continue;
                };
                if let Some(link) = v.get("link") {
                    run.answer_rate = link["answer_rate"].as_f64().unwrap_or(0.0);
                    for t in link["trips"].as_array().into_iter().flatten() {
                        run.host_trips.push((
                            t["budget_exceeded"].as_bool().unwrap_or(false),
                            t["cause"].as_str().unwrap_or("").to_string(),
                        ));
                    }
                }
            }
            if !out.status.success() {
                run.host_error = Some(String::from_utf8_lossy(&out.stderr).trim().to_string());
            }
        }
        Err(e) => run.host_error = Some(e.to_string()),
    }
    run
}

fn batch(corrupt: f64, runs: u64, parallel: u64, seed0: u64) -> Vec<Run> {
    let dir = match tempfile::tempdir() {
        Ok(d) => d,
        Err(e) => panic!("temp dir: {e}"),
    };
    let mut all = Vec::new();
    let mut next = 0;
    while next < runs {
        let n = parallel.min(runs - next);
        let got: Vec<Run> = std::thread::scope(|s| {
            let hs: Vec<_> = (0..n)
                .map(|k| {
                    let d = dir.path();
                    s.spawn(move || one_run(d, corrupt, seed0 + next + k))
                })
                .collect();
            hs.into_iter()
                .map(|h| h.join().unwrap_or_default())
                .collect()
        });
        all.extend(got);
        next += n;
    }
    all
}

fn report(corrupt: f64, runs: &[Run], elapsed: Duration) {
    let emulator_trips: usize = runs.iter().map(|r| r.emulator_trips).sum();
    let host_trips: usize = runs.iter().map(|r| r.host_trips.len()).sum();
    let spurious = runs
        .iter()
        .flat_map(|r| &r.host_trips)
        .filter(|t| !t.0)
        .count();
    let unreported = runs
        .iter()
        .filter(|r| r.emulator_trips > r.host_trips.len())
        .count();
    let unclean = runs
        .iter()
        .filter(|r| !r.clean_end && r.emulator_trips == 0)
        .count();
    let errors: Vec<&String> = runs.iter().filter_map(|r| r.host_error.as_ref()).collect();
    let mean_answer = runs.iter().map(|r| r.answer_rate).sum::<f64>() / runs.len().max(1) as f64;
    println!(
        "corrupt {:.0} %: {} runs in {:.0} s; answered {:.1} % of attempts on average; emulator \
         watchdog trips {emulator_trips}, host-reported trips {host_trips} (spurious: \
         {spurious}); runs with an unreported trip {unreported}; runs not ending off-by-command \
         without a trip {unclean}; host errors {}",
        100.0 * corrupt,
        runs.len(),
        elapsed.as_secs_f64(),
        100.0 * mean_answer,
        errors.len()
    );
    for r in runs {
        for (_, cause) in &r.host_trips {
            println!("  trip: {cause}");
        }
    }
    for e in errors.iter().take(5) {
        println!("  host error: {e}");
    }
}

fn main() {
    let runs: Vec<u64> = std::env::var("LASER_LINK_RUNS")
        .ok()
        .map(|s| s.split(',').filter_map(|v| v.trim().parse().ok()).collect())
        .unwrap_or_else(|| vec![100, 20]);
    let parallel: u64 = std::env::var("LASER_LINK_PARALLEL")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(5);
    if let Ok(l) = std::fs::read_to_string("/proc/loadavg") {
        println!("load average at start: {}", l.trim());
    }
    for (corrupt, n, seed0) in [(0.01, runs.first(), 1000), (0.05, runs.get(1), 5000)] {
        let Some(&n) = n else { continue };
        let t0 = Instant::now();
        let r = batch(corrupt, n, parallel, seed0);
        report(corrupt, &r, t0.elapsed());
    }
}
