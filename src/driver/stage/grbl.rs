//! A GRBL 1.1 controller over serial as a [`Stage`] (`grbl:PORT`), moving its Z axis.
//!
//! The protocol is GRBL 1.1's documented one: a line-based send-response exchange (each line is
//! answered `ok` or `error:N`), unsolicited `ALARM:N` and `[MSG:...]` lines, and the real-time
//! single-byte commands `?` (status report `<State|MPos:x,y,z|...>`), `!` (feed hold), `~`
//! (cycle start) and 0x18 (soft reset). Moves are `G90 G21 G1 Z.. F..` (absolute, mm), homing is
//! `$H`, unlocking `$X`. Positions are the stage's mm from the homed position, positive away
//! from the home switch: `z = s·(MPos.Z − home)`, with `home = −$132 + $27` and `s = +1` when Z
//! homes towards Z− (`$23` bit 2), `home = −$27` and `s = −1` otherwise. The soft limits the host
//! enforces are `[0, $132 − $27]`.

use super::{AxisState, Stage, StageBackend, StageError, StageInfo, StageStatus};
use serialport::SerialPort;
use std::io::{ErrorKind, Read, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// How the driver talks to GRBL.
#[derive(Debug, Clone)]
pub struct GrblConfig {
    /// Baud rate (GRBL 1.1: 115200).
    pub baud: u32,
    /// Time to wait for the banner after opening (the Arduino resets on open).
    pub banner_timeout: Duration,
    /// Time to wait for `ok` to an ordinary line.
    pub reply_timeout: Duration,
    /// Feed of moves, mm/min (None: the axis's `$112` max rate).
    pub feed_mm_min: Option<f64>,
}

impl Default for GrblConfig {
    fn default() -> GrblConfig {
        GrblConfig {
            baud: 115_200,
            banner_timeout: Duration::from_millis(2500),
            reply_timeout: Duration::from_secs(2),
            feed_mm_min: None,
        }
    }
}

/// The settings the driver reads with `$$`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GrblAxisSettings {
    /// `$20` soft limits on.
    pub soft_limits: bool,
    /// `$21` hard limits on.
    pub hard_limits: bool,
    /// `$22` homing enabled.
    pub homing: bool,
    /// `$23` homing direction mask.
    pub homing_dir_mask: u8,
    /// `$27` pull-off, mm.
    pub pulloff_mm: f64,
    /// `$102` Z steps/mm.
    pub steps_per_mm: f64,
    /// `$112` Z max rate, mm/min.
    pub max_rate_mm_min: f64,
    /// `$132` Z max travel, mm.
    pub max_travel_mm: f64,
}

impl GrblAxisSettings {
    fn home_mpos(&self) -> f64 {
        if self.homing_dir_mask & 4 != 0 {
            -self.max_travel_mm + self.pulloff_mm
        } else {
            -self.pulloff_mm
        }
    }

    fn sign(&self) -> f64 {
        if self.homing_dir_mask & 4 != 0 {
            1.0
        } else {
            -1.0
        }
    }
}

/// One `?` status report.
#[derive(Debug, Clone, PartialEq)]
pub struct GrblReport {
    /// The state word (`Idle`, `Run`, `Hold`, `Jog`, `Alarm`, `Door`, `Check`, `Home`, `Sleep`).
    pub state: String,
    /// The sub-state after `:` (Hold:0, Door:1), if any.
    pub substate: Option<u8>,
    /// Machine Z, mm (from `MPos`, or `WPos` + `WCO`).
    pub mpos_z: f64,
    /// The input pins reported active (`Pn:`), e.g. "Z", "D".
    pub pins: String,
}

/// Parses a status report line `<Idle|MPos:0.000,0.000,12.000|FS:0,0>`.
pub fn parse_report(line: &str) -> Option<GrblReport> {
    let body = line.trim().strip_prefix('<')?.strip_suffix('>')?;
    let mut fields = body.split('|');
    let st = fields.next()?;
    let (state, substate) = match st.split_once(':') {
        Some((s, n)) => (s.to_string(), n.parse().ok()),
        None => (st.to_string(), None),
    };
    let mut mpos = None;
    let mut wpos = None;
    let mut wco = None;
    let mut pins = String::new();
    let third = |v: &str| v.split(',').nth(2).and_then(|z| z.parse::<f64>().ok());
    for f in fields {
        if let Some(v) = f.strip_prefix("MPos:") {
            mpos = third(v);
        } else if let Some(v) = f.strip_prefix("WPos:") {
            wpos = third(v);
        } else if let Some(v) = f.strip_prefix("WCO:") {
            wco = third(v);
        } else if let Some(v) = f.strip_prefix("Pn:") {
            pins = v.to_string();
        }
    }
    let mpos_z = match (mpos, wpos, wco) {
        (Some(m), _, _) => m,
        (None, Some(w), Some(o)) => w + o,
        (None, Some(w), None) => w,
        _ => return None,
    };
    Some(GrblReport {
        state,
        substate,
        mpos_z,
        pins,
    })
}

/// GRBL 1.1's alarm codes in words.
pub fn alarm_text(code: u32) -> &'static str {
    match code {
        1 => "hard limit triggered (position lost: home again)",
        2 => "soft limit: the target exceeds the machine travel (position kept)",
        3 => "reset while in motion (position lost: home again)",
        4 => "probe fail",
        5 => "probe fail",
        6 => "homing fail: reset during the homing cycle",
        7 => "homing fail: safety door opened during homing",
        8 => "homing fail: the pull-off did not clear the limit switch",
        9 => "homing fail: the limit switch was not found within the search distance",
        10 => "homing fail: second dual-axis limit not found",
        _ => "unknown alarm",
    }
}

/// GRBL 1.1's error codes in words (the ones a stage meets).
pub fn error_text(code: u32) -> &'static str {
    match code {
        1 => "expected command letter",
        2 => "bad number format",
        3 => "'$' command not recognised",
        5 => "homing is not enabled ($22=0)",
        8 => "'$' command needs GRBL idle",
        9 => "G-code locked out during alarm or jog state",
        15 => "jog target exceeds machine travel",
        20 => "unsupported or invalid G-code command",
        22 => "feed rate not set",
        _ => "see the GRBL 1.1 error table",
    }
}

/// An answer to a line.
enum Reply {
    Ok,
    Error(u32),
    Alarm,
}

/// A GRBL controller's Z axis.
pub struct GrblStage {
    port: Box<dyn SerialPort>,
    id: String,
    cfg: GrblConfig,
    settings: GrblAxisSettings,
    banner: String,
    pending: Vec<u8>,
    homed: bool,
    critical: bool,
    last_alarm: Option<u32>,
    /// The direction of the last move (+ true), to tell which switch a hard limit was (GRBL
    /// wires both ends to one pin).
    moving_up: Option<bool>,
}

impl std::fmt::Debug for GrblStage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GrblStage").field("id", &self.id).finish()
    }
}

impl GrblStage {
    /// Opens GRBL on `port` with the default settings.
    pub fn open(port: &str) -> Result<GrblStage, StageError> {
        GrblStage::open_with(port, GrblConfig::default())
    }

    /// Opens GRBL on `port`: waits for the banner, reads `$$`, asks for a status report.
    pub fn open_with(port: &str, cfg: GrblConfig) -> Result<GrblStage, StageError> {
        let id = format!("grbl:{port}");
        if port.is_empty() {
            return Err(StageError::Link {
                device: "grbl".into(),
                message: "no port given (expected grbl:PORT, e.g. grbl:/dev/ttyUSB0)".into(),
            });
        }
        if !std::path::Path::new(port).exists() {
            return Err(StageError::Link {
                device: id,
                message: format!(
                    "{port} does not exist; serial ports present: {}",
                    crate::driver::laser::list_ports()
                ),
            });
        }
        let p = serialport::new(port, cfg.baud)
            .timeout(Duration::from_millis(50))
            .open()
            .map_err(|e| StageError::Link {
                device: id.clone(),
                message: format!("cannot open {port}: {e}"),
            })?;
        let mut s = GrblStage {
            port: p,
            id,
            cfg,
            settings: GrblAxisSettings::default(),
            banner: String::new(),
            pending: Vec::new(),
            homed: false,
            critical: false,
            last_alarm: None,
            moving_up: None,
        };
        // The board resets on open: wait for its banner; a board that does not reset is asked.
        let deadline = Instant::now() + s.cfg.banner_timeout;
        while s.banner.is_empty() && Instant::now() < deadline {
            if let Some(l) = s.read_line(deadline)? {
                s.note(&l);
            }
        }
        let mut r = s.query()?;
        if r.state == "Alarm" {
            // A critical alarm (hard or soft limit) left by an earlier host waits for a reset
            // and ignores every line, `$$` included; a reset keeps the alarm lock otherwise.
            s.soft_reset()?;
            r = s.query()?;
        }
        if s.banner.is_empty() {
            s.banner = s.version()?;
        }
        s.read_settings()?;
        // A board found idle left its alarm lock by $H (or $X) before: its position is taken
        // as homed. One in alarm needs homing.
        s.homed = r.state == "Idle" || r.state == "Hold";
        Ok(s)
    }

    /// The firmware version from `$I` (`[VER:1.1h.20190825:]`), for a board that sent no banner.
    fn version(&mut self) -> Result<String, StageError> {
        self.write(b"$I\n")?;
        let deadline = Instant::now() + self.cfg.reply_timeout;
        let mut ver = None;
        while let Some(l) = self.read_line(deadline)? {
            if l == "ok" || l.starts_with("error:") {
                break;
            }
            if let Some(v) = l.strip_prefix("[VER:") {
                ver = v
                    .split([':', ']'])
                    .next()
                    .map(|v| v.split('.').take(2).collect::<Vec<_>>().join("."));
            } else {
                self.note(&l);
            }
        }
        Ok(match ver {
            Some(v) => format!("Grbl {v} (from $I; no banner: the board did not reset on open)"),
            None => "GRBL (no banner and no $I version)".to_string(),
        })
    }

    /// The settings read at open.
    pub fn settings(&self) -> GrblAxisSettings {
        self.settings
    }

    fn io_err(&self, what: &str, e: std::io::Error) -> StageError {
        StageError::Link {
            device: self.id.clone(),
            message: format!("{what}: {e}"),
        }
    }

    fn write(&mut self, bytes: &[u8]) -> Result<(), StageError> {
        self.port
            .write_all(bytes)
            .and_then(|_| self.port.flush())
            .map_err(|e| StageError::Link {
                device: self.id.clone(),
                message: format!("write: {e}"),
            })
    }

    /// One line from GRBL (without the line end), or None at `deadline`.
    fn read_line(&mut self, deadline: Instant) -> Result<Option<String>, StageError> {
        loop {
            if let Some(i) = self.pending.iter().position(|&b| b == b'\n') {
                let line: Vec<u8> = self.pending.drain(..=i).collect();
                let text = String::from_utf8_lossy(&line).trim().to_string();
                if text.is_empty() {
                    continue;
                }
                return Ok(Some(text));
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            let mut buf = [0u8; 256];
            let _ = self
                .port
                .set_timeout((deadline - now).min(Duration::from_millis(50)));
            match self.port.read(&mut buf) {
                Ok(0) => {
                    return Err(self.io_err(
                        "read",
                        std::io::Error::new(ErrorKind::UnexpectedEof, "end of file"),
                    ))
                }
                Ok(n) => {
                    self.pending.extend_from_slice(&buf[..n]);
                    if self.pending.len() > 64 * 1024 {
                        self.pending.clear();
                    }
                }
                Err(e) if e.kind() == ErrorKind::TimedOut => {}
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) => return Err(self.io_err("read", e)),
            }
        }
    }

    /// Books an unsolicited line (banner, alarm, message).
    fn note(&mut self, line: &str) {
        if line.starts_with("Grbl ") {
            self.banner = line.to_string();
            self.critical = false;
        } else if let Some(n) = line.strip_prefix("ALARM:") {
            let code = n.trim().parse().unwrap_or(0);
            self.last_alarm = Some(code);
            if code != 2 {
                self.homed = false;
            }
            tracing::warn!("{}: ALARM:{code}: {}", self.id, alarm_text(code));
        } else if line.contains("Reset to continue") {
            self.critical = true;
        }
    }

    /// Sends one line and waits for its `ok` / `error:N` (or an alarm).
    fn send(&mut self, line: &str, timeout: Duration) -> Result<Reply, StageError> {
        self.write(format!("{line}\n").as_bytes())?;
        let deadline = Instant::now() + timeout;
        while let Some(l) = self.read_line(deadline)? {
            if l == "ok" {
                return Ok(Reply::Ok);
            }
            if let Some(n) = l.strip_prefix("error:") {
                return Ok(Reply::Error(n.trim().parse().unwrap_or(0)));
            }
            self.note(&l);
            if let Some(n) = l.strip_prefix("ALARM:") {
                let _ = n;
                return Ok(Reply::Alarm);
            }
        }
        Err(StageError::Timeout {
            device: self.id.clone(),
            what: format!("the reply to {line:?}"),
            timeout,
        })
    }

    /// Sends `?` and returns the status report.
    pub fn query(&mut self) -> Result<GrblReport, StageError> {
        self.write(b"?")?;
        let deadline = Instant::now() + self.cfg.reply_timeout;
        while let Some(l) = self.read_line(deadline)? {
            if l.starts_with('<') {
                return parse_report(&l).ok_or_else(|| StageError::Link {
                    device: self.id.clone(),
                    message: format!("unreadable status report {l:?}"),
                });
            }
            self.note(&l);
        }
        Err(StageError::Link {
            device: self.id.clone(),
            message: format!(
                "no status report to '?' within {:.1} s: not a GRBL controller?",
                self.cfg.reply_timeout.as_secs_f64()
            ),
        })
    }

    fn read_settings(&mut self) -> Result<(), StageError> {
        self.write(b"$$\n")?;
        let deadline = Instant::now() + self.cfg.reply_timeout;
        let mut got = GrblAxisSettings::default();
        let mut seen = 0;
        while let Some(l) = self.read_line(deadline)? {
            if l == "ok" {
                break;
            }
            if let Some(n) = l.strip_prefix("error:") {
                return Err(StageError::Link {
                    device: self.id.clone(),
                    message: format!(
                        "$$ answered error:{n} ({})",
                        error_text(n.parse().unwrap_or(0))
                    ),
                });
            }
            let Some((k, v)) = l.strip_prefix('$').and_then(|r| r.split_once('=')) else {
                self.note(&l);
                continue;
            };
            let v: f64 = v.trim().parse().unwrap_or(f64::NAN);
            match k {
                "20" => got.soft_limits = v == 1.0,
                "21" => got.hard_limits = v == 1.0,
                "22" => got.homing = v == 1.0,
                "23" => got.homing_dir_mask = v as u8,
                "27" => got.pulloff_mm = v,
                "102" => got.steps_per_mm = v,
                "112" => got.max_rate_mm_min = v,
                "132" => got.max_travel_mm = v,
                _ => continue,
            }
            seen += 1;
        }
        let ok = |x: f64| x.is_finite() && x > 0.0;
        if seen < 8
            || !ok(got.steps_per_mm)
            || !ok(got.max_rate_mm_min)
            || !ok(got.max_travel_mm)
            || !got.pulloff_mm.is_finite()
        {
            return Err(StageError::Link {
                device: self.id.clone(),
                message: format!(
                    "$$ did not report usable Z settings ($20-$23, $27, $102, $112, $132; got \
                     {seen} of 8: {got:?})"
                ),
            });
        }
        self.settings = got;
        Ok(())
    }

    fn soft_limits(&self) -> (f64, f64) {
        (0.0, self.settings.max_travel_mm - self.settings.pulloff_mm)
    }

    fn stage_mm(&self, mpos: f64) -> f64 {
        self.settings.sign() * (mpos - self.settings.home_mpos())
    }

    fn mpos(&self, z: f64) -> f64 {
        self.settings.home_mpos() + self.settings.sign() * z
    }

    fn to_status(&self, r: &GrblReport, target: Option<f64>) -> StageStatus {
        let state = match r.state.as_str() {
            "Idle" if self.homed => AxisState::Idle,
            "Idle" => AxisState::NotHomed,
            "Hold" if r.substate == Some(0) && self.homed => AxisState::Idle,
            "Run" | "Jog" | "Hold" => AxisState::Moving {
                target_mm: target.unwrap_or(self.stage_mm(r.mpos_z)),
            },
            "Home" => AxisState::Homing,
            "Door" => AxisState::Interlock,
            "Alarm" => match self.last_alarm {
                Some(1) => AxisState::Limit {
                    end: self.limit_end(r),
                },
                Some(code) => AxisState::Fault {
                    reason: format!("ALARM:{code}: {}", alarm_text(code)),
                },
                None => AxisState::NotHomed,
            },
            other => AxisState::Fault {
                reason: format!("GRBL state {other}"),
            },
        };
        StageStatus {
            state,
            position_mm: self.homed.then(|| self.stage_mm(r.mpos_z)),
            soft_limits_mm: self.soft_limits(),
        }
    }

    /// Which end's switch stopped it (GRBL shares one pin per axis: judged by the direction of
    /// the last move, else by the position).
    fn limit_end(&self, r: &GrblReport) -> String {
        let up = self
            .moving_up
            .unwrap_or(self.stage_mm(r.mpos_z) > self.soft_limits().1 / 2.0);
        if up { "high" } else { "low" }.into()
    }

    /// A soft reset (0x18), then the banner.
    fn soft_reset(&mut self) -> Result<(), StageError> {
        self.banner.clear();
        self.write(&[0x18])?;
        let deadline = Instant::now() + self.cfg.reply_timeout;
        while self.banner.is_empty() {
            match self.read_line(deadline)? {
                Some(l) => self.note(&l),
                None => {
                    return Err(StageError::Link {
                        device: self.id.clone(),
                        message: "no banner after a soft reset (0x18)".into(),
                    })
                }
            }
        }
        Ok(())
    }

    fn fault(&self, r: &GrblReport) -> StageError {
        StageError::Fault {
            device: self.id.clone(),
            state: self.to_status(r, None).state,
        }
    }

    fn wait_idle(
        &mut self,
        what: &str,
        target: Option<f64>,
        timeout: Duration,
        stop: &AtomicBool,
    ) -> Result<GrblReport, StageError> {
        let deadline = Instant::now() + timeout;
        loop {
            if stop.load(Ordering::Relaxed) {
                let _ = self.stop();
                return Err(StageError::Stopped {
                    device: self.id.clone(),
                    what: what.to_string(),
                });
            }
            let r = self.query()?;
            match r.state.as_str() {
                "Idle" => return Ok(r),
                "Alarm" | "Door" => return Err(self.fault(&r)),
                _ => {}
            }
            if Instant::now() >= deadline {
                let _ = self.stop();
                return Err(StageError::Timeout {
                    device: self.id.clone(),
                    what: what.to_string(),
                    timeout,
                });
            }
            let _ = target;
            std::thread::sleep(Duration::from_millis(15));
        }
    }
}

impl Stage for GrblStage {
    fn info(&self) -> StageInfo {
        StageInfo {
            id: self.id.clone(),
            backend: "grbl".into(),
            firmware: self.banner.clone(),
            mm_per_step: 1.0 / self.settings.steps_per_mm,
        }
    }

    fn home(&mut self, timeout: Duration) -> Result<StageStatus, StageError> {
        if !self.settings.homing {
            return Err(StageError::Fault {
                device: self.id.clone(),
                state: AxisState::Fault {
                    reason: "homing is disabled on the controller ($22=0): enable it with $22=1"
                        .into(),
                },
            });
        }
        // In alarm (a critical one waits for a reset, and another process may have left it
        // so): a soft reset first, which keeps the alarm lock and loses nothing.
        let r = self.query()?;
        if self.critical || r.state == "Alarm" {
            self.soft_reset()?;
        }
        if r.state == "Door" {
            return Err(self.fault(&r));
        }
        self.homed = false;
        self.last_alarm = None;
        self.moving_up = Some(false);
        match self.send("$H", timeout)? {
            Reply::Ok => {}
            Reply::Error(n) => {
                return Err(StageError::Link {
                    device: self.id.clone(),
                    message: format!("$H answered error:{n} ({})", error_text(n)),
                })
            }
            Reply::Alarm => {
                let r = self.query()?;
                return Err(self.fault(&r));
            }
        }
        self.homed = true;
        let r = self.query()?;
        Ok(self.to_status(&r, None))
    }

    fn move_to_until(
        &mut self,
        target_mm: f64,
        timeout: Duration,
        stop: &AtomicBool,
    ) -> Result<StageStatus, StageError> {
        let (lo, hi) = self.soft_limits();
        let id = self.id.clone();
        let refuse = move |reason: String| StageError::Refused {
            device: id.clone(),
            target_mm,
            reason,
        };
        if !target_mm.is_finite() {
            return Err(refuse("not a finite position".into()));
        }
        let r = self.query()?;
        match r.state.as_str() {
            "Door" => return Err(refuse("the safety door (interlock) is open".into())),
            "Alarm" if self.homed => {
                return Err(refuse(format!(
                    "the controller is in alarm ({}): unlock it",
                    self.last_alarm.map_or("locked", alarm_text)
                )))
            }
            _ => {}
        }
        if !self.homed {
            return Err(refuse("not homed: home the stage first".into()));
        }
        if target_mm < lo || target_mm > hi {
            return Err(refuse(format!(
                "outside the soft limits [{lo:.3}, {hi:.3}] mm"
            )));
        }
        if let Ok(r) = self.query() {
            self.moving_up = Some(target_mm > self.stage_mm(r.mpos_z));
        }
        let feed = self
            .cfg
            .feed_mm_min
            .unwrap_or(self.settings.max_rate_mm_min)
            .min(self.settings.max_rate_mm_min);
        let line = format!("G90 G21 G1 Z{:.4} F{feed:.1}", self.mpos(target_mm));
        match self.send(&line, self.cfg.reply_timeout)? {
            Reply::Ok => {}
            Reply::Error(n) => {
                return Err(StageError::Link {
                    device: self.id.clone(),
                    message: format!("{line:?} answered error:{n} ({})", error_text(n)),
                })
            }
            Reply::Alarm => {
                let r = self.query()?;
                return Err(self.fault(&r));
            }
        }
        let r = self.wait_idle(
            &format!("move to {target_mm:.3} mm"),
            Some(target_mm),
            timeout,
            stop,
        )?;
        let at = self.stage_mm(r.mpos_z);
        if (at - target_mm).abs() > 1.0 / self.settings.steps_per_mm {
            return Err(StageError::Fault {
                device: self.id.clone(),
                state: AxisState::Fault {
                    reason: format!("stopped at {at:.4} mm before reaching {target_mm:.4} mm"),
                },
            });
        }
        Ok(self.to_status(&r, None))
    }

    fn status(&mut self) -> Result<StageStatus, StageError> {
        let r = self.query()?;
        Ok(self.to_status(&r, None))
    }

    fn stop(&mut self) -> Result<(), StageError> {
        // Feed hold, wait for the hold to complete, then a soft reset flushes the planner
        // without losing the position (a reset while moving would).
        self.write(b"!")?;
        let deadline = Instant::now() + Duration::from_secs(5);
        loop {
            let r = self.query()?;
            let done = match r.state.as_str() {
                "Hold" => r.substate == Some(0),
                "Run" | "Jog" => false,
                _ => true,
            };
            if done {
                if r.state == "Hold" {
                    self.soft_reset()?;
                }
                return Ok(());
            }
            if Instant::now() >= deadline {
                return self.soft_reset();
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    fn unlock(&mut self) -> Result<StageStatus, StageError> {
        let r = self.query()?;
        if r.state == "Door" {
            // Door closed again (Door:0): cycle start resumes; still open: nothing to do.
            if r.substate == Some(0) {
                self.write(b"~")?;
                std::thread::sleep(Duration::from_millis(20));
            }
            return self.status();
        }
        if self.critical || r.state == "Alarm" {
            self.soft_reset()?;
        }
        let lost = self.last_alarm.is_some_and(|a| a != 2);
        match self.send("$X", self.cfg.reply_timeout)? {
            Reply::Ok => {}
            Reply::Error(n) => {
                return Err(StageError::Link {
                    device: self.id.clone(),
                    message: format!("$X answered error:{n} ({})", error_text(n)),
                })
            }
            Reply::Alarm => {}
        }
        if lost {
            // Unlocked, but the position after a hard limit or an abort is not trusted.
            self.homed = false;
        }
        self.last_alarm = None;
        self.status()
    }
}

fn open_backend(rest: &str) -> Result<Box<dyn Stage>, StageError> {
    Ok(Box::new(GrblStage::open(rest)?))
}

/// The `grbl` backend for a [`super::StageRegistry`].
pub fn backend() -> StageBackend {
    StageBackend {
        prefix: "grbl",
        describe: "a GRBL 1.1 controller's Z axis over serial, grbl:PORT",
        open: open_backend,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn status_reports_parse() {
        let r = parse_report("<Idle|MPos:0.000,0.000,12.000|FS:0,0>").unwrap();
        assert_eq!(
            (r.state.as_str(), r.substate, r.mpos_z),
            ("Idle", None, 12.0)
        );
        let r = parse_report("<Hold:0|WPos:1,2,3.5|FS:0,0|WCO:0,0,-1|Pn:ZD>").unwrap();
        assert_eq!(
            (r.state.as_str(), r.substate, r.mpos_z),
            ("Hold", Some(0), 2.5)
        );
        assert_eq!(r.pins, "ZD");
        assert!(parse_report("ok").is_none());
    }
}
