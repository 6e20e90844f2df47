//! `calib faces`: the prism faces solved from a setting-ring capture (`app::ring`), written as a
//! new calibration, with the typed result the command prints.

use crate::app::error::{AppError, Context};
use crate::app::output::format_version;
use crate::app::ring::solve_capture;
use crate::base::Calibration;
use crate::calib::faces::{FaceResult, FaceSolveOptions, RingPoseResult};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Options of `calib faces`.
#[derive(Debug, Clone, PartialEq)]
pub struct FacesOptions {
    /// Capture directory of the setting ring (laser on).
    pub capture: PathBuf,
    /// Ring bore diameter, mm (None: the capture's manifest records it).
    pub diameter: Option<f64>,
    /// Calibration to start from (its stereo pair and probe frame are kept).
    pub calib: PathBuf,
    /// Output calibration file with the solved faces.
    pub out: PathBuf,
    /// Rig file (line width, bit depth); None: the rig the capture's manifest records.
    pub rig: Option<PathBuf>,
    /// Design tolerance of each face tilt (prior sigma), degrees.
    pub tilt_sigma_deg: f64,
    /// Design tolerance of each face position along its normal (prior sigma), mm.
    pub offset_sigma_mm: f64,
    /// Replace an existing output file.
    pub force: bool,
}

/// The result of `calib faces`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FacesReport {
    /// [`crate::app::output::OUTPUT_FORMAT_VERSION`].
    pub format_version: u32,
    /// Ring diameter used, mm.
    pub diameter_mm: f64,
    /// Frames used.
    pub frames: usize,
    /// Points used.
    pub points_used: usize,
    /// Points dropped as outliers.
    pub points_rejected: usize,
    /// RMS distance of the used points from the cylinder after the solve, mm.
    pub residual_rms_mm: f64,
    /// The same with the starting (design) faces, mm.
    pub start_residual_rms_mm: f64,
    /// Face-parameter directions the ring data do not determine (of 12).
    pub unobservable_directions: usize,
    /// Face-parameter directions held mainly by the design prior.
    pub prior_dominated_directions: usize,
    /// Faces 0..3.
    pub faces: Vec<FaceResult>,
    /// The ring pose per frame.
    pub rings: Vec<RingPoseResult>,
    /// The calibration file written.
    pub out: String,
}

/// Solves the prism faces from a ring capture and writes the calibration with them.
pub fn solve(o: &FacesOptions) -> Result<FacesReport, AppError> {
    if o.out.exists() && !o.force {
        return Err(AppError::exists("calibration file", &o.out));
    }
    let start = Calibration::load(&o.calib)?;
    let rig = match &o.rig {
        Some(p) => Some(crate::optics::load_rig(p)?),
        None => None,
    };
    let opts = FaceSolveOptions {
        tilt_sigma_deg: o.tilt_sigma_deg,
        offset_sigma_mm: o.offset_sigma_mm,
        ..FaceSolveOptions::default()
    };
    let command = format!(
        "threadgauge calib faces --capture {} --calib {} --out {}{}",
        o.capture.display(),
        o.calib.display(),
        o.out.display(),
        o.diameter
            .map(|d| format!(" --diameter {d}"))
            .unwrap_or_default()
    );
    let solved = solve_capture(
        &o.capture,
        &start,
        o.diameter,
        rig.as_ref(),
        &opts,
        &command,
    )
    .context_with(|| format!("solving prism faces from {}", o.capture.display()))?;
    solved.calibration.save(&o.out, o.force)?;
    let s = solved.solution;
    Ok(FacesReport {
        format_version: format_version(),
        diameter_mm: s.diameter_mm,
        frames: s.frames,
        points_used: s.points_used,
        points_rejected: s.points_rejected,
        residual_rms_mm: s.residual_rms_mm,
        start_residual_rms_mm: s.start_residual_rms_mm,
        unobservable_directions: s.unobservable_directions,
        prior_dominated_directions: s.prior_dominated_directions,
        faces: s.faces,
        rings: s.rings,
        out: o.out.display().to_string(),
    })
}
