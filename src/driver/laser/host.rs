//! The host side of hw/PROTOCOL.md over `serialport`: request/response with timeouts and bounded
//! retries (§4), banner wait after the Arduino-style reset on open (§6.1), a heartbeat thread (§8),
//! reconnection after USB re-enumeration, and the laser switched off on drop, on signals and on panic.

use super::protocol::{
    kind, Event, Frame, FrameDecoder, HelloInfo, Request, StatusCode, StatusReport,
    PROTOCOL_VERSION, RESPONSE_FLAG, SEQ_UNSOLICITED, TYPE_EVENT,
};
use serialport::{SerialPort, SerialPortType};
use std::io::{ErrorKind, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, OnceLock, Weak};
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
    /// Heartbeat period (§8: at most watchdog_ms / 5).
    pub heartbeat_period: Duration,
    /// How long to look for the board again after it vanished (USB re-enumeration).
    pub reconnect_timeout: Duration,
    /// On SIGINT/SIGTERM/SIGHUP: switch the laser off, then exit the process with status 130.
    /// Set false to only switch it off and poll [`shutdown_requested`] yourself.
    pub exit_on_signal: bool,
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
            exit_on_signal: true,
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
        "laser controller on {port} speaks protocol version {got}, expected {PROTOCOL_VERSION}"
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
    /// Signal handlers could not be installed.
    #[error("laser controller: cannot install signal handlers: {0}")]
    Signals(std::io::Error),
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
    port_name: String,
}

struct Shared {
    target: PortTarget,
    cfg: LaserConfig,
    inner: Mutex<Inner>,
    stop: AtomicBool,
    heartbeat_error: Mutex<Option<String>>,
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
        install_safety_hooks()?;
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
                port_name: String::new(),
            }),
            stop: AtomicBool::new(false),
            heartbeat_error: Mutex::new(None),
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

    /// Switches the laser on (refused while the interlock is open or a fault is set).
    pub fn on(&self) -> Result<(), LaserError> {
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
        self.shared
            .command(Request::Pulse { duration_us })
            .map(|_| ())
    }

    /// Fires a laser strobe of `strobe_us` and the camera trigger line `delay_us` after its start;
    /// returns the controller's trigger count.
    pub fn trigger(&self, delay_us: u32, strobe_us: u32) -> Result<u32, LaserError> {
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
        if inner.link.is_none() {
            self.connect(inner, self.cfg.reconnect_timeout)?;
        }
        inner.seq = next_seq(inner.seq);
        let seq = inner.seq;
        let bytes = req.to_frame(seq).encode();
        let want_kind = req.kind() | RESPONSE_FLAG;
        let attempts = self.cfg.retries + 1;
        let bad_before = inner.stats.bad_frames;
        inner.stats.requests += 1;
        for attempt in 0..attempts {
            if attempt > 0 {
                inner.stats.retries += 1;
            }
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
            let deadline = Instant::now() + self.cfg.reply_timeout;
            loop {
                let frames = read_frames(inner, deadline).map_err(|source| LaserError::Io {
                    port: port_name.clone(),
                    command: req.name(),
                    source,
                })?;
                let Some(frames) = frames else { break };
                for f in frames {
                    if f.seq == seq && f.kind == want_kind {
                        return Ok(f.data);
                    }
                    if f.seq == SEQ_UNSOLICITED {
                        handle_unsolicited(inner, &f);
                    } else {
                        inner.stats.stale_frames += 1;
                    }
                }
            }
        }
        Err(LaserError::NoReply {
            port: inner.port_name.clone(),
            command: req.name(),
            attempts,
            timeout_ms: self.cfg.reply_timeout.as_millis() as u64,
            bad_frames: inner.stats.bad_frames - bad_before,
        })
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
        let d = match self.exchange(inner, Request::Hello) {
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
        if hello.protocol != PROTOCOL_VERSION {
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
                for r in link.decoder.feed(&buf[..n]) {
                    match r {
                        Ok(f) => good.push(f),
                        Err(_) => inner.stats.bad_frames += 1,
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

fn handle_unsolicited(inner: &mut Inner, f: &Frame) {
    if f.kind == TYPE_EVENT {
        inner.stats.events += 1;
        if let Ok(ev) = Event::from_data(&f.data) {
            inner.last_event = Some(ev);
        }
    } else if f.kind == kind::HELLO | RESPONSE_FLAG {
        // A banner while connected: the board reset (brown-out, watchdog of its own, re-plug).
        inner.stats.resets += 1;
        inner.unseen_resets += 1;
    }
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

fn heartbeat_loop(shared: Arc<Shared>) {
    let mut switched_off_for_signal = false;
    while !shared.stop.load(Ordering::SeqCst) {
        std::thread::sleep(shared.cfg.heartbeat_period);
        if shared.stop.load(Ordering::SeqCst) {
            break;
        }
        if shutdown_requested() {
            if !switched_off_for_signal {
                let _ = shared.command(Request::Laser(false));
                switched_off_for_signal = true;
                if shared.cfg.exit_on_signal {
                    tracing::warn!(
                        "laser controller: signal received, laser switched off, exiting"
                    );
                    std::process::exit(130);
                }
            }
            continue;
        }
        let r = shared.command(Request::Heartbeat);
        *lock(&shared.heartbeat_error) = r.err().map(|e| e.to_string());
    }
}

// ---- safety hooks: signals and panics -------------------------------------------------------

static SHUTDOWN: OnceLock<Arc<AtomicBool>> = OnceLock::new();
static HOOKS: OnceLock<Result<(), String>> = OnceLock::new();
static REGISTRY: Mutex<Vec<Weak<Shared>>> = Mutex::new(Vec::new());

/// Whether SIGINT, SIGTERM or SIGHUP arrived since a controller was first opened.
pub fn shutdown_requested() -> bool {
    SHUTDOWN.get().is_some_and(|f| f.load(Ordering::SeqCst))
}

fn install_safety_hooks() -> Result<(), LaserError> {
    let r = HOOKS.get_or_init(|| {
        let flag = SHUTDOWN
            .get_or_init(|| Arc::new(AtomicBool::new(false)))
            .clone();
        for sig in [
            signal_hook::consts::SIGINT,
            signal_hook::consts::SIGTERM,
            signal_hook::consts::SIGHUP,
        ] {
            // A second signal while the first is being handled terminates at once.
            signal_hook::flag::register_conditional_shutdown(sig, 130, flag.clone())
                .map_err(|e| e.to_string())?;
            signal_hook::flag::register(sig, flag.clone()).map_err(|e| e.to_string())?;
        }
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            emergency_off();
            previous(info);
        }));
        Ok(())
    });
    r.clone()
        .map_err(|e| LaserError::Signals(std::io::Error::other(e)))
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

/// From the panic hook: write LASER OFF once to every open controller whose link is free, without
/// waiting for replies (a link held by the panicking thread is left to the watchdog).
fn emergency_off() {
    let Ok(reg) = REGISTRY.try_lock() else { return };
    for w in reg.iter() {
        let Some(shared) = w.upgrade() else { continue };
        let Ok(mut inner) = shared.inner.try_lock() else {
            continue;
        };
        inner.seq = next_seq(inner.seq);
        let bytes = Request::Laser(false).to_frame(inner.seq).encode();
        if let Some(link) = inner.link.as_mut() {
            let _ = link.port.write_all(&bytes);
            let _ = link.port.flush();
        }
    }
}
