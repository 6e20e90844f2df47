//! Calibration: the calibration model the pipeline reads ([`model`]), target definitions,
//! target detection, camera/stereo solvers and the dot-target accuracy check.
//! Owns src/calib/** only; reads optics/capture through their pub API, never their internals.

pub mod camera;
pub mod detect;
pub mod faces;
pub mod session;
pub mod stereo;
pub mod target;
pub mod verify;
pub mod workflow;

use std::path::PathBuf;

/// Errors of the calibration solvers and workflows.
#[derive(Debug, thiserror::Error)]
pub enum CalibError {
    /// Fewer usable views than the solver needs.
    #[error("too few usable views: found {found}, need at least {needed}")]
    TooFewViews {
        /// Usable views found.
        found: usize,
        /// Views needed.
        needed: usize,
    },
    /// The views do not constrain the model.
    #[error("degenerate calibration data: {0}")]
    Degenerate(String),
    /// Bad solver options.
    #[error("calibration options: {0}")]
    Options(String),
    /// A folder gave no usable images.
    #[error("{dir}: no usable images ({detail})")]
    NoUsableImages {
        /// The folder.
        dir: PathBuf,
        /// What was found instead.
        detail: String,
    },
    /// An image could not be read.
    #[error("image {path}: {message}")]
    Image {
        /// The image file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// A target definition is wrong.
    #[error(transparent)]
    Target(#[from] target::TargetError),
    /// A calibration file could not be read or written.
    #[error(transparent)]
    File(#[from] crate::base::CalibFileError),
}
