//! `threadgauge laser` and `threadgauge laser-emulator`.

use crate::app::laser::{
    self as app_laser, EmulatorNote, LaserCommand, LaserReply, OnOff, DEFAULT_LASER_PORT,
};
use crate::cli::write_line;
use anyhow::Context;
use clap::{Args, Subcommand};
use std::io::BufRead;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Arguments of `laser`.
#[derive(Debug, Args)]
pub struct LaserArgs {
    /// Serial port of the controller (device, udev symlink or pty).
    #[arg(long, default_value = DEFAULT_LASER_PORT, global = true)]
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

/// Runs `laser`.
pub fn run_laser(args: LaserArgs) -> anyhow::Result<()> {
    let laser = app_laser::open_controller(&app_laser::LaserLinkOptions {
        port: args.port.clone(),
        banner_timeout: Duration::from_millis(args.banner_ms),
        reply_timeout: Duration::from_millis(args.timeout_ms),
        retries: args.retries,
    })?;
    let (cmd, hold_s) = match args.action {
        LaserAction::Status => (LaserCommand::Status, None),
        LaserAction::On { for_s } => (
            LaserCommand::On {
                hold: for_s.map(|s| Duration::from_secs_f64(s.max(0.0))),
            },
            for_s,
        ),
        LaserAction::Off => (LaserCommand::Off, None),
        LaserAction::Pulse { duration_us } => (LaserCommand::Pulse { duration_us }, None),
        LaserAction::Trigger {
            delay_us,
            strobe_us,
        } => (
            LaserCommand::Trigger {
                delay_us,
                strobe_us,
            },
            None,
        ),
        LaserAction::Power { permille } => (LaserCommand::Power { permille }, None),
    };
    // A signal during a hold: main's hook has switched the laser off; the hold ends.
    let stop = super::devices::stop_flag();
    let mut failed: Option<anyhow::Error> = None;
    app_laser::run_command(&laser, cmd, &stop, &mut |r| {
        if failed.is_some() {
            return;
        }
        if args.json {
            let written = serde_json::to_string(&r)
                .map_err(anyhow::Error::from)
                .and_then(|l| Ok(write_line(format_args!("{l}"))?));
            failed = written.err();
            return;
        }
        let mut text = app_laser::reply_text(&r);
        if let (
            LaserReply::Laser {
                laser: OnOff::On, ..
            },
            Some(s),
        ) = (&r, hold_s)
        {
            text.push_str(&format!(" for {s} s"));
        }
        failed = write_line(format_args!("{text}")).err().map(Into::into);
    })?;
    if let Some(e) = failed {
        return Err(e);
    }
    Ok(())
}

/// Runs `laser-emulator`.
pub fn run_emulator(args: EmulatorArgs) -> anyhow::Result<()> {
    let opts = app_laser::EmulatorOptions {
        link: args.link.clone(),
        corrupt: args.corrupt,
        drop: args.drop,
        delay_ms: args.delay_ms,
        seed: args.seed,
        watchdog_ms: args.watchdog_ms,
        boot_ms: args.boot_ms,
        reset_on_open: !args.no_reset_on_open,
        interlock_open: args.interlock_open,
        temperature_c: args.temperature_c,
        serial: args.serial.clone(),
        until: args
            .duration_s
            .map(|s| Instant::now() + Duration::from_secs_f64(s.max(0.0))),
    };
    let stop = super::devices::stop_flag();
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
    let mut failed: Option<std::io::Error> = None;
    app_laser::emulate(&opts, &cmd_rx, &stop, &mut |n| {
        let written = match n {
            EmulatorNote::Started { pty } if !args.json => write_line(format_args!(
                "laser emulator on {}{} (stdin: 'interlock open|closed', 'temperature C', 'reenumerate', 'quit')",
                pty.display(),
                args.link
                    .as_ref()
                    .map(|l| format!(", link {}", l.display()))
                    .unwrap_or_default()
            )),
            EmulatorNote::Started { .. } => Ok(()),
            EmulatorNote::Event { pty: Some(p), .. } if !args.json => {
                write_line(format_args!("pty {}", p.display()))
            }
            EmulatorNote::Event { json, .. } => write_line(format_args!("{json}")),
            EmulatorNote::BadCommand(m) => {
                tracing::warn!("{m}");
                Ok(())
            }
            EmulatorNote::Stopped { laser_was_on } if laser_was_on && !args.json => {
                write_line(format_args!("emulator stopped: laser off"))
            }
            EmulatorNote::Stopped { .. } => Ok(()),
        };
        // Nobody reads stdout any more: the emulator keeps serving the port (its job); the
        // first error is reported at the end.
        if let (Err(e), None) = (written, &failed) {
            failed = Some(e);
        }
    })?;
    if let Some(e) = failed {
        return Err(e.into());
    }
    Ok(())
}
