//! The host side of hw/PROTOCOL.md over `serialport`: request/response with timeouts and bounded
//! retries (§4), banner wait after the Arduino-style reset on open (§6.1), a heartbeat thread that
//! follows the controller's watchdog (§8), reconnection after USB re-enumeration, the laser switched
//! off on drop, and [`switch_all_off`] / [`emergency_off`] for the program's signal and panic hooks
//! (which the binary installs; the driver never exits the process).

use super::protocol::{
    caps, kind, AxisConfig, AxisEvent, AxisReport, Event, Frame, FrameDecoder, HelloInfo, Request,
    StatusCode, StatusReport, PROTOCOL_VERSION, PROTOCOL_VERSION_MIN, RESPONSE_FLAG,
    SEQ_UNSOLICITED, TYPE_AXIS_EVENT, TYPE_EVENT,
};
use serialport::{SerialPort, SerialPortType};
use std::io::{ErrorKind, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, Weak};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use thiserror::Error;

/// The udev symlink of the controller (udev/99-threadgauge.rules).
pub const DEFAULT_PORT: &str = "/dev/threadgauge/laser";

/// How the driver talks to the controller.
#[derive(Debug, Clone)]
pub struct LaserConfig {
    /// Baud rate (§1).
    pub baud: u32,
    /// Time to wait for each response (§4).
    pub reply_timeout: Duration,
    /// Retransmissions after a timeout or bad frame before giving up (§4).
    pub retries: u32,
    /// Time to wait for the HELLO banner after opening the port (§6.1); zero skips the wait.
    pub banner_timeout: Duration,
    /// Longest heartbeat period; the period in force is at most the HELLO's watchdog_ms / 5 (§8).
    pub heartbeat_period: Duration,
    /// How long to look for the board again after it vanished (USB re-enumeration).
    pub reconnect_timeout: Duration,
}

impl Default for LaserConfig {
    fn default() -> Self {
        LaserConfig {
            baud: 115_200,
            reply_timeout: Duration::from_millis(150),
            retries: 5,
            banner_timeout: Duration::from_millis(2500),
            heartbeat_period: Duration::from_millis(100),
            reconnect_timeout: Duration::from_secs(5),
        }
    }
}

/// Where to find the controller.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PortTarget {
    /// A device path or symlink (e.g. /dev/threadgauge/laser, /dev/ttyACM0, a pty).
    Path(PathBuf),
    /// A USB serial adapter by vendor/product id and optionally serial number.
    Usb {
        /// USB vendor id.
        vid: u16,
        /// USB product id.
        pid: u16,
        /// USB serial number (as reported by the USB descriptor).
        serial: Option<String>,
    },
}

impl std::fmt::Display for PortTarget {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PortTarget::Path(p) => write!(f, "{}", p.display()),
            PortTarget::Usb { vid, pid, serial } => {
                write!(f, "usb {vid:04x}:{pid:04x}")?;
                if let Some(s) = serial {
                    write!(f, " serial {s}")?;
                }
                Ok(())
            }
        }
    }
}

/// Errors of the laser controller driver; each names the port and the command.
#[derive(Debug, Error)]
pub enum LaserError {
    /// The serial port could not be opened.
    #[error("laser controller: cannot open {port}: {source}")]
    Open {
        /// The port.
        port: String,
        /// The serialport error.
        source: serialport::Error,
    },
    /// Reading or writing the port failed.
    #[error("laser controller on {port}: I/O error during {command}: {source}")]
    Io {
        /// The port.
        port: String,
        /// The command under way.
        command: &'static str,
        /// The OS error.
        source: std::io::Error,
    },
    /// No valid response after all retries.
    #[error(
        "laser controller on {port}: no valid reply to {command} after {attempts} attempts \
         ({timeout_ms} ms each; {bad_frames} bad frames seen)"
    )]
    NoReply {
        /// The port.
        port: String,
        /// The command.
        command: &'static str,
        /// Attempts made.
        attempts: u32,
        /// Reply timeout of each attempt.
        timeout_ms: u64,
        /// Bad frames received meanwhile.
        bad_frames: u64,
    },
    /// The controller answered with a non-OK STATUS.
    #[error("laser controller on {port} refused {command}: {status}")]
    Refused {
        /// The port.
        port: String,
        /// The command.
        command: &'static str,
        /// The STATUS code.
        status: StatusCode,
    },
    /// A response did not have the fields the protocol requires.
    #[error("laser controller on {port}: malformed reply to {command}: {detail}")]
    Malformed {
        /// The port.
        port: String,
        /// The command.
        command: &'static str,
        /// What was wrong.
        detail: String,
    },
    /// The firmware speaks another protocol version.
    #[error(
        "laser controller on {port} speaks protocol version {got}, expected \
         {PROTOCOL_VERSION_MIN} to {PROTOCOL_VERSION}"
    )]
    Version {
        /// The port.
        port: String,
        /// The firmware's protocol version.
        got: u8,
    },
    /// No port matched the target.
    #[error("no laser controller found at {wanted}; serial ports present: {found}")]
    NotFound {
        /// What was looked for.
        wanted: String,
        /// The serial ports the system lists.
        found: String,
    },
    /// The board vanished and did not come back in time.
    #[error("laser controller {wanted} was lost and did not come back within {waited_ms} ms")]
    Lost {
        /// What was looked for.
        wanted: String,
        /// Time spent looking.
        waited_ms: u64,
    },
    /// The laser was latched off by [`switch_all_off`] or [`emergency_off`] (the program is
    /// shutting down or panicked): it is not switched on again.
    #[error("laser controller on {port}: {command} refused: the laser is latched off ({why})")]
    Latched {
        /// The port.
        port: String,
        /// The command refused.
        command: &'static str,
        /// Why it was latched.
        why: String,
    },
    /// The heartbeat thread could not be spawned.
    #[error("laser controller: cannot spawn the heartbeat thread: {0}")]
    Thread(std::io::Error),
}

impl LaserError {
    /// The STATUS code if the controller refused the command.
    pub fn refused_status(&self) -> Option<StatusCode> {
        match self {
            LaserError::Refused { status, .. } => Some(*status),
            _ => None,
        }
    }
}

/// Counters of the serial link.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkStats {
    /// Requests sent (first attempts).
    pub requests: u64,
    /// Retransmissions.
    pub retries: u64,
    /// Bad frames received (COBS, length or CRC errors).
    pub bad_frames: u64,
    /// Good frames that answered nothing awaited (late replies to earlier attempts).
    pub stale_frames: u64,
    /// Controller resets seen (banner while connected, or reconnection).
    pub resets: u64,
    /// Reconnections after the port vanished.
    pub reconnects: u64,
    /// EVENT frames received.
    pub events: u64,
    /// Requests answered (by any of their attempts).
    pub answered: u64,
    /// HEARTBEAT requests sent by the heartbeat thread.
    pub heartbeats: u64,
    /// Heartbeats that got no valid reply after all their attempts.
    pub heartbeat_failures: u64,
    /// Longest time between two answered requests while the laser was held on, microseconds
    /// (the watchdog's margin: it trips when no good request arrives for watchdog_ms).
    pub longest_ack_gap_us: u64,
}

/// The quality of the serial link and the watchdog budget, as the host saw it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LinkQuality {
    /// The controller's watchdog time from HELLO, ms.
    pub watchdog_ms: u64,
    /// Heartbeat period in force, ms (at most watchdog_ms / 5).
    pub heartbeat_period_ms: f64,
    /// Timeout of one attempt in force, ms.
    pub attempt_timeout_ms: f64,
    /// Requests sent.
    pub requests: u64,
    /// Attempts sent (requests and retransmissions).
    pub attempts: u64,
    /// Fraction of attempts answered (1.0 on a clean link).
    pub answer_rate: f64,
    /// Bad frames received.
    pub bad_frames: u64,
    /// Heartbeats sent and how many went unanswered after all their attempts.
    pub heartbeats: u64,
    /// Heartbeats unanswered after all their attempts.
    pub heartbeat_failures: u64,
    /// Longest time between two answered requests while the laser was held on, ms.
    pub longest_ack_gap_ms: f64,
    /// Times the laser went off by itself while held on, each with its cause.
    pub trips: Vec<Trip>,
}

/// The laser went off while the host held it on.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Trip {
    /// The controller's reason (`watchdog`, `interlock`, `fault`, `boot` for a reset, ...).
    pub reason: String,
    /// Time from the first attempt of the last answered request to the moment the host learnt
    /// of the trip, ms.
    pub since_last_answer_ms: f64,
    /// The watchdog budget, ms.
    pub budget_ms: u64,
    /// For a watchdog trip: no answered request within the budget, so the controller rightly
    /// tripped (false would be a spurious trip).
    pub budget_exceeded: bool,
    /// Attempts sent within the budget before the host learnt of it.
    pub attempts_in_budget: u64,
    /// Bad frames received within the budget.
    pub bad_frames_in_budget: u64,
    /// One line naming the cause.
    pub cause: String,
}

struct Link {
    port: Box<dyn SerialPort>,
    name: String,
    decoder: FrameDecoder,
}

struct Inner {
    link: Option<Link>,
    seq: u8,
    hello: Option<HelloInfo>,
    stats: LinkStats,
    unseen_resets: u32,
    last_event: Option<Event>,
    last_axis_event: Option<AxisEvent>,
    port_name: String,
    /// The laser state the host last learnt (LASER replies, heartbeats, events).
    believed_on: bool,
    /// When the last attempt of any request was written.
    last_sent: Option<Instant>,
    /// When the first attempt of the last answered request was written.
    last_answered_sent: Option<Instant>,
    /// The same for the answered request before it.
    prev_answered_sent: Option<Instant>,
    /// The first attempt of the last request whose reply said the laser was on: it was on
    /// at some moment after this.
    confirmed_on: Option<Instant>,
    /// Recent attempts (send time) and bad frames (receive time), for trip reports.
    recent_attempts: std::collections::VecDeque<Instant>,
    recent_bad: std::collections::VecDeque<Instant>,
    trips: Vec<Trip>,
    unseen_trips: Vec<Trip>,
}

/// How many trips a controller keeps for [`LaserController::link_quality`].
const MAX_TRIPS: usize = 64;

struct Shared {
    target: PortTarget,
    cfg: LaserConfig,
    inner: Mutex<Inner>,
    stop: AtomicBool,
    heartbeat_error: Mutex<Option<String>>,
    /// Set by [`switch_all_off`] / [`emergency_off`]: ON, PULSE and strobes are refused.
    latched: Mutex<Option<String>>,
    /// A second handle of the port, to write LASER OFF past a command that holds the link.
    emergency: Mutex<Option<Box<dyn SerialPort>>>,
    /// The SEQ of the request under way (mirrors `Inner::seq`).
    seq_now: std::sync::atomic::AtomicU8,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A poisoned lock means a panic elsewhere while holding it; the link state stays consistent
    // enough to switch the laser off, which is what matters then.
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// The laser/trigger controller board (or its emulator), with a heartbeat thread while open.
///
/// Dropping it stops the heartbeat and switches the laser off.
pub struct LaserController {
    shared: Arc<Shared>,
    heartbeat: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for LaserController {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LaserController")
            .field("target", &self.shared.target)
            .finish()
    }
}

impl LaserController {
    /// Opens the controller at a device path (or symlink) with the default settings.
    pub fn open(port: impl AsRef<Path>) -> Result<LaserController, LaserError> {
        Self::open_with(
            PortTarget::Path(port.as_ref().to_path_buf()),
            LaserConfig::default(),
        )
    }

    /// Opens the controller at `target`: waits for the banner, checks HELLO, starts the heartbeat.
    pub fn open_with(target: PortTarget, cfg: LaserConfig) -> Result<LaserController, LaserError> {
        let shared = Arc::new(Shared {
            target,
            cfg,
            inner: Mutex::new(Inner {
                link: None,
                seq: 0,
                hello: None,
                stats: LinkStats::default(),
                unseen_resets: 0,
                last_event: None,
                last_axis_event: None,
                port_name: String::new(),
                believed_on: false,
                last_sent: None,
                last_answered_sent: None,
                prev_answered_sent: None,
                confirmed_on: None,
                recent_attempts: Default::default(),
                recent_bad: Default::default(),
                trips: Vec::new(),
                unseen_trips: Vec::new(),
            }),
            stop: AtomicBool::new(false),
            heartbeat_error: Mutex::new(None),
            latched: Mutex::new(None),
            emergency: Mutex::new(None),
            seq_now: std::sync::atomic::AtomicU8::new(0),
        });
        {
            let mut inner = lock(&shared.inner);
            shared.connect(&mut inner, Duration::ZERO)?;
            inner.unseen_resets = 0;
        }
        register(&shared);
        let sh = shared.clone();
        let heartbeat = std::thread::Builder::new()
            .name("laser-heartbeat".into())
            .spawn(move || heartbeat_loop(sh))
            .map_err(LaserError::Thread)?;
        Ok(LaserController {
            shared,
            heartbeat: Some(heartbeat),
        })
    }

    /// HELLO information of the board (firmware, serial, capabilities, watchdog).
    pub fn hello(&self) -> Option<HelloInfo> {
        lock(&self.shared.inner).hello.clone()
    }

    /// The device path in use.
    pub fn port_name(&self) -> String {
        lock(&self.shared.inner).port_name.clone()
    }

    /// Switches the laser on (refused while the interlock is open or a fault is set, and once
    /// the laser is latched off).
    pub fn on(&self) -> Result<(), LaserError> {
        self.shared.refuse_if_latched("LASER ON")?;
        self.shared.command(Request::Laser(true)).map(|_| ())
    }

    /// Switches the laser off.
    pub fn off(&self) -> Result<(), LaserError> {
        self.shared.command(Request::Laser(false)).map(|_| ())
    }

    /// Sets the drive level in permille (0..=1000); returns the level in force.
    pub fn set_power(&self, power_permille: u16) -> Result<u16, LaserError> {
        let req = Request::Power(power_permille);
        let d = self.shared.command(req)?;
        self.shared.need(&d, 3, req.name())?;
        Ok(u16::from_le_bytes([d[1], d[2]]))
    }

    /// Fires one laser pulse of `duration_us`.
    pub fn pulse(&self, duration_us: u32) -> Result<(), LaserError> {
        self.shared.refuse_if_latched("PULSE")?;
        self.shared
            .command(Request::Pulse { duration_us })
            .map(|_| ())
    }

    /// Fires a laser strobe of `strobe_us` and the camera trigger line `delay_us` after its start;
    /// returns the controller's trigger count.
    pub fn trigger(&self, delay_us: u32, strobe_us: u32) -> Result<u32, LaserError> {
        if strobe_us > 0 {
            self.shared.refuse_if_latched("TRIGGER")?;
        }
        let req = Request::Trigger {
            delay_us,
            strobe_us,
        };
        let d = self.shared.command(req)?;
        self.shared.need(&d, 5, req.name())?;
        Ok(u32::from_le_bytes([d[1], d[2], d[3], d[4]]))
    }

    /// Reads laser state, interlock, temperature and fault flags.
    pub fn status(&self) -> Result<StatusReport, LaserError> {
        let d = self.shared.command(Request::Status)?;
        StatusReport::from_data(&d).map_err(|e| LaserError::Malformed {
            port: self.port_name(),
            command: "STATUS",
            detail: e.to_string(),
        })
    }

    /// Sends one HEARTBEAT; returns whether the laser is on.
    pub fn heartbeat(&self) -> Result<bool, LaserError> {
        let d = self.shared.command(Request::Heartbeat)?;
        self.shared.need(&d, 2, "HEARTBEAT")?;
        Ok(d[1] != 0)
    }

    /// Whether the board has a stepper axis (protocol 2 and the AXIS capability, §11).
    pub fn axis_fitted(&self) -> bool {
        lock(&self.shared.inner)
            .hello
            .as_ref()
            .is_some_and(|h| h.protocol >= 2 && h.caps & caps::AXIS != 0)
    }

    /// Reads the axis's position, target, encoder, state, switches and latched fault (§11.3).
    pub fn axis_status(&self) -> Result<AxisReport, LaserError> {
        let d = self.shared.command(Request::AxisStatus)?;
        AxisReport::from_data(&d).map_err(|e| LaserError::Malformed {
            port: self.port_name(),
            command: "AXIS STATUS",
            detail: e.to_string(),
        })
    }

    /// Starts the homing cycle (§11.5); poll [`LaserController::axis_status`] for its end.
    pub fn axis_home(&self) -> Result<(), LaserError> {
        self.shared.command(Request::AxisHome).map(|_| ())
    }

    /// Starts a move to `target_steps` from home (§11.5); refused before homing, outside the
    /// soft limits and while the interlock is open.
    pub fn axis_move(&self, target_steps: i32) -> Result<(), LaserError> {
        self.shared
            .command(Request::AxisMove { target_steps })
            .map(|_| ())
    }

    /// Decelerates the axis to a stop (position kept).
    pub fn axis_stop(&self) -> Result<(), LaserError> {
        self.shared.command(Request::AxisStop).map(|_| ())
    }

    /// Sets the axis configuration; returns the configuration in force.
    pub fn set_axis_config(&self, c: AxisConfig) -> Result<AxisConfig, LaserError> {
        let d = self.shared.command(Request::AxisConfig(c))?;
        AxisConfig::from_response(&d).map_err(|e| LaserError::Malformed {
            port: self.port_name(),
            command: "AXIS CONFIG",
            detail: e.to_string(),
        })
    }

    /// The axis configuration in force.
    pub fn axis_config(&self) -> Result<AxisConfig, LaserError> {
        let d = self.shared.command(Request::AxisConfigGet)?;
        AxisConfig::from_response(&d).map_err(|e| LaserError::Malformed {
            port: self.port_name(),
            command: "AXIS CONFIG GET",
            detail: e.to_string(),
        })
    }

    /// The last AXIS EVENT received (the axis stopped on a limit, the interlock, the watchdog,
    /// a position mismatch or a failed homing).
    pub fn last_axis_event(&self) -> Option<AxisEvent> {
        lock(&self.shared.inner).last_axis_event
    }

    /// Link counters.
    pub fn stats(&self) -> LinkStats {
        lock(&self.shared.inner).stats
    }

    /// Controller resets (re-enumeration or banner) seen since the last call: the laser is off after one.
    pub fn take_resets(&self) -> u32 {
        std::mem::take(&mut lock(&self.shared.inner).unseen_resets)
    }

    /// The last EVENT frame received (watchdog, interlock or fault switched the laser off).
    pub fn last_event(&self) -> Option<Event> {
        lock(&self.shared.inner).last_event
    }

    /// The last error of the heartbeat thread, if its last heartbeat failed.
    pub fn heartbeat_error(&self) -> Option<String> {
        lock(&self.shared.heartbeat_error).clone()
    }

    /// Why the laser is latched off, if [`switch_all_off`] or [`emergency_off`] latched it.
    pub fn latched(&self) -> Option<String> {
        lock(&self.shared.latched).clone()
    }

    /// Whether the host believes the laser is on (its last LASER reply, heartbeat or event).
    pub fn believed_on(&self) -> bool {
        lock(&self.shared.inner).believed_on
    }

    /// A moment the laser is known to have been on until (the first attempt of the last
    /// LASER ON or HEARTBEAT whose reply said on): a frame exposed before it was lit, if the
    /// laser was held on since it was switched on.
    pub fn confirmed_on_at(&self) -> Option<Instant> {
        lock(&self.shared.inner).confirmed_on
    }

    /// Times the laser went off by itself since the last call, each with its cause.
    pub fn take_trips(&self) -> Vec<Trip> {
        std::mem::take(&mut lock(&self.shared.inner).unseen_trips)
    }

    /// The link's quality so far: answer rate, bad frames, heartbeats, the watchdog margin and
    /// the trips with their causes.
    pub fn link_quality(&self) -> LinkQuality {
        let inner = lock(&self.shared.inner);
        let st = inner.stats;
        let attempts = st.requests + st.retries;
        LinkQuality {
            watchdog_ms: watchdog_ms(&inner),
            heartbeat_period_ms: self.shared.heartbeat_period(&inner).as_secs_f64() * 1e3,
            attempt_timeout_ms: self.shared.attempt_timeout(&inner).as_secs_f64() * 1e3,
            requests: st.requests,
            attempts,
            answer_rate: if attempts == 0 {
                1.0
            } else {
                st.answered as f64 / attempts as f64
            },
            bad_frames: st.bad_frames,
            heartbeats: st.heartbeats,
            heartbeat_failures: st.heartbeat_failures,
            longest_ack_gap_ms: st.longest_ack_gap_us as f64 / 1e3,
            trips: inner.trips.clone(),
        }
    }
}

impl Drop for LaserController {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        if let Some(h) = self.heartbeat.take() {
            let _ = h.join();
        }
        // Best effort, and never a reconnect wait: errors here cannot be reported, and the
        // controller's watchdog covers a dead link.
        let mut inner = lock(&self.shared.inner);
        if inner.link.is_some() {
            let _ = self.shared.exchange(&mut inner, Request::Laser(false));
        }
        drop(inner);
        unregister(&self.shared);
    }
}

impl Shared {
    fn wanted(&self) -> String {
        self.target.to_string()
    }

    fn refuse_if_latched(&self, command: &'static str) -> Result<(), LaserError> {
        match lock(&self.latched).clone() {
            Some(why) => Err(LaserError::Latched {
                port: lock(&self.inner).port_name.clone(),
                command,
                why,
            }),
            None => Ok(()),
        }
    }

    /// The heartbeat period in force: the configured one, at most watchdog_ms / 5 (§8).
    fn heartbeat_period(&self, inner: &Inner) -> Duration {
        let w = Duration::from_millis(watchdog_ms(inner)) / 5;
        self.cfg
            .heartbeat_period
            .min(w)
            .max(Duration::from_millis(1))
    }

    /// The timeout of one attempt: the configured reply timeout, at most watchdog_ms / 10, so
    /// that on a noisy link retransmissions (each a good request if it arrives) feed the
    /// watchdog ten times within its budget.
    fn attempt_timeout(&self, inner: &Inner) -> Duration {
        let w = Duration::from_millis(watchdog_ms(inner)) / 10;
        self.cfg.reply_timeout.min(w).max(Duration::from_millis(5))
    }

    /// Attempts per request: as many as keep the configured patience (reply timeout times
    /// retries + 1) at the attempt timeout in force.
    fn attempts(&self, inner: &Inner) -> u32 {
        let patience = self.cfg.reply_timeout.as_secs_f64() * f64::from(self.cfg.retries + 1);
        let per = self.attempt_timeout(inner).as_secs_f64();
        ((patience / per).ceil() as u32).clamp(self.cfg.retries + 1, 1000)
    }

    /// Records that the laser went off while the host held it on.
    /// `last_answer`: the first attempt of the last request answered before the host learnt it.
    fn trip(&self, inner: &mut Inner, reason: &str, last_answer: Option<Instant>) {
        inner.believed_on = false;
        let now = Instant::now();
        let budget_ms = watchdog_ms(inner);
        let budget = Duration::from_millis(budget_ms);
        let since = last_answer.map_or(Duration::MAX, |t| now.saturating_duration_since(t));
        let from = now.checked_sub(budget);
        let within = |v: &std::collections::VecDeque<Instant>| {
            v.iter().filter(|t| from.is_none_or(|f| **t >= f)).count() as u64
        };
        let attempts_in_budget = within(&inner.recent_attempts);
        let bad_frames_in_budget = within(&inner.recent_bad);
        let since_ms = if since == Duration::MAX {
            f64::INFINITY
        } else {
            since.as_secs_f64() * 1e3
        };
        let exceeded = since >= budget;
        let cause = match reason {
            "watchdog" if attempts_in_budget == 0 => {
                format!("watchdog: no request sent for {budget_ms} ms (the host was stalled)")
            }
            "watchdog" if exceeded => format!(
                "watchdog: no answered request for {since_ms:.0} ms (budget {budget_ms} ms); \
                 {attempts_in_budget} attempts sent and {bad_frames_in_budget} bad frames \
                 received in the last {budget_ms} ms"
            ),
            "watchdog" => format!(
                "watchdog: SPURIOUS, a request sent {since_ms:.0} ms before was answered (budget \
                 {budget_ms} ms)"
            ),
            "boot" => "the controller reset (power, brown-out or re-enumeration)".to_string(),
            other => format!("the controller switched the laser off: {other}"),
        };
        tracing::warn!("{}: laser off by itself: {cause}", inner.port_name);
        let t = Trip {
            reason: reason.to_string(),
            since_last_answer_ms: if since_ms.is_finite() { since_ms } else { -1.0 },
            budget_ms,
            budget_exceeded: exceeded,
            attempts_in_budget,
            bad_frames_in_budget,
            cause,
        };
        if inner.trips.len() < MAX_TRIPS {
            inner.trips.push(t.clone());
        }
        if inner.unseen_trips.len() < MAX_TRIPS {
            inner.unseen_trips.push(t);
        }
    }

    /// Learns the laser state from a reply or event; a change to off while held on is a trip.
    fn learn_laser(&self, inner: &mut Inner, on: bool, reason: Option<&str>) {
        if inner.believed_on && !on {
            let r = reason
                .map(str::to_string)
                .or_else(|| inner.last_event.map(|e| e.reason.name().to_string()))
                .unwrap_or_else(|| "unknown".to_string());
            let last = inner.last_answered_sent;
            self.trip(inner, &r, last);
        }
        if !on {
            inner.believed_on = false;
        }
    }

    fn need(&self, d: &[u8], n: usize, command: &'static str) -> Result<(), LaserError> {
        if d.len() < n {
            return Err(LaserError::Malformed {
                port: lock(&self.inner).port_name.clone(),
                command,
                detail: format!("{} data bytes, expected {n}", d.len()),
            });
        }
        Ok(())
    }

    /// Sends `req` and returns the response DATA if STATUS is OK.
    fn command(&self, req: Request) -> Result<Vec<u8>, LaserError> {
        let mut inner = lock(&self.inner);
        let d = self.transact(&mut inner, req)?;
        match req {
            // A LASER reply always carries the state after the command; a HEARTBEAT's too.
            Request::Laser(want) if d.len() >= 2 => {
                let on = d[1] != 0;
                if want {
                    inner.believed_on = on;
                } else {
                    inner.believed_on = false;
                }
                if on {
                    inner.confirmed_on = inner.last_answered_sent;
                }
            }
            Request::Heartbeat if d.len() >= 2 => {
                let on = d[1] != 0;
                if on && inner.believed_on {
                    inner.confirmed_on = inner.last_answered_sent;
                }
                if inner.believed_on && !on {
                    // Off with no EVENT seen (it was lost on the link): STATUS tells why. The
                    // answer before this heartbeat is the one that counts for the budget.
                    let before = inner.prev_answered_sent;
                    let reason = self
                        .transact(&mut inner, Request::Status)
                        .ok()
                        .and_then(|st| StatusReport::from_data(&st).ok())
                        .map_or("unknown", |r| r.last_reason.name());
                    self.trip(&mut inner, reason, before);
                }
                // Only LASER commands hold the laser on: a heartbeat during a strobe says on.
                if !on {
                    inner.believed_on = false;
                }
            }
            _ => {}
        }
        let status = StatusCode::from_code(d.first().copied().unwrap_or(0xFF));
        if status != StatusCode::Ok {
            return Err(LaserError::Refused {
                port: inner.port_name.clone(),
                command: req.name(),
                status,
            });
        }
        Ok(d)
    }

    /// One request/response exchange with retries (§4); reconnects once if the port vanished.
    fn transact(&self, inner: &mut Inner, req: Request) -> Result<Vec<u8>, LaserError> {
        match self.exchange(inner, req) {
            Err(LaserError::Io { .. }) => {
                inner.link = None;
                self.connect(inner, self.cfg.reconnect_timeout)?;
                self.exchange(inner, req)
            }
            other => other,
        }
    }

    fn exchange(&self, inner: &mut Inner, req: Request) -> Result<Vec<u8>, LaserError> {
        self.exchange_with(inner, req, None)
    }

    /// [`Shared::exchange`] with at least `patience` of attempts (HELLO on connect, when no
    /// laser is held on and a noisy link deserves more tries).
    fn exchange_with(
        &self,
        inner: &mut Inner,
        req: Request,
        patience: Option<Duration>,
    ) -> Result<Vec<u8>, LaserError> {
        if inner.link.is_none() {
            self.connect(inner, self.cfg.reconnect_timeout)?;
        }
        inner.seq = next_seq(inner.seq);
        let seq = inner.seq;
        self.seq_now.store(seq, Ordering::Relaxed);
        let bytes = req.to_frame(seq).encode();
        let want_kind = req.kind() | RESPONSE_FLAG;
        let attempt_timeout = self.attempt_timeout(inner);
        let attempts = match patience {
            Some(p) => {
                let n = (p.as_secs_f64() / attempt_timeout.as_secs_f64()).ceil() as u32;
                self.attempts(inner).max(n.min(1000))
            }
            None => self.attempts(inner),
        };
        let bad_before = inner.stats.bad_frames;
        inner.stats.requests += 1;
        let mut first_sent = None;
        for attempt in 0..attempts {
            if attempt > 0 {
                inner.stats.retries += 1;
            }
            let sent = Instant::now();
            first_sent.get_or_insert(sent);
            inner.last_sent = Some(sent);
            note_time(&mut inner.recent_attempts, sent);
            let port_name = inner.port_name.clone();
            let link = inner.link.as_mut().ok_or_else(|| LaserError::Lost {
                wanted: self.wanted(),
                waited_ms: 0,
            })?;
            link.port
                .write_all(&bytes)
                .and_then(|_| link.port.flush())
                .map_err(|source| LaserError::Io {
                    port: port_name.clone(),
                    command: req.name(),
                    source,
                })?;
            let deadline = Instant::now() + attempt_timeout;
            loop {
                let frames = read_frames(inner, deadline).map_err(|source| LaserError::Io {
                    port: port_name.clone(),
                    command: req.name(),
                    source,
                })?;
                let Some(frames) = frames else { break };
                let mut answer = None;
                for f in frames {
                    if f.seq == seq && f.kind == want_kind && answer.is_none() {
                        answer = Some(f.data);
                    } else if f.seq == SEQ_UNSOLICITED {
                        self.handle_unsolicited(inner, &f);
                    } else {
                        inner.stats.stale_frames += 1;
                    }
                }
                if let Some(data) = answer {
                    self.answered(inner, first_sent.unwrap_or(sent));
                    return Ok(data);
                }
            }
        }
        Err(LaserError::NoReply {
            port: inner.port_name.clone(),
            command: req.name(),
            attempts,
            timeout_ms: attempt_timeout.as_millis() as u64,
            bad_frames: inner.stats.bad_frames - bad_before,
        })
    }

    /// Books an answered request whose first attempt was written at `first_sent`.
    fn answered(&self, inner: &mut Inner, first_sent: Instant) {
        inner.stats.answered += 1;
        let now = Instant::now();
        if inner.believed_on {
            if let Some(prev) = inner.last_answered_sent {
                let gap = now.saturating_duration_since(prev).as_micros() as u64;
                inner.stats.longest_ack_gap_us = inner.stats.longest_ack_gap_us.max(gap);
            }
        }
        inner.prev_answered_sent = inner.last_answered_sent.replace(first_sent);
    }

    fn handle_unsolicited(&self, inner: &mut Inner, f: &Frame) {
        if f.kind == TYPE_EVENT {
            inner.stats.events += 1;
            if let Ok(ev) = Event::from_data(&f.data) {
                inner.last_event = Some(ev);
                self.learn_laser(inner, ev.laser_on, Some(ev.reason.name()));
            }
        } else if f.kind == TYPE_AXIS_EVENT {
            inner.stats.events += 1;
            if let Ok(ev) = AxisEvent::from_data(&f.data) {
                tracing::warn!(
                    "{}: the axis stopped: {} at step {}",
                    inner.port_name,
                    ev.fault.name(),
                    ev.position_steps
                );
                inner.last_axis_event = Some(ev);
            }
        } else if f.kind == kind::HELLO | RESPONSE_FLAG {
            // A banner while connected: the board reset (brown-out, watchdog of its own, re-plug).
            inner.stats.resets += 1;
            inner.unseen_resets += 1;
            self.learn_laser(inner, false, Some("boot"));
        }
    }

    /// Finds and opens the port, waits for the banner, sends HELLO. `patience` bounds how long
    /// to keep looking for a port that is not there (zero: fail at once).
    fn connect(&self, inner: &mut Inner, patience: Duration) -> Result<(), LaserError> {
        let had_link_before = inner.hello.is_some();
        let started = Instant::now();
        let (port, name) = loop {
            match self.try_open(inner.hello.as_ref()) {
                Ok(p) => break p,
                Err(e) => {
                    // Stop looking when the controller is being dropped.
                    if started.elapsed() >= patience || self.stop.load(Ordering::SeqCst) {
                        if patience.is_zero() {
                            return Err(e);
                        }
                        return Err(LaserError::Lost {
                            wanted: self.wanted(),
                            waited_ms: started.elapsed().as_millis() as u64,
                        });
                    }
                    std::thread::sleep(Duration::from_millis(50));
                }
            }
        };
        *lock(&self.emergency) = port.try_clone().ok();
        inner.link = Some(Link {
            port,
            name: name.clone(),
            decoder: FrameDecoder::new(),
        });
        inner.port_name = name.clone();
        if had_link_before {
            inner.stats.reconnects += 1;
            inner.stats.resets += 1;
            inner.unseen_resets += 1;
        }
        // §6.1: the board may reset on open; wait for its banner before talking.
        let deadline = Instant::now() + self.cfg.banner_timeout;
        'banner: while Instant::now() < deadline {
            match read_frames(inner, deadline) {
                Ok(Some(frames)) => {
                    if frames
                        .iter()
                        .any(|f| f.seq == SEQ_UNSOLICITED && f.kind == kind::HELLO | RESPONSE_FLAG)
                    {
                        break 'banner;
                    }
                }
                Ok(None) => break 'banner,
                Err(source) => {
                    inner.link = None;
                    return Err(LaserError::Io {
                        port: name,
                        command: "banner wait",
                        source,
                    });
                }
            }
        }
        // §4: always HELLO first.
        let patience = self.cfg.banner_timeout.max(self.cfg.reply_timeout * 20);
        let d = match self.exchange_with(inner, Request::Hello, Some(patience)) {
            Ok(d) => d,
            Err(e) => {
                inner.link = None;
                return Err(e);
            }
        };
        let hello = HelloInfo::from_data(&d).map_err(|e| LaserError::Malformed {
            port: name.clone(),
            command: "HELLO",
            detail: e.to_string(),
        })?;
        if !(PROTOCOL_VERSION_MIN..=PROTOCOL_VERSION).contains(&hello.protocol) {
            inner.link = None;
            return Err(LaserError::Version {
                port: name,
                got: hello.protocol,
            });
        }
        inner.hello = Some(hello);
        Ok(())
    }

    fn try_open(
        &self,
        known: Option<&HelloInfo>,
    ) -> Result<(Box<dyn SerialPort>, String), LaserError> {
        let path = match &self.target {
            PortTarget::Path(p) => {
                if p.exists() {
                    p.display().to_string()
                } else {
                    // Re-enumerated under another name without the udev link? Look for the board by
                    // the serial number HELLO gave us.
                    match known.and_then(|h| find_usb_port(None, None, Some(&h.serial))) {
                        Some(found) => found,
                        None => {
                            return Err(LaserError::NotFound {
                                wanted: self.wanted(),
                                found: list_ports(),
                            })
                        }
                    }
                }
            }
            PortTarget::Usb { vid, pid, serial } => {
                match find_usb_port(Some(*vid), Some(*pid), serial.as_deref()) {
                    Some(p) => p,
                    None => {
                        return Err(LaserError::NotFound {
                            wanted: self.wanted(),
                            found: list_ports(),
                        })
                    }
                }
            }
        };
        let port = serialport::new(&path, self.cfg.baud)
            .timeout(self.cfg.reply_timeout)
            .open()
            .map_err(|source| LaserError::Open {
                port: path.clone(),
                source,
            })?;
        Ok((port, path))
    }
}

/// Reads until at least one good frame arrived or `deadline` passed. `Ok(None)` on timeout.
fn read_frames(inner: &mut Inner, deadline: Instant) -> std::io::Result<Option<Vec<Frame>>> {
    let Some(link) = inner.link.as_mut() else {
        return Err(std::io::Error::new(ErrorKind::NotConnected, "port closed"));
    };
    let mut buf = [0u8; 256];
    loop {
        let now = Instant::now();
        if now >= deadline {
            return Ok(None);
        }
        link.port
            .set_timeout(deadline - now)
            .map_err(std::io::Error::other)?;
        match link.port.read(&mut buf) {
            Ok(0) => {
                return Err(std::io::Error::new(
                    ErrorKind::UnexpectedEof,
                    format!("{} returned end of file", link.name),
                ))
            }
            Ok(n) => {
                let mut good = Vec::new();
                let mut bad = 0;
                for r in link.decoder.feed(&buf[..n]) {
                    match r {
                        Ok(f) => good.push(f),
                        Err(_) => bad += 1,
                    }
                }
                if bad > 0 {
                    inner.stats.bad_frames += bad;
                    let now = Instant::now();
                    for _ in 0..bad.min(64) {
                        note_time(&mut inner.recent_bad, now);
                    }
                }
                if !good.is_empty() {
                    return Ok(Some(good));
                }
            }
            Err(e) if e.kind() == ErrorKind::TimedOut => return Ok(None),
            Err(e) if e.kind() == ErrorKind::Interrupted => continue,
            Err(e) => return Err(e),
        }
    }
}

/// The SEQ after `seq`: 1..=255, wrapping 255 -> 1 (§4).
fn next_seq(seq: u8) -> u8 {
    if seq == 255 {
        1
    } else {
        seq + 1
    }
}

/// The controller's watchdog from HELLO (the protocol's default 500 ms before HELLO).
fn watchdog_ms(inner: &Inner) -> u64 {
    inner
        .hello
        .as_ref()
        .map_or(500, |h| u64::from(h.watchdog_ms))
        .max(1)
}

/// Appends `t` to a window of recent times, keeping the last 2 s (at most 4096 entries).
fn note_time(v: &mut std::collections::VecDeque<Instant>, t: Instant) {
    while v
        .front()
        .is_some_and(|f| t.saturating_duration_since(*f) > Duration::from_secs(2))
        || v.len() >= 4096
    {
        v.pop_front();
    }
    v.push_back(t);
}

/// The port name of a USB serial adapter matching vid/pid/serial, if the system lists one.
pub fn find_usb_port(vid: Option<u16>, pid: Option<u16>, serial: Option<&str>) -> Option<String> {
    let ports = serialport::available_ports().ok()?;
    ports.into_iter().find_map(|p| match &p.port_type {
        SerialPortType::UsbPort(u)
            if vid.is_none_or(|v| v == u.vid)
                && pid.is_none_or(|v| v == u.pid)
                && serial.is_none_or(|s| u.serial_number.as_deref() == Some(s)) =>
        {
            Some(p.port_name.clone())
        }
        _ => None,
    })
}

/// The serial ports the system lists, for error messages ("none" if there are none).
pub fn list_ports() -> String {
    match serialport::available_ports() {
        Ok(v) if v.is_empty() => "none".to_string(),
        Ok(v) => v
            .iter()
            .map(|p| match &p.port_type {
                SerialPortType::UsbPort(u) => format!(
                    "{} (usb {:04x}:{:04x}{})",
                    p.port_name,
                    u.vid,
                    u.pid,
                    u.serial_number
                        .as_deref()
                        .map(|s| format!(" serial {s}"))
                        .unwrap_or_default()
                ),
                _ => p.port_name.clone(),
            })
            .collect::<Vec<_>>()
            .join(", "),
        Err(e) => format!("(cannot list: {e})"),
    }
}

/// SCHED_FIFO priority asked for the heartbeat thread (above the pipeline's 50 under
/// `--realtime`): it sleeps almost always, and must not be starved past the watchdog.
const HEARTBEAT_FIFO_PRIORITY: i32 = 60;

fn heartbeat_loop(shared: Arc<Shared>) {
    let rt = crate::base::par::make_realtime(None, Some(HEARTBEAT_FIFO_PRIORITY));
    tracing::debug!("laser heartbeat thread: {}", rt.scheduling);
    while !shared.stop.load(Ordering::SeqCst) {
        // Any request restarts the controller's watchdog: a heartbeat is due one period after
        // the last attempt of any request (retransmissions of other commands included).
        let (period, due) = {
            let inner = lock(&shared.inner);
            let period = shared.heartbeat_period(&inner);
            (
                period,
                inner.last_sent.map_or(Instant::now(), |t| t + period),
            )
        };
        let now = Instant::now();
        if due > now {
            std::thread::sleep((due - now).min(period));
            continue;
        }
        if shared.stop.load(Ordering::SeqCst) {
            break;
        }
        let r = shared.command(Request::Heartbeat);
        {
            let mut inner = lock(&shared.inner);
            inner.stats.heartbeats += 1;
            if r.is_err() {
                inner.stats.heartbeat_failures += 1;
            }
        }
        *lock(&shared.heartbeat_error) = r.err().map(|e| e.to_string());
    }
}

// ---- safety: switching every open controller off --------------------------------------------

static REGISTRY: Mutex<Vec<Weak<Shared>>> = Mutex::new(Vec::new());

/// Switches the laser of every open controller off and latches it off (ON, PULSE and strobes
/// are refused from then on), waiting up to `wait` for each link and for its reply; returns how
/// many controllers confirmed. For a signal hook's thread (not a signal handler).
pub fn switch_all_off(why: &str, wait: Duration) -> usize {
    let controllers: Vec<Arc<Shared>> = lock(&REGISTRY).iter().filter_map(Weak::upgrade).collect();
    let mut confirmed = 0;
    for shared in controllers {
        *lock(&shared.latched) = Some(why.to_string());
        let deadline = Instant::now() + wait;
        let mut inner = loop {
            match shared.inner.try_lock() {
                Ok(g) => break Some(g),
                Err(std::sync::TryLockError::Poisoned(p)) => break Some(p.into_inner()),
                Err(std::sync::TryLockError::WouldBlock) if Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(1));
                }
                Err(std::sync::TryLockError::WouldBlock) => break None,
            }
        };
        match inner.as_mut() {
            Some(inner) if inner.link.is_some() => {
                if shared.exchange(inner, Request::Laser(false)).is_ok() {
                    inner.believed_on = false;
                    confirmed += 1;
                }
            }
            Some(_) => {}
            // The link is held by a command under way: write OFF past it; the reply goes to
            // that command as a stale frame, and the watchdog covers a lost frame.
            None => write_off_unlocked(&shared),
        }
        drop(inner);
    }
    confirmed
}

/// From a panic hook: writes LASER OFF once to every open controller whose link is free, without
/// waiting for replies, and latches them off (a link held by the panicking thread is left to the
/// watchdog).
pub fn emergency_off(why: &str) {
    let Ok(reg) = REGISTRY.try_lock() else { return };
    for w in reg.iter() {
        let Some(shared) = w.upgrade() else { continue };
        if let Ok(mut l) = shared.latched.try_lock() {
            *l = Some(why.to_string());
        }
        write_off_unlocked(&shared);
    }
}

/// Writes one LASER OFF frame on the port's second handle, with a SEQ the request under way
/// does not use, without waiting for the reply.
fn write_off_unlocked(shared: &Shared) {
    let seq = shared.seq_now.load(Ordering::Relaxed);
    let seq = if seq > 127 { seq - 127 } else { seq + 127 };
    let bytes = Request::Laser(false).to_frame(seq).encode();
    let Ok(mut port) = shared.emergency.try_lock() else {
        return;
    };
    if let Some(p) = port.as_mut() {
        let _ = p.write_all(&bytes);
        let _ = p.flush();
    }
}

fn register(shared: &Arc<Shared>) {
    let mut reg = lock(&REGISTRY);
    reg.retain(|w| w.strong_count() > 0);
    reg.push(Arc::downgrade(shared));
}

fn unregister(shared: &Arc<Shared>) {
    let mut reg = lock(&REGISTRY);
    reg.retain(|w| w.strong_count() > 0 && !std::ptr::eq(w.as_ptr(), Arc::as_ptr(shared)));
}
