//! The measurement pipeline of one frame: regions per (view, face), laser centrelines,
//! epipolar stereo per face, triangulation and un-reflection into the probe frame, then the
//! thread parameters per section and combined. Built once per probe (`Pipeline::new`), then
//! called per frame with its buffers reused.

use crate::base::rig::Rig;
use crate::base::Calibration;
use crate::base::FrameImage;
use crate::base::View;
use crate::thread::params::{
    combine_sections, fit_section, ParamError, SectionParams, SectionScratch, ThreadNominal,
    ThreadParams,
};
use crate::vision::line::{ExtractParams, ImageView, LineExtractor, Polyline, Region};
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
    /// Extract both sensor halves on the calling thread (default: the right half on a second,
    /// scoped thread while the calling thread does the left).
    pub single_thread: bool,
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
    left: NormProfile,
    right: NormProfile,
    matches: Vec<StereoMatch>,
    stereo_scratch: StereoScratch,
    profiles: [Vec<[f64; 3]>; 4],
    walls: [Vec<[f64; 2]>; 4],
    section_scratch: [SectionScratch; 2],
    stage_counter: Option<fn() -> u64>,
    stage_counts: StageCounts,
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
        Ok(p)
    }

    /// Builds the pipeline from a calibration alone (line width from `opts`, else 5 px).
    pub fn from_calibration(
        calib: &Calibration,
        nominal: &ThreadNominal,
        opts: PipelineOptions,
    ) -> Pipeline {
        let regions = FaceRegions::new(calib, opts.radius_band_mm);
        Pipeline {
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
            left: NormProfile::default(),
            right: NormProfile::default(),
            matches: Vec::new(),
            stereo_scratch: StereoScratch::default(),
            profiles: Default::default(),
            walls: Default::default(),
            section_scratch: Default::default(),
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
        let t0 = Instant::now();
        let c0 = self.count();
        let mut lines = std::mem::take(&mut self.lines);
        let mut failures = Vec::new();
        let (bg8, bg16) = background_views(self.background.as_ref(), w as usize, h as usize)?;
        let res = match view {
            FrameView::Mono8(img) => {
                if self.bit_depth > 8 {
                    return Err(FrameError::BitDepth {
                        found: 8,
                        expected: self.bit_depth,
                    });
                }
                if self.extractor8.is_none() {
                    let new = || {
                        LineExtractor::new(self.extract_params(8))
                            .map_err(|e| FrameError::Extract(e.to_string()))
                    };
                    self.extractor8 = Some([new()?, new()?]);
                }
                let ex = self
                    .extractor8
                    .as_mut()
                    .ok_or_else(|| FrameError::Extract("no extractor".into()))?;
                if bg16.is_some() {
                    return Err(FrameError::BitDepth {
                        found: 8,
                        expected: 16,
                    });
                }
                extract_all(
                    ex,
                    img,
                    bg8.as_ref(),
                    &self.regions,
                    &mut lines,
                    &mut failures,
                    self.opts.single_thread,
                )
            }
            FrameView::Mono16(img) => {
                if self.bit_depth <= 8 {
                    return Err(FrameError::BitDepth {
                        found: 16,
                        expected: self.bit_depth,
                    });
                }
                if self.extractor16.is_none() {
                    let new = || {
                        LineExtractor::new(self.extract_params(self.bit_depth))
                            .map_err(|e| FrameError::Extract(e.to_string()))
                    };
                    self.extractor16 = Some([new()?, new()?]);
                }
                let ex = self
                    .extractor16
                    .as_mut()
                    .ok_or_else(|| FrameError::Extract("no extractor".into()))?;
                if bg8.is_some() {
                    return Err(FrameError::BitDepth {
                        found: 16,
                        expected: 8,
                    });
                }
                extract_all(
                    ex,
                    img,
                    bg16.as_ref(),
                    &self.regions,
                    &mut lines,
                    &mut failures,
                    self.opts.single_thread,
                )
            }
        };
        if let Err(e) = res {
            self.lines = lines;
            return Err(e);
        }
        let extract_us = t0.elapsed().as_secs_f64() * 1e6;
        let c1 = self.count();
        let refs: [[&[Polyline]; 4]; 2] =
            [0, 1].map(|v| [0, 1, 2, 3].map(|k| lines[v][k].as_slice()));
        let out = self.measure_polylines(&refs, extract_us, failures);
        self.lines = lines;
        self.stage_counts.extract = c1 - c0;
        self.stage_counts.total = self.count() - c0;
        Ok(out)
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
        let t0 = Instant::now();
        let c0 = self.count();
        let (mut c_stereo, mut c_tri) = (0, 0);
        let mut res = FrameResult {
            failures: failures_so_far,
            ..Default::default()
        };
        res.timing.extract = extract_us;
        let mut t_stereo = 0.0;
        let mut t_tri = 0.0;
        for face in 0..4u8 {
            self.profiles[face as usize].clear();
            if res.failures.iter().any(|f| f.face == face) {
                continue;
            }
            let ts = Instant::now();
            let cs = self.count();
            self.left.clear();
            self.right.clear();
            for pl in lines[0][face as usize] {
                self.left.push_piece(
                    &self.calib.left.intrinsics,
                    pl.points.iter().map(|p| [p.u, p.v]),
                );
            }
            for pl in lines[1][face as usize] {
                self.right.push_piece(
                    &self.calib.right.intrinsics,
                    pl.points.iter().map(|p| [p.u, p.v]),
                );
            }
            self.matches.clear();
            let m = match_face(
                &self.geom,
                &self.left,
                &self.right,
                &self.opts.stereo,
                &mut self.stereo_scratch,
                &mut self.matches,
            );
            t_stereo += ts.elapsed().as_secs_f64() * 1e6;
            match m {
                Ok(stats) => res.match_stats[face as usize] = stats,
                Err(e) => {
                    res.failures.push(FaceFailure {
                        face,
                        stage: Stage::Stereo,
                        reason: e.to_string(),
                    });
                    c_stereo += self.count() - cs;
                    continue;
                }
            }
            let tt = Instant::now();
            let ct = self.count();
            c_stereo += ct - cs;
            let prof = &mut self.profiles[face as usize];
            let mut behind = 0usize;
            for m in &self.matches {
                match self.tri.triangulate(m) {
                    Some(pv) => {
                        let p = self.tri.to_probe(face, &pv);
                        let r = (p.x * p.x + p.y * p.y).sqrt();
                        if let Some((lo, hi)) = self.opts.radius_band_mm {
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
            t_tri += tt.elapsed().as_secs_f64() * 1e6;
            res.points_per_face[face as usize] = prof.len();
            if prof.len() < self.opts.stereo.min_matches {
                res.failures.push(FaceFailure {
                    face,
                    stage: Stage::Triangulate,
                    reason: format!(
                        "{} of {} matched points triangulated to a plausible wall point ({} rejected)",
                        prof.len(),
                        self.matches.len(),
                        behind
                    ),
                });
                prof.clear();
            }
            c_tri += self.count() - ct;
        }
        res.timing.stereo = t_stereo;
        res.timing.triangulate = t_tri;

        // Sections: pair opposite walls by their measured azimuths.
        let tp = Instant::now();
        let cp = self.count();
        let mut az = [None; 4];
        for (k, prof) in self.profiles.iter().enumerate() {
            if !prof.is_empty() {
                let (sx, sy) = prof
                    .iter()
                    .fold((0.0, 0.0), |(a, b), p| (a + p[0], b + p[1]));
                az[k] = Some(sy.atan2(sx));
            }
        }
        let pairs = pair_opposite(&az);
        let mut jobs: [Option<(u8, u8)>; 2] = [None; 2];
        for (a, b) in pairs.into_iter().flatten() {
            let (pa, pb) = (az[a as usize], az[b as usize]);
            let (Some(phi_a), Some(phi_b)) = (pa, pb) else {
                continue;
            };
            for (k, phi) in [(a, phi_a), (b, phi_b)] {
                let (s, c) = phi.sin_cos();
                let w = &mut self.walls[k as usize];
                w.clear();
                w.extend(
                    self.profiles[k as usize]
                        .iter()
                        .map(|p| [p[2], p[0] * c + p[1] * s]),
                );
            }
            if let Some(slot) = jobs.iter_mut().find(|j| j.is_none()) {
                *slot = Some((a, b));
            }
        }
        // The two sections are independent: the second is fitted on a scoped thread.
        let (walls, nominal) = (&self.walls, &self.nominal);
        let [scratch0, scratch1] = &mut self.section_scratch;
        let fit = |job: Option<(u8, u8)>, scratch: &mut SectionScratch| {
            job.map(|(a, b)| {
                fit_section(
                    [a, b],
                    &walls[a as usize],
                    &walls[b as usize],
                    nominal,
                    scratch,
                )
            })
        };
        let (r0, r1) = if jobs[1].is_some() && !self.opts.single_thread {
            std::thread::scope(|s| {
                let second = s.spawn(|| fit(jobs[1], scratch1));
                let first = fit(jobs[0], scratch0);
                let second = second.join().unwrap_or_else(|_| {
                    jobs[1].map(|(a, _)| {
                        Err((
                            a,
                            ParamError::FitFailed {
                                reason: "the section fit thread panicked".into(),
                            },
                        ))
                    })
                });
                (first, second)
            })
        } else {
            (fit(jobs[0], scratch0), fit(jobs[1], scratch1))
        };
        for r in [r0, r1].into_iter().flatten() {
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
        res.timing.params = tp.elapsed().as_secs_f64() * 1e6;
        res.timing.total = extract_us + t0.elapsed().as_secs_f64() * 1e6;
        let end = self.count();
        self.stage_counts = StageCounts {
            extract: 0,
            stereo: c_stereo,
            triangulate: c_tri,
            params: end - cp,
            total: end - c0,
        };
        res
    }
}

/// Pairs faces whose walls lie opposite each other (azimuths about 180 deg apart); the default
/// pairing (0, 2), (1, 3) is used where the data cannot tell. At most two pairs (four faces).
fn pair_opposite(az: &[Option<f64>; 4]) -> [Option<(u8, u8)>; 2] {
    let opp = |a: f64, b: f64| {
        let d = (a - b).rem_euclid(std::f64::consts::TAU);
        (d - std::f64::consts::PI).abs() < 0.5
    };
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

/// Runs the extractor over the eight regions; a region without a line is a face failure.
fn extract_all<T: crate::vision::line::Sample>(
    exs: &mut [LineExtractor; 2],
    view: &ImageView<T>,
    background: Option<&ImageView<T>>,
    regions: &FaceRegions,
    lines: &mut [[Vec<Polyline>; 4]; 2],
    failures: &mut Vec<FaceFailure>,
    single_thread: bool,
) -> Result<(), FrameError> {
    let [ex_l, ex_r] = exs;
    let [lines_l, lines_r] = lines;
    let mut failures_r = Vec::new();
    let (left, right) = if single_thread {
        let left = extract_half(ex_l, view, background, regions, 0, lines_l, failures);
        let right = extract_half(ex_r, view, background, regions, 1, lines_r, &mut failures_r);
        (left, right)
    } else {
        std::thread::scope(|s| {
            let right = s.spawn(|| {
                extract_half(ex_r, view, background, regions, 1, lines_r, &mut failures_r)
            });
            let left = extract_half(ex_l, view, background, regions, 0, lines_l, failures);
            let right = right.join().unwrap_or_else(|_| {
                Err(FrameError::Extract(
                    "right view: the extraction thread panicked".into(),
                ))
            });
            (left, right)
        })
    };
    left?;
    right?;
    // A face is reported once, the left view's reason first (as one thread would).
    for f in failures_r {
        if !failures.iter().any(|g| g.face == f.face) {
            failures.push(f);
        }
    }
    Ok(())
}

/// Extracts the four regions of one sensor half (`vi` 0 left, 1 right) into `lines`.
fn extract_half<T: crate::vision::line::Sample>(
    ex: &mut LineExtractor,
    view: &ImageView<T>,
    background: Option<&ImageView<T>>,
    regions: &FaceRegions,
    vi: usize,
    lines: &mut [Vec<Polyline>; 4],
    failures: &mut Vec<FaceFailure>,
) -> Result<(), FrameError> {
    let name = if vi == 0 { "left" } else { "right" };
    for face in 0..4u8 {
        let slot = &mut lines[face as usize];
        let reg = &regions.regions[vi][face as usize];
        if reg.area_px == 0 {
            slot.clear();
            if !failures.iter().any(|f| f.face == face) {
                failures.push(FaceFailure {
                    face,
                    stage: Stage::Extract,
                    reason: format!("the {name} view sees no part of this face"),
                });
            }
            continue;
        }
        let region = Region::rect(reg.x, reg.y, reg.width, reg.height).with_mask(&reg.mask);
        // The last frame's lines of this region are overwritten in place (buffers reused).
        if let Err(e) = ex.extract_into(view, &region, background, slot) {
            return Err(FrameError::Extract(format!(
                "{name} view, face {face}: {e}"
            )));
        }
        if slot.is_empty() && !failures.iter().any(|f| f.face == face) {
            failures.push(FaceFailure {
                face,
                stage: Stage::Extract,
                reason: format!("no laser line found in the {name} view"),
            });
        }
    }
    Ok(())
}
