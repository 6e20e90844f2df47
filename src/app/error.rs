//! The app layer's error type: the rooms' typed errors, with the context a user needs to act.

use crate::app::ring::RingError;
use crate::base::calibration::CalibFileError;
use crate::base::rig::RigError;
use crate::capture::CaptureError;
use crate::sim::SimError;
use crate::thread::spec::ThreadSpecError;
use crate::vision::pipeline::{FrameError, PipelineError};

/// Why a workflow of the app layer failed.
#[derive(Debug, thiserror::Error)]
pub enum AppError {
    /// A rig file could not be read or checked.
    #[error(transparent)]
    Rig(#[from] RigError),
    /// A calibration file could not be read or written.
    #[error(transparent)]
    CalibFile(#[from] CalibFileError),
    /// A capture (manifest, frame, truth) could not be read or written.
    #[error(transparent)]
    Capture(#[from] CaptureError),
    /// The measurement pipeline could not be built.
    #[error("{0}")]
    Pipeline(#[from] PipelineError),
    /// A frame could not be measured.
    #[error("{0}")]
    Frame(#[from] FrameError),
    /// A thread form or thread error is not valid.
    #[error(transparent)]
    Thread(#[from] ThreadSpecError),
    /// The digital twin could not be set up.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// The setting-ring workflow failed.
    #[error(transparent)]
    Ring(#[from] RingError),
    /// A rig could not be written as TOML.
    #[error("{0}")]
    Toml(#[from] toml::ser::Error),
    /// An option is not valid; the message names it.
    #[error("{0}")]
    Invalid(String),
    /// A file could not be read or written.
    #[error("{context}: {source}")]
    Io {
        /// What was being done, with the path.
        context: String,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// An error with what was being done when it happened.
    #[error("{context}: {source}")]
    In {
        /// What was being done.
        context: String,
        /// The cause.
        #[source]
        source: Box<AppError>,
    },
}

impl AppError {
    /// This error with what was being done when it happened.
    pub fn context(self, context: impl Into<String>) -> AppError {
        AppError::In {
            context: context.into(),
            source: Box::new(self),
        }
    }

    /// An error refusing to replace an existing file (`what` names it, e.g. "PLY file").
    pub fn exists(what: &str, path: &std::path::Path) -> AppError {
        let what = if what.is_empty() {
            String::new()
        } else {
            format!("{what} ")
        };
        AppError::Invalid(format!(
            "{what}{} exists: refusing to overwrite it (pass --force to replace it)",
            path.display()
        ))
    }
}

/// Adds what was being done to the error of a result.
pub trait Context<T> {
    /// The error, if any, with `f()` as what was being done.
    fn context_with<C: Into<String>>(self, f: impl FnOnce() -> C) -> Result<T, AppError>;
}

impl<T, E: Into<AppError>> Context<T> for Result<T, E> {
    fn context_with<C: Into<String>>(self, f: impl FnOnce() -> C) -> Result<T, AppError> {
        self.map_err(|e| e.into().context(f()))
    }
}
