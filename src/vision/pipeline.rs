//! The measurement pipeline of one frame: regions per (view, face), laser centrelines,
//! epipolar stereo per face, triangulation and un-reflection into the probe frame, then the
//! thread parameters per section and combined. Built once per probe (`Pipeline::new`), then
//! called per frame with its buffers reused.

use crate::base::par::{ParError, Pool, PoolConfig};
use crate::base::rig::Rig;
use crate::base::Calibration;
use crate::base::FrameImage;
use crate::base::View;
use crate::thread::params::wall::{junction_exclusion_for_width, line_smoothing_sigma_mm};
use crate::thread::params::{
    combine_sections, fit_section, ParamError, SectionParams, SectionScratch, ThreadNominal,
    ThreadParams,
};
use crate::vision::calcheck::{check_frame, CalibCheck, CalibCheckLimits, ImpliedPlanes};
use crate::vision::line::{ExtractParams, ImageView, LineExtractor, Polyline, Region, Sample};
use crate::vision::roi::FaceRegions;
use crate::vision::stereo::{
    match_face, EpipolarGeometry, MatchStats, NormProfile, StereoMatch, StereoOptions,
    StereoScratch,
};
use crate::vision::triangulate::Triangulator;
use std::time::Instant;

/// Errors building a pipeline.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// Calibration and rig disagree.
    #[error(
        "calibration image size {calib_w}x{calib_h} differs from the rig camera {rig_w}x{rig_h}"
    )]
    SizeMismatch {
        /// Calibration width.
        calib_w: u32,
        /// Calibration height.
        calib_h: u32,
        /// Rig width.
        rig_w: u32,
        /// Rig height.
        rig_h: u32,
    },
    /// The extractor refused its parameters.
    #[error("line extractor: {0}")]
    Extractor(String),
}

/// Errors of one frame that stop its measurement as a whole.
#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    /// The frame does not have the calibrated sensor size.
    #[error("frame is {width}x{height} pixels, the calibration expects {expected_w}x{expected_h}")]
    Size {
        /// Frame width.
        width: u32,
        /// Frame height.
        height: u32,
        /// Calibrated width.
        expected_w: u32,
        /// Calibrated height.
        expected_h: u32,
    },
    /// The frame's bit depth differs from the rig camera's.
    #[error("frame is {found}-bit, the rig camera delivers {expected}-bit frames")]
    BitDepth {
        /// Storage depth found (8 or 16).
        found: u8,
        /// Rig bit depth.
        expected: u8,
    },
    /// The extractor refused the image or a region.
    #[error("line extraction: {0}")]
    Extract(String),
    /// A frame meant as the laser-off background shows laser lines.
    #[error(
        "not a dark frame: {line_px:.0} px of laser line found (a background may hold at most \
         {limit_px:.0} px); the previous background stays"
    )]
    NotDark {
        /// Centreline length found, pixels.
        line_px: f64,
        /// The most a background may show, pixels.
        limit_px: f64,
    },
}

/// Length of laser ridge a background may show before a frame was measured, pixels.
const DARK_LIMIT_PX: f64 = 200.0;

/// Total centreline length of a frame's lines, pixels.
fn total_length(lines: &[[Vec<Polyline>; 4]; 2]) -> f64 {
    lines
        .iter()
        .flatten()
        .flatten()
        .map(Polyline::length_px)
        .sum()
}

/// How far a laser ridge stands above the ground on both sides, at 8-bit scale (a fifth of
/// the weakest laser contrast the rig's extraction accepts for a line, 8-bit 100 DN).
pub const DARK_RIDGE_DN: f64 = 20.0;

/// Length of the parts of `lines` that are ridges in `view`: consecutive points whose sample
/// stands at least `min_dn` (view units) above both sides, two line widths out along the
/// normal.
fn ridge_length(view: &FrameView<'_>, lines: &[[Vec<Polyline>; 4]; 2], min_dn: f64) -> f64 {
    let (w, h) = view.size();
    let at = |u: f64, v: f64| -> Option<f64> {
        let (x, y) = (u.round(), v.round());
        if x < 0.0 || y < 0.0 || x >= w as f64 || y >= h as f64 {
            return None;
        }
        let (x, y) = (x as usize, y as usize);
        Some(match view {
            FrameView::Mono8(img) => f64::from(img.get(x, y)),
            FrameView::Mono16(img) => f64::from(img.get(x, y)),
        })
    };
    let ridge = |p: &crate::vision::line::LinePoint| -> bool {
        let d = (2.0 * p.width_px).max(3.0);
        let (nu, nv) = (p.normal[0] * d, p.normal[1] * d);
        match (at(p.u, p.v), at(p.u + nu, p.v + nv), at(p.u - nu, p.v - nv)) {
            (Some(c), Some(a), Some(b)) => c - a.max(b) >= min_dn,
            _ => false,
        }
    };
    let mut total = 0.0;
    for pl in lines.iter().flatten().flatten() {
        let flags: Vec<bool> = pl.points.iter().map(ridge).collect();
        for (k, s) in pl.points.windows(2).enumerate() {
            if flags[k] && flags[k + 1] {
                total += (s[1].u - s[0].u).hypot(s[1].v - s[0].v);
            }
        }
    }
    total
}

/// A borrowed greyscale frame the pipeline measures without copying it.
#[derive(Debug, Clone, Copy)]
pub enum FrameView<'a> {
    /// 8-bit samples.
    Mono8(ImageView<'a, u8>),
    /// 16-bit samples (10-16 significant bits, LSB-aligned).
    Mono16(ImageView<'a, u16>),
}

impl<'a> FrameView<'a> {
    /// A view of a decoded frame (no copy).
    pub fn of(image: &'a FrameImage) -> Result<FrameView<'a>, FrameError> {
        let (w, h) = (image.width() as usize, image.height() as usize);
        Ok(match image {
            FrameImage::Mono8(img) => FrameView::Mono8(
                ImageView::new(img.as_raw(), w, h, w)
                    .map_err(|e| FrameError::Extract(e.to_string()))?,
            ),
            FrameImage::Mono16(img) => FrameView::Mono16(
                ImageView::new(img.as_raw(), w, h, w)
                    .map_err(|e| FrameError::Extract(e.to_string()))?,
            ),
        })
    }

    /// Width and height, pixels.
    pub fn size(&self) -> (usize, usize) {
        match self {
            FrameView::Mono8(v) => (v.width(), v.height()),
            FrameView::Mono16(v) => (v.width(), v.height()),
        }
    }
}

/// An owned laser-off frame (the pipeline's background copy).
#[derive(Debug, Clone)]
enum Background {
    /// 8-bit samples, row-major, stride = width.
    Mono8(Vec<u8>),
    /// 16-bit samples, row-major, stride = width.
    Mono16(Vec<u16>),
}

/// Views of the background copy: the 8-bit one or the 16-bit one (the other is None).
#[allow(clippy::type_complexity)]
fn background_views(
    bg: Option<&Background>,
    w: usize,
    h: usize,
) -> Result<(Option<ImageView<'_, u8>>, Option<ImageView<'_, u16>>), FrameError> {
    let err =
        |e: crate::vision::line::ExtractError| FrameError::Extract(format!("background: {e}"));
    Ok(match bg {
        None => (None, None),
        Some(Background::Mono8(d)) => (Some(ImageView::new(d, w, h, w).map_err(err)?), None),
        Some(Background::Mono16(d)) => (None, Some(ImageView::new(d, w, h, w).map_err(err)?)),
    })
}

/// The stage of the pipeline where a face failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    /// Laser-line extraction.
    Extract,
    /// Stereo matching.
    Stereo,
    /// Triangulation and un-reflection.
    Triangulate,
    /// Thread-parameter fit.
    Params,
}

/// Why a face (a wall) gave no result.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FaceFailure {
    /// Prism face 0..3.
    pub face: u8,
    /// Stage that failed.
    pub stage: Stage,
    /// Reason in words.
    pub reason: String,
}

/// Per-stage wall-clock time of one frame, microseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct StageTimings {
    /// Laser-line extraction of all eight regions.
    pub extract: f64,
    /// Undistortion and epipolar matching.
    pub stereo: f64,
    /// Triangulation and un-reflection.
    pub triangulate: f64,
    /// Tooth-form fits and sections.
    pub params: f64,
    /// Whole pipeline from decoded frame to parameters.
    pub total: f64,
}

/// Per-stage increments of a caller-supplied event counter over the last frame (see
/// [`Pipeline::set_stage_counter`]); a counting global allocator makes them allocations.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct StageCounts {
    /// Laser-line extraction of all eight regions.
    pub extract: u64,
    /// Undistortion and epipolar matching.
    pub stereo: u64,
    /// Triangulation and un-reflection.
    pub triangulate: u64,
    /// Pairing, tooth-form fits, sections and their combination.
    pub params: u64,
    /// Whole call, from entry to the returned result.
    pub total: u64,
}

/// Result of one frame.
#[derive(Debug, Clone, Default)]
pub struct FrameResult {
    /// Combined parameters and verdict (None if no section could be measured).
    pub params: Option<ThreadParams>,
    /// Sections measured.
    pub sections: Vec<SectionParams>,
    /// Faces that failed, with stage and reason.
    pub failures: Vec<FaceFailure>,
    /// Matching counters per face.
    pub match_stats: [MatchStats; 4],
    /// 3D points per face in the probe frame.
    pub points_per_face: [usize; 4],
    /// Stage timings.
    pub timing: StageTimings,
    /// The frame's check of the calibration against itself (points on their laser planes,
    /// faces agreeing on the axis); `calibration.suspect` beyond the limits.
    pub calibration: CalibCheck,
    /// Line width measured on this frame's centrelines (median FWHM estimate), pixels (0 when
    /// no line was found).
    pub measured_line_width_px: f64,
    /// Half-width of the junction zones left out of the round-form wall fits for that width,
    /// mm (0 when no line was found).
    pub junction_exclusion_mm: f64,
    /// Blur 1-sigma along the line the round-form crest and root levels were corrected for,
    /// micrometres on the wall (0: no correction).
    pub line_smoothing_um: f64,
}

/// Options of the pipeline.
#[derive(Debug, Clone, Default)]
pub struct PipelineOptions {
    /// Stereo matcher options.
    pub stereo: StereoOptions,
    /// Radius band of the wall used for regions and plausibility, mm (None = no limit).
    pub radius_band_mm: Option<(f64, f64)>,
    /// Expected laser line width (FWHM) in the image, pixels (None = from the rig).
    pub line_width_px: Option<f64>,
    /// Run everything on the calling thread (default: faces 1 and 3 on the pipeline's
    /// persistent worker while the calling thread does faces 0 and 2).
    pub single_thread: bool,
    /// Limits of the per-frame calibration self-check.
    pub calib_check: CalibCheckLimits,
    /// Junction zone of the round-form wall fits, mm: `None` = from the line width measured on
    /// each frame ([`junction_exclusion_for_width`]) and the crest and root levels corrected
    /// for that width's blur ([`line_smoothing_sigma_mm`], with a rig); `Some` = this constant
    /// zone and no level correction (the pipeline before issue 11).
    pub junction_exclusion_mm: Option<f64>,
}

/// The per-probe measurement pipeline (regions, matcher, triangulator, buffers).
#[derive(Debug)]
pub struct Pipeline {
    calib: Calibration,
    nominal: ThreadNominal,
    opts: PipelineOptions,
    regions: FaceRegions,
    geom: EpipolarGeometry,
    tri: Triangulator,
    line_width_px: f64,
    bit_depth: u8,
    extractor8: Option<[LineExtractor; 2]>,
    extractor16: Option<[LineExtractor; 2]>,
    background: Option<Background>,
    lines: [[Vec<Polyline>; 4]; 2],
    // Reused buffers.
    group_work: [GroupWork; 2],
    profiles: [Vec<[f64; 3]>; 4],
    walls: [Vec<[f64; 2]>; 4],
    /// The persistent worker the second face group runs on (started once, on first use).
    worker: Option<Pool>,
    worker_failed: bool,
    stage_counter: Option<fn() -> u64>,
    stage_counts: StageCounts,
    implied: ImpliedPlanes,
    /// Wall millimetres per image pixel across the line (optical path over focal length).
    mm_per_px: f64,
    /// FWHM of the laser sheet alone on the wall, mm (from the rig; None without one).
    sheet_fwhm_mm: Option<f64>,
}

impl Pipeline {
    /// Builds the pipeline for one calibrated probe and thread.
    pub fn new(
        calib: &Calibration,
        rig: &Rig,
        nominal: &ThreadNominal,
        opts: PipelineOptions,
    ) -> Result<Pipeline, PipelineError> {
        if calib.image_size != [rig.camera.width_px, rig.camera.height_px] {
            return Err(PipelineError::SizeMismatch {
                calib_w: calib.image_size[0],
                calib_h: calib.image_size[1],
                rig_w: rig.camera.width_px,
                rig_h: rig.camera.height_px,
            });
        }
        // Line width in the image: the sheet's 1/e^2 width at the wall (FWHM = 0.589 of it) over
        // the optical path (camera to apex plus the wall radius).
        let mut opts = opts;
        if opts.line_width_px.is_none() {
            let apex = apex_distance_mm(calib);
            let radius = opts
                .radius_band_mm
                .map(|(a, b)| 0.5 * (a + b))
                .unwrap_or(35.0);
            let f = calib.left.intrinsics.fx;
            opts.line_width_px =
                Some((rig.laser.line_width_mm * 0.589 * f / (apex + radius)).clamp(2.0, 20.0));
        }
        let mut p = Self::from_calibration(calib, nominal, opts);
        p.bit_depth = rig.camera.bit_depth;
        let fans = rig.laser.fan_azimuths_deg.map(f64::to_radians);
        p.implied = ImpliedPlanes::new(calib, &fans);
        p.sheet_fwhm_mm = Some(0.589 * rig.laser.line_width_mm);
        Ok(p)
    }

    /// Builds the pipeline from a calibration alone (line width from `opts`, else 5 px).
    pub fn from_calibration(
        calib: &Calibration,
        nominal: &ThreadNominal,
        opts: PipelineOptions,
    ) -> Pipeline {
        let regions = FaceRegions::new(calib, opts.radius_band_mm);
        let radius = opts
            .radius_band_mm
            .map(|(a, b)| 0.5 * (a + b))
            .unwrap_or(35.0);
        let mm_per_px = (apex_distance_mm(calib) + radius) / calib.left.intrinsics.fx.max(1.0);
        Pipeline {
            implied: ImpliedPlanes::new(calib, &[]),
            mm_per_px,
            sheet_fwhm_mm: None,
            geom: EpipolarGeometry::new(&calib.right_from_left),
            tri: Triangulator::new(calib),
            calib: calib.clone(),
            nominal: nominal.clone(),
            line_width_px: opts.line_width_px.unwrap_or(5.0),
            bit_depth: 8,
            extractor8: None,
            extractor16: None,
            background: None,
            lines: Default::default(),
            opts,
            regions,
            group_work: Default::default(),
            profiles: Default::default(),
            walls: Default::default(),
            worker: None,
            worker_failed: false,
            stage_counter: None,
            stage_counts: StageCounts::default(),
        }
    }

    /// Sets (or with `None` clears) an event counter read at every stage boundary of
    /// [`Pipeline::measure_view`] and [`Pipeline::measure_polylines`]; the increments per stage
    /// of the last frame are in [`Pipeline::stage_counts`]. Meant for a counting global
    /// allocator (tests/acquire_alloc.rs); it must not allocate itself.
    pub fn set_stage_counter(&mut self, counter: Option<fn() -> u64>) {
        self.stage_counter = counter;
        self.stage_counts = StageCounts::default();
    }

    /// Per-stage increments of the stage counter over the last frame (all zero without one).
    pub fn stage_counts(&self) -> StageCounts {
        self.stage_counts
    }

    /// The stage counter's current value (0 without one).
    fn count(&self) -> u64 {
        self.stage_counter.map_or(0, |c| c())
    }

    /// The regions of interest per (view, face).
    pub fn regions(&self) -> &FaceRegions {
        &self.regions
    }

    /// Expected laser line width in the image, pixels.
    pub fn line_width_px(&self) -> f64 {
        self.line_width_px
    }

    /// The calibration in use.
    pub fn calibration(&self) -> &Calibration {
        &self.calib
    }

    /// The thread being measured.
    pub fn nominal(&self) -> &ThreadNominal {
        &self.nominal
    }

    /// 3D profile of one face from the last frame, probe frame, mm.
    pub fn profile(&self, face: u8) -> &[[f64; 3]] {
        &self.profiles[face as usize % 4]
    }

    /// Extraction parameters for frames of `bits` significant bits (thresholds scale with the
    /// DN range).
    pub fn extract_params(&self, bits: u8) -> ExtractParams {
        let mut p = ExtractParams::for_width(self.line_width_px);
        let k = f64::from(1u32 << (bits.saturating_sub(8)).min(8));
        p.binarise_dn *= k;
        p.low_contrast_dn *= k;
        p.high_contrast_dn *= k;
        p
    }

    /// Sets (or with `None` clears) the laser-off background frame subtracted before extraction;
    /// the pipeline keeps its own copy. Errors if its size differs from the calibration's.
    pub fn set_background(&mut self, background: Option<&FrameView<'_>>) -> Result<(), FrameError> {
        let Some(bg) = background else {
            self.background = None;
            return Ok(());
        };
        self.check_size(bg)?;
        // A new background of the same depth overwrites the last one's buffer.
        match (bg, &mut self.background) {
            (FrameView::Mono8(v), Some(Background::Mono8(d))) => v.copy_into(d),
            (FrameView::Mono16(v), Some(Background::Mono16(d))) => v.copy_into(d),
            (FrameView::Mono8(v), _) => self.background = Some(Background::Mono8(v.to_vec())),
            (FrameView::Mono16(v), _) => self.background = Some(Background::Mono16(v.to_vec())),
        }
        Ok(())
    }

    /// The calibrated size if `view` has it, else the size error.
    fn check_size(&self, view: &FrameView<'_>) -> Result<[u32; 2], FrameError> {
        let [w, h] = self.calib.image_size;
        let (vw, vh) = view.size();
        if vw != w as usize || vh != h as usize {
            return Err(FrameError::Size {
                width: vw as u32,
                height: vh as u32,
                expected_w: w,
                expected_h: h,
            });
        }
        Ok([w, h])
    }

    /// Checks that `view` shows no laser (a frame fit to be the background): of the lines the
    /// extractor finds in it (with no background), the ridges standing [`DARK_RIDGE_DN`] above
    /// the ground on both sides may add up to at most a quarter of the centreline length of
    /// the last frame measured (ambient light on crests makes a few short ridges; the laser
    /// makes them all), and to at most 200 px before a frame was measured. The last frame's
    /// centrelines are kept.
    pub fn check_dark(&mut self, view: &FrameView<'_>) -> Result<(), FrameError> {
        let [w, h] = self.check_size(view)?;
        let kept = std::mem::take(&mut self.lines);
        let limit = DARK_LIMIT_PX.max(0.25 * total_length(&kept));
        let out = self.measure_with(view, None, w as usize, h as usize);
        let scale = 255.0 / ((1u32 << self.bit_depth.clamp(1, 16)) - 1) as f64;
        let found = ridge_length(view, &self.lines, DARK_RIDGE_DN / scale);
        self.lines = kept;
        out?;
        if found > limit {
            return Err(FrameError::NotDark {
                line_px: found,
                limit_px: limit,
            });
        }
        Ok(())
    }

    /// Whether a laser-off background is set (see [`Pipeline::set_background`]).
    pub fn has_background(&self) -> bool {
        self.background.is_some()
    }

    /// Measures one frame: stages 1-6. Faces that fail are listed in the result with their
    /// stage; only a frame of the wrong size or depth is an error.
    pub fn measure_frame(&mut self, image: &FrameImage) -> Result<FrameResult, FrameError> {
        self.measure_view(&FrameView::of(image)?)
    }

    /// Measures one borrowed frame (no copy): stages 1-6, as [`Pipeline::measure_frame`].
    pub fn measure_view(&mut self, view: &FrameView<'_>) -> Result<FrameResult, FrameError> {
        let [w, h] = self.check_size(view)?;
        // The background is lent out for the frame (run_frame needs the pipeline mutably).
        let background = self.background.take();
        let out = self.measure_with(view, background.as_ref(), w as usize, h as usize);
        self.background = background;
        out
    }

    /// [`Pipeline::measure_view`] with the background given.
    fn measure_with(
        &mut self,
        view: &FrameView<'_>,
        background: Option<&Background>,
        w: usize,
        h: usize,
    ) -> Result<FrameResult, FrameError> {
        let (bg8, bg16) = background_views(background, w, h)?;
        match view {
            FrameView::Mono8(img) => {
                if self.bit_depth > 8 {
                    return Err(FrameError::BitDepth {
                        found: 8,
                        expected: self.bit_depth,
                    });
                }
                if bg16.is_some() {
                    return Err(FrameError::BitDepth {
                        found: 8,
                        expected: 16,
                    });
                }
                if self.extractor8.is_none() {
                    let new = || {
                        LineExtractor::new(self.extract_params(8))
                            .map_err(|e| FrameError::Extract(e.to_string()))
                    };
                    self.extractor8 = Some([new()?, new()?]);
                }
                let mut exs = self.extractor8.take();
                let out = match exs.as_mut() {
                    Some(ex) => self.run_frame(Some((ex, img, bg8.as_ref())), None),
                    None => Err(FrameError::Extract("no extractor".into())),
                };
                self.extractor8 = exs;
                out
            }
            FrameView::Mono16(img) => {
                if self.bit_depth <= 8 {
                    return Err(FrameError::BitDepth {
                        found: 16,
                        expected: self.bit_depth,
                    });
                }
                if bg8.is_some() {
                    return Err(FrameError::BitDepth {
                        found: 16,
                        expected: 8,
                    });
                }
                if self.extractor16.is_none() {
                    let new = || {
                        LineExtractor::new(self.extract_params(self.bit_depth))
                            .map_err(|e| FrameError::Extract(e.to_string()))
                    };
                    self.extractor16 = Some([new()?, new()?]);
                }
                let mut exs = self.extractor16.take();
                let out = match exs.as_mut() {
                    Some(ex) => self.run_frame(Some((ex, img, bg16.as_ref())), None),
                    None => Err(FrameError::Extract("no extractor".into())),
                };
                self.extractor16 = exs;
                out
            }
        }
    }

    /// Centrelines of the last frame measured by [`Pipeline::measure_frame`], [view][face].
    pub fn lines(&self) -> &[[Vec<Polyline>; 4]; 2] {
        &self.lines
    }

    /// Stages 4-6 on centrelines already extracted: `lines[view][face]` with view 0 = left
    /// (O_l), 1 = right (O_r). `extract_us` is added to the timings as the extraction time.
    pub fn measure_polylines(
        &mut self,
        lines: &[[&[Polyline]; 4]; 2],
        extract_us: f64,
        failures_so_far: Vec<FaceFailure>,
    ) -> FrameResult {
        let given = Given {
            lines,
            extract_us,
            failures: failures_so_far,
        };
        match self.run_frame::<u8>(None, Some(given)) {
            Ok(r) => r,
            // Without extraction no stage returns an error (faces fail one by one).
            Err(e) => FrameResult {
                failures: vec![FaceFailure {
                    face: 0,
                    stage: Stage::Extract,
                    reason: e.to_string(),
                }],
                ..Default::default()
            },
        }
    }

    /// Starts the pipeline's worker (a plain thread) if it has none and is not single-threaded.
    fn ensure_worker(&mut self) {
        if !self.opts.single_thread && self.worker.is_none() && !self.worker_failed {
            match Pool::new(PoolConfig::plain("tg-pipeline", 1)) {
                Ok(p) => self.worker = Some(p),
                Err(_) => self.worker_failed = true,
            }
        }
    }

    /// Starts the pipeline's persistent worker as `config` says (one thread, e.g. pinned to its
    /// own core with SCHED_FIFO), replacing the plain one it would otherwise start on its first
    /// frame; waits until it has applied its real-time request.
    pub fn set_worker(&mut self, config: PoolConfig) -> Result<&Pool, ParError> {
        let pool = Pool::new(PoolConfig {
            workers: 1,
            ..config
        })?;
        pool.wait_started(std::time::Duration::from_secs(2));
        self.worker_failed = false;
        Ok(self.worker.insert(pool))
    }

    /// The persistent worker the pipeline runs the second face group on, once started.
    pub fn worker(&self) -> Option<&Pool> {
        self.worker.as_ref()
    }

    /// One frame: the faces split into two groups (faces 0 and 2, faces 1 and 3: one section
    /// each), each group extracted (if `ex` is given), matched, triangulated and, when its two
    /// walls lie opposite each other, fitted as a section, the second group on the persistent
    /// worker; then the pairing of all four faces decides which sections stand.
    fn run_frame<T: Sample>(
        &mut self,
        ex: Option<ExtractIn<'_, '_, T>>,
        given: Option<Given<'_, '_>>,
    ) -> Result<FrameResult, FrameError> {
        let t0 = Instant::now();
        let counter = self.stage_counter;
        let c0 = self.count();
        // With a stage counter set the two groups run in turn on this thread, so that each
        // stage's count is that stage's own.
        let parallel = counter.is_none();
        let mut lines = std::mem::take(&mut self.lines);
        let mut group_work = std::mem::take(&mut self.group_work);
        if parallel {
            self.ensure_worker();
        }
        let worker = if parallel && !self.opts.single_thread {
            self.worker.as_ref()
        } else {
            None
        };
        let sh = Shared {
            calib: &self.calib,
            geom: &self.geom,
            tri: &self.tri,
            opts: &self.opts,
            nominal: &self.nominal,
            regions: &self.regions,
            counter,
            mm_per_px: self.mm_per_px,
            sheet_fwhm_mm: self.sheet_fwhm_mm,
        };
        let pre_failed: [bool; 4] = match &given {
            Some(g) => [0u8, 1, 2, 3].map(|f| g.failures.iter().any(|x| x.face == f)),
            None => [false; 4],
        };
        let [[l0, l1, l2, l3], [r0, r1, r2, r3]] = &mut lines;
        let [p0, p1, p2, p3] = &mut self.profiles;
        let [w0, w1, w2, w3] = &mut self.walls;
        let [gw_a, gw_b] = &mut group_work;
        let (ex_a, ex_b) = match ex {
            Some(([ea, eb], img, bg)) => (Some((ea, img, bg)), Some((eb, img, bg))),
            None => (None, None),
        };
        let given_lines = given.as_ref().map(|g| g.lines);
        let job_a = GroupJob {
            faces: [0, 2],
            lines: [[l0, r0], [l2, r2]],
            profiles: [p0, p2],
            walls: [w0, w2],
            pre_failed: [pre_failed[0], pre_failed[2]],
            work: gw_a,
        };
        let job_b = GroupJob {
            faces: [1, 3],
            lines: [[l1, r1], [l3, r3]],
            profiles: [p1, p3],
            walls: [w1, w3],
            pre_failed: [pre_failed[1], pre_failed[3]],
            work: gw_b,
        };
        let (out_a, out_b) = match worker {
            Some(pool) => {
                let (a, b) = pool.join(
                    || run_group(&sh, ex_a, given_lines, job_a),
                    || run_group(&sh, ex_b, given_lines, job_b),
                );
                let b = b.unwrap_or_else(|e| {
                    Err(GroupError {
                        at: (0, 1),
                        error: FrameError::Extract(format!("faces 1 and 3: {e}")),
                    })
                });
                (a, b)
            }
            None => (
                run_group(&sh, ex_a, given_lines, job_a),
                run_group(&sh, ex_b, given_lines, job_b),
            ),
        };
        let out = match (out_a, out_b) {
            (Ok(a), Ok(b)) => Ok([a, b]),
            // The error the serial order (left faces 0-3, then right) meets first.
            (Err(a), Err(b)) => Err(if a.at <= b.at { a.error } else { b.error }),
            (Err(e), _) | (_, Err(e)) => Err(e.error),
        };
        self.lines = lines;
        self.group_work = group_work;
        let [a, b] = out?;
        Ok(self.assemble([a, b], given, t0, c0))
    }

    /// The frame's result from the two groups' outcomes, in the order one thread doing the
    /// faces in turn gives: extraction failures (left view, then right), stereo and
    /// triangulation failures by face, then the sections of the pairing of all four faces.
    fn assemble(
        &mut self,
        groups: [GroupOut; 2],
        given: Option<Given<'_, '_>>,
        t0: Instant,
        c0: u64,
    ) -> FrameResult {
        let given_us = given.as_ref().map(|g| g.extract_us);
        let face_out = |f: u8| &groups[(f % 2) as usize].faces[(f / 2) as usize];
        let mut res = FrameResult::default();
        match given {
            Some(g) => {
                res.failures = g.failures;
                res.timing.extract = g.extract_us;
            }
            None => {
                for vi in 0..2 {
                    for f in 0..4u8 {
                        if let Some(reason) = face_out(f).extract_fail[vi].clone() {
                            if !res.failures.iter().any(|x| x.face == f) {
                                res.failures.push(FaceFailure {
                                    face: f,
                                    stage: Stage::Extract,
                                    reason,
                                });
                            }
                        }
                    }
                }
                res.timing.extract = groups[0].timing.extract.max(groups[1].timing.extract);
            }
        }
        for f in 0..4u8 {
            let o = face_out(f);
            if let Some(fail) = &o.fail {
                res.failures.push(fail.clone());
            }
            res.match_stats[f as usize] = o.match_stats;
            res.points_per_face[f as usize] = o.points;
        }
        let tp = Instant::now();
        let cp = self.count();
        let mut az = [None; 4];
        for (k, prof) in self.profiles.iter().enumerate() {
            az[k] = azimuth(prof);
        }
        let [ga, gb] = groups;
        let mut widths = ga.widths;
        widths.merge(&gb.widths);
        let width_px = widths.median();
        let (jx, smooth) = width_terms(
            self.opts.junction_exclusion_mm,
            width_px,
            self.mm_per_px,
            self.sheet_fwhm_mm,
        );
        res.measured_line_width_px = width_px.unwrap_or(0.0);
        res.line_smoothing_um = smooth.unwrap_or(0.0) * 1e3;
        res.junction_exclusion_mm = if width_px.is_some() {
            jx.unwrap_or(0.0)
        } else {
            0.0
        };
        self.group_work[0].section.set_junction_exclusion_mm(jx);
        self.group_work[0].section.set_line_smoothing_mm(smooth);
        res.calibration = check_frame(&self.implied, &self.profiles, &self.opts.calib_check);
        let mut spec = [ga.section, gb.section];
        let mut extra_params = 0.0;
        for (a, b) in pair_opposite(&az).into_iter().flatten() {
            // A group's own pair was fitted speculatively beside the other group.
            let own = match (a, b) {
                (0, 2) => spec[0].take(),
                (1, 3) => spec[1].take(),
                _ => None,
            };
            let r = match own {
                Some(r) => r,
                None => {
                    let (Some(phi_a), Some(phi_b)) = (az[a as usize], az[b as usize]) else {
                        continue;
                    };
                    let tf = Instant::now();
                    for (k, phi) in [(a, phi_a), (b, phi_b)] {
                        to_wall(&self.profiles[k as usize], phi, &mut self.walls[k as usize]);
                    }
                    let r = fit_section(
                        [a, b],
                        &self.walls[a as usize],
                        &self.walls[b as usize],
                        &self.nominal,
                        &mut self.group_work[0].section,
                    );
                    extra_params += tf.elapsed().as_secs_f64() * 1e6;
                    r
                }
            };
            match r {
                Ok(s) => res.sections.push(s),
                Err((face, e)) => res.failures.push(FaceFailure {
                    face,
                    stage: Stage::Params,
                    reason: e.to_string(),
                }),
            }
        }
        // At most two sections (pair_opposite): their references on the stack, not in a Vec.
        res.params = match res.sections.as_slice() {
            [] => combine_sections(&[], &self.nominal),
            [a] => combine_sections(&[a], &self.nominal),
            [a, b] => combine_sections(&[a, b], &self.nominal),
            more => combine_sections(&more.iter().collect::<Vec<_>>(), &self.nominal),
        };
        let tail_us = tp.elapsed().as_secs_f64() * 1e6;
        let (ta, tb) = (ga.timing, gb.timing);
        res.timing.stereo = ta.stereo.max(tb.stereo);
        res.timing.triangulate = ta.triangulate.max(tb.triangulate);
        res.timing.params = ta.params.max(tb.params) + tail_us.max(extra_params);
        // Stages 4-6 only: the given extraction time plus this call's.
        res.timing.total = given_us.unwrap_or(0.0) + t0.elapsed().as_secs_f64() * 1e6;
        let end = self.count();
        let sum = |f: fn(&StageCounts) -> u64| f(&ga.counts) + f(&gb.counts);
        self.stage_counts = StageCounts {
            extract: sum(|c| c.extract),
            stereo: sum(|c| c.stereo),
            triangulate: sum(|c| c.triangulate),
            params: sum(|c| c.params) + (end - cp),
            total: end - c0,
        };
        res
    }
}

/// The extractors (one per face group), the frame and its background.
type ExtractIn<'e, 'v, T> = (
    &'e mut [LineExtractor; 2],
    &'e ImageView<'v, T>,
    Option<&'e ImageView<'v, T>>,
);

/// Centrelines handed to [`Pipeline::measure_polylines`].
struct Given<'l, 'p> {
    lines: &'l [[&'p [Polyline]; 4]; 2],
    extract_us: f64,
    failures: Vec<FaceFailure>,
}

/// The parts of the pipeline both face groups read.
struct Shared<'a> {
    calib: &'a Calibration,
    geom: &'a EpipolarGeometry,
    tri: &'a Triangulator,
    opts: &'a PipelineOptions,
    nominal: &'a ThreadNominal,
    regions: &'a FaceRegions,
    counter: Option<fn() -> u64>,
    mm_per_px: f64,
    sheet_fwhm_mm: Option<f64>,
}

impl Shared<'_> {
    /// Junction zone and blur sigma of the wall fits for a median line width (pixels).
    fn width_terms(&self, width_px: Option<f64>) -> (Option<f64>, Option<f64>) {
        width_terms(
            self.opts.junction_exclusion_mm,
            width_px,
            self.mm_per_px,
            self.sheet_fwhm_mm,
        )
    }
}

/// Junction zone and blur sigma (mm) for a constant zone, or a measured width (pixels).
fn width_terms(
    constant_mm: Option<f64>,
    width_px: Option<f64>,
    mm_per_px: f64,
    sheet_fwhm_mm: Option<f64>,
) -> (Option<f64>, Option<f64>) {
    if let Some(c) = constant_mm {
        return (Some(c), None);
    }
    // The width says how much the line was blurred only against the laser sheet's own width,
    // which only a rig gives; without one (a pipeline from a calibration alone, synthetic
    // centrelines) the constant zone stays (tests/measure_synthetic: a 5 px width taken as
    // blur moved an exact thread's pitch by 13 um).
    match (width_px, sheet_fwhm_mm) {
        (Some(w), Some(s)) => {
            let w_mm = w * mm_per_px;
            (
                Some(junction_exclusion_for_width(w_mm)),
                Some(line_smoothing_sigma_mm(w_mm, s)),
            )
        }
        _ => (None, None),
    }
}

impl Shared<'_> {
    fn count(&self) -> u64 {
        self.counter.map_or(0, |c| c())
    }
}

/// Reused buffers of one face group.
#[derive(Debug, Default)]
struct GroupWork {
    left: NormProfile,
    right: NormProfile,
    matches: Vec<StereoMatch>,
    stereo: StereoScratch,
    section: SectionScratch,
}

/// One face group's share of the pipeline's buffers.
struct GroupJob<'a> {
    /// The group's faces (0 and 2, or 1 and 3).
    faces: [u8; 2],
    /// Lines per face of the group, [left, right].
    lines: [[&'a mut Vec<Polyline>; 2]; 2],
    profiles: [&'a mut Vec<[f64; 3]>; 2],
    walls: [&'a mut Vec<[f64; 2]>; 2],
    /// Faces already failed before stages 4-6 (given failures).
    pre_failed: [bool; 2],
    work: &'a mut GroupWork,
}

/// What one face of a group gave.
#[derive(Debug, Default)]
struct FaceOut {
    /// Why the face failed extraction in the left / right view, if it did.
    extract_fail: [Option<String>; 2],
    /// The face's stereo or triangulation failure.
    fail: Option<FaceFailure>,
    match_stats: MatchStats,
    points: usize,
}

/// What one face group gave.
#[derive(Debug, Default)]
struct GroupOut {
    faces: [FaceOut; 2],
    /// The group's own section, if its two walls were measured and lie opposite each other.
    section: Option<Result<SectionParams, (u8, ParamError)>>,
    /// Line-width histogram of the group's centreline points.
    widths: WidthHistogram,
    timing: StageTimings,
    counts: StageCounts,
}

/// An extraction error of a group, with where the serial order would meet it (view, face).
struct GroupError {
    at: (usize, u8),
    error: FrameError,
}

/// Azimuth of a profile's mean point about the probe axis (None if empty).
fn azimuth(prof: &[[f64; 3]]) -> Option<f64> {
    if prof.is_empty() {
        return None;
    }
    let (sx, sy) = prof
        .iter()
        .fold((0.0, 0.0), |(a, b), p| (a + p[0], b + p[1]));
    Some(sy.atan2(sx))
}

/// The wall of a profile in its section plane at azimuth `phi`: (axial, radial) points.
fn to_wall(prof: &[[f64; 3]], phi: f64, wall: &mut Vec<[f64; 2]>) {
    let (s, c) = phi.sin_cos();
    wall.clear();
    wall.extend(prof.iter().map(|p| [p[2], p[0] * c + p[1] * s]));
}

/// Whether two azimuths lie about 180 deg apart (the test of [`pair_opposite`]).
fn opposite(a: f64, b: f64) -> bool {
    let d = (a - b).rem_euclid(std::f64::consts::TAU);
    (d - std::f64::consts::PI).abs() < 0.5
}

/// One face group: extraction of its regions (if `ex`), then per face stereo and
/// triangulation, then its own section's fit when its walls lie opposite each other.
#[allow(clippy::type_complexity, clippy::needless_range_loop)]
fn run_group<T: Sample>(
    sh: &Shared<'_>,
    ex: Option<(&mut LineExtractor, &ImageView<T>, Option<&ImageView<T>>)>,
    given: Option<&[[&[Polyline]; 4]; 2]>,
    job: GroupJob<'_>,
) -> Result<GroupOut, GroupError> {
    let GroupJob {
        faces,
        lines,
        profiles,
        walls,
        pre_failed,
        work,
    } = job;
    let mut out = GroupOut::default();
    let te = Instant::now();
    let ce = sh.count();
    if let Some((ex, img, bg)) = ex {
        for vi in 0..2 {
            for (slot, &face) in faces.iter().enumerate() {
                let reason = extract_region(ex, img, bg, sh.regions, vi, face, lines[slot][vi])
                    .map_err(|error| GroupError {
                        at: (vi, face),
                        error,
                    })?;
                out.faces[slot].extract_fail[vi] = reason;
            }
        }
        out.timing.extract = te.elapsed().as_secs_f64() * 1e6;
    }
    out.counts.extract = sh.count() - ce;
    for (slot, &face) in faces.iter().enumerate() {
        for vi in 0..2 {
            let pls: &[Polyline] = match given {
                Some(g) => g[vi][face as usize],
                None => lines[slot][vi].as_slice(),
            };
            for pl in pls {
                for p in &pl.points {
                    out.widths.add(p.width_px);
                }
            }
        }
    }
    for slot in 0..2 {
        let face = faces[slot];
        let prof = &mut *profiles[slot];
        prof.clear();
        let fo = &mut out.faces[slot];
        if pre_failed[slot] || fo.extract_fail.iter().any(|r| r.is_some()) {
            continue;
        }
        let ts = Instant::now();
        let cs = sh.count();
        let (ll, rl): (&[Polyline], &[Polyline]) = match given {
            Some(g) => (g[0][face as usize], g[1][face as usize]),
            None => (lines[slot][0].as_slice(), lines[slot][1].as_slice()),
        };
        work.left.clear();
        work.right.clear();
        for pl in ll {
            work.left.push_piece(
                &sh.calib.left.intrinsics,
                pl.points.iter().map(|p| [p.u, p.v]),
            );
        }
        for pl in rl {
            work.right.push_piece(
                &sh.calib.right.intrinsics,
                pl.points.iter().map(|p| [p.u, p.v]),
            );
        }
        work.matches.clear();
        let m = match_face(
            sh.geom,
            &work.left,
            &work.right,
            &sh.opts.stereo,
            &mut work.stereo,
            &mut work.matches,
        );
        out.timing.stereo += ts.elapsed().as_secs_f64() * 1e6;
        let ct = sh.count();
        out.counts.stereo += ct - cs;
        match m {
            Ok(stats) => fo.match_stats = stats,
            Err(e) => {
                fo.fail = Some(FaceFailure {
                    face,
                    stage: Stage::Stereo,
                    reason: e.to_string(),
                });
                continue;
            }
        }
        let tt = Instant::now();
        let mut behind = 0usize;
        for m in &work.matches {
            match sh.tri.triangulate(m) {
                Some(pv) => {
                    let p = sh.tri.to_probe(face, &pv);
                    let r = (p.x * p.x + p.y * p.y).sqrt();
                    if let Some((lo, hi)) = sh.opts.radius_band_mm {
                        if r < lo || r > hi {
                            behind += 1;
                            continue;
                        }
                    }
                    prof.push([p.x, p.y, p.z]);
                }
                None => behind += 1,
            }
        }
        fo.points = prof.len();
        if prof.len() < sh.opts.stereo.min_matches {
            fo.fail = Some(FaceFailure {
                face,
                stage: Stage::Triangulate,
                reason: format!(
                    "{} of {} matched points triangulated to a plausible wall point ({} rejected)",
                    prof.len(),
                    work.matches.len(),
                    behind
                ),
            });
            prof.clear();
        }
        out.timing.triangulate += tt.elapsed().as_secs_f64() * 1e6;
        out.counts.triangulate += sh.count() - ct;
    }
    // The group's own section, if its walls lie opposite (as pair_opposite would pair them).
    let tp = Instant::now();
    let cp = sh.count();
    if let (Some(pa), Some(pb)) = (azimuth(profiles[0]), azimuth(profiles[1])) {
        if opposite(pa, pb) {
            let [wa, wb] = walls;
            to_wall(profiles[0], pa, wa);
            to_wall(profiles[1], pb, wb);
            let (jx, smooth) = sh.width_terms(out.widths.median());
            work.section.set_junction_exclusion_mm(jx);
            work.section.set_line_smoothing_mm(smooth);
            out.section = Some(fit_section(faces, wa, wb, sh.nominal, &mut work.section));
        }
    }
    out.timing.params = tp.elapsed().as_secs_f64() * 1e6;
    out.counts.params = sh.count() - cp;
    Ok(out)
}

/// Pairs faces whose walls lie opposite each other (azimuths about 180 deg apart); the default
/// pairing (0, 2), (1, 3) is used where the data cannot tell. At most two pairs (four faces).
fn pair_opposite(az: &[Option<f64>; 4]) -> [Option<(u8, u8)>; 2] {
    let opp = opposite;
    let mut pairs = [None; 2];
    let mut n = 0;
    let mut used = [false; 4];
    for (i, j) in [(0u8, 2u8), (1, 3), (0, 1), (0, 3), (1, 2), (2, 3)] {
        if used[i as usize] || used[j as usize] {
            continue;
        }
        if let (Some(a), Some(b)) = (az[i as usize], az[j as usize]) {
            if opp(a, b) {
                used[i as usize] = true;
                used[j as usize] = true;
                pairs[n] = Some((i, j));
                n += 1;
            }
        }
    }
    pairs
}

/// Distance from the left camera to the point nearest all four face planes, mm.
fn apex_distance_mm(calib: &Calibration) -> f64 {
    let mut a = nalgebra::Matrix3::<f64>::zeros();
    let mut b = nalgebra::Vector3::<f64>::zeros();
    for p in &calib.prism_faces {
        let n = nalgebra::Vector3::from(p.normal);
        a += n * n.transpose();
        b += n * p.d;
    }
    a.lu()
        .solve(&b)
        .map(|x| x.norm())
        .filter(|d| d.is_finite())
        .unwrap_or(150.0)
}

/// View index helper for callers: 0 = left, 1 = right.
pub fn view_slot(view: View) -> usize {
    crate::vision::roi::view_index(view)
}

/// Extracts the region of one view (`vi` 0 left, 1 right) and face into `slot`; the reason the
/// face fails there (no part of it seen, no line found), if it does.
fn extract_region<T: Sample>(
    ex: &mut LineExtractor,
    view: &ImageView<T>,
    background: Option<&ImageView<T>>,
    regions: &FaceRegions,
    vi: usize,
    face: u8,
    slot: &mut Vec<Polyline>,
) -> Result<Option<String>, FrameError> {
    let name = if vi == 0 { "left" } else { "right" };
    let reg = &regions.regions[vi][face as usize];
    if reg.area_px == 0 {
        slot.clear();
        return Ok(Some(format!("the {name} view sees no part of this face")));
    }
    let region = Region::rect(reg.x, reg.y, reg.width, reg.height).with_mask(&reg.mask);
    // The last frame's lines of this region are overwritten in place (buffers reused).
    if let Err(e) = ex.extract_into(view, &region, background, slot) {
        return Err(FrameError::Extract(format!(
            "{name} view, face {face}: {e}"
        )));
    }
    Ok(slot
        .is_empty()
        .then(|| format!("no laser line found in the {name} view")))
}

/// Histogram of line widths (0.05 px bins up to 40 px) for an allocation-free median.
#[derive(Debug, Clone, Copy)]
struct WidthHistogram {
    bins: [u32; 800],
    n: u64,
}

impl Default for WidthHistogram {
    fn default() -> Self {
        WidthHistogram {
            bins: [0; 800],
            n: 0,
        }
    }
}

impl WidthHistogram {
    const BIN_PX: f64 = 0.05;

    fn add(&mut self, w: f64) {
        if w.is_finite() && w > 0.0 {
            let k = ((w / Self::BIN_PX) as usize).min(self.bins.len() - 1);
            self.bins[k] += 1;
            self.n += 1;
        }
    }

    fn merge(&mut self, o: &WidthHistogram) {
        for (a, b) in self.bins.iter_mut().zip(o.bins.iter()) {
            *a += b;
        }
        self.n += o.n;
    }

    /// Median width, pixels (None when empty).
    fn median(&self) -> Option<f64> {
        if self.n == 0 {
            return None;
        }
        let half = self.n.div_ceil(2);
        let mut acc = 0u64;
        for (k, &c) in self.bins.iter().enumerate() {
            acc += c as u64;
            if acc >= half {
                return Some((k as f64 + 0.5) * Self::BIN_PX);
            }
        }
        None
    }
}
