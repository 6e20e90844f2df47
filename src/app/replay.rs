//! Replay: measure every frame of a recorded capture, laser-off frames taken as the background
//! of the laser-on frames after them, and combine the frames into the capture's result.

use crate::app::error::AppError;
use crate::app::measure::{thread_nominal, FrameReport, Margins};
use crate::app::output::{format_version, Elements};
use crate::app::scan::{compare, ConnectionReport, ScanCollector};
use crate::base::{Calibration, LaserState};
use crate::capture::Capture;
use crate::thread::params::{combine_frames, lead_error_per_inch};
use crate::thread::params::{ThreadNominal, ThreadParams};
use crate::vision::pipeline::{FrameView, Pipeline, PipelineOptions};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::time::Instant;

/// Options of `replay`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ReplayOptions {
    /// Capture directory (manifest.json, frames/).
    pub dir: PathBuf,
    /// Rig file (default: the rig stored in the manifest).
    pub rig: Option<PathBuf>,
    /// Calibration file (default: the capture's calib.json).
    pub calib: Option<PathBuf>,
    /// Thread form (default: the manifest's, else api-10rd).
    pub thread: Option<String>,
    /// Compare each result with the capture's truth (truth.jsonl or truth.json).
    pub truth: bool,
    /// Do not subtract laser-off frames from the laser-on frames after them.
    pub no_background: bool,
    /// A scan capture: write the stitched surface here (PLY).
    pub ply: Option<PathBuf>,
    /// Overwrite an existing PLY file.
    pub force: bool,
}

/// A laser-off frame of a replay.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BackgroundLine {
    /// [`crate::app::output::OUTPUT_FORMAT_VERSION`].
    #[serde(default = "format_version")]
    pub format_version: u32,
    /// Frame sequence number.
    pub frame: u64,
    /// Always `off`.
    pub laser: String,
    /// Whether it became the background of the frames after it.
    pub background: bool,
    /// What was done with it, in words.
    pub note: String,
}

/// A frame of a replay that could not be read or measured (the replay goes on).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameErrorLine {
    /// [`crate::app::output::OUTPUT_FORMAT_VERSION`].
    #[serde(default = "format_version")]
    pub format_version: u32,
    /// Frame sequence number.
    pub frame: u64,
    /// Why, in words (starts with `frame N:`).
    pub error: String,
}

/// What a replay made of one frame of the capture (one JSON line each).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
// One line per frame, moved to the caller; boxing would allocate per frame for nothing.
#[allow(clippy::large_enum_variant)]
pub enum ReplayFrame {
    /// A laser-on frame measured.
    Measured(FrameReport),
    /// A laser-off frame.
    Background(BackgroundLine),
    /// A frame not measured.
    Failed(FrameErrorLine),
}

impl ReplayFrame {
    /// Frame sequence number.
    pub fn frame(&self) -> u64 {
        match self {
            ReplayFrame::Measured(r) => r.frame,
            ReplayFrame::Background(b) => b.frame,
            ReplayFrame::Failed(e) => e.frame,
        }
    }
}

/// A frame left out of the combination, and why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RejectedReport {
    /// Frame sequence number.
    pub frame: u64,
    /// Why, in words.
    pub reason: String,
}

/// The combined values of a capture with at least one frame measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CombinedReport {
    /// Frames combined (measured and not rejected).
    pub frames_used: usize,
    /// Pitch, mm.
    pub pitch_mm: f64,
    /// Lead error per inch of the combined pitch, mm.
    pub lead_error_per_inch_mm: f64,
    /// Teeth used over the combined frames.
    pub teeth: usize,
    /// Thread height, mm.
    pub thread_height_mm: f64,
    /// Taper on diameter, mm/m.
    pub taper_mm_per_m: f64,
    /// The verdict per element with its margins.
    pub margins: Margins,
    /// Spread (SD) of the frames' values.
    pub spread: Elements,
    /// Standard uncertainty of the combined values.
    pub uncertainty: Elements,
    /// Frames rejected as outliers.
    pub rejected: Vec<RejectedReport>,
    /// Median pipeline time of the measured frames, microseconds.
    pub median_total_us: Option<f64>,
}

/// The summary of a replay.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReplaySummary {
    /// Frames combined over (laser-on frames; all frames when none was measured).
    pub frames: usize,
    /// Frames with a measurement.
    pub frames_measured: usize,
    /// Laser-off frames used as background.
    pub background_frames: usize,
    /// `pass`, `fail` or `no measurement`.
    pub verdict: String,
    /// The combined values (absent when no frame was measured).
    #[serde(flatten)]
    pub combined: Option<CombinedReport>,
    /// With `--truth`: combined minus true values.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<Elements>,
    /// With `--truth`: the true values.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub truth: Option<Elements>,
    /// A scan capture: the whole connection, stitched (its verdict is the summary's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub connection: Option<ConnectionReport>,
    /// Measured frames whose calibration self-check found the calibration suspect.
    #[serde(default)]
    pub calibration_suspect_frames: usize,
}

/// The last JSON line of `replay --json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SummaryLine {
    /// [`crate::app::output::OUTPUT_FORMAT_VERSION`].
    #[serde(default = "format_version")]
    pub format_version: u32,
    /// The summary.
    pub summary: ReplaySummary,
}

/// The result of a replay: every frame and the summary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReplayReport {
    /// [`crate::app::output::OUTPUT_FORMAT_VERSION`].
    #[serde(default = "format_version")]
    pub format_version: u32,
    /// The capture directory.
    pub capture: String,
    /// The thread form measured against.
    pub thread: String,
    /// Every frame of the capture, in manifest order.
    pub frames: Vec<ReplayFrame>,
    /// The combination of the measured frames.
    pub summary: ReplaySummary,
}

impl ReplayReport {
    /// The summary as the last line of `replay --json`.
    pub fn summary_line(&self) -> SummaryLine {
        SummaryLine {
            format_version: format_version(),
            summary: self.summary.clone(),
        }
    }
}

/// Replays a capture; `on_frame(done, total, frame)` is called after each frame (for progress
/// and streamed output).
pub fn replay(
    opts: &ReplayOptions,
    mut on_frame: impl FnMut(usize, usize, &ReplayFrame),
) -> Result<ReplayReport, AppError> {
    let dir = &opts.dir;
    let cap = Capture::open(dir)?;
    let rig = match (&opts.rig, &cap.manifest.rig) {
        (Some(p), _) => crate::optics::load_rig(p)?,
        (None, Some(r)) => {
            crate::app::inputs::check_recorded_rig(r, dir)?;
            r.clone()
        }
        (None, None) => {
            return Err(AppError::Invalid(format!(
                "capture {}: the manifest holds no rig: pass --rig FILE",
                dir.display()
            )))
        }
    };
    let calib_path = match (&opts.calib, cap.calib_path()) {
        (Some(p), _) => p.clone(),
        (None, Some(p)) => p,
        (None, None) => {
            return Err(AppError::Invalid(format!(
                "capture {}: no calib.json in the capture: pass --calib FILE",
                dir.display()
            )))
        }
    };
    let calib = Calibration::load(&calib_path)?;
    let thread = opts
        .thread
        .clone()
        .or_else(|| cap.manifest.thread.clone())
        .unwrap_or_else(|| "api-10rd".into());
    let nominal = thread_nominal(&thread)?;
    let truth_header = if opts.truth {
        Some(cap.read_truth_header()?.ok_or_else(|| {
            AppError::Invalid(format!(
                "--truth: capture {} has no truth.jsonl (or truth.json)",
                dir.display()
            ))
        })?)
    } else {
        None
    };
    let truth: Option<Elements> = truth_header.as_ref().map(|t| Elements {
        pitch_mm: t.pitch_mm,
        thread_height_mm: t.thread_height_mm,
        taper_mm_per_m: t.taper_mm_per_m,
    });
    let scan = cap.manifest.scan.clone();
    let is_scan = scan.is_some() || cap.manifest.frames.iter().any(|r| r.stage.is_some());
    if let Some(ply) = &opts.ply {
        if !is_scan {
            return Err(AppError::Invalid(format!(
                "--ply: capture {} is not a scan (no frame has a stage position)",
                dir.display()
            )));
        }
        if ply.exists() && !opts.force {
            return Err(AppError::exists("PLY file", ply));
        }
    }
    let mut collector = is_scan.then(|| {
        ScanCollector::new(
            scan.as_ref()
                .and_then(|s| s.probe_origin_at_home_mm)
                .unwrap_or(0.0),
            scan.as_ref().map(|s| s.positions_mm.len() as u32),
            opts.ply.is_some(),
        )
    });
    let mut pipe = Pipeline::new(&calib, &rig, &nominal, PipelineOptions::default())?;
    let n = cap.manifest.frames.len();
    let mut frames = Vec::with_capacity(n);
    let mut results = Vec::with_capacity(n);
    let mut seqs = Vec::with_capacity(n);
    let mut background: Option<u64> = None;
    let mut backgrounds = 0usize;
    let mut totals = Vec::with_capacity(n);
    let failed = |seq: u64, e: &dyn std::fmt::Display| {
        ReplayFrame::Failed(FrameErrorLine {
            format_version: format_version(),
            frame: seq,
            error: format!("frame {seq}: {e}"),
        })
    };
    for (i, rec) in cap.manifest.frames.iter().enumerate() {
        let t = Instant::now();
        let line = match cap.read_frame(rec) {
            Err(e) => {
                results.push(None);
                seqs.push(rec.seq);
                failed(rec.seq, &e)
            }
            Ok(img) if rec.laser == LaserState::Off && !opts.no_background => {
                // A laser-off frame: the ambient background of the laser-on frames after it.
                let set = FrameView::of(&img).and_then(|v| pipe.set_background(Some(&v)));
                let used = set.is_ok();
                let note = match set {
                    Ok(()) => {
                        background = Some(rec.seq);
                        format!(
                            "frame {}: laser off, background for the frames after it",
                            rec.seq
                        )
                    }
                    Err(e) => format!(
                        "frame {}: laser off, not usable as background: {e}",
                        rec.seq
                    ),
                };
                backgrounds += used as usize;
                ReplayFrame::Background(BackgroundLine {
                    format_version: format_version(),
                    frame: rec.seq,
                    laser: "off".into(),
                    background: used,
                    note,
                })
            }
            Ok(img) => {
                let decode_us = t.elapsed().as_secs_f64() * 1e6;
                seqs.push(rec.seq);
                match pipe.measure_frame(&img) {
                    Err(e) => {
                        results.push(None);
                        failed(rec.seq, &e)
                    }
                    Ok(res) => {
                        if let (Some(c), Some(st)) = (collector.as_mut(), rec.stage.as_ref()) {
                            c.add(rec.seq, st, rec.probe_rotation_deg, &res, &pipe);
                        }
                        totals.push(res.timing.total);
                        let mut r = FrameReport::new(rec.seq, &res, decode_us);
                        r.background_frame = background;
                        if let (Some(tr), Some(m)) = (&truth, r.elements()) {
                            r.error = Some(m.minus(tr));
                        }
                        results.push(res.params);
                        ReplayFrame::Measured(r)
                    }
                }
            }
        };
        on_frame(i + 1, n, &line);
        frames.push(line);
    }
    let suspect = frames
        .iter()
        .filter(|f| matches!(f, ReplayFrame::Measured(r) if r.calibration_suspect.is_some()))
        .count();
    let connection = match &collector {
        Some(c) => {
            let result = c.finish(&nominal)?;
            if let Some(ply) = &opts.ply {
                c.write_ply(ply, &result)?;
            }
            let error = truth_header
                .as_ref()
                .and_then(|t| t.connection.as_ref())
                .map(|t| compare(&result.figures, t, nominal.form.pitch_mm));
            Some(ConnectionReport { result, error })
        }
        None => None,
    };
    let mut summary = summary_of_frames(
        &results,
        &seqs,
        &mut totals,
        &nominal,
        FrameCounts {
            frames: n,
            backgrounds,
            suspect,
        },
    );
    if let (Some(tr), Some(c)) = (truth, &summary.combined) {
        summary.error = Some(
            Elements {
                pitch_mm: c.pitch_mm,
                thread_height_mm: c.thread_height_mm,
                taper_mm_per_m: c.taper_mm_per_m,
            }
            .minus(&tr),
        );
        summary.truth = Some(tr);
    }
    if let Some(c) = connection {
        summary.verdict = c.result.verdict.word(c.result.incomplete).into();
        summary.connection = Some(c);
    }
    Ok(ReplayReport {
        format_version: format_version(),
        capture: dir.display().to_string(),
        thread,
        frames,
        summary,
    })
}

/// Frame counts of a capture or run that the combined summary reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FrameCounts {
    /// Laser-on frames (all frames when none was measured).
    pub frames: usize,
    /// Laser-off frames used as background.
    pub backgrounds: usize,
    /// Measured frames whose calibration self-check found the calibration suspect.
    pub suspect: usize,
}

/// The summary of the frames measured at one probe position (a replayed capture or a rig
/// loop): the frames combined (outliers rejected, with their reasons) and judged. `results`
/// holds one entry per laser-on frame (`None`: no measurement), `seqs` their sequence numbers,
/// `totals_us` the measured frames' pipeline times.
pub fn summary_of_frames(
    results: &[Option<ThreadParams>],
    seqs: &[u64],
    totals_us: &mut [f64],
    nominal: &ThreadNominal,
    counts: FrameCounts,
) -> ReplaySummary {
    let combined = combine_frames(results, nominal);
    match &combined {
        Some(s) => ReplaySummary {
            frames: s.frames,
            frames_measured: s.measured,
            background_frames: counts.backgrounds,
            verdict: s.verdict.as_str().to_string(),
            combined: Some(CombinedReport {
                frames_used: s.used,
                pitch_mm: s.pitch.value,
                lead_error_per_inch_mm: lead_error_per_inch(s.pitch.value, nominal.form.pitch_mm),
                teeth: s.teeth,
                thread_height_mm: s.thread_height.value,
                taper_mm_per_m: s.taper.value,
                margins: Margins::from(&s.verdict),
                spread: Elements {
                    pitch_mm: s.pitch.spread,
                    thread_height_mm: s.thread_height.spread,
                    taper_mm_per_m: s.taper.spread,
                },
                uncertainty: Elements {
                    pitch_mm: s.pitch.u,
                    thread_height_mm: s.thread_height.u,
                    taper_mm_per_m: s.taper.u,
                },
                rejected: s
                    .rejected
                    .iter()
                    .map(|r| RejectedReport {
                        frame: seqs.get(r.index).copied().unwrap_or(r.index as u64),
                        reason: r.reason.clone(),
                    })
                    .collect(),
                median_total_us: crate::base::stats::median(totals_us),
            }),
            error: None,
            truth: None,
            connection: None,
            calibration_suspect_frames: counts.suspect,
        },
        None => ReplaySummary {
            frames: counts.frames,
            frames_measured: 0,
            background_frames: counts.backgrounds,
            verdict: "no measurement".into(),
            combined: None,
            error: None,
            truth: None,
            connection: None,
            calibration_suspect_frames: counts.suspect,
        },
    }
}
