//! An emulated GRBL 1.1h controller with one stepper axis on Z, served on a real
//! pseudo-terminal (`threadgauge stage-emulator`): the startup banner, `$$` settings, `$H`
//! homing, `$X` unlock, `G90/G91 G0/G1 Z.. F..` moves through a planner queue, `G4` dwell, the
//! real-time commands `?` (status report), `!` (feed hold), `~` (cycle start) and 0x18 (soft
//! reset), `ok` / `error:N` replies, `ALARM:N` on a hard or soft limit, the safety door, with
//! the physics of [`super::axis`] (speed, acceleration, backlash, missed steps, switches).
//!
//! Machine coordinates follow GRBL: travel is `[-$132, 0]`; homing towards Z- (`$23` bit 2) sets
//! the pulled-off position to `-$132 + $27`. The Z- switch is the homing and the low limit
//! switch (GRBL shares the pin), a Z+ switch sits on the same input.

use super::axis::{AxisMechanics, AxisPhysics};
use crate::driver::laser::emulator::{make_pty, update_link, EmulatorError, Pty};
use std::collections::VecDeque;
use std::io::{Read, Write};
use std::os::fd::AsRawFd;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The startup banner line (GRBL 1.1h).
pub const BANNER: &str = "Grbl 1.1h ['$' for help]";

/// GRBL's settings that matter for one Z axis.
#[derive(Debug, Clone, PartialEq)]
pub struct GrblSettings {
    /// `$20` soft limits.
    pub soft_limits: bool,
    /// `$21` hard limits.
    pub hard_limits: bool,
    /// `$22` homing cycle enabled.
    pub homing: bool,
    /// `$23` homing direction invert mask (bit 2: Z homes towards Z-).
    pub homing_dir_mask: u8,
    /// `$24` homing locate feed, mm/min.
    pub homing_feed_mm_min: f64,
    /// `$25` homing seek rate, mm/min.
    pub homing_seek_mm_min: f64,
    /// `$27` homing pull-off, mm.
    pub pulloff_mm: f64,
    /// `$102` Z steps/mm.
    pub steps_per_mm: f64,
    /// `$112` Z max rate, mm/min.
    pub max_rate_mm_min: f64,
    /// `$122` Z acceleration, mm/s².
    pub accel_mm_s2: f64,
    /// `$132` Z max travel, mm.
    pub max_travel_mm: f64,
}

impl Default for GrblSettings {
    /// A 300 mm Z axis at 320 steps/mm, 1200 mm/min, 100 mm/s², homing towards Z-, soft and
    /// hard limits on.
    fn default() -> GrblSettings {
        GrblSettings {
            soft_limits: true,
            hard_limits: true,
            homing: true,
            homing_dir_mask: 4,
            homing_feed_mm_min: 100.0,
            homing_seek_mm_min: 600.0,
            pulloff_mm: 1.0,
            steps_per_mm: 320.0,
            max_rate_mm_min: 1200.0,
            accel_mm_s2: 100.0,
            max_travel_mm: 300.0,
        }
    }
}

impl GrblSettings {
    /// The `$$` report lines (every 1.1 setting; X and Y as a stock machine's).
    pub fn report(&self) -> Vec<String> {
        let b = |v: bool| u8::from(v);
        vec![
            "$0=10".into(),
            "$1=25".into(),
            "$2=0".into(),
            "$3=0".into(),
            "$4=0".into(),
            "$5=0".into(),
            "$6=0".into(),
            "$10=1".into(),
            "$11=0.010".into(),
            "$12=0.002".into(),
            "$13=0".into(),
            format!("$20={}", b(self.soft_limits)),
            format!("$21={}", b(self.hard_limits)),
            format!("$22={}", b(self.homing)),
            format!("$23={}", self.homing_dir_mask),
            format!("$24={:.3}", self.homing_feed_mm_min),
            format!("$25={:.3}", self.homing_seek_mm_min),
            "$26=250".into(),
            format!("$27={:.3}", self.pulloff_mm),
            "$30=1000".into(),
            "$31=0".into(),
            "$32=0".into(),
            "$100=250.000".into(),
            "$101=250.000".into(),
            format!("$102={:.3}", self.steps_per_mm),
            "$110=500.000".into(),
            "$111=500.000".into(),
            format!("$112={:.3}", self.max_rate_mm_min),
            "$120=10.000".into(),
            "$121=10.000".into(),
            format!("$122={:.3}", self.accel_mm_s2),
            "$130=200.000".into(),
            "$131=200.000".into(),
            format!("$132={:.3}", self.max_travel_mm),
        ]
    }

    /// Machine Z after homing and pull-off (GRBL 1.1 without HOMING_FORCE_SET_ORIGIN).
    pub fn home_mpos(&self) -> f64 {
        if self.homing_dir_mask & 4 != 0 {
            -self.max_travel_mm + self.pulloff_mm
        } else {
            -self.pulloff_mm
        }
    }
}

/// Settings of an emulated GRBL controller.
#[derive(Debug, Clone)]
pub struct GrblEmulatorConfig {
    /// GRBL's settings.
    pub settings: GrblSettings,
    /// The mechanics (mm_per_step is replaced by 1 / `$102`; the home switch is the Z- switch,
    /// `limit_high_mm` the Z+ one).
    pub mechanics: AxisMechanics,
    /// Delay from reset to the banner, ms.
    pub boot_ms: u64,
    /// Reset (power-up state) whenever a host opens the pty, like an Arduino on DTR.
    pub reset_on_open: bool,
    /// Safety door open at start.
    pub door_open: bool,
    /// Symlink created (or replaced) pointing at the pty.
    pub link: Option<PathBuf>,
}

impl Default for GrblEmulatorConfig {
    fn default() -> GrblEmulatorConfig {
        GrblEmulatorConfig {
            settings: GrblSettings::default(),
            mechanics: AxisMechanics {
                encoder: false,
                ..AxisMechanics::default()
            },
            boot_ms: 50,
            reset_on_open: true,
            door_open: false,
            link: None,
        }
    }
}

/// GRBL's machine state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GrblState {
    /// Idle.
    Idle,
    /// Running a motion.
    Run,
    /// Feed hold: 1 decelerating, 0 complete.
    Hold(u8),
    /// Jogging (`$J=`).
    Jog,
    /// Homing cycle.
    Home,
    /// Alarm: G-code locked out.
    Alarm,
    /// Safety door: 0 closed and ready, 1 open and stopped, 2 open and stopping.
    Door(u8),
}

impl GrblState {
    /// The state as a status report writes it (`Idle`, `Hold:0`, `Door:1`, ...).
    pub fn report(&self) -> String {
        match self {
            GrblState::Idle => "Idle".into(),
            GrblState::Run => "Run".into(),
            GrblState::Hold(n) => format!("Hold:{n}"),
            GrblState::Jog => "Jog".into(),
            GrblState::Home => "Home".into(),
            GrblState::Alarm => "Alarm".into(),
            GrblState::Door(n) => format!("Door:{n}"),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum HomeStep {
    Seek,
    PullOff,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Block {
    Line { mpos: f64, feed_mm_min: f64 },
    Dwell { until_s: Option<f64>, secs: f64 },
}

/// GRBL's state machine, clocked by the caller (seconds since start).
#[derive(Debug)]
pub struct GrblCore {
    cfg: GrblEmulatorConfig,
    phys: AxisPhysics,
    state: GrblState,
    /// Raw counter at machine Z = 0.
    zero: f64,
    critical: bool,
    queue: VecDeque<Block>,
    running: Option<Block>,
    home: Option<HomeStep>,
    home_edge: f64,
    absolute: bool,
    inches: bool,
    feed: Option<f64>,
    door_open: bool,
    line: Vec<u8>,
    out: Vec<String>,
    last_s: f64,
    alarms: Vec<u8>,
}

impl GrblCore {
    /// A controller at power-up (the carriage where `cfg.mechanics.start_mm` says).
    pub fn new(cfg: GrblEmulatorConfig, now_s: f64) -> GrblCore {
        let mut mech = cfg.mechanics.clone();
        mech.mm_per_step = 1.0 / cfg.settings.steps_per_mm.max(1e-6);
        let door = cfg.door_open;
        let mut c = GrblCore {
            phys: AxisPhysics::new(mech),
            cfg,
            state: GrblState::Idle,
            zero: 0.0,
            critical: false,
            queue: VecDeque::new(),
            running: None,
            home: None,
            home_edge: 0.0,
            absolute: true,
            inches: false,
            feed: None,
            door_open: door,
            line: Vec::new(),
            out: Vec::new(),
            last_s: now_s,
            alarms: Vec::new(),
        };
        c.power_up();
        c
    }

    fn power_up(&mut self) {
        self.state = if self.cfg.settings.homing {
            GrblState::Alarm
        } else {
            GrblState::Idle
        };
        if self.door_open && self.state == GrblState::Idle {
            self.state = GrblState::Door(1);
        }
        self.zero = self.phys.counter() as f64;
        self.absolute = true;
        self.inches = false;
        self.feed = None;
    }

    /// Lines the controller has written since the last call (without line ends).
    pub fn take_output(&mut self) -> Vec<String> {
        std::mem::take(&mut self.out)
    }

    /// The state.
    pub fn state(&self) -> GrblState {
        self.state
    }

    /// Alarm codes raised since start.
    pub fn alarms(&self) -> &[u8] {
        &self.alarms
    }

    /// Machine Z, mm.
    pub fn mpos_z(&self) -> f64 {
        (self.phys.counter() as f64 - self.zero) / self.cfg.settings.steps_per_mm
    }

    /// Ground truth: the carriage, mm from the Z- switch.
    pub fn carriage_mm(&self) -> f64 {
        self.phys.carriage_mm()
    }

    /// The next `n` steps do not move the motor.
    pub fn miss_steps(&mut self, n: u32) {
        self.phys.miss_steps(n);
    }

    /// The boot sequence after a reset: the banner, and the alarm-lock message.
    pub fn banner_lines(&mut self) {
        self.out.push(String::new());
        self.out.push(BANNER.to_string());
        if self.state == GrblState::Alarm {
            self.out.push("[MSG:'$H'|'$X' to unlock]".into());
        }
    }

    /// Power cycle (the Arduino reset on DTR): the carriage stays, everything else is lost.
    pub fn power_cycle(&mut self, now_s: f64) {
        let mut mech = self.phys.mechanics().clone();
        mech.start_mm = self.phys.carriage_mm();
        self.phys = AxisPhysics::new(mech);
        self.queue.clear();
        self.running = None;
        self.home = None;
        self.critical = false;
        self.line.clear();
        self.last_s = now_s;
        self.power_up();
    }

    fn alarm(&mut self, code: u8, critical: bool) {
        self.phys.halt();
        self.queue.clear();
        self.running = None;
        self.home = None;
        self.state = GrblState::Alarm;
        self.alarms.push(code);
        self.out.push(format!("ALARM:{code}"));
        if critical {
            self.critical = true;
            self.out.push("[MSG:Reset to continue]".into());
        }
    }

    /// Opens or closes the safety door.
    pub fn set_door_open(&mut self, open: bool) {
        if self.door_open == open {
            return;
        }
        self.door_open = open;
        if open {
            match self.state {
                GrblState::Home => self.alarm(7, false),
                GrblState::Run | GrblState::Hold(_) | GrblState::Jog => {
                    self.phys.decelerate();
                    self.state = GrblState::Door(2);
                }
                GrblState::Idle | GrblState::Door(_) => self.state = GrblState::Door(1),
                GrblState::Alarm => {}
            }
        } else if let GrblState::Door(_) = self.state {
            if !self.phys.moving() {
                self.state = GrblState::Door(0);
            }
        }
    }

    /// Feeds bytes from the host.
    pub fn receive(&mut self, now_s: f64, bytes: &[u8]) {
        self.tick(now_s);
        for &b in bytes {
            match b {
                b'?' => self.status_report(),
                b'!' => self.feed_hold(),
                b'~' => self.cycle_start(),
                0x18 => self.soft_reset(),
                // GRBL ends a line at either; an empty line is answered `ok` (so "\r\n"
                // gets two).
                b'\n' | b'\r' => {
                    let line = String::from_utf8_lossy(&self.line).into_owned();
                    self.line.clear();
                    self.execute_line(now_s, line.trim());
                }
                _ if self.line.len() < 255 => self.line.push(b),
                _ => {}
            }
        }
    }

    fn status_report(&mut self) {
        let sw = self.phys.switches();
        let mut pins = String::new();
        if sw.home || sw.limit_high {
            pins.push('Z');
        }
        if self.door_open {
            pins.push('D');
        }
        let feed = self.phys.velocity_sps().abs() / self.cfg.settings.steps_per_mm * 60.0;
        let mut s = format!(
            "<{}|MPos:0.000,0.000,{:.3}|FS:{:.0},0",
            self.state.report(),
            self.mpos_z(),
            feed
        );
        if !pins.is_empty() {
            s.push_str(&format!("|Pn:{pins}"));
        }
        s.push('>');
        self.out.push(s);
    }

    fn feed_hold(&mut self) {
        match self.state {
            GrblState::Run => {
                self.phys.decelerate();
                self.state = GrblState::Hold(1);
            }
            // A feed hold cancels a jog: it decelerates and ends idle.
            GrblState::Jog => {
                self.phys.decelerate();
                self.running = None;
            }
            _ => {}
        }
    }

    fn cycle_start(&mut self) {
        match self.state {
            GrblState::Hold(0) | GrblState::Door(0) => {
                // Resume the block that was held, then the queue.
                if let Some(b) = self.running.take() {
                    self.queue.push_front(b);
                }
                self.state = if self.queue.is_empty() {
                    GrblState::Idle
                } else {
                    GrblState::Run
                };
            }
            _ => {}
        }
    }

    fn soft_reset(&mut self) {
        if matches!(
            self.state,
            GrblState::Run | GrblState::Hold(1) | GrblState::Door(2)
        ) {
            self.alarm(3, false);
        } else if self.state == GrblState::Home {
            self.alarm(6, false);
        }
        self.phys.halt();
        self.queue.clear();
        self.running = None;
        self.home = None;
        self.critical = false;
        self.line.clear();
        self.absolute = true;
        self.inches = false;
        self.state = match self.state {
            GrblState::Alarm => GrblState::Alarm,
            _ if self.door_open => GrblState::Door(1),
            _ => GrblState::Idle,
        };
        self.banner_lines();
    }

    fn execute_line(&mut self, now_s: f64, line: &str) {
        if self.critical {
            // Waiting for a reset: nothing is executed.
            return;
        }
        if line.is_empty() {
            self.out.push("ok".into());
            return;
        }
        if let Some(cmd) = line.strip_prefix('$') {
            self.system_command(now_s, cmd);
            return;
        }
        match self.gcode(line) {
            Ok(Some(ok_later)) if ok_later => {}
            Ok(_) => self.out.push("ok".into()),
            Err(code) => self.out.push(format!("error:{code}")),
        }
    }

    fn system_command(&mut self, _now_s: f64, cmd: &str) {
        match cmd {
            "" => {
                self.out.push(
                    "[HLP:$$ $# $G $I $N $x=val $Nx=line $J=line $SLP $C $X $H ~ ! ? ctrl-x]"
                        .into(),
                );
                self.out.push("ok".into());
            }
            "$" => {
                let lines = self.cfg.settings.report();
                self.out.extend(lines);
                self.out.push("ok".into());
            }
            "I" => {
                self.out.push("[VER:1.1h.20190825:]".into());
                self.out.push("[OPT:V,15,128]".into());
                self.out.push("ok".into());
            }
            "X" => {
                if self.state == GrblState::Alarm {
                    self.state = if self.door_open {
                        GrblState::Door(1)
                    } else {
                        GrblState::Idle
                    };
                    self.out.push("[MSG:Caution: Unlocked]".into());
                }
                self.out.push("ok".into());
            }
            "H" => {
                if !self.cfg.settings.homing {
                    self.out.push("error:5".into());
                    return;
                }
                if !matches!(self.state, GrblState::Idle | GrblState::Alarm) {
                    self.out.push("error:8".into());
                    return;
                }
                if self.door_open {
                    self.alarm(7, false);
                    return;
                }
                self.state = GrblState::Home;
                self.home = Some(HomeStep::Seek);
                let spm = self.cfg.settings.steps_per_mm;
                let span = 1.5 * self.cfg.settings.max_travel_mm * spm;
                let v = self.cfg.settings.homing_seek_mm_min / 60.0 * spm;
                let a = self.cfg.settings.accel_mm_s2 * spm;
                let target = self.phys.counter() as f64 - self.home_sign() * span;
                self.phys.go_to(target, v, a);
            }
            _ if cmd.starts_with("J=") => match self.jog(&cmd[2..]) {
                Ok(()) => self.out.push("ok".into()),
                Err(code) => self.out.push(format!("error:{code}")),
            },
            _ => self.out.push("error:3".into()),
        }
    }

    /// `$J=` jogging: G90/G91, G20/G21, Z and a required F; a target beyond the travel is
    /// `error:15` (no alarm). A new jog while jogging takes over its target (GRBL queues it).
    fn jog(&mut self, words: &str) -> Result<(), u8> {
        if !matches!(self.state, GrblState::Idle | GrblState::Jog) {
            return Err(8);
        }
        let upper: String = words
            .chars()
            .filter(|c| !c.is_whitespace())
            .collect::<String>()
            .to_ascii_uppercase();
        let mut absolute = self.absolute;
        let mut scale = if self.inches { 25.4 } else { 1.0 };
        let (mut z, mut f) = (None, None);
        let b = upper.as_bytes();
        let mut i = 0;
        while i < b.len() {
            let letter = b[i];
            i += 1;
            let start = i;
            while i < b.len() && (b[i].is_ascii_digit() || b"+-.".contains(&b[i])) {
                i += 1;
            }
            let num: f64 = upper[start..i].parse().map_err(|_| 2u8)?;
            match (letter, num as u32) {
                (b'G', 90) => absolute = true,
                (b'G', 91) => absolute = false,
                (b'G', 20) => scale = 25.4,
                (b'G', 21) => scale = 1.0,
                (b'G', 53) => {}
                (b'Z', _) => z = Some(num),
                (b'X' | b'Y', _) => {}
                (b'F', _) if num > 0.0 => f = Some(num),
                _ => return Err(16),
            }
        }
        let (Some(z), Some(f)) = (z, f) else {
            return Err(if f.is_none() { 22 } else { 16 });
        };
        let target = if absolute {
            z * scale
        } else {
            self.mpos_z() + z * scale
        };
        if self.cfg.settings.soft_limits
            && (target > 0.0 || target < -self.cfg.settings.max_travel_mm)
        {
            return Err(15);
        }
        let spm = self.cfg.settings.steps_per_mm;
        let feed = (f * scale).min(self.cfg.settings.max_rate_mm_min);
        self.phys.go_to(
            self.zero + target * spm,
            feed / 60.0 * spm,
            self.cfg.settings.accel_mm_s2 * spm,
        );
        self.running = Some(Block::Line {
            mpos: target,
            feed_mm_min: feed,
        });
        self.state = GrblState::Jog;
        Ok(())
    }

    /// +1 when Z homes towards Z- (the switch sits at the low end), -1 otherwise.
    fn home_sign(&self) -> f64 {
        if self.cfg.settings.homing_dir_mask & 4 != 0 {
            1.0
        } else {
            -1.0
        }
    }

    /// Parses and executes a G-code block; Ok(Some(true)) when `ok` comes later (dwell).
    fn gcode(&mut self, line: &str) -> Result<Option<bool>, u8> {
        if self.state == GrblState::Alarm {
            return Err(9);
        }
        let upper: String = line
            .chars()
            .filter(|c| !c.is_whitespace())
            .collect::<String>()
            .to_ascii_uppercase();
        let bytes = upper.as_bytes();
        let mut i = 0;
        let mut motion: Option<u32> = None;
        let mut z: Option<f64> = None;
        let mut f: Option<f64> = None;
        let mut p: Option<f64> = None;
        let mut dwell = false;
        let mut absolute = self.absolute;
        let mut inches = self.inches;
        while i < bytes.len() {
            let letter = bytes[i];
            if !letter.is_ascii_alphabetic() {
                return Err(1);
            }
            i += 1;
            let start = i;
            while i < bytes.len()
                && (bytes[i].is_ascii_digit()
                    || bytes[i] == b'.'
                    || bytes[i] == b'-'
                    || bytes[i] == b'+')
            {
                i += 1;
            }
            let num: f64 = upper[start..i].parse().map_err(|_| 2u8)?;
            match letter {
                b'G' => match num as u32 {
                    0 | 1 if num.fract() == 0.0 => motion = Some(num as u32),
                    4 => dwell = true,
                    20 => inches = true,
                    21 => inches = false,
                    90 => absolute = true,
                    91 => absolute = false,
                    17 | 54 | 94 => {}
                    _ => return Err(20),
                },
                b'M' => match num as u32 {
                    0 | 2 | 5 | 9 | 30 => {}
                    _ => return Err(20),
                },
                b'Z' => z = Some(num),
                b'X' | b'Y' => {}
                b'F' => f = Some(num),
                b'P' => p = Some(num),
                b'N' => {}
                _ => return Err(20),
            }
        }
        self.absolute = absolute;
        self.inches = inches;
        let scale = if inches { 25.4 } else { 1.0 };
        if let Some(f) = f {
            if f <= 0.0 {
                return Err(2);
            }
            self.feed = Some(f * scale);
        }
        if dwell {
            let secs = p.unwrap_or(0.0);
            if secs < 0.0 {
                return Err(2);
            }
            self.queue.push_back(Block::Dwell {
                until_s: None,
                secs,
            });
            self.start_next();
            return Ok(Some(true));
        }
        let Some(z) = z else {
            return Ok(None);
        };
        let feed = match motion {
            Some(0) => self.cfg.settings.max_rate_mm_min,
            Some(_) | None => match self.feed {
                Some(f) => f.min(self.cfg.settings.max_rate_mm_min),
                None => return Err(22),
            },
        };
        let base = match self.queue.back() {
            Some(Block::Line { mpos, .. }) => *mpos,
            _ => match self.running {
                Some(Block::Line { mpos, .. }) => mpos,
                _ => self.mpos_z(),
            },
        };
        let target = if absolute {
            z * scale
        } else {
            base + z * scale
        };
        if self.cfg.settings.soft_limits
            && (target > 0.0 || target < -self.cfg.settings.max_travel_mm)
        {
            // GRBL 1.1: a soft limit is a critical event; the position is retained.
            self.alarm(2, true);
            return Ok(Some(true));
        }
        self.queue.push_back(Block::Line {
            mpos: target,
            feed_mm_min: feed,
        });
        self.start_next();
        Ok(None)
    }

    fn start_next(&mut self) {
        if self.running.is_some() || !matches!(self.state, GrblState::Idle | GrblState::Run) {
            return;
        }
        let Some(b) = self.queue.pop_front() else {
            return;
        };
        match b {
            Block::Line { mpos, feed_mm_min } => {
                let spm = self.cfg.settings.steps_per_mm;
                self.phys.go_to(
                    self.zero + mpos * spm,
                    feed_mm_min / 60.0 * spm,
                    self.cfg.settings.accel_mm_s2 * spm,
                );
                self.state = GrblState::Run;
            }
            Block::Dwell { secs, .. } => {
                self.state = GrblState::Run;
                self.running = Some(Block::Dwell {
                    until_s: Some(self.last_s + secs),
                    secs,
                });
                return;
            }
        }
        self.running = Some(b);
    }

    /// Advances time.
    pub fn tick(&mut self, now_s: f64) {
        let mut left = (now_s - self.last_s).max(0.0);
        self.last_s = now_s;
        while left > 0.0 {
            let dt = left.min(0.000_25);
            left -= dt;
            let before = self.phys.switches();
            self.phys.advance(dt);
            let sw = self.phys.switches();
            // Hard limits: any switch closing outside homing.
            if self.cfg.settings.hard_limits
                && self.state != GrblState::Home
                && ((sw.home && !before.home) || (sw.limit_high && !before.limit_high))
            {
                self.alarm(1, true);
                return;
            }
            if self.state == GrblState::Home {
                self.homing_step(before, sw);
            }
        }
        match self.state {
            GrblState::Run => match self.running {
                Some(Block::Line { .. }) if !self.phys.moving() => {
                    self.running = None;
                    self.state = GrblState::Idle;
                    self.start_next();
                }
                Some(Block::Dwell { until_s, .. }) if until_s.is_none_or(|u| now_s >= u) => {
                    self.running = None;
                    self.out.push("ok".into());
                    self.state = GrblState::Idle;
                    self.start_next();
                }
                None => {
                    self.state = GrblState::Idle;
                    self.start_next();
                }
                _ => {}
            },
            GrblState::Idle => self.start_next(),
            GrblState::Jog if !self.phys.moving() => {
                self.running = None;
                self.state = GrblState::Idle;
            }
            GrblState::Hold(1) if !self.phys.moving() => self.state = GrblState::Hold(0),
            GrblState::Door(2) if !self.phys.moving() => {
                self.state = GrblState::Door(if self.door_open { 1 } else { 0 })
            }
            _ => {}
        }
    }

    fn homing_step(&mut self, before: super::axis::Switches, sw: super::axis::Switches) {
        let spm = self.cfg.settings.steps_per_mm;
        let a = self.cfg.settings.accel_mm_s2 * spm;
        let (hit, was) = if self.home_sign() > 0.0 {
            (sw.home, before.home)
        } else {
            (sw.limit_high, before.limit_high)
        };
        match self.home {
            Some(HomeStep::Seek) => {
                if hit && !was {
                    self.home_edge = self.phys.counter() as f64;
                    self.home = Some(HomeStep::PullOff);
                    let target =
                        self.home_edge + self.home_sign() * self.cfg.settings.pulloff_mm * spm;
                    let v = self.cfg.settings.homing_feed_mm_min / 60.0 * spm;
                    self.phys.go_to(target, v, a);
                } else if !self.phys.moving() {
                    self.alarm(9, false);
                }
            }
            Some(HomeStep::PullOff) if !self.phys.moving() => {
                if hit {
                    self.alarm(8, false);
                    return;
                }
                self.home = None;
                self.zero = self.phys.counter() as f64 - self.cfg.settings.home_mpos() * spm;
                self.state = if self.door_open {
                    GrblState::Door(1)
                } else {
                    GrblState::Idle
                };
                self.out.push("ok".into());
            }
            Some(HomeStep::PullOff) | None => {}
        }
    }
}

struct Shared {
    core: Mutex<GrblCore>,
    stop: AtomicBool,
    start: Instant,
    path: PathBuf,
}

impl Shared {
    fn core(&self) -> MutexGuard<'_, GrblCore> {
        self.core.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn now_s(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }
}

/// A running emulated GRBL controller on its own pseudo-terminal (a thread of this process).
pub struct GrblEmulator {
    shared: Arc<Shared>,
    link: Option<PathBuf>,
    thread: Option<JoinHandle<()>>,
}

impl GrblEmulator {
    /// Creates a pty (and the `link` symlink) and serves GRBL on it.
    pub fn start(cfg: GrblEmulatorConfig) -> Result<GrblEmulator, EmulatorError> {
        let pty = make_pty()?;
        if let Some(link) = &cfg.link {
            update_link(link, &pty.path)?;
        }
        let link = cfg.link.clone();
        let shared = Arc::new(Shared {
            core: Mutex::new(GrblCore::new(cfg.clone(), 0.0)),
            stop: AtomicBool::new(false),
            start: Instant::now(),
            path: pty.path.clone(),
        });
        let sh = shared.clone();
        let thread = std::thread::Builder::new()
            .name("grbl-emulator".into())
            .spawn(move || run(sh, cfg, pty))
            .map_err(EmulatorError::Thread)?;
        Ok(GrblEmulator {
            shared,
            link,
            thread: Some(thread),
        })
    }

    /// The path a host should open: the symlink if one was asked for, else the pty.
    pub fn port_path(&self) -> PathBuf {
        self.link
            .clone()
            .unwrap_or_else(|| self.shared.path.clone())
    }

    /// The pty slave path.
    pub fn pty_path(&self) -> PathBuf {
        self.shared.path.clone()
    }

    /// GRBL's state now.
    pub fn state(&self) -> GrblState {
        self.shared.core().state()
    }

    /// Alarm codes raised since start.
    pub fn alarms(&self) -> Vec<u8> {
        self.shared.core().alarms().to_vec()
    }

    /// Ground truth: where the carriage is, mm from the Z- switch.
    pub fn carriage_mm(&self) -> f64 {
        self.shared.core().carriage_mm()
    }

    /// Machine Z now, mm.
    pub fn mpos_z(&self) -> f64 {
        self.shared.core().mpos_z()
    }

    /// The next `n` steps do not move the motor.
    pub fn miss_steps(&self, n: u32) {
        self.shared.core().miss_steps(n);
    }

    /// Opens or closes the safety door.
    pub fn set_door_open(&self, open: bool) {
        let now = self.shared.now_s();
        let mut c = self.shared.core();
        c.tick(now);
        c.set_door_open(open);
    }

    /// Stops the emulator and waits for its thread.
    pub fn stop(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for GrblEmulator {
    fn drop(&mut self) {
        self.shutdown();
    }
}

fn run(shared: Arc<Shared>, cfg: GrblEmulatorConfig, mut pty: Pty) {
    use nix::poll::{poll, PollFd, PollFlags};
    let mut connected = false;
    let mut boot_until: Option<f64> = None;
    let mut buf = [0u8; 512];
    while !shared.stop.load(Ordering::SeqCst) {
        let fd = pty.master.as_raw_fd();
        let mut fds = [PollFd::new(fd, PollFlags::POLLIN)];
        let _ = poll(&mut fds, 2);
        let revents = fds[0].revents().unwrap_or(PollFlags::empty());
        let hup = revents.contains(PollFlags::POLLHUP);
        let now = shared.now_s();
        if hup && connected {
            connected = false;
        } else if !hup && !connected {
            connected = true;
            if cfg.reset_on_open {
                shared.core().power_cycle(now);
                boot_until = Some(now + cfg.boot_ms as f64 / 1000.0);
            }
        }
        if hup {
            shared.core().tick(now);
            std::thread::sleep(Duration::from_millis(3));
            continue;
        }
        if revents.contains(PollFlags::POLLIN) {
            if let Ok(n) = pty.master.read(&mut buf) {
                // Bytes sent while the board boots are lost, as on the real one.
                if boot_until.is_none() {
                    shared.core().receive(now, &buf[..n]);
                }
            }
        }
        let lines = {
            let mut c = shared.core();
            if boot_until.is_some_and(|t| now >= t) {
                boot_until = None;
                c.banner_lines();
            }
            c.tick(now);
            c.take_output()
        };
        for l in lines {
            let _ = pty.master.write_all(format!("{l}\r\n").as_bytes());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run_until(c: &mut GrblCore, t: &mut f64, until: impl Fn(&GrblCore) -> bool) {
        for _ in 0..200_000 {
            if until(c) {
                return;
            }
            *t += 0.002;
            c.tick(*t);
        }
        panic!("condition not reached; state {:?}", c.state());
    }

    #[test]
    fn homing_then_a_move_and_a_hard_limit_alarm() {
        let mut c = GrblCore::new(GrblEmulatorConfig::default(), 0.0);
        let mut t = 0.0;
        assert_eq!(c.state(), GrblState::Alarm);
        c.receive(t, b"G1 Z-100 F600\n");
        assert_eq!(c.take_output(), vec!["error:9"]);
        c.receive(t, b"$H\n");
        run_until(&mut c, &mut t, |c| c.state() == GrblState::Idle);
        assert!(c.take_output().contains(&"ok".to_string()));
        let home = GrblSettings::default().home_mpos();
        assert!((c.mpos_z() - home).abs() < 1e-9);
        c.receive(t, format!("G90 G1 Z{:.3} F1200\n", home + 10.0).as_bytes());
        assert_eq!(c.take_output(), vec!["ok"]);
        run_until(&mut c, &mut t, |c| c.state() == GrblState::Idle);
        assert!((c.mpos_z() - (home + 10.0)).abs() < 1e-9);
        // Soft limit: a target beyond the travel is a critical alarm.
        c.receive(t, b"G1 Z5 F600\n");
        assert_eq!(c.take_output(), vec!["ALARM:2", "[MSG:Reset to continue]"]);
        c.receive(t, b"$X\n");
        assert!(c.take_output().is_empty(), "lines are ignored until reset");
        c.receive(t, &[0x18]);
        let out = c.take_output();
        assert!(out.contains(&BANNER.to_string()), "{out:?}");
        c.receive(t, b"$X\n");
        assert_eq!(
            c.take_output(),
            vec!["[MSG:Caution: Unlocked]".to_string(), "ok".to_string()]
        );
        // Jogging: beyond the travel is error:15 without an alarm; a feed hold cancels a jog.
        c.receive(t, b"$J=G91 Z500 F600\n");
        assert_eq!(c.take_output(), vec!["error:15"]);
        c.receive(t, b"$J=G91 Z5 F600\n");
        assert_eq!(c.take_output(), vec!["ok"]);
        assert_eq!(c.state(), GrblState::Jog);
        let from = c.mpos_z();
        for _ in 0..50 {
            t += 0.002;
            c.tick(t);
        }
        c.receive(t, b"!");
        run_until(&mut c, &mut t, |c| c.state() == GrblState::Idle);
        let moved = c.mpos_z() - from;
        assert!(moved > 0.0 && moved < 5.0, "jog cancelled after {moved} mm");
    }
}
