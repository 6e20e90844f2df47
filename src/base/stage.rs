//! Where the probe's axial stage is: what was commanded and reported (recorded with every frame
//! of a scan), and the carriage's true pose (the twin's truth).

use serde::{Deserialize, Serialize};

/// The stage position of one frame of a scan, as the host knew it when the frame was exposed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StagePosition {
    /// Index of the scan position (0, 1, ...); frames at one position share it.
    pub index: u32,
    /// Position the stage was commanded to, mm of travel from home.
    pub commanded_mm: f64,
    /// Position the stage controller reported after the move, mm (steps times the lead, or
    /// the controller's own report); None where the controller gives none.
    #[serde(default)]
    pub reported_mm: Option<f64>,
}

/// The true pose of the carriage in the pipe frame (the twin's truth; a real rig never knows
/// it): where the probe really is when the stage reports a position.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct CarriagePose {
    /// True axial travel from home, mm (commanded travel plus backlash and step error).
    pub axial_mm: f64,
    /// Radial offset of the probe axis along pipe +X, mm (straightness, run-out).
    pub offset_x_mm: f64,
    /// Radial offset of the probe axis along pipe +Y, mm.
    pub offset_y_mm: f64,
    /// Tilt of the probe axis about pipe +X, degrees (wobble).
    pub tilt_x_deg: f64,
    /// Tilt of the probe axis about pipe +Y, degrees (wobble).
    pub tilt_y_deg: f64,
}
