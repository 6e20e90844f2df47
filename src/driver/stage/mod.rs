//! The probe's motorised axial stage: one linear axis along the pipe axis. A [`Stage`] is homed,
//! moved to a travel position and asked where it is and what state it is in; backends are the
//! project's controller board (hw/PROTOCOL.md), a GRBL controller over serial, and the twin's
//! stage (registered from above, as the `sim` camera is).
//!
//! Positions are mm of travel from the home switch, positive into the pipe.

use std::sync::atomic::AtomicBool;
use std::time::Duration;

pub mod axis;
pub mod grbl;
pub mod grbl_emulator;
pub mod tgc;

/// Errors of a stage.
#[derive(Debug, thiserror::Error)]
pub enum StageError {
    /// The stage id names no backend.
    #[error("stage {id:?}: unknown stage (expected {expected})")]
    Unknown {
        /// The id given.
        id: String,
        /// What ids are accepted.
        expected: String,
    },
    /// The link to the controller failed (port, timeout, garbled replies).
    #[error("stage {device}: {message}")]
    Link {
        /// Port or device.
        device: String,
        /// What failed.
        message: String,
    },
    /// A move was asked outside the soft limits or before homing.
    #[error("stage {device}: move to {target_mm:.3} mm refused: {reason}")]
    Refused {
        /// Port or device.
        device: String,
        /// The target position, mm.
        target_mm: f64,
        /// Why (not homed, outside the soft limits, interlock open, fault latched).
        reason: String,
    },
    /// The axis stopped on a limit switch, an alarm or a fault; the position may be lost.
    #[error("stage {device}: {state}")]
    Fault {
        /// Port or device.
        device: String,
        /// The state that stopped it.
        state: AxisState,
    },
    /// A move or homing did not finish in time.
    #[error("stage {device}: {what} did not finish within {:.1} s", timeout.as_secs_f64())]
    Timeout {
        /// Port or device.
        device: String,
        /// What was waited for.
        what: String,
        /// How long was waited.
        timeout: Duration,
    },
    /// A stop request (a signal) ended a move before it finished; the axis was stopped.
    #[error("stage {device}: {what} stopped by a stop request")]
    Stopped {
        /// Port or device.
        device: String,
        /// What was under way.
        what: String,
    },
}

/// What the axis is doing.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "state", rename_all = "kebab-case")]
pub enum AxisState {
    /// Powered, not homed: the position is not known.
    NotHomed,
    /// Homed and standing still.
    Idle,
    /// Homing in progress.
    Homing,
    /// Moving to a target.
    Moving {
        /// The target, mm.
        target_mm: f64,
    },
    /// Stopped on a hard limit switch (the position is lost; home again).
    Limit {
        /// Which end: "low" (home side) or "high".
        end: String,
    },
    /// Stopped by the interlock or the controller's watchdog (laser and axis off).
    Interlock,
    /// A controller fault or alarm (GRBL ALARM:n, missed steps, driver fault).
    Fault {
        /// The controller's code or description.
        reason: String,
    },
}

impl std::fmt::Display for AxisState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            AxisState::NotHomed => write!(f, "not homed"),
            AxisState::Idle => write!(f, "idle"),
            AxisState::Homing => write!(f, "homing"),
            AxisState::Moving { target_mm } => write!(f, "moving to {target_mm:.3} mm"),
            AxisState::Limit { end } => write!(
                f,
                "stopped on the {end} limit switch (the position is lost: home again)"
            ),
            AxisState::Interlock => write!(f, "stopped: interlock open or watchdog expired"),
            AxisState::Fault { reason } => write!(f, "fault: {reason}"),
        }
    }
}

/// A snapshot of the axis.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StageStatus {
    /// What the axis is doing.
    pub state: AxisState,
    /// Position as the controller reports it, mm (None before homing).
    pub position_mm: Option<f64>,
    /// Soft limits of travel, mm.
    pub soft_limits_mm: (f64, f64),
}

/// Description of an opened stage.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StageInfo {
    /// The id it was opened with (`sim`, `tgc:/dev/ttyACM0`, `grbl:/dev/ttyUSB0`).
    pub id: String,
    /// Backend name.
    pub backend: String,
    /// Controller's firmware or model, where it says.
    pub firmware: String,
    /// Travel per motor step, mm (0 where the controller hides it).
    pub mm_per_step: f64,
}

/// A motorised linear axis.
pub trait Stage: Send {
    /// What this stage is.
    fn info(&self) -> StageInfo;
    /// Homes the axis on its home switch (blocking until done or `timeout`).
    fn home(&mut self, timeout: Duration) -> Result<StageStatus, StageError>;
    /// Moves to `target_mm` and waits until the axis stands still there (or `timeout`);
    /// returns the status after the move, with the reported position.
    fn move_to(&mut self, target_mm: f64, timeout: Duration) -> Result<StageStatus, StageError> {
        self.move_to_until(target_mm, timeout, &AtomicBool::new(false))
    }
    /// [`Stage::move_to`] that stops the axis and returns [`StageError::Stopped`] once `stop`
    /// is set (backends whose moves take no time only move).
    fn move_to_until(
        &mut self,
        target_mm: f64,
        timeout: Duration,
        stop: &AtomicBool,
    ) -> Result<StageStatus, StageError>;
    /// The axis's present state and position.
    fn status(&mut self) -> Result<StageStatus, StageError>;
    /// Stops the axis at once (feed hold / quick stop); safe to call in any state.
    fn stop(&mut self) -> Result<(), StageError>;
    /// Clears a latched alarm or fault (GRBL: soft reset and `$X`) so the stage can be homed
    /// again; the position stays unknown until it is. Backends whose homing clears their faults
    /// only report their status.
    fn unlock(&mut self) -> Result<StageStatus, StageError> {
        self.status()
    }
}

/// A stage backend the registry can open by id prefix.
pub struct StageBackend {
    /// Id prefix it answers to (`sim`, `tgc`, `grbl`).
    pub prefix: &'static str,
    /// One line on what it is, for `devices` and error messages.
    pub describe: &'static str,
    /// Opens the stage from the rest of the id (after `prefix:`; empty for a bare prefix).
    pub open: fn(&str) -> Result<Box<dyn Stage>, StageError>,
}

/// The stage backends known to the application (drivers' own, and the twin's registered from
/// above).
#[derive(Default)]
pub struct StageRegistry {
    backends: Vec<StageBackend>,
}

impl StageRegistry {
    /// An empty registry.
    pub fn new() -> StageRegistry {
        StageRegistry::default()
    }

    /// Adds a backend.
    pub fn register(&mut self, backend: StageBackend) {
        self.backends.push(backend);
    }

    /// Opens the stage `id` (`prefix` or `prefix:rest`).
    pub fn open(&self, id: &str) -> Result<Box<dyn Stage>, StageError> {
        let (prefix, rest) = id.split_once(':').unwrap_or((id, ""));
        match self.backends.iter().find(|b| b.prefix == prefix) {
            Some(b) => (b.open)(rest),
            None => Err(StageError::Unknown {
                id: id.into(),
                expected: self
                    .backends
                    .iter()
                    .map(|b| format!("{}[:...] ({})", b.prefix, b.describe))
                    .collect::<Vec<_>>()
                    .join(", "),
            }),
        }
    }
}
