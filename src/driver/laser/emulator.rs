//! The controller emulator: the board's state machine of hw/PROTOCOL.md ([`ControllerCore`], pure and
//! clocked by the caller) and a runner that serves it on a real pseudo-terminal with injectable line
//! faults ([`Emulator`]). Section numbers (§) refer to hw/PROTOCOL.md.

use super::protocol::{
    axis_flags, caps, faults, AxisConfig, AxisEvent, AxisFault, AxisMode, AxisReport, Event, Frame,
    FrameDecoder, HelloInfo, Reason, Request, StatusCode, StatusReport, PROTOCOL_VERSION,
    RESPONSE_FLAG, SEQ_UNSOLICITED, TYPE_AXIS_EVENT, TYPE_EVENT,
};
use crate::driver::stage::axis::{AxisMechanics, AxisPhysics};
use crossbeam_channel::{Receiver, Sender};
use nix::fcntl::{fcntl, FcntlArg, OFlag};
use nix::poll::{poll, PollFd, PollFlags};
use nix::pty::{grantpt, posix_openpt, ptsname_r, unlockpt, PtyMaster};
use nix::sys::termios::{cfmakeraw, tcgetattr, tcsetattr, SetArg};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::VecDeque;
use std::io::{Read, Write};
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use thiserror::Error;

/// Temperature (0.01 °C) at or above which OVER_TEMPERATURE is set (§8).
pub const OVER_TEMPERATURE_SET_CENTI_C: i16 = 5500;
/// Temperature (0.01 °C) below which OVER_TEMPERATURE clears (§8).
pub const OVER_TEMPERATURE_CLEAR_CENTI_C: i16 = 5000;
/// Largest PULSE duration and TRIGGER delay/strobe (§5).
pub const MAX_DURATION_US: u32 = 1_000_000;
/// Width of the camera trigger line pulse (§5).
pub const CAMERA_LINE_US: u64 = 100;

/// SCHED_FIFO priority asked for the emulator's thread (as the host's heartbeat thread's).
const EMULATOR_FIFO_PRIORITY: i32 = 60;

/// Settings of an emulated controller and of the faults injected on its line.
#[derive(Debug, Clone)]
pub struct EmulatorConfig {
    /// Serial number reported by HELLO.
    pub serial: String,
    /// Firmware version reported by HELLO.
    pub firmware: (u8, u8, u8),
    /// Watchdog time (§8).
    pub watchdog_ms: u16,
    /// Delay from reset to the HELLO banner.
    pub boot_ms: u64,
    /// Reset (laser off, banner) whenever a host opens the pty, like an Arduino on DTR.
    pub reset_on_open: bool,
    /// Interlock open at start.
    pub interlock_open: bool,
    /// Diode temperature at start, °C.
    pub temperature_c: f64,
    /// Probability that each byte, in either direction, is replaced by a random other value.
    pub corrupt_rate: f64,
    /// Probability that a response is not sent.
    pub drop_rate: f64,
    /// Delay added before every response.
    pub delay_ms: u64,
    /// Seed of the fault injection.
    pub seed: u64,
    /// Symlink created (or replaced) pointing at the pty, like the udev rule's /dev/threadgauge/laser.
    pub link: Option<PathBuf>,
    /// The stepper axis fitted to the board (§11), None for a board without one.
    pub axis: Option<AxisMechanics>,
}

impl Default for EmulatorConfig {
    fn default() -> Self {
        EmulatorConfig {
            serial: "TG-EMU-0001".to_string(),
            firmware: (1, 2, 0),
            watchdog_ms: 500,
            boot_ms: 50,
            reset_on_open: true,
            interlock_open: false,
            temperature_c: 31.25,
            corrupt_rate: 0.0,
            drop_rate: 0.0,
            delay_ms: 0,
            seed: 1,
            link: None,
            axis: Some(AxisMechanics::default()),
        }
    }
}

/// Something the emulator observed or did, in emulator time (ms since start).
#[derive(Debug, Clone, PartialEq)]
pub enum EmulatorEvent {
    /// The laser switched on or off.
    Laser {
        /// Emulator time, ms.
        t_ms: f64,
        /// State after the change.
        on: bool,
        /// Why.
        reason: Reason,
    },
    /// The camera trigger line fired.
    CameraTrigger {
        /// Emulator time, ms.
        t_ms: f64,
        /// Trigger count after this one.
        count: u32,
    },
    /// The interlock input changed.
    Interlock {
        /// Emulator time, ms.
        t_ms: f64,
        /// Open after the change.
        open: bool,
    },
    /// A host opened or closed the pty.
    Host {
        /// Emulator time, ms.
        t_ms: f64,
        /// Connected after the change.
        connected: bool,
    },
    /// The axis stopped abnormally (§11.4).
    AxisStop {
        /// Emulator time, ms.
        t_ms: f64,
        /// Why (`limit_high`, `interlock`, `watchdog`, ...).
        fault: &'static str,
        /// Step counter where it stopped.
        position_steps: i32,
    },
    /// The axis finished homing or a move, standing.
    AxisIdle {
        /// Emulator time, ms.
        t_ms: f64,
        /// Step counter, steps from home.
        position_steps: i32,
        /// Where the carriage really is, mm from the home switch.
        carriage_mm: f64,
    },
    /// A new pty was created (at start and after a simulated USB re-enumeration).
    Pty {
        /// Emulator time, ms.
        t_ms: f64,
        /// The pty slave path.
        path: PathBuf,
    },
}

impl EmulatorEvent {
    /// The event as one JSON line, e.g. `{"t_ms":12.3,"laser":"off","reason":"watchdog"}`.
    pub fn to_json(&self) -> String {
        let v = match self {
            EmulatorEvent::Laser { t_ms, on, reason } => serde_json::json!({
                "t_ms": round1(*t_ms), "laser": if *on { "on" } else { "off" }, "reason": reason.name()
            }),
            EmulatorEvent::CameraTrigger { t_ms, count } => {
                serde_json::json!({"t_ms": round1(*t_ms), "camera_trigger": count})
            }
            EmulatorEvent::Interlock { t_ms, open } => serde_json::json!({
                "t_ms": round1(*t_ms), "interlock": if *open { "open" } else { "closed" }
            }),
            EmulatorEvent::Host { t_ms, connected } => serde_json::json!({
                "t_ms": round1(*t_ms), "host": if *connected { "connected" } else { "disconnected" }
            }),
            EmulatorEvent::AxisStop {
                t_ms,
                fault,
                position_steps,
            } => serde_json::json!({
                "t_ms": round1(*t_ms), "axis": "stopped", "fault": fault, "position_steps": position_steps
            }),
            EmulatorEvent::AxisIdle {
                t_ms,
                position_steps,
                carriage_mm,
            } => serde_json::json!({
                "t_ms": round1(*t_ms), "axis": "idle", "position_steps": position_steps,
                "carriage_mm": (carriage_mm * 1e6).round() / 1e6
            }),
            EmulatorEvent::Pty { t_ms, path } => {
                serde_json::json!({"t_ms": round1(*t_ms), "pty": path.display().to_string()})
            }
        };
        v.to_string()
    }
}

fn round1(x: f64) -> f64 {
    (x * 10.0).round() / 10.0
}

/// A timed laser emission in progress (PULSE or TRIGGER strobe).
#[derive(Debug, Clone, Copy)]
struct Timed {
    ends_us: u64,
    reason: Reason,
}

/// The controller's state machine (§4, §5, §8), clocked by the caller in microseconds.
#[derive(Debug)]
pub struct ControllerCore {
    hello: HelloInfo,
    laser: bool,
    continuous: bool,
    timed: Option<Timed>,
    camera_line_due_us: Vec<u64>,
    power_permille: u16,
    interlock_open: bool,
    temperature_centi_c: i16,
    over_temperature: bool,
    diode_fault: bool,
    watchdog_tripped: bool,
    last_reason: Reason,
    rx_bad: u16,
    trigger_count: u32,
    reset_us: u64,
    last_rx_us: u64,
    memo: Option<(Frame, Frame)>,
    events: Vec<EmulatorEvent>,
    sink: Option<Sender<EmulatorEvent>>,
    axis: Option<AxisCore>,
}

fn ms(t_us: u64) -> f64 {
    t_us as f64 / 1000.0
}

impl ControllerCore {
    /// A controller just out of reset at time `now_us`.
    pub fn new(cfg: &EmulatorConfig, now_us: u64) -> ControllerCore {
        let temperature_centi_c = (cfg.temperature_c * 100.0).round() as i16;
        ControllerCore {
            hello: HelloInfo {
                protocol: PROTOCOL_VERSION,
                firmware: cfg.firmware,
                caps: match &cfg.axis {
                    Some(m) if m.encoder => caps::ALL | caps::AXIS | caps::ENCODER,
                    Some(_) => caps::ALL | caps::AXIS,
                    None => caps::ALL,
                },
                watchdog_ms: cfg.watchdog_ms,
                serial: cfg.serial.clone(),
            },
            laser: false,
            continuous: false,
            timed: None,
            camera_line_due_us: Vec::new(),
            power_permille: 1000,
            interlock_open: cfg.interlock_open,
            temperature_centi_c,
            over_temperature: temperature_centi_c >= OVER_TEMPERATURE_SET_CENTI_C,
            diode_fault: false,
            watchdog_tripped: false,
            last_reason: Reason::Boot,
            rx_bad: 0,
            trigger_count: 0,
            reset_us: now_us,
            last_rx_us: now_us,
            memo: None,
            events: Vec::new(),
            sink: None,
            axis: cfg.axis.clone().map(|m| AxisCore::new(m, now_us)),
        }
    }

    fn record_axis_stop(&mut self, now_us: u64, ev: AxisEvent) {
        self.record(EmulatorEvent::AxisStop {
            t_ms: ms(now_us),
            fault: ev.fault.name(),
            position_steps: ev.position_steps,
        });
    }

    /// The axis's AXIS STATUS fields, if an axis is fitted.
    pub fn axis_report(&self) -> Option<AxisReport> {
        self.axis.as_ref().map(AxisCore::report)
    }

    /// Ground truth: where the carriage really is, mm from the home switch.
    pub fn axis_carriage_mm(&self) -> Option<f64> {
        self.axis.as_ref().map(|a| a.phys.carriage_mm())
    }

    /// The next `n` steps the axis issues do not move the motor.
    pub fn axis_miss_steps(&mut self, n: u32) {
        if let Some(a) = self.axis.as_mut() {
            a.phys.miss_steps(n);
        }
    }

    /// Sends every later event to `sink` at the moment it happens (while the state changes), instead
    /// of keeping it for [`ControllerCore::take_events`].
    pub fn set_sink(&mut self, sink: Sender<EmulatorEvent>) {
        self.sink = Some(sink);
    }

    fn record(&mut self, e: EmulatorEvent) {
        match &self.sink {
            Some(tx) => {
                let _ = tx.send(e);
            }
            None => self.events.push(e),
        }
    }

    /// Resets the controller (§8 "Reset"): laser off, power 1000, reason BOOT; returns the banner.
    pub fn reset(&mut self, now_us: u64) -> Frame {
        if self.laser {
            self.set_laser(now_us, false, Reason::Boot);
        }
        self.continuous = false;
        self.timed = None;
        self.camera_line_due_us.clear();
        self.power_permille = 1000;
        self.watchdog_tripped = false;
        self.last_reason = Reason::Boot;
        self.rx_bad = 0;
        self.trigger_count = 0;
        self.reset_us = now_us;
        self.last_rx_us = now_us;
        self.memo = None;
        // The carriage stays where it is; the board forgets its position and configuration.
        if let Some(a) = self.axis.as_mut() {
            let mut mech = a.phys.mechanics().clone();
            mech.start_mm = a.phys.carriage_mm();
            *a = AxisCore::new(mech, now_us);
        }
        self.banner()
    }

    /// The HELLO banner frame (§6.1).
    pub fn banner(&self) -> Frame {
        Frame::new(
            SEQ_UNSOLICITED,
            super::protocol::kind::HELLO | RESPONSE_FLAG,
            self.hello.to_data(),
        )
    }

    /// Whether the laser is emitting.
    pub fn laser_on(&self) -> bool {
        self.laser
    }

    /// The fault word (§8).
    pub fn faults(&self) -> u16 {
        let mut f = 0;
        if self.interlock_open {
            f |= faults::INTERLOCK_OPEN;
        }
        if self.over_temperature {
            f |= faults::OVER_TEMPERATURE;
        }
        if self.watchdog_tripped {
            f |= faults::WATCHDOG_TRIPPED;
        }
        if self.diode_fault {
            f |= faults::DIODE_FAULT;
        }
        f
    }

    /// Bad frames counted since reset.
    pub fn rx_bad(&self) -> u16 {
        self.rx_bad
    }

    /// Triggers fired since reset.
    pub fn trigger_count(&self) -> u32 {
        self.trigger_count
    }

    /// Drains the events recorded since the last call.
    pub fn take_events(&mut self) -> Vec<EmulatorEvent> {
        std::mem::take(&mut self.events)
    }

    fn set_laser(&mut self, now_us: u64, on: bool, reason: Reason) {
        if self.laser != on {
            self.laser = on;
            self.record(EmulatorEvent::Laser {
                t_ms: ms(now_us),
                on,
                reason,
            });
        }
        self.last_reason = reason;
    }

    /// Switches the laser off for a safety reason (§8) and returns the EVENT frame (§6.2).
    fn safety_off(&mut self, now_us: u64, reason: Reason) -> Option<Frame> {
        let was_emitting = self.laser;
        self.continuous = false;
        self.timed = None;
        if !was_emitting {
            return None;
        }
        self.set_laser(now_us, false, reason);
        let ev = Event {
            laser_on: false,
            reason,
            faults: self.faults(),
        };
        Some(Frame::new(SEQ_UNSOLICITED, TYPE_EVENT, ev.to_data()))
    }

    /// Counts a bad frame (§3).
    pub fn on_bad_frame(&mut self) {
        self.rx_bad = self.rx_bad.saturating_add(1);
    }

    /// Opens or closes the interlock input; returns the EVENT frame if the laser went off.
    pub fn set_interlock_open(&mut self, now_us: u64, open: bool) -> Option<Frame> {
        if self.interlock_open == open {
            return None;
        }
        self.interlock_open = open;
        self.record(EmulatorEvent::Interlock {
            t_ms: ms(now_us),
            open,
        });
        if open {
            // The axis stops at once too; its AXIS EVENT goes out with the next tick.
            if let Some(a) = self.axis.as_mut() {
                a.advance_clock(now_us);
                a.fault_stop(AxisFault::Interlock);
            }
            self.safety_off(now_us, Reason::Interlock)
        } else {
            None
        }
    }

    /// Sets the diode temperature; returns the EVENT frame if the laser went off (§8).
    pub fn set_temperature_centi_c(&mut self, now_us: u64, t: i16) -> Option<Frame> {
        self.temperature_centi_c = t;
        if t >= OVER_TEMPERATURE_SET_CENTI_C {
            self.over_temperature = true;
        } else if t < OVER_TEMPERATURE_CLEAR_CENTI_C {
            self.over_temperature = false;
        }
        if self.over_temperature {
            self.safety_off(now_us, Reason::Fault)
        } else {
            None
        }
    }

    /// Sets or clears the diode fault input; returns the EVENT frame if the laser went off.
    pub fn set_diode_fault(&mut self, now_us: u64, fault: bool) -> Option<Frame> {
        self.diode_fault = fault;
        if fault {
            self.safety_off(now_us, Reason::Fault)
        } else {
            None
        }
    }

    /// Advances time: watchdog (§8), ends of pulses and strobes, camera line; returns EVENT frames.
    pub fn tick(&mut self, now_us: u64) -> Vec<Frame> {
        let mut out = Vec::new();
        let starved =
            now_us.saturating_sub(self.last_rx_us) > u64::from(self.hello.watchdog_ms) * 1000;
        if self.continuous && starved {
            self.watchdog_tripped = true;
            out.extend(self.safety_off(now_us, Reason::Watchdog));
        }
        // §11.5: the watchdog and the interlock stop the axis too.
        let interlock_open = self.interlock_open;
        let mut axis_events = Vec::new();
        let mut idle = None;
        if let Some(a) = self.axis.as_mut() {
            axis_events.extend(a.tick(now_us, interlock_open, starved));
            idle = a.take_idle();
        }
        for ev in axis_events {
            self.record_axis_stop(now_us, ev);
            out.push(Frame::new(SEQ_UNSOLICITED, TYPE_AXIS_EVENT, ev.to_data()));
        }
        if let Some((position_steps, carriage_mm)) = idle {
            self.record(EmulatorEvent::AxisIdle {
                t_ms: ms(now_us),
                position_steps,
                carriage_mm,
            });
        }
        if let Some(t) = self.timed {
            if now_us >= t.ends_us {
                self.timed = None;
                if !self.continuous {
                    self.set_laser(now_us, false, t.reason);
                }
            }
        }
        let due: Vec<u64> = self
            .camera_line_due_us
            .iter()
            .copied()
            .filter(|&d| d <= now_us)
            .collect();
        if !due.is_empty() {
            self.camera_line_due_us.retain(|&d| d > now_us);
            for _ in due {
                self.record(EmulatorEvent::CameraTrigger {
                    t_ms: ms(now_us),
                    count: self.trigger_count,
                });
            }
        }
        out
    }

    fn refusal(&self, strobe: bool) -> Option<StatusCode> {
        if !strobe {
            return None;
        }
        if self.interlock_open {
            Some(StatusCode::InterlockOpen)
        } else if self.over_temperature || self.diode_fault {
            Some(StatusCode::Fault)
        } else {
            None
        }
    }

    /// Handles one good frame from the host (§4); returns the response, if one is due.
    pub fn handle(&mut self, now_us: u64, frame: &Frame) -> Option<Frame> {
        if frame.seq == SEQ_UNSOLICITED || frame.kind & RESPONSE_FLAG != 0 {
            return None;
        }
        self.last_rx_us = now_us;
        // §4 duplicate suppression: only PULSE and TRIGGER are remembered; a retry is the identical
        // frame with nothing in between, so any other request forgets the memory.
        let remembered = matches!(
            frame.kind,
            super::protocol::kind::PULSE | super::protocol::kind::TRIGGER
        );
        match self.memo.take() {
            Some((req, resp)) if req == *frame => {
                self.memo = Some((req, resp.clone()));
                return Some(resp);
            }
            _ => {}
        }
        let kind = frame.kind | RESPONSE_FLAG;
        let data = match Request::from_frame(frame) {
            Err(code) => {
                let mut d = vec![code.code()];
                if frame.kind == super::protocol::kind::LASER {
                    d.push(u8::from(self.laser));
                }
                d
            }
            Ok(req) => self.execute(now_us, req),
        };
        let resp = Frame::new(frame.seq, kind, data);
        if remembered {
            self.memo = Some((frame.clone(), resp.clone()));
        }
        Some(resp)
    }

    fn execute(&mut self, now_us: u64, req: Request) -> Vec<u8> {
        let ok = StatusCode::Ok.code();
        match req {
            Request::Hello => self.hello.to_data(),
            Request::Laser(false) => {
                self.continuous = false;
                self.timed = None;
                self.set_laser(now_us, false, Reason::Command);
                vec![ok, 0]
            }
            Request::Laser(true) => match self.refusal(true) {
                Some(code) => vec![code.code(), u8::from(self.laser)],
                None => {
                    self.continuous = true;
                    self.timed = None;
                    self.watchdog_tripped = false;
                    self.set_laser(now_us, true, Reason::Command);
                    vec![ok, 1]
                }
            },
            Request::Power(p) => {
                if p > 1000 {
                    vec![StatusCode::BadArgument.code()]
                } else {
                    self.power_permille = p;
                    let mut d = vec![ok];
                    d.extend_from_slice(&p.to_le_bytes());
                    d
                }
            }
            Request::Pulse { duration_us } => {
                if duration_us == 0 || duration_us > MAX_DURATION_US {
                    vec![StatusCode::BadArgument.code()]
                } else if self.laser || self.timed.is_some() {
                    vec![StatusCode::BadState.code()]
                } else if let Some(code) = self.refusal(true) {
                    vec![code.code()]
                } else {
                    self.timed = Some(Timed {
                        ends_us: now_us + u64::from(duration_us),
                        reason: Reason::Pulse,
                    });
                    self.set_laser(now_us, true, Reason::Pulse);
                    vec![ok]
                }
            }
            Request::Trigger {
                delay_us,
                strobe_us,
            } => {
                if delay_us > MAX_DURATION_US || strobe_us > MAX_DURATION_US {
                    vec![StatusCode::BadArgument.code()]
                } else if self.timed.is_some() {
                    vec![StatusCode::BadState.code()]
                } else if let Some(code) = self.refusal(strobe_us > 0 && !self.continuous) {
                    vec![code.code()]
                } else {
                    self.trigger_count = self.trigger_count.wrapping_add(1);
                    if strobe_us > 0 && !self.continuous {
                        self.timed = Some(Timed {
                            ends_us: now_us + u64::from(strobe_us),
                            reason: Reason::Trigger,
                        });
                        self.set_laser(now_us, true, Reason::Trigger);
                    }
                    self.camera_line_due_us.push(now_us + u64::from(delay_us));
                    let mut d = vec![ok];
                    d.extend_from_slice(&self.trigger_count.to_le_bytes());
                    d
                }
            }
            Request::Status => StatusReport {
                laser_on: self.laser,
                interlock_open: self.interlock_open,
                temperature_centi_c: self.temperature_centi_c,
                faults: self.faults(),
                power_permille: self.power_permille,
                last_reason: self.last_reason,
                rx_bad: self.rx_bad,
                trigger_count: self.trigger_count,
                uptime_ms: (now_us.saturating_sub(self.reset_us) / 1000) as u32,
            }
            .to_data(),
            Request::Heartbeat => vec![ok, u8::from(self.laser)],
            Request::AxisStatus => match self.axis.as_ref() {
                Some(a) => a.report().to_data(),
                None => vec![StatusCode::NoAxis.code()],
            },
            Request::AxisHome => {
                let interlock = self.interlock_open;
                match self.axis.as_mut() {
                    Some(a) => vec![a.home(now_us, interlock).code()],
                    None => vec![StatusCode::NoAxis.code()],
                }
            }
            Request::AxisMove { target_steps } => {
                let interlock = self.interlock_open;
                match self.axis.as_mut() {
                    Some(a) => match a.move_to(now_us, target_steps, interlock) {
                        StatusCode::Ok => {
                            let mut d = vec![ok];
                            d.extend_from_slice(&target_steps.to_le_bytes());
                            d
                        }
                        code => vec![code.code()],
                    },
                    None => vec![StatusCode::NoAxis.code()],
                }
            }
            Request::AxisStop => match self.axis.as_mut() {
                Some(a) => {
                    a.stop(now_us);
                    vec![ok]
                }
                None => vec![StatusCode::NoAxis.code()],
            },
            Request::AxisConfig(c) => match self.axis.as_mut() {
                Some(a) => match a.configure(c) {
                    StatusCode::Ok => a.cfg.to_response(),
                    code => vec![code.code()],
                },
                None => vec![StatusCode::NoAxis.code()],
            },
            Request::AxisConfigGet => match self.axis.as_ref() {
                Some(a) => a.cfg.to_response(),
                None => vec![StatusCode::NoAxis.code()],
            },
        }
    }
}

/// Steps the encoder may disagree with the step counter before the axis stops with
/// POSITION_MISMATCH (§11.5).
pub const ENCODER_TOLERANCE_STEPS: i64 = 8;

/// Phases of the homing cycle (§11.5).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum HomePhase {
    /// Moving + off a closed home or low limit switch.
    Release,
    /// Moving - until the home switch closes.
    Seek,
    /// Back to the switch edge (position 0).
    Return,
}

/// The board's axis logic of §11 on top of the emulated mechanics.
#[derive(Debug)]
struct AxisCore {
    phys: AxisPhysics,
    cfg: AxisConfig,
    homed: bool,
    /// Raw counter at position 0.
    origin: i64,
    /// Motor steps at position 0 (the encoder's zero).
    enc_origin: i64,
    mode: AxisMode,
    fault: AxisFault,
    target_steps: i32,
    phase: Option<HomePhase>,
    last_us: u64,
    idle: Option<(i32, f64)>,
    events: Vec<AxisEvent>,
}

impl AxisCore {
    fn new(mech: AxisMechanics, now_us: u64) -> AxisCore {
        let mut cfg = AxisConfig::reference();
        cfg.step_pm = (mech.mm_per_step * 1e9).round() as u32;
        AxisCore {
            phys: AxisPhysics::new(mech),
            cfg,
            homed: false,
            origin: 0,
            enc_origin: 0,
            mode: AxisMode::NotHomed,
            fault: AxisFault::None,
            target_steps: 0,
            phase: None,
            last_us: now_us,
            idle: None,
            events: Vec::new(),
        }
    }

    fn position(&self) -> i64 {
        self.phys.counter() - self.origin
    }

    fn report(&self) -> AxisReport {
        let sw = self.phys.switches();
        let mut flags = 0;
        if self.homed {
            flags |= axis_flags::HOMED;
        }
        if sw.home {
            flags |= axis_flags::HOME_SWITCH;
        }
        if sw.limit_low {
            flags |= axis_flags::LIMIT_LOW;
        }
        if sw.limit_high {
            flags |= axis_flags::LIMIT_HIGH;
        }
        let encoder = if self.phys.mechanics().encoder {
            self.phys.motor_steps() - self.enc_origin
        } else {
            self.position()
        };
        AxisReport {
            mode: self.mode,
            flags,
            fault: self.fault,
            position_steps: clamp_i32(self.position()),
            target_steps: self.target_steps,
            encoder_steps: clamp_i32(encoder),
        }
    }

    fn busy(&self) -> bool {
        matches!(
            self.mode,
            AxisMode::Homing | AxisMode::Moving | AxisMode::Stopping
        )
    }

    fn home(&mut self, now_us: u64, interlock_open: bool) -> StatusCode {
        self.advance_clock(now_us);
        if interlock_open {
            return StatusCode::InterlockOpen;
        }
        if self.mode == AxisMode::Homing {
            // A retry, or a second HOME: the cycle under way goes on.
            return StatusCode::Ok;
        }
        if self.busy() {
            return StatusCode::BadState;
        }
        self.homed = false;
        self.mode = AxisMode::Homing;
        let sw = self.phys.switches();
        if sw.home || sw.limit_low {
            self.phase = Some(HomePhase::Release);
            let span = self.span();
            self.go(self.phys.counter() as f64 + span, self.cfg.home_speed_sps);
        } else {
            self.start_seek();
        }
        StatusCode::Ok
    }

    /// Steps the homing cycle may travel looking for a switch: 1.5 times the soft range.
    fn span(&self) -> f64 {
        1.5 * (f64::from(self.cfg.soft_max_steps) - f64::from(self.cfg.soft_min_steps)).abs()
            + 1000.0
    }

    fn start_seek(&mut self) {
        self.phase = Some(HomePhase::Seek);
        let span = self.span();
        self.go(self.phys.counter() as f64 - span, self.cfg.home_speed_sps);
    }

    fn go(&mut self, raw_target: f64, speed: u32) {
        self.phys
            .go_to(raw_target, f64::from(speed), f64::from(self.cfg.accel_sps2));
    }

    fn move_to(&mut self, now_us: u64, target: i32, interlock_open: bool) -> StatusCode {
        self.advance_clock(now_us);
        if self.mode == AxisMode::Homing {
            return StatusCode::BadState;
        }
        if interlock_open {
            return StatusCode::InterlockOpen;
        }
        if !self.homed {
            return StatusCode::NotHomed;
        }
        if target < self.cfg.soft_min_steps || target > self.cfg.soft_max_steps {
            return StatusCode::SoftLimit;
        }
        self.target_steps = target;
        self.mode = AxisMode::Moving;
        self.go((self.origin + i64::from(target)) as f64, self.cfg.speed_sps);
        StatusCode::Ok
    }

    fn stop(&mut self, now_us: u64) {
        self.advance_clock(now_us);
        if self.mode == AxisMode::Homing {
            // A homing cycle cut short leaves the axis without a position.
            self.homed = false;
            self.phase = None;
        }
        if self.busy() {
            self.phys.decelerate();
            self.mode = AxisMode::Stopping;
        }
    }

    fn configure(&mut self, c: AxisConfig) -> StatusCode {
        if self.busy() {
            return StatusCode::BadState;
        }
        if c.check(self.phys.mechanics().max_rate_sps).is_err() {
            return StatusCode::BadArgument;
        }
        self.cfg = c;
        StatusCode::Ok
    }

    /// An abrupt stop for a fault: the position is lost, an AXIS EVENT is due. Nothing happens
    /// to an axis standing still, except for a position mismatch (its position is wrong anyway).
    fn fault_stop(&mut self, fault: AxisFault) {
        if !self.phys.moving() && !self.busy() && fault != AxisFault::PositionMismatch {
            return;
        }
        self.phys.halt();
        self.homed = false;
        self.phase = None;
        self.mode = AxisMode::NotHomed;
        self.fault = fault;
        self.events.push(AxisEvent {
            fault,
            position_steps: clamp_i32(self.position()),
        });
    }

    /// Advances the mechanics to `now_us` in slices of 0.25 ms, running the axis logic after
    /// each (as the firmware checks its switches every step); abnormal stops go to `events`.
    fn advance_clock(&mut self, now_us: u64) {
        let dt = now_us.saturating_sub(self.last_us) as f64 * 1e-6;
        self.last_us = now_us;
        let mut left = dt;
        while left > 0.0 {
            let step = left.min(0.000_25);
            self.phys.advance(step);
            left -= step;
            self.logic();
        }
    }

    fn take_idle(&mut self) -> Option<(i32, f64)> {
        self.idle.take()
    }

    /// Advances to `now_us`, applies the interlock and watchdog stops; returns the AXIS EVENTs
    /// of abnormal stops since the last call.
    fn tick(&mut self, now_us: u64, interlock_open: bool, starved: bool) -> Vec<AxisEvent> {
        self.advance_clock(now_us);
        if self.phys.moving() || self.busy() {
            if interlock_open {
                self.fault_stop(AxisFault::Interlock);
            } else if starved {
                self.fault_stop(AxisFault::Watchdog);
            }
        }
        std::mem::take(&mut self.events)
    }

    /// The homing cycle, hard limits, the encoder check and the end of moves.
    fn logic(&mut self) {
        let sw = self.phys.switches();
        if self.phys.mechanics().encoder && self.homed {
            let enc = self.phys.motor_steps() - self.enc_origin;
            if (enc - self.position()).abs() > ENCODER_TOLERANCE_STEPS {
                self.fault_stop(AxisFault::PositionMismatch);
                return;
            }
        }
        match (self.mode, self.phase) {
            (AxisMode::Homing, Some(HomePhase::Release)) => {
                if sw.limit_high {
                    self.fault_stop(AxisFault::HomeFailed);
                } else if !sw.home && !sw.limit_low {
                    self.start_seek();
                } else if !self.phys.moving() {
                    self.fault_stop(AxisFault::HomeFailed);
                }
            }
            (AxisMode::Homing, Some(HomePhase::Seek)) => {
                if sw.home {
                    self.origin = self.phys.counter();
                    self.enc_origin = self.phys.motor_steps();
                    self.phase = Some(HomePhase::Return);
                    self.go(self.origin as f64, self.cfg.home_speed_sps);
                } else if sw.limit_low || !self.phys.moving() {
                    self.fault_stop(AxisFault::HomeFailed);
                }
            }
            (AxisMode::Homing, _) if !self.phys.moving() => {
                self.phase = None;
                self.homed = true;
                self.fault = AxisFault::None;
                self.target_steps = 0;
                self.mode = AxisMode::Idle;
                self.idle = Some((clamp_i32(self.position()), self.phys.carriage_mm()));
            }
            (AxisMode::Moving | AxisMode::Stopping, _) => {
                if sw.limit_low || sw.limit_high {
                    let f = if sw.limit_low {
                        AxisFault::LimitLow
                    } else {
                        AxisFault::LimitHigh
                    };
                    self.fault_stop(f);
                } else if !self.phys.moving() {
                    self.mode = if self.homed {
                        AxisMode::Idle
                    } else {
                        AxisMode::NotHomed
                    };
                    self.idle = Some((clamp_i32(self.position()), self.phys.carriage_mm()));
                }
            }
            _ => {}
        }
    }
}

fn clamp_i32(v: i64) -> i32 {
    v.clamp(i64::from(i32::MIN), i64::from(i32::MAX)) as i32
}

/// Why the emulator could not start or keep running.
#[derive(Debug, Error)]
pub enum EmulatorError {
    /// The pseudo-terminal could not be created.
    #[error("laser emulator: cannot create a pseudo-terminal ({step}): {source}")]
    Pty {
        /// Which call failed.
        step: &'static str,
        /// The OS error.
        source: nix::Error,
    },
    /// The --link symlink could not be created.
    #[error("laser emulator: cannot create symlink {link} -> {target}: {source}")]
    Link {
        /// The symlink path.
        link: PathBuf,
        /// The pty it should point at.
        target: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The runner thread could not be spawned.
    #[error("laser emulator: cannot spawn its thread: {0}")]
    Thread(std::io::Error),
}

/// A pseudo-terminal in raw mode, master side non-blocking (also serves the GRBL emulator).
pub(crate) struct Pty {
    /// The master side the emulator reads and writes.
    pub(crate) master: PtyMaster,
    /// The slave path a host opens.
    pub(crate) path: PathBuf,
}

/// Creates a raw-mode pty whose master is non-blocking.
pub(crate) fn make_pty() -> Result<Pty, EmulatorError> {
    let pty_err = |step| move |source| EmulatorError::Pty { step, source };
    let master = posix_openpt(OFlag::O_RDWR | OFlag::O_NOCTTY).map_err(pty_err("posix_openpt"))?;
    grantpt(&master).map_err(pty_err("grantpt"))?;
    unlockpt(&master).map_err(pty_err("unlockpt"))?;
    let path = PathBuf::from(ptsname_r(&master).map_err(pty_err("ptsname_r"))?);
    // Raw mode on the slave so the line discipline never echoes or translates bytes, even before
    // the host sets its own termios. The settings stay with the pty while the master is open.
    let slave = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .open(&path)
        .map_err(|e| EmulatorError::Pty {
            step: "open slave",
            source: nix::Error::from_i32(e.raw_os_error().unwrap_or(libc_eio())),
        })?;
    let mut t = tcgetattr(slave.as_raw_fd()).map_err(pty_err("tcgetattr"))?;
    cfmakeraw(&mut t);
    tcsetattr(slave.as_raw_fd(), SetArg::TCSANOW, &t).map_err(pty_err("tcsetattr"))?;
    drop(slave);
    fcntl(master.as_raw_fd(), FcntlArg::F_SETFL(OFlag::O_NONBLOCK))
        .map_err(pty_err("fcntl O_NONBLOCK"))?;
    Ok(Pty { master, path })
}

fn libc_eio() -> i32 {
    nix::errno::Errno::EIO as i32
}

/// Creates or atomically replaces the symlink `link` -> `target`.
pub(crate) fn update_link(link: &Path, target: &Path) -> Result<(), EmulatorError> {
    let err = |source| EmulatorError::Link {
        link: link.to_path_buf(),
        target: target.to_path_buf(),
        source,
    };
    // Atomic replace: make the new link beside it, then rename over the old one.
    let tmp = link.with_extension("tg-new-link");
    let _ = std::fs::remove_file(&tmp);
    std::os::unix::fs::symlink(target, &tmp).map_err(err)?;
    std::fs::rename(&tmp, link).map_err(err)
}

struct Shared {
    core: Mutex<ControllerCore>,
    pending_events: Mutex<Vec<Frame>>,
    stop: AtomicBool,
    reenumerate: AtomicBool,
    pty_path: Mutex<PathBuf>,
    start: Instant,
}

impl Shared {
    fn now_us(&self) -> u64 {
        self.start.elapsed().as_micros() as u64
    }

    fn core(&self) -> MutexGuard<'_, ControllerCore> {
        // A poisoned lock only means a panic elsewhere mid-update; the state itself stays usable.
        self.core.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// A running emulated controller on its own pseudo-terminal (a thread of this process).
pub struct Emulator {
    shared: Arc<Shared>,
    link: Option<PathBuf>,
    events: Receiver<EmulatorEvent>,
    thread: Option<JoinHandle<()>>,
}

impl Emulator {
    /// Creates a pty (and the `link` symlink), and starts serving the controller on it.
    pub fn start(cfg: EmulatorConfig) -> Result<Emulator, EmulatorError> {
        let pty = make_pty()?;
        if let Some(link) = &cfg.link {
            update_link(link, &pty.path)?;
        }
        let start = Instant::now();
        let shared = Arc::new(Shared {
            core: Mutex::new(ControllerCore::new(&cfg, 0)),
            pending_events: Mutex::new(Vec::new()),
            stop: AtomicBool::new(false),
            reenumerate: AtomicBool::new(false),
            pty_path: Mutex::new(pty.path.clone()),
            start,
        });
        let (tx, rx) = crossbeam_channel::unbounded();
        let _ = tx.send(EmulatorEvent::Pty {
            t_ms: 0.0,
            path: pty.path.clone(),
        });
        // Events go out under the state lock, so whoever sees a state change finds its event.
        shared.core().set_sink(tx.clone());
        let link = cfg.link.clone();
        let sh = shared.clone();
        let thread = std::thread::Builder::new()
            .name("laser-emulator".into())
            .spawn(move || {
                // A microcontroller is never descheduled: ask for SCHED_FIFO where permitted,
                // so a loaded host machine does not make the emulated watchdog trip.
                let _ = crate::base::par::make_realtime(None, Some(EMULATOR_FIFO_PRIORITY));
                Runner::new(cfg, sh, tx, pty).run()
            })
            .map_err(EmulatorError::Thread)?;
        Ok(Emulator {
            shared,
            link,
            events: rx,
            thread: Some(thread),
        })
    }

    /// The path a host should open: the symlink if one was asked for, else the pty itself.
    pub fn port_path(&self) -> PathBuf {
        self.link.clone().unwrap_or_else(|| self.pty_path())
    }

    /// The current pty slave path.
    pub fn pty_path(&self) -> PathBuf {
        self.shared
            .pty_path
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    /// Events (laser changes, triggers, host connects) in the order they happened.
    pub fn events(&self) -> &Receiver<EmulatorEvent> {
        &self.events
    }

    /// Ground truth: is the emulated laser emitting?
    pub fn laser_on(&self) -> bool {
        self.shared.core().laser_on()
    }

    /// Ground truth: triggers fired since the last reset.
    pub fn trigger_count(&self) -> u32 {
        self.shared.core().trigger_count()
    }

    /// Ground truth: bad frames received since the last reset.
    pub fn rx_bad(&self) -> u16 {
        self.shared.core().rx_bad()
    }

    /// Opens or closes the interlock input.
    pub fn set_interlock_open(&self, open: bool) {
        let now = self.shared.now_us();
        let ev = self.shared.core().set_interlock_open(now, open);
        self.push_event_frame(ev);
    }

    /// The axis's AXIS STATUS fields (None without an axis).
    pub fn axis_report(&self) -> Option<AxisReport> {
        self.shared.core().axis_report()
    }

    /// Ground truth: where the carriage really is, mm from the home switch.
    pub fn axis_carriage_mm(&self) -> Option<f64> {
        self.shared.core().axis_carriage_mm()
    }

    /// The next `n` steps the axis issues do not move the motor (a stall).
    pub fn axis_miss_steps(&self, n: u32) {
        self.shared.core().axis_miss_steps(n);
    }

    /// Sets the diode temperature in °C.
    pub fn set_temperature_c(&self, t_c: f64) {
        let now = self.shared.now_us();
        let ev = self
            .shared
            .core()
            .set_temperature_centi_c(now, (t_c * 100.0).round() as i16);
        self.push_event_frame(ev);
    }

    fn push_event_frame(&self, ev: Option<Frame>) {
        if let Some(f) = ev {
            self.shared
                .pending_events
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .push(f);
        }
    }

    /// Simulates a USB re-enumeration: the pty disappears, a new one appears (the link is moved to
    /// it) and the controller powers up again (laser off).
    pub fn reenumerate(&self) {
        self.shared.reenumerate.store(true, Ordering::SeqCst);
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

impl Drop for Emulator {
    fn drop(&mut self) {
        self.shutdown();
    }
}

struct Runner {
    cfg: EmulatorConfig,
    shared: Arc<Shared>,
    tx: Sender<EmulatorEvent>,
    pty: Option<Pty>,
    rng: ChaCha8Rng,
    decoder: FrameDecoder,
    connected: bool,
    booting_until_us: Option<u64>,
    outq: VecDeque<(u64, Vec<u8>)>,
}

impl Runner {
    fn new(cfg: EmulatorConfig, shared: Arc<Shared>, tx: Sender<EmulatorEvent>, pty: Pty) -> Self {
        let rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        Runner {
            cfg,
            shared,
            tx,
            pty: Some(pty),
            rng,
            decoder: FrameDecoder::new(),
            connected: false,
            booting_until_us: None,
            outq: VecDeque::new(),
        }
    }

    fn corrupt(&mut self, bytes: &mut [u8]) {
        if self.cfg.corrupt_rate <= 0.0 {
            return;
        }
        for b in bytes.iter_mut() {
            if self.rng.gen_bool(self.cfg.corrupt_rate.min(1.0)) {
                *b ^= self.rng.gen_range(1..=255u8);
            }
        }
    }

    fn queue(&mut self, now_us: u64, frame: &Frame, is_response: bool) {
        if is_response && self.cfg.drop_rate > 0.0 && self.rng.gen_bool(self.cfg.drop_rate.min(1.0))
        {
            return;
        }
        let due = if is_response {
            now_us + self.cfg.delay_ms * 1000
        } else {
            now_us
        };
        let mut bytes = frame.encode();
        self.corrupt(&mut bytes);
        self.outq.push_back((due, bytes));
    }

    fn emit_core_events(&mut self) {
        let evs = self.shared.core().take_events();
        for e in evs {
            let _ = self.tx.send(e);
        }
    }

    fn reset_core(&mut self, now_us: u64) {
        // The banner goes out when booting is over (see `step`).
        self.shared.core().reset(now_us);
        self.decoder.reset();
        self.outq.clear();
        self.booting_until_us = Some(now_us + self.cfg.boot_ms * 1000);
    }

    fn run(mut self) {
        let mut buf = [0u8; 512];
        while !self.shared.stop.load(Ordering::SeqCst) {
            let now = self.shared.now_us();
            if self.shared.reenumerate.swap(false, Ordering::SeqCst) {
                self.do_reenumerate(now);
                continue;
            }
            let Some(fd) = self.pty.as_ref().map(|p| p.master.as_raw_fd()) else {
                std::thread::sleep(Duration::from_millis(20));
                continue;
            };
            let mut fds = [PollFd::new(fd, PollFlags::POLLIN)];
            let _ = poll(&mut fds, 2);
            let revents = fds[0].revents().unwrap_or(PollFlags::empty());
            let hup = revents.contains(PollFlags::POLLHUP);
            let now = self.shared.now_us();
            if hup && self.connected {
                self.connected = false;
                let _ = self.tx.send(EmulatorEvent::Host {
                    t_ms: ms(now),
                    connected: false,
                });
            } else if !hup && !self.connected {
                self.connected = true;
                let _ = self.tx.send(EmulatorEvent::Host {
                    t_ms: ms(now),
                    connected: true,
                });
                if self.cfg.reset_on_open {
                    self.reset_core(now);
                }
            }
            if hup {
                // Nobody has the port open: the line is dead, bytes written now would be lost.
                std::thread::sleep(Duration::from_millis(3));
            } else if revents.contains(PollFlags::POLLIN) {
                let got = match self.pty.as_mut() {
                    Some(pty) => pty.master.read(&mut buf).ok(),
                    None => None,
                };
                if let Some(n) = got {
                    let mut bytes = buf[..n].to_vec();
                    self.corrupt(&mut bytes);
                    if self.booting_until_us.is_none() {
                        self.receive(now, &bytes);
                    }
                }
            }
            self.step(now);
            self.emit_core_events();
        }
        // Leaving: a controller that loses power switches the laser off.
        let now = self.shared.now_us();
        self.shared.core().reset(now);
        self.emit_core_events();
    }

    fn receive(&mut self, now: u64, bytes: &[u8]) {
        for r in self.decoder.feed(bytes) {
            match r {
                Ok(frame) => {
                    let resp = self.shared.core().handle(now, &frame);
                    if let Some(resp) = resp {
                        self.queue(now, &resp, true);
                    }
                }
                Err(_) => self.shared.core().on_bad_frame(),
            }
        }
    }

    fn step(&mut self, now: u64) {
        if let Some(until) = self.booting_until_us {
            if now >= until {
                self.booting_until_us = None;
                let banner = self.shared.core().banner();
                self.queue(now, &banner, false);
            }
        }
        let mut evs = self.shared.core().tick(now);
        evs.append(
            &mut self
                .shared
                .pending_events
                .lock()
                .unwrap_or_else(|p| p.into_inner()),
        );
        for e in evs {
            self.queue(now, &e, false);
        }
        if !self.connected {
            self.outq.clear();
            return;
        }
        while let Some((due, _)) = self.outq.front() {
            if *due > now {
                break;
            }
            let Some((_, bytes)) = self.outq.pop_front() else {
                break;
            };
            if let Some(pty) = self.pty.as_mut() {
                // A full pty buffer (host not reading) loses the bytes, like a UART would.
                let _ = pty.master.write(&bytes);
            }
        }
    }

    fn do_reenumerate(&mut self, now: u64) {
        // Unplug: the pty vanishes, the host's open port fails.
        self.pty = None;
        if self.connected {
            self.connected = false;
            let _ = self.tx.send(EmulatorEvent::Host {
                t_ms: ms(now),
                connected: false,
            });
        }
        {
            let mut core = self.shared.core();
            core.reset(now);
        }
        self.emit_core_events();
        std::thread::sleep(Duration::from_millis(100));
        match make_pty() {
            Ok(pty) => {
                if let Some(link) = &self.cfg.link {
                    if let Err(e) = update_link(link, &pty.path) {
                        tracing::warn!("laser emulator: {e}");
                    }
                }
                *self
                    .shared
                    .pty_path
                    .lock()
                    .unwrap_or_else(|p| p.into_inner()) = pty.path.clone();
                let _ = self.tx.send(EmulatorEvent::Pty {
                    t_ms: ms(self.shared.now_us()),
                    path: pty.path.clone(),
                });
                self.pty = Some(pty);
            }
            Err(e) => tracing::error!("laser emulator: {e}"),
        }
    }
}
