//! `threadgauge laser` and `threadgauge laser-emulator`.

use crate::driver::laser::protocol::fault_names;
use crate::driver::laser::{
    Emulator, EmulatorConfig, EmulatorEvent, LaserConfig, LaserController, PortTarget,
    StatusReport, DEFAULT_PORT,
};
use anyhow::Context;
use clap::{Args, Subcommand};
use std::io::BufRead;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Arguments of `laser`.
#[derive(Debug, Args)]
pub struct LaserArgs {
    /// Serial port of the controller (device, udev symlink or pty).
    #[arg(long, default_value = DEFAULT_PORT, global = true)]
    pub port: PathBuf,
    /// Print results as one JSON object per line.
    #[arg(long, global = true)]
    pub json: bool,
    /// How long to wait for the controller's HELLO banner after opening (Arduino reset), ms.
    #[arg(long, default_value_t = 2500)]
    pub banner_ms: u64,
    /// Reply timeout per attempt, ms.
    #[arg(long, default_value_t = 150)]
    pub timeout_ms: u64,
    /// Retransmissions per command before giving up.
    #[arg(long, default_value_t = 5)]
    pub retries: u32,
    /// What to do.
    #[command(subcommand)]
    pub action: LaserAction,
}

/// `laser` actions.
#[derive(Debug, Subcommand)]
pub enum LaserAction {
    /// Print firmware, laser state, interlock, temperature and faults.
    Status,
    /// Switch the laser on, keep it on with heartbeats, then off (Ctrl-C switches it off too).
    On {
        /// Seconds to keep the laser on; without it, until Ctrl-C.
        #[arg(long = "for")]
        for_s: Option<f64>,
    },
    /// Switch the laser off.
    Off,
    /// Fire one pulse of US microseconds.
    Pulse {
        /// Pulse duration in microseconds (1..=1000000).
        duration_us: u32,
    },
    /// Fire a laser strobe and, after a delay, the camera trigger line.
    Trigger {
        /// Delay from strobe start to the camera trigger line, microseconds.
        #[arg(long, default_value_t = 0)]
        delay_us: u32,
        /// Strobe duration in microseconds (0: camera line only).
        #[arg(long, default_value_t = 1000)]
        strobe_us: u32,
    },
    /// Set the laser power in permille (0..=1000).
    Power {
        /// Drive level in permille.
        permille: u16,
    },
}

/// Arguments of `laser-emulator`.
#[derive(Debug, Args)]
pub struct EmulatorArgs {
    /// Create (or replace) this symlink to the pty, like udev's /dev/threadgauge/laser.
    #[arg(long)]
    pub link: Option<PathBuf>,
    /// Print every state change as one JSON line on stdout.
    #[arg(long)]
    pub json: bool,
    /// Probability that each byte, in either direction, is corrupted (e.g. 0.01).
    #[arg(long, default_value_t = 0.0)]
    pub corrupt: f64,
    /// Probability that a reply is dropped.
    #[arg(long, default_value_t = 0.0)]
    pub drop: f64,
    /// Delay added before every reply, ms.
    #[arg(long, default_value_t = 0)]
    pub delay_ms: u64,
    /// Seed of the fault injection.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Watchdog time, ms.
    #[arg(long, default_value_t = 500)]
    pub watchdog_ms: u16,
    /// Boot time from reset to the HELLO banner, ms.
    #[arg(long, default_value_t = 50)]
    pub boot_ms: u64,
    /// Do not reset when a host opens the port (a board without the Arduino auto-reset).
    #[arg(long)]
    pub no_reset_on_open: bool,
    /// Start with the interlock open.
    #[arg(long)]
    pub interlock_open: bool,
    /// Diode temperature, °C.
    #[arg(long, default_value_t = 31.25)]
    pub temperature_c: f64,
    /// Serial number reported by HELLO.
    #[arg(long, default_value = "TG-EMU-0001")]
    pub serial: String,
    /// Exit after this many seconds (default: run until Ctrl-C or `quit` on stdin).
    #[arg(long)]
    pub duration_s: Option<f64>,
}

fn status_json(port: &str, laser: &LaserController, s: &StatusReport) -> serde_json::Value {
    let hello = laser.hello();
    serde_json::json!({
        "port": port,
        "serial": hello.as_ref().map(|h| h.serial.clone()),
        "firmware": hello.as_ref().map(|h| h.firmware_string()),
        "watchdog_ms": hello.as_ref().map(|h| h.watchdog_ms),
        "laser": if s.laser_on { "on" } else { "off" },
        "interlock": if s.interlock_open { "open" } else { "closed" },
        "temperature_c": s.temperature_c(),
        "faults": fault_names(s.faults),
        "power_permille": s.power_permille,
        "last_reason": s.last_reason.name(),
        "rx_bad": s.rx_bad,
        "trigger_count": s.trigger_count,
        "uptime_ms": s.uptime_ms,
    })
}

/// Runs `laser`.
pub fn run_laser(args: LaserArgs) -> anyhow::Result<()> {
    let cfg = LaserConfig {
        banner_timeout: Duration::from_millis(args.banner_ms),
        reply_timeout: Duration::from_millis(args.timeout_ms),
        retries: args.retries,
        ..LaserConfig::default()
    };
    let laser = LaserController::open_with(PortTarget::Path(args.port.clone()), cfg)?;
    let port = laser.port_name();
    let say = |what: &str, v: serde_json::Value| {
        if args.json {
            println!("{v}");
        } else {
            println!("{what}");
        }
    };
    match args.action {
        LaserAction::Status => {
            let s = laser.status()?;
            let v = status_json(&port, &laser, &s);
            let text = format!(
                "{port}: serial {} firmware {}, laser {}, interlock {}, {:.2} °C, power {} ‰, \
                 faults [{}], last change: {}, {} triggers, {} bad frames received, up {} ms",
                v["serial"].as_str().unwrap_or("?"),
                v["firmware"].as_str().unwrap_or("?"),
                v["laser"].as_str().unwrap_or("?"),
                v["interlock"].as_str().unwrap_or("?"),
                s.temperature_c(),
                s.power_permille,
                fault_names(s.faults).join(", "),
                s.last_reason.name(),
                s.trigger_count,
                s.rx_bad,
                s.uptime_ms
            );
            say(&text, v);
        }
        LaserAction::On { for_s } => {
            laser.on()?;
            let started = Instant::now();
            say(
                &format!(
                    "{port}: laser on{}",
                    for_s.map(|s| format!(" for {s} s")).unwrap_or_default()
                ),
                serde_json::json!({"port": port, "laser": "on", "t_s": 0.0}),
            );
            let until = for_s.map(|s| started + Duration::from_secs_f64(s.max(0.0)));
            loop {
                if until.is_some_and(|u| Instant::now() >= u) {
                    break;
                }
                std::thread::sleep(Duration::from_millis(50));
                if laser.take_resets() > 0 {
                    eprintln!(
                        "{port}: the controller reset (reconnected); switching the laser on again"
                    );
                    laser.on()?;
                }
                if let Some(ev) = laser.last_event() {
                    if !ev.laser_on {
                        anyhow::bail!(
                            "{port}: the controller switched the laser off ({}, faults [{}])",
                            ev.reason.name(),
                            fault_names(ev.faults).join(", ")
                        );
                    }
                }
            }
            laser.off()?;
            say(
                &format!("{port}: laser off"),
                serde_json::json!({"port": port, "laser": "off", "t_s": started.elapsed().as_secs_f64()}),
            );
        }
        LaserAction::Off => {
            laser.off()?;
            say(
                &format!("{port}: laser off"),
                serde_json::json!({"port": port, "laser": "off"}),
            );
        }
        LaserAction::Pulse { duration_us } => {
            laser.pulse(duration_us)?;
            say(
                &format!("{port}: pulse of {duration_us} us fired"),
                serde_json::json!({"port": port, "pulse_us": duration_us}),
            );
        }
        LaserAction::Trigger {
            delay_us,
            strobe_us,
        } => {
            let n = laser.trigger(delay_us, strobe_us)?;
            say(
                &format!("{port}: trigger {n} fired (strobe {strobe_us} us, camera line after {delay_us} us)"),
                serde_json::json!({"port": port, "trigger_count": n, "delay_us": delay_us, "strobe_us": strobe_us}),
            );
        }
        LaserAction::Power { permille } => {
            let p = laser.set_power(permille)?;
            say(
                &format!("{port}: power {p} permille"),
                serde_json::json!({"port": port, "power_permille": p}),
            );
        }
    }
    Ok(())
}

/// Runs `laser-emulator`.
pub fn run_emulator(args: EmulatorArgs) -> anyhow::Result<()> {
    let cfg = EmulatorConfig {
        serial: args.serial.clone(),
        watchdog_ms: args.watchdog_ms,
        boot_ms: args.boot_ms,
        reset_on_open: !args.no_reset_on_open,
        interlock_open: args.interlock_open,
        temperature_c: args.temperature_c,
        corrupt_rate: args.corrupt.clamp(0.0, 1.0),
        drop_rate: args.drop.clamp(0.0, 1.0),
        delay_ms: args.delay_ms,
        seed: args.seed,
        link: args.link.clone(),
        ..EmulatorConfig::default()
    };
    let emu = Emulator::start(cfg).context("starting the laser emulator")?;
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [
        signal_hook::consts::SIGINT,
        signal_hook::consts::SIGTERM,
        signal_hook::consts::SIGHUP,
    ] {
        signal_hook::flag::register(sig, stop.clone()).context("installing signal handlers")?;
    }
    if !args.json {
        println!(
            "laser emulator on {}{} (stdin: 'interlock open|closed', 'temperature C', 'reenumerate', 'quit')",
            emu.pty_path().display(),
            args.link
                .as_ref()
                .map(|l| format!(", link {}", l.display()))
                .unwrap_or_default()
        );
    }
    // Commands on stdin drive the inputs a physical board would have.
    let (cmd_tx, cmd_rx) = crossbeam_channel::unbounded::<String>();
    std::thread::Builder::new()
        .name("emulator-stdin".into())
        .spawn(move || {
            let stdin = std::io::stdin();
            for line in stdin.lock().lines() {
                let Ok(line) = line else { break };
                if cmd_tx.send(line).is_err() {
                    break;
                }
            }
        })
        .context("spawning the stdin reader")?;
    let until = args
        .duration_s
        .map(|s| Instant::now() + Duration::from_secs_f64(s.max(0.0)));
    let print = |e: &EmulatorEvent| {
        if args.json {
            println!("{}", e.to_json());
        } else {
            match e {
                EmulatorEvent::Pty { path, .. } => println!("pty {}", path.display()),
                other => println!("{}", other.to_json()),
            }
        }
    };
    loop {
        if stop.load(Ordering::SeqCst) || until.is_some_and(|u| Instant::now() >= u) {
            break;
        }
        while let Ok(e) = emu.events().try_recv() {
            print(&e);
        }
        let line = match cmd_rx.recv_timeout(Duration::from_millis(5)) {
            Ok(line) => line,
            Err(crossbeam_channel::RecvTimeoutError::Timeout) => continue,
            Err(crossbeam_channel::RecvTimeoutError::Disconnected) => {
                // stdin closed: keep serving, just without commands.
                std::thread::sleep(Duration::from_millis(5));
                continue;
            }
        };
        {
            let words: Vec<&str> = line.split_whitespace().collect();
            match words.as_slice() {
                ["interlock", "open"] => emu.set_interlock_open(true),
                ["interlock", "closed"] => emu.set_interlock_open(false),
                ["temperature", t] => match t.parse::<f64>() {
                    Ok(t) => emu.set_temperature_c(t),
                    Err(_) => eprintln!("temperature: expected °C, got {t:?}"),
                },
                ["reenumerate"] => emu.reenumerate(),
                ["quit"] => break,
                [] => {}
                _ => eprintln!("unknown emulator command {line:?}"),
            }
        }
    }
    let laser_was_on = emu.laser_on();
    let events = emu.events().clone();
    emu.stop();
    while let Ok(e) = events.try_recv() {
        print(&e);
    }
    if laser_was_on && !args.json {
        println!("emulator stopped: laser off");
    }
    Ok(())
}
