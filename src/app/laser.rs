//! The laser workflows: a rig session's laser (a controller on a port, or on an emulator
//! started here whose events are relayed), and the `laser` commands' typed results.

use crate::app::output::OUTPUT_FORMAT_VERSION;
use crate::base::LaserState;
use crate::driver::camera::TriggerInput;
use crate::driver::laser::emulator::{Emulator, EmulatorConfig, EmulatorError, EmulatorEvent};
use crate::driver::laser::host::{LaserConfig, LaserController, LaserError, PortTarget};
use crate::driver::laser::protocol::{fault_names, StatusReport};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Errors of the laser workflows.
#[derive(Debug, thiserror::Error)]
pub enum LaserSessionError {
    /// The controller failed.
    #[error(transparent)]
    Controller(#[from] LaserError),
    /// The emulator could not be started.
    #[error("starting the laser controller emulator: {0}")]
    Emulator(#[from] EmulatorError),
    /// The emulator's JSON log could not be created or written.
    #[error("emulator log {path}: {source}")]
    Log {
        /// The log file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// An emulator log was asked for a real controller.
    #[error("--emulator-json needs --laser emulator (a real controller has no event log)")]
    LogNeedsEmulator,
    /// The emulator's --link path exists and is not a link to a pty an emulator made.
    #[error("--link {link}: {what} exists: refusing to replace it (pass --force to replace it)")]
    LinkExists {
        /// The link path.
        link: PathBuf,
        /// What is there, in words.
        what: String,
    },
    /// A thread could not be started or panicked.
    #[error("emulator relay: {0}")]
    Relay(String),
    /// The controller switched the laser off by itself while it was held on.
    #[error(
        "{port}: the controller switched the laser off ({reason}, faults [{faults}]): {cause}"
    )]
    SwitchedOff {
        /// The port.
        port: String,
        /// Why (the controller's reason).
        reason: String,
        /// The active faults, comma-separated.
        faults: String,
        /// The host's account of it (for a watchdog trip: whether the budget was exceeded).
        cause: String,
    },
}

/// The laser port name that starts an emulated controller instead of opening a device.
pub const EMULATOR_PORT: &str = "emulator";

/// The laser of a session: a controller on a port, or one on an emulator started here (whose
/// events are relayed: logged as JSON lines, and its camera line wired to a camera input).
pub struct LaserSession {
    /// The controller.
    pub controller: Arc<LaserController>,
    emulator: Option<Emulator>,
    relay: Option<JoinHandle<std::io::Result<()>>>,
    log: Option<PathBuf>,
}

/// What an emulated controller is connected to.
#[derive(Default, Clone)]
pub struct EmulatorWiring {
    /// Its JSON event log.
    pub json: Option<PathBuf>,
    /// The camera input its trigger line drives.
    pub camera_input: Option<TriggerInput>,
}

impl LaserSession {
    /// Opens the controller on `port`, or on an emulator started here for [`EMULATOR_PORT`].
    pub fn open(port: &str, wiring: EmulatorWiring) -> Result<LaserSession, LaserSessionError> {
        if port != EMULATOR_PORT {
            if wiring.json.is_some() {
                return Err(LaserSessionError::LogNeedsEmulator);
            }
            let controller = LaserController::open(port)?;
            return Ok(LaserSession {
                controller: Arc::new(controller),
                emulator: None,
                relay: None,
                log: None,
            });
        }
        let emu = Emulator::start(EmulatorConfig::default())?;
        let log = match &wiring.json {
            Some(p) => Some(std::io::BufWriter::new(std::fs::File::create(p).map_err(
                |source| LaserSessionError::Log {
                    path: p.clone(),
                    source,
                },
            )?)),
            None => None,
        };
        let relay = relay_emulator(emu.events().clone(), wiring.camera_input, log)?;
        let controller = LaserController::open(emu.port_path())?;
        tracing::debug!(port = %emu.port_path().display(), "laser controller emulator started");
        Ok(LaserSession {
            controller: Arc::new(controller),
            emulator: Some(emu),
            relay: Some(relay),
            log: wiring.json,
        })
    }

    /// Switches the laser off, closes the controller (and emulator) and ends the relay.
    pub fn close(mut self) -> Result<(), LaserSessionError> {
        let off = self.controller.off();
        drop(self.controller);
        drop(self.emulator.take());
        if let Some(h) = self.relay.take() {
            let written = h
                .join()
                .map_err(|_| LaserSessionError::Relay("the relay thread panicked".into()))?;
            if let (Err(source), Some(path)) = (written, self.log.take()) {
                return Err(LaserSessionError::Log { path, source });
            }
        }
        Ok(off?)
    }
}

/// Relays the emulator's events until it stops: each one to the JSON log, and each camera
/// trigger-line edge to the camera input with the laser light at that instant (the events come
/// in the emulator's order, so the light is exact whatever the relay's own delay).
fn relay_emulator(
    events: crossbeam_channel::Receiver<EmulatorEvent>,
    camera_input: Option<TriggerInput>,
    mut log: Option<std::io::BufWriter<std::fs::File>>,
) -> Result<JoinHandle<std::io::Result<()>>, LaserSessionError> {
    std::thread::Builder::new()
        .name("laser-relay".into())
        .spawn(move || {
            let mut light = LaserState::Off;
            for ev in events.iter() {
                match &ev {
                    EmulatorEvent::Laser { on, .. } => {
                        light = if *on { LaserState::On } else { LaserState::Off };
                    }
                    EmulatorEvent::CameraTrigger { .. } => {
                        if let Some(input) = &camera_input {
                            input.fire(light);
                        }
                    }
                    _ => {}
                }
                if let Some(w) = log.as_mut() {
                    writeln!(w, "{}", ev.to_json())?;
                }
            }
            if let Some(w) = log.as_mut() {
                w.flush()?;
            }
            Ok(())
        })
        .map_err(|e| LaserSessionError::Relay(format!("cannot start the relay thread: {e}")))
}

/// How the `laser` commands talk to the controller.
#[derive(Debug, Clone)]
pub struct LaserLinkOptions {
    /// The serial port (device, udev symlink or pty).
    pub port: PathBuf,
    /// How long to wait for the HELLO banner after opening (Arduino reset).
    pub banner_timeout: Duration,
    /// Reply timeout per attempt.
    pub reply_timeout: Duration,
    /// Retransmissions per command before giving up.
    pub retries: u32,
}

/// Opens the controller for a `laser` command.
pub fn open_controller(opts: &LaserLinkOptions) -> Result<LaserController, LaserSessionError> {
    let cfg = LaserConfig {
        banner_timeout: opts.banner_timeout,
        reply_timeout: opts.reply_timeout,
        retries: opts.retries,
        ..LaserConfig::default()
    };
    Ok(LaserController::open_with(
        PortTarget::Path(opts.port.clone()),
        cfg,
    )?)
}

/// On or off (the laser), as printed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OnOff {
    /// Emitting.
    On,
    /// Not emitting.
    Off,
}

/// Open or closed (the interlock), as printed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OpenClosed {
    /// Open: the laser cannot emit.
    Open,
    /// Closed.
    Closed,
}

/// `laser status`: what the controller reports.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LaserStatus {
    /// Output format version ([`OUTPUT_FORMAT_VERSION`]).
    pub format_version: u32,
    /// The port.
    pub port: String,
    /// Serial number from HELLO.
    pub serial: Option<String>,
    /// Firmware version from HELLO (major.minor.patch).
    pub firmware: Option<String>,
    /// Watchdog time from HELLO, ms.
    pub watchdog_ms: Option<u16>,
    /// Laser state.
    pub laser: OnOff,
    /// Interlock state.
    pub interlock: OpenClosed,
    /// Diode temperature, °C.
    pub temperature_c: f64,
    /// Active faults by name.
    pub faults: Vec<String>,
    /// Drive level, permille.
    pub power_permille: u16,
    /// Why the laser last changed state.
    pub last_reason: String,
    /// Bad frames received since reset.
    pub rx_bad: u16,
    /// Triggers fired since reset.
    pub trigger_count: u32,
    /// Milliseconds since reset.
    pub uptime_ms: u32,
}

impl LaserStatus {
    /// The status of `laser` from its STATUS report.
    pub fn new(laser: &LaserController, s: &StatusReport) -> LaserStatus {
        let hello = laser.hello();
        LaserStatus {
            format_version: OUTPUT_FORMAT_VERSION,
            port: laser.port_name(),
            serial: hello.as_ref().map(|h| h.serial.clone()),
            firmware: hello.as_ref().map(|h| h.firmware_string()),
            watchdog_ms: hello.as_ref().map(|h| h.watchdog_ms),
            laser: if s.laser_on { OnOff::On } else { OnOff::Off },
            interlock: if s.interlock_open {
                OpenClosed::Open
            } else {
                OpenClosed::Closed
            },
            temperature_c: s.temperature_c(),
            faults: fault_names(s.faults)
                .into_iter()
                .map(String::from)
                .collect(),
            power_permille: s.power_permille,
            last_reason: s.last_reason.name().to_string(),
            rx_bad: s.rx_bad,
            trigger_count: s.trigger_count,
            uptime_ms: s.uptime_ms,
        }
    }
}

/// A `laser` command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LaserCommand {
    /// Read the status.
    Status,
    /// Switch on, hold on with heartbeats (for this long, or until stopped), then off.
    On {
        /// How long to hold; `None`: until the stop flag is set.
        hold: Option<Duration>,
    },
    /// Switch off.
    Off,
    /// Fire one pulse, µs.
    Pulse {
        /// Pulse duration, µs.
        duration_us: u32,
    },
    /// Fire a strobe and, after a delay, the camera trigger line.
    Trigger {
        /// Delay from strobe start to the camera line, µs.
        delay_us: u32,
        /// Strobe duration, µs (0: camera line only).
        strobe_us: u32,
    },
    /// Set the drive level, permille.
    Power {
        /// Drive level, permille.
        permille: u16,
    },
}

/// What a `laser` command did (one JSON object per line; a held `on` reports twice).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum LaserReply {
    /// `status`.
    Status(LaserStatus),
    /// The link's quality at the end of a held `on` (or when the laser went off by itself).
    Link {
        /// Output format version.
        format_version: u32,
        /// The port.
        port: String,
        /// Answer rate, heartbeats, the watchdog margin and the trips with their causes.
        link: crate::driver::laser::LinkQuality,
    },
    /// A trigger fired.
    Trigger {
        /// Output format version.
        format_version: u32,
        /// The port.
        port: String,
        /// The controller's trigger count after this one.
        trigger_count: u32,
        /// Delay to the camera line, µs.
        delay_us: u32,
        /// Strobe length, µs.
        strobe_us: u32,
    },
    /// A pulse fired.
    Pulse {
        /// Output format version.
        format_version: u32,
        /// The port.
        port: String,
        /// Pulse length, µs.
        pulse_us: u32,
    },
    /// The drive level set.
    Power {
        /// Output format version.
        format_version: u32,
        /// The port.
        port: String,
        /// The drive level the controller applied, permille.
        power_permille: u16,
    },
    /// The laser switched on or off.
    Laser {
        /// Output format version.
        format_version: u32,
        /// The port.
        port: String,
        /// The new state.
        laser: OnOff,
        /// Seconds since `on` (held `on` only).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        t_s: Option<f64>,
    },
}

/// Runs a `laser` command; each reply goes to `reply` as it happens (a held `on` reports when
/// the laser goes on and when it goes off). `stop` ends a hold early.
pub fn run_command(
    laser: &LaserController,
    cmd: LaserCommand,
    stop: &AtomicBool,
    reply: &mut dyn FnMut(LaserReply),
) -> Result<(), LaserSessionError> {
    let port = laser.port_name();
    let v = OUTPUT_FORMAT_VERSION;
    match cmd {
        LaserCommand::Status => {
            let s = laser.status()?;
            reply(LaserReply::Status(LaserStatus::new(laser, &s)));
        }
        LaserCommand::On { hold } => {
            laser.on()?;
            let started = Instant::now();
            reply(LaserReply::Laser {
                format_version: v,
                port: port.clone(),
                laser: OnOff::On,
                t_s: Some(0.0),
            });
            let until = hold.map(|d| started + d);
            while !stop.load(Ordering::Relaxed) && until.is_none_or(|u| Instant::now() < u) {
                std::thread::sleep(Duration::from_millis(50));
                if laser.take_resets() > 0 {
                    tracing::warn!(
                        "{port}: the controller reset (reconnected); switching the laser on again"
                    );
                    laser.on()?;
                }
                if let Some(t) = laser.take_trips().into_iter().next() {
                    let faults = laser
                        .last_event()
                        .map(|e| fault_names(e.faults).join(", "))
                        .unwrap_or_default();
                    reply(LaserReply::Link {
                        format_version: v,
                        port: port.clone(),
                        link: laser.link_quality(),
                    });
                    return Err(LaserSessionError::SwitchedOff {
                        port,
                        reason: t.reason,
                        faults,
                        cause: t.cause,
                    });
                }
            }
            laser.off()?;
            reply(LaserReply::Laser {
                format_version: v,
                port: port.clone(),
                laser: OnOff::Off,
                t_s: Some(started.elapsed().as_secs_f64()),
            });
            reply(LaserReply::Link {
                format_version: v,
                port,
                link: laser.link_quality(),
            });
        }
        LaserCommand::Off => {
            laser.off()?;
            reply(LaserReply::Laser {
                format_version: v,
                port,
                laser: OnOff::Off,
                t_s: None,
            });
        }
        LaserCommand::Pulse { duration_us } => {
            laser.pulse(duration_us)?;
            reply(LaserReply::Pulse {
                format_version: v,
                port,
                pulse_us: duration_us,
            });
        }
        LaserCommand::Trigger {
            delay_us,
            strobe_us,
        } => {
            let n = laser.trigger(delay_us, strobe_us)?;
            reply(LaserReply::Trigger {
                format_version: v,
                port,
                trigger_count: n,
                delay_us,
                strobe_us,
            });
        }
        LaserCommand::Power { permille } => {
            let p = laser.set_power(permille)?;
            reply(LaserReply::Power {
                format_version: v,
                port,
                power_permille: p,
            });
        }
    }
    Ok(())
}

/// The one-line text of a reply, as `laser` prints it without `--json`.
pub fn reply_text(r: &LaserReply) -> String {
    match r {
        LaserReply::Status(s) => format!(
            "{}: serial {} firmware {}, laser {}, interlock {}, {:.2} °C, power {} ‰, \
             faults [{}], last change: {}, {} triggers, {} bad frames received, up {} ms",
            s.port,
            s.serial.as_deref().unwrap_or("?"),
            s.firmware.as_deref().unwrap_or("?"),
            on_off(s.laser),
            match s.interlock {
                OpenClosed::Open => "open",
                OpenClosed::Closed => "closed",
            },
            s.temperature_c,
            s.power_permille,
            s.faults.join(", "),
            s.last_reason,
            s.trigger_count,
            s.rx_bad,
            s.uptime_ms
        ),
        LaserReply::Trigger {
            port,
            trigger_count,
            delay_us,
            strobe_us,
            ..
        } => format!(
            "{port}: trigger {trigger_count} fired (strobe {strobe_us} us, camera line after {delay_us} us)"
        ),
        LaserReply::Pulse { port, pulse_us, .. } => {
            format!("{port}: pulse of {pulse_us} us fired")
        }
        LaserReply::Power {
            port,
            power_permille,
            ..
        } => format!("{port}: power {power_permille} permille"),
        LaserReply::Laser { port, laser, .. } => format!("{port}: laser {}", on_off(*laser)),
        LaserReply::Link { port, link, .. } => format!(
            "{port}: link: {} requests, {} attempts, {:.1} % answered, {} bad frames; \
             {} heartbeats every {:.0} ms ({} unanswered), watchdog {} ms, longest gap between \
             answers {:.0} ms; {} trips{}",
            link.requests,
            link.attempts,
            100.0 * link.answer_rate,
            link.bad_frames,
            link.heartbeats,
            link.heartbeat_period_ms,
            link.heartbeat_failures,
            link.watchdog_ms,
            link.longest_ack_gap_ms,
            link.trips.len(),
            link.trips
                .iter()
                .map(|t| format!("; {}", t.cause))
                .collect::<String>()
        ),
    }
}

fn on_off(s: OnOff) -> &'static str {
    match s {
        OnOff::On => "on",
        OnOff::Off => "off",
    }
}

/// The default port of the controller (the udev symlink).
pub const DEFAULT_LASER_PORT: &str = crate::driver::laser::DEFAULT_PORT;

/// Options of an emulated controller served on a pseudo-terminal (`laser-emulator`).
#[derive(Debug, Clone, PartialEq)]
pub struct EmulatorOptions {
    /// Create this symlink to the pty (see [`check_link`] for what it may replace).
    pub link: Option<PathBuf>,
    /// Replace whatever is at `link`.
    pub force: bool,
    /// Probability that each byte, in either direction, is corrupted.
    pub corrupt: f64,
    /// Probability that a reply is dropped.
    pub drop: f64,
    /// Delay added before every reply, ms.
    pub delay_ms: u64,
    /// Seed of the fault injection.
    pub seed: u64,
    /// Watchdog time, ms.
    pub watchdog_ms: u16,
    /// Boot time from reset to the HELLO banner, ms.
    pub boot_ms: u64,
    /// Reset when a host opens the port (the Arduino auto-reset).
    pub reset_on_open: bool,
    /// Start with the interlock open.
    pub interlock_open: bool,
    /// Diode temperature, °C.
    pub temperature_c: f64,
    /// Serial number reported by HELLO.
    pub serial: String,
    /// Stop at this instant (`None`: on `stop` or a `quit` command only).
    pub until: Option<Instant>,
}

/// What an emulator session reports: its pty, each state change (the emulator's JSON line),
/// and the commands it could not take.
#[derive(Debug, Clone, PartialEq)]
pub enum EmulatorNote {
    /// Serving on this pty.
    Started {
        /// The pty slave.
        pty: PathBuf,
    },
    /// A state change, as the emulator's JSON line; `pty` is set for the pty event.
    Event {
        /// The JSON line.
        json: String,
        /// The pty path of a pty event.
        pty: Option<PathBuf>,
    },
    /// A command on the command channel that was not understood.
    BadCommand(String),
    /// The session ended; whether the laser was on until then.
    Stopped {
        /// The laser was on when the emulator stopped (it is off now).
        laser_was_on: bool,
    },
}

/// Checks that the emulator may create or replace `link`: nothing is there, or a symlink to a
/// pty (`/dev/pts/N`, left by an earlier emulator). A file, a directory or a symlink elsewhere
/// (a real controller's udev link, for one) is refused.
pub fn check_link(link: &Path) -> Result<(), LaserSessionError> {
    let meta = match std::fs::symlink_metadata(link) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => {
            return Err(LaserSessionError::LinkExists {
                link: link.to_path_buf(),
                what: format!("a path that cannot be examined ({e})"),
            })
        }
    };
    let what = if meta.file_type().is_symlink() {
        match std::fs::read_link(link) {
            Ok(t) if t.starts_with("/dev/pts/") => return Ok(()),
            Ok(t) => format!("a symlink to {} (not an emulator's pty)", t.display()),
            Err(e) => format!("a symlink that cannot be read ({e})"),
        }
    } else if meta.is_dir() {
        "a directory".to_string()
    } else {
        "a file".to_string()
    };
    Err(LaserSessionError::LinkExists {
        link: link.to_path_buf(),
        what,
    })
}

/// Serves an emulated controller until `stop`, `opts.until` or a `quit` command; commands
/// (`interlock open|closed`, `temperature C`, `reenumerate`, `quit`) come over `commands`, as a
/// physical board's inputs would.
pub fn emulate(
    opts: &EmulatorOptions,
    commands: &crossbeam_channel::Receiver<String>,
    stop: &AtomicBool,
    on_note: &mut dyn FnMut(EmulatorNote),
) -> Result<(), LaserSessionError> {
    if let (Some(link), false) = (&opts.link, opts.force) {
        check_link(link)?;
    }
    let cfg = EmulatorConfig {
        serial: opts.serial.clone(),
        watchdog_ms: opts.watchdog_ms,
        boot_ms: opts.boot_ms,
        reset_on_open: opts.reset_on_open,
        interlock_open: opts.interlock_open,
        temperature_c: opts.temperature_c,
        corrupt_rate: opts.corrupt.clamp(0.0, 1.0),
        drop_rate: opts.drop.clamp(0.0, 1.0),
        delay_ms: opts.delay_ms,
        seed: opts.seed,
        link: opts.link.clone(),
        ..EmulatorConfig::default()
    };
    let emu = Emulator::start(cfg)?;
    on_note(EmulatorNote::Started {
        pty: emu.pty_path(),
    });
    let note = |e: &EmulatorEvent| EmulatorNote::Event {
        json: e.to_json(),
        pty: match e {
            EmulatorEvent::Pty { path, .. } => Some(path.clone()),
            _ => None,
        },
    };
    loop {
        if stop.load(Ordering::SeqCst) || opts.until.is_some_and(|u| Instant::now() >= u) {
            break;
        }
        while let Ok(e) = emu.events().try_recv() {
            on_note(note(&e));
        }
        let Some(line) = next_command(commands) else {
            continue;
        };
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            ["interlock", "open"] => emu.set_interlock_open(true),
            ["interlock", "closed"] => emu.set_interlock_open(false),
            ["temperature", t] => match t.parse::<f64>() {
                Ok(t) => emu.set_temperature_c(t),
                Err(_) => on_note(EmulatorNote::BadCommand(format!(
                    "temperature: expected °C, got {t:?}"
                ))),
            },
            ["reenumerate"] => emu.reenumerate(),
            ["quit"] => break,
            [] => {}
            _ => on_note(EmulatorNote::BadCommand(format!(
                "unknown emulator command {line:?}"
            ))),
        }
    }
    let laser_was_on = emu.laser_on();
    let events = emu.events().clone();
    emu.stop();
    while let Ok(e) = events.try_recv() {
        on_note(note(&e));
    }
    on_note(EmulatorNote::Stopped { laser_was_on });
    Ok(())
}

/// TRIGGER failures in a row after which a strobed run stops with the controller's reason.
pub const MAX_TRIGGER_FAILURES_IN_A_ROW: u32 = 5;

/// Watches a strobed run's acquisition events for the controller refusing (or failing) TRIGGER
/// again and again (interlock open, over-temperature, a bad argument): no frame can come, so
/// the run should stop with that reason instead of retrying for ever.
#[derive(Debug, Clone, Default)]
pub struct TriggerFailures {
    in_a_row: u32,
    reason: Option<String>,
}

impl TriggerFailures {
    /// Notes an acquisition event; true once [`MAX_TRIGGER_FAILURES_IN_A_ROW`] TRIGGER failures
    /// came in a row (the run should stop; [`TriggerFailures::reason`] says why).
    pub fn note(&mut self, ev: &crate::acquire::AcqEvent) -> bool {
        if let crate::acquire::AcqEvent::CameraError(m) = ev {
            if m.contains("laser TRIGGER") {
                self.in_a_row += 1;
                if self.in_a_row >= MAX_TRIGGER_FAILURES_IN_A_ROW && self.reason.is_none() {
                    self.reason = Some(m.clone());
                    return true;
                }
            }
        }
        false
    }

    /// Notes a frame: the controller triggered, the count starts again.
    pub fn frame(&mut self) {
        self.in_a_row = 0;
    }

    /// Why the run should stop: the last TRIGGER failure, once the limit was reached.
    pub fn reason(&self) -> Option<&str> {
        self.reason.as_deref()
    }
}

/// The next command line of an emulator, waiting at most 5 ms (None: none yet, or no more
/// commands: the emulator keeps serving without them).
pub(crate) fn next_command(commands: &crossbeam_channel::Receiver<String>) -> Option<String> {
    match commands.recv_timeout(Duration::from_millis(5)) {
        Ok(line) => Some(line),
        Err(crossbeam_channel::RecvTimeoutError::Timeout) => None,
        Err(crossbeam_channel::RecvTimeoutError::Disconnected) => {
            std::thread::sleep(Duration::from_millis(5));
            None
        }
    }
}

#[cfg(test)]
mod trigger_failure_tests {
    use super::*;
    use crate::acquire::AcqEvent;

    #[test]
    fn five_trigger_failures_in_a_row_stop_and_a_frame_resets_the_count() {
        let refused = || {
            AcqEvent::CameraError(
                "frame 0: laser TRIGGER: laser controller on /dev/x refused TRIGGER: interlock \
                 open"
                    .into(),
            )
        };
        let mut t = TriggerFailures::default();
        for _ in 0..MAX_TRIGGER_FAILURES_IN_A_ROW - 1 {
            assert!(!t.note(&refused()));
        }
        t.frame();
        for _ in 0..MAX_TRIGGER_FAILURES_IN_A_ROW - 1 {
            assert!(!t.note(&refused()));
        }
        // Other camera errors do not count.
        assert!(!t.note(&AcqEvent::CameraError("frame 3: timeout".into())));
        assert!(t.reason().is_none());
        assert!(t.note(&refused()));
        assert!(t.reason().is_some_and(|r| r.contains("interlock open")));
        // Said once.
        assert!(!t.note(&refused()));
    }
}
