//! Measuring one frame: the pipeline for a rig, calibration and thread form, and the typed
//! result of a frame ([`FrameReport`]) that `measure`, `replay`, `run` and `demo` print.

use crate::app::error::{AppError, Context};
use crate::app::output::{format_version, Elements};
use crate::base::Calibration;
use crate::capture::read_frame;
use crate::thread::params::{ElementVerdict, SectionParams, ThreadNominal, Verdict, WallFit};
use crate::vision::pipeline::{FaceFailure, PipelineOptions, Stage};
/// The pipeline a [`Setup`] builds and the per-frame result it returns (a frame measured
/// outside [`measure`], e.g. by the rig loop, is reported with [`FrameReport::new`]).
pub use crate::vision::pipeline::{FrameResult, Pipeline};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Rig, calibration and thread form of a measurement.
#[derive(Debug, Clone, PartialEq)]
pub struct Setup {
    /// Rig file (hw/rigs/*.toml).
    pub rig: PathBuf,
    /// Calibration file (calib.json).
    pub calib: PathBuf,
    /// Thread form: api-10rd, api-8rd or buttress.
    pub thread: String,
}

impl Setup {
    /// The measurement pipeline for this rig, calibration and thread.
    pub fn pipeline(&self) -> Result<Pipeline, AppError> {
        let rig = crate::optics::load_rig(&self.rig)?;
        let calib = Calibration::load(&self.calib)?;
        let nominal = thread_nominal(&self.thread)?;
        Pipeline::new(&calib, &rig, &nominal, PipelineOptions::default()).context_with(|| {
            format!(
                "setting up the measurement for rig {} and calibration {}",
                self.rig.display(),
                self.calib.display()
            )
        })
    }
}

/// The nominal thread for a form name (`api-10rd`, `api-8rd`, `buttress`).
pub fn thread_nominal(name: &str) -> Result<ThreadNominal, AppError> {
    match crate::thread::spec::ThreadForm::parse(name) {
        Ok(form) => Ok(ThreadNominal::from_spec(form.spec())),
        Err(e) => Err(AppError::Invalid(format!("--thread {name}: {e}"))),
    }
}

/// Pass/fail of one element with its margins to the tolerance limits.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ElementMargin {
    /// Deviation from nominal (for lead: the lead error per inch itself), mm or mm/m.
    pub deviation: f64,
    /// Distance to the lower limit (positive = inside).
    pub margin_low: f64,
    /// Distance to the upper limit (positive = inside).
    pub margin_high: f64,
    /// Inside both limits.
    pub pass: bool,
}

impl From<&ElementVerdict> for ElementMargin {
    fn from(e: &ElementVerdict) -> ElementMargin {
        ElementMargin {
            deviation: e.deviation,
            margin_low: e.margin_low,
            margin_high: e.margin_high,
            pass: e.pass,
        }
    }
}

/// The verdict on lead, height and taper with their margins.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Margins {
    /// Lead error per inch against its tolerance, mm.
    pub lead: ElementMargin,
    /// Thread height deviation against its tolerance, mm.
    pub height: ElementMargin,
    /// Taper deviation against its tolerance, mm/m.
    pub taper: ElementMargin,
    /// All three pass.
    pub pass: bool,
}

impl From<&Verdict> for Margins {
    fn from(v: &Verdict) -> Margins {
        Margins {
            lead: (&v.lead).into(),
            height: (&v.height).into(),
            taper: (&v.taper).into(),
            pass: v.pass,
        }
    }
}

/// One wall (lit tooth profile) fit of a section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WallReport {
    /// Fitted pitch, mm.
    pub pitch_mm: f64,
    /// Thread height, mm.
    pub thread_height_mm: f64,
    /// Slope dr/dz of the wall's cone generator (half the taper on diameter), mm/mm.
    pub half_taper: f64,
    /// RMS residual of the fit, micrometres.
    pub rms_um: f64,
    /// Points used by the fit.
    pub points: usize,
    /// Teeth found.
    pub teeth: usize,
    /// Whether the pitch was fitted (else held at nominal).
    pub pitch_fitted: bool,
    /// Whether the crest flat was fitted.
    pub crest_flat_fitted: bool,
}

impl From<&WallFit> for WallReport {
    fn from(w: &WallFit) -> WallReport {
        WallReport {
            pitch_mm: w.pitch_mm,
            thread_height_mm: w.thread_height_mm,
            half_taper: w.slope,
            rms_um: w.rms_um,
            points: w.points_used,
            teeth: w.tooth_z_mm.len(),
            pitch_fitted: w.pitch_fitted,
            crest_flat_fitted: w.crest_flat_fitted,
        }
    }
}

/// One longitudinal section: two opposite walls about the middle meridian.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SectionReport {
    /// The two prism faces (walls) of the section.
    pub faces: [u8; 2],
    /// Mean pitch of the two walls, mm.
    pub pitch_mm: f64,
    /// Lead error per inch, mm.
    pub lead_error_per_inch_mm: f64,
    /// Teeth used for pitch (both walls).
    pub teeth: usize,
    /// Per-tooth pitch of both walls, mm.
    pub per_tooth_pitch_mm: Vec<f64>,
    /// Mean thread height of the two walls, mm.
    pub thread_height_mm: f64,
    /// Taper on diameter, mm/m.
    pub taper_mm_per_m: f64,
    /// Pitch diameter at the section's mid length, mm.
    pub pitch_diameter_mm: f64,
    /// Tilt of the middle meridian against the probe axis, degrees.
    pub meridian_tilt_deg: f64,
    /// Standard uncertainties of pitch, height and taper.
    pub uncertainty: Elements,
    /// The two wall fits.
    pub walls: Vec<WallReport>,
}

impl From<&SectionParams> for SectionReport {
    fn from(s: &SectionParams) -> SectionReport {
        SectionReport {
            faces: s.faces,
            pitch_mm: s.pitch_mm,
            lead_error_per_inch_mm: s.lead_error_per_inch_mm,
            teeth: s.teeth,
            per_tooth_pitch_mm: s.per_tooth_pitch_mm.as_slice().to_vec(),
            thread_height_mm: s.thread_height_mm,
            taper_mm_per_m: s.taper_mm_per_m,
            pitch_diameter_mm: s.pitch_diameter_mm,
            meridian_tilt_deg: s.meridian_tilt_deg,
            uncertainty: Elements {
                pitch_mm: s.u_pitch_mm,
                thread_height_mm: s.u_thread_height_mm,
                taper_mm_per_m: s.u_taper_mm_per_m,
            },
            walls: s.walls.iter().map(WallReport::from).collect(),
        }
    }
}

/// The pipeline stage where a face failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FailedStage {
    /// Laser-line extraction.
    Extract,
    /// Stereo matching.
    Stereo,
    /// Triangulation and un-reflection.
    Triangulate,
    /// Thread-parameter fit.
    Params,
}

/// Why a face gave no result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FailureReport {
    /// Prism face 0..3.
    pub face: u8,
    /// Stage that failed.
    pub stage: FailedStage,
    /// Reason in words.
    pub reason: String,
}

impl From<&FaceFailure> for FailureReport {
    fn from(f: &FaceFailure) -> FailureReport {
        FailureReport {
            face: f.face,
            stage: match f.stage {
                Stage::Extract => FailedStage::Extract,
                Stage::Stereo => FailedStage::Stereo,
                Stage::Triangulate => FailedStage::Triangulate,
                Stage::Params => FailedStage::Params,
            },
            reason: f.reason.clone(),
        }
    }
}

/// Wall-clock time of each stage of one frame, microseconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TimingUs {
    /// Reading and decoding the image file (0 when the frame came from a camera).
    pub decode: f64,
    /// Laser-line extraction of all eight regions.
    pub extract: f64,
    /// Undistortion and epipolar matching.
    pub stereo: f64,
    /// Triangulation and un-reflection.
    pub triangulate: f64,
    /// Tooth-form fits and sections.
    pub params: f64,
    /// Whole pipeline from decoded frame to parameters (decode excluded).
    pub total: f64,
}

/// The result of one frame (a JSON line of `measure`, `replay`, `run`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameReport {
    /// [`crate::app::output::OUTPUT_FORMAT_VERSION`].
    #[serde(default = "format_version")]
    pub format_version: u32,
    /// Frame sequence number (0 for `measure`).
    pub frame: u64,
    /// Pitch, mm (null when no section was measured).
    pub pitch_mm: Option<f64>,
    /// Lead error per inch, mm.
    pub lead_error_per_inch_mm: Option<f64>,
    /// Teeth used (0 when nothing was measured).
    pub teeth: usize,
    /// Thread height, mm.
    pub thread_height_mm: Option<f64>,
    /// Taper on diameter, mm/m.
    pub taper_mm_per_m: Option<f64>,
    /// Standard uncertainties of pitch, height and taper.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub uncertainty: Option<Elements>,
    /// `pass`, `fail` or `no measurement`.
    pub verdict: String,
    /// The verdict per element with its margins.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub margins: Option<Margins>,
    /// The sections measured.
    pub sections: Vec<SectionReport>,
    /// Faces that failed, with stage and reason.
    pub failures: Vec<FailureReport>,
    /// Stage timings, microseconds.
    pub timing_us: TimingUs,
    /// Replay: the laser-off frame subtracted as background (null: none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub background_frame: Option<u64>,
    /// Replay with `--truth`: measured minus true value of each element.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<Elements>,
    /// The frame's calibration self-check when it found the calibration suspect (points off
    /// their laser planes, faces disagreeing on the axis), with its figures; absent otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration_suspect: Option<Box<crate::vision::calcheck::CalibCheck>>,
}

/// The result of `measure` (one frame).
pub type MeasureReport = FrameReport;

impl FrameReport {
    /// The one-line text of the result, then a line per failed face.
    pub fn text(&self) -> String {
        let mut s = match (self.elements(), self.lead_error_per_inch_mm) {
            (Some(e), Some(lead)) => format!(
                "frame {}: pitch {:.4} mm (lead error {:+.4} mm/in, {} teeth), height {:.4} mm, taper {:.2} mm/m: {} ({:.0} us)",
                self.frame,
                e.pitch_mm,
                lead,
                self.teeth,
                e.thread_height_mm,
                e.taper_mm_per_m,
                self.verdict,
                self.timing_us.total
            ),
            _ => format!("frame {}: no section measured", self.frame),
        };
        for f in &self.failures {
            s.push_str(&format!(
                "\n  face {} failed at {:?}: {}",
                f.face, f.stage, f.reason
            ));
        }
        if let Some(c) = &self.calibration_suspect {
            s.push_str(&format!(
                "\n  calibration suspect: plane residual {:.1} um, axis {:.3} mm / {:.3} deg",
                c.plane_rms_um, c.axis_offset_mm, c.axis_angle_deg
            ));
        }
        s
    }

    /// The report of a frame's pipeline result; `decode_us` is the time taken to read it.
    pub fn new(frame: u64, res: &FrameResult, decode_us: f64) -> FrameReport {
        let t = &res.timing;
        let p = res.params.as_ref();
        FrameReport {
            format_version: format_version(),
            frame,
            pitch_mm: p.map(|p| p.pitch_mm),
            lead_error_per_inch_mm: p.map(|p| p.lead_error_per_inch_mm),
            teeth: p.map_or(0, |p| p.teeth),
            thread_height_mm: p.map(|p| p.thread_height_mm),
            taper_mm_per_m: p.map(|p| p.taper_mm_per_m),
            uncertainty: p.map(|p| Elements {
                pitch_mm: p.u_pitch_mm,
                thread_height_mm: p.u_thread_height_mm,
                taper_mm_per_m: p.u_taper_mm_per_m,
            }),
            verdict: p
                .map_or("no measurement", |p| p.verdict.as_str())
                .to_string(),
            margins: p.map(|p| Margins::from(&p.verdict)),
            sections: res.sections.iter().map(SectionReport::from).collect(),
            failures: res.failures.iter().map(FailureReport::from).collect(),
            timing_us: TimingUs {
                decode: decode_us,
                extract: t.extract,
                stereo: t.stereo,
                triangulate: t.triangulate,
                params: t.params,
                total: t.total,
            },
            background_frame: None,
            error: None,
            calibration_suspect: res.calibration.suspect.then(|| Box::new(res.calibration)),
        }
    }

    /// Pitch, height and taper when the frame was measured.
    pub fn elements(&self) -> Option<Elements> {
        Some(Elements {
            pitch_mm: self.pitch_mm?,
            thread_height_mm: self.thread_height_mm?,
            taper_mm_per_m: self.taper_mm_per_m?,
        })
    }
}

/// Options of `measure`.
#[derive(Debug, Clone, PartialEq)]
pub struct MeasureOptions {
    /// The frame (8- or 16-bit greyscale PNG).
    pub frame: PathBuf,
    /// Rig, calibration and thread form.
    pub setup: Setup,
    /// Write the 3D profiles (probe frame, mm) as a PLY point cloud here.
    pub ply: Option<PathBuf>,
    /// Replace an existing PLY file.
    pub force: bool,
}

/// Measures one frame file (and writes its profiles as PLY when asked).
pub fn measure(opts: &MeasureOptions) -> Result<MeasureReport, AppError> {
    if let Some(ply) = &opts.ply {
        if ply.exists() && !opts.force {
            return Err(AppError::exists("PLY file", ply));
        }
    }
    let mut pipe = opts.setup.pipeline()?;
    let t = Instant::now();
    let img = read_frame(&opts.frame)?;
    let decode_us = t.elapsed().as_secs_f64() * 1e6;
    let res = pipe
        .measure_frame(&img)
        .context_with(|| format!("frame {}", opts.frame.display()))?;
    if let Some(ply) = &opts.ply {
        write_profiles(&pipe, ply)?;
    }
    Ok(FrameReport::new(0, &res, decode_us))
}

/// Writes the pipeline's last 3D profiles (probe frame, mm) as a PLY point cloud.
pub fn write_profiles(pipe: &Pipeline, path: &Path) -> Result<(), AppError> {
    let profiles: Vec<(u8, &[[f64; 3]])> = (0..4u8).map(|k| (k, pipe.profile(k))).collect();
    crate::vision::triangulate::write_ply(path, &profiles).map_err(|source| AppError::Io {
        context: format!("cannot write PLY {}", path.display()),
        source,
    })
}
