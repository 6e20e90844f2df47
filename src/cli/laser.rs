//! `threadgauge laser` and `threadgauge laser-emulator`.

use super::args;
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
    /// Serial port of the controller (device, udev symlink or pty; default: the config file's
    /// devices.laser, else the udev symlink /dev/threadgauge-laser).
    #[arg(long, global = true, value_parser = args::non_empty_path)]
    pub port: Option<PathBuf>,
    /// Print results as one JSON object per line.
    #[arg(long, global = true)]
    pub json: bool,
    /// How long to wait for the controller's HELLO banner after opening (Arduino reset), ms.
    #[arg(long, default_value_t = 2500, value_parser = args::millis, allow_negative_numbers = true)]
    pub banner_ms: u64,
    /// Reply timeout per attempt, ms (1 to 600000).
    #[arg(long, default_value_t = 150, value_parser = args::positive_millis, allow_negative_numbers = true)]
    pub timeout_ms: u64,
    /// Retransmissions per command before giving up (0 to 100).
    #[arg(long, default_value_t = 5, value_parser = args::retries, allow_negative_numbers = true)]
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
        /// Seconds to keep the laser on (0 to 1e6); without it, until Ctrl-C.
        #[arg(long = "for", value_parser = args::duration_s, allow_negative_numbers = true)]
        for_s: Option<f64>,
    },
    /// Switch the laser off.
    Off,
    /// Fire one pulse of US microseconds.
    Pulse {
        /// Pulse duration in microseconds (1..=1000000).
        #[arg(value_parser = args::positive_protocol_us, allow_negative_numbers = true)]
        duration_us: u32,
    },
    /// Fire a laser strobe and, after a delay, the camera trigger line.
    Trigger {
        /// Delay from strobe start to the camera trigger line, microseconds (0..=1000000).
        #[arg(long, default_value_t = 0, value_parser = args::protocol_us, allow_negative_numbers = true)]
        delay_us: u32,
        /// Strobe duration in microseconds (0: camera line only; at most 1000000).
        #[arg(long, default_value_t = 1000, value_parser = args::protocol_us, allow_negative_numbers = true)]
        strobe_us: u32,
    },
    /// Set the laser power in permille (0..=1000).
    Power {
        /// Drive level in permille.
        #[arg(value_parser = args::permille, allow_negative_numbers = true)]
        permille: u16,
    },
}

/// Arguments of `laser-emulator`.
#[derive(Debug, Args)]
pub struct EmulatorArgs {
    /// Create this symlink to the pty, like udev's /dev/threadgauge/laser (an existing path is
    /// replaced only with --force, or when it is a symlink to a pty an emulator made).
    #[arg(long, value_parser = args::non_empty_path)]
    pub link: Option<PathBuf>,
    /// Replace an existing --link path.
    #[arg(long)]
    pub force: bool,
    /// Print every state change as one JSON line on stdout.
    #[arg(long)]
    pub json: bool,
    /// Probability that each byte, in either direction, is corrupted (e.g. 0.01).
    #[arg(long, default_value_t = 0.0, value_parser = args::probability, allow_negative_numbers = true)]
    pub corrupt: f64,
    /// Probability that a reply is dropped (0 to 1).
    #[arg(long, default_value_t = 0.0, value_parser = args::probability, allow_negative_numbers = true)]
    pub drop: f64,
    /// Delay added before every reply, ms.
    #[arg(long, default_value_t = 0, value_parser = args::millis, allow_negative_numbers = true)]
    pub delay_ms: u64,
    /// Seed of the fault injection.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Watchdog time, ms.
    #[arg(long, default_value_t = 500, value_parser = args::watchdog_ms, allow_negative_numbers = true)]
    pub watchdog_ms: u16,
    /// Boot time from reset to the HELLO banner, ms.
    #[arg(long, default_value_t = 50, value_parser = args::millis, allow_negative_numbers = true)]
    pub boot_ms: u64,
    /// Do not reset when a host opens the port (a board without the Arduino auto-reset).
    #[arg(long)]
    pub no_reset_on_open: bool,
    /// Start with the interlock open.
    #[arg(long)]
    pub interlock_open: bool,
    /// Diode temperature, °C.
    #[arg(long, default_value_t = 31.25, value_parser = args::temperature_c, allow_hyphen_values = true)]
    pub temperature_c: f64,
    /// Serial number reported by HELLO (1 to 16 printable ASCII characters).
    #[arg(long, default_value = "TG-EMU-0001", value_parser = args::serial_number)]
    pub serial: String,
    /// Exit after this many seconds (0 to 1e6; default: run until Ctrl-C or `quit` on stdin).
    #[arg(long, value_parser = args::duration_s, allow_negative_numbers = true)]
    pub duration_s: Option<f64>,
}

/// Runs `laser`.
pub fn run_laser(args: LaserArgs) -> anyhow::Result<()> {
    let port = match &args.port {
        Some(p) => p.clone(),
        None => match &super::config()?.file.devices.laser {
            Some(l) if l == "emulator" => anyhow::bail!(
                "devices.laser is `emulator` in the config file: `laser` talks to a port (start `threadgauge laser-emulator` and pass --port)"
            ),
            Some(l) => PathBuf::from(l),
            None => PathBuf::from(DEFAULT_LASER_PORT),
        },
    };
    let laser = app_laser::open_controller(&app_laser::LaserLinkOptions {
        port,
        banner_timeout: Duration::from_millis(args.banner_ms),
        reply_timeout: Duration::from_millis(args.timeout_ms),
        retries: args.retries,
    })?;
    let (cmd, hold_s) = match args.action {
        LaserAction::Status => (LaserCommand::Status, None),
        LaserAction::On { for_s } => (
            LaserCommand::On {
                hold: for_s.map(Duration::from_secs_f64),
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
        force: args.force,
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
            .map(|s| Instant::now() + Duration::from_secs_f64(s)),
    };
    let stop = super::devices::stop_flag();
    // Commands on stdin drive the inputs a physical board would have.
    let cmd_rx = stdin_lines()?;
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

/// The lines of stdin, read on a thread of their own (an emulator's commands).
pub(super) fn stdin_lines() -> anyhow::Result<crossbeam_channel::Receiver<String>> {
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
    Ok(cmd_rx)
}
