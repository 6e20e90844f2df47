//! The calibration model the measurement pipeline reads (docs/calibration-format.md): the
//! virtual stereo pair's intrinsics and distortion, their relative pose, the four prism face
//! mirror planes, and where the calibration came from.
//!
//! Conventions: pixel coordinates are full-sensor coordinates (u right, v down, pixel centres
//! at integers). The *stereo frame* is the left virtual camera's frame (x right, y down, z
//! forward). The relative pose follows OpenCV: a point `x_l` in the left camera's frame is
//! `R x_l + T` in the right camera's frame. "Left" and "right" are the paper's virtual
//! cameras O_l and O_r; O_r looks through the sensor half u < W/2.

use super::geom::{Plane, RigidTransform};
use super::lens::Intrinsics;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Current version of the calibration file format.
pub const CALIBRATION_FORMAT_VERSION: u32 = 1;

/// Errors from reading or writing a calibration file.
#[derive(Debug, thiserror::Error)]
pub enum CalibFileError {
    /// The file could not be read or written.
    #[error("calibration file {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The file is not a valid calibration.
    #[error("calibration file {path}: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong, naming the field.
        message: String,
    },
    /// Refused to overwrite an existing calibration.
    #[error(
        "calibration file {path} exists: refusing to overwrite it (pass --force to replace it)"
    )]
    Exists {
        /// The file.
        path: PathBuf,
    },
}

/// One virtual camera: the sensor columns it occupies and its intrinsics.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct VirtualCameraCalib {
    /// Sensor columns [start, end) of this camera's half.
    pub columns: [u32; 2],
    /// Intrinsics in full-sensor pixels.
    pub intrinsics: Intrinsics,
}

/// Where a calibration came from.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Provenance {
    /// "truth" (rendered by the twin), "solved" (from images) or "design" (rig file values).
    pub source: String,
    /// Calibration target used, if any.
    #[serde(default)]
    pub target: Option<String>,
    /// Images used in the solve.
    #[serde(default)]
    pub images: Vec<String>,
    /// Overall RMS reprojection error, pixels.
    #[serde(default)]
    pub rms_px: Option<f64>,
    /// Per-image RMS reprojection errors, pixels.
    #[serde(default)]
    pub per_image_rms_px: Vec<f64>,
    /// ISO 8601 date-time of the calibration.
    #[serde(default)]
    pub date: String,
    /// The command that made it.
    #[serde(default)]
    pub command: String,
    /// Free notes (for example "prism faces from design values: no ring capture").
    #[serde(default)]
    pub notes: Vec<String>,
}

/// The full calibration of one probe.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// File format version.
    pub format_version: u32,
    /// Sensor size [width, height] in pixels.
    pub image_size: [u32; 2],
    /// The paper's left virtual camera O_l.
    pub left: VirtualCameraCalib,
    /// The paper's right virtual camera O_r.
    pub right: VirtualCameraCalib,
    /// Right camera from left camera: x_r = R x_l + T (OpenCV convention).
    pub right_from_left: RigidTransform,
    /// Mirror planes of the four prism faces in the stereo (left camera) frame, face 0..3.
    pub prism_faces: [Plane; 4],
    /// Probe frame (paper's frame: Z along the probe axis) from the stereo frame.
    pub probe_from_left: RigidTransform,
    /// Where this calibration came from.
    pub provenance: Provenance,
}

impl Calibration {
    /// Stereo baseline |T|, mm.
    pub fn baseline_mm(&self) -> f64 {
        self.right_from_left.t().norm()
    }

    /// Reads a calibration file.
    pub fn load(path: &Path) -> Result<Calibration, CalibFileError> {
        let text = std::fs::read_to_string(path).map_err(|source| CalibFileError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let cal: Calibration = serde_json::from_str(&text).map_err(|e| {
            // A single-camera result (`calib solve --images DIR`) is a different file.
            let kind = serde_json::from_str::<serde_json::Value>(&text)
                .ok()
                .and_then(|v| v.get("kind").and_then(|k| k.as_str()).map(str::to_owned));
            let message = match kind.as_deref() {
                Some("camera") => "a single-camera calibration; this needs the probe's stereo \
                    calibration (calib solve --images CAPTURE --split-halves, or --left DIR \
                    --right DIR)"
                    .to_string(),
                _ => e.to_string(),
            };
            CalibFileError::Invalid {
                path: path.to_path_buf(),
                message,
            }
        })?;
        if cal.format_version != CALIBRATION_FORMAT_VERSION {
            return Err(CalibFileError::Invalid {
                path: path.to_path_buf(),
                message: format!(
                    "format_version {} is not supported (expected {})",
                    cal.format_version, CALIBRATION_FORMAT_VERSION
                ),
            });
        }
        Ok(cal)
    }

    /// Writes the calibration; refuses to replace an existing file unless `overwrite`.
    pub fn save(&self, path: &Path, overwrite: bool) -> Result<(), CalibFileError> {
        if path.exists() && !overwrite {
            return Err(CalibFileError::Exists {
                path: path.to_path_buf(),
            });
        }
        let text = serde_json::to_string_pretty(self).map_err(|e| CalibFileError::Invalid {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        super::fs::write_atomic(path, text.as_bytes()).map_err(|source| CalibFileError::Io {
            path: path.to_path_buf(),
            source,
        })
    }
}
