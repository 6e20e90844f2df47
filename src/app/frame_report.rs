//! The typed result of one measured frame, as `run` prints it (the keys of issue 3, the same
//! as `measure`'s and `replay`'s per-frame JSON).

use crate::thread::params::{ElementVerdict, Verdict};
use crate::vision::pipeline::FrameResult;
use serde::{Deserialize, Serialize};

/// Standard uncertainties of the three elements.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Uncertainty {
    /// Pitch, mm.
    pub pitch_mm: f64,
    /// Thread height, mm.
    pub thread_height_mm: f64,
    /// Taper on diameter, mm/m.
    pub taper_mm_per_m: f64,
}

/// Pass/fail of one element with its margins to the tolerance limits.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ElementMargins {
    /// Deviation from nominal (lead: the lead error per inch), mm or mm/m.
    pub deviation: f64,
    /// Distance to the lower limit (positive: inside).
    pub margin_low: f64,
    /// Distance to the upper limit (positive: inside).
    pub margin_high: f64,
    /// Inside both limits.
    pub pass: bool,
}

impl From<&ElementVerdict> for ElementMargins {
    fn from(e: &ElementVerdict) -> Self {
        ElementMargins {
            deviation: e.deviation,
            margin_low: e.margin_low,
            margin_high: e.margin_high,
            pass: e.pass,
        }
    }
}

/// The verdict on the three elements with margins.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Margins {
    /// Lead error per inch, mm.
    pub lead: ElementMargins,
    /// Thread height deviation, mm.
    pub height: ElementMargins,
    /// Taper deviation, mm/m.
    pub taper: ElementMargins,
    /// All three pass.
    pub pass: bool,
}

impl From<&Verdict> for Margins {
    fn from(v: &Verdict) -> Self {
        Margins {
            lead: (&v.lead).into(),
            height: (&v.height).into(),
            taper: (&v.taper).into(),
            pass: v.pass,
        }
    }
}

/// The tooth-form fit of one wall.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WallReport {
    /// Pitch, mm.
    pub pitch_mm: f64,
    /// Thread height, mm.
    pub thread_height_mm: f64,
    /// Slope of the wall (half the taper).
    pub half_taper: f64,
    /// RMS residual of the fit, µm.
    pub rms_um: f64,
    /// Profile points used.
    pub points: usize,
    /// Teeth found.
    pub teeth: usize,
    /// The pitch was fitted (not held at nominal).
    pub pitch_fitted: bool,
    /// The crest flat was fitted.
    pub crest_flat_fitted: bool,
}

/// One longitudinal section: two opposite walls.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SectionReport {
    /// The two prism faces (walls).
    pub faces: [u8; 2],
    /// Pitch, mm.
    pub pitch_mm: f64,
    /// Lead error per inch, mm.
    pub lead_error_per_inch_mm: f64,
    /// Teeth used.
    pub teeth: usize,
    /// Pitch of each tooth, mm.
    pub per_tooth_pitch_mm: Vec<f64>,
    /// Thread height, mm.
    pub thread_height_mm: f64,
    /// Taper on diameter, mm/m.
    pub taper_mm_per_m: f64,
    /// Pitch diameter, mm.
    pub pitch_diameter_mm: f64,
    /// Tilt of the section's meridian, degrees.
    pub meridian_tilt_deg: f64,
    /// Standard uncertainties.
    pub uncertainty: Uncertainty,
    /// The two walls' fits.
    pub walls: Vec<WallReport>,
}

/// Why a face gave no result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FailureReport {
    /// Prism face 0..3.
    pub face: u8,
    /// Stage that failed: extract, stereo, triangulate or params.
    pub stage: String,
    /// Reason in words.
    pub reason: String,
}

/// Per-stage time of one frame, µs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TimingReport {
    /// Decoding the image file (0 for a live frame).
    pub decode: f64,
    /// Laser-line extraction.
    pub extract: f64,
    /// Stereo matching.
    pub stereo: f64,
    /// Triangulation.
    pub triangulate: f64,
    /// Thread-parameter fits.
    pub params: f64,
    /// The whole frame (without decode).
    pub total: f64,
}

/// The result of one measured frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameReport {
    /// Frame sequence number.
    pub frame: u64,
    /// Pitch, mm (null: no measurement).
    pub pitch_mm: Option<f64>,
    /// Lead error per inch, mm.
    pub lead_error_per_inch_mm: Option<f64>,
    /// Teeth used.
    pub teeth: usize,
    /// Thread height, mm.
    pub thread_height_mm: Option<f64>,
    /// Taper on diameter, mm/m.
    pub taper_mm_per_m: Option<f64>,
    /// Standard uncertainties (absent without a measurement).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub uncertainty: Option<Uncertainty>,
    /// "pass", "fail" or "no measurement".
    pub verdict: String,
    /// The verdict's margins (absent without a measurement).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub margins: Option<Margins>,
    /// The sections measured.
    pub sections: Vec<SectionReport>,
    /// The faces that failed.
    pub failures: Vec<FailureReport>,
    /// Per-stage time, µs.
    pub timing_us: TimingReport,
}

impl FrameReport {
    /// The report of frame `frame`'s result; `decode_us` is the image decode time (0 live).
    pub fn new(frame: u64, res: &FrameResult, decode_us: f64) -> FrameReport {
        let t = &res.timing;
        let p = res.params.as_ref();
        FrameReport {
            frame,
            pitch_mm: p.map(|p| p.pitch_mm),
            lead_error_per_inch_mm: p.map(|p| p.lead_error_per_inch_mm),
            teeth: p.map_or(0, |p| p.teeth),
            thread_height_mm: p.map(|p| p.thread_height_mm),
            taper_mm_per_m: p.map(|p| p.taper_mm_per_m),
            uncertainty: p.map(|p| Uncertainty {
                pitch_mm: p.u_pitch_mm,
                thread_height_mm: p.u_thread_height_mm,
                taper_mm_per_m: p.u_taper_mm_per_m,
            }),
            verdict: p
                .map_or("no measurement", |p| p.verdict.as_str())
                .to_string(),
            margins: p.map(|p| (&p.verdict).into()),
            sections: res
                .sections
                .iter()
                .map(|s| SectionReport {
                    faces: s.faces,
                    pitch_mm: s.pitch_mm,
                    lead_error_per_inch_mm: s.lead_error_per_inch_mm,
                    teeth: s.teeth,
                    per_tooth_pitch_mm: s.per_tooth_pitch_mm.to_vec(),
                    thread_height_mm: s.thread_height_mm,
                    taper_mm_per_m: s.taper_mm_per_m,
                    pitch_diameter_mm: s.pitch_diameter_mm,
                    meridian_tilt_deg: s.meridian_tilt_deg,
                    uncertainty: Uncertainty {
                        pitch_mm: s.u_pitch_mm,
                        thread_height_mm: s.u_thread_height_mm,
                        taper_mm_per_m: s.u_taper_mm_per_m,
                    },
                    walls: s
                        .walls
                        .iter()
                        .map(|w| WallReport {
                            pitch_mm: w.pitch_mm,
                            thread_height_mm: w.thread_height_mm,
                            half_taper: w.slope,
                            rms_um: w.rms_um,
                            points: w.points_used,
                            teeth: w.tooth_z_mm.len(),
                            pitch_fitted: w.pitch_fitted,
                            crest_flat_fitted: w.crest_flat_fitted,
                        })
                        .collect(),
                })
                .collect(),
            failures: res
                .failures
                .iter()
                .map(|f| FailureReport {
                    face: f.face,
                    stage: stage_name(f.stage).to_string(),
                    reason: f.reason.clone(),
                })
                .collect(),
            timing_us: TimingReport {
                decode: decode_us,
                extract: t.extract,
                stereo: t.stereo,
                triangulate: t.triangulate,
                params: t.params,
                total: t.total,
            },
        }
    }

    /// The one-line text of the result (and one line per failed face).
    pub fn text(&self) -> String {
        let mut s = match (self.pitch_mm, self.lead_error_per_inch_mm) {
            (Some(pitch), Some(lead)) => format!(
                "frame {}: pitch {pitch:.4} mm (lead error {lead:+.4} mm/in, {} teeth), height {:.4} mm, taper {:.2} mm/m: {} ({:.0} us)",
                self.frame,
                self.teeth,
                self.thread_height_mm.unwrap_or(f64::NAN),
                self.taper_mm_per_m.unwrap_or(f64::NAN),
                self.verdict,
                self.timing_us.total
            ),
            _ => format!("frame {}: no section measured", self.frame),
        };
        for f in &self.failures {
            s.push_str(&format!(
                "\n  face {} failed at {}: {}",
                f.face,
                stage_debug(&f.stage),
                f.reason
            ));
        }
        s
    }
}

fn stage_name(s: crate::vision::pipeline::Stage) -> &'static str {
    use crate::vision::pipeline::Stage;
    match s {
        Stage::Extract => "extract",
        Stage::Stereo => "stereo",
        Stage::Triangulate => "triangulate",
        Stage::Params => "params",
    }
}

/// The stage as the text output has always named it (its Rust name).
fn stage_debug(s: &str) -> String {
    let mut c = s.chars();
    match c.next() {
        Some(f) => f.to_uppercase().chain(c).collect(),
        None => String::new(),
    }
}
