//! The project's controller board as a [`Stage`] (`tgc:PORT`): the stepper axis of hw/PROTOCOL.md
//! §11 (protocol 2), on the same serial link as the laser and the camera trigger. A scan builds
//! it from the [`LaserController`] it already holds ([`TgcStage::from_controller`]), so the port
//! is opened once; `tgc:PORT` alone opens the board for the stage only.

use super::{AxisState, Stage, StageBackend, StageError, StageInfo, StageStatus};
use crate::driver::laser::protocol::{
    AxisConfig, AxisFault, AxisMode, AxisReport, StatusCode, PROTOCOL_VERSION,
};
use crate::driver::laser::{LaserController, LaserError};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// How often a blocking home or move asks the board where the axis is.
const POLL: Duration = Duration::from_millis(10);

/// The board's stepper axis.
pub struct TgcStage {
    ctl: Arc<LaserController>,
    id: String,
    cfg: AxisConfig,
}

impl std::fmt::Debug for TgcStage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TgcStage")
            .field("id", &self.id)
            .field("cfg", &self.cfg)
            .finish()
    }
}

fn link(device: &str, e: LaserError) -> StageError {
    StageError::Link {
        device: device.to_string(),
        message: e.to_string(),
    }
}

impl TgcStage {
    /// Opens the board on `port` for the stage alone.
    pub fn open(port: &str) -> Result<TgcStage, StageError> {
        if port.is_empty() {
            return Err(StageError::Link {
                device: "tgc".into(),
                message: "no port given (expected tgc:PORT, e.g. tgc:/dev/threadgauge/laser)"
                    .into(),
            });
        }
        let ctl = LaserController::open(port).map_err(|e| link(&format!("tgc:{port}"), e))?;
        TgcStage::from_controller(Arc::new(ctl))
    }

    /// The stage of a board the caller already holds (the laser and trigger of the same scan).
    pub fn from_controller(ctl: Arc<LaserController>) -> Result<TgcStage, StageError> {
        let id = format!("tgc:{}", ctl.port_name());
        if !ctl.axis_fitted() {
            let what = match ctl.hello() {
                Some(h) if h.protocol < 2 => format!(
                    "the board speaks protocol {} (the axis needs protocol {PROTOCOL_VERSION}: \
                     update its firmware)",
                    h.protocol
                ),
                Some(h) => format!(
                    "the board reports no axis fitted (HELLO caps 0x{:04X} without bit 6)",
                    h.caps
                ),
                None => "the board did not answer HELLO".to_string(),
            };
            return Err(StageError::Link {
                device: id,
                message: what,
            });
        }
        let cfg = ctl.axis_config().map_err(|e| link(&id, e))?;
        Ok(TgcStage { ctl, id, cfg })
    }

    /// The controller this stage shares.
    pub fn controller(&self) -> &Arc<LaserController> {
        &self.ctl
    }

    /// The axis configuration in force (as the board last reported it).
    pub fn config(&self) -> AxisConfig {
        self.cfg
    }

    /// Sets the axis configuration (step size, soft limits, speeds); returns the one in force.
    pub fn set_config(&mut self, c: AxisConfig) -> Result<AxisConfig, StageError> {
        self.cfg = self
            .ctl
            .set_axis_config(c)
            .map_err(|e| match e.refused_status() {
                Some(StatusCode::BadArgument) => StageError::Link {
                    device: self.id.clone(),
                    message: format!(
                        "AXIS CONFIG refused: {}",
                        c.check(u32::MAX)
                            .err()
                            .unwrap_or("a value is above the board's limits")
                    ),
                },
                _ => link(&self.id, e),
            })?;
        Ok(self.cfg)
    }

    /// The raw AXIS STATUS (steps, encoder, switches).
    pub fn axis_report(&self) -> Result<AxisReport, StageError> {
        self.ctl.axis_status().map_err(|e| link(&self.id, e))
    }

    fn mm(&self, steps: i32) -> f64 {
        f64::from(steps) * self.cfg.mm_per_step()
    }

    fn to_status(&self, r: &AxisReport, interlock_open: bool) -> StageStatus {
        let state = match r.mode {
            AxisMode::Idle if interlock_open => AxisState::Interlock,
            AxisMode::Idle => AxisState::Idle,
            AxisMode::Homing => AxisState::Homing,
            AxisMode::Moving | AxisMode::Stopping => AxisState::Moving {
                target_mm: self.mm(r.target_steps),
            },
            AxisMode::NotHomed | AxisMode::Other(_) => fault_state(r.fault, interlock_open),
        };
        StageStatus {
            state,
            position_mm: r.homed().then(|| self.mm(r.position_steps)),
            soft_limits_mm: (
                self.mm(self.cfg.soft_min_steps),
                self.mm(self.cfg.soft_max_steps),
            ),
        }
    }

    fn read(&self) -> Result<(AxisReport, StageStatus), StageError> {
        let r = self.axis_report()?;
        let interlock = self
            .ctl
            .status()
            .map_err(|e| link(&self.id, e))?
            .interlock_open;
        let s = self.to_status(&r, interlock);
        Ok((r, s))
    }

    /// Polls until the axis stands; `what` names the operation for errors; `stop` set stops
    /// the axis.
    fn wait_standing(
        &mut self,
        what: &str,
        timeout: Duration,
        stop: &AtomicBool,
    ) -> Result<(AxisReport, StageStatus), StageError> {
        let deadline = Instant::now() + timeout;
        loop {
            if stop.load(Ordering::Relaxed) {
                let _ = self.ctl.axis_stop();
                return Err(StageError::Stopped {
                    device: self.id.clone(),
                    what: what.to_string(),
                });
            }
            let r = self.axis_report()?;
            if matches!(r.mode, AxisMode::Idle | AxisMode::NotHomed) {
                let interlock = self
                    .ctl
                    .status()
                    .map_err(|e| link(&self.id, e))?
                    .interlock_open;
                return Ok((r, self.to_status(&r, interlock)));
            }
            if Instant::now() >= deadline {
                let _ = self.ctl.axis_stop();
                return Err(StageError::Timeout {
                    device: self.id.clone(),
                    what: what.to_string(),
                    timeout,
                });
            }
            std::thread::sleep(POLL);
        }
    }

    fn refused(&self, target_mm: f64, e: LaserError) -> StageError {
        let (lo, hi) = (
            self.mm(self.cfg.soft_min_steps),
            self.mm(self.cfg.soft_max_steps),
        );
        let reason = match e.refused_status() {
            Some(StatusCode::NotHomed) => "not homed: home the stage first".to_string(),
            Some(StatusCode::SoftLimit) => {
                format!("outside the soft limits [{lo:.3}, {hi:.3}] mm")
            }
            Some(StatusCode::InterlockOpen) => "the interlock is open".to_string(),
            Some(StatusCode::BadState) => "the axis is homing".to_string(),
            _ => return link(&self.id, e),
        };
        StageError::Refused {
            device: self.id.clone(),
            target_mm,
            reason,
        }
    }
}

/// The stage state of an axis standing without a position, from its latched fault.
fn fault_state(fault: AxisFault, interlock_open: bool) -> AxisState {
    match fault {
        AxisFault::LimitLow => AxisState::Limit { end: "low".into() },
        AxisFault::LimitHigh => AxisState::Limit { end: "high".into() },
        AxisFault::Interlock | AxisFault::Watchdog => AxisState::Interlock,
        AxisFault::PositionMismatch => AxisState::Fault {
            reason: "position mismatch: the encoder disagrees with the step count (missed \
                     steps); home again"
                .into(),
        },
        AxisFault::HomeFailed => AxisState::Fault {
            reason: "homing failed: the home switch was not found".into(),
        },
        AxisFault::Other(c) => AxisState::Fault {
            reason: format!("controller fault code {c}"),
        },
        AxisFault::None if interlock_open => AxisState::Interlock,
        AxisFault::None => AxisState::NotHomed,
    }
}

impl Stage for TgcStage {
    fn info(&self) -> StageInfo {
        StageInfo {
            id: self.id.clone(),
            backend: "tgc".into(),
            firmware: self
                .ctl
                .hello()
                .map(|h| {
                    format!(
                        "threadgauge controller {} (protocol {}, serial {})",
                        h.firmware_string(),
                        h.protocol,
                        h.serial
                    )
                })
                .unwrap_or_default(),
            mm_per_step: self.cfg.mm_per_step(),
        }
    }

    fn home(&mut self, timeout: Duration) -> Result<StageStatus, StageError> {
        if let Err(e) = self.ctl.axis_home() {
            return Err(match e.refused_status() {
                Some(StatusCode::InterlockOpen) => StageError::Fault {
                    device: self.id.clone(),
                    state: AxisState::Interlock,
                },
                Some(StatusCode::BadState) => StageError::Link {
                    device: self.id.clone(),
                    message: "AXIS HOME refused: the axis is moving (stop it first)".into(),
                },
                _ => link(&self.id, e),
            });
        }
        let (r, s) = self.wait_standing("homing", timeout, &AtomicBool::new(false))?;
        if !r.homed() {
            return Err(StageError::Fault {
                device: self.id.clone(),
                state: s.state,
            });
        }
        Ok(s)
    }

    fn move_to_until(
        &mut self,
        target_mm: f64,
        timeout: Duration,
        stop: &AtomicBool,
    ) -> Result<StageStatus, StageError> {
        let steps = target_mm / self.cfg.mm_per_step();
        if !steps.is_finite() || steps.abs() > f64::from(i32::MAX) {
            return Err(StageError::Refused {
                device: self.id.clone(),
                target_mm,
                reason: "not a finite position within the step counter's range".into(),
            });
        }
        let steps = steps.round() as i32;
        self.ctl
            .axis_move(steps)
            .map_err(|e| self.refused(target_mm, e))?;
        let (r, s) = self.wait_standing(&format!("move to {target_mm:.3} mm"), timeout, stop)?;
        if !r.homed() {
            return Err(StageError::Fault {
                device: self.id.clone(),
                state: s.state,
            });
        }
        if r.position_steps != steps {
            return Err(StageError::Fault {
                device: self.id.clone(),
                state: AxisState::Fault {
                    reason: format!(
                        "stopped at {:.4} mm before reaching {target_mm:.4} mm (stopped by a command?)",
                        self.mm(r.position_steps)
                    ),
                },
            });
        }
        Ok(s)
    }

    fn status(&mut self) -> Result<StageStatus, StageError> {
        self.read().map(|(_, s)| s)
    }

    fn stop(&mut self) -> Result<(), StageError> {
        self.ctl.axis_stop().map_err(|e| link(&self.id, e))
    }
}

fn open_backend(rest: &str) -> Result<Box<dyn Stage>, StageError> {
    Ok(Box::new(TgcStage::open(rest)?))
}

/// The `tgc` backend for a [`super::StageRegistry`].
pub fn backend() -> StageBackend {
    StageBackend {
        prefix: "tgc",
        describe: "the threadgauge controller board's stepper axis, tgc:PORT (hw/PROTOCOL.md v2)",
        open: open_backend,
    }
}
