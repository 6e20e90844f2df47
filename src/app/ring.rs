//! The setting-ring workflow: measure every laser-on frame of a ring capture with the pipeline,
//! map the profiles back to the virtual points the face solver observes, and solve the prism
//! faces (`calib::faces`).

use crate::base::rig::Rig;
use crate::base::{Calibration, FrameImage, LaserState, RigidTransform};
use crate::calib::faces::{
    apply_solution, solve_faces, FaceSolution, FaceSolveOptions, FacesError, RingObservation,
    SettingRingSpec,
};
use crate::capture::{Capture, CaptureError};
use crate::thread::params::ThreadNominal;
use crate::vision::pipeline::{Pipeline, PipelineError, PipelineOptions};
use nalgebra::Point3;
use std::path::{Path, PathBuf};

/// Errors of the setting-ring workflow.
#[derive(Debug, thiserror::Error)]
pub enum RingError {
    /// The capture could not be read.
    #[error(transparent)]
    Capture(#[from] CaptureError),
    /// The pipeline could not be built for this calibration and rig.
    #[error("{0}")]
    Pipeline(#[from] PipelineError),
    /// A frame could not be measured.
    #[error("capture {dir}, frame {seq}: {message}")]
    Frame {
        /// The capture directory.
        dir: PathBuf,
        /// Frame sequence number.
        seq: u64,
        /// What went wrong.
        message: String,
    },
    /// The ring diameter is missing.
    #[error("setting ring diameter: {0}")]
    Diameter(String),
    /// The rig the capture records is out of range or cannot image.
    #[error(transparent)]
    Rig(#[from] crate::base::rig::RigError),
    /// The capture names no rig and none was given.
    #[error("capture {dir}: the manifest records no rig; pass --rig")]
    NoRig {
        /// The capture directory.
        dir: PathBuf,
    },
    /// The face solve failed.
    #[error(transparent)]
    Faces(#[from] FacesError),
}

/// The ring profiles of one frame: measured with `pipeline` (built on the calibration whose
/// faces are being solved), then the probe-frame profiles mapped back to the virtual points
/// (inverse of probe_from_left, then the same face reflection: Eq. 1 is an involution).
pub fn observe_frame(
    pipeline: &mut Pipeline,
    image: &FrameImage,
    seq: u64,
) -> Result<RingObservation, String> {
    pipeline.measure_frame(image).map_err(|e| e.to_string())?;
    let cal = pipeline.calibration();
    let left_from_probe: RigidTransform = cal.probe_from_left.inverse();
    let points = std::array::from_fn(|k| {
        pipeline
            .profile(k as u8)
            .iter()
            .map(|p| {
                let real_left = left_from_probe.apply(&Point3::from(*p));
                cal.prism_faces[k].reflect_point(&real_left)
            })
            .collect()
    });
    Ok(RingObservation { seq, points })
}

/// A pipeline for ring frames: the calibration's regions within a band of +-3 mm about the
/// ring radius.
pub fn ring_pipeline(
    calib: &Calibration,
    rig: &Rig,
    diameter_mm: f64,
) -> Result<Pipeline, RingError> {
    let r = 0.5 * diameter_mm;
    let nominal = ThreadNominal::from_spec(crate::thread::spec::ThreadForm::Api10Rd.spec());
    let opts = PipelineOptions {
        radius_band_mm: Some((r - 3.0, r + 3.0)),
        ..PipelineOptions::default()
    };
    Ok(Pipeline::new(calib, rig, &nominal, opts)?)
}

/// What [`solve_capture`] read and found.
#[derive(Debug, Clone)]
pub struct CaptureSolve {
    /// The solution.
    pub solution: FaceSolution,
    /// The calibration with the solved faces.
    pub calibration: Calibration,
    /// Frames of the capture used (laser on).
    pub frames_read: usize,
}

/// Solves the faces from a setting-ring capture: diameter from `diameter_mm` or the manifest,
/// rig from `rig` or the manifest, every laser-on frame observed.
pub fn solve_capture(
    dir: &Path,
    start: &Calibration,
    diameter_mm: Option<f64>,
    rig: Option<&Rig>,
    opts: &FaceSolveOptions,
    command: &str,
) -> Result<CaptureSolve, RingError> {
    let cap = Capture::open(dir)?;
    let recorded = cap
        .manifest
        .target
        .as_deref()
        .and_then(SettingRingSpec::from_target_toml);
    let diameter = match (diameter_mm, recorded) {
        (Some(d), _) => d,
        (None, Some(r)) => r.diameter_mm,
        (None, None) => {
            return Err(RingError::Diameter(format!(
                "capture {} records no setting ring in its manifest; pass --diameter",
                dir.display()
            )))
        }
    };
    let rig = match (rig, cap.manifest.rig.as_ref()) {
        (Some(r), _) => r.clone(),
        (None, Some(r)) => {
            crate::app::inputs::check_recorded_rig(r, dir)?;
            r.nominal()
        }
        (None, None) => {
            return Err(RingError::NoRig {
                dir: dir.to_path_buf(),
            })
        }
    };
    let mut pipe = ring_pipeline(start, &rig, diameter)?;
    let mut obs = Vec::new();
    for rec in &cap.manifest.frames {
        if rec.laser == LaserState::Off {
            continue;
        }
        let img = cap.read_frame(rec)?;
        let o = observe_frame(&mut pipe, &img, rec.seq).map_err(|message| RingError::Frame {
            dir: dir.to_path_buf(),
            seq: rec.seq,
            message,
        })?;
        obs.push(o);
    }
    let solution = solve_faces(start, &obs, diameter, opts)?;
    let calibration = apply_solution(start, &solution, command);
    Ok(CaptureSolve {
        solution,
        calibration,
        frames_read: obs.len(),
    })
}
