//! The calibration workflows: a capture session (views kept as they add coverage, from any
//! camera or the twin), the camera and stereo solves with their calibration files, and the
//! dot-target accuracy check; each returns a typed report.

use crate::app::laser::{EmulatorWiring, LaserSession, LaserSessionError};
use crate::app::output::OUTPUT_FORMAT_VERSION;
use crate::app::rig::enable_fake;
use crate::base::rig::Rig;
use crate::base::{Calibration, FrameImage, Intrinsics, LaserState, Provenance, RigidTransform};
use crate::calib::camera::{SolveOptions, INTRINSIC_NAMES};
use crate::calib::session::{view_bins, Coverage, CoverageRules};
use crate::calib::target::{parse_pattern_size, Checkerboard, Target, TargetError};
use crate::calib::{workflow, CalibError};
use crate::capture::{CameraInfo, CaptureError, CaptureWriter, FrameRecord, Manifest};
use crate::driver::camera::{Camera, CameraConfig, CameraError, LaserLine};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};

/// Errors of the calibration workflows.
#[derive(Debug, thiserror::Error)]
pub enum CalibAppError {
    /// The options are out of range or contradict each other.
    #[error("{0}")]
    Options(String),
    /// A solver, detector or image-set error.
    #[error(transparent)]
    Calib(#[from] CalibError),
    /// The target could not be read.
    #[error(transparent)]
    Target(#[from] TargetError),
    /// A calibration file could not be read or written.
    #[error(transparent)]
    CalibFile(#[from] crate::base::CalibFileError),
    /// A rig file could not be read.
    #[error(transparent)]
    Rig(#[from] crate::base::rig::RigError),
    /// The camera failed.
    #[error(transparent)]
    Camera(#[from] CameraError),
    /// The capture could not be written.
    #[error(transparent)]
    Capture(#[from] CaptureError),
    /// The laser session failed.
    #[error(transparent)]
    Laser(#[from] LaserSessionError),
    /// The laser could not be switched off.
    #[error("switching the laser on {port} off: {source}")]
    LaserOff {
        /// The port.
        port: String,
        /// The controller's error.
        source: crate::driver::laser::LaserError,
    },
    /// A file could not be written.
    #[error("writing {path}: {source}")]
    Write {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A capture session found no target in any frame.
    #[error(
        "no target found in {frames} frames ({target}; last: {last}); nothing written to {out}"
    )]
    NoTarget {
        /// Frames examined.
        frames: u64,
        /// The target's description.
        target: String,
        /// The last detection error.
        last: String,
        /// The output directory.
        out: PathBuf,
    },
}

/// The camera model of a solve.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CameraModel {
    /// k1 k2 p1 p2 k3, no skew.
    #[default]
    BrownConrady,
    /// Skew, k1 k2.
    Zhang,
}

impl CameraModel {
    /// Parses `brown-conrady` or `zhang`.
    pub fn parse(s: &str) -> Result<CameraModel, CalibAppError> {
        match s {
            "brown-conrady" => Ok(CameraModel::BrownConrady),
            "zhang" => Ok(CameraModel::Zhang),
            m => Err(CalibAppError::Options(format!(
                "--model {m}: expected `brown-conrady` or `zhang`"
            ))),
        }
    }
}

/// Where a solve's target comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum TargetSource {
    /// A target TOML file.
    File(PathBuf),
    /// A checkerboard: inner corners `COLSxROWS` and the square size, mm.
    Checkerboard {
        /// `COLSxROWS`.
        pattern: String,
        /// Square size, mm.
        square_mm: f64,
    },
    /// The target the capture manifest records.
    Recorded,
}

/// The images of a solve.
#[derive(Debug, Clone, PartialEq)]
pub enum SolveImages {
    /// One folder or capture (a camera, or the rig with split halves).
    One(PathBuf),
    /// A left and a right folder, paired by sorted order.
    Pair {
        /// Left camera's images.
        left: PathBuf,
        /// Right camera's images.
        right: PathBuf,
    },
}

/// Options of `calib solve`.
#[derive(Debug, Clone, PartialEq)]
pub struct SolveRequest {
    /// The images.
    pub images: SolveImages,
    /// Treat each image as the rig's two virtual cameras.
    pub split_halves: bool,
    /// With split halves: separate intrinsics for the two virtual cameras.
    pub separate_intrinsics: bool,
    /// Rig file (for split halves when the capture records none; the prism design).
    pub rig: Option<PathBuf>,
    /// The target.
    pub target: TargetSource,
    /// The camera model.
    pub model: CameraModel,
    /// Parameters held fixed (fx, fy, cx, cy, skew, k1, k2, p1, p2, k3).
    pub fix: Vec<String>,
    /// Output calibration file.
    pub out: PathBuf,
    /// Replace an existing output file.
    pub force: bool,
    /// The command line, recorded in the provenance.
    pub command: String,
}

/// An image a solve did not use, and why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RejectedImage {
    /// Image name.
    pub image: String,
    /// Why.
    pub reason: String,
}

/// The calibration file of a single camera (`kind` = `camera`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraCalibrationFile {
    /// File format version (1).
    pub format_version: u32,
    /// Always `camera`.
    pub kind: String,
    /// Image width and height, px.
    pub image_size: [u32; 2],
    /// The solved intrinsics.
    pub intrinsics: Intrinsics,
    /// Standard deviation of each intrinsic, by name.
    pub std_devs: BTreeMap<String, f64>,
    /// Images flagged as outliers.
    pub outlier_images: Vec<String>,
    /// Where the calibration comes from.
    pub provenance: Provenance,
}

/// The result of a single-camera solve.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraSolveReport {
    /// Output format version.
    pub format_version: u32,
    /// Focal length x, px.
    pub fx: f64,
    /// Focal length y, px.
    pub fy: f64,
    /// Principal point x, px.
    pub cx: f64,
    /// Principal point y, px.
    pub cy: f64,
    /// Skew.
    pub skew: f64,
    /// Distortion k1 k2 p1 p2 k3.
    pub dist: [f64; 5],
    /// RMS reprojection error, px.
    pub rms_px: f64,
    /// Images used.
    pub images_used: usize,
    /// Images in the set.
    pub images_total: usize,
    /// RMS reprojection error per image used, px.
    pub per_image_rms_px: Vec<f64>,
    /// Standard deviation of each intrinsic, by name.
    pub std_devs: BTreeMap<String, f64>,
    /// Images flagged as outliers.
    pub outlier_images: Vec<String>,
    /// Images not used.
    pub rejected: Vec<RejectedImage>,
    /// The target, described.
    pub target: String,
    /// The calibration file written.
    pub out: PathBuf,
}

/// The result of a stereo solve.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StereoSolveReport {
    /// Output format version.
    pub format_version: u32,
    /// Left camera's intrinsics.
    pub left: Intrinsics,
    /// Right camera's intrinsics.
    pub right: Intrinsics,
    /// Rotation right-from-left as a rotation vector, rad.
    pub rotation_vector: [f64; 3],
    /// Translation right-from-left, mm.
    pub translation: [f64; 3],
    /// Baseline, mm.
    pub baseline: f64,
    /// RMS reprojection error, px.
    pub rms_px: f64,
    /// Views used.
    pub images_used: usize,
    /// RMS reprojection error per view, px.
    pub per_image_rms_px: Vec<f64>,
    /// Standard deviations of the pose (rotation vector rad, translation mm).
    pub pose_std_devs: [f64; 6],
    /// Essential matrix, row-major.
    pub essential: Vec<f64>,
    /// Fundamental matrix, row-major.
    pub fundamental: Vec<f64>,
    /// Views flagged as outliers.
    pub outlier_images: Vec<String>,
    /// Images not used.
    pub rejected: Vec<RejectedImage>,
    /// The calibration file written.
    pub out: PathBuf,
}

/// The result of `calib solve`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum CalibSolveReport {
    /// A stereo (or split-halves rig) solve.
    Stereo(StereoSolveReport),
    /// A single-camera solve.
    Camera(CameraSolveReport),
}

impl CameraSolveReport {
    /// The standard deviations in the solver's parameter order (fx fy cx cy skew k1 k2 p1 p2
    /// k3).
    pub fn std_devs_in_order(&self) -> Vec<f64> {
        INTRINSIC_NAMES
            .iter()
            .filter_map(|n| self.std_devs.get(*n).copied())
            .collect()
    }
}

fn solve_options(r: &SolveRequest) -> Result<SolveOptions, CalibAppError> {
    let base = match r.model {
        CameraModel::BrownConrady => SolveOptions::brown_conrady(),
        CameraModel::Zhang => SolveOptions::zhang(),
    };
    let names: Vec<&str> = r.fix.iter().map(String::as_str).collect();
    Ok(base.fix(&names)?)
}

/// The target of a solve and its description.
pub fn resolve_target(
    src: &TargetSource,
    recorded: Option<&Target>,
) -> Result<(Target, String), CalibAppError> {
    match (src, recorded) {
        (TargetSource::File(f), _) => Ok((Target::load(f)?, f.display().to_string())),
        (TargetSource::Checkerboard { pattern, square_mm }, _) => {
            let (cols, rows) = parse_pattern_size(pattern)?;
            if square_mm.is_nan() || *square_mm <= 0.0 {
                return Err(CalibAppError::Options(format!(
                    "--square {square_mm}: expected a positive size in mm"
                )));
            }
            let t = Target::Checkerboard(Checkerboard {
                cols,
                rows,
                square_mm: *square_mm,
                accuracy_um: None,
            });
            let d = t.describe();
            Ok((t, d))
        }
        (TargetSource::Recorded, Some(t)) => Ok((
            t.clone(),
            format!("{} (recorded in the capture manifest)", t.describe()),
        )),
        (TargetSource::Recorded, None) => Err(CalibAppError::Options(
            "no target: pass --target FILE or --checkerboard COLSxROWS --square MM (the images record none)".into(),
        )),
    }
}

fn provenance(
    command: &str,
    target: String,
    images: Vec<String>,
    rms_px: f64,
    per_image_rms_px: Vec<f64>,
    date: String,
    rejected: &[(String, String)],
) -> Provenance {
    Provenance {
        source: "solved".into(),
        target: Some(target),
        images,
        rms_px: Some(rms_px),
        per_image_rms_px,
        date,
        command: command.to_string(),
        notes: rejected
            .iter()
            .map(|(n, r)| format!("rejected {n}: {r}"))
            .collect(),
    }
}

fn rejected_list(rejected: &[(String, String)]) -> Vec<RejectedImage> {
    rejected
        .iter()
        .map(|(n, r)| RejectedImage {
            image: n.clone(),
            reason: r.clone(),
        })
        .collect()
}

/// Solves a camera or stereo calibration and writes its file.
pub fn solve(r: &SolveRequest) -> Result<CalibSolveReport, CalibAppError> {
    let opts = solve_options(r)?;
    if r.out.exists() && !r.force {
        return Err(CalibAppError::Options(format!(
            "{} exists: refusing to overwrite it (pass --force to replace it)",
            r.out.display()
        )));
    }
    let date = crate::base::now_iso8601();
    // One set (a camera, or the rig's two halves), or a left and a right set.
    let (set, right) = match &r.images {
        SolveImages::Pair { left, right } => (
            workflow::load_image_set(left)?,
            Some(workflow::load_image_set(right)?),
        ),
        SolveImages::One(dir) => (workflow::load_image_set(dir)?, None),
    };
    let (target, tdesc) = resolve_target(&r.target, set.target.as_ref())?;
    let rig = match &r.rig {
        Some(f) => Some(crate::optics::load_rig(f)?),
        None => crate::app::inputs::recorded_rig(set.rig.as_ref(), &set.dir)?,
    };
    // Stereo: the second set and its columns, the columns of both, the options.
    let stereo = if let Some(sr) = &right {
        let full = [0, set.size[0]];
        Some((sr, [None, None], (full, full), opts))
    } else if r.split_halves {
        let rg = rig.as_ref().ok_or_else(|| {
            CalibAppError::Options(
                "--split-halves needs the rig: pass --rig FILE (the capture records none)".into(),
            )
        })?;
        if rg.camera.width_px != set.size[0] || rg.camera.height_px != set.size[1] {
            return Err(CalibAppError::Options(format!(
                "rig `{}` has a {}x{} sensor but the images are {}x{}",
                rg.name, rg.camera.width_px, rg.camera.height_px, set.size[0], set.size[1]
            )));
        }
        let cols = workflow::split_columns(rg);
        let opts = opts.shared(!r.separate_intrinsics);
        Some((&set, [Some(cols.0), Some(cols.1)], cols, opts))
    } else {
        None
    };
    if let Some((second, [c0, c1], cols, opts)) = stereo {
        let (st, pairs, rejected) =
            workflow::solve_stereo((&set, c0), (second, c1), &target, &opts)?;
        let prov = provenance(
            &r.command,
            tdesc,
            pairs.iter().map(|v| v.name.clone()).collect(),
            st.rms_px,
            st.per_view_rms_px.clone(),
            date,
            &rejected,
        );
        let cal = workflow::build_calibration(&st, set.size, cols, rig.as_ref(), prov);
        cal.save(&r.out, r.force)?;
        let rvec = nalgebra::Rotation3::from_matrix_unchecked(st.right_from_left.r()).scaled_axis();
        return Ok(CalibSolveReport::Stereo(StereoSolveReport {
            format_version: OUTPUT_FORMAT_VERSION,
            left: st.left,
            right: st.right,
            rotation_vector: [rvec.x, rvec.y, rvec.z],
            translation: st.right_from_left.translation,
            baseline: st.baseline_mm,
            rms_px: st.rms_px,
            images_used: pairs.len(),
            per_image_rms_px: st.per_view_rms_px.clone(),
            pose_std_devs: st.pose_std_devs,
            essential: st.essential.transpose().as_slice().to_vec(),
            fundamental: st.fundamental.transpose().as_slice().to_vec(),
            outlier_images: st.outliers.iter().map(|&i| pairs[i].name.clone()).collect(),
            rejected: rejected_list(&rejected),
            out: r.out.clone(),
        }));
    }
    let (cal, views, rejected) = workflow::solve_mono(&set, &target, &opts)?;
    let k = cal.intrinsics;
    let prov = provenance(
        &r.command,
        tdesc.clone(),
        views.iter().map(|v| v.name.clone()).collect(),
        cal.rms_px,
        cal.per_image_rms_px.clone(),
        date,
        &rejected,
    );
    let std_devs: BTreeMap<String, f64> = INTRINSIC_NAMES
        .iter()
        .zip(cal.std_devs)
        .map(|(n, s)| (n.to_string(), s))
        .collect();
    let outliers: Vec<String> = cal
        .outliers
        .iter()
        .map(|&i| views[i].name.clone())
        .collect();
    let file = CameraCalibrationFile {
        format_version: 1,
        kind: "camera".into(),
        image_size: set.size,
        intrinsics: k,
        std_devs: std_devs.clone(),
        outlier_images: outliers.clone(),
        provenance: prov,
    };
    let text = serde_json::to_string_pretty(&file).map_err(|e| CalibAppError::Write {
        path: r.out.clone(),
        source: e.into(),
    })?;
    crate::base::write_atomic(&r.out, text.as_bytes()).map_err(|source| CalibAppError::Write {
        path: r.out.clone(),
        source,
    })?;
    Ok(CalibSolveReport::Camera(CameraSolveReport {
        format_version: OUTPUT_FORMAT_VERSION,
        fx: k.fx,
        fy: k.fy,
        cx: k.cx,
        cy: k.cy,
        skew: k.skew,
        dist: k.dist,
        rms_px: cal.rms_px,
        images_used: views.len(),
        images_total: set.images.len(),
        per_image_rms_px: cal.per_image_rms_px,
        std_devs,
        outlier_images: outliers,
        rejected: rejected_list(&rejected),
        target: tdesc,
        out: r.out.clone(),
    }))
}

/// Options of `calib verify`.
#[derive(Debug, Clone, PartialEq)]
pub struct VerifyRequest {
    /// Capture directory or folder of dot-target images.
    pub images: PathBuf,
    /// Dot target TOML (`None`: the one the capture records).
    pub target: Option<PathBuf>,
    /// Calibration file to check.
    pub calib: PathBuf,
    /// Histogram PNG (`None`: verify-histogram.png beside the calibration).
    pub plot: Option<PathBuf>,
    /// Replace an existing histogram file.
    pub force: bool,
}

/// The result of `calib verify`: dot-to-dot distances against nominal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VerifyReport {
    /// Output format version.
    pub format_version: u32,
    /// The calibration checked.
    pub calib: PathBuf,
    /// Distances compared.
    pub distances: usize,
    /// Largest distance error, µm.
    pub max_error_um: f64,
    /// Mean distance error, µm.
    pub mean_error_um: f64,
    /// RMS distance error, µm.
    pub rms_error_um: f64,
    /// Images used.
    pub images_used: Vec<String>,
    /// Images not used, with the reason.
    pub rejected: Vec<(String, String)>,
    /// The histogram written.
    pub histogram: PathBuf,
}

/// Checks a calibration against a dot target and writes the error histogram.
pub fn verify(r: &VerifyRequest) -> Result<VerifyReport, CalibAppError> {
    let plot = r
        .plot
        .clone()
        .unwrap_or_else(|| r.calib.with_file_name("verify-histogram.png"));
    // Refused before any work: an existing histogram (perhaps of another calibration) stays.
    if !r.force && std::fs::symlink_metadata(&plot).is_ok() {
        return Err(CalibAppError::Options(format!(
            "histogram {} exists: refusing to overwrite it (pass --force to replace it, or \
             --plot FILE)",
            plot.display()
        )));
    }
    let set = workflow::load_image_set(&r.images)?;
    let src = match &r.target {
        Some(f) => TargetSource::File(f.clone()),
        None => TargetSource::Recorded,
    };
    let (target, _) = resolve_target(&src, set.target.as_ref())?;
    let Target::Dots(dots) = &target else {
        return Err(CalibAppError::Options(format!(
            "calib verify needs a dot-grid target (kind = \"dots\"), got {}",
            target.describe()
        )));
    };
    let cal = Calibration::load(&r.calib)?;
    let rep = crate::calib::verify::verify_dots(&set, dots, &cal)?;
    crate::calib::verify::histogram_png(&rep.errors_um, &plot)?;
    Ok(VerifyReport {
        format_version: OUTPUT_FORMAT_VERSION,
        calib: r.calib.clone(),
        distances: rep.errors_um.len(),
        max_error_um: rep.max_error_um,
        mean_error_um: rep.mean_error_um,
        rms_error_um: rep.rms_error_um,
        images_used: rep.images_used,
        rejected: rep.rejected,
        histogram: plot,
    })
}

/// Options of a calibration capture session.
#[derive(Debug, Clone, PartialEq)]
pub struct CaptureRequest {
    /// Camera id, or `sim` (the twin renders the target at varied poses).
    pub camera: String,
    /// Target TOML file.
    pub target: PathBuf,
    /// Rig file: the target is detected in both virtual cameras' halves (default for `sim`:
    /// hw/rigs/reference.toml).
    pub rig: Option<PathBuf>,
    /// Laser controller port or `emulator`: switched off, and kept off, for the session.
    pub laser: Option<String>,
    /// Output capture directory (must not hold a capture).
    pub out: PathBuf,
    /// Stop when this many views are kept.
    pub views: usize,
    /// Stop after examining this many frames.
    pub max_frames: u64,
    /// Enable libaravis's in-process Fake camera.
    pub fake: bool,
    /// sim: tilt range of the rendered poses, degrees.
    pub tilt_deg: [f64; 2],
    /// sim: seed of the poses and the noise.
    pub seed: u64,
}

/// What became of one examined frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "status", content = "detail")]
pub enum FrameVerdict {
    /// The target was not found (the detector's reason).
    NoTarget(String),
    /// Found, but its pose could not be estimated.
    PoseNotEstimable,
    /// Found, but it adds no coverage.
    NoNewCoverage,
    /// Kept as a view.
    Kept,
}

impl FrameVerdict {
    /// The verdict in words, as the live summary shows it.
    pub fn text(&self) -> String {
        match self {
            FrameVerdict::NoTarget(e) => format!("no target ({e})"),
            FrameVerdict::PoseNotEstimable => "target found, pose not estimable".into(),
            FrameVerdict::NoNewCoverage => "target found, adds no coverage".into(),
            FrameVerdict::Kept => "view kept".into(),
        }
    }
}

/// What a capture session tells its caller while it runs.
#[derive(Debug, Clone)]
pub enum CaptureEvent {
    /// A frame examined, with the coverage after it (lines of text).
    Frame {
        /// Frames examined so far (this one included).
        frame: u64,
        /// What became of it.
        verdict: FrameVerdict,
        /// Views kept so far.
        views: usize,
        /// The coverage summary.
        coverage: Vec<String>,
    },
    /// Enough views for a calibration are collected (sent once).
    Enough {
        /// Views kept.
        views: usize,
    },
    /// A diagnostic (frames lost by a free-running camera).
    Note(String),
}

/// The result of a calibration capture session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CaptureReport {
    /// Output format version.
    pub format_version: u32,
    /// The capture directory.
    pub out: PathBuf,
    /// Why the session ended, in words.
    pub ended_by: String,
    /// Frames examined.
    pub frames: u64,
    /// Frames the target was found in.
    pub target_found: u64,
    /// Views kept (frames written).
    pub views_kept: usize,
    /// The views kept are enough for a calibration.
    pub enough: bool,
    /// The coverage summary at the end (lines of text).
    pub coverage: Vec<String>,
    /// A stop request ended the session.
    pub stopped: bool,
}

/// Where a capture session's frames come from: a camera of any backend, or the twin.
enum FrameSource {
    Camera(Box<dyn Camera>),
    Twin {
        field: crate::sim::target::RayField,
        poses: Vec<RigidTransform>,
        target: Target,
        seed: u64,
        next: usize,
    },
}

impl FrameSource {
    /// The next frame, `None` at the end of the stream.
    fn next(
        &mut self,
        on_event: &mut dyn FnMut(CaptureEvent),
    ) -> Result<Option<FrameImage>, CameraError> {
        match self {
            FrameSource::Camera(cam) => {
                // Frames lost while the previous one was being examined (a free-running camera
                // outpaces detection) are expected here: skip them, a few times in a row.
                let mut lost = 0;
                loop {
                    match cam.next_frame(std::time::Duration::from_secs(3)) {
                        Ok(f) => return Ok(Some(f.to_frame_image())),
                        Err(CameraError::EndOfStream { .. }) => return Ok(None),
                        Err(
                            e @ (CameraError::PoolExhausted { .. }
                            | CameraError::Incomplete { .. }
                            | CameraError::Timeout { .. }),
                        ) if lost < 10 => {
                            lost += 1;
                            if lost == 1 {
                                on_event(CaptureEvent::Note(e.to_string()));
                            }
                        }
                        Err(e) => return Err(e),
                    }
                }
            }
            FrameSource::Twin {
                field,
                poses,
                target,
                seed,
                next,
            } => {
                let Some(pose) = poses.get(*next) else {
                    return Ok(None);
                };
                let img = crate::sim::target::render_target(
                    field,
                    target,
                    pose,
                    &crate::sim::target::TargetRenderOptions::default(),
                    *seed + *next as u64,
                );
                *next += 1;
                Ok(Some(img))
            }
        }
    }
}

/// Runs a calibration capture session: frames examined until enough views are kept, the
/// frame limit, the camera's end or `stop`; each frame's verdict goes to `on_event`.
pub fn capture(
    r: &CaptureRequest,
    stop: &AtomicBool,
    on_event: &mut dyn FnMut(CaptureEvent),
) -> Result<CaptureReport, CalibAppError> {
    if r.out.join("manifest.json").exists() || r.out.join("frames").exists() {
        return Err(CalibAppError::Options(format!(
            "{} already holds a capture: refusing to overwrite recorded data",
            r.out.display()
        )));
    }
    if r.views == 0 || r.max_frames == 0 {
        return Err(CalibAppError::Options(
            "--views and --max-frames must be at least 1".into(),
        ));
    }
    let target = Target::load(&r.target)?;
    // Without --rig the twin renders the built-in reference rig (the same file as
    // hw/rigs/reference.toml, wherever the command runs from).
    let rig = match (&r.rig, r.camera.as_str()) {
        (Some(p), _) => Some(crate::optics::load_rig(p)?),
        (None, "sim") => Some(crate::optics::reference_rig()?),
        (None, _) => None,
    };
    // The laser: off for the whole session (a lit line would spoil the target's image).
    let laser = match &r.laser {
        Some(p) => {
            let l = LaserSession::open(p, EmulatorWiring::default())?;
            if let Err(source) = l.controller.off() {
                let _ = l.close();
                return Err(CalibAppError::LaserOff {
                    port: p.clone(),
                    source,
                });
            }
            Some(l)
        }
        None => None,
    };
    let session = capture_session(r, &target, rig.as_ref(), laser.is_some(), stop, on_event);
    let closed = laser.map(LaserSession::close).transpose();
    let report = session?;
    closed?;
    Ok(report)
}

fn capture_session(
    r: &CaptureRequest,
    target: &Target,
    rig: Option<&Rig>,
    laser_off: bool,
    stop: &AtomicBool,
    on_event: &mut dyn FnMut(CaptureEvent),
) -> Result<CaptureReport, CalibAppError> {
    let laser_state = if laser_off {
        LaserState::Off
    } else {
        LaserState::Unknown
    };
    let t0 = std::time::Instant::now();
    let (mut source, mut info) = if r.camera == "sim" {
        let rig = rig.ok_or_else(|| CalibAppError::Options("--camera sim needs a rig".into()))?;
        let probe = crate::optics::Probe::new(rig);
        let poses = crate::sim::target::poses_with_tilt(
            &probe,
            target,
            r.max_frames as usize,
            r.seed,
            r.tilt_deg,
        );
        let info = crate::sim::target::sim_camera_info(&probe);
        let field = crate::sim::target::RayField::new(&probe);
        let src = FrameSource::Twin {
            field,
            poses,
            target: target.clone(),
            seed: r.seed * 1000,
            next: 0,
        };
        (src, info)
    } else {
        enable_fake(r.fake);
        let mut cam = crate::app::cameras::registry().open(&r.camera)?;
        let st = cam.configure(&CameraConfig::default())?;
        cam.attach_laser(LaserLine::new(laser_state));
        cam.start()?;
        let info = CameraInfo {
            id: r.camera.clone(),
            width_px: st.width_px,
            height_px: st.height_px,
            bit_depth: st.pixel_format.bit_depth(),
            exposure_us: st.exposure_us,
            gain_db: st.gain_db,
        };
        (FrameSource::Camera(cam), info)
    };
    let rules = CoverageRules {
        min_views: r.views.min(CoverageRules::default().min_views),
        ..CoverageRules::default()
    };
    let mut cov = Coverage::new(rules);
    let obj = target.object_points();
    let mut writer: Option<CaptureWriter> = None;
    let (mut frames, mut found, mut announced) = (0u64, 0u64, false);
    let mut last_error = String::new();
    let end = loop {
        if stop.load(Ordering::Relaxed) {
            break "stopped".to_string();
        }
        if cov.views >= r.views {
            break format!("{} views kept (--views {})", cov.views, r.views);
        }
        if frames >= r.max_frames {
            break format!("--max-frames {} reached", r.max_frames);
        }
        let Some(img) = source.next(on_event)? else {
            break "the camera's stream ended".to_string();
        };
        frames += 1;
        if frames == 1 && writer.is_none() {
            info.width_px = img.width();
            info.height_px = img.height();
        }
        let (w, h) = (img.width(), img.height());
        let scale = if img.is_16bit() { 255.0 / 65535.0 } else { 1.0 };
        let grey = crate::calib::detect::GreyImage::new(
            w as usize,
            h as usize,
            img.to_f32().into_iter().map(|v| v * scale).collect(),
        );
        // Detection areas: both virtual cameras of the rig, or the whole image.
        let areas: Vec<Option<[u32; 2]>> = match rig {
            Some(rg) if rg.camera.width_px == w && rg.camera.height_px == h => {
                let c = workflow::split_columns(rg);
                vec![Some(c.0), Some(c.1)]
            }
            _ => vec![None],
        };
        let mut points = Vec::new();
        for ar in &areas {
            match workflow::detect_target(&grey, target, *ar) {
                Ok(p) => points.push(p),
                Err(e) => {
                    last_error = e.to_string();
                    break;
                }
            }
        }
        let mut seen = |verdict: FrameVerdict, cov: &Coverage| {
            on_event(CaptureEvent::Frame {
                frame: frames,
                verdict,
                views: cov.views,
                coverage: cov.summary(),
            })
        };
        if points.len() < areas.len() {
            seen(FrameVerdict::NoTarget(last_error.clone()), &cov);
            continue;
        }
        found += 1;
        let [c0, c1] = areas[0].unwrap_or([0, w]);
        let guess = match rig {
            Some(rg) => crate::optics::Probe::new(rg).intrinsics,
            None => Intrinsics {
                fx: f64::from(w),
                fy: f64::from(w),
                cx: (f64::from(w) - 1.0) / 2.0,
                cy: (f64::from(h) - 1.0) / 2.0,
                skew: 0.0,
                dist: [0.0; 5],
            },
        };
        let area = [f64::from(c0), 0.0, f64::from(c1), f64::from(h)];
        let Some(bins) = view_bins(&points[0], &obj, area, &guess, &rules) else {
            seen(FrameVerdict::PoseNotEstimable, &cov);
            continue;
        };
        if !cov.adds(&bins) {
            seen(FrameVerdict::NoNewCoverage, &cov);
            continue;
        }
        if writer.is_none() {
            let manifest = Manifest {
                rig: rig.cloned(),
                target: Some(target.to_toml()),
                ..Manifest::new("calib-capture", info.clone())
            };
            writer = Some(CaptureWriter::create(&r.out, manifest)?);
        }
        if let Some(wr) = writer.as_mut() {
            wr.add_frame(
                &img,
                FrameRecord {
                    seq: frames - 1,
                    file: String::new(),
                    timestamp_us: t0.elapsed().as_micros() as u64,
                    device_timestamp_ns: None,
                    exposure_us: info.exposure_us,
                    laser: laser_state,
                    probe_rotation_deg: None,
                    stage: None,
                },
            )?;
        }
        cov.add(&bins);
        seen(FrameVerdict::Kept, &cov);
        if cov.enough() && !announced {
            announced = true;
            on_event(CaptureEvent::Enough { views: cov.views });
        }
    };
    if let FrameSource::Camera(cam) = &mut source {
        let _ = cam.stop();
    }
    let Some(wr) = writer else {
        return Err(CalibAppError::NoTarget {
            frames,
            target: target.describe(),
            last: if last_error.is_empty() {
                "no frames".into()
            } else {
                last_error
            },
            out: r.out.clone(),
        });
    };
    let m = wr.finish()?;
    Ok(CaptureReport {
        format_version: OUTPUT_FORMAT_VERSION,
        out: r.out.clone(),
        stopped: end == "stopped",
        ended_by: end,
        frames,
        target_found: found,
        views_kept: m.frames_written as usize,
        enough: cov.enough(),
        coverage: cov.summary(),
    })
}
